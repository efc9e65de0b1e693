"""The asyncio HTTP transport, :class:`AsyncTransport` (the retry rules are ``_transport``'s).

Written by ``scripts/gen_async_client.py`` from ``_transport.py``: do not edit. Change the blocking
class and run the script (``tests/clients/test_async_twins.py`` fails while this file is stale).
"""

from __future__ import annotations

import asyncio
from typing import Mapping

import httpx

from tpvp_client._transport import RequestSpec, _Base, _map_exception, _status_error

__all__ = ["AsyncTransport"]


class AsyncTransport(_Base):
    """Asyncio transport over an :class:`httpx.AsyncClient` (injectable; closed only if owned)."""

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeout: httpx.Timeout | float | None = None,
        max_retries: int | None = None,
        http_client: httpx.AsyncClient | None = None,
        default_headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(
            base_url, api_key, timeout=timeout, max_retries=max_retries, default_headers=default_headers
        )
        self._owns_client = http_client is None
        self._client = http_client or httpx.AsyncClient()

    async def close(self) -> None:
        if self._owns_client:
            await self._client.aclose()

    async def request(self, spec: RequestSpec) -> httpx.Response:
        """Send ``spec`` with retries; return the 2xx/3xx response or raise an ``APIError``."""
        attempt = 0
        while True:
            try:
                response = await self._client.send(self._build(self._client, spec))
                await response.aread()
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
            await asyncio.sleep(delay)
            attempt += 1
