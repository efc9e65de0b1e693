"""Which blobs the rows refer to, and deleting the ones a commit left unreferenced.

Every write is "blob first, then the metadata row", so a blob is deleted only after the commit
that stopped referring to it, and only when no other row (another plant version holding the same
bytes) still names it. A blob store that fails then leaves the blob to ``tpvp gc``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from sqlalchemy import Connection, select

from . import schema as s
from .blobs import BlobUnavailable

if TYPE_CHECKING:
    from .backend import Backend

log = logging.getLogger("tpvp.service")


@dataclass
class Freed:
    """Blob keys a transaction stopped referencing (deleted once it commits) and what it pruned."""

    keys: set[str] = field(default_factory=set)
    versions: int = 0
    registrations: int = 0


def referenced_keys(conn: Connection) -> set[str]:
    """Every blob key a row names."""
    referenced = set()
    for table, column in s.BLOB_REFERENCES:
        referenced.update(k for k in conn.execute(select(table.c[column])).scalars() if k)
    return referenced


def drop_unreferenced(db: Backend, keys: set[str]) -> None:
    """Delete the blobs of ``keys`` that no row refers to any more (after the commit that freed
    them); a blob store that fails here leaves them to ``gc``."""
    keys = {k for k in keys if k}
    if not keys:
        return
    with db.read() as conn:
        for table, column in s.BLOB_REFERENCES:
            keys -= set(conn.execute(select(table.c[column]).where(table.c[column].in_(keys))).scalars())
    for key in keys:
        try:
            db.blobs.delete(key)
        except BlobUnavailable as exc:
            log.warning("blob %s stays for tpvp gc: %s", key, exc)
