"""The in-process backend: the service's behaviour, run by the ``tpvp`` library in this process.

:meth:`Client.in_process` puts this behind the same facade as the HTTP backend (as
qdrant-client's local mode does): same methods, same result models, same error classes and
codes (``plant_not_found`` 404, ``precondition_failed`` 412, ``precondition_required`` 428,
``invalid_input`` 422, ...), same ``If-Match`` / ``Idempotency-Key`` rules. State lives in memory
and ends with the client. Useful for notebooks, tests, and a robot that plans on board.

It runs the same library calls the service's workers run (registration, inflation, the cycle
planner, the NBV functions, the path solver), so a plan made here and one made by a server from
the same inputs agree; ``tests/clients/test_congruence.py`` checks that.

The heavy library modules are imported on first use only.
"""

from __future__ import annotations

import hashlib
import math
import threading
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Mapping, Sequence

import numpy as np

from tpvp_client import _ops
from tpvp_client.errors import APIStatusError, status_error
from tpvp_client.files import as_points
from tpvp_client.models import (
    NBV,
    BoundingBox,
    Health,
    Page,
    PathLeg,
    PathPlan,
    Plan,
    Plant,
    PriorVersion,
    Ready,
    Registration,
    ViewPose,
)

__all__ = ["LocalBackend"]

#: The service's default limits (``TPVP_MAX_POINTS``, ``TPVP_MAX_VIEWS``, ``TPVP_MAX_EXTENT_M``).
MAX_POINTS = 500_000
MAX_VIEWS = 2000
MAX_EXTENT_M = 5.0
MIN_POINTS = 10


def _now() -> datetime:
    return datetime.now(timezone.utc)


def _error(status: int, code: str, message: str) -> APIStatusError:
    return status_error(status, code, message)


def _invalid(message: str, code: str = "invalid_input") -> APIStatusError:
    return _error(422, code, message)


def _sha256(points: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(points, dtype="<f8").tobytes()).hexdigest()


def _etag(version: int, sha: str) -> str:
    return f'"v{version}-{sha[:16]}"'


def _etag_matches(header: str, etag: str) -> bool:
    tags = [t.strip() for t in header.split(",")]
    return any(t == "*" or t == etag for t in tags)


def _cloud(points: Any, name: str) -> np.ndarray:
    """The service's checks of an uploaded cloud, raising the same 422 errors."""
    try:
        pts = as_points(points, name)
    except ValueError as exc:
        raise _invalid(str(exc), "invalid_cloud") from None
    if len(pts) > MAX_POINTS:
        raise _error(422, "too_many_points", f"{name}: {len(pts)} points exceed the limit of {MAX_POINTS}")
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    if extent > MAX_EXTENT_M:
        hint = " - it looks like millimetres sent as metres: divide the coordinates by 1000" if extent / 1000.0 <= MAX_EXTENT_M else ""
        raise _invalid(f"{name}: bounding-box diagonal {extent:.3g} m exceeds {MAX_EXTENT_M:g} m{hint}",
                       "implausible_extent")
    return pts


@dataclass
class _Version:
    model: PriorVersion
    points: np.ndarray


@dataclass
class _Registration:
    model: Registration
    result: Any  # tpvp.registration.RegistrationResult
    observation: np.ndarray
    approximation: np.ndarray


@dataclass
class _Plant:
    plant_id: str
    created_at: datetime
    updated_at: datetime
    versions: list[_Version] = field(default_factory=list)
    registrations: dict[str, _Registration] = field(default_factory=dict)
    plans: dict[str, Plan] = field(default_factory=dict)


