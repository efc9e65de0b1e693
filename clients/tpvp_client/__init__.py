"""The TPVP Python SDK (import it as ``tpvp_client``).

A blocking :class:`Client` and an :class:`AsyncClient` over httpx, typed results, clouds as
binary ``.npy``, retries with an ``Idempotency-Key`` per logical call, a typed error tree, pose
and point-cloud file helpers, and an in-process backend (:meth:`Client.in_process`) that runs
the ``tpvp`` library behind the same methods. The SDK never imports the server's code.
"""

from tpvp_client._constants import DEFAULT_BASE_URL, DEFAULT_MAX_RETRIES, DEFAULT_TIMEOUT
from tpvp_client.client import AsyncClient, Client
from tpvp_client.errors import (
    APIConnectionError,
    APIError,
    APIStatusError,
    APITimeoutError,
    AuthenticationError,
    BadRequestError,
    ComputeTimeoutError,
    ConflictError,
    InternalServerError,
    NotFoundError,
    PayloadTooLargeError,
    PermissionDeniedError,
    PreconditionFailedError,
    RateLimitedError,
    UnavailableError,
    UnprocessableError,
)
from tpvp_client.files import read_cloud, write_cloud
from tpvp_client.models import (
    NBV,
    BoundingBox,
    Frame,
    FrameFusion,
    FrameIn,
    FramePose,
    Fusion,
    Health,
    Page,
    PathLeg,
    PathPlan,
    Plan,
    Plant,
    PoseCorrection,
    PriorVersion,
    Ready,
    Registration,
    RowNBV,
    RowPlan,
    RowPlanPlant,
    Scan,
    ScanCamera,
    ViewPose,
    ViewSpaceSpec,
)
from tpvp_client.poses import (
    look_at_pose,
    matrix_to_pose,
    matrix_to_quaternion,
    pose_to_matrix,
    quaternion_to_matrix,
    view_pose,
)

__all__ = [
    "Client", "AsyncClient", "DEFAULT_BASE_URL", "DEFAULT_TIMEOUT", "DEFAULT_MAX_RETRIES",
    "APIError", "APIConnectionError", "APITimeoutError", "APIStatusError", "BadRequestError",
    "AuthenticationError", "PermissionDeniedError", "NotFoundError", "ConflictError",
    "PreconditionFailedError", "PayloadTooLargeError", "UnprocessableError", "RateLimitedError",
    "InternalServerError", "ComputeTimeoutError", "UnavailableError",
    "Page", "BoundingBox", "PriorVersion", "Plant", "ViewPose", "Registration", "PathLeg",
    "PathPlan", "Plan", "NBV", "Health", "Ready", "ViewSpaceSpec", "RowNBV", "RowPlan", "RowPlanPlant",
    "Scan", "ScanCamera", "Frame", "FramePose", "FrameIn", "FrameFusion", "Fusion", "PoseCorrection",
    "read_cloud", "write_cloud",
    "pose_to_matrix", "matrix_to_pose", "quaternion_to_matrix", "matrix_to_quaternion",
    "view_pose", "look_at_pose",
]
