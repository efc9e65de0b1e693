"""The store's failures (the service maps each to one HTTP status in ``tpvp_service.errors``)."""

from __future__ import annotations


class StoreError(Exception):
    """Base of the store's failures."""


class NotFound(StoreError):
    def __init__(self, what: str, ident: str) -> None:
        super().__init__(f"{what.replace('_', ' ')} {ident!r} not found")
        self.what = what


class PreconditionFailed(StoreError):
    """If-Match does not name the current version, or If-None-Match: * and the plant exists."""


class PreconditionRequired(StoreError):
    """Replacing an existing prior needs If-Match."""


class NotFused(StoreError):
    """A scan's fused model was asked for before the scan was ever fused."""


class FusionStale(StoreError):
    """A scan's fused model was asked for after frames were added to it since its fusion."""
