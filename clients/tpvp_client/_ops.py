"""The SDK's operations as data: each builds one :class:`RequestSpec` and a parser of its answer.

Keeping requests pure lets the sync and the async client share every line of wire logic; only
the transport differs.
"""

from __future__ import annotations

import base64
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Generic, Mapping, Sequence, TypeVar

import httpx
import numpy as np

from tpvp_client._transport import RequestSpec
from tpvp_client.files import NPY_MEDIA_TYPE, decode_points, encode_points, write_page
from tpvp_client.models import (
    NBV,
    Frame,
    FrameIn,
    Fusion,
    Health,
    Page,
    PathPlan,
    Plan,
    Plant,
    PriorVersion,
    Ready,
    Registration,
    RowNBV,
    RowPlan,
    Scan,
    ViewPose,
    ViewSpaceSpec,
)

T = TypeVar("T")

_PLANT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_RESOURCE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._:-]{0,127}$")


@dataclass
class Op(Generic[T]):
    spec: RequestSpec
    parse: Callable[[httpx.Response], T]


def check_plant_id(plant_id: str) -> str:
    """Plant ids: 1-64 of ``[A-Za-z0-9._-]``, starting alphanumeric (ValueError otherwise)."""
    if not isinstance(plant_id, str) or not _PLANT_ID.match(plant_id):
        raise ValueError(
            f"plant_id must be 1-64 characters of [A-Za-z0-9._-] starting alphanumeric, got {plant_id!r}"
        )
    return plant_id


def _check_id(value: str, name: str) -> str:
    if not isinstance(value, str) or not _RESOURCE_ID.match(value):
        raise ValueError(f"{name} must be a plain id ([A-Za-z0-9._:-]), got {value!r}")
    return value


def cloud_body(points: Any, name: str) -> dict[str, str]:
    """A cloud inside a JSON body: base64 ``.npy`` (binary, not a JSON list of floats)."""
    return {"data": base64.b64encode(encode_points(points, name)).decode("ascii"), "format": "npy"}


def _model(cls: type[T]) -> Callable[[httpx.Response], T]:
    return lambda r: cls.model_validate(r.json())  # type: ignore[attr-defined]


def _plant(plant_id: str) -> str:
    return f"/v1/plants/{check_plant_id(plant_id)}"


def _page(limit: int, offset: int) -> dict[str, int]:
    if not 1 <= int(limit) <= 1000:
        raise ValueError(f"limit must be in [1, 1000], got {limit}")
    if int(offset) < 0:
        raise ValueError(f"offset must be >= 0, got {offset}")
    return {"limit": int(limit), "offset": int(offset)}


# -- health -----------------------------------------------------------------------------------


def health() -> Op[Health]:
    return Op(RequestSpec("GET", "/healthz", idempotent=True), _model(Health))


def ready() -> Op[Ready]:
    def parse(r: httpx.Response) -> Ready:
        return Ready.model_validate(r.json())

    return Op(RequestSpec("GET", "/readyz", idempotent=True), parse)


# -- plants and priors ------------------------------------------------------------------------


def put_prior(
    plant_id: str,
    points: Any = None,
    *,
    scan_id: str | None = None,
    label: str | None = None,
    if_match: str | None = None,
    create_only: bool = False,
) -> Op[PriorVersion]:
    if (points is None) == (scan_id is None):
        raise ValueError("give exactly one of points or scan_id")
    headers: dict[str, str] = {}
    if if_match is not None and create_only:
        raise ValueError("give at most one of if_match and create_only")
    if if_match is not None:
        headers["If-Match"] = if_match
    if create_only:
        headers["If-None-Match"] = "*"
    path = f"{_plant(plant_id)}/prior"
    # Not retried past a connection error: a replayed upload would append a second version.
    if scan_id is not None:
        body: dict[str, Any] = {"scan_id": _check_id(scan_id, "scan_id")}
        if label is not None:
            body["label"] = label
        return Op(RequestSpec("PUT", path, json=body, headers=headers), _model(PriorVersion))
    params = {"label": label} if label is not None else None
    spec = RequestSpec("PUT", path, params=params, content=encode_points(points, "points"),
                       headers={"Content-Type": NPY_MEDIA_TYPE, **headers})
    return Op(spec, _model(PriorVersion))


