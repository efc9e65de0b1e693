"""Signed page links: a browser opens a plan's or a registration's 3D page without the API key.

A link is the page's path with ``?token=<payload>.<signature>``. The payload (base64url JSON)
names the tenant, the id of the API key whose request signed it, the page's path and an expiry
(Unix seconds); the signature is HMAC-SHA256 of the payload under the server's link secret
(``TPVP_LINK_SECRET``, else ``<data_dir>/link-secret``). Verifying checks, in this order: the
signature, the expiry, the path (a link opens only the page it was signed for) and that the
signing key is still active and the tenant's (revoking the key ends its links). The page is then
read in the link's tenant, so another tenant's ids answer 404 as with a key.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import json
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import APIKeyQuery, HTTPAuthorizationCredentials
from starlette.concurrency import run_in_threadpool

from ..errors import APIError
from .deps import API_PREFIX, SettingsDep, StoreDep, TenantDep, _bearer, get_tenant

#: Query parameter of a signed page link.
TOKEN_PARAM = "token"


@dataclass(frozen=True)
class LinkClaims:
    """What a valid link grants: reading ``path`` in ``tenant`` until ``expires`` (Unix s)."""

    tenant: str
    key_id: str
    path: str
    expires: int


def sign(secret: bytes, claims: LinkClaims) -> str:
    """The token of ``claims`` (``<payload>.<signature>``, URL-safe)."""
    payload = _b64(json.dumps({"t": claims.tenant, "k": claims.key_id, "p": claims.path, "e": claims.expires},
                              separators=(",", ":"), sort_keys=True).encode())
    return f"{payload}.{_b64(_mac(secret, payload))}"


def verify(secret: bytes, token: str, *, path: str, now: float | None = None) -> LinkClaims:
    """The claims of ``token`` if it is signed under ``secret``, unexpired and made for ``path``;
    else :class:`~tpvp_service.errors.APIError` 401 ``invalid_link`` / ``link_expired`` or 403
    ``link_not_for_this_page``. The signing key is checked by the caller (it needs the store)."""
    claims = _decode(secret, token)
    if claims is None:
        raise APIError(401, "invalid_link", "the page link's signature does not match: the link was altered or "
                                            "signed by another server; ask for a new page_url")
    if (time.time() if now is None else now) >= claims.expires:
        when = datetime.fromtimestamp(claims.expires, timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        raise APIError(401, "link_expired", f"the page link expired at {when}; GET the plan or registration "
                                            "again for a fresh page_url")
    if claims.path != path:
        raise APIError(403, "link_not_for_this_page", f"this page link opens {claims.path}, not this page")
    return claims


def _decode(secret: bytes, token: str) -> LinkClaims | None:
    """The claims of a token whose signature matches, else None (also for any malformed token)."""
    payload, _, signature = token.partition(".")
    try:
        if not hmac.compare_digest(_unb64(signature), _mac(secret, payload)):
            return None
        fields = json.loads(_unb64(payload))
        return LinkClaims(str(fields["t"]), str(fields["k"]), str(fields["p"]), int(fields["e"]))
    except (binascii.Error, ValueError, KeyError, TypeError):
        return None


def plan_page_path(plant_id: str, plan_id: str) -> str:
    return f"{API_PREFIX}/plants/{plant_id}/plans/{plan_id}/view"


def registration_page_path(plant_id: str, registration_id: str) -> str:
    return f"{API_PREFIX}/plants/{plant_id}/registrations/{registration_id}/view"


@dataclass(frozen=True)
class PageLinks:
    """Signs page links for one request: its tenant and API key, its base URL."""

    base_url: str
    tenant: str
    key_id: str | None
    secret: bytes
    ttl_s: int

    def url(self, path: str) -> str:
        """The absolute URL of the page at ``path``, signed unless the service runs without keys."""
        if self.key_id is None:
            return self.base_url + path
        claims = LinkClaims(self.tenant, self.key_id, path, int(time.time()) + self.ttl_s)
        return f"{self.base_url}{path}?{TOKEN_PARAM}={sign(self.secret, claims)}"

    def plan(self, plant_id: str, plan_id: str) -> str:
        return self.url(plan_page_path(plant_id, plan_id))

    def registration(self, plant_id: str, registration_id: str) -> str:
        return self.url(registration_page_path(plant_id, registration_id))


def get_page_links(request: Request, tenant: TenantDep, settings: SettingsDep) -> PageLinks:
    return PageLinks(str(request.base_url).rstrip("/"), tenant, request.state.key_id, request.app.state.link_key,
                     settings.page_link_ttl_s)


PageLinksDep = Annotated[PageLinks, Depends(get_page_links)]

_link_token = APIKeyQuery(name=TOKEN_PARAM, scheme_name="PageLink", auto_error=False, description=(
    "A signed page link's token (the query of a plan's or registration's `page_url`): opens that page "
    "without an API key until it expires or its key is revoked."))


async def get_page_tenant(request: Request, settings: SettingsDep, store: StoreDep,
                          credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
                          token: Annotated[str | None, Depends(_link_token)]) -> str:
    """The tenant of a page request: the API key's (as every route), or that of a signed link made
    for this very page whose signing key is still active."""
    if credentials is not None or not settings.auth:
        return await get_tenant(request, settings, store, credentials)
    if not token:
        raise APIError(401, "unauthorized", "missing API key or page link: send Authorization: Bearer <key>, "
                                            "or open the page_url of the plan or registration",
                       headers={"WWW-Authenticate": "Bearer"})
    route = request.scope["route"]
    claims = verify(request.app.state.link_key, token, path=route.path_format.format(**request.path_params))
    if not await run_in_threadpool(store.key_active, claims.key_id, claims.tenant):
        raise APIError(401, "link_revoked", "the API key that signed this page link was revoked; ask for a "
                                            "new page_url with an active key")
    return claims.tenant


PageTenantDep = Annotated[str, Depends(get_page_tenant)]


def _mac(secret: bytes, payload: str) -> bytes:
    return hmac.new(secret, payload.encode("ascii", "replace"), hashlib.sha256).digest()


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode("ascii")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))