class LocalBackend:
    """In-memory plants and the library's planning, with the service's semantics."""

    def __init__(self, *, planner_config: Any = None, tenant: str = "local") -> None:
        self.tenant = tenant
        self._config = planner_config
        self._plants: dict[str, _Plant] = {}
        self._idempotent: dict[tuple[str, str], tuple[str, Any]] = {}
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

    def _planner_config(self, overrides: Mapping[str, Any] | None) -> Any:
        from pydantic import ValidationError

        from tpvp.planner import config_with_overrides

        try:
            return config_with_overrides(overrides, base=self._config)
        except ValidationError as exc:
            raise _invalid(f"config: {exc}") from None
        except ValueError as exc:  # an unknown setting or profile
            raise _invalid(str(exc)) from None

    def _idempotent_call(self, scope: str, key: str | None, body: Any, fn: Any) -> Any:
        """Replay the stored result of ``key``; the same key with another body is a 422."""
        if key is None:
            return fn()
        digest = hashlib.sha256(repr(body).encode()).hexdigest()
        with self._lock:
            stored = self._idempotent.get((scope, key))
            if stored is not None:
                if stored[0] != digest:
                    raise _invalid("Idempotency-Key reused with a different request body", "idempotency_key_reused")
                return stored[1]
            result = fn()
            self._idempotent[(scope, key)] = (digest, result)
            return result

    @staticmethod
    def _library(fn: Any, *args: Any, **kwargs: Any) -> Any:
        """Run a library call, mapping its errors as the service does (one place)."""
        from tpvp.errors import CloudFormatError, PlanningError, RegistrationError, SolverError, TPVPError

        try:
            return fn(*args, **kwargs)
        except CloudFormatError as exc:
            raise _invalid(str(exc), "invalid_cloud") from None
        except RegistrationError as exc:
            raise _invalid(str(exc), "registration_failed") from None
        except SolverError as exc:
            raise _error(503, "solver_failed", str(exc)) from None
        except PlanningError as exc:
            raise _invalid(str(exc), "planning_failed") from None
        except TPVPError as exc:
            raise _invalid(str(exc), "tpvp_error") from None
        except ValueError as exc:
            raise _invalid(str(exc)) from None

    # -- health -------------------------------------------------------------------------------

    def health(self) -> Health:
        return Health(status="ok")

    def ready(self) -> Ready:
        return Ready(status="ready", database=True, workers=True, schema_version=None)

    # -- plants and priors --------------------------------------------------------------------

    def put_prior(self, plant_id: str, points: Any, *, label: str | None = None,
                  if_match: str | None = None, create_only: bool = False) -> PriorVersion:
        _ops.check_plant_id(plant_id)
        if if_match is not None and create_only:
            raise ValueError("give at most one of if_match and create_only")
        pts = _cloud(points, "prior")
        with self._lock:
            plant = self._plants.get(plant_id)
            now = _now()
            if plant is None:
                if if_match is not None:
                    raise _error(412, "precondition_failed", f"plant {plant_id!r} does not exist (If-Match given)")
                plant = _Plant(plant_id, now, now)
            else:
                current = plant.versions[-1].model
                if create_only:
                    raise _error(412, "precondition_failed", f"plant {plant_id!r} already exists (If-None-Match: *)")
                if if_match is None:
                    raise _error(428, "precondition_required",
                                 f"plant {plant_id!r} exists: send If-Match with its ETag to replace the prior")
                if not _etag_matches(if_match, current.etag):
                    raise _error(412, "precondition_failed",
                                 f"If-Match does not match the current version {current.version} of {plant_id!r}")
            number = len(plant.versions) + 1
            sha = _sha256(pts)
            model = PriorVersion(
                plant_id=plant_id, version=number, etag=_etag(number, sha), point_count=len(pts),
                bbox=BoundingBox(min=pts.min(axis=0).tolist(), max=pts.max(axis=0).tolist()),
                sha256=sha, label=label, created_at=now,
                cloud_url=f"/v1/plants/{plant_id}/prior/versions/{number}/cloud",
            )
            plant.versions.append(_Version(model, pts.copy()))
            plant.updated_at = now
            self._plants[plant_id] = plant
            return model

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
            plant = self._plant(plant_id)
            current = plant.versions[-1].model
            if if_match is not None and not _etag_matches(if_match, current.etag):
                raise _error(412, "precondition_failed",
                             f"If-Match does not match the current version {current.version} of {plant_id!r}")
            del self._plants[plant_id]

    def get_prior(self, plant_id: str, version: int | None = None) -> PriorVersion:
        return self._version(self._plant(plant_id), version).model

    def list_versions(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[PriorVersion]:
        _ops._page(limit, offset)
        versions = self._plant(plant_id).versions
        return Page[PriorVersion](data=[v.model for v in versions[offset: offset + limit]], count=len(versions))

    def download_prior(self, plant_id: str, version: int) -> np.ndarray:
        return self._version(self._plant(plant_id), version).points.copy()

    # -- registration -------------------------------------------------------------------------

    def register(self, plant_id: str, observation: Any, *, prior_version: int | None = None,
                 config: Mapping[str, Any] | None = None, idempotency_key: str | None = None) -> Registration:
        plant = self._plant(plant_id)
        obs = _cloud(observation, "observation")
        body = (plant_id, _sha256(obs), prior_version, sorted((config or {}).items()))
        return self._idempotent_call(
            f"register:{plant_id}", idempotency_key, body,
            lambda: self._register(plant, obs, prior_version, config),
        )

    def _register(self, plant: _Plant, obs: np.ndarray, prior_version: int | None,
                  overrides: Mapping[str, Any] | None) -> Registration:
        cfg = self._planner_config(overrides)
        version = self._version(plant, prior_version)
        from tpvp.planner import register_and_inflate

        out = self._library(register_and_inflate, version.points, obs, cfg)
        result, approximation, seconds = out.registration, out.points, dict(out.seconds)
        reg_id = f"reg_{uuid.uuid4().hex[:20]}"
        model = Registration(
            id=reg_id, plant_id=plant.plant_id, prior_version=version.model.version, created_at=_now(),
            chamfer_before=float(result.chamfer_before), chamfer_after=float(result.chamfer_after),
            iterations=int(result.iterations), converged=bool(result.converged),
            low_confidence=bool(result.low_confidence), message=result.message or None,
            profile=getattr(result, "profile", None), alignment=result.alignment, observation_points=len(obs), approximation_points=len(approximation),
            approximation_url=f"/v1/plants/{plant.plant_id}/registrations/{reg_id}/approximation",
            seconds=seconds, plant_scale=float(out.plant_scale),
        )
        with self._lock:
            plant.registrations[reg_id] = _Registration(model, result, obs, approximation)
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
             idempotency_key: str | None = None) -> Plan:
        body = _ops.plan_body(
            view_space, visited=visited, current_view=current_view, forbidden=forbidden,
            registration_id=registration_id,
            observation=observation, prior_version=prior_version, config=config,
            include_path=include_path, path_metric=path_metric, camera=camera,
        )
        plant = self._plant(plant_id)
        key_body = {k: v for k, v in body.items() if k != "observation"}
        if observation is not None:
            key_body["observation_sha256"] = _sha256(as_points(observation, "observation"))
        return self._idempotent_call(
            f"plan:{plant_id}", idempotency_key, repr(sorted(key_body.items())),
            lambda: self._plan(plant, body, observation),
        )

    def _plan(self, plant: _Plant, body: dict[str, Any], observation: Any) -> Plan:
        space, forbidden, costs = _view_space(body["view_space"])
        overrides = dict(body.get("config") or {})
        if body.get("path_metric") is not None:
            overrides["path"] = {**overrides.get("path", {}), "metric": body["path_metric"]}
        cfg = self._planner_config(overrides)
        if body.get("registration_id") is not None:
            reg = self._registration(plant, body["registration_id"])
        else:
            reg_model = self._register(plant, _cloud(observation, "observation"), body.get("prior_version"), body.get("config"))
            reg = plant.registrations[reg_model.id]
        version = self._version(plant, reg.model.prior_version)
        from tpvp.planner import plan_cycle
        from tpvp.sim.camera import camera_from

        camera = self._library(camera_from, body.get("camera"))
        result = self._library(
            plan_cycle, version.points, reg.observation, space, visited=body["visited"],
            current_view=body.get("current_view"), forbidden=[*forbidden, *body.get("forbidden", [])],
            view_costs=costs or None,
            config=cfg, registration=reg.result, camera=camera,
        )
        path = None
        if body["include_path"]:
            path = _path_of(result, space, body.get("current_view") or (body["visited"] or [None])[-1], cfg)
        plan_id = f"plan_{uuid.uuid4().hex[:20]}"
        model = Plan(
            id=plan_id, plant_id=plant.plant_id, prior_version=reg.model.prior_version,
            registration_id=reg.model.id, created_at=_now(),
            views=[ViewPose.of(v) for v in result.views], predicted_coverage=float(result.predicted_coverage),
            uncovered_voxels=int(result.uncovered_voxels), solver_status=str(result.solver_status),
            objective=_finite_or_none(result.objective), bound=_finite_or_none(result.bound), path=path,
            stage_seconds={k: float(v) for k, v in result.stage_seconds.items()}, flags=list(result.flags),
            plant_scale=float(result.plant_scale),
        )
        with self._lock:
            plant.plans[plan_id] = model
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

    def nbv(self, plant_id: str, observation: Any, view_space: Any, *, visited: Sequence[str] = (),
            method: str = "prior_guided", camera: Any = None, plant_scale: float | str = "auto") -> NBV:
        body = _ops.nbv(plant_id, observation, view_space, visited=visited, method=method, camera=camera,
                        plant_scale=plant_scale).spec.json
        space, _, _ = _view_space(body["view_space"])
        obs = _cloud(observation, "observation")
        from tpvp import nbv as nbv_lib
        from tpvp.sim.camera import camera_from

        cam = self._library(camera_from, body.get("camera"))
        options = {"camera": cam, "plant_scale": plant_scale}
        if method == "prior_guided":
            prior = self._plant(plant_id).versions[-1].points
            choice = self._library(nbv_lib.prior_guided, prior, obs, space, list(visited), **options)
        else:
            choice = self._library(nbv_lib.information_gain, obs, space, list(visited), **options)
        return NBV(
            plant_id=plant_id, view=ViewPose.of(space.get(choice.view_id)), gain=float(choice.gain),
            gains={k: float(v) for k, v in choice.gains.items()}, method=method,
        )

    def path(self, views: Sequence[Any], *, start: str | None = None, metric: str = "euclidean",
             center: Sequence[float] = (0.0, 0.0, 0.0), radius: float | None = None) -> PathPlan:
        body = _ops.path_body(views, start=start, metric=metric, center=center, radius=radius)
        ids = [v["id"] for v in body["views"]]
        if len(set(ids)) != len(ids):
            raise _error(422, "validation_error", "view ids must be unique")
        if start is not None and start not in ids:
            raise _error(422, "validation_error", "`start` must be the id of one of `views`")
        if len(ids) > MAX_VIEWS:
            raise _error(422, "too_many_views", f"{len(ids)} views exceed the limit of {MAX_VIEWS}")
        positions = np.array([v["position"] for v in body["views"]], dtype=np.float64)
        return self._library(_solve_path, positions, ids, None if start is None else ids.index(start),
                             metric, list(body["center"]), radius)