def get_plant(plant_id: str) -> Op[Plant]:
    return Op(RequestSpec("GET", _plant(plant_id), idempotent=True), _model(Plant))


def list_plants(*, limit: int = 50, offset: int = 0) -> Op[Page[Plant]]:
    spec = RequestSpec("GET", "/v1/plants", params=_page(limit, offset), idempotent=True)
    return Op(spec, _model(Page[Plant]))


def delete_plant(plant_id: str, *, if_match: str | None = None) -> Op[None]:
    headers = {"If-Match": if_match} if if_match is not None else {}
    spec = RequestSpec("DELETE", _plant(plant_id), headers=headers, idempotent=if_match is None)
    return Op(spec, lambda r: None)


def get_prior(plant_id: str, version: int | None = None) -> Op[PriorVersion]:
    path = f"{_plant(plant_id)}/prior" if version is None else f"{_plant(plant_id)}/prior/versions/{int(version)}"
    return Op(RequestSpec("GET", path, idempotent=True), _model(PriorVersion))


def list_versions(plant_id: str, *, limit: int = 50, offset: int = 0) -> Op[Page[PriorVersion]]:
    spec = RequestSpec(
        "GET", f"{_plant(plant_id)}/prior/versions", params=_page(limit, offset), idempotent=True
    )
    return Op(spec, _model(Page[PriorVersion]))


def download_prior(plant_id: str, version: int) -> Op[np.ndarray]:
    return _download_npy(f"{_plant(plant_id)}/prior/versions/{int(version)}/cloud")


def _download_npy(path: str) -> Op[np.ndarray]:
    """GET a cloud as ``.npy`` and decode it to ``(N, 3)`` float64."""
    spec = RequestSpec("GET", path, params={"format": "npy"}, headers={"Accept": NPY_MEDIA_TYPE}, idempotent=True)
    return Op(spec, lambda r: decode_points(r.content, "npy"))


# -- registration -----------------------------------------------------------------------------


def _observation(observation: Any, scan_id: str | None) -> dict[str, Any]:
    """``observation`` (a cloud) or ``scan_id`` of a request body; exactly one."""
    if (observation is None) == (scan_id is None):
        raise ValueError("give exactly one of observation or scan_id")
    if scan_id is not None:
        return {"scan_id": _check_id(scan_id, "scan_id")}
    return {"observation": cloud_body(observation, "observation")}


def register(
    plant_id: str,
    observation: Any = None,
    *,
    scan_id: str | None = None,
    prior_version: int | None = None,
    config: Mapping[str, Any] | None = None,
    idempotency_key: str | None = None,
) -> Op[Registration]:
    body: dict[str, Any] = _observation(observation, scan_id)
    if prior_version is not None:
        body["prior_version"] = int(prior_version)
    if config is not None:
        body["config"] = dict(config)
    spec = RequestSpec("POST", f"{_plant(plant_id)}/register", json=body).with_idempotency(idempotency_key)
    return Op(spec, _model(Registration))


def get_registration(plant_id: str, registration_id: str) -> Op[Registration]:
    path = f"{_plant(plant_id)}/registrations/{_check_id(registration_id, 'registration_id')}"
    return Op(RequestSpec("GET", path, idempotent=True), _model(Registration))


def list_registrations(plant_id: str, *, limit: int = 50, offset: int = 0) -> Op[Page[Registration]]:
    spec = RequestSpec(
        "GET", f"{_plant(plant_id)}/registrations", params=_page(limit, offset), idempotent=True
    )
    return Op(spec, _model(Page[Registration]))


