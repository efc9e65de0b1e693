"""Wire models of the planning service (HTTP request and response bodies).

One suffix per role, as in the FastAPI template: ``XCreate`` is received from a client,
``XPublic`` is returned, ``XsPublic(data, count)`` is a page of a list. Clients never set
server-owned fields (ids, versions, timestamps, hashes).

Units: metres in the plant's world frame (z up); orientations are quaternions x, y, z, w
(ROS ``geometry_msgs/Quaternion`` order) of the camera optical frame (z forward, x right, y down).
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, Strict, ValidationError, WithJsonSchema,
                      field_validator, model_validator, with_config)
from typing_extensions import TypedDict

from tpvp.arm.plan import ArmRequest
from tpvp.limits import MAX_BATCH_FRAMES, MAX_ROW_PLANTS_CEILING, MAX_VIEWS_CEILING
from tpvp.sim.camera import PRESETS as CAMERA_PRESETS
from tpvp.sim.camera import camera_from

#: Plant ids and view ids: a safe charset, so they are usable in URLs, file names and logs.
PLANT_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
VIEW_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._:-]{0,63}$"

#: Upper bounds that hold whatever the deployment's settings (settings may lower them).
MAX_VIEWS = MAX_VIEWS_CEILING
#: Largest version number, offset or count a request may carry (a 32-bit signed integer, as
#: stored); larger ones are 422, never an overflow in the database driver.
MAX_INT = 2**31 - 1

PlantId = Annotated[str, Field(pattern=PLANT_ID_PATTERN, description="Plant id: [A-Za-z0-9._-], 1-64 characters, starting alphanumeric.")]
ScanId = Annotated[str, Field(pattern=PLANT_ID_PATTERN, max_length=64, description="A scan of this plant (`scan_...`): "
                              "its fused frames are the observation (fused now when the scan has no current fusion).")]
ViewId = Annotated[str, Field(pattern=VIEW_ID_PATTERN, description="View id: [A-Za-z0-9._:-], 1-64 characters.")]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3, description="x, y, z in metres.")]
#: Components of a quaternion all within this of 0 make no rotation (refused).
ZERO_QUATERNION = 1e-9
Quat = Annotated[list[float], Field(min_length=4, max_length=4, description="Quaternion x, y, z, w; not all components 0.",
                                    json_schema_extra={"not": {"items": {"minimum": -ZERO_QUATERNION,
                                                                         "maximum": ZERO_QUATERNION}}})]
#: Header values the HTTP server's parser (h11) accepts: no NUL, vertical tab or form feed (a
#: request with one is refused before the app sees it).
HEADER_VALUE_PATTERN = r"^[^\x00\x0b\x0c]*$"
#: Labels are free text without NUL characters (databases cannot store those).
LABEL_PATTERN = r"^[^\x00]*$"
CloudFormat = Literal["npy", "ply", "pcd", "json"]
#: Base64 as the service decodes it (``base64.b64decode(..., validate=True)``): the standard
#: alphabet, padded, no line breaks; after whole 4-character groups the decoder also takes any
#: number of ``=``.
BASE64_PATTERN = r"^(?:(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)|(?:[A-Za-z0-9+/]{4})+=*)$"
BASE64_SCHEMA = {"format": "byte", "contentEncoding": "base64", "pattern": BASE64_PATTERN}
#: Schema keyword naming the deployment setting (``tpvp_service.core.config.Settings``) that
#: bounds a field: the served OpenAPI document replaces the field's ``maxItems`` (arrays) or
#: ``maximum`` (integers) by that setting's value (:func:`tpvp_service.api.public.apply_settings`),
#: so the document states the limit the server checks.
SETTING_BOUND = "x-setting-bound"


def bounded_by(setting: str) -> dict[str, Any]:
    """``json_schema_extra`` of a field whose bound is the deployment's ``setting``."""
    return {SETTING_BOUND: setting}

PathMetric = Literal["euclidean", "sphere"]


class _ArmRequestSchema:
    """A request's robot arm is taken as a plain JSON object and described by the library's
    ``ArmRequest`` schema; the planning handlers check it (422 ``invalid_robot`` naming the
    field, not ``validation_error``: a unit quaternion or a rail's lower < upper is no schema
    rule) before any work."""

    def __get_pydantic_core_schema__(self, source, handler):  # noqa: ANN001 - pydantic's hook
        from pydantic_core import core_schema

        return core_schema.dict_schema(core_schema.str_schema(), core_schema.any_schema())

    def __get_pydantic_json_schema__(self, schema, handler):  # noqa: ANN001 - pydantic's hook
        return handler(ArmRequest.__pydantic_core_schema__)


RobotSpec = Annotated[dict[str, Any], _ArmRequestSchema()]


def _json_integer(value: Any) -> Any:
    """A JSON Schema integer: an int or an integral float (``5.0``), never a bool or a string."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError("must be an integer")
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError("must be an integer")
        return int(value)
    return value


def json_int(ge: int, le: int):  # noqa: ANN201 - an Annotated type
    """An integer field of a received body in ``[ge, le]`` (the received models are otherwise strict)."""
    return Annotated[int, Field(ge=ge, le=le), Strict(False), BeforeValidator(_json_integer)]


class _Strict(BaseModel):
    """A received body: no unknown fields, and JSON types as the schema states them (no `true`
    for a number, no `"1.5"` for a float)."""

    model_config = ConfigDict(extra="forbid", strict=True)


def _exactly_one(*groups: list[str]):  # noqa: ANN202 - a pydantic json_schema_extra callable
    """JSON schema: exactly one of the field ``groups`` is present (the models' "exactly one of"
    validators, written in the contract too). The schema is a ``oneOf`` of whole object schemas,
    one per group, titled ``<Model>By<Field>``: each requires its group's fields and has no
    property of the other groups' first fields (``additionalProperties: false``), so the branches
    exclude each other without ``not``, which client generators cannot read, and a generator
    that draws from one branch alone still draws valid bodies. Optional fields of these groups
    are not nullable in the schema: leave a field out instead of sending null."""

    def extra(schema: dict[str, Any]) -> None:
        properties, required = schema.pop("properties"), list(schema.pop("required", []))
        for key in ("type", "additionalProperties"):
            schema.pop(key, None)
        title = schema.get("title", "")

        def branch(group: list[str]) -> dict[str, Any]:
            excluded = {g[0] for g in groups if g is not group}
            head = "".join(part.capitalize() for part in group[0].split("_"))
            return {"title": f"{title}By{head}", "type": "object",
                    "properties": {k: _without_null_default(v) for k, v in properties.items() if k not in excluded},
                    "required": [*required, *group], "additionalProperties": False}

        schema["oneOf"] = [branch(group) for group in groups]

    return extra


def _without_null_default(schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` without a ``default`` of null that it does not allow (a field left out)."""
    nullable = schema.get("type") == "null" or any(b.get("type") == "null" for b in schema.get("anyOf", ()))
    if "default" in schema and schema["default"] is None and not nullable:
        return {k: v for k, v in schema.items() if k != "default"}
    return schema


