"""The asyncio TPVP client, :class:`AsyncClient`: the methods of :class:`tpvp_client.Client` as
coroutines.

Written by ``scripts/gen_async_client.py`` from ``client.py``: do not edit. Change the blocking
class and run the script (``tests/clients/test_async_twins.py`` fails while this file is stale).
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any, Callable, Concatenate, Mapping, ParamSpec, Sequence, TypeVar

import httpx
import numpy as np

from tpvp_client import _ops
from tpvp_client._async_transport import AsyncTransport
from tpvp_client._facade import Facade
from tpvp_client.local import LocalBackend
from tpvp_client.models import (NBV, Frame, FrameIn, Fusion, Health, Page, PathPlan, Plan, Plant, PriorVersion, Ready,
                                Registration, RowNBV, RowPlan, Scan)

__all__ = ["AsyncClient"]

P = ParamSpec("P")
T = TypeVar("T")


class AsyncClient(Facade):
    """Asyncio TPVP client: the methods of :class:`Client` as coroutines, with the same results.

    Same arguments as :class:`Client`; ``http_client`` is an ``httpx.AsyncClient``. The
    in-process backend runs each call in a worker thread (``asyncio.to_thread``).
    """

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = None,
        max_retries: int | None = None,
        http_client: httpx.AsyncClient | None = None,
        default_headers: Mapping[str, str] | None = None,
        _local: LocalBackend | None = None,
    ) -> None:
        self._local = _local
        self._transport = None
        if _local is None:
            self._transport = AsyncTransport(
                base_url, api_key, timeout=timeout, max_retries=max_retries,
                http_client=http_client, default_headers=default_headers,
            )

    async def _call(
        self,
        http: Callable[P, _ops.Op[T]],
        local: Callable[Concatenate[LocalBackend, P], T],
        /,
        *args: P.args,
        **kwargs: P.kwargs,
    ) -> T:
        """As :meth:`Client._call`."""
        if self._local is not None:
            return await asyncio.to_thread(local, self._local, *args, **kwargs)
        op = http(*args, **kwargs)
        return op.parse(await self._transport.request(op.spec))

    async def _call_all(
        self,
        http: Callable[P, list[_ops.Op[list[T]]]],
        local: Callable[Concatenate[LocalBackend, P], list[T]],
        /,
        *args: P.args,
        **kwargs: P.kwargs,
    ) -> list[T]:
        """As :meth:`Client._call_all`."""
        if self._local is not None:
            return await asyncio.to_thread(local, self._local, *args, **kwargs)
        return [item for op in http(*args, **kwargs) for item in op.parse(await self._transport.request(op.spec))]

    async def close(self) -> None:
        """As :meth:`Client.close`."""
        if self._transport is not None:
            await self._transport.close()

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    # -- health -------------------------------------------------------------------------------

    async def health(self) -> Health:
        """As :meth:`Client.health`."""
        return await self._call(_ops.health, LocalBackend.health)

    async def ready(self) -> Ready:
        """As :meth:`Client.ready`."""
        return await self._call(_ops.ready, LocalBackend.ready)

    # -- plants and priors --------------------------------------------------------------------

    async def put_prior(
        self,
        plant_id: str,
        points: np.ndarray | None = None,
        *,
        scan_id: str | None = None,
        label: str | None = None,
        if_match: str | None = None,
        create_only: bool = False,
    ) -> PriorVersion:
        """As :meth:`Client.put_prior`."""
        return await self._call(_ops.put_prior, LocalBackend.put_prior, plant_id, points, scan_id=scan_id, label=label,
                                if_match=if_match, create_only=create_only)

    async def get_plant(self, plant_id: str) -> Plant:
        """As :meth:`Client.get_plant`."""
        return await self._call(_ops.get_plant, LocalBackend.get_plant, plant_id)

    async def list_plants(self, *, limit: int = 50, offset: int = 0) -> Page[Plant]:
        """As :meth:`Client.list_plants`."""
        return await self._call(_ops.list_plants, LocalBackend.list_plants, limit=limit, offset=offset)

    async def delete_plant(self, plant_id: str, *, if_match: str | None = None) -> None:
        """As :meth:`Client.delete_plant`."""
        return await self._call(_ops.delete_plant, LocalBackend.delete_plant, plant_id, if_match=if_match)

    async def get_prior(self, plant_id: str, version: int | None = None) -> PriorVersion:
        """As :meth:`Client.get_prior`."""
        return await self._call(_ops.get_prior, LocalBackend.get_prior, plant_id, version)

    async def list_versions(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[PriorVersion]:
        """As :meth:`Client.list_versions`."""
        return await self._call(_ops.list_versions, LocalBackend.list_versions, plant_id, limit=limit, offset=offset)

    async def download_prior(self, plant_id: str, version: int) -> np.ndarray:
        """As :meth:`Client.download_prior`."""
        return await self._call(_ops.download_prior, LocalBackend.download_prior, plant_id, version)

    # -- registration -------------------------------------------------------------------------

    async def register(
        self,
        plant_id: str,
        observation: np.ndarray | None = None,
        *,
        scan_id: str | None = None,
        prior_version: int | None = None,
        config: Mapping[str, Any] | None = None,
        idempotency_key: str | None = None,
    ) -> Registration:
        """As :meth:`Client.register`."""
        return await self._call(_ops.register, LocalBackend.register, plant_id, observation, scan_id=scan_id,
                                prior_version=prior_version, config=config, idempotency_key=idempotency_key)

    async def get_registration(self, plant_id: str, registration_id: str) -> Registration:
        """As :meth:`Client.get_registration`."""
        return await self._call(_ops.get_registration, LocalBackend.get_registration, plant_id, registration_id)

    async def list_registrations(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Registration]:
        """As :meth:`Client.list_registrations`."""
        return await self._call(_ops.list_registrations, LocalBackend.list_registrations, plant_id,
                                limit=limit, offset=offset)

    async def download_approximation(self, plant_id: str, registration_id: str) -> np.ndarray:
        """As :meth:`Client.download_approximation`."""
        return await self._call(_ops.download_approximation, LocalBackend.download_approximation, plant_id,
                                registration_id)

    # -- plan, NBV, path ----------------------------------------------------------------------

    async def plan(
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
        """As :meth:`Client.plan`."""
        return await self._call(
            _ops.plan, LocalBackend.plan, plant_id, view_space, visited=tuple(visited),
            current_view=current_view, forbidden=tuple(forbidden), registration_id=registration_id,
            observation=observation, prior_version=prior_version, config=config, include_path=include_path,
            path_metric=path_metric, camera=camera, idempotency_key=idempotency_key, scan_id=scan_id,
            robot=robot,
        )

    async def get_plan(self, plant_id: str, plan_id: str) -> Plan:
        """As :meth:`Client.get_plan`."""
        return await self._call(_ops.get_plan, LocalBackend.get_plan, plant_id, plan_id)

    async def list_plans(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Plan]:
        """As :meth:`Client.list_plans`."""
        return await self._call(_ops.list_plans, LocalBackend.list_plans, plant_id, limit=limit, offset=offset)

    # -- 3D pages -----------------------------------------------------------------------------

    async def page_url(self, plant_id: str, *, plan_id: str | None = None, registration_id: str | None = None) -> str:
        """As :meth:`Client.page_url`."""
        return await self._call(_ops.page_url, LocalBackend.page_url, plant_id, plan_id=plan_id,
                                registration_id=registration_id)

    async def save_page(self, plant_id: str, path: str | os.PathLike, *, plan_id: str | None = None,
                        registration_id: str | None = None) -> Path:
        """As :meth:`Client.save_page`."""
        return await self._call(_ops.save_page, LocalBackend.save_page, plant_id, path, plan_id=plan_id,
                                registration_id=registration_id)

    async def nbv(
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
        """As :meth:`Client.nbv`."""
        return await self._call(_ops.nbv, LocalBackend.nbv, plant_id, observation, view_space, visited=tuple(visited),
                                forbidden=tuple(forbidden), method=method, camera=camera, plant_scale=plant_scale,
                                scan_id=scan_id)

    async def path(
        self,
        views: Sequence[Any],
        *,
        start: str | None = None,
        metric: str = "euclidean",
        center: Sequence[float] = (0.0, 0.0, 0.0),
        radius: float | None = None,
        robot: Mapping[str, Any] | None = None,
    ) -> PathPlan:
        """As :meth:`Client.path`."""
        return await self._call(_ops.path, LocalBackend.path, list(views), start=start, metric=metric,
                                center=tuple(center), radius=radius, robot=robot)

    # -- scans --------------------------------------------------------------------------------

    async def create_scan(self, plant_id: str, *, camera: Any = None, label: str | None = None,
                          depth_scale: float | None = None, fusion: Mapping[str, Any] | None = None) -> Scan:
        """As :meth:`Client.create_scan`."""
        return await self._call(_ops.create_scan, LocalBackend.create_scan, plant_id, camera=camera, label=label,
                                depth_scale=depth_scale, fusion=fusion)

    async def add_frame(self, plant_id: str, scan_id: str, depth: np.ndarray | bytes, *, position: Sequence[float],
                        orientation: Sequence[float], view_id: str | None = None, depth_scale: float | None = None,
                        camera: Any = None) -> Frame:
        """As :meth:`Client.add_frame`."""
        return await self._call(_ops.add_frame, LocalBackend.add_frame, plant_id, scan_id, depth, position=position,
                                orientation=orientation, view_id=view_id, depth_scale=depth_scale, camera=camera)

    async def add_frames(self, plant_id: str, scan_id: str, frames: Sequence[FrameIn]) -> list[Frame]:
        """As :meth:`Client.add_frames`."""
        return await self._call_all(_ops.add_frames, LocalBackend.add_frames, plant_id, scan_id, list(frames))

    async def get_scan(self, plant_id: str, scan_id: str) -> Scan:
        """As :meth:`Client.get_scan`."""
        return await self._call(_ops.get_scan, LocalBackend.get_scan, plant_id, scan_id)

    async def list_scans(self, plant_id: str, *, limit: int = 50, offset: int = 0) -> Page[Scan]:
        """As :meth:`Client.list_scans`."""
        return await self._call(_ops.list_scans, LocalBackend.list_scans, plant_id, limit=limit, offset=offset)

    async def fuse_scan(self, plant_id: str, scan_id: str) -> Fusion:
        """As :meth:`Client.fuse_scan`."""
        return await self._call(_ops.fuse_scan, LocalBackend.fuse_scan, plant_id, scan_id)

    async def download_scan_model(self, plant_id: str, scan_id: str) -> np.ndarray:
        """As :meth:`Client.download_scan_model`."""
        return await self._call(_ops.download_scan_model, LocalBackend.download_scan_model, plant_id, scan_id)

    async def download_scan_mesh(self, plant_id: str, scan_id: str) -> bytes:
        """As :meth:`Client.download_scan_mesh`."""
        return await self._call(_ops.download_scan_mesh, LocalBackend.download_scan_mesh, plant_id, scan_id)

    # -- crop rows ----------------------------------------------------------------------------

    async def plan_row(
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
        """As :meth:`Client.plan_row`."""
        return await self._call(
            _ops.plan_row, LocalBackend.plan_row, list(plants), observation, view_space, visited=tuple(visited),
            current_view=current_view, forbidden=tuple(forbidden), config=config, target_coverage=target_coverage,
            split_distance=split_distance, overlap_distance=overlap_distance, monotone=monotone, camera=camera,
            idempotency_key=idempotency_key)

    async def row_nbv(
        self,
        plants: Sequence[Any],
        observation: np.ndarray,
        view_space: Any,
        *,
        visited: Sequence[str] = (),
        forbidden: Sequence[str] = (),
        camera: Any = None,
    ) -> RowNBV:
        """As :meth:`Client.row_nbv`."""
        return await self._call(_ops.row_nbv, LocalBackend.row_nbv, list(plants), observation, view_space,
                                visited=tuple(visited), forbidden=tuple(forbidden), camera=camera)

    async def get_row_plan(self, plan_id: str) -> RowPlan:
        """As :meth:`Client.get_row_plan`."""
        return await self._call(_ops.get_row_plan, LocalBackend.get_row_plan, plan_id)

    async def list_row_plans(self, *, limit: int = 50, offset: int = 0) -> Page[RowPlan]:
        """As :meth:`Client.list_row_plans`."""
        return await self._call(_ops.list_row_plans, LocalBackend.list_row_plans, limit=limit, offset=offset)