def download_approximation(plant_id: str, registration_id: str) -> Op[np.ndarray]:
    return _download_npy(
        f"{_plant(plant_id)}/registrations/{_check_id(registration_id, 'registration_id')}/approximation")


# -- pages ------------------------------------------------------------------------------------


def page_resource(plant_id: str, plan_id: str | None, registration_id: str | None) -> str:
    """The path of the plan or registration whose 3D page is wanted; exactly one id (ValueError)."""
    if (plan_id is None) == (registration_id is None):
        raise ValueError("give exactly one of plan_id or registration_id")
    if plan_id is not None:
        return f"{_plant(plant_id)}/plans/{_check_id(plan_id, 'plan_id')}"
    return f"{_plant(plant_id)}/registrations/{_check_id(registration_id, 'registration_id')}"


def page_url(plant_id: str, *, plan_id: str | None = None, registration_id: str | None = None) -> Op[str]:
    """The resource's freshly signed ``page_url`` (read from its answer)."""
    def parse(r: httpx.Response) -> str:
        url = r.json().get("page_url")
        if not url:
            raise ValueError("the service's answer carries no page_url (a service older than signed page links)")
        return url

    spec = RequestSpec("GET", page_resource(plant_id, plan_id, registration_id), idempotent=True)
    return Op(spec, parse)


def save_page(plant_id: str, path: Any, *, plan_id: str | None = None,
              registration_id: str | None = None) -> Op[Path]:
    """GET the page as one self-contained HTML document (plotly.js inlined) and write it to ``path``."""
    spec = RequestSpec("GET", page_resource(plant_id, plan_id, registration_id) + "/view",
                       params={"plotly": "inline"}, headers={"Accept": "text/html"}, idempotent=True)
    return Op(spec, lambda r: write_page(path, r.content))


# -- plan, NBV, path --------------------------------------------------------------------------


def camera_body(camera: Any) -> str | dict[str, Any] | None:
    """A request's ``camera``: a preset name, a mapping of camera fields or a ``tpvp`` Camera."""
    if camera is None or isinstance(camera, str):
        return camera
    if hasattr(camera, "to_dict"):
        return camera.to_dict()
    if isinstance(camera, Mapping):
        return dict(camera)
    raise ValueError(f"camera must be a preset name, a mapping of camera fields or a Camera, got {type(camera).__name__}")


def _plant_space(view_space: Any) -> dict[str, Any]:
    """The ``view_space`` body of a one-plant call (a row's view space is for ``plan_row`` only)."""
    body = ViewSpaceSpec.coerce(view_space).body
    if "row" in body:
        raise ValueError("ViewSpaceSpec.row(...) is the view space of plan_row; give a preset, builder or views")
    return body


