"""TPVP: temporal-prior-guided view planning for periodic 3D plant reconstruction.

The algorithm library. It knows nothing of HTTP: the service (``service``) and the clients
(``clients``) build on it, never the other way round. One planning cycle is :mod:`tpvp.cycle`
(``plan_cycle``, ``PlannerConfig`` and its presets); importing ``tpvp`` itself loads none of the
stages.

All lengths are metres in the plant's world frame (z up) unless a docstring says otherwise.
"""

__version__ = "0.1.0"
