"""Builds the FastAPI app of the planning service.

``create_app(settings)`` wires the store, the compute pool and the metrics into one app; uvicorn
runs it as a factory (``tpvp_service.main:create_app``), so every worker reads its ``Settings`` from
the ``TPVP_*`` environment.
"""

from __future__ import annotations

import logging
import time
from contextlib import asynccontextmanager
from typing import AsyncIterator

from fastapi import FastAPI, Request
from fastapi.routing import APIRoute

import tpvp

from . import errors
from .api.public import apply_settings, component_schemas, setting_bounds
from .api.routes import health, pages, path, plans, plants, registrations, rows, scans, static
from .compute import ComputePool
from .core.config import Settings, get_settings
from .metrics import Metrics

log = logging.getLogger("tpvp.service")

def _operation_id(route: APIRoute) -> str:
    return f"{route.tags[0]}-{route.name}" if route.tags else route.name


class ServiceApp(FastAPI):
    """FastAPI with a JSON 413 for declared oversize bodies in front of Starlette's limit, the
    schemas of the request bodies routes parse by hand in ``components/schemas``, and the limits
    of the app's settings (views, JSON points, row plants) as the bounds of its document."""

    def build_middleware_stack(self):  # noqa: ANN201 - ASGI app
        stack = super().build_middleware_stack()
        return errors.DeclaredBodyLimit(stack, self.max_body_size) if self.max_body_size else stack

    def openapi(self) -> dict:
        if self.openapi_schema is None:
            document = super().openapi()
            schemas = document.setdefault("components", {}).setdefault("schemas", {})
            for name, schema in component_schemas().items():
                schemas.setdefault(name, schema)
            apply_settings(document, setting_bounds(self.state.settings))
            _declare_unsupported_media_type(document)
            self.openapi_schema = document
        return self.openapi_schema


def _declare_unsupported_media_type(document: dict) -> None:
    """Every operation that takes a body can answer 415 (a missing or wrong Content-Type)."""
    for item in document.get("paths", {}).values():
        for operation in item.values():
            if isinstance(operation, dict) and "requestBody" in operation:
                operation.setdefault("responses", {}).setdefault("415", {
                    "description": "Unsupported Content-Type",
                    "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorPublic"}}}})


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service app; ``settings`` default to the ``TPVP_*`` environment."""
    settings = settings or get_settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.link_key = settings.link_key()
        store = settings.open_store()
        store.prepare_blobs()
        store.migrate()
        pool = ComputePool(settings.compute_workers, settings.queue_size, retry_after_s=settings.retry_after_s,
                           warm=settings.warm_workers, on_depth=metrics.queue_depth.set,
                           queue_timeout_s=settings.queue_timeout_s)
        pool.start()
        app.state.store, app.state.pool = store, pool
        try:
            yield
        finally:
            pool.shutdown()
            store.close()

    app = ServiceApp(
        title="TPVP planning service",
        version=tpvp.__version__,
        description="Stores each plant's prior model and plans each scanning cycle: registration of the "
                    "prior onto the observation, set-cover view selection and a global path. Lengths in metres, "
                    "quaternions x, y, z, w.",
        lifespan=lifespan,
        max_body_size=settings.max_body_bytes,
        generate_unique_id_function=_operation_id,
    )
    app.state.settings = settings
    app.state.metrics = metrics
    errors.install(app)

    @app.middleware("http")
    async def observe(request: Request, call_next):  # noqa: ANN001, ANN202 - Starlette middleware
        start = time.perf_counter()
        response = await call_next(request)
        route = request.scope.get("route")
        template = getattr(route, "path", None) or "unmatched"
        metrics.request_seconds.labels(request.method, template, str(response.status_code)).observe(
            time.perf_counter() - start)
        if response.status_code == 503 and response.headers.get("retry-after"):
            metrics.rejected.inc()
        return response

    for module in (plants, registrations, plans, scans, pages, path, health, rows, static):
        app.include_router(module.router)
    return app