# -- library glue (what the service's workers do) ---------------------------------------------


def _finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _view_space(body: Mapping[str, Any]):
    """The library view space of a ``view_space`` body, its forbidden ids and per-view costs."""
    from tpvp.viewspace import PAPER_VIEW_RADIUS, View, ViewSpace, build, by_name

    if body.get("builder") is not None:
        params = {k: v for k, v in body["builder"].items() if k != "kind"}
        if int(params.get("n", 1000)) > MAX_VIEWS:
            raise _error(422, "too_many_views", f"{params['n']} views exceed the limit of {MAX_VIEWS}")
        return build(body["builder"]["kind"], **params), [], {}
    center = body.get("center", [0.0, 0.0, 0.0])
    if body.get("preset") is not None:
        radius = body.get("radius") or PAPER_VIEW_RADIUS
        space = by_name(body["preset"], n=body.get("n"), radius=radius, center=center)
        return space, [], {}
    views, forbidden, costs = [], [], {}
    for item in body["views"]:
        q = np.asarray(item["orientation"], dtype=np.float64)
        views.append(View(item["id"], np.asarray(item["position"], dtype=np.float64), q / np.linalg.norm(q)))
        if item.get("reachable") is False:
            forbidden.append(item["id"])
        if item.get("cost") is not None:
            costs[item["id"]] = float(item["cost"])
    if len(views) > MAX_VIEWS:
        raise _error(422, "too_many_views", f"{len(views)} views exceed the limit of {MAX_VIEWS}")
    center = np.asarray(center, dtype=np.float64)
    radius = body.get("radius")
    if radius is None:
        positions = np.array([v.position for v in views])
        radius = float(np.linalg.norm(positions - center, axis=1).mean()) or PAPER_VIEW_RADIUS
    return ViewSpace(tuple(views), center, radius, "custom"), forbidden, costs


