"""Typed results of the SDK (frozen pydantic models) and the view-space argument.

These mirror the service's ``XPublic`` wire models field by field but are the SDK's own: the
SDK never imports the server's code (``tests/clients/test_models_match_openapi.py`` holds each
against its schema in ``openapi/openapi.json``). Unknown fields a newer server adds are ignored,
so an old client keeps working. Units are metres in the plant's world frame; orientations are quaternions
``(qx, qy, qz, qw)`` of the camera optical frame (z forward, x right, y down), camera -> world.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any, Generic, Iterable, Literal, Mapping, Sequence, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from typing_extensions import TypedDict  # pydantic needs this one before Python 3.12

from tpvp_client.poses import Pose7, pose_to_matrix, view_pose

__all__ = [
    "Page",
    "BoundingBox",
    "PriorVersion",
    "Plant",
    "ViewPose",
    "Registration",
    "PathLeg",
    "ArmView",
    "ArmLeg",
    "ArmReach",
    "ArmRoute",
    "PathPlan",
    "Plan",
    "NBV",
    "Health",
    "Ready",
    "ViewSpaceSpec",
    "RowPlanPlant",
    "RowPlan",
    "ScanCamera",
    "FramePose",
    "Frame",
    "FrameFusion",
    "PoseCorrection",
    "Fusion",
    "Scan",
    "FrameIn",
]

T = TypeVar("T")
PathMetric = Literal["euclidean", "sphere"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


class Page(_Model, Generic[T]):
    """One page of a list: ``data`` and the ``count`` of all items (not only this page)."""

    data: list[T]
    count: int

    def __iter__(self):  # type: ignore[override]
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


class BoundingBox(_Model):
    min: list[float]
    max: list[float]


class PriorVersion(_Model):
    """One stored version of a plant's prior model (the history is append-only)."""

    plant_id: str
    version: int
    etag: str = Field(description="Pass as ``if_match`` to replace exactly this version.")
    point_count: int
    bbox: BoundingBox
    sha256: str = Field(description="SHA-256 of the points as little-endian float64 (N, 3), C order.")
    label: str | None = None
    created_at: datetime
    cloud_url: str


class Plant(_Model):
    plant_id: str
    created_at: datetime
    updated_at: datetime
    latest_version: int
    prior: PriorVersion
    latest_registration_id: str | None = None
    latest_plan_id: str | None = None