def _finite(values: list[float], name: str) -> list[float]:
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must contain only finite numbers (no NaN or Inf)")
    return values


# One named schema (not an inline object in every body that carries it), so client generators
# make one class of it.
@with_config(ConfigDict(extra="allow"))
class ConfigOverrides(TypedDict):
    """Partial overrides of a config, section -> field -> value, validated by the server (an
    unknown or out-of-bounds setting is 422 `invalid_input`)."""


# --------------------------------------------------------------------------------------------
# Errors


class ErrorPublic(BaseModel):
    """Every error response: a machine-readable ``code`` and a human ``message``."""

    code: str = Field(description="Stable machine-readable error code, e.g. `plant_not_found`.")
    message: str = Field(description="Human-readable explanation.")
    details: Any | None = Field(default=None, description="Extra structured data (validation errors ...).")


# --------------------------------------------------------------------------------------------
# Point clouds


class CloudCreate(_Strict):
    """A point cloud inside a JSON body: either ``points`` or base64 ``data`` in ``format``.

    JSON points suit small clouds; large clouds are cheaper as binary bodies (``.npy``).
    """

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_exactly_one(["points"], ["data", "format"]))

    points: list[Vec3] = Field(default=None, min_length=1, json_schema_extra=bounded_by("max_json_points"),
                               description="(N, 3) points in metres, at most `TPVP_MAX_JSON_POINTS` (422 "
                               "`too_many_points`; larger clouds go as base64 `data` or a binary body).")
    data: str = Field(default=None, min_length=1, json_schema_extra=BASE64_SCHEMA,
                      description="Base64 of a binary cloud file (npy, ply or pcd).")
    format: Literal["npy", "ply", "pcd"] = Field(default=None, description="Format of `data` (required with it).")

    @model_validator(mode="after")
    def _one_source(self) -> "CloudCreate":
        if (self.points is None) == (self.data is None):
            raise ValueError("give exactly one of `points` or `data`")
        if self.data is not None and self.format is None:
            raise ValueError("`format` is required with `data`")
        if self.points is not None:
            for p in self.points:
                _finite(p, "points")
        return self


class PriorCreate(_Strict):
    """JSON body of ``PUT /v1/plants/{plant_id}/prior`` (small clouds; binary bodies also work):
    the prior's ``points``, or a ``scan_id`` whose fused model becomes the prior."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_exactly_one(["points"], ["scan_id"]))

    points: list[Vec3] = Field(default=None, min_length=1, json_schema_extra=bounded_by("max_json_points"),
                               description="(N, 3) prior model points in metres, at most `TPVP_MAX_JSON_POINTS` "
                               "(422 `too_many_points`; larger clouds go as a binary body).")
    scan_id: ScanId = Field(default=None, description="A scan of this plant whose fused model becomes the prior "
                            "(fused now when it has no current fusion): how a first cycle creates the plant.")
    label: str | None = Field(default=None, max_length=128, pattern=LABEL_PATTERN, description="Client label, e.g. a "
                              "cycle number or date (default with `scan_id`: the scan's label).")

    @model_validator(mode="after")
    def _one_source(self) -> "PriorCreate":
        if (self.points is None) == (self.scan_id is None):
            raise ValueError("give exactly one of `points` or `scan_id`")
        for p in self.points or ():
            _finite(p, "points")
        return self


class BoundingBox(BaseModel):
    min: Vec3
    max: Vec3


class PriorVersionPublic(BaseModel):
    """One stored version of a plant's prior model (the history is append-only)."""

    plant_id: str
    version: int = Field(description="1, 2, ... in creation order.")
    etag: str = Field(description="Entity tag of this version, as in the `ETag` header.")
    point_count: int
    bbox: BoundingBox
    sha256: str = Field(description="SHA-256 of the points as little-endian float64 (N, 3), C order.")
    label: str | None = None
    created_at: datetime
    cloud_url: str = Field(description="Where to download this version's cloud (`?format=npy|ply|pcd|json`).")


class PriorVersionsPublic(BaseModel):
    data: list[PriorVersionPublic]
    count: int = Field(description="Total number of versions (not only this page).")


class PlantPublic(BaseModel):
    plant_id: str
    created_at: datetime
    updated_at: datetime
    latest_version: int
    prior: PriorVersionPublic = Field(description="The latest prior version.")
    latest_registration_id: str | None = None
    latest_plan_id: str | None = None


class PlantsPublic(BaseModel):
    data: list[PlantPublic]
    count: int = Field(description="Total number of plants of the tenant (not only this page).")


class PointsPublic(BaseModel):
    """A cloud as JSON (``?format=json`` downloads)."""

    points: list[list[float]]
    count: int


# --------------------------------------------------------------------------------------------
# Views and view spaces


