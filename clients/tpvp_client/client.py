"""The SDK facade: :class:`Client` (blocking) and :class:`AsyncClient` (asyncio).

One facade, two backends (as qdrant-client has): over HTTP to a TPVP service, or in-process
(:meth:`Client.in_process`), running the ``tpvp`` library locally behind the same methods with
the same results and the same errors. Code written against one runs against the other.

:class:`Client` is the one description of the operations: :class:`AsyncClient`
(``_async_client.py``) is written from it by ``scripts/gen_async_client.py``, and
``tests/clients/test_async_twins.py`` fails while that file is stale.

Example::

    from tpvp_client import Client, ViewSpaceSpec

    with Client("http://127.0.0.1:8000", api_key="tpvp_...") as client:
        client.put_prior("tomato-07", last_cycle_points)              # (N, 3) metres
        reg = client.register("tomato-07", observation)               # initial + NBV scans
        plan = client.plan("tomato-07", ViewSpaceSpec.preset("hemisphere"),
                           registration_id=reg.id, visited=["17", "4"],
                           current_view="4", include_path=True)
        for view in plan.views:                                       # in path order
            robot.move_to(view.pose)                                  # (x, y, z, qx, qy, qz, qw)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Concatenate, Mapping, ParamSpec, Sequence, TypeVar

import httpx
import numpy as np

from tpvp_client import _ops
from tpvp_client._async_client import AsyncClient
from tpvp_client._facade import Facade
from tpvp_client._transport import SyncTransport
from tpvp_client.local import LocalBackend
from tpvp_client.models import (NBV, Frame, FrameIn, Fusion, Health, Page, PathPlan, Plan, Plant, PriorVersion, Ready,
                                Registration, RowNBV, RowPlan, Scan)

__all__ = ["Client", "AsyncClient"]

P = ParamSpec("P")
T = TypeVar("T")


class Client(Facade):
    """Blocking TPVP client.

    Args:
        base_url: the service, e.g. ``http://127.0.0.1:8000``; else ``$TPVP_BASE_URL``, else
            ``http://127.0.0.1:8000``.
        api_key: the tenant's key; else ``$TPVP_API_KEY``.
        timeout: per attempt (seconds or an ``httpx.Timeout``; default 5 s connect, 120 s read).
        max_retries: retries of idempotent calls after the first attempt (default 2).
        http_client: an ``httpx.Client`` to use (tests inject a ``MockTransport``); the SDK
            closes only a client it created.
        default_headers: sent with every request.
    """

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = None,
        max_retries: int | None = None,
        http_client: httpx.Client | None = None,
        default_headers: Mapping[str, str] | None = None,
        _local: LocalBackend | None = None,
    ) -> None:
        self._local = _local
        self._transport = None
        if _local is None:
            self._transport = SyncTransport(
                base_url, api_key, timeout=timeout, max_retries=max_retries,
                http_client=http_client, default_headers=default_headers,
            )

    def _call(
        self,
        http: Callable[P, _ops.Op[T]],
        local: Callable[Concatenate[LocalBackend, P], T],
        /,
        *args: P.args,
        **kwargs: P.kwargs,
    ) -> T:
        """Run one operation on this client's backend: in process, or its request over HTTP."""
        if self._local is not None:
            return local(self._local, *args, **kwargs)
        op = http(*args, **kwargs)
        return op.parse(self._transport.request(op.spec))

    def _call_all(
        self,
        http: Callable[P, list[_ops.Op[list[T]]]],
        local: Callable[Concatenate[LocalBackend, P], list[T]],
        /,
        *args: P.args,
        **kwargs: P.kwargs,
    ) -> list[T]:
        """As :meth:`_call` for an operation of several requests (built before the first is sent),
        sent one after the other; their results are joined."""
        if self._local is not None:
            return local(self._local, *args, **kwargs)
        return [item for op in http(*args, **kwargs) for item in op.parse(self._transport.request(op.spec))]

    def close(self) -> None:
        """Close the HTTP connections (of an ``http_client`` the SDK made; an injected one stays open)."""
        if self._transport is not None:
            self._transport.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- health -------------------------------------------------------------------------------

    def health(self) -> Health:
        """Liveness (``GET /healthz``)."""
        return self._call(_ops.health, LocalBackend.health)

    def ready(self) -> Ready:
        """Readiness (``GET /readyz``); a service that is not ready raises ``UnavailableError``."""
        return self._call(_ops.ready, LocalBackend.ready)

    # -- plants and priors --------------------------------------------------------------------

    def put_prior(
        self,
        plant_id: str,
        points: np.ndarray | None = None,
        *,
        scan_id: str | None = None,
        label: str | None = None,
        if_match: str | None = None,
        create_only: bool = False,
    ) -> PriorVersion:
        """Store a new prior version of a plant (creating the plant on first upload).

        Args:
            plant_id: 1-64 of ``[A-Za-z0-9._-]``.
            points: (N, 3) float, metres, the plant's world frame. Sent as ``.npy``.
            scan_id: instead of ``points``: a scan of this plant whose fused model becomes the
                prior (fused now when needed; how a first cycle creates the plant).
            label: client label (a cycle number, a date; default with ``scan_id``: the scan's).
            if_match: the ``etag`` of the version being replaced; a stale one raises
                ``PreconditionFailedError`` (412), as does a missing one where the server
                requires it (428).
            create_only: only create (``If-None-Match: *``); an existing plant raises
                ``ConflictError`` / ``PreconditionFailedError``.
        """
        return self._call(_ops.put_prior, LocalBackend.put_prior, plant_id, points, scan_id=scan_id, label=label,
                          if_match=if_match, create_only=create_only)

    def get_plant(self, plant_id: str) -> Plant:
        """A plant's metadata and latest prior version."""
        return self._call(_ops.get_plant, LocalBackend.get_plant, plant_id)

    def list_plants(self, *, limit: int = 50, offset: int = 0) -> Page[Plant]:
        """The tenant's plants, one page (``count`` is the total)."""
        return self._call(_ops.list_plants, LocalBackend.list_plants, limit=limit, offset=offset)

    def delete_plant(self, plant_id: str, *, if_match: str | None = None) -> None:
        """Delete a plant and its history (``if_match``: only if the latest version is this one)."""
        return self._call(_ops.delete_plant, LocalBackend.delete_plant, plant_id, if_match=if_match)

    def get_prior(self, plant_id: str, version: int | None = None) -> PriorVersion:
        """Metadata of one prior version (the latest when ``version`` is None)."""
        return self._call(_ops.get_prior, LocalBackend.get_prior, plant_id, version)

    def list_versions(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[PriorVersion]:
        """The plant's prior versions, oldest first."""
        return self._call(_ops.list_versions, LocalBackend.list_versions, plant_id, limit=limit, offset=offset)

    def download_prior(self, plant_id: str, version: int) -> np.ndarray:
        """One version's cloud as (N, 3) float64 metres (fetch the latest number with ``get_prior``)."""
        return self._call(_ops.download_prior, LocalBackend.download_prior, plant_id, version)

    # -- registration -------------------------------------------------------------------------

    def register(
        self,
        plant_id: str,
        observation: np.ndarray | None = None,
        *,
        scan_id: str | None = None,
        prior_version: int | None = None,
        config: Mapping[str, Any] | None = None,
        idempotency_key: str | None = None,
    ) -> Registration:
        """Warp the plant's prior onto this cycle's observation (the union of the first scans).

        Args:
            observation: (M, 3) float, metres, same world frame as the prior.
            scan_id: instead of ``observation``: a scan of this plant whose fused frames are the
                observation (fused now when needed).
            prior_version: which prior (latest when None).
            config: partial overrides of the planner config's ``registration`` / ``inflation``.
            idempotency_key: reuse to make a repeated call replay the first result; one is
                generated per call otherwise (and re-sent on retries).
        """
        return self._call(_ops.register, LocalBackend.register, plant_id, observation, scan_id=scan_id,
                          prior_version=prior_version, config=config, idempotency_key=idempotency_key)

    def get_registration(self, plant_id: str, registration_id: str) -> Registration:
        """One stored registration."""
        return self._call(_ops.get_registration, LocalBackend.get_registration, plant_id, registration_id)

    def list_registrations(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Registration]:
        """The plant's registrations, newest first."""
        return self._call(_ops.list_registrations, LocalBackend.list_registrations, plant_id,
                          limit=limit, offset=offset)

    def download_approximation(self, plant_id: str, registration_id: str) -> np.ndarray:
        """The registration's approximation P~+ (warped prior, observation, inflation), (K, 3)."""
        return self._call(_ops.download_approximation, LocalBackend.download_approximation, plant_id,
                          registration_id)

    # -- plan, NBV, path ----------------------------------------------------------------------

    def plan(
        self,
        plant_id: str,
        view_space: Any,
        *,
        visited: Sequence[str] = (),
        current_view: str | None = None,
        forbidden: Sequence[str] = (),
        registration_id: str | None = None,
        observation: np.ndarray | None = None,
        prior_version: int | None = None,
        config: Mapping[str, Any] | None = None,
        include_path: bool = False,
        path_metric: str | None = None,
        camera: Any = None,
        idempotency_key: str | None = None,
        scan_id: str | None = None,
        robot: Mapping[str, Any] | None = None,
    ) -> Plan:
        """Plan this cycle's views: the least set that covers the predicted plant.

        Args:
            view_space: a :class:`ViewSpaceSpec`, a ``tpvp`` ``ViewSpace`` or a list of views.
            visited: ids of the views already scanned (their voxels need no cover).
            current_view: where the camera is (the path's start; default the last visited view).
            forbidden: ids of unreachable views (as are views given with ``reachable=False``).
            registration_id / observation / scan_id: plan from a stored registration, or
                register this (M, 3) observation (or the fused frames of this scan) first;
                exactly one.
            config: partial overrides merged onto the planner config.
            include_path: order the views into a short path from ``current_view``.
            path_metric: ``"euclidean"`` or ``"sphere"`` (detour around the plant; the
                planner's default, ``sphere``, when None).
            camera: the robot's depth camera: a preset name (``"realsense_d405"`` ...), a
                mapping of its fields or a ``tpvp`` ``Camera`` (None: the service's ``paper``).
            idempotency_key: as in :meth:`register`; a retried plan is never planned twice.
            robot: plan for this arm: ``{"robot": {"preset": "ur5_table", "base": {"position": [...],
                "orientation": [x, y, z, w]}, "mount": {...}}}`` (or a ``urdf`` instead of the
                preset), optionally ``start_configuration``, ``table``, ``table_z``, ``pot`` and
                ``options``. Only the views it reaches are planned, in its joint-space route
                order; the plan's ``arm`` gives each view's joint targets and arrival time.
        """
        return self._call(
            _ops.plan, LocalBackend.plan, plant_id, view_space, visited=tuple(visited),
            current_view=current_view, forbidden=tuple(forbidden), registration_id=registration_id,
            observation=observation, prior_version=prior_version, config=config, include_path=include_path,
            path_metric=path_metric, camera=camera, idempotency_key=idempotency_key, scan_id=scan_id,
            robot=robot,
        )

    def get_plan(self, plant_id: str, plan_id: str) -> Plan:
        """One stored plan."""
        return self._call(_ops.get_plan, LocalBackend.get_plan, plant_id, plan_id)

    def list_plans(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Plan]:
        """The plant's plans, newest first."""
        return self._call(_ops.list_plans, LocalBackend.list_plans, plant_id, limit=limit, offset=offset)

    # -- 3D pages -----------------------------------------------------------------------------

    def page_url(self, plant_id: str, *, plan_id: str | None = None, registration_id: str | None = None) -> str:
        """A link to the 3D page of a plan (or a registration) that a browser opens without the
        API key: signed by the service for this client's key, valid for the service's
        ``TPVP_PAGE_LINK_TTL_S`` (default 1 h) or until the key is revoked. Give exactly one id.
        The in-process backend has no server to open it from (``NotImplementedError``: use
        :meth:`save_page`)."""
        return self._call(_ops.page_url, LocalBackend.page_url, plant_id, plan_id=plan_id,
                          registration_id=registration_id)

    def save_page(self, plant_id: str, path: str | os.PathLike, *, plan_id: str | None = None,
                  registration_id: str | None = None) -> Path:
        """Write the 3D page of a plan (or a registration) to ``path`` as one self-contained HTML
        file (plotly.js inlined: it opens offline, anywhere); returns the path."""
        return self._call(_ops.save_page, LocalBackend.save_page, plant_id, path, plan_id=plan_id,
                          registration_id=registration_id)

    def nbv(
        self,
        plant_id: str,
        observation: np.ndarray | None = None,
        view_space: Any = None,
        *,
        visited: Sequence[str] = (),
        forbidden: Sequence[str] = (),
        method: str = "prior_guided",
        camera: Any = None,
        plant_scale: float | str = "auto",
        scan_id: str | None = None,
    ) -> NBV:
        """The next best view for an observation: ``prior_guided`` (needs the plant's prior) or
        ``information_gain`` (occupancy-map gain, for a plant with no prior yet). ``forbidden``:
        unreachable views, never chosen (besides the view space's own unreachable ones);
        ``camera`` as in :meth:`plan`; ``plant_scale``: ``"auto"`` or a number (the NBV voxels' scale).
        ``scan_id`` instead of ``observation``: a scan of this plant whose fused frames are the
        observation; ``view_space`` is required."""
        return self._call(_ops.nbv, LocalBackend.nbv, plant_id, observation, view_space, visited=tuple(visited),
                          forbidden=tuple(forbidden), method=method, camera=camera, plant_scale=plant_scale,
                          scan_id=scan_id)

    def path(
        self,
        views: Sequence[Any],
        *,
        start: str | None = None,
        metric: str = "euclidean",
        center: Sequence[float] = (0.0, 0.0, 0.0),
        radius: float | None = None,
        robot: Mapping[str, Any] | None = None,
    ) -> PathPlan:
        """Order ``views`` (``ViewPose`` / ``tpvp`` ``View``) into a short open path from ``start``;
        with ``robot`` (as :meth:`plan` takes it) into the arm's fastest joint-space route, the
        line of sight aimed at ``center``."""
        return self._call(_ops.path, LocalBackend.path, list(views), start=start, metric=metric,
                          center=tuple(center), radius=radius, robot=robot)

    # -- scans --------------------------------------------------------------------------------

    def create_scan(self, plant_id: str, *, camera: Any = None, label: str | None = None,
                    depth_scale: float | None = None, fusion: Mapping[str, Any] | None = None) -> Scan:
        """A new, empty scan (one cycle's depth frames) of a plant; the plant need not exist yet.

        Args:
            camera: the depth camera: a preset name, a mapping of the full model's fields
                (``width, height, fx, fy, cx, cy, min_range, max_range, distortion``), a mapping of
                ``CameraInfo`` fields (``width, height, K, D, distortion_model``, optionally
                ``min_range, max_range``) or a ``tpvp`` ``Camera`` (None: the service's ``paper``).
            label: client label (the cycle).
            depth_scale: metres per unit of 16-bit images (the service's default 0.001, millimetres).
            fusion: partial overrides of ``tpvp.fusion.FusionConfig`` (checked now).
        """
        return self._call(_ops.create_scan, LocalBackend.create_scan, plant_id, camera=camera, label=label,
                          depth_scale=depth_scale, fusion=fusion)

    def add_frame(self, plant_id: str, scan_id: str, depth: np.ndarray | bytes, *, position: Sequence[float],
                  orientation: Sequence[float], view_id: str | None = None, depth_scale: float | None = None,
                  camera: Any = None) -> Frame:
        """Add one depth frame to a scan.

        Args:
            depth: an (H, W) array (uint16 times ``depth_scale``, or float32 / float64 metres; sent
                as ``.npy``) or the bytes of a 16-bit PNG or ``.npy`` file (sent as they are).
            position, orientation: the camera's optical frame (z forward, x right, y down) in the
                plant's world frame: (3,) metres and a unit quaternion ``(qx, qy, qz, qw)``.
            view_id: the view of the view space the frame was taken from.
            depth_scale: metres per unit of this 16-bit image (default the scan's).
            camera: this frame's camera, when not the scan's (as :meth:`create_scan`).
        """
        return self._call(_ops.add_frame, LocalBackend.add_frame, plant_id, scan_id, depth, position=position,
                          orientation=orientation, view_id=view_id, depth_scale=depth_scale, camera=camera)

    def add_frames(self, plant_id: str, scan_id: str, frames: Sequence[FrameIn]) -> list[Frame]:
        """Add several frames (:class:`FrameIn`, or mappings of its fields). Each request of up
        to 64 frames is stored all or none; a larger batch is sent as several requests, one after
        the other (those before a refused one stay stored)."""
        return self._call_all(_ops.add_frames, LocalBackend.add_frames, plant_id, scan_id, list(frames))

    def get_scan(self, plant_id: str, scan_id: str) -> Scan:
        """A scan: its camera, frames and last fusion (``fusion.stale`` when frames came after it)."""
        return self._call(_ops.get_scan, LocalBackend.get_scan, plant_id, scan_id)

    def list_scans(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Scan]:
        """The plant's scans, newest first."""
        return self._call(_ops.list_scans, LocalBackend.list_scans, plant_id, limit=limit, offset=offset)

    def fuse_scan(self, plant_id: str, scan_id: str) -> Fusion:
        """Fuse the scan's frames into one surface (pose refinement and TSDF fusion); a fusion that
        already covers the current frames is returned as it is."""
        return self._call(_ops.fuse_scan, LocalBackend.fuse_scan, plant_id, scan_id)

    def download_scan_model(self, plant_id: str, scan_id: str) -> np.ndarray:
        """The fused points, (K, 3) float64 metres (``NotFoundError`` ``not_fused`` before the first
        fusion, ``ConflictError`` ``fusion_stale`` when frames came after it)."""
        return self._call(_ops.download_scan_model, LocalBackend.download_scan_model, plant_id, scan_id)

    def download_scan_mesh(self, plant_id: str, scan_id: str) -> bytes:
        """The fused surface as a binary PLY triangle mesh (the errors of :meth:`download_scan_model`)."""
        return self._call(_ops.download_scan_mesh, LocalBackend.download_scan_mesh, plant_id, scan_id)

    # -- crop rows ----------------------------------------------------------------------------

    def plan_row(
        self,
        plants: Sequence[Any],
        observation: np.ndarray,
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
        idempotency_key: str | None = None,
    ) -> RowPlan:
        """Plan one cycle of a crop-row segment: every plant at once, each from its latest prior.

        Args:
            plants: the row's stored plants: ids, ``(id, position)`` pairs or ``{"id",
                "position"}`` mappings (position: where the plant stands, (3,) metres; default
                its prior's centroid x, y and lowest z).
            observation: (M, 3) this cycle's fused scans of the whole segment, metres.
            view_space: :meth:`ViewSpaceSpec.row` (views around the row, built by the server),
                or any view space :meth:`plan` takes.
            visited, current_view, forbidden, config, camera, idempotency_key: as :meth:`plan`.
            target_coverage: each plant's coverage target (None: the library's 0.998 per plant,
                or ``config``'s ``setcover.target_coverage`` when it gives one).
            split_distance, overlap_distance: the row's split and overlap distances, metres at
                plant scale 1 (library defaults 0.03 and 0.004 when None).
            monotone: order the views along the row axis (a rail robot moving one way).
        """
        return self._call(
            _ops.plan_row, LocalBackend.plan_row, list(plants), observation, view_space, visited=tuple(visited),
            current_view=current_view, forbidden=tuple(forbidden), config=config, target_coverage=target_coverage,
            split_distance=split_distance, overlap_distance=overlap_distance, monotone=monotone, camera=camera,
            idempotency_key=idempotency_key)

    def row_nbv(
        self,
        plants: Sequence[Any],
        observation: np.ndarray,
        view_space: Any,
        *,
        visited: Sequence[str] = (),
        forbidden: Sequence[str] = (),
        camera: Any = None,
    ) -> RowNBV:
        """The row's next-best view before its plan: the candidate that sees the most prior surface
        not yet in ``observation``, every plant weighing alike (each plant's latest prior).

        Args:
            plants, observation, view_space: as :meth:`plan_row` (the same ``view_space`` gives
                the same candidates and view ids).
            visited: views already captured (never chosen); forbidden: unreachable views.
            camera: the camera (preset name, :class:`tpvp.sim.camera.Camera` or mapping).
        """
        return self._call(_ops.row_nbv, LocalBackend.row_nbv, list(plants), observation, view_space,
                          visited=tuple(visited), forbidden=tuple(forbidden), camera=camera)

    def get_row_plan(self, plan_id: str) -> RowPlan:
        """One stored row plan."""
        return self._call(_ops.get_row_plan, LocalBackend.get_row_plan, plan_id)

    def list_row_plans(self, *, limit: int = 50, offset: int = 0) -> Page[RowPlan]:
        """The tenant's row plans, newest first."""
        return self._call(_ops.list_row_plans, LocalBackend.list_row_plans, limit=limit, offset=offset)

