"""Defaults of the SDK, in one place (as openai-python keeps them).

A client's base URL comes from its ``base_url`` argument, then ``TPVP_BASE_URL``, then
:data:`DEFAULT_BASE_URL`; its key from ``api_key``, then ``TPVP_API_KEY``.
"""

from __future__ import annotations

import httpx

DEFAULT_BASE_URL = "http://127.0.0.1:8000"
"""Where ``tpvp serve`` listens by default."""

BASE_URL_ENV = "TPVP_BASE_URL"
API_KEY_ENV = "TPVP_API_KEY"

DEFAULT_TIMEOUT = httpx.Timeout(120.0, connect=5.0)
"""Per attempt: 5 s to connect, 120 s for everything else (a plan registers, ray-casts and
solves on the server; the service's own per-request limit is the real bound)."""

DEFAULT_MAX_RETRIES = 2
"""Retries after the first attempt of an idempotent call (so at most 3 attempts)."""

INITIAL_RETRY_DELAY = 0.5
"""Seconds before the first retry; doubled each time, with +-25 % jitter."""

MAX_RETRY_DELAY = 8.0
"""Upper bound on one back-off sleep (also caps a server's ``Retry-After``)."""

RETRY_STATUSES = frozenset({408, 429, 500, 502, 503})
"""Statuses worth retrying for idempotent calls (a 4xx other than these is the caller's to fix).
504 is not among them: the service answers 504 when a computation ran past its time limit, and
the same computation would only run out of time again."""

IDEMPOTENCY_HEADER = "Idempotency-Key"
REQUEST_ID_HEADER = "x-request-id"
USER_AGENT = "tpvp-client/0.1.0"
