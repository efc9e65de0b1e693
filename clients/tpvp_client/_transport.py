"""HTTP transport of the SDK: base URL and key resolution, retries with back-off, error mapping.

:class:`SyncTransport` is the one description of a call's attempts: ``AsyncTransport``
(``_async_transport.py``) is written from it by ``scripts/gen_async_client.py``.

One *logical call* (``client.plan(...)``) may take several *attempts*. Each logical call that
the server treats idempotently gets one ``Idempotency-Key`` generated before the first attempt
and re-sent unchanged on every retry, so the server replays its stored result instead of
planning twice. Retry rules (:func:`_retryable`):

- a connection that was never established (refused, DNS) is retried for every call: nothing
  reached the server;
- timeouts, dropped connections and the statuses in ``RETRY_STATUSES`` are retried only for
  idempotent calls (GET, DELETE, and POST/PUT sent with an ``Idempotency-Key``);
- at most ``max_retries`` retries; the sleep doubles from ``INITIAL_RETRY_DELAY`` with jitter,
  capped at ``MAX_RETRY_DELAY``, and honours the server's ``Retry-After`` within that cap.
"""

from __future__ import annotations

import os
import random
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Mapping

import httpx

from tpvp_client import _constants as C
from tpvp_client.errors import APIConnectionError, APIStatusError, APITimeoutError, status_error

__all__ = ["RequestSpec", "SyncTransport", "resolve_base_url", "resolve_api_key"]


def resolve_base_url(base_url: str | None) -> str:
    """``base_url``, else ``$TPVP_BASE_URL``, else the default; trailing slash removed."""
    url = base_url or os.environ.get(C.BASE_URL_ENV) or C.DEFAULT_BASE_URL
    if not url.startswith(("http://", "https://")):
        raise ValueError(f"base_url must start with http:// or https://, got {url!r}")
    return url.rstrip("/")


def resolve_api_key(api_key: str | None) -> str | None:
    """``api_key``, else ``$TPVP_API_KEY``, else ``None`` (a server with ``--no-auth``)."""
    return api_key or os.environ.get(C.API_KEY_ENV) or None


def new_idempotency_key() -> str:
    return f"tpvp-{uuid.uuid4().hex}"


@dataclass
class RequestSpec:
    """One logical call: everything needed to (re)build each attempt's request."""

    method: str
    path: str
    params: Mapping[str, Any] | None = None
    json: Any = None
    content: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    idempotent: bool = False
    """Safe to repeat: GET/DELETE, or a POST/PUT whose ``Idempotency-Key`` the server honours."""
    idempotency_key: str | None = None
    """Set to send an ``Idempotency-Key``; :meth:`with_idempotency` generates one per call."""
    timeout: httpx.Timeout | float | None = None

    def with_idempotency(self, key: str | None = None) -> "RequestSpec":
        self.idempotency_key = key or new_idempotency_key()
        self.idempotent = True
        return self


class _Base:
    def __init__(
        self,
        base_url: str | None,
        api_key: str | None,
        *,
        timeout: httpx.Timeout | float | None,
        max_retries: int | None,
        default_headers: Mapping[str, str] | None,
    ) -> None:
        self.base_url = resolve_base_url(base_url)
        self.api_key = resolve_api_key(api_key)
        self.timeout = C.DEFAULT_TIMEOUT if timeout is None else timeout
        self.max_retries = C.DEFAULT_MAX_RETRIES if max_retries is None else int(max_retries)
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.default_headers = dict(default_headers or {})

    def _headers(self, spec: RequestSpec) -> dict[str, str]:
        headers = {"User-Agent": C.USER_AGENT, "Accept": "application/json", **self.default_headers}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        if spec.idempotency_key:
            headers[C.IDEMPOTENCY_HEADER] = spec.idempotency_key
        headers.update(spec.headers)
        return headers

    def _build(self, client: httpx.Client | httpx.AsyncClient, spec: RequestSpec) -> httpx.Request:
        return client.build_request(
            spec.method,
            self.base_url + spec.path,
            params=spec.params,
            json=spec.json if spec.content is None else None,
            content=spec.content,
            headers=self._headers(spec),
            timeout=self.timeout if spec.timeout is None else spec.timeout,
        )

    def _retry_delay(self, spec: "RequestSpec", attempt: int, exc: Exception | None,
                     response: httpx.Response | None) -> float | None:
        """Seconds to wait before the next attempt, or None when this failure is final."""
        if attempt < self.max_retries and _retryable(spec, exc, response):
            return self._delay(attempt, response)
        return None

    def _delay(self, attempt: int, response: httpx.Response | None) -> float:
        if response is not None and "retry-after" in response.headers:
            try:
                return min(C.MAX_RETRY_DELAY, max(0.0, float(response.headers["retry-after"])))
            except ValueError:
                pass
        base = min(C.MAX_RETRY_DELAY, C.INITIAL_RETRY_DELAY * 2**attempt)
        return base * random.uniform(0.75, 1.25)