class ViewPose(_Model):
    """A camera pose: ``id``, ``position`` (3,) metres, ``orientation`` (4,) ``qx, qy, qz, qw``."""

    id: str
    position: list[float]
    orientation: list[float]

    @property
    def pose(self) -> Pose7:
        """``(x, y, z, qx, qy, qz, qw)``, ROS ``geometry_msgs/Pose`` order."""
        return view_pose(self)

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) ``T_world_camera``."""
        return pose_to_matrix(self.pose)

    @classmethod
    def of(cls, view: Any) -> "ViewPose":
        """From anything with ``id``, ``position`` and ``orientation`` (e.g. ``tpvp.viewspace.View``)."""
        return cls(
            id=str(view.id),
            position=[float(v) for v in np.asarray(view.position, dtype=np.float64).reshape(3)],
            orientation=[float(v) for v in np.asarray(view.orientation, dtype=np.float64).reshape(4)],
        )


class Registration(_Model):
    """The prior of one version warped onto an observation (and inflated)."""

    id: str
    plant_id: str
    prior_version: int
    created_at: datetime
    chamfer_before: float = Field(description="Chamfer distance prior vs observation, metres.")
    chamfer_after: float = Field(description="Chamfer distance warped prior vs observation, metres.")
    iterations: int
    converged: bool = Field(description="True when the warp had stopped improving: a stopping test ended the "
                           "optimisation, or its budget ended with the best loss improved by less than "
                           "`registration.checks.converged_tolerance` (1 %) over the last outer iteration. "
                           "False: diverged, or still improving when the budget ended (the warp is usable; "
                           "`low_confidence` says whether to trust it).")
    low_confidence: bool
    message: str | None = None
    profile: str | None = None
    alignment: str | None = Field(default=None, description="Which alignment became the prior: "
                                  "'warp', 'rigid' or 'none'.")
    observation_points: int
    approximation_points: int
    approximation_url: str
    seconds: dict[str, float]
    plant_scale: float | None = Field(default=None, description="Plant scale s of the registration's lengths.")
    scan_id: str | None = Field(default=None, description="The scan whose fused frames were the observation.")
    confidence: float | None = Field(default=None, description="How far the aligned prior can be trusted, [0, 1]: "
                                     "the observation it explains, lowered where the prior is thicker than the "
                                     "observed surface (None for registrations stored before it was measured).")
    thickness: float | None = Field(default=None, description="The aligned prior's RMS offset from the observed "
                                    "surface, metres.")
    page_url: str | None = Field(default=None, description="The registration's 3D page as a signed link (None from "
                                 "the in-process backend).")


class PathLeg(_Model):
    source: str
    target: str
    cost: float


class ArmView(_Model):
    """One view of an arm's route: its joint targets (``joint_names`` order; radians, metres for
    a rail) and when the arm gets there."""

    id: str
    configuration: list[float]
    arrival_s: float


class ArmLeg(_Model):
    source: str | None = Field(description="The view the move starts at (None: the start configuration).")
    target: str
    seconds: float
    planner: str = Field(description="`straight` or `ompl` (planned around an obstacle).")
    waypoints: int


class ArmReach(_Model):
    counts: dict[str, int] = Field(description="Views per outcome: `reachable` and each reason.")
    ik_seconds: float
    check_seconds: float
    collision_checks: int
    cached: bool


class ArmRoute(_Model):
    """The arm's route: per view its joint targets and arrival time, and the scan's total time."""

    joint_names: list[str]
    views: list[ArmView]
    total_seconds: float
    path_length: float = Field(description="Distance the camera travels, metres.")
    legs: list[ArmLeg]
    order: Literal["joint", "euclidean"]
    method: str
    reachability: ArmReach
    unreachable: dict[str, str] = Field(description="Views the arm cannot take, with the reason.")


class PathPlan(_Model):
    """An ordered open path through views (``order`` starts at the start view when given)."""

    order: list[str]
    legs: list[PathLeg]
    total_cost: float = Field(description="Metres; seconds for an arm (metric `joint_time`).")
    metric: PathMetric | Literal["joint_time"]
    method: str
    optimal: bool
    arm: ArmRoute | None = Field(default=None, description="With a robot: the arm's route.")


class Plan(_Model):
    """One cycle's plan: the views to scan (in path order when asked for) and how it was found."""

    id: str
    plant_id: str
    prior_version: int
    registration_id: str | None = Field(description="The registration planned from.")
    created_at: datetime
    views: list[ViewPose]
    predicted_coverage: float = Field(description="Fraction of the visible surface voxels seen by the visited and "
                                      "chosen views, [0, 1]: 1 - uncovered_voxels / (surface_voxels - unseeable_voxels).")
    uncovered_voxels: int = Field(description="Visible surface voxels left unseen (0 with `nothing_to_plan`).")
    surface_voxels: int | None = Field(default=None, description="Every surface voxel of the approximation.")
    unseeable_voxels: int | None = Field(default=None, description="Surface voxels no visited or allowed view sees.")
    solver_status: str
    objective: float | None = None
    bound: float | None = None
    path: PathPlan | None = None
    arm: ArmRoute | None = Field(default=None, description="With a robot: the arm's route through `views`.")
    stage_seconds: dict[str, float]
    flags: list[str] = Field(default_factory=list)
    plant_scale: float | None = Field(default=None, description="Plant scale s of the plan's lengths.")
    replan_after: int | None = Field(default=None, description="Capture this many of the views (the first, in "
                                     "path order), then plan again with every scan; None: capture them all.")
    page_url: str | None = Field(default=None, description="The plan's 3D page as a signed link (None from the "
                                 "in-process backend).")

    @property
    def view_ids(self) -> list[str]:
        return [v.id for v in self.views]


class NBV(_Model):
    """The next best view and the gain of every unvisited candidate."""

    plant_id: str
    view: ViewPose
    gain: float
    gains: dict[str, float]
    method: str


class Health(_Model):
    status: Literal["ok"]


class Ready(_Model):
    status: Literal["ready", "not_ready"]
    database: bool
    workers: bool
    schema_version: int | None = None
    blob_store: bool = Field(default=False, description="The blob store of the clouds answers.")
    reason: str | None = Field(default=None, description="Why the service is not ready.")


class RowPlanPlant(_Model):
    """One plant of a row plan: the prior planned from and its predicted coverage."""

    plant_id: str
    prior_version: int
    position: list[float] = Field(description="Where the plant stands, metres.")
    coverage: float = Field(description="Predicted fraction of the plant's visible surface voxels seen, [0, 1].")
    voxels: int
    plant_scale: float