class ViewCreate(_Strict):
    """A candidate camera pose."""

    id: ViewId
    position: Vec3
    orientation: Quat = Field(description="Camera-to-world rotation, a unit quaternion x, y, z, w (norm within 1e-3 of 1, "
                              "then normalised; any other norm is 422 `invalid_orientation`).")
    reachable: bool = Field(default=True, description="False forbids the view (the arm cannot reach it).")
    cost: float | None = Field(default=None, gt=0.0, le=1e6, description="Cost of using this view in the set cover (default 1; e.g. seconds to reach it).")

    @field_validator("position", "orientation")
    @classmethod
    def _check(cls, v: list[float]) -> list[float]:
        return _finite(v, "position/orientation")

    @field_validator("orientation")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        if all(abs(x) <= ZERO_QUATERNION for x in v):
            raise ValueError(f"orientation must be a non-zero quaternion (some |component| > {ZERO_QUATERNION:g})")
        return v


class HeightBandCreate(_Strict):
    """A height band ``z_min <= z < z_max`` (world z, metres), sampled on its own."""

    label: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,31}$", description="Band label; prefixes its views' ids (`<label>:<k>`).")]
    z_min: float
    z_max: float

    @model_validator(mode="after")
    def _order(self) -> "HeightBandCreate":
        # z_max > z_min is checked by the library with the request (422 `invalid_input`): the
        # schema cannot state a rule across two fields
        _finite([self.z_min, self.z_max], "z_min/z_max")
        return self


class _SampledBuilder(_Strict):
    """Options both Poisson-disk builders share (see `tpvp.viewspace.shell`)."""

    n: json_int(1, MAX_VIEWS) = Field(default=1000, json_schema_extra=bounded_by("max_views"),
                                      description="Number of views sampled.")
    target: Vec3 | None = Field(default=None, description="The plant's centroid the views look at (default: the builder's centre).")
    aim: Literal["centroid", "axis"] = Field(default="centroid", description="Look at the centroid, or at the nearest point of the plant's vertical axis.")
    axis_z: list[float] | None = Field(default=None, min_length=2, max_length=2, description="Bottom and top z of the plant's vertical axis, metres.")
    clearance: float = Field(default=0.0, ge=0.0, le=10.0, description="Minimum distance of a view from the axis segment (or the target), metres.")
    bands: list[HeightBandCreate] = Field(default_factory=list, max_length=16, description="Height bands, each sampled on its own with a share of `n` by volume; labels unique (422 `invalid_input` otherwise).")
    seed: json_int(0, MAX_INT) = Field(default=0, description="Seed of the sample: the same body gives the same views and ids.")

    @model_validator(mode="after")
    def _check_sampled(self) -> "_SampledBuilder":
        for name in ("target", "axis_z"):
            value = getattr(self, name)
            if value is not None:
                _finite(value, name)
        # unique band labels are checked by the library (422 `invalid_input`): the schema
        # cannot state uniqueness by one field of the items
        return self

    def params(self) -> dict[str, Any]:
        """Keyword arguments of ``tpvp.viewspace.build``."""
        return self.model_dump(exclude={"kind"})


class BoxBuilderCreate(_SampledBuilder):
    """Poisson-disk positions in an oriented box (a crop row's reachable space)."""

    kind: Literal["box"]
    center: Vec3
    size: Vec3 = Field(description="Box edges along its x (the row), y (across) and z axes, metres.")
    yaw_deg: float = Field(default=0.0, ge=-360.0, le=360.0, description="Turn of the box about world z, degrees.")
    side: Literal["both", "left", "right"] = Field(default="both", description="Both halves across the row, or only local y > 0 (`left`) / y < 0 (`right`).")

    @field_validator("center", "size")
    @classmethod
    def _finite_vec(cls, v: list[float]) -> list[float]:
        return _finite(v, "center/size")


class ShellBuilderCreate(_SampledBuilder):
    """Poisson-disk positions in a spherical shell."""

    kind: Literal["shell"]
    center: Vec3
    inner_radius: float = Field(ge=0.0, le=10.0, description="Inner radius, metres.")
    outer_radius: float = Field(gt=0.0, le=10.0, description="Outer radius, metres.")
    min_elevation_deg: float = Field(default=-90.0, ge=-90.0, le=90.0)
    max_elevation_deg: float = Field(default=90.0, ge=-90.0, le=90.0)

    @field_validator("center")
    @classmethod
    def _finite_vec(cls, v: list[float]) -> list[float]:
        return _finite(v, "center")


ViewSpaceBuilder = Annotated[BoxBuilderCreate | ShellBuilderCreate, Field(discriminator="kind")]