def _path_of(result: Any, space: Any, start: str | None, cfg: Any) -> PathPlan | None:
    from tpvp.path import cost_matrix

    ids = ([start] if start is not None else []) + [v.id for v in result.views]
    if not ids:
        return None
    positions = np.array([space.get(i).position for i in ids])
    metric = cfg.path.metric
    costs = cost_matrix(positions, metric=metric, center=space.center,
                        radius=cfg.path.sphere_radius * result.plant_scale)
    legs = [PathLeg(source=ids[i], target=ids[i + 1], cost=float(costs[i, i + 1])) for i in range(len(ids) - 1)]
    method = result.path.method if result.path is not None else "trivial"
    optimal = bool(result.path.optimal) if result.path is not None else True
    return PathPlan(order=ids, legs=legs, total_cost=float(sum(l.cost for l in legs)), metric=metric,
                    method=method, optimal=optimal)


def _solve_path(positions: np.ndarray, ids: list[str], start: int | None, metric: str,
                center: list[float], radius: float | None) -> PathPlan:
    from tpvp.path import PathConfig, cost_matrix, shortest_path

    cfg = PathConfig()
    radius = cfg.sphere_radius if radius is None else radius
    costs = cost_matrix(positions, metric=metric, center=center, radius=radius)
    if start is None:  # a free start: a zero-cost virtual node in front, dropped afterwards
        padded = np.pad(costs, ((1, 0), (1, 0)))
        result = shortest_path(padded, start=0, exact_max_nodes=cfg.exact_max_nodes, time_limit_s=cfg.time_limit_s)
        order = [i - 1 for i in result.order[1:]]
    else:
        result = shortest_path(costs, start=start, exact_max_nodes=cfg.exact_max_nodes, time_limit_s=cfg.time_limit_s)
        order = list(result.order)
    legs = [PathLeg(source=ids[a], target=ids[b], cost=float(costs[a, b])) for a, b in zip(order, order[1:])]
    return PathPlan(order=[ids[i] for i in order], legs=legs, total_cost=float(sum(l.cost for l in legs)),
                    metric=metric, method=result.method, optimal=bool(result.optimal))
