"""The service's planning steps: a parsed request -> the library's work in a planning process ->
the stored record. The routes parse, call one of these and return the public model.

Everything heavy runs in the compute pool (:mod:`tpvp_service.tasks`); what is checked here (view
spaces, config bounds, the registration's work) is refused before it takes a planning slot.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from starlette.concurrency import run_in_threadpool

from tpvp.data.readers import encode_mesh
from tpvp.errors import InputError
from tpvp.path import Route, check_route_request
from tpvp.viewer import plan_scene
from tpvp.row_inputs import ROW_FIELDS, plant_position, row_settings, row_space
from tpvp.limits import check_frame_count, check_row_plants, check_view_count
from tpvp.scan_inputs import check_frames_see, fusion_config, fusion_plant_scale, fusion_summary
from tpvp.viewspace import check_plan_request, views_of_poses

from . import tasks
from .api.clouds import check_points, parse_inline
from .api.frames import Parsed, camera_of
from .api.viewspaces import build_view_space
from .compute import ComputePool
from .core.config import Settings
from .errors import APIError
from .metrics import Metrics
from .models import (NBVCreate, NBVPublic, PathCreate, PlanCreate, RowNBVCreate, RowNBVPublic, RowPlanCreate,
                     ScanCreate, ViewPublic, library_camera)
from .storage import (FrameRecord, NotFound, PlanRecord, PriorVersionRecord, RegistrationRecord, RowPlanRecord,
                      ScanRecord, Store)
from .storage.store import utcnow

if TYPE_CHECKING:  # the server process never imports the planner (torch): planning processes do
    from tpvp.planner import Approximation


@dataclass(frozen=True)
class Context:
    """What every planning step works with: the request's tenant and the app's services."""

    tenant: str
    store: Store
    settings: Settings
    pool: ComputePool
    metrics: Metrics

    async def compute(self, fn, *args, **kwargs):
        """``fn`` in a planning process, within the request time limit."""
        return await self.pool.run(functools.partial(fn, *args, **kwargs), timeout_s=self.settings.request_timeout_s)


async def register(ctx: Context, plant_id: str, observation: np.ndarray | None, *, prior_version: int | None,
                   config: dict | None, scan_id: str | None = None) -> RegistrationRecord:
    """Register the plant's prior (``prior_version``, default the latest) onto ``observation``, or
    onto the fused frames of the scan ``scan_id`` (the prior is looked up before the fusion)."""
    tasks.check_bounds(config or {}, max_seconds=ctx.settings.request_timeout_s)
    record, prior = await run_in_threadpool(ctx.store.load_prior, ctx.tenant, plant_id, prior_version)
    if scan_id is not None:
        observation = await scan_observation(ctx, plant_id, scan_id)
    tasks.check_work(config, prior_points=len(prior), observation_points=len(observation))
    approximation = await ctx.compute(tasks.register_task, prior, observation, config)
    ctx.metrics.observe_stages(_stages(approximation.seconds))
    return await store_registration(ctx, plant_id, record.version, approximation, observation, scan_id=scan_id)


async def store_registration(ctx: Context, plant_id: str, prior_version: int, approximation: Approximation,
                             observation: np.ndarray, *, scan_id: str | None = None) -> RegistrationRecord:
    """Persist an approximation: its registration's figures and the three clouds."""
    result = {**approximation.summary(), "observation_points": int(len(observation)),
              "approximation_points": int(len(approximation.points)), "scan_id": scan_id}
    return await run_in_threadpool(
        ctx.store.add_registration, ctx.tenant, plant_id, prior_version, result, observation=observation,
        warped=np.asarray(approximation.registration.warped, dtype=np.float64), approximation=approximation.points)