class ViewSpaceCreate(_Strict):
    """A view space: a preset (``hemisphere``/``sphere`` with ``n``, ``center``, ``radius``),
    explicit ``views``, or a Poisson-disk ``builder`` (``{"kind": "box" | "shell", ...}``)."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_exactly_one(["preset"], ["views"], ["builder"]))

    preset: Literal["hemisphere", "sphere"] = Field(default=None, description="A built-in view space.")
    n: json_int(1, MAX_VIEWS) | None = Field(default=None, json_schema_extra=bounded_by("max_views"),
                                             description="Number of views of the preset (library default when omitted).")
    center: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    radius: float | None = Field(default=None, gt=0.0, le=10.0, description="Sphere radius in metres (library default when omitted).")
    views: list[ViewCreate] = Field(default=None, min_length=1, max_length=MAX_VIEWS, json_schema_extra=bounded_by("max_views"),
                                    description="Explicit candidate views.")
    builder: ViewSpaceBuilder = Field(default=None, description="A Poisson-disk box or shell sampled by the server.")

    @model_validator(mode="after")
    def _one_source(self) -> "ViewSpaceCreate":
        if sum(x is not None for x in (self.preset, self.views, self.builder)) != 1:
            raise ValueError("give exactly one of `preset`, `views` or `builder`")
        _finite(self.center, "center")
        return self


class ViewPublic(BaseModel):
    id: str
    position: list[float]
    orientation: list[float] = Field(description="Quaternion x, y, z, w.")


# --------------------------------------------------------------------------------------------
# Camera


class CameraCreate(_Strict):
    """A depth camera: pinhole intrinsics in pixels, plumb_bob distortion, depth range in metres."""

    width: json_int(1, 65535) = Field(description="Image width, pixels.")
    height: json_int(1, 65535) = Field(description="Image height, pixels.")
    fx: float = Field(gt=0, description="Focal length x, pixels.")
    fy: float = Field(gt=0, description="Focal length y, pixels.")
    cx: float = Field(description="Principal point x, pixels.")
    cy: float = Field(description="Principal point y, pixels.")
    min_range: float = Field(default=0.0, ge=0, description="Nearest depth the camera measures, metres.")
    max_range: float = Field(gt=0, description="Farthest depth the camera measures, metres (> min_range: "
                             "checked with the request, 422 `invalid_input` naming `camera.min_range`).")
    distortion: list[float] | None = Field(
        default=None, min_length=5, max_length=5,
        description="plumb_bob coefficients k1, k2, p1, p2, k3 (none: no distortion).")


CameraPreset = Literal[tuple(CAMERA_PRESETS)]  # type: ignore[valid-type]


def _camera(value: Any) -> Any:
    """A preset name is checked against the library's presets; a full model is left to the schema's
    checks (those across fields, such as min_range < max_range, are the library's, with the request)."""
    if value is None or isinstance(value, CameraCreate):
        return value
    if isinstance(value, str):
        camera_from(value)  # ValueError naming the presets
        return value
    if isinstance(value, dict):
        try:  # one model, so the message names the field (not the union's branches)
            return CameraCreate.model_validate(value)
        except ValidationError as exc:
            error = exc.errors()[0]
            raise ValueError(f"camera.{'.'.join(map(str, error['loc']))}: {error['msg']}") from None
    raise ValueError("camera must be a preset name or a camera object")


#: ``camera`` of the requests that compute visibility: a preset name or the full model.
CameraSpec = Annotated[
    CameraPreset | CameraCreate | None, BeforeValidator(_camera),
    Field(default=None, description="Camera of the visibility computation: a preset "
          f"({', '.join(CAMERA_PRESETS)}; default `paper`, the simulator's) or the full model."),
]


def library_camera(spec: "str | CameraCreate | None"):
    """The library's camera of a request's ``camera`` (None: the default)."""
    if spec is None or isinstance(spec, str):
        return camera_from(spec)
    return camera_from(spec.model_dump())


# --------------------------------------------------------------------------------------------
# Registration


class RegistrationCreate(_Strict):
    """JSON body of ``POST /v1/plants/{plant_id}/register`` (binary observation bodies also work):
    the ``observation``, or a ``scan_id`` whose fused frames are the observation."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_exactly_one(["observation"], ["scan_id"]))

    observation: CloudCreate = Field(default=None, description="This cycle's observation (the scans so far), metres.")
    scan_id: ScanId = Field(default=None)
    prior_version: json_int(1, MAX_INT) | None = Field(default=None, description="Prior version to register (latest when omitted).")
    config: ConfigOverrides | None = Field(default=None, description="Partial overrides of the planner config's `registration` and `inflation` sections.")

    @model_validator(mode="after")
    def _one_source(self) -> "RegistrationCreate":
        if (self.observation is None) == (self.scan_id is None):
            raise ValueError("give exactly one of `observation` or `scan_id`")
        return self


class RegistrationPublic(BaseModel):
    id: str
    plant_id: str
    prior_version: int
    created_at: datetime
    chamfer_before: float = Field(description="Chamfer distance prior vs observation before warping, metres.")
    chamfer_after: float = Field(description="Chamfer distance warped prior vs observation, metres.")
    iterations: int
    converged: bool = Field(description="True when the warp had stopped improving: a stopping test ended the "
                           "optimisation, or its budget ended with the best loss improved by less than "
                           "`registration.checks.converged_tolerance` (1 %) over the last outer iteration. "
                           "False: diverged, or still improving when the budget ended (the warp is usable; "
                           "`low_confidence` says whether to trust it).")
    low_confidence: bool
    message: str | None = None
    profile: str | None = Field(default=None, description="Registration profile used.")
    alignment: str | None = Field(default=None, description="Which alignment became the prior: `warp` "
                                  "(the non-rigid registration), `rigid` (rigid ICP) or `none` (the prior "
                                  "unchanged), chosen by how close each lies to the observation.")
    observation_points: int
    approximation_points: int
    approximation_url: str = Field(description="Download of the inflated approximation cloud.")
    seconds: dict[str, float] = Field(description="Timings: `registration`, `inflation`, `total`.")
    plant_scale: float | None = Field(default=None, description="Plant scale s the registration's lengths were multiplied by.")
    scan_id: str | None = Field(default=None, description="The scan whose fused frames were the observation.")
    confidence: float | None = Field(default=None, description="How far the aligned prior can be trusted, in [0, 1]: the "
                                     "fraction of the observation it explains, lowered where the prior is thicker than "
                                     "the observed surface (a ghosted prior); below 0.25 `low_confidence` is set. Null "
                                     "for registrations stored before it was measured.")
    thickness: float | None = Field(default=None, description="The aligned prior's RMS offset from the observed "
                                    "surface where the observation saw it, metres.")
    page_url: str | None = Field(default=None, description="The registration's 3D page as a signed link: opens in a "
                                 "browser without the API key until `TPVP_PAGE_LINK_TTL_S` passes or the key that "
                                 "asked for it is revoked; every answer signs a fresh one.")


class RegistrationsPublic(BaseModel):
    data: list[RegistrationPublic]
    count: int


# --------------------------------------------------------------------------------------------
# Path


class PathLegPublic(BaseModel):
    source: str = Field(description="View id the leg starts at.")
    target: str = Field(description="View id the leg ends at.")
    cost: float


class ArmViewPublic(BaseModel):
    id: str
    configuration: list[float] = Field(description="Joint targets, radians (metres for a rail), in `joint_names` order.")
    arrival_s: float = Field(description="Seconds from the start at which the arm reaches the view.")


class ArmLegPublic(BaseModel):
    source: str | None = Field(description="View id the move starts at (null: the start configuration).")
    target: str
    seconds: float
    planner: str = Field(description="`straight` (a straight joint-space move) or `ompl` (planned around an obstacle).")
    waypoints: int = Field(description="Joint-space waypoints of the move, both ends included.")


class ArmReachPublic(BaseModel):
    counts: dict[str, int] = Field(description="Views per outcome: `reachable`, `no_ik`, `joint_limits`, "
                                   "`self_collision`, `environment_collision`, `line_of_sight`.")
    ik_seconds: float
    check_seconds: float
    collision_checks: int
    cached: bool = Field(description="The reachability came from the cache (same robot, environment and views).")


class ArmPublic(BaseModel):
    """The arm's route: per view its joint targets and arrival time, and the scan's total time."""

    joint_names: list[str]
    views: list[ArmViewPublic]
    total_seconds: float = Field(description="Time of the whole route, seconds.")
    path_length: float = Field(description="Distance the camera travels along the moves, metres.")
    legs: list[ArmLegPublic]
    order: Literal["joint", "euclidean"]
    method: str
    reachability: ArmReachPublic
    unreachable: dict[str, str] = Field(description="Views the arm cannot take, with the reason.")


class PathPublic(BaseModel):
    order: list[str] = Field(description="View ids in visiting order (starting at `start` when given).")
    legs: list[PathLegPublic]
    total_cost: float = Field(description="Metres; seconds with `robot` (metric `joint_time`).")
    metric: PathMetric | Literal["joint_time"]
    method: str = Field(description="Solver used, e.g. `held_karp` or `routing`.")
    optimal: bool
    arm: ArmPublic | None = Field(default=None, description="With `robot`: the arm's route.")


class PathCreate(_Strict):
    """``POST /v1/path``: order views into a short open path from ``start``."""

    views: list[ViewCreate] = Field(min_length=1, max_length=MAX_VIEWS, json_schema_extra=bounded_by("max_views"),
                                    description="Views with unique ids (422 `invalid_views` otherwise).")
    start: ViewId | None = Field(default=None, description="Id (among `views`; 422 `invalid_views` otherwise) of the view the path starts at.")
    metric: PathMetric = "euclidean"
    center: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0], description="Sphere centre for the `sphere` metric.")
    radius: float | None = Field(default=None, gt=0.0, le=10.0, description="Sphere radius for the `sphere` metric.")
    robot: RobotSpec | None = Field(default=None, description="Order the views for this arm: joint-space time, "
                                     "IK branches chosen, moves collision free (422 `unreachable_views` for a view "
                                     "it cannot take). The line of sight aims at `center`.")



# --------------------------------------------------------------------------------------------
# Plan


class PlanCreate(_Strict):
    """``POST /v1/plants/{plant_id}/plan``: one planning cycle."""

    view_space: ViewSpaceCreate
    visited: list[ViewId] = Field(default_factory=list, max_length=MAX_VIEWS, description="Views already captured.")
    current_view: ViewId | None = Field(default=None, description="Where the camera is now (path start; default the last visited view).")
    forbidden: list[ViewId] = Field(default_factory=list, max_length=MAX_VIEWS, description="Unreachable view ids (besides views with `reachable: false`).")
    model_config = ConfigDict(extra="forbid", strict=True,
                              json_schema_extra=_exactly_one(["registration_id"], ["observation"], ["scan_id"]))

    registration_id: str = Field(default=None, pattern=PLANT_ID_PATTERN, description="A registration of this plant to plan from.")
    observation: CloudCreate = Field(default=None, description="Inline observation (registered first) instead of `registration_id`.")
    scan_id: ScanId = Field(default=None, description="A scan of this plant whose fused frames are the observation "
                            "(registered first, like `observation`).")
    prior_version: json_int(1, MAX_INT) | None = Field(default=None, description="With `observation` or `scan_id`: prior version (latest when omitted).")
    config: ConfigOverrides | None = Field(default=None, description="Partial overrides merged onto the planner config (validated, bounded).")
    include_path: bool = Field(default=False, description="Also return the path (order, legs, cost) through the chosen views.")
    path_metric: PathMetric | None = Field(default=None, description="Movement metric of the path (library default `sphere`).")
    camera: CameraSpec = None
    robot: RobotSpec | None = Field(default=None, description="Plan for this arm: only the views it reaches "
                                     "(inverse kinematics, joint limits, collisions, line of sight), in its "
                                     "joint-space route order, with joint targets and arrival times under `arm`.")

    @model_validator(mode="after")
    def _one_source(self) -> "PlanCreate":
        if sum(x is not None for x in (self.registration_id, self.observation, self.scan_id)) != 1:
            raise ValueError("give exactly one of `registration_id`, `observation` or `scan_id`")
        return self


class PlanPublic(BaseModel):
    id: str
    plant_id: str
    prior_version: int
    registration_id: str | None = Field(description="The registration planned from (stored when the plan registered an inline observation).")
    created_at: datetime
    views: list[ViewPublic] = Field(description="Chosen views (in path order when `include_path`); empty, with the flag "
                                    "`nothing_to_plan`, when the visited views already see the whole approximation.")
    predicted_coverage: float = Field(description="Fraction of the visible surface voxels (those some visited or allowed "
                                      "view sees) that the visited and chosen views see, in [0, 1]: "
                                      "1 - uncovered_voxels / (surface_voxels - unseeable_voxels).")
    uncovered_voxels: int = Field(description="Visible surface voxels the visited and chosen views leave unseen (left out "
                                  "by a coverage target below 1); 0 with `nothing_to_plan`.")
    surface_voxels: int | None = Field(default=None, description="Every surface voxel of the approximation (null in plans "
                                       "stored before it was reported).")
    unseeable_voxels: int | None = Field(default=None, description="Surface voxels no visited or allowed view sees "
                                         "(occluded, outside every view, or seen only by forbidden views); in no "
                                         "coverage figure.")
    solver_status: str = Field(description="Set-cover solver status: `optimal`, `feasible`, `greedy` or `trivial`.")
    objective: float | None = None
    bound: float | None = None
    path: PathPublic | None = None
    arm: ArmPublic | None = Field(default=None, description="With `robot`: the arm's route through `views`.")
    stage_seconds: dict[str, float]
    flags: list[str] = Field(default_factory=list)
    plant_scale: float | None = Field(default=None, description="Plant scale s the plan's lengths were multiplied by (paper's lengths x s).")
    replan_after: int | None = Field(default=None, description="With `config.replan_fraction` (profile `closed_loop`): capture this many of "
                                     "`views` (the first, in path order), then plan again with every scan; null: capture them all.")
    page_url: str | None = Field(default=None, description="The plan's 3D page as a signed link: opens in a browser "
                                 "without the API key until `TPVP_PAGE_LINK_TTL_S` passes or the key that asked for "
                                 "it is revoked; every answer signs a fresh one.")


class PlansPublic(BaseModel):
    data: list[PlanPublic]
    count: int


# --------------------------------------------------------------------------------------------
# Next best view


class NBVCreate(_Strict):
    """``POST /v1/plants/{plant_id}/nbv``: pick one next view, from an ``observation`` or a scan's
    fused frames (``scan_id``)."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_exactly_one(["observation"], ["scan_id"]))

    view_space: ViewSpaceCreate
    visited: list[ViewId] = Field(default_factory=list, max_length=MAX_VIEWS)
    forbidden: list[ViewId] = Field(default_factory=list, max_length=MAX_VIEWS, description="Unreachable view ids "
                                    "(never chosen), besides the view space's own unreachable views.")
    observation: CloudCreate = Field(default=None, description="What the visited views observed, metres.")
    scan_id: ScanId = Field(default=None)
    method: Literal["prior_guided", "information_gain"] = "prior_guided"
    camera: CameraSpec = None
    plant_scale: Literal["auto"] | Annotated[float, Field(gt=0, allow_inf_nan=False)] = Field(
        default="auto", description="Plant scale of the NBV's voxels: a number or `auto` (the prior's radius / 0.12 m; "
        "information_gain: the observation's x 1.25).")

    @model_validator(mode="after")
    def _one_source(self) -> "NBVCreate":
        if (self.observation is None) == (self.scan_id is None):
            raise ValueError("give exactly one of `observation` or `scan_id`")
        return self


class NBVPublic(BaseModel):
    plant_id: str
    view: ViewPublic
    gain: float
    gains: dict[str, float] = Field(description="Gain of every unvisited candidate view.")
    method: str


# --------------------------------------------------------------------------------------------
# Health


class HealthPublic(BaseModel):
    status: Literal["ok"]


class ReadyPublic(BaseModel):
    status: Literal["ready", "not_ready"]
    database: bool
    workers: bool
    schema_version: int | None = None
    blob_store: bool = Field(default=False, description="The blob store of the clouds answers.")
    reason: str | None = Field(default=None, description="Why the service is not ready.")


# --------------------------------------------------------------------------------------------
# Crop rows

#: Most plants of one row plan whatever the deployment's settings (``TPVP_MAX_ROW_PLANTS`` is
#: at most this).
MAX_ROW_PLANTS = MAX_ROW_PLANTS_CEILING


class RowPlantCreate(_Strict):
    """One plant of a row: a stored plant of the caller (its latest prior is planned from)."""

    id: PlantId
    position: Vec3 | None = Field(default=None, description="Where the plant stands (its stem's base), metres; "
                                  "default: its latest prior's centroid in x and y and its lowest point in z.")

    @field_validator("position")
    @classmethod
    def _finite_position(cls, v: list[float] | None) -> list[float] | None:
        return v if v is None else _finite(v, "position")


class RowViewSpaceCreate(_Strict):
    """Candidate views around the row segment (``tpvp.rows.row_view_space``): Poisson-disk
    positions in a box along the plants' positions, each looking across the row at the nearest
    point of the row's centre line."""

    width: float = Field(gt=0.0, le=10.0, description="The box's edge across the row, metres.")
    height: list[float] = Field(min_length=2, max_length=2, description="World heights z_min, z_max of the box "
                                "(z_min < z_max: checked with the request, 422 `invalid_input`).")
    margin: float = Field(default=0.0, ge=0.0, le=10.0, description="Extra length beyond each end plant, metres "
                          "(> 0 for a row of one plant).")
    side: Literal["both", "left", "right"] = Field(default="both", description="Both sides of the row, or one.")
    aim_z: list[float] | None = Field(default=None, min_length=2, max_length=2, description="Heights of the "
                                      "centre line the views look at (default `height`).")
    n: json_int(1, MAX_VIEWS) = Field(default=1000, json_schema_extra=bounded_by("max_views"),
                                      description="Number of views sampled.")
    bands: list[HeightBandCreate] = Field(default_factory=list, max_length=16, description="Height bands, each "
                                          "sampled on its own; labels unique (422 `invalid_input` otherwise).")
    clearance: float = Field(default=0.0, ge=0.0, le=10.0, description="Minimum distance of a view from every "
                             "prior point of the row, metres.")
    seed: json_int(0, MAX_INT) = Field(default=0, description="Seed of the sample.")

    @model_validator(mode="after")
    def _check_row_space(self) -> "RowViewSpaceCreate":
        _finite(self.height, "height")
        if self.aim_z is not None:
            _finite(self.aim_z, "aim_z")
        return self


class _RowInputs(_Strict):
    """What every row request holds: the plants, the row observation and the candidate views."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_exactly_one(["view_space"], ["row_view_space"]))

    plants: list[RowPlantCreate] = Field(min_length=1, max_length=MAX_ROW_PLANTS, json_schema_extra=bounded_by("max_row_plants"),
                                         description="The row's plants, ids unique (422 `invalid_plants`), at most `TPVP_MAX_ROW_PLANTS` (422 `too_many_plants`).")
    observation: CloudCreate = Field(description="This cycle's fused scans of the whole row segment, metres.")
    view_space: ViewSpaceCreate = Field(default=None, description="Candidate views: a preset, explicit views or a builder.")
    row_view_space: RowViewSpaceCreate = Field(default=None, description="Candidate views around the row (built "
                                               "from the plants' positions and priors).")
    visited: list[ViewId] = Field(default_factory=list, max_length=MAX_VIEWS, description="Views already captured.")

    @model_validator(mode="after")
    def _one_space(self):
        if (self.view_space is None) == (self.row_view_space is None):
            raise ValueError("give exactly one of `view_space` or `row_view_space`")
        return self


class RowNBVCreate(_RowInputs):
    """``POST /v1/rows/nbv``: the row's next-best view, prior-guided over every plant's latest prior."""

    forbidden: list[ViewId] = Field(default_factory=list, max_length=MAX_VIEWS, description="Unreachable view ids "
                                    "(never chosen).")
    camera: CameraSpec = None


class RowNBVPublic(BaseModel):
    plant_ids: list[str] = Field(description="The row's plants, in the request's order.")
    prior_versions: dict[str, int] = Field(description="The prior version of every plant the gains were computed from.")
    view: ViewPublic
    gain: float = Field(description="The view's gain: the sum over plants of the fraction of that plant's prior "
                        "voxels that are not yet observed and that the view sees.")
    gains: dict[str, float] = Field(description="Gain of every candidate view neither visited nor forbidden.")


class RowPlanCreate(_RowInputs):
    """``POST /v1/rows/plan``: one cycle of a crop-row segment, every plant planned at once."""

    current_view: ViewId | None = Field(default=None, description="Where the camera is now (path start; default the last visited view).")
    forbidden: list[ViewId] = Field(default_factory=list, max_length=MAX_VIEWS, description="Unreachable view ids.")
    config: ConfigOverrides | None = Field(default=None, description="Partial overrides of the planner config (validated, bounded).")
    target_coverage: float | None = Field(default=None, gt=0.0, le=1.0, description="Each plant's coverage target, a "
                                          "fraction of its coverable surface voxels (library default 0.998; without it "
                                          "`config.setcover.target_coverage`, when given, is every plant's).")
    split_distance: float | None = Field(default=None, gt=0.0, le=1.0, description="Observed points farther than this "
                                         "from every prior belong to no plant, metres at plant scale 1 (library default 0.03).")
    overlap_distance: float | None = Field(default=None, ge=0.0, le=1.0, description="Priors closer than this overlap "
                                           "and are refused, metres at plant scale 1 (library default 0.004).")
    monotone: bool = Field(default=False, description="Order the views along the row axis (a rail robot moving one way) "
                           "instead of the shortest Euclidean path.")
    camera: CameraSpec = None


class RowPlantPublic(BaseModel):
    plant_id: str
    prior_version: int = Field(description="The prior version planned from (the plant's latest).")
    position: list[float] = Field(description="Where the plant stands, metres (given, or from its prior).")
    coverage: float = Field(description="Predicted fraction of this plant's view-space-visible surface voxels the "
                            "visited and planned views see, in [0, 1].")
    voxels: int = Field(description="The plant's surface voxels in the row's joint visibility.")
    plant_scale: float = Field(description="The plant's scale s (its lengths are the paper's x s).")


class RowPlanPublic(BaseModel):
    id: str
    created_at: datetime
    plants: list[RowPlantPublic] = Field(description="Per plant, in the request's order.")
    views: list[ViewPublic] = Field(description="The views to capture, in path order (visited views not included).")
    predicted_coverage: float = Field(description="Fraction of the whole row's surface voxels seen, in [0, 1].")
    solver_status: str = Field(description="Set-cover status: `optimal`, `feasible`, `greedy` or `trivial`.")
    path_cost: float = Field(description="Euclidean length of the path from the current view through `views`, metres.")
    monotone: bool = Field(description="Whether the views are ordered along the row axis.")
    ignored_points: int = Field(description="Observed points near no plant (ignored).")
    stage_seconds: dict[str, float] = Field(description="Seconds per stage: split, registration, inflation, "
                                            "visibility, setcover, path, total.")
    flags: list[str] = Field(default_factory=list, description="Warnings, e.g. `registration_low_confidence:<id>`, `solver_timeout`.")
    replan_after: int | None = Field(default=None, description="With `config.replan_fraction` (profile `closed_loop`): capture this many of "
                                     "`views` (the first), then plan the row again with every scan; null: capture them all.")


class RowPlansPublic(BaseModel):
    data: list[RowPlanPublic]
    count: int


# --------------------------------------------------------------------------------------------
# Scans: one cycle's depth frames of one plant and their fusion


class CameraInfoCreate(_Strict):
    """A depth camera as ``sensor_msgs/CameraInfo`` gives it: image size, ``K`` and ``D``; the range
    is not part of CameraInfo (set the depth camera's own)."""

    width: json_int(1, 65535) = Field(description="Image width, pixels.")
    height: json_int(1, 65535) = Field(description="Image height, pixels.")
    K: list[float] = Field(min_length=9, max_length=9, description="Row-major 3x3 intrinsic matrix "
                           "[fx, 0, cx, 0, fy, cy, 0, 0, 1], pixels (no skew: 422 `invalid_camera` otherwise).")
    D: list[float] = Field(default_factory=list, max_length=14, description="Distortion coefficients k1, k2, p1, p2, "
                           "k3 (fewer are padded with zeros; terms beyond k3 must be 0).")
    distortion_model: Literal["plumb_bob", "rational_polynomial", "none", ""] = Field(
        default="plumb_bob", description="CameraInfo's distortion model (rational_polynomial only with its extra terms 0).")
    min_range: float = Field(default=0.0, ge=0, description="Nearest depth the camera measures, metres.")
    max_range: float = Field(default=10.0, gt=0, description="Farthest depth the camera measures, metres.")


def _scan_camera(value: Any) -> Any:
    """A scan's camera: a preset name is kept as given (an unknown one is 422
    ``unknown_camera_preset`` with the request); an object is the full model, or CameraInfo fields
    when it has ``K`` (one model, so the message names the field)."""
    if value is None or isinstance(value, (str, CameraCreate, CameraInfoCreate)):
        return value
    if isinstance(value, dict):
        model = CameraInfoCreate if "K" in value else CameraCreate
        try:
            return model.model_validate(value)
        except ValidationError as exc:
            error = exc.errors()[0]
            raise ValueError(f"camera.{'.'.join(map(str, error['loc']))}: {error['msg']}") from None
    raise ValueError("camera must be a preset name, a camera object or CameraInfo fields")


_PRESET_NAME = Annotated[str, WithJsonSchema({"type": "string", "enum": list(CAMERA_PRESETS),
                                              "description": "A camera preset."})]
#: ``camera`` of a scan or frame: a preset name, the full model or CameraInfo fields.
ScanCameraSpec = Annotated[
    _PRESET_NAME | CameraCreate | CameraInfoCreate | None, BeforeValidator(_scan_camera),
    Field(default=None, description=f"The depth camera: a preset ({', '.join(CAMERA_PRESETS)}; default `paper`), "
          "the full model, or CameraInfo fields (`K`, `D`, ...).")]


def scan_camera_spec(spec: "str | CameraCreate | CameraInfoCreate | None") -> "str | dict | None":
    """A request's camera as :func:`tpvp.scan_inputs.scan_camera` takes it."""
    return spec.model_dump() if isinstance(spec, BaseModel) else spec


DepthScale = Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)]
DepthEncoding = Literal["png", "npy"]


