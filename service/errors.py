"""Errors of the service: one exception type, and the ONE place library errors map to HTTP.

Every error body is :class:`tpvp_service.models.ErrorPublic` (``code``, ``message``, ``details``).
"""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from sqlalchemy.exc import DisconnectionError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from tpvp.errors import TPVPError, error_code
from tpvp.handlers import RecordNotFound

from .models import ErrorPublic
from .storage import (BlobCorrupt, BlobMissing, BlobUnavailable, FusionStale, NotFound, NotFused, PreconditionFailed,
                      PreconditionRequired, StoreError)

log = logging.getLogger("tpvp.service")


class APIError(Exception):
    """An HTTP error with a machine-readable code."""

    def __init__(self, status: int, code: str, message: str, *, details: Any = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.details = details
        self.headers = headers


def not_found(what: str, ident: str) -> APIError:
    return APIError(404, f"{what}_not_found", f"{what.replace('_', ' ')} {ident!r} not found")


#: The database driver's "cannot reach the database" failures, whatever the route: a restart,
#: a network cut, a full connection pool. They answer 503 ``database_unavailable`` with
#: ``Retry-After``; the connection pool drops dead connections, so the service recovers by
#: itself once the database is back.
DATABASE_UNAVAILABLE: tuple[type[BaseException], ...] = (OperationalError, InterfaceError, DisconnectionError,
                                                         PoolTimeout)

# (exception type, status, code), most specific first: the one mapping of store failures to HTTP.
# The library's failures come after: each carries its code (tpvp.errors.error_code) and is a 422
# (the request's input, or a problem with no usable answer) unless a retry may cure it (503).
_STORE_ERRORS: tuple[tuple[type[BaseException], int, str], ...] = (
    *((kind, 503, "database_unavailable") for kind in DATABASE_UNAVAILABLE),
    (PreconditionFailed, 412, "precondition_failed"),
    (PreconditionRequired, 428, "precondition_required"),
    (NotFused, 404, "not_fused"),
    (FusionStale, 409, "fusion_stale"),
    (BlobUnavailable, 503, "blob_store_unavailable"),
    (BlobCorrupt, 500, "blob_corrupt"),
    (BlobMissing, 500, "blob_missing"),
    (StoreError, 500, "store_error"),
)


def library_status(retryable: bool) -> int:
    """The HTTP status of a library failure (:func:`tpvp.errors.error_code`'s ``retryable``)."""
    return 503 if retryable else 422


def from_library(exc: BaseException) -> APIError | None:
    """The :class:`APIError` of a library exception, or None when it is not one of ours."""
    if isinstance(exc, (NotFound, RecordNotFound)):
        return APIError(404, f"{exc.what}_not_found", str(exc))
    for kind, status, code in _STORE_ERRORS:
        if isinstance(exc, kind):
            # the driver's own text names hosts and statements: not for clients
            message = ("the database is unavailable; retry later" if code == "database_unavailable"
                       else str(exc) or kind.__name__)
            return APIError(status, code, message, headers=_retry_after(status))
    library = error_code(exc)
    if library is None:
        return None
    code, retryable = library
    status = library_status(retryable)
    return APIError(status, code, str(exc) or type(exc).__name__, details=getattr(exc, "details", None),
                    headers=_retry_after(status))


def _retry_after(status: int) -> dict[str, str] | None:
    return {"Retry-After": "5"} if status == 503 else None


_HTTP_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 406: "not_acceptable", 413: "body_too_large",
               415: "unsupported_media_type", 422: "invalid_input", 429: "too_many_requests"}