async def plan(ctx: Context, plant_id: str, body: PlanCreate) -> PlanRecord:
    """One planning cycle from a stored registration or an inline observation (registered first,
    and that registration stored too)."""
    space, forbidden, costs = await _view_space(ctx, body.view_space)
    camera = library_camera(body.camera)
    overrides = dict(body.config or {})
    if body.path_metric is not None:
        overrides["path"] = {**overrides.get("path", {}), "metric": body.path_metric}
    tasks.check_bounds(overrides, max_seconds=ctx.settings.request_timeout_s)
    forbidden = [*forbidden, *body.forbidden]
    check_plan_request(space, visited=body.visited, current_view=body.current_view, forbidden=forbidden,
                       view_costs=costs)
    registration = scale = None
    if body.registration_id is not None:
        from tpvp.planner import restored_registration

        reg, arrays = await run_in_threadpool(ctx.store.load_registration, ctx.tenant, plant_id, body.registration_id)
        observation, prior_version, prior = arrays["observation"], reg.prior_version, None  # the warp replaces the prior
        registration, scale = restored_registration(reg.result, arrays["warped"]), reg.result.get("plant_scale")
    else:
        observation = parse_inline(body.observation, ctx.settings, name="observation") if body.observation else None
        record, prior = await run_in_threadpool(ctx.store.load_prior, ctx.tenant, plant_id, body.prior_version)
        if body.scan_id is not None:
            observation = await scan_observation(ctx, plant_id, body.scan_id)
        tasks.check_work(overrides or None, prior_points=len(prior), observation_points=len(observation))
        prior_version = record.version
    approximation, result = await ctx.compute(
        tasks.plan_task, prior, observation, space, visited=body.visited, current_view=body.current_view,
        forbidden=forbidden, view_costs=costs, overrides=overrides or None,
        registration=registration, registration_scale=scale, camera=camera)
    ctx.metrics.observe_stages(_stages(result.stage_seconds))
    ctx.metrics.solver_status.labels(status=result.solver_status).inc()
    registration_id = body.registration_id
    if registration is None and approximation.registration is not None:
        registration_id = (await store_registration(ctx, plant_id, prior_version, approximation, observation,
                                                    scan_id=body.scan_id)).id
    cfg = tasks.planner_config(overrides or None)
    stored = {
        **result.summary(path=body.include_path), "prior_version": prior_version, "registration_id": registration_id,
        # what the plan's 3D page draws besides the plan (not part of PlanPublic)
        "scene": plan_scene(space, visited=body.visited, current_view=body.current_view,
                            path_metric=cfg.path.metric, sphere_radius=cfg.path.sphere_radius),
    }
    return await run_in_threadpool(ctx.store.add_plan, ctx.tenant, plant_id, stored)


async def next_best_view(ctx: Context, plant_id: str, body: NBVCreate) -> NBVPublic:
    """The next best view; ``prior_guided`` needs the plant's prior (404 without the plant)."""
    space, forbidden, _ = await _view_space(ctx, body.view_space)
    observation = parse_inline(body.observation, ctx.settings, name="observation") if body.observation else None
    prior = None
    if body.method == "prior_guided":
        try:
            _, prior = await run_in_threadpool(ctx.store.load_prior, ctx.tenant, plant_id, None)
        except NotFound:
            raise APIError(404, "plant_not_found", f"plant {plant_id!r} not found (prior_guided needs its prior; "
                           "use method information_gain on a first cycle)") from None
    if body.scan_id is not None:
        observation = await scan_observation(ctx, plant_id, body.scan_id)
    choice = await ctx.compute(tasks.nbv_task, prior, observation, space, body.visited, body.method,
                               library_camera(body.camera), body.plant_scale, [*forbidden, *body.forbidden])
    view = space.get(choice.view_id)
    return NBVPublic(plant_id=plant_id, view=ViewPublic(**view.summary()),
                     gain=float(choice.gain), gains={str(k): float(v) for k, v in choice.gains.items()},
                     method=body.method)


# ------------------------------------------------------------------------------------------
# Scans


async def create_scan(ctx: Context, plant_id: str, body: ScanCreate) -> ScanRecord:
    """A new scan of ``plant_id`` (no plant needed): its camera checked and its fusion overrides
    validated now, so a scan that cannot be fused is refused before any frame is sent."""
    camera = camera_of(body.camera, ctx.settings)
    fusion_config(body.fusion)
    return await run_in_threadpool(ctx.store.add_scan, ctx.tenant, plant_id, camera=camera.to_dict(),
                                   depth_scale=body.depth_scale, fusion_config=dict(body.fusion or {}),
                                   label=body.label, keep=ctx.settings.keep_scans)


async def add_frames(ctx: Context, plant_id: str, scan_id: str, count: int,
                     parse: Callable[[ScanRecord], list[Parsed]]) -> list[FrameRecord]:
    """Check ``count`` frames with ``parse`` and that each looks at the plant (the latest prior's
    bounding box, else the scan's earlier frames: :func:`tpvp.scan_inputs.check_frames_see`),
    every one before any is stored, and append them."""
    scan = await run_in_threadpool(ctx.store.get_scan, ctx.tenant, plant_id, scan_id)
    check_frame_count(scan.frame_count, count, ctx.settings.max_scan_frames)
    frames = await run_in_threadpool(parse, scan)
    prior_box = await run_in_threadpool(_prior_box, ctx.store, ctx.tenant, plant_id)
    await run_in_threadpool(check_frames_see, [f.frame for f in frames], [f.name for f in frames],
                            prior_points=prior_box, records=[r.meta for r in scan.frames])
    return await run_in_threadpool(ctx.store.add_frames, ctx.tenant, plant_id, scan_id,
                                   [(f.frame.depth, f.record) for f in frames], max_frames=ctx.settings.max_scan_frames)