class ScanCreate(_Strict):
    """``POST /v1/plants/{plant_id}/scans``: a new, empty scan (the plant need not exist yet)."""

    label: str | None = Field(default=None, max_length=128, pattern=LABEL_PATTERN, description="Client label, e.g. the cycle.")
    camera: ScanCameraSpec
    depth_scale: DepthScale = Field(default=0.001, description="Metres per unit of 16-bit depth images (0.001: "
                                    "millimetres, ROS 16UC1); float images are metres.")
    fusion: dict[str, Any] | None = Field(default=None, description="Partial overrides of `tpvp.fusion.FusionConfig` "
                                          "(validated now: an unknown or out-of-bounds setting is 422 `invalid_input`).")


class FrameCreate(_Strict):
    """One depth frame: the image, and the pose of the camera's optical frame (z forward, x right,
    y down) in the plant's world frame when it was taken."""

    depth: str = Field(min_length=1, json_schema_extra=BASE64_SCHEMA, description="Base64 of the depth image: a 16-bit grayscale PNG, or a .npy array "
                       "(uint16 times `depth_scale`, or float32 / float64 metres; 0, NaN or Inf: no return).")
    encoding: DepthEncoding = Field(description="Format of `depth`.")
    depth_scale: DepthScale | None = Field(default=None, description="Metres per unit of a 16-bit image (default the scan's).")
    position: list[float] = Field(min_length=3, max_length=3, description="Optical frame position x, y, z, metres.")
    orientation: list[float] = Field(min_length=4, max_length=4, description="Optical frame orientation, a unit "
                                     "quaternion x, y, z, w (norm within 1e-3 of 1).")
    view_id: ViewId | None = Field(default=None, description="The view of the view space the frame was taken from.")
    camera: ScanCameraSpec = Field(default=None, description="This frame's camera, when not the scan's.")