class RowPlan(_Model):
    """One cycle of a crop-row segment: the views to scan in path order, and per-plant coverage."""

    id: str
    created_at: datetime
    plants: list[RowPlanPlant]
    views: list[ViewPose]
    predicted_coverage: float = Field(description="Fraction of the whole row's surface voxels seen, [0, 1].")
    solver_status: str
    path_cost: float = Field(description="Euclidean path length from the current view, metres.")
    monotone: bool
    ignored_points: int
    stage_seconds: dict[str, float]
    flags: list[str] = Field(default_factory=list)
    replan_after: int | None = Field(default=None, description="Capture this many of the views (the first), "
                                     "then plan the row again with every scan; None: capture them all.")

    @property
    def view_ids(self) -> list[str]:
        return [v.id for v in self.views]

    @property
    def plant_coverage(self) -> dict[str, float]:
        """Plant id -> predicted coverage."""
        return {p.plant_id: p.coverage for p in self.plants}


class RowNBV(_Model):
    """The row's next-best view and the gain of every candidate neither visited nor forbidden."""

    plant_ids: list[str]
    prior_versions: dict[str, int] = Field(description="Plant id -> the prior version the gains came from.")
    view: ViewPose
    gain: float = Field(description="Sum over plants of the fraction of the plant's prior voxels not yet observed "
                        "that the view sees.")
    gains: dict[str, float]


class ScanCamera(_Model):
    """A scan's depth camera: pinhole intrinsics (pixels), plumb_bob distortion, range (metres)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    min_range: float
    max_range: float
    distortion: list[float]


class FramePose(_Model):
    """The optical frame's pose of a frame: ``position`` (3,) metres, ``orientation`` (4,)
    ``qx, qy, qz, qw`` (normalised, w >= 0)."""

    position: list[float]
    orientation: list[float]

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) ``T_world_camera``."""
        return pose_to_matrix((*self.position, *self.orientation))


class Frame(_Model):
    """One stored depth frame of a scan."""

    index: int = Field(description="0, 1, ... in upload order.")
    view_id: str | None = None
    width: int
    height: int
    valid_pixels: int = Field(description="Pixels with a depth within the camera's range.")
    pose: FramePose


class FrameFusion(_Model):
    """One frame's part in a fusion: its refined pose and the correction applied to it."""

    index: int
    view_id: str | None = None
    pose: ViewPose
    translation_mm: float
    rotation_deg: float
    fitness: float | None = None
    rmse_mm: float | None = None
    refined: bool
    points: int


class PoseCorrection(TypedDict):
    """The mean and the largest correction of a fusion's frame poses (a plain dict:
    ``fusion.pose_correction_mm["mean"]``)."""

    mean: float
    max: float


class Fusion(_Model):
    """A scan's fusion: one surface from its frames (``tpvp.fusion``), and where to download it."""

    scan_id: str
    frame_count: int = Field(description="Frames the fusion covers (the scan's first ones).")
    stale: bool = Field(default=False, description="Frames were added to the scan after this fusion.")
    points: int
    mesh_vertices: int
    mesh_triangles: int
    thickness_mm: float = Field(description="Residual thickness of the fused surface, mm.")
    plant_scale: float
    pose_correction_mm: PoseCorrection
    pose_correction_deg: PoseCorrection
    frames: list[FrameFusion]
    seconds: dict[str, float]
    flags: list[str] = Field(default_factory=list)
    created_at: datetime | None = None
    model_url: str
    mesh_url: str


class Scan(_Model):
    """One cycle's depth frames of one plant and their last fusion (None: never fused)."""

    id: str
    plant_id: str
    label: str | None = None
    created_at: datetime
    camera: ScanCamera
    depth_scale: float
    fusion_overrides: dict[str, Any] = Field(default_factory=dict)
    frame_count: int
    frames: list[Frame]
    fusion: Fusion | None = None

    @property
    def fused(self) -> bool:
        """Whether the scan has a fusion that covers all its frames."""
        return self.fusion is not None and not self.fusion.stale


@dataclass(frozen=True)
class FrameIn:
    """One frame to upload (:meth:`Client.add_frames`): ``depth`` is an (H, W) array (uint16
    times ``depth_scale`` metres per unit, or float32 / float64 metres) or the bytes of a 16-bit
    PNG or ``.npy`` file; ``position`` (3,) metres and ``orientation`` ``(qx, qy, qz, qw)`` of
    the camera's optical frame; ``camera`` (a preset name, a mapping of camera or CameraInfo
    fields) when not the scan's."""

    depth: Any
    position: Sequence[float]
    orientation: Sequence[float]
    view_id: str | None = None
    depth_scale: float | None = None
    camera: Any = None


