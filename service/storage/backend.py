"""What every part of the store works through: the SQL engine, the blob store, the default retention.

SQLite (the embedded default) or PostgreSQL hold the metadata; each call takes a connection of
its own, so one :class:`Backend` serves every thread. SQLite runs in WAL mode and a write
transaction starts with ``BEGIN IMMEDIATE``: writers queue on the database lock instead of failing
when they upgrade a read lock.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from pathlib import Path

from sqlalchemy import Connection, create_engine, event, text
from sqlalchemy.engine import Engine

from .blobs import BlobStore, BlobUnavailable, FileBlobStore, S3BlobStore, blob_key
from .errors import StoreError
from .retention import Retention

log = logging.getLogger("tpvp.service")


class Backend:
    """The engine and blob store of one database.

    ``blobs`` holds the clouds; without it, a SQLite file store keeps them in ``blobs/`` next to
    the database file (any other URL needs one for every cloud operation). ``retention`` is the
    history every tenant without its own keeps.
    """

    def __init__(self, url: str, *, blobs: BlobStore | None = None, retention: Retention | None = None,
                 echo: bool = False) -> None:
        self.url = url
        self.is_sqlite = url.startswith("sqlite")
        self.retention = retention or Retention()
        self._blobs = blobs
        #: Clouds moved out of the database by the last ``migrate`` (priors, registrations).
        self.migrated: dict[str, int] = {}
        if self.is_sqlite:
            path = url.split("///", 1)[-1]
            if path and path != ":memory:":
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                if blobs is None:
                    self._blobs = FileBlobStore(Path(path).parent / "blobs")
            self.engine: Engine = create_engine(url, echo=echo,
                                                connect_args={"check_same_thread": False, "timeout": 30})
            _sqlite_events(self.engine)
        else:
            self.engine = create_engine(url, echo=echo, pool_pre_ping=True, pool_size=10, max_overflow=20)

    # -- connections -------------------------------------------------------------------------

    def read(self) -> Connection:
        """A connection for reads (``with db.read() as conn``)."""
        return self.engine.connect()

    @contextlib.contextmanager
    def transaction(self) -> Iterator[Connection]:
        """A write transaction, committed when the block ends and rolled back when it raises
        (``BEGIN IMMEDIATE`` on SQLite, so writers queue instead of failing)."""
        with self.engine.connect().execution_options(tpvp_immediate=True) as conn, conn.begin():
            yield conn

    def close(self) -> None:
        self.engine.dispose()
        if self._blobs is not None:
            self._blobs.close()

    def ping(self) -> bool:
        try:
            with self.read() as conn:
                conn.execute(text("SELECT 1"))
            return True
        except Exception:  # noqa: BLE001 - readiness reports any failure as not ready
            return False

    # -- blobs -------------------------------------------------------------------------------

    @property
    def blobs(self) -> BlobStore:
        if self._blobs is None:
            raise StoreError(f"no blob store configured for {self.engine.url.render_as_string()}")
        return self._blobs

    def put_blob(self, namespace: str, data: bytes) -> str:
        """Store ``data`` under its content address in ``namespace``; returns the key."""
        key = blob_key(namespace, data)
        self.blobs.put(key, data)
        return key

    def prepare_blobs(self) -> None:
        """Create the S3 bucket when it is missing; an unreachable store is logged, not fatal
        (``/readyz`` reports it until it answers)."""
        if isinstance(self._blobs, S3BlobStore):
            try:
                self._blobs.ensure_bucket()
            except BlobUnavailable as exc:
                log.warning("%s", exc)

    def check_blobs(self) -> str | None:
        """None when the blob store answers, else why not (for ``/readyz``)."""
        return self.blobs.check() if self._blobs is not None else "no blob store configured"


def _sqlite_events(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _connect(dbapi_conn, _record) -> None:  # noqa: ANN001 - DB-API types
        dbapi_conn.isolation_level = None  # SQLAlchemy emits BEGIN itself (below)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA busy_timeout=30000")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _begin(conn: Connection) -> None:
        immediate = conn.get_execution_options().get("tpvp_immediate", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")
