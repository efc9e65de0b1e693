"""View spaces: candidate camera poses around the plant.

A :class:`View` is a stable string id and a camera pose in the world frame (metres, z up):
``position`` (3,) and ``orientation`` as a unit quaternion **(x, y, z, w)** (the ROS
``geometry_msgs/Quaternion`` order) of the camera *optical* frame: z forward (the optical axis),
x right, y down (ROS REP 103); :func:`look_at`'s roll keeps image x horizontal and image y
pointing down.

The package by job:

- :mod:`~tpvp.viewspace.types`: :class:`View`, :class:`ViewSpace`, quaternions and rotation
  matrices, :func:`look_at`, :func:`rotate_z`;
- :mod:`~tpvp.viewspace.samplers`: the paper's :func:`sphere` (63 views) and :func:`hemisphere`
  (32 views) at radius 0.4 m, :func:`from_positions`, and the Poisson-disk :func:`box` and
  :func:`shell` of a reachable space (:func:`build` by name);
- :mod:`~tpvp.viewspace.checks`: a request's view space and view ids checked
  (:func:`requested_view_space`, :func:`check_plan_request`, :func:`unit_quaternion`).
"""

from tpvp.viewspace.checks import (QUATERNION_TOLERANCE, PlanRequest, check_plan_request, check_view_ids,
                                   requested_view_space, unit_quaternion, view_cost_array, view_indices,
                                   views_of_poses)
from tpvp.viewspace.samplers import (BUILDERS, PAPER_INITIAL_VIEWS, Aim, HeightBand, box, build, by_name,
                                     fibonacci_sphere, from_positions, hemisphere, poisson_disk, shell,
                                     sloane_packing, sphere)
from tpvp.viewspace.types import (PAPER_VIEW_RADIUS, View, ViewSpace, look_at, matrix_to_quaternion,
                                  quaternion_to_matrix, repeated_ids, rotate_z, rotation_z)

__all__ = [
    "BUILDERS",
    "PAPER_INITIAL_VIEWS",
    "PAPER_VIEW_RADIUS",
    "QUATERNION_TOLERANCE",
    "Aim",
    "HeightBand",
    "PlanRequest",
    "View",
    "ViewSpace",
    "box",
    "build",
    "by_name",
    "check_plan_request",
    "check_view_ids",
    "fibonacci_sphere",
    "from_positions",
    "hemisphere",
    "look_at",
    "matrix_to_quaternion",
    "poisson_disk",
    "quaternion_to_matrix",
    "repeated_ids",
    "requested_view_space",
    "rotate_z",
    "rotation_z",
    "shell",
    "sloane_packing",
    "sphere",
    "unit_quaternion",
    "view_cost_array",
    "view_indices",
    "views_of_poses",
]
