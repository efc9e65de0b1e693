"""The store's timestamps: timezone-aware UTC, written and read back."""

from __future__ import annotations

from datetime import datetime, timezone


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def aware(t: datetime) -> datetime:
    """A timestamp read from a row, in UTC (SQLite gives it back without its zone)."""
    return t if t.tzinfo is not None else t.replace(tzinfo=timezone.utc)