def plan_body(
    view_space: Any,
    *,
    visited: Sequence[str] = (),
    current_view: str | None = None,
    forbidden: Sequence[str] = (),
    registration_id: str | None = None,
    observation: Any = None,
    scan_id: str | None = None,
    prior_version: int | None = None,
    config: Mapping[str, Any] | None = None,
    include_path: bool = False,
    path_metric: str | None = None,
    camera: Any = None,
    robot: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    if sum(x is not None for x in (registration_id, observation, scan_id)) != 1:
        raise ValueError("give exactly one of registration_id, observation or scan_id")
    if path_metric not in (None, "euclidean", "sphere"):
        raise ValueError(f"path_metric must be 'euclidean', 'sphere' or None, got {path_metric!r}")
    body: dict[str, Any] = {"view_space": _plant_space(view_space), "include_path": bool(include_path)}
    if path_metric is not None:
        body["path_metric"] = path_metric
    if registration_id is not None:
        body["registration_id"] = _check_id(registration_id, "registration_id")
    if registration_id is None:
        body.update(_observation(observation, scan_id))
    if prior_version is not None:
        body["prior_version"] = int(prior_version)
    body.update(_cycle_fields(visited=visited, current_view=current_view, forbidden=forbidden, config=config,
                              camera=camera))
    if robot is not None:
        body["robot"] = _robot(robot)
    return body


def _robot(robot: Mapping[str, Any]) -> dict[str, Any]:
    """A request's arm (``robot``: the robot config, and optionally ``start_configuration``,
    ``table``, ``table_z``, ``pot``, ``options``) as plain JSON data."""
    if not isinstance(robot, Mapping) or "robot" not in robot:
        raise ValueError("robot must be a mapping with a 'robot' entry (a preset name and/or a urdf, its base, "
                         f"mount and rail), got {robot!r}")
    return json.loads(json.dumps(dict(robot)))


def _cycle_fields(*, visited: Sequence[str], current_view: str | None, forbidden: Sequence[str],
                  config: Mapping[str, Any] | None, camera: Any) -> dict[str, Any]:
    """The fields a plan and a row plan share: the visited, current and forbidden views, the
    config overrides and the camera (the optional ones only when given)."""
    out: dict[str, Any] = {"visited": [str(v) for v in visited]}
    if forbidden:
        out["forbidden"] = [str(v) for v in forbidden]
    if current_view is not None:
        out["current_view"] = str(current_view)
    if config is not None:
        out["config"] = dict(config)
    if camera is not None:
        out["camera"] = camera_body(camera)
    return out


def plan(plant_id: str, view_space: Any, *, idempotency_key: str | None = None, **kwargs: Any) -> Op[Plan]:
    spec = RequestSpec("POST", f"{_plant(plant_id)}/plan", json=plan_body(view_space, **kwargs))
    return Op(spec.with_idempotency(idempotency_key), _model(Plan))


def get_plan(plant_id: str, plan_id: str) -> Op[Plan]:
    path = f"{_plant(plant_id)}/plans/{_check_id(plan_id, 'plan_id')}"
    return Op(RequestSpec("GET", path, idempotent=True), _model(Plan))


def list_plans(plant_id: str, *, limit: int = 50, offset: int = 0) -> Op[Page[Plan]]:
    spec = RequestSpec("GET", f"{_plant(plant_id)}/plans", params=_page(limit, offset), idempotent=True)
    return Op(spec, _model(Page[Plan]))


def nbv(
    plant_id: str,
    observation: Any = None,
    view_space: Any = None,
    *,
    visited: Sequence[str] = (),
    forbidden: Sequence[str] = (),
    method: str = "prior_guided",
    camera: Any = None,
    plant_scale: float | str = "auto",
    scan_id: str | None = None,
) -> Op[NBV]:
    if method not in ("prior_guided", "information_gain"):
        raise ValueError(f"method must be 'prior_guided' or 'information_gain', got {method!r}")
    if view_space is None:
        raise ValueError("view_space is required")
    body: dict[str, Any] = {
        "view_space": _plant_space(view_space),
        "visited": [str(v) for v in visited],
        **_observation(observation, scan_id),
        "method": method,
    }
    if forbidden:
        body["forbidden"] = [str(v) for v in forbidden]
    if camera is not None:
        body["camera"] = camera_body(camera)
    if plant_scale != "auto":
        body["plant_scale"] = plant_scale
    # A pure function of its body: safe to repeat.
    spec = RequestSpec("POST", f"{_plant(plant_id)}/nbv", json=body, idempotent=True)
    return Op(spec, _model(NBV))


# -- scans ------------------------------------------------------------------------------------

#: Most frames of one batch request (the service's limit); larger batches are split.
MAX_BATCH_FRAMES = 64
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_NPY_MAGIC = b"\x93NUMPY"
#: Depth encoding -> Content-Type of a binary frame body.
DEPTH_MEDIA_TYPES = {"png": "image/png", "npy": NPY_MEDIA_TYPE}


def _scan(plant_id: str, scan_id: str) -> str:
    return f"{_plant(plant_id)}/scans/{_check_id(scan_id, 'scan_id')}"


def _depth_scale(value: Any, name: str = "depth_scale") -> float:
    scale = float(value)
    if not (math.isfinite(scale) and 0 < scale <= 1):
        raise ValueError(f"{name} must be metres per unit in (0, 1], e.g. 0.001 for millimetres, got {value!r}")
    return scale


def create_scan(plant_id: str, *, camera: Any = None, label: str | None = None, depth_scale: float | None = None,
                fusion: Mapping[str, Any] | None = None) -> Op[Scan]:
    body: dict[str, Any] = {}
    if camera is not None:
        body["camera"] = camera_body(camera)
    if label is not None:
        body["label"] = str(label)
    if depth_scale is not None:
        body["depth_scale"] = _depth_scale(depth_scale)
    if fusion is not None:
        body["fusion"] = dict(fusion)
    spec = RequestSpec("POST", f"{_plant(plant_id)}/scans", json=body).with_idempotency()
    return Op(spec, _model(Scan))


def depth_payload(depth: Any) -> tuple[bytes, str]:
    """The bytes and encoding (``png`` / ``npy``) of a frame's depth: an array is sent as ``.npy``
    in its own dtype; bytes are sent as they are, their encoding told by their magic bytes."""
    if isinstance(depth, (bytes, bytearray, memoryview)):
        data = bytes(depth)
        if data.startswith(_PNG_MAGIC):
            return data, "png"
        if data.startswith(_NPY_MAGIC):
            return data, "npy"
        raise ValueError("depth bytes must be a PNG or a .npy file (neither magic number found)")
    array = np.asarray(depth)
    if array.dtype.kind not in "biuf":
        raise ValueError(f"depth must be an array of numbers (uint16 or float metres), got dtype {array.dtype}")
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue(), "npy"


def _pose_numbers(values: Any, count: int, name: str) -> list[float]:
    """``count`` finite numbers (JSON carries no NaN or Inf); a unit quaternion is the service's
    check (422 ``invalid_orientation``)."""
    try:
        out = [float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {count} numbers, got {values!r}") from None
    if len(out) != count or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be {count} finite numbers, got {out}")
    return out


def frame_fields(frame: FrameIn) -> dict[str, Any]:
    """A frame's ``FrameCreate`` fields besides its depth: the pose (checked for its number of
    components), and the view id, depth scale and camera when given."""
    body: dict[str, Any] = {"position": _pose_numbers(frame.position, 3, "position"),
                            "orientation": _pose_numbers(frame.orientation, 4, "orientation")}
    if frame.view_id is not None:
        body["view_id"] = str(frame.view_id)
    if frame.depth_scale is not None:
        body["depth_scale"] = _depth_scale(frame.depth_scale)
    if frame.camera is not None:
        body["camera"] = camera_body(frame.camera)
    return body


def frame_body(frame: FrameIn) -> dict[str, Any]:
    """The JSON ``FrameCreate`` of a frame (the depth as base64)."""
    data, encoding = depth_payload(frame.depth)
    return {"depth": base64.b64encode(data).decode("ascii"), "encoding": encoding, **frame_fields(frame)}


def add_frame(plant_id: str, scan_id: str, depth: Any, *, position: Any, orientation: Any,
              view_id: str | None = None, depth_scale: float | None = None, camera: Any = None) -> Op[Frame]:
    """One frame: the bytes of a PNG / ``.npy`` file go as the body itself (the pose in the
    query), an array (or a frame with its own camera) as JSON."""
    frame = FrameIn(depth, position, orientation, view_id, depth_scale, camera)
    path = f"{_scan(plant_id, scan_id)}/frames"
    if isinstance(depth, (bytes, bytearray, memoryview)) and camera is None:
        data, encoding = depth_payload(depth)
        fields = frame_fields(frame)
        params = {**fields, "position": ",".join(map(repr, fields["position"])),
                  "orientation": ",".join(map(repr, fields["orientation"]))}
        spec = RequestSpec("POST", path, params=params, content=data,
                           headers={"Content-Type": DEPTH_MEDIA_TYPES[encoding]})
    else:
        spec = RequestSpec("POST", path, json=frame_body(frame))
    return Op(spec.with_idempotency(), _model(Frame))


def add_frames(plant_id: str, scan_id: str, frames: Sequence[FrameIn]) -> list[Op[list[Frame]]]:
    """The batch requests of ``frames`` (at most :data:`MAX_BATCH_FRAMES` each), every body built
    (and every frame's arguments checked) before any is sent."""
    items = [f if isinstance(f, FrameIn) else FrameIn(**f) for f in frames]
    if not items:
        raise ValueError("frames must hold at least one frame")
    bodies = [frame_body(f) for f in items]
    path = f"{_scan(plant_id, scan_id)}/frames/batch"

    def parse(r: httpx.Response) -> list[Frame]:
        return Page[Frame].model_validate(r.json()).data

    return [Op(RequestSpec("POST", path, json={"frames": bodies[i:i + MAX_BATCH_FRAMES]}).with_idempotency(), parse)
            for i in range(0, len(bodies), MAX_BATCH_FRAMES)]


def get_scan(plant_id: str, scan_id: str) -> Op[Scan]:
    return Op(RequestSpec("GET", _scan(plant_id, scan_id), idempotent=True), _model(Scan))


def list_scans(plant_id: str, *, limit: int = 50, offset: int = 0) -> Op[Page[Scan]]:
    spec = RequestSpec("GET", f"{_plant(plant_id)}/scans", params=_page(limit, offset), idempotent=True)
    return Op(spec, _model(Page[Scan]))


def fuse_scan(plant_id: str, scan_id: str) -> Op[Fusion]:
    # A repeated fuse returns the stored fusion: safe to retry.
    return Op(RequestSpec("POST", f"{_scan(plant_id, scan_id)}/fuse", idempotent=True), _model(Fusion))


def download_scan_model(plant_id: str, scan_id: str) -> Op[np.ndarray]:
    return _download_npy(f"{_scan(plant_id, scan_id)}/model")


def download_scan_mesh(plant_id: str, scan_id: str) -> Op[bytes]:
    spec = RequestSpec("GET", f"{_scan(plant_id, scan_id)}/mesh", headers={"Accept": "application/x-ply"},
                       idempotent=True)
    return Op(spec, lambda r: r.content)


def path_body(
    views: Sequence[Any],
    *,
    start: str | None = None,
    metric: str = "euclidean",
    center: Sequence[float] = (0.0, 0.0, 0.0),
    radius: float | None = None,
    robot: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    if metric not in ("euclidean", "sphere"):
        raise ValueError(f"metric must be 'euclidean' or 'sphere', got {metric!r}")
    items = []
    for view in views:
        vp = view if isinstance(view, ViewPose) else ViewPose.of(view)
        items.append({"id": vp.id, "position": vp.position, "orientation": vp.orientation})
    if not items:
        raise ValueError("views must not be empty")
    body: dict[str, Any] = {"views": items, "metric": metric, "center": [float(c) for c in center]}
    if start is not None:
        body["start"] = str(start)
    if radius is not None:
        body["radius"] = float(radius)
    if robot is not None:
        body["robot"] = _robot(robot)
    return body


def path(views: Sequence[Any], **kwargs: Any) -> Op[PathPlan]:
    spec = RequestSpec("POST", "/v1/path", json=path_body(views, **kwargs), idempotent=True)
    return Op(spec, _model(PathPlan))


# -- crop rows --------------------------------------------------------------------------------


def row_plants(plants: Sequence[Any]) -> list[dict[str, Any]]:
    """The ``plants`` of a row body: plant ids, ``(id, position)`` pairs or ``{"id", "position"}``."""
    out = []
    for plant in plants:
        if isinstance(plant, str):
            item: dict[str, Any] = {"id": plant}
        elif isinstance(plant, Mapping):
            item = {"id": plant.get("id")}
            if plant.get("position") is not None:
                item["position"] = plant["position"]
        elif isinstance(plant, (tuple, list)) and len(plant) == 2:
            item = {"id": plant[0], "position": plant[1]}
        else:
            raise ValueError(f"each plant must be an id, an (id, position) pair or a mapping, got {plant!r}")
        check_plant_id(item["id"])
        if "position" in item:
            position = np.asarray(item["position"], dtype=np.float64).reshape(-1)
            if position.shape != (3,) or not np.all(np.isfinite(position)):
                raise ValueError(f"position of plant {item['id']!r} must be 3 finite numbers (x, y, z metres)")
            item["position"] = [float(v) for v in position]
        out.append(item)
    if not out:
        raise ValueError("plants must hold at least one plant")
    return out


def _row_inputs(plants: Sequence[Any], observation: Any, view_space: Any) -> dict[str, Any]:
    """The fields every row body holds: the plants, the observation and the candidates
    (``row_view_space`` for :meth:`ViewSpaceSpec.row`, else ``view_space``)."""
    space = ViewSpaceSpec.coerce(view_space).body
    body: dict[str, Any] = {"plants": row_plants(plants), "observation": cloud_body(observation, "observation")}
    if "row" in space:
        body["row_view_space"] = space["row"]
    else:
        body["view_space"] = space
    return body


def row_nbv_body(plants: Sequence[Any], observation: Any, view_space: Any, *, visited: Sequence[str] = (),
                 forbidden: Sequence[str] = (), camera: Any = None) -> dict[str, Any]:
    body = _row_inputs(plants, observation, view_space)
    body.update(_cycle_fields(visited=visited, current_view=None, forbidden=forbidden, config=None, camera=camera))
    return body


def row_nbv(plants: Sequence[Any], observation: Any, view_space: Any, **kwargs: Any) -> Op[RowNBV]:
    # A pure function of its body and the stored priors: safe to repeat.
    spec = RequestSpec("POST", "/v1/rows/nbv", json=row_nbv_body(plants, observation, view_space, **kwargs),
                       idempotent=True)
    return Op(spec, _model(RowNBV))


def row_plan_body(
    plants: Sequence[Any],
    observation: Any,
    view_space: Any,
    *,
    visited: Sequence[str] = (),
    current_view: str | None = None,
    forbidden: Sequence[str] = (),
    config: Mapping[str, Any] | None = None,
    target_coverage: float | None = None,
    split_distance: float | None = None,
    overlap_distance: float | None = None,
    monotone: bool = False,
    camera: Any = None,
) -> dict[str, Any]:
    body = {**_row_inputs(plants, observation, view_space), "monotone": bool(monotone)}
    if target_coverage is not None:
        body["target_coverage"] = float(target_coverage)
    if split_distance is not None:
        body["split_distance"] = float(split_distance)
    if overlap_distance is not None:
        body["overlap_distance"] = float(overlap_distance)
    body.update(_cycle_fields(visited=visited, current_view=current_view, forbidden=forbidden, config=config,
                              camera=camera))
    return body


def plan_row(plants: Sequence[Any], observation: Any, view_space: Any, *, idempotency_key: str | None = None,
             **kwargs: Any) -> Op[RowPlan]:
    spec = RequestSpec("POST", "/v1/rows/plan", json=row_plan_body(plants, observation, view_space, **kwargs))
    return Op(spec.with_idempotency(idempotency_key), _model(RowPlan))


def get_row_plan(plan_id: str) -> Op[RowPlan]:
    return Op(RequestSpec("GET", f"/v1/rows/plans/{_check_id(plan_id, 'plan_id')}", idempotent=True), _model(RowPlan))


def list_row_plans(*, limit: int = 50, offset: int = 0) -> Op[Page[RowPlan]]:
    spec = RequestSpec("GET", "/v1/rows/plans", params=_page(limit, offset), idempotent=True)
    return Op(spec, _model(Page[RowPlan]))