def _retryable(spec: RequestSpec, exc: Exception | None, response: httpx.Response | None) -> bool:
    if isinstance(exc, httpx.ConnectError):
        return True  # never reached the server
    if not spec.idempotent:
        return False
    if exc is not None:
        return isinstance(exc, (httpx.TimeoutException, httpx.NetworkError, httpx.RemoteProtocolError))
    return response is not None and response.status_code in C.RETRY_STATUSES


def _map_exception(exc: Exception) -> Exception:
    if isinstance(exc, httpx.TimeoutException):
        return APITimeoutError(f"request timed out: {exc}")
    return APIConnectionError(f"connection error: {exc}")


def _status_error(response: httpx.Response) -> APIStatusError:
    """Map an error response to the typed error, carrying the server's code and message."""
    body: Any = None
    code = f"http_{response.status_code}"
    message = response.reason_phrase or "error"
    try:
        body = response.json()
    except ValueError:
        text = response.text.strip()
        if text:
            message = text[:500]
    if isinstance(body, dict):
        err = body.get("error") if isinstance(body.get("error"), dict) else body
        if isinstance(err.get("code"), str):
            code = err["code"]
        if isinstance(err.get("message"), str):
            message = err["message"]
        elif isinstance(err.get("detail"), str):
            message = err["detail"]
        elif isinstance(err.get("detail"), list):  # FastAPI's validation list
            message = "; ".join(
                f"{'.'.join(str(p) for p in d.get('loc', []))}: {d.get('msg', '')}"
                for d in err["detail"]
                if isinstance(d, dict)
            ) or message
    request_id = response.headers.get(C.REQUEST_ID_HEADER)
    if request_id is None and isinstance(body, dict):
        rid = (body.get("error") or {}).get("request_id") if isinstance(body.get("error"), dict) else body.get("request_id")
        request_id = rid if isinstance(rid, str) else None
    return status_error(
        response.status_code,
        code,
        message,
        request_id=request_id,
        body=body,
        headers={k.lower(): v for k, v in response.headers.items()},
    )


class SyncTransport(_Base):
    """Blocking transport over an :class:`httpx.Client` (injectable; closed only if owned)."""

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = None,
        max_retries: int | None = None,
        http_client: httpx.Client | None = None,
        default_headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(
            base_url, api_key, timeout=timeout, max_retries=max_retries, default_headers=default_headers
        )
        self._owns_client = http_client is None
        self._client = http_client or httpx.Client()

    def close(self) -> None:
        if self._owns_client:
            self._client.close()

    def request(self, spec: RequestSpec) -> httpx.Response:
        """Send ``spec`` with retries; return the 2xx/3xx response or raise an ``APIError``."""
        attempt = 0
        while True:
            try:
                response = self._client.send(self._build(self._client, spec))
                response.read()
            except httpx.HTTPError as exc:
                delay = self._retry_delay(spec, attempt, exc, None)
                if delay is None:
                    raise _map_exception(exc) from exc
            else:
                if response.status_code < 400:
                    return response
                delay = self._retry_delay(spec, attempt, None, response)
                if delay is None:
                    raise _status_error(response)
            time.sleep(delay)
            attempt += 1

