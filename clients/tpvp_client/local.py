"""The in-process backend: the service's behaviour, run by the ``tpvp`` library in this process.

:meth:`Client.in_process` puts this behind the same facade as the HTTP backend (as
qdrant-client's local mode does): same methods, same result models, same error classes and
codes (``plant_not_found`` 404, ``precondition_failed`` 412, ``precondition_required`` 428,
``invalid_input`` 422, ...), same ``If-Match`` / ``Idempotency-Key`` rules. State lives in memory
and ends with the client. Useful for notebooks, tests, and a robot that plans on board.

Each planning request runs the same handler the service runs (:mod:`tpvp.handlers`: register,
plan, next-best view, path, row plan), over this backend's records, so a plan made here and one
made by a server from the same inputs agree, bounds and errors included;
``tests/clients/test_congruence.py`` checks that.

The heavy library modules are imported on first use only.
"""

from __future__ import annotations

import hashlib
import threading
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tpvp_client import _ops
from tpvp_client.errors import APIStatusError, status_error
from tpvp_client.files import as_points, write_page
from tpvp_client.models import (
    NBV,
    BoundingBox,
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
)

__all__ = ["LocalBackend"]


def _now() -> datetime:
    return datetime.now(timezone.utc)


def _error(status: int, code: str, message: str) -> APIStatusError:
    return status_error(status, code, message)


def _invalid(message: str, code: str = "invalid_input") -> APIStatusError:
    return _error(422, code, message)


