"""The robot arm that carries the camera: its model, the views it reaches, and its joint-space routes.

Needs the ``arm`` extra (Pinocchio with coal, example-robot-data, OMPL); :func:`arm_available`
says whether it is installed. Modules: ``robot`` (URDF, presets, kinematics), ``ik`` (inverse
kinematics), ``environment`` (collision checks), ``reach`` (reachability of a view space),
``timing`` (joint move times), ``route`` (generalised-TSP routes over IK solutions), ``moves``
(collision-free moves), ``plan`` (the planning cycle on an arm).
"""

from tpvp.arm.robot import PRESETS, Pose, RailConfig, RobotConfig, arm_available

__all__ = ["PRESETS", "Pose", "RailConfig", "RobotConfig", "arm_available"]