_DESCRIPTIONS = {400: "Bad request", 401: "Missing or invalid API key", 404: "Not found (also another tenant's plant)",
                 409: "Conflict (a scan's fusion is stale: frames were added after it)", 412: "Precondition failed (stale If-Match, or exists with If-None-Match: *)",
                 413: "Request body too large", 415: "Unsupported Content-Type",
                 422: "Invalid input (validation, bad cloud, units, idempotency key reuse, planning failure)",
                 428: "Precondition required (If-Match needed to replace)",
                 500: "Internal error (a defect; the body never carries internals)",
                 503: "Unavailable (Retry-After): planning queue full, planning process died, database or blob store unreachable",
                 504: "Computation time limit exceeded (the computation was stopped)"}


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` of a ``/v1`` route declaring the given error statuses, and always
    400 (unparsable body), 401, 422, 500 and 503 (database unreachable)."""
    wanted = sorted({400, 401, 422, 500, 503, *statuses})
    return {s: {"model": ErrorPublic, "description": _DESCRIPTIONS.get(s, "Error")} for s in wanted}


def _body(code: str, message: str, details: Any = None) -> dict[str, Any]:
    return jsonable_encoder(ErrorPublic(code=code, message=message, details=details))


def validation_details(raw: list[dict[str, Any]], prefix: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """pydantic's or FastAPI's validation errors as an error body's ``details`` (loc, msg, type
    each), every location under ``prefix``."""
    return [{"loc": [*prefix, *e.get("loc", ())], "msg": e.get("msg", ""), "type": e.get("type", "")} for e in raw]


def validation_error(errors: list[dict[str, Any]]) -> APIError:
    """The error of a body that failed validation (``errors``: loc, msg, type each): 400
    ``bad_request`` when it is not JSON at all, else 422 ``validation_error`` naming the first."""
    first = errors[0] if errors else {"loc": [], "msg": "invalid request", "type": ""}
    where = ".".join(str(p) for p in first["loc"])
    broken = next((e for e in errors if e.get("type") == "json_invalid"), None)
    if broken is not None:
        return APIError(400, "bad_request", f"the body is not valid JSON: {broken['msg']}", details=errors)
    return APIError(422, "validation_error", f"{where}: {first['msg']}", details=errors)


def error_response(err: APIError) -> JSONResponse:
    return JSONResponse(_body(err.code, err.message, err.details), status_code=err.status, headers=err.headers)


def install(app: FastAPI) -> None:
    """Register the exception handlers on ``app``."""

    @app.exception_handler(APIError)
    async def _api(request: Request, exc: APIError) -> JSONResponse:
        return error_response(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = validation_details(exc.errors())
        if (wrong := json_content_type_error(request.headers.get("content-type"), errors)) is not None:
            return error_response(wrong)
        return error_response(validation_error(errors))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
        headers = getattr(exc, "headers", None)
        if exc.status_code == 405 and (allowed := allowed_methods(request)):
            headers = {**(headers or {}), "Allow": ", ".join(allowed)}  # Starlette names only one route
        return JSONResponse(_body(code, str(exc.detail)), status_code=exc.status_code, headers=headers)

    async def _mapped(request: Request, exc: Exception) -> JSONResponse:
        mapped = from_library(exc)
        if mapped is None or mapped.status >= 500 and mapped.status != 503:
            log.error("error on %s %s: %r", request.method, request.url.path, exc)
        elif mapped.code == "database_unavailable":
            log.warning("database unavailable on %s %s: %s", request.method, request.url.path, exc)
        return error_response(mapped or APIError(500, "internal_error", "internal server error"))

    for kind in (StoreError, TPVPError, ValueError, *DATABASE_UNAVAILABLE):
        app.add_exception_handler(kind, _mapped)

    @app.exception_handler(Exception)
    async def _other(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return JSONResponse(_body("internal_error", "internal server error"), status_code=500)


def media_type(content_type: str | None) -> str:
    """The media type of a Content-Type header, lower case, without its parameters."""
    return (content_type or "").split(";", 1)[0].strip().lower()


def is_json(content_type: str | None) -> bool:
    """Whether a Content-Type header names JSON (``application/json`` or ``application/*+json``)."""
    media = media_type(content_type)
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


def json_content_type_error(content_type: str | None, errors: list[dict[str, Any]]) -> APIError | None:
    """The 415 of a JSON route whose body came without a JSON Content-Type (FastAPI then reads
    the body as bytes and says only "Input should be a valid dictionary"); None otherwise."""
    if is_json(content_type) or not any(e["loc"] == ["body"] for e in errors):
        return None
    media = (content_type or "").split(";", 1)[0].strip()
    found = f"the Content-Type header is {media!r}" if media else "the Content-Type header is missing"
    return APIError(415, "unsupported_media_type", f"{found}: this route takes a JSON body; send it with "
                    "Content-Type: application/json")


def allowed_methods(request: Request) -> list[str]:
    """Every method the app's OpenAPI document declares on the request's path (for ``Allow``)."""
    methods: set[str] = set()
    for template, item in request.app.openapi()["paths"].items():
        pattern = re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template))
        if re.fullmatch(pattern, request.url.path):
            methods |= {m.upper() for m in item}
    return sorted(methods)


class DeclaredBodyLimit:
    """ASGI middleware: refuse a declared ``Content-Length`` over the limit with a JSON 413.

    Starlette's own ``max_body_size`` check (which stays in place for chunked bodies, and whose
    413 reaches the handlers above) answers a declared oversize body in plain text; this one runs
    first so clients always get the JSON error body.
    """

    def __init__(self, app, max_body_size: int) -> None:  # noqa: ANN001 - ASGI app
        self.app = app
        self.max_body_size = max_body_size

    async def __call__(self, scope, receive, send) -> None:  # noqa: ANN001 - ASGI signature
        if scope["type"] == "http":
            for name, value in scope.get("headers", ()):
                if name == b"content-length":
                    try:
                        size = int(value)
                    except ValueError:
                        break
                    if size > self.max_body_size:
                        response = error_response(APIError(
                            413, "body_too_large", f"request body of {size} bytes exceeds the limit of {self.max_body_size}"))
                        await response(scope, receive, send)
                        return
                    break
        await self.app(scope, receive, send)