def _prior_box(store: Store, tenant: str, plant_id: str) -> np.ndarray | None:
    """The (2, 3) corners of the latest prior's bounding box (its stored metadata), or None."""
    try:
        prior = store.get_version(tenant, plant_id, None)
    except NotFound:
        return None
    return np.array([prior.bbox_min, prior.bbox_max], dtype=np.float64)


async def fuse_scan(ctx: Context, plant_id: str, scan_id: str) -> tuple[ScanRecord, np.ndarray | None]:
    """The scan with a fusion of all its frames: the stored one when it covers them (no points
    returned), else a new one fused in a planning process and stored (with its points).

    The plant scale is the plant's latest prior's when it has one (the cycle's planning lengths),
    unless the scan's overrides give a number; a first cycle's is measured on the frames."""
    scan = await run_in_threadpool(ctx.store.get_scan, ctx.tenant, plant_id, scan_id)
    if scan.fusion_current:
        return scan, None
    if scan.frame_count == 0:
        raise InputError(f"scan {scan_id!r} has no frames to fuse: add frames first", "empty_scan")
    config = fusion_config(scan.fusion_config)
    scan, depths = await run_in_threadpool(ctx.store.load_frames, ctx.tenant, plant_id, scan_id)
    scale = await run_in_threadpool(_fusion_scale, ctx.store, ctx.tenant, plant_id, config)
    model = await ctx.compute(tasks.fuse_task, depths, [f.meta for f in scan.frames], scan.fusion_config, scale)
    ctx.metrics.observe_stages({"fusion": model.seconds["total"]})
    summary = {**fusion_summary(model), "frame_count": len(depths), "created_at": utcnow().isoformat()}
    mesh = await run_in_threadpool(encode_mesh, model.vertices, model.triangles)
    stored = await run_in_threadpool(ctx.store.store_fusion, ctx.tenant, plant_id, scan_id, covered=len(depths),
                                     summary=summary, points=model.points, mesh=mesh)
    return stored, model.points


def _fusion_scale(store: Store, tenant: str, plant_id: str, config) -> float | None:
    try:
        _, prior = store.load_prior(tenant, plant_id, None)
    except NotFound:
        prior = None
    return fusion_plant_scale(config, prior)


async def scan_observation(ctx: Context, plant_id: str, scan_id: str) -> np.ndarray:
    """The fused points of a scan as a cycle's observation (fused now when the stored fusion is
    missing or stale), with the checks of an uploaded cloud."""
    return (await _fused_points(ctx, plant_id, scan_id))[1]


async def _fused_points(ctx: Context, plant_id: str, scan_id: str) -> tuple[ScanRecord, np.ndarray]:
    scan, points = await fuse_scan(ctx, plant_id, scan_id)
    if points is None:
        _, points = await run_in_threadpool(ctx.store.load_scan_points, ctx.tenant, plant_id, scan_id)
    return scan, check_points(points, ctx.settings, name=f"scan {scan_id}")


async def prior_from_scan(ctx: Context, plant_id: str, scan_id: str, *, label: str | None, if_match: str | None,
                          if_none_match: str | None) -> tuple[PriorVersionRecord, bool]:
    """A scan's fused model as the plant's next prior version (the preconditions are checked
    before the fusion too, so a refused write fuses nothing)."""
    await run_in_threadpool(ctx.store.check_prior_write, ctx.tenant, plant_id, if_match=if_match,
                            if_none_match=if_none_match)
    scan, points = await _fused_points(ctx, plant_id, scan_id)
    return await run_in_threadpool(ctx.store.put_prior, ctx.tenant, plant_id, points,
                                   label=scan.label if label is None else label, if_match=if_match,
                                   if_none_match=if_none_match)


async def path(ctx: Context, body: PathCreate) -> Route:
    """The shortest open path through the request's views."""
    ids = [v.id for v in body.views]
    check_route_request(ids, body.start, ctx.settings.max_views)
    # the path uses no orientation, but a non-unit one is the caller's mistake all the same
    views_of_poses([(v.id, v.position, v.orientation) for v in body.views])
    positions = np.array([v.position for v in body.views], dtype=np.float64)
    route = await ctx.compute(tasks.path_task, ids, positions, body.start, body.metric, body.center, body.radius,
                              ctx.settings.max_views)
    ctx.metrics.observe_stages({"path": route.seconds})
    return route


async def _view_space(ctx: Context, spec):
    """The request's view space, built off the event loop (a Poisson-disk builder of 5000 views
    takes a while; the server keeps answering meanwhile)."""
    return await run_in_threadpool(build_view_space, spec, ctx.settings)


def _stages(seconds: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in seconds.items() if k != "total"}