class ViewSpaceSpec:
    """The view space a plan or NBV chooses from, as the service's ``view_space`` body.

    Build it with :meth:`preset` (the server builds the library's hemisphere/sphere),
    :meth:`box` / :meth:`shell` (the server samples a large reachable space, as
    ``tpvp.viewspace.box`` / ``shell`` with the same arguments) or :meth:`from_views` (explicit
    poses: what a robot can actually reach). A
    ``tpvp.viewspace.ViewSpace`` or a list of views may be passed wherever a spec is expected;
    it is sent as explicit views, so client and server use exactly the same poses and ids.
    """

    def __init__(self, body: dict[str, Any]) -> None:
        self.body = body

    @classmethod
    def preset(
        cls,
        name: Literal["hemisphere", "sphere"],
        *,
        n: int | None = None,
        radius: float | None = None,
        center: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> "ViewSpaceSpec":
        if name not in ("hemisphere", "sphere"):
            raise ValueError(f"name must be 'hemisphere' or 'sphere', got {name!r}")
        body: dict[str, Any] = {"preset": name, "center": [float(c) for c in center]}
        if n is not None:
            body["n"] = int(n)
        if radius is not None:
            body["radius"] = float(radius)
        return cls(body)

    @classmethod
    def box(cls, center: Sequence[float], size: Sequence[float], **options: Any) -> "ViewSpaceSpec":
        """Poisson-disk views in an oriented box; ``options``: ``n``, ``yaw_deg``, ``side``,
        ``target``, ``aim``, ``axis_z``, ``clearance``, ``bands`` (``(label, z_min, z_max)``
        tuples or dicts), ``seed`` (the service validates them)."""
        return cls._builder("box", center=center, size=size, **options)

    @classmethod
    def shell(cls, center: Sequence[float], inner_radius: float, outer_radius: float,
              **options: Any) -> "ViewSpaceSpec":
        """Poisson-disk views in a spherical shell; ``options`` as :meth:`box` without ``size``,
        ``yaw_deg`` and ``side``, plus ``min_elevation_deg`` and ``max_elevation_deg``."""
        return cls._builder("shell", center=center, inner_radius=float(inner_radius),
                            outer_radius=float(outer_radius), **options)

    @classmethod
    def _builder(cls, kind: str, **params: Any) -> "ViewSpaceSpec":
        body: dict[str, Any] = {"kind": kind}
        for name, value in params.items():
            if name == "bands":
                value = [dict(zip(("label", "z_min", "z_max"), b)) if not isinstance(b, Mapping) else dict(b)
                         for b in value]
            elif isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
                value = [float(v) for v in value]
            body[name] = value
        return cls({"builder": body})

    @classmethod
    def row(cls, *, width: float, height: Sequence[float], **options: Any) -> "ViewSpaceSpec":
        """Views around a crop-row segment, for :meth:`Client.plan_row` only: the server samples
        them in a box along the plants' positions (``tpvp.rows.row_view_space``), ``width``
        across the row, ``height = (z_min, z_max)``; ``options``: ``margin``, ``side``,
        ``aim_z``, ``n``, ``bands``, ``clearance`` (from every prior point), ``seed``."""
        body = cls._builder("row", width=float(width), height=height, **options).body["builder"]
        body.pop("kind")
        return cls({"row": body})

    @classmethod
    def from_views(
        cls,
        views: Iterable[Any],
        *,
        unreachable: Iterable[str] = (),
        costs: Mapping[str, float] | None = None,
    ) -> "ViewSpaceSpec":
        """Explicit views (``tpvp`` ``View`` or :class:`ViewPose`); ``unreachable`` ids are
        forbidden and ``costs`` adds a per-view cost."""
        forbidden = set(unreachable)
        costs = dict(costs or {})
        items = []
        for view in views:
            vp = view if isinstance(view, ViewPose) else ViewPose.of(view)
            item: dict[str, Any] = {"id": vp.id, "position": vp.position, "orientation": vp.orientation}
            if vp.id in forbidden:
                item["reachable"] = False
            if vp.id in costs:
                item["cost"] = float(costs[vp.id])
            items.append(item)
        if not items:
            raise ValueError("views must not be empty")
        return cls({"views": items})

    @classmethod
    def coerce(cls, value: Any) -> "ViewSpaceSpec":
        """A spec from a spec, a ``ViewSpace`` / list of views, or a raw ``view_space`` dict."""
        if isinstance(value, ViewSpaceSpec):
            return value
        if isinstance(value, Mapping):
            return cls(dict(value))
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise ValueError(
                "view_space must be a ViewSpaceSpec, a tpvp ViewSpace, a list of views or a dict"
            )
        return cls.from_views(value)

    def __repr__(self) -> str:
        if "preset" in self.body:
            return f"ViewSpaceSpec.preset({self.body['preset']!r}, ...)"
        if "row" in self.body:
            return f"ViewSpaceSpec.row(n={self.body['row'].get('n', 1000)}, ...)"
        if "builder" in self.body:
            return f"ViewSpaceSpec.{self.body['builder']['kind']}(n={self.body['builder'].get('n', 1000)}, ...)"
        return f"ViewSpaceSpec(<{len(self.body.get('views', []))} views>)"
