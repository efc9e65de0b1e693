"""The service's planning steps: a parsed request -> the library's handler -> the stored record.
The routes parse, call one of these and return the public model.

Each planning request is :mod:`tpvp.handlers`' handler, run over :class:`ServiceStorage` (the
tenant's part of the :class:`~tpvp_service.storage.Store`); everything heavy runs in the
compute pool (:func:`tpvp_service.tasks.run_task`). What the handlers check (view spaces, config
bounds, the registration's work) is refused before it takes a planning slot.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
from starlette.concurrency import run_in_threadpool

from tpvp import handlers
from tpvp.arm.plan import arm_request
from tpvp.data.readers import encode_mesh
from tpvp.errors import InputError
from tpvp.handlers import (ArmPath, Backend, Candidates, Limits, NBVRequest, PathRequest, PlanRequest, RegisterRequest,
                           RowMember, RowNBVRequest, RowPlanRequest, StoredPrior, StoredRegistration, StoredResult)
from tpvp.limits import check_frame_count
from tpvp.path import Route
from tpvp.scan_inputs import check_frames_see, fusion_config, fusion_plant_scale, fusion_summary

from . import tasks
from .api.clouds import check_points, parse_inline
from .api.frames import Parsed, camera_of
from .api.viewspaces import build_view_space
from .compute import ComputePool
from .core.config import Settings
from .metrics import Metrics
from .models import (NBVCreate, NBVPublic, PathCreate, PlanCreate, RowNBVCreate, RowNBVPublic, RowPlanCreate,
                     ScanCreate, ViewPublic, library_camera)
from .storage import (FrameRecord, NotFound, PlanRecord, PriorVersionRecord, RegistrationRecord, RowPlanRecord,
                      ScanRecord, Store)
from .storage.timestamps import utcnow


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

    def backend(self) -> Backend:
        """The handlers' :class:`~tpvp.handlers.Backend`: this tenant's storage, the compute pool,
        the request limits of the settings."""
        limits = Limits(max_seconds=self.settings.request_timeout_s, max_views=self.settings.max_views,
                        max_row_plants=self.settings.max_row_plants)
        return Backend(ServiceStorage(self), compute=functools.partial(self.compute, tasks.run_task), limits=limits)


@dataclass(frozen=True)
class ServiceStorage:
    """:class:`tpvp.handlers.PlanningStorage` and :class:`~tpvp.handlers.IdempotencyStorage` over
    the store, for the context's tenant (every store call off the event loop)."""

    ctx: Context

    def _call(self, method: Callable[..., Any], *args: Any, **kwargs: Any):
        return run_in_threadpool(method, self.ctx.tenant, *args, **kwargs)

    async def load_prior(self, plant_id: str, version: int | None) -> StoredPrior:
        record, points = await self._call(self.ctx.store.load_prior, plant_id, version)
        return StoredPrior(record.version, points)

    async def latest_prior(self, plant_id: str) -> StoredPrior | None:
        try:
            return await self.load_prior(plant_id, None)
        except NotFound:
            return None

    async def scan_observation(self, plant_id: str, scan_id: str) -> np.ndarray:
        return await scan_observation(self.ctx, plant_id, scan_id)

    async def load_registration(self, plant_id: str, registration_id: str) -> StoredRegistration:
        record, arrays = await self._call(self.ctx.store.load_registration, plant_id, registration_id)
        return StoredRegistration(record.id, record.prior_version, record.result, arrays["observation"],
                                  arrays["warped"])

    async def add_registration(self, plant_id: str, prior_version: int, summary: Mapping[str, Any], *,
                               observation: np.ndarray, warped: np.ndarray,
                               approximation: np.ndarray) -> RegistrationRecord:
        return await self._call(self.ctx.store.add_registration, plant_id, prior_version, dict(summary),
                                observation=observation, warped=warped, approximation=approximation)

    async def add_plan(self, plant_id: str, summary: Mapping[str, Any], scene: Mapping[str, Any]) -> PlanRecord:
        # the scene is what the plan's 3D page draws besides the plan (not part of PlanPublic)
        return await self._call(self.ctx.store.add_plan, plant_id, {**summary, "scene": scene})

    async def add_row_plan(self, summary: Mapping[str, Any]) -> RowPlanRecord:
        return await self._call(self.ctx.store.add_row_plan, dict(summary), keep=self.ctx.settings.keep_row_plans)

    async def get_idempotent(self, scope: str, key: str) -> StoredResult | None:
        """A kept ``(status, JSON payload)`` answer."""
        kept = await self._call(self.ctx.store.get_idempotent, scope, key, ttl_s=self.ctx.settings.idempotency_ttl_s)
        return None if kept is None else StoredResult(kept.body_hash, (kept.status, kept.response))

    async def put_idempotent(self, scope: str, key: str, digest: str, result: tuple[int, Any]) -> StoredResult:
        status, payload = result
        kept = await self._call(self.ctx.store.put_idempotent, scope, key, digest, status, payload,
                                ttl_s=self.ctx.settings.idempotency_ttl_s)
        return StoredResult(kept.body_hash, result if kept.response is payload else (kept.status, kept.response))