# ------------------------------------------------------------------------------------------
# Crop rows


async def plan_row(ctx: Context, body: RowPlanCreate) -> RowPlanRecord:
    """One cycle of a row segment (:func:`tpvp.rows.plan_row`), every plant from its latest prior."""
    overrides = dict(body.config or {})
    tasks.check_bounds(overrides, max_seconds=ctx.settings.request_timeout_s)
    inputs = await _row_inputs(ctx, body, overrides or None)
    row = {"monotone": body.monotone,
           **row_settings({name: getattr(body, name) for name in ROW_FIELDS}, overrides)}
    result = await ctx.compute(
        tasks.row_plan_task, inputs.plant_tuples(), inputs.observation, inputs.space,
        visited=body.visited, current_view=body.current_view, forbidden=inputs.forbidden,
        view_costs=inputs.costs, overrides=overrides or None, row=row, camera=inputs.camera)
    ctx.metrics.observe_stages(_stages(result.stage_seconds))
    ctx.metrics.solver_status.labels(status=result.solver_status).inc()
    stored = {**result.summary({i: position for i, _, _, position in inputs.plants}), "monotone": body.monotone}
    versions = {i: version for i, version, _, _ in inputs.plants}
    stored["plants"] = [{**p, "prior_version": versions[p["plant_id"]]} for p in stored["plants"]]
    return await run_in_threadpool(ctx.store.add_row_plan, ctx.tenant, stored, keep=ctx.settings.keep_row_plans)


async def row_next_best_view(ctx: Context, body: RowNBVCreate) -> RowNBVPublic:
    """The row's next-best view (:func:`tpvp.rows.row_next_best_view`) from every plant's latest prior."""
    inputs = await _row_inputs(ctx, body, None)
    choice = await ctx.compute(tasks.row_nbv_task, inputs.plant_tuples(), inputs.observation, inputs.space,
                               visited=body.visited, forbidden=inputs.forbidden, camera=inputs.camera)
    view = inputs.space.get(choice.view_id)
    return RowNBVPublic(
        plant_ids=[i for i, _, _, _ in inputs.plants], prior_versions={i: v for i, v, _, _ in inputs.plants},
        view=ViewPublic(**view.summary()),
        gain=float(choice.gain), gains={str(k): float(v) for k, v in choice.gains.items()})


@dataclass(frozen=True)
class _RowRequest:
    """A row request's inputs, checked: ``plants`` ``(id, prior version, prior, position)``, the
    candidates, their forbidden ids (the view space's and the request's) and per-view costs."""

    plants: list[tuple[str, int, Any, Any]]
    observation: np.ndarray
    space: Any
    forbidden: list[str]
    costs: dict[str, float] | None
    camera: Any

    def plant_tuples(self) -> list[tuple[str, Any, Any]]:
        return [(i, prior, position) for i, _, prior, position in self.plants]


async def _row_inputs(ctx: Context, body: RowPlanCreate | RowNBVCreate, overrides: dict | None) -> _RowRequest:
    """The plants, observation, candidates and camera of a row request, refused (4xx) before any
    planning: too many plants, too many views, a bad cloud or camera, a plant that is unknown or
    another tenant's (404), a prior or observation over the registration's bound of ``overrides``."""
    check_row_plants([p.id for p in body.plants], ctx.settings.max_row_plants)
    space = forbidden = costs = None
    if body.view_space is not None:
        space, forbidden, costs = await _view_space(ctx, body.view_space)
    else:
        check_view_count(body.row_view_space.n, ctx.settings.max_views)
    camera = library_camera(body.camera)
    observation = parse_inline(body.observation, ctx.settings, name="observation")
    plants = await run_in_threadpool(_load_row, ctx.store, ctx.tenant, body)
    for _, _, prior, _ in plants:  # the registration bound holds for each plant
        tasks.check_work(overrides, prior_points=len(prior), observation_points=len(observation))
    if space is None:
        space = await run_in_threadpool(row_space, body.row_view_space.model_dump(),
                                        [p[3] for p in plants], [p[2] for p in plants])
        forbidden, costs = [], None
    return _RowRequest(plants, observation, space, [*forbidden, *body.forbidden], costs, camera)


def _load_row(store: Store, tenant: str, body: RowPlanCreate | RowNBVCreate) -> list[tuple[str, int, Any, Any]]:
    """``(id, prior version, prior (N, 3), position (3,))`` per plant: its latest prior (404
    ``plant_not_found`` naming a plant that is unknown or another tenant's)."""
    out = []
    for plant in body.plants:
        record, prior = store.load_prior(tenant, plant.id, None)
        position = plant_position(prior) if plant.position is None else plant.position
        out.append((plant.id, record.version, prior, position))
    return out