class FramesCreate(_Strict):
    """``POST .../scans/{scan_id}/frames/batch``: several frames, stored all or none."""

    frames: list[FrameCreate] = Field(min_length=1, max_length=MAX_BATCH_FRAMES,
                                      description=f"1 to {MAX_BATCH_FRAMES} frames, in capture order.")


class CameraPublic(BaseModel):
    """A camera's full model (as `CameraCreate` takes it)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    min_range: float
    max_range: float
    distortion: list[float] = Field(description="plumb_bob k1, k2, p1, p2, k3.")


class FramePosePublic(BaseModel):
    position: list[float] = Field(description="Optical frame position, metres.")
    orientation: list[float] = Field(description="Unit quaternion x, y, z, w (normalised, w >= 0).")


class FramePublic(BaseModel):
    index: int = Field(description="0, 1, ... in upload order.")
    view_id: str | None = None
    width: int
    height: int
    valid_pixels: int = Field(description="Pixels with a depth within the camera's range.")
    pose: FramePosePublic


class FramesPublic(BaseModel):
    data: list[FramePublic]
    count: int


class CorrectionPublic(BaseModel):
    mean: float
    max: float


class FrameFusionPublic(BaseModel):
    """One frame's part in a fusion: its refined pose and the correction from the reported one."""

    index: int
    view_id: str | None = None
    pose: ViewPublic = Field(description="The refined optical-frame pose.")
    translation_mm: float = Field(description="Translation of the correction applied, mm (0 when refused).")
    rotation_deg: float = Field(description="Rotation of the correction applied, degrees.")
    fitness: float | None = Field(default=None, description="Fraction of the frame's sample points near the other "
                                  "frames after alignment (null when not aligned).")
    rmse_mm: float | None = Field(default=None, description="Their root mean square distance, mm.")
    refined: bool
    points: int = Field(description="Valid pixels integrated.")