async def register(ctx: Context, plant_id: str, observation: np.ndarray | None, *, prior_version: int | None,
                   config: dict | None, scan_id: str | None = None) -> RegistrationRecord:
    """Register the plant's prior (``prior_version``, default the latest) onto ``observation``, or
    onto the fused frames of the scan ``scan_id`` (:func:`tpvp.handlers.register`)."""
    request = RegisterRequest(plant_id, observation, scan_id, prior_version, config)
    done = await handlers.register(ctx.backend(), request)
    ctx.metrics.observe_stages(_stages(done.approximation.seconds))
    return done.record


async def plan(ctx: Context, plant_id: str, body: PlanCreate) -> PlanRecord:
    """One planning cycle from a stored registration or an inline observation or scan (registered
    first, and that registration stored too: :func:`tpvp.handlers.plan`)."""
    arm = arm_request(body.robot)  # a wrong robot is refused before the view space is built
    candidates = await _candidates(ctx, body.view_space)
    observation = parse_inline(body.observation, ctx.settings, name="observation") if body.observation else None
    done = await handlers.plan(ctx.backend(), PlanRequest(
        plant_id, candidates, visited=body.visited, current_view=body.current_view, forbidden=body.forbidden,
        registration_id=body.registration_id, observation=observation, scan_id=body.scan_id,
        prior_version=body.prior_version, config=body.config, path_metric=body.path_metric,
        include_path=body.include_path, camera=library_camera(body.camera), arm=arm))
    ctx.metrics.observe_stages(_stages(done.plan.stage_seconds))
    ctx.metrics.solver_status.labels(status=done.plan.solver_status).inc()
    return done.record


async def next_best_view(ctx: Context, plant_id: str, body: NBVCreate) -> NBVPublic:
    """The next best view; ``prior_guided`` needs the plant's prior (404 without the plant)."""
    candidates = await _candidates(ctx, body.view_space)
    observation = parse_inline(body.observation, ctx.settings, name="observation") if body.observation else None
    chosen = await handlers.next_best_view(ctx.backend(), NBVRequest(
        plant_id, candidates, observation=observation, scan_id=body.scan_id, visited=body.visited,
        forbidden=body.forbidden, method=body.method, camera=library_camera(body.camera),
        plant_scale=body.plant_scale))
    return NBVPublic(plant_id=plant_id, view=ViewPublic(**chosen.view.summary()), gain=float(chosen.choice.gain),
                     gains={str(k): float(v) for k, v in chosen.choice.gains.items()}, method=body.method)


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


async def path(ctx: Context, body: PathCreate) -> Route | ArmPath:
    """The shortest open path through the request's views (:func:`tpvp.handlers.path`)."""
    route = await handlers.path(ctx.backend(), PathRequest(
        [(v.id, v.position, v.orientation) for v in body.views], start=body.start, metric=body.metric,
        center=body.center, radius=body.radius, arm=arm_request(body.robot)))
    ctx.metrics.observe_stages({"path": route.seconds})
    return route


async def _candidates(ctx: Context, spec) -> Candidates:
    """The request's view space, built off the event loop (a Poisson-disk builder of 5000 views
    takes a while; the server keeps answering meanwhile)."""
    return await run_in_threadpool(build_view_space, spec, ctx.settings)


def _stages(seconds: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in seconds.items() if k != "total"}


# ------------------------------------------------------------------------------------------
# Crop rows


async def plan_row(ctx: Context, body: RowPlanCreate) -> RowPlanRecord:
    """One cycle of a row segment (:func:`tpvp.handlers.plan_row`), every plant from its latest prior."""
    done = await handlers.plan_row(ctx.backend(), RowPlanRequest(
        **await _row_fields(ctx, body), current_view=body.current_view, config=body.config,
        target_coverage=body.target_coverage, split_distance=body.split_distance,
        overlap_distance=body.overlap_distance, monotone=body.monotone))
    ctx.metrics.observe_stages(_stages(done.plan.stage_seconds))
    ctx.metrics.solver_status.labels(status=done.plan.solver_status).inc()
    return done.record


async def row_next_best_view(ctx: Context, body: RowNBVCreate) -> RowNBVPublic:
    """The row's next-best view (:func:`tpvp.handlers.row_next_best_view`) from every plant's latest prior."""
    chosen = await handlers.row_next_best_view(ctx.backend(), RowNBVRequest(**await _row_fields(ctx, body)))
    return RowNBVPublic(
        plant_ids=[p.id for p in body.plants], prior_versions=chosen.prior_versions,
        view=ViewPublic(**chosen.view.summary()), gain=float(chosen.choice.gain),
        gains={str(k): float(v) for k, v in chosen.choice.gains.items()})


async def _row_fields(ctx: Context, body: RowPlanCreate | RowNBVCreate) -> dict[str, Any]:
    """What every row request holds, as the library's row request takes it."""
    candidates = None if body.view_space is None else await _candidates(ctx, body.view_space)
    return {"plants": [RowMember(p.id, p.position) for p in body.plants],
            "observation": parse_inline(body.observation, ctx.settings, name="observation"),
            "candidates": candidates,
            "row_space": None if body.row_view_space is None else body.row_view_space.model_dump(),
            "visited": body.visited, "forbidden": body.forbidden, "camera": library_camera(body.camera)}
