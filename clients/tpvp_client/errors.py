"""The SDK's typed error tree.

Everything the SDK raises on a failed call derives from :class:`APIError`::

    APIError
    |-- APIConnectionError          the server could not be reached (refused, DNS, reset)
    |   `-- APITimeoutError         the request ran past its timeout
    `-- APIStatusError              the server answered with a 4xx / 5xx status
        |-- BadRequestError         400
        |-- AuthenticationError     401
        |-- PermissionDeniedError   403
        |-- NotFoundError           404 (also another tenant's plant)
        |-- ConflictError           409
        |-- PreconditionFailedError 412 (stale ``If-Match``) and 428 (``If-Match`` required)
        |-- PayloadTooLargeError    413
        |-- UnprocessableError      422 (bad input; the server's code says which)
        |-- RateLimitedError        429
        |-- InternalServerError     500 and other 5xx
        |   `-- ComputeTimeoutError 504 (the computation ran past the service's time limit)
        `-- UnavailableError        503 (queue full, not ready; carries ``retry_after``)

Bad arguments given to an SDK function before anything is sent raise :class:`ValueError`
naming the argument, as in the library. The in-process backend raises the same status errors
as the server would (see :func:`status_error`), so code written against one works on the other.
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = [
    "APIError",
    "APIConnectionError",
    "APITimeoutError",
    "APIStatusError",
    "BadRequestError",
    "AuthenticationError",
    "PermissionDeniedError",
    "NotFoundError",
    "ConflictError",
    "PreconditionFailedError",
    "PayloadTooLargeError",
    "UnprocessableError",
    "RateLimitedError",
    "InternalServerError",
    "ComputeTimeoutError",
    "UnavailableError",
    "status_error",
]


class APIError(Exception):
    """Base class of every failure of an SDK call."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class APIConnectionError(APIError):
    """The request never got an answer: connection refused, reset, DNS failure."""


class APITimeoutError(APIConnectionError):
    """The request was sent (or being sent) but no answer came within the timeout."""

    def __init__(self, message: str = "request timed out") -> None:
        super().__init__(message)


class APIStatusError(APIError):
    """The server answered with an error status.

    Attributes:
        status_code: the HTTP status.
        code: the server's machine-readable error code (e.g. ``"plant_not_found"``), or
            ``"http_<status>"`` where the body carried none.
        message: the server's human-readable message.
        request_id: the server's request id header (``X-Request-ID``) where it sent one.
        body: the decoded JSON error body (or ``None``).
        headers: the response headers (lower-case names).
    """

    def __init__(
        self,
        status_code: int,
        code: str,
        message: str,
        *,
        request_id: str | None = None,
        body: Any = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.status_code = status_code
        self.code = code
        self.request_id = request_id
        self.body = body
        self.headers = dict(headers or {})

    def __str__(self) -> str:
        rid = f", request_id={self.request_id}" if self.request_id else ""
        return f"{self.status_code} {self.code}: {self.message}{rid}"


class BadRequestError(APIStatusError):
    """400: the request was malformed."""


class AuthenticationError(APIStatusError):
    """401: no API key, or one the server does not know (or revoked)."""


class PermissionDeniedError(APIStatusError):
    """403: the key is valid but not allowed to do this."""


class NotFoundError(APIStatusError):
    """404: no such plant, version, registration (another tenant's plant answers this too)."""


class ConflictError(APIStatusError):
    """409: the resource exists already (e.g. ``If-None-Match: *`` on an existing prior)."""


class PreconditionFailedError(ConflictError):
    """412 (the ``If-Match`` version is stale) or 428 (``If-Match`` is required to replace)."""


class PayloadTooLargeError(APIStatusError):
    """413: the body is over the server's limit."""


class UnprocessableError(APIStatusError):
    """422: the input is well-formed but invalid (NaN, too few points, millimetres, ...)."""


class _RetryAfter:
    """``retry_after``: the server's ``Retry-After`` hint in seconds, if any."""

    headers: Mapping[str, str]

    @property
    def retry_after(self) -> float | None:
        return _retry_after(self.headers)


class RateLimitedError(_RetryAfter, APIStatusError):
    """429: too many requests; ``retry_after`` is the server's hint in seconds, if any."""


class InternalServerError(APIStatusError):
    """500 or another 5xx status without a more specific class."""


class ComputeTimeoutError(InternalServerError):
    """504: the registration or plan ran past the service's per-request time limit."""


class UnavailableError(_RetryAfter, APIStatusError):
    """503: the planning queue is full or the service is not ready; retried with backoff."""


_BY_STATUS: dict[int, type[APIStatusError]] = {
    400: BadRequestError,
    401: AuthenticationError,
    403: PermissionDeniedError,
    404: NotFoundError,
    409: ConflictError,
    412: PreconditionFailedError,
    413: PayloadTooLargeError,
    422: UnprocessableError,
    428: PreconditionFailedError,
    429: RateLimitedError,
    503: UnavailableError,
    504: ComputeTimeoutError,
}


def _retry_after(headers: Mapping[str, str]) -> float | None:
    value = headers.get("retry-after")
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        return None


def status_error(
    status_code: int,
    code: str,
    message: str,
    *,
    request_id: str | None = None,
    body: Any = None,
    headers: Mapping[str, str] | None = None,
) -> APIStatusError:
    """Build the :class:`APIStatusError` subclass for ``status_code`` (the one mapping)."""
    if status_code in _BY_STATUS:
        cls = _BY_STATUS[status_code]
    elif status_code >= 500:
        cls = InternalServerError
    else:
        cls = APIStatusError
    return cls(status_code, code, message, request_id=request_id, body=body, headers=headers)