class FusionPublic(BaseModel):
    """A scan's fusion (`tpvp.fusion.FusedModel.summary()`): one surface from its frames."""

    scan_id: str
    frame_count: int = Field(description="Frames the fusion covers (the scan's first ones).")
    stale: bool = Field(default=False, description="Frames were added to the scan after this fusion.")
    points: int = Field(description="Points of the fused model (one per occupied output cell).")
    mesh_vertices: int
    mesh_triangles: int
    thickness_mm: float = Field(description="Residual thickness: RMS distance of the frames' points to the surface, mm.")
    plant_scale: float = Field(description="Plant scale s the fusion's lengths were multiplied by.")
    pose_correction_mm: CorrectionPublic
    pose_correction_deg: CorrectionPublic
    frames: list[FrameFusionPublic]
    seconds: dict[str, float]
    flags: list[str] = Field(default_factory=list, description="E.g. `pose_refinement_refused`.")
    created_at: datetime | None = None
    model_url: str = Field(description="Download of the fused points (`?format=npy|ply|pcd|json`).")
    mesh_url: str = Field(description="Download of the fused mesh (binary PLY).")


class ScanPublic(BaseModel):
    id: str
    plant_id: str
    label: str | None = None
    created_at: datetime
    camera: CameraPublic = Field(description="The scan's camera (a frame may carry its own).")
    depth_scale: float
    fusion_overrides: dict[str, Any] = Field(default_factory=dict, description="The scan's FusionConfig overrides.")
    frame_count: int
    frames: list[FramePublic]
    fusion: FusionPublic | None = Field(default=None, description="The last fusion (null: never fused).")


class ScansPublic(BaseModel):
    data: list[ScanPublic]
    count: int = Field(description="Total number of the plant's scans (not only this page).")