def _library(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """Run a library call; its failures become the status errors the service would answer (a
    record that is not stored 404, else each library error's code, 422 unless a retry may cure
    it: then 503)."""
    from tpvp.errors import error_code
    from tpvp.handlers import RecordNotFound

    try:
        return fn(*args, **kwargs)
    except RecordNotFound as exc:
        raise _error(404, exc.code, str(exc)) from None
    except Exception as exc:
        library = error_code(exc)
        if library is None:
            raise
        code, retryable = library
        raise _error(503 if retryable else 422, code, str(exc)) from None


async def _record(handling: Any) -> Any:
    """The stored record of a handler's result."""
    return (await handling).record


def _cloud(points: Any, name: str) -> np.ndarray:
    """The service's checks of an uploaded cloud (:func:`tpvp.limits.check_cloud`), raising the
    same 422 errors."""
    from tpvp.limits import check_cloud

    try:
        pts = as_points(points, name)
    except ValueError as exc:
        raise _invalid(str(exc), "invalid_cloud") from None
    return _library(check_cloud, pts, name)


def _sha256(points: np.ndarray) -> str:
    from tpvp.fingerprint import points_sha256

    return points_sha256(points)


def _tag_matches(header: str, etag: str) -> bool:
    from tpvp.fingerprint import tag_matches

    return tag_matches(header, etag)


@dataclass
class _Version:
    model: PriorVersion
    points: np.ndarray


@dataclass
class _Registration:
    model: Registration
    summary: dict[str, Any]  # what tpvp.cycle.restored_registration reads back
    observation: np.ndarray
    warped: np.ndarray
    approximation: np.ndarray


@dataclass
class _Fused:
    covered: int
    summary: dict[str, Any]
    points: np.ndarray
    mesh: bytes


@dataclass
class _Scan:
    id: str
    plant_id: str
    created_at: datetime
    label: str | None
    camera: Any  # tpvp.sim.camera.Camera
    depth_scale: float
    overrides: dict[str, Any]
    depths: list[np.ndarray] = field(default_factory=list)
    records: list[dict[str, Any]] = field(default_factory=list)
    fused: _Fused | None = None

    @property
    def current(self) -> bool:
        return self.fused is not None and self.fused.covered == len(self.depths)


@dataclass
class _Plant:
    plant_id: str
    created_at: datetime
    updated_at: datetime
    versions: list[_Version] = field(default_factory=list)
    registrations: dict[str, _Registration] = field(default_factory=dict)
    plans: dict[str, Plan] = field(default_factory=dict)
    scenes: dict[str, dict[str, Any]] = field(default_factory=dict)  # plan id -> what its page draws


class LocalBackend:
    """In-memory plants and the library's planning, with the service's semantics."""

    def __init__(self, *, planner_config: Any = None, tenant: str = "local", keep_scans: int = 20) -> None:
        self.tenant = tenant
        self._config = planner_config
        self._plants: dict[str, _Plant] = {}
        self._scans: dict[str, dict[str, _Scan]] = {}  # plant id -> scan id -> scan, oldest first
        self._keep_scans = keep_scans
        self._idempotent: dict[tuple[str, str], Any] = {}  # (scope, key) -> tpvp.handlers.StoredResult
        self._row_plans: dict[str, RowPlan] = {}
        self._lock = threading.RLock()

    # -- helpers ------------------------------------------------------------------------------

    def _plant(self, plant_id: str) -> _Plant:
        _ops.check_plant_id(plant_id)
        plant = self._plants.get(plant_id)
        if plant is None:
            raise _error(404, "plant_not_found", f"plant {plant_id!r} not found")
        return plant

    def _version(self, plant: _Plant, version: int | None) -> _Version:
        if version is None:
            return plant.versions[-1]
        if not 1 <= int(version) <= len(plant.versions):
            raise _error(404, "prior_version_not_found", f"prior version '{plant.plant_id}/{version}' not found")
        return plant.versions[int(version) - 1]

    def _backend(self) -> Any:
        """The handlers' :class:`tpvp.handlers.Backend`: this backend's records, computed here."""
        from tpvp.handlers import Backend

        return Backend(_Memory(self), base=self._config)

    @staticmethod
    def _handle(handling: Any) -> Any:
        """The result of a handler's coroutine, run here; its library failures become the
        service's status errors."""
        from tpvp.handlers import run_now

        return _library(run_now, handling)

    def _kept(self, scope: str, key: str | None, body: Any, handling: Any) -> Any:
        """``handling()``'s result, kept for ``key`` (:func:`tpvp.handlers.idempotent`): a replay
        returns it, the same key with another ``body`` is a 422."""
        from tpvp.handlers import idempotent

        digest = hashlib.sha256(repr(body).encode()).hexdigest()
        return self._handle(idempotent(_Memory(self), scope, key, digest, handling))[0]

    # -- health -------------------------------------------------------------------------------

    def health(self) -> Health:
        return Health(status="ok")

    def ready(self) -> Ready:
        return Ready(status="ready", database=True, workers=True, schema_version=None)

    # -- plants and priors --------------------------------------------------------------------

    def put_prior(self, plant_id: str, points: Any = None, *, scan_id: str | None = None, label: str | None = None,
                  if_match: str | None = None, create_only: bool = False) -> PriorVersion:
        _ops.check_plant_id(plant_id)
        if (points is None) == (scan_id is None):
            raise ValueError("give exactly one of points or scan_id")
        if if_match is not None and create_only:
            raise ValueError("give at most one of if_match and create_only")
        if scan_id is not None:
            self._check_replace(plant_id, if_match, create_only)  # before the fusion, as the service
            scan = self._scan(plant_id, scan_id)
            pts = self._scan_observation(plant_id, scan_id)
            label = scan.label if label is None else label
        else:
            pts = _cloud(points, "prior")
        with self._lock:
            plant = self._check_replace(plant_id, if_match, create_only)
            now = _now()
            if plant is None:
                plant = _Plant(plant_id, now, now)
            from tpvp.fingerprint import version_tag

            number = len(plant.versions) + 1
            sha = _sha256(pts)
            model = PriorVersion(
                plant_id=plant_id, version=number, etag=version_tag(number, sha), point_count=len(pts),
                bbox=BoundingBox(min=pts.min(axis=0).tolist(), max=pts.max(axis=0).tolist()),
                sha256=sha, label=label, created_at=now,
                cloud_url=f"/v1/plants/{plant_id}/prior/versions/{number}/cloud",
            )
            plant.versions.append(_Version(model, pts.copy()))
            plant.updated_at = now
            self._plants[plant_id] = plant
            return model

    def _check_replace(self, plant_id: str, if_match: str | None, create_only: bool) -> _Plant | None:
        """The plant a prior write replaces (None: it creates the plant), or the service's 412 / 428."""
        plant = self._plants.get(plant_id)
        if plant is None:
            if if_match is not None:
                raise _error(412, "precondition_failed", f"plant {plant_id!r} does not exist (If-Match given)")
            return None
        current = plant.versions[-1].model
        if create_only:
            raise _error(412, "precondition_failed", f"plant {plant_id!r} already exists (If-None-Match: *)")
        if if_match is None:
            raise _error(428, "precondition_required",
                         f"plant {plant_id!r} exists: send If-Match with its ETag to replace the prior")
        if not _tag_matches(if_match, current.etag):
            raise _error(412, "precondition_failed",
                         f"If-Match does not match the current version {current.version} of {plant_id!r}")
        return plant

    def _plant_model(self, plant: _Plant) -> Plant:
        regs = list(plant.registrations)
        plans = list(plant.plans)
        return Plant(
            plant_id=plant.plant_id, created_at=plant.created_at, updated_at=plant.updated_at,
            latest_version=len(plant.versions), prior=plant.versions[-1].model,
            latest_registration_id=regs[-1] if regs else None, latest_plan_id=plans[-1] if plans else None,
        )

    def get_plant(self, plant_id: str) -> Plant:
        return self._plant_model(self._plant(plant_id))

    def list_plants(self, *, limit: int = 50, offset: int = 0) -> Page[Plant]:
        _ops._page(limit, offset)
        plants = sorted(self._plants.values(), key=lambda p: p.plant_id)
        return Page[Plant](data=[self._plant_model(p) for p in plants[offset: offset + limit]], count=len(plants))

    def delete_plant(self, plant_id: str, *, if_match: str | None = None) -> None:
        with self._lock:
            if plant_id in self._scans and plant_id not in self._plants and if_match is None:
                del self._scans[plant_id]  # a first cycle's plant: scans, no prior yet
                return
            plant = self._plant(plant_id)
            current = plant.versions[-1].model
            if if_match is not None and not _tag_matches(if_match, current.etag):
                raise _error(412, "precondition_failed",
                             f"If-Match does not match the current version {current.version} of {plant_id!r}")
            del self._plants[plant_id]
            self._scans.pop(plant_id, None)

    def get_prior(self, plant_id: str, version: int | None = None) -> PriorVersion:
        return self._version(self._plant(plant_id), version).model

    def list_versions(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[PriorVersion]:
        _ops._page(limit, offset)
        versions = self._plant(plant_id).versions
        return Page[PriorVersion](data=[v.model for v in versions[offset: offset + limit]], count=len(versions))

    def download_prior(self, plant_id: str, version: int) -> np.ndarray:
        return self._version(self._plant(plant_id), version).points.copy()

    # -- registration -------------------------------------------------------------------------

    def register(self, plant_id: str, observation: Any = None, *, scan_id: str | None = None,
                 prior_version: int | None = None, config: Mapping[str, Any] | None = None,
                 idempotency_key: str | None = None) -> Registration:
        from tpvp.handlers import RegisterRequest, register

        if (observation is None) == (scan_id is None):
            raise ValueError("give exactly one of observation or scan_id")
        _ops.check_plant_id(plant_id)
        obs = None if observation is None else _cloud(observation, "observation")
        source = ("scan", scan_id) if obs is None else (_sha256(obs),)
        request = RegisterRequest(plant_id, obs, scan_id, prior_version, config)
        return self._kept(f"register:{plant_id}", idempotency_key,
                          (plant_id, *source, prior_version, sorted((config or {}).items())),
                          lambda: _record(register(self._backend(), request)))

    def _add_registration(self, plant_id: str, prior_version: int, summary: Mapping[str, Any], *,
                          observation: np.ndarray, warped: np.ndarray, approximation: np.ndarray) -> Registration:
        plant = self._plant(plant_id)
        reg_id = f"reg_{uuid.uuid4().hex[:20]}"
        model = Registration(
            **summary, id=reg_id, plant_id=plant_id, prior_version=prior_version, created_at=_now(),
            approximation_url=f"/v1/plants/{plant_id}/registrations/{reg_id}/approximation")
        with self._lock:
            plant.registrations[reg_id] = _Registration(model, dict(summary), observation, warped, approximation)
        return model

    def _registration(self, plant: _Plant, registration_id: str) -> _Registration:
        reg = plant.registrations.get(registration_id)
        if reg is None:
            raise _error(404, "registration_not_found", f"registration {registration_id!r} not found")
        return reg

    def get_registration(self, plant_id: str, registration_id: str) -> Registration:
        return self._registration(self._plant(plant_id), registration_id).model

    def list_registrations(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Registration]:
        _ops._page(limit, offset)
        regs = [r.model for r in reversed(self._plant(plant_id).registrations.values())]
        return Page[Registration](data=regs[offset: offset + limit], count=len(regs))

    def download_approximation(self, plant_id: str, registration_id: str) -> np.ndarray:
        return self._registration(self._plant(plant_id), registration_id).approximation.copy()

    # -- plan, NBV, path ----------------------------------------------------------------------

    def plan(self, plant_id: str, view_space: Any, *, visited: Sequence[str] = (),
             current_view: str | None = None, forbidden: Sequence[str] = (),
             registration_id: str | None = None, observation: Any = None,
             prior_version: int | None = None, config: Mapping[str, Any] | None = None,
             include_path: bool = False, path_metric: str | None = None, camera: Any = None,
             idempotency_key: str | None = None, scan_id: str | None = None,
             robot: Mapping[str, Any] | None = None) -> Plan:
        from tpvp.handlers import PlanRequest, plan

        body = _ops.plan_body(
            view_space, visited=visited, current_view=current_view, forbidden=forbidden,
            registration_id=registration_id, observation=observation, scan_id=scan_id,
            prior_version=prior_version, config=config, include_path=include_path, path_metric=path_metric,
            camera=camera, robot=robot,
        )
        _ops.check_plant_id(plant_id)
        obs = None if observation is None else _cloud(observation, "observation")
        key_body = {k: v for k, v in body.items() if k != "observation"}
        if obs is not None:
            key_body["observation_sha256"] = _sha256(obs)

        def handling() -> Any:
            request = PlanRequest(
                plant_id, _library(_candidates, body["view_space"]), visited=body["visited"],
                current_view=body.get("current_view"), forbidden=body.get("forbidden", []),
                registration_id=body.get("registration_id"), observation=obs, scan_id=body.get("scan_id"),
                prior_version=body.get("prior_version"), config=body.get("config"),
                path_metric=body.get("path_metric"), include_path=body["include_path"], camera=body.get("camera"),
                arm=body.get("robot"))
            return _record(plan(self._backend(), request))

        return self._kept(f"plan:{plant_id}", idempotency_key, repr(sorted(key_body.items())), handling)

    def _add_plan(self, plant_id: str, summary: Mapping[str, Any], scene: Mapping[str, Any]) -> Plan:
        plant = self._plant(plant_id)
        plan_id = f"plan_{uuid.uuid4().hex[:20]}"
        model = Plan.model_validate({**summary, "id": plan_id, "plant_id": plant_id, "created_at": _now()})
        with self._lock:
            plant.plans[plan_id] = model
            plant.scenes[plan_id] = dict(scene)
        return model

    def get_plan(self, plant_id: str, plan_id: str) -> Plan:
        plan = self._plant(plant_id).plans.get(plan_id)
        if plan is None:
            raise _error(404, "plan_not_found", f"plan {plan_id!r} not found")
        return plan

    def list_plans(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Plan]:
        _ops._page(limit, offset)
        plans = list(reversed(self._plant(plant_id).plans.values()))
        return Page[Plan](data=plans[offset: offset + limit], count=len(plans))

    # -- 3D pages -----------------------------------------------------------------------------

    def page_url(self, plant_id: str, *, plan_id: str | None = None, registration_id: str | None = None) -> str:
        _ops.page_resource(plant_id, plan_id, registration_id)
        raise NotImplementedError("the in-process backend has no server a browser could open a page from: "
                                  "save_page(plant_id, path, ...) writes the page to a file")

    def save_page(self, plant_id: str, path: Any, *, plan_id: str | None = None,
                  registration_id: str | None = None) -> Path:
        """Write the page the service answers with ``plotly=inline``, built from this backend's records."""
        return write_page(path, self._page_html(plant_id, plan_id, registration_id))

    def _page_html(self, plant_id: str, plan_id: str | None, registration_id: str | None) -> bytes:
        from tpvp.viewer import stored_plan_page, stored_registration_page

        _ops.page_resource(plant_id, plan_id, registration_id)
        plant = self._plant(plant_id)
        if plan_id is not None:
            plan = self.get_plan(plant_id, plan_id)
            reg = plant.registrations.get(plan.registration_id or "")
            clouds, missing = self._page_clouds(plant, reg, plan.prior_version, plan.registration_id)
            html = stored_plan_page(plan.model_dump(mode="json"), plant.scenes.get(plan_id),
                                    title=f"Plan {plan_id} of plant {plant_id}", clouds=clouds, missing=missing)
            return html.encode("utf-8")
        reg = self._registration(plant, registration_id)
        clouds, missing = self._page_clouds(plant, reg, reg.model.prior_version, registration_id)
        html = stored_registration_page(reg.model.model_dump(mode="json"),
                                        title=f"Registration {registration_id} of plant {plant_id}",
                                        clouds=clouds, missing=missing)
        return html.encode("utf-8")

    def _page_clouds(self, plant: _Plant, reg: _Registration | None, prior_version: int,
                     registration_id: str | None) -> tuple[dict[str, np.ndarray], dict[str, str]]:
        from tpvp.viewer import REGISTRATION_LAYERS, approximation_layers

        if reg is None:
            why = "the plan has no registration" if registration_id is None else \
                f"registration {registration_id} is no longer stored"
            clouds, missing = {}, dict.fromkeys(REGISTRATION_LAYERS, why)
        else:
            clouds, missing = approximation_layers(reg.approximation, reg.observation, warped=reg.warped)
        clouds["prior"] = self._version(plant, prior_version).points
        return clouds, missing

    def nbv(self, plant_id: str, observation: Any = None, view_space: Any = None, *, visited: Sequence[str] = (),
            forbidden: Sequence[str] = (), method: str = "prior_guided", camera: Any = None,
            plant_scale: float | str = "auto", scan_id: str | None = None) -> NBV:
        from tpvp.handlers import NBVRequest, next_best_view

        body = _ops.nbv(plant_id, observation, view_space, visited=visited, forbidden=forbidden, method=method,
                        camera=camera, plant_scale=plant_scale, scan_id=scan_id).spec.json
        candidates = _library(_candidates, body["view_space"])
        obs = _cloud(observation, "observation") if observation is not None else None
        chosen = self._handle(next_best_view(self._backend(), NBVRequest(
            plant_id, candidates, observation=obs, scan_id=scan_id, visited=body["visited"],
            forbidden=body.get("forbidden", []), method=method, camera=body.get("camera"), plant_scale=plant_scale)))
        return NBV(
            plant_id=plant_id, view=ViewPose.of(chosen.view), gain=float(chosen.choice.gain),
            gains={k: float(v) for k, v in chosen.choice.gains.items()}, method=method,
        )

    def path(self, views: Sequence[Any], *, start: str | None = None, metric: str = "euclidean",
             center: Sequence[float] = (0.0, 0.0, 0.0), radius: float | None = None,
             robot: Mapping[str, Any] | None = None) -> PathPlan:
        from tpvp.handlers import PathRequest, path

        body = _ops.path_body(views, start=start, metric=metric, center=center, radius=radius, robot=robot)
        route = self._handle(path(self._backend(), PathRequest(
            [(v["id"], v["position"], v["orientation"]) for v in body["views"]], start=start, metric=metric,
            center=body["center"], radius=radius, arm=body.get("robot"))))
        return PathPlan.model_validate(route.summary())

    # -- scans --------------------------------------------------------------------------------

    def _scan(self, plant_id: str, scan_id: str) -> _Scan:
        _ops.check_plant_id(plant_id)
        scan = self._scans.get(plant_id, {}).get(scan_id)
        if scan is None:
            raise _error(404, "scan_not_found", f"scan {scan_id!r} not found")
        return scan

    def create_scan(self, plant_id: str, *, camera: Any = None, label: str | None = None,
                    depth_scale: float | None = None, fusion: Mapping[str, Any] | None = None) -> Scan:
        from tpvp.scan_inputs import fusion_config, scan_camera

        body = _ops.create_scan(plant_id, camera=camera, label=label, depth_scale=depth_scale, fusion=fusion).spec.json
        cam = _library(scan_camera, body.get("camera"))
        _library(fusion_config, body.get("fusion"))
        scan = _Scan(f"scan_{uuid.uuid4().hex[:16]}", plant_id, _now(), label, cam,
                     float(body.get("depth_scale", 0.001)), dict(body.get("fusion") or {}))
        with self._lock:
            scans = self._scans.setdefault(plant_id, {})
            scans[scan.id] = scan
            for old in list(scans)[:-self._keep_scans]:
                del scans[old]
        return self._scan_model(scan)

    def add_frame(self, plant_id: str, scan_id: str, depth: Any, *, position: Any, orientation: Any,
                  view_id: str | None = None, depth_scale: float | None = None, camera: Any = None) -> Frame:
        frame = FrameIn(depth, position, orientation, view_id, depth_scale, camera)
        return self._add(plant_id, scan_id, [(frame, *_ops.depth_payload(depth), _ops.frame_fields(frame))],
                         ["frame"])[0]

    def add_frames(self, plant_id: str, scan_id: str, frames: Sequence[Any]) -> list[Frame]:
        """As the HTTP client: each chunk of up to 64 frames all or none, one after the other."""
        items = [f if isinstance(f, FrameIn) else FrameIn(**f) for f in frames]
        if not items:
            raise ValueError("frames must hold at least one frame")
        wire = [(f, *_ops.depth_payload(f.depth), _ops.frame_fields(f)) for f in items]  # every one checked first
        out: list[Frame] = []
        for start in range(0, len(wire), _ops.MAX_BATCH_FRAMES):
            chunk = wire[start:start + _ops.MAX_BATCH_FRAMES]
            out += self._add(plant_id, scan_id, chunk, [f"frames[{i}]" for i in range(len(chunk))])
        return out

    def _add(self, plant_id: str, scan_id: str, frames: list[tuple[FrameIn, bytes, str, dict[str, Any]]],
             names: list[str]) -> list[Frame]:
        """Check every frame as the service does (its wire form, the same library checks and
        names, then that each looks at the plant), then append them all."""
        from tpvp.limits import check_frame_count
        from tpvp.scan_inputs import check_frames_see, depth_image, frame_record, scan_camera, scan_frame

        scan = self._scan(plant_id, scan_id)
        _library(check_frame_count, len(scan.depths), len(frames))
        checked = []
        for (_, data, encoding, fields), name in zip(frames, names):
            cam = scan.camera if "camera" not in fields else _library(scan_camera, fields["camera"],
                                                                      name=f"{name}.camera")
            image = _library(depth_image, data, encoding, name=f"{name}.depth")
            checked.append(_library(scan_frame, image, cam, position=fields["position"],
                                    orientation=fields["orientation"],
                                    depth_scale=fields.get("depth_scale") or scan.depth_scale,
                                    view_id=fields.get("view_id"), name=name))
        plant = self._plants.get(plant_id)
        prior = plant.versions[-1].points if plant is not None else None
        _library(check_frames_see, checked, names, prior_points=prior, records=list(scan.records))
        with self._lock:
            _library(check_frame_count, len(scan.depths), len(frames))
            start = len(scan.depths)
            for f, (_, _, _, fields) in zip(checked, frames):
                scan.depths.append(f.depth)
                scan.records.append(frame_record(f, position=fields["position"], orientation=fields["orientation"]))
        return [self._frame_model(start + i, scan.records[start + i]) for i in range(len(checked))]

    @staticmethod
    def _frame_model(index: int, record: Mapping[str, Any]) -> Frame:
        return Frame(index=index, **{k: record[k] for k in ("view_id", "width", "height", "valid_pixels", "pose")})

    def _fusion_model(self, scan: _Scan) -> Fusion | None:
        if scan.fused is None:
            return None
        base = f"/v1/plants/{scan.plant_id}/scans/{scan.id}"
        return Fusion.model_validate({**scan.fused.summary, "scan_id": scan.id, "stale": not scan.current,
                                      "model_url": f"{base}/model", "mesh_url": f"{base}/mesh"})

    def _scan_model(self, scan: _Scan) -> Scan:
        return Scan(id=scan.id, plant_id=scan.plant_id, label=scan.label, created_at=scan.created_at,
                    camera=scan.camera.to_dict(), depth_scale=scan.depth_scale, fusion_overrides=scan.overrides,
                    frame_count=len(scan.depths), frames=[self._frame_model(i, r) for i, r in enumerate(scan.records)],
                    fusion=self._fusion_model(scan))

    def get_scan(self, plant_id: str, scan_id: str) -> Scan:
        return self._scan_model(self._scan(plant_id, scan_id))

    def list_scans(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Scan]:
        _ops._page(limit, offset)
        _ops.check_plant_id(plant_id)
        scans = list(reversed(self._scans.get(plant_id, {}).values()))
        return Page[Scan](data=[self._scan_model(x) for x in scans[offset: offset + limit]], count=len(scans))

    def fuse_scan(self, plant_id: str, scan_id: str) -> Fusion:
        return self._fusion_model(self._fuse(plant_id, scan_id))

    def _fuse(self, plant_id: str, scan_id: str) -> _Scan:
        """The scan with a fusion of all its frames (the stored one when it covers them): the
        service's steps, the plant's latest prior setting the plant scale."""
        from tpvp.data.readers import encode_mesh
        from tpvp.fusion import fuse_frames
        from tpvp.scan_inputs import fusion_config, fusion_plant_scale, fusion_summary, stored_frames

        scan = self._scan(plant_id, scan_id)
        if scan.current:
            return scan
        if not scan.depths:
            raise _invalid(f"scan {scan_id!r} has no frames to fuse: add frames first", "empty_scan")
        depths, records = list(scan.depths), list(scan.records)
        config = _library(fusion_config, scan.overrides)
        plant = self._plants.get(plant_id)
        scale = _library(fusion_plant_scale, config, plant.versions[-1].points if plant else None)
        model = _library(fuse_frames, stored_frames(depths, records), config, plant_scale=scale)
        summary = {**fusion_summary(model), "frame_count": len(depths), "created_at": _now().isoformat()}
        with self._lock:
            if scan.fused is None or scan.fused.covered <= len(depths):
                scan.fused = _Fused(len(depths), summary, model.points, encode_mesh(model.vertices, model.triangles))
        return scan

    def _fused(self, plant_id: str, scan_id: str) -> _Fused:
        scan = self._scan(plant_id, scan_id)
        route = f"POST /v1/plants/{plant_id}/scans/{scan_id}/fuse"
        if scan.fused is None:
            raise _error(404, "not_fused", f"scan {scan_id!r} has not been fused yet: {route}")
        if not scan.current:
            raise _error(409, "fusion_stale", f"scan {scan_id!r} has {len(scan.depths)} frames but its fusion "
                         f"covers {scan.fused.covered}: fuse it again ({route})")
        return scan.fused

    def _scan_observation(self, plant_id: str, scan_id: str) -> np.ndarray:
        """A scan's fused points as an observation (fused now when needed), checked as a cloud."""
        return _cloud(self._fuse(plant_id, scan_id).fused.points, f"scan {scan_id}")

    def download_scan_model(self, plant_id: str, scan_id: str) -> np.ndarray:
        return self._fused(plant_id, scan_id).points.copy()

    def download_scan_mesh(self, plant_id: str, scan_id: str) -> bytes:
        return self._fused(plant_id, scan_id).mesh

    # -- crop rows ----------------------------------------------------------------------------

    def plan_row(self, plants: Sequence[Any], observation: Any, view_space: Any, *, visited: Sequence[str] = (),
                 current_view: str | None = None, forbidden: Sequence[str] = (),
                 config: Mapping[str, Any] | None = None, target_coverage: float | None = None,
                 split_distance: float | None = None, overlap_distance: float | None = None,
                 monotone: bool = False, camera: Any = None, idempotency_key: str | None = None) -> RowPlan:
        from tpvp.handlers import RowPlanRequest, plan_row

        body = _ops.row_plan_body(
            plants, observation, view_space, visited=visited, current_view=current_view, forbidden=forbidden,
            config=config, target_coverage=target_coverage, split_distance=split_distance,
            overlap_distance=overlap_distance, monotone=monotone, camera=camera)
        obs = _cloud(observation, "observation")
        key_body = {k: v for k, v in body.items() if k != "observation"}
        key_body["observation_sha256"] = _sha256(obs)

        def handling() -> Any:
            request = RowPlanRequest(
                **_row_fields(body, obs), current_view=body.get("current_view"), config=body.get("config"),
                target_coverage=body.get("target_coverage"), split_distance=body.get("split_distance"),
                overlap_distance=body.get("overlap_distance"), monotone=body["monotone"])
            return _record(plan_row(self._backend(), request))

        return self._kept("row_plan", idempotency_key, repr(sorted(key_body.items())), handling)

    def row_nbv(self, plants: Sequence[Any], observation: Any, view_space: Any, *, visited: Sequence[str] = (),
                forbidden: Sequence[str] = (), camera: Any = None) -> RowNBV:
        from tpvp.handlers import RowNBVRequest, row_next_best_view

        body = _ops.row_nbv_body(plants, observation, view_space, visited=visited, forbidden=forbidden, camera=camera)
        obs = _cloud(observation, "observation")
        chosen = self._handle(row_next_best_view(self._backend(), RowNBVRequest(**_row_fields(body, obs))))
        return RowNBV(plant_ids=[p["id"] for p in body["plants"]], prior_versions=chosen.prior_versions,
                      view=ViewPose.of(chosen.view), gain=float(chosen.choice.gain),
                      gains={k: float(v) for k, v in chosen.choice.gains.items()})

    def _add_row_plan(self, summary: Mapping[str, Any]) -> RowPlan:
        plan_id = f"rowplan_{uuid.uuid4().hex[:16]}"
        model = RowPlan.model_validate({**summary, "id": plan_id, "created_at": _now()})
        with self._lock:
            self._row_plans[plan_id] = model
        return model

    def get_row_plan(self, plan_id: str) -> RowPlan:
        plan = self._row_plans.get(plan_id)
        if plan is None:
            raise _error(404, "row_plan_not_found", f"row plan {plan_id!r} not found")
        return plan

    def list_row_plans(self, *, limit: int = 50, offset: int = 0) -> Page[RowPlan]:
        _ops._page(limit, offset)
        plans = list(reversed(self._row_plans.values()))
        return Page[RowPlan](data=plans[offset: offset + limit], count=len(plans))


# -- library glue -----------------------------------------------------------------------------


def _candidates(body: Mapping[str, Any]) -> Any:
    """The :class:`tpvp.handlers.Candidates` of a ``view_space`` body."""
    from tpvp.handlers import request_candidates

    builder = body.get("builder")
    return request_candidates(
        preset=body.get("preset"), n=body.get("n"), radius=body.get("radius"),
        center=body.get("center", (0.0, 0.0, 0.0)), views=body.get("views"),
        builder=None if builder is None else builder["kind"],
        builder_params=None if builder is None else {k: v for k, v in builder.items() if k != "kind"})


def _row_fields(body: Mapping[str, Any], observation: np.ndarray) -> dict[str, Any]:
    """The fields of :class:`tpvp.handlers.RowNBVRequest` in a row body (``observation`` checked)."""
    from tpvp.handlers import RowMember

    view_space = body.get("view_space")
    return {"plants": [RowMember(p["id"], p.get("position")) for p in body["plants"]], "observation": observation,
            "candidates": None if view_space is None else _library(_candidates, view_space),
            "row_space": body.get("row_view_space"), "visited": body["visited"],
            "forbidden": body.get("forbidden", []), "camera": body.get("camera")}


class _Memory:
    """A backend's records as the handlers' storage (:class:`tpvp.handlers.PlanningStorage` and
    :class:`~tpvp.handlers.IdempotencyStorage`); nothing here waits."""

    def __init__(self, backend: LocalBackend) -> None:
        self._backend = backend

    async def load_prior(self, plant_id: str, version: int | None) -> Any:
        from tpvp.handlers import StoredPrior

        found = self._backend._version(self._backend._plant(plant_id), version)
        return StoredPrior(found.model.version, found.points)

    async def latest_prior(self, plant_id: str) -> Any:
        plant = self._backend._plants.get(plant_id)
        return None if plant is None else await self.load_prior(plant_id, None)

    async def scan_observation(self, plant_id: str, scan_id: str) -> np.ndarray:
        return self._backend._scan_observation(plant_id, scan_id)

    async def load_registration(self, plant_id: str, registration_id: str) -> Any:
        from tpvp.handlers import StoredRegistration

        reg = self._backend._registration(self._backend._plant(plant_id), registration_id)
        return StoredRegistration(reg.model.id, reg.model.prior_version, reg.summary, reg.observation, reg.warped)

    async def add_registration(self, plant_id: str, prior_version: int, summary: Mapping[str, Any],
                               **clouds: np.ndarray) -> Registration:
        return self._backend._add_registration(plant_id, prior_version, summary, **clouds)

    async def add_plan(self, plant_id: str, summary: Mapping[str, Any], scene: Mapping[str, Any]) -> Plan:
        return self._backend._add_plan(plant_id, summary, scene)

    async def add_row_plan(self, summary: Mapping[str, Any]) -> RowPlan:
        return self._backend._add_row_plan(summary)

    async def get_idempotent(self, scope: str, key: str) -> Any:
        return self._backend._idempotent.get((scope, key))

    async def put_idempotent(self, scope: str, key: str, digest: str, result: Any) -> Any:
        from tpvp.handlers import StoredResult

        with self._backend._lock:
            return self._backend._idempotent.setdefault((scope, key), StoredResult(digest, result))
