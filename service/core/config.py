"""The service's one settings object, read from ``TPVP_*`` environment variables.

Defaults are the safe ones: bind to loopback, authentication on, an embedded SQLite store under
``TPVP_DATA_DIR`` (default :func:`default_data_dir`, the same whatever the working directory).
Every variable is listed in docs/service.md.
"""

from __future__ import annotations

import ipaddress
import os
import secrets
from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

from tpvp import limits

#: File in the data directory holding the generated link secret (when ``TPVP_LINK_SECRET`` is unset).
LINK_SECRET_FILE = "link-secret"


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/tpvp`` (XDG Base Directory), else ``~/.local/share/tpvp``."""
    xdg = os.environ.get("XDG_DATA_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".local" / "share"
    return base / "tpvp"


class Settings(BaseSettings):
    """Service settings; each field is the environment variable ``TPVP_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="TPVP_", extra="ignore")

    host: str = Field(default="127.0.0.1", description="Bind address of `tpvp serve`.")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port of `tpvp serve`.")
    workers: int = Field(default=1, ge=1, le=64, description="uvicorn worker processes (each has its own compute pool).")
    auth: bool = Field(default=True, description="Require an API key on /v1 (false only on a loopback host).")
    data_dir: Path = Field(default_factory=default_data_dir, description="Directory of the embedded SQLite store, the file blob store and the link secret (default `$XDG_DATA_HOME/tpvp`, else `~/.local/share/tpvp`).")
    database_url: str | None = Field(default=None, description="SQLAlchemy URL; `postgresql+psycopg://...` selects PostgreSQL. Default: SQLite in data_dir.")
    compute_workers: int = Field(default=1, ge=1, le=64, description="Planning processes per server process (spawn pool).")
    queue_size: int = Field(default=4, ge=0, le=1024, description="Requests that may wait for a planning process; beyond it 503.")
    request_timeout_s: float = Field(default=120.0, gt=0, le=3600, description="Compute-time limit of one register/plan/nbv/path computation (504 after it; the computation is stopped).")
    queue_timeout_s: float = Field(default=60.0, gt=0, le=3600, description="Longest wait of an admitted request for a free planning process (503 `queue_full` after it); not counted in the time limit.")
    retry_after_s: int = Field(default=5, ge=1, le=3600, description="`Retry-After` seconds sent with 503 when the queue is full.")
    max_body_bytes: int = Field(default=64 * 1024 * 1024, ge=1024, description="Request body limit (413 above it).")
    max_points: int = Field(default=limits.MAX_POINTS, ge=10, description="Maximum points of one uploaded cloud.")
    max_json_points: int = Field(default=limits.MAX_JSON_POINTS, ge=10, description="Maximum points of a cloud sent as JSON.")
    max_views: int = Field(default=limits.MAX_VIEWS, ge=1, le=limits.MAX_VIEWS_CEILING, description="Maximum views of a view space (preset, explicit or built) or path request; at most 5000.")
    max_extent_m: float = Field(default=limits.MAX_EXTENT_M, gt=0, description="Largest accepted bounding-box diagonal in metres (bigger looks like millimetres).")
    warm_workers: bool = Field(default=True, description="Import the library in every planning process at start-up.")
    idempotency_ttl_s: int = Field(default=24 * 3600, ge=60, description="How long a stored Idempotency-Key result is replayed.")
    blob_url: str | None = Field(default=None, description="Blob store of the clouds: unset = `<data_dir>/blobs`; `file://PATH`; `http(s)://HOST:PORT` an S3-compatible endpoint; `s3://BUCKET[/PREFIX]` AWS S3. S3 credentials: AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY.")
    blob_bucket: str = Field(default="tpvp", min_length=3, max_length=63, description="Bucket of an S3-compatible blob store (created by `tpvp migrate` when missing).")
    keep_prior_versions: int = Field(default=0, ge=0, description="Prior versions kept per plant, the latest always among them (0 = all).")
    prior_max_age_days: float = Field(default=0.0, ge=0, description="Prior versions older than this are pruned, never the latest (0 = no age limit).")
    keep_registrations: int = Field(default=20, ge=1, description="Registrations kept per plant (newest first).")
    registration_max_age_days: float = Field(default=0.0, ge=0, description="Registrations older than this are pruned (0 = no age limit).")
    keep_plans: int = Field(default=20, ge=1, description="Plans kept per plant (newest first).")
    max_row_plants: int = Field(default=limits.MAX_ROW_PLANTS, ge=1, le=limits.MAX_ROW_PLANTS_CEILING, description="Most plants of one row plan (`POST /v1/rows/plan`); at most 64.")
    keep_row_plans: int = Field(default=200, ge=1, description="Row plans kept per tenant (newest first).")
    keep_scans: int = Field(default=20, ge=1, description="Scans (a cycle's depth frames and their fusion) kept per plant (newest first).")
    max_scan_frames: int = Field(default=limits.MAX_SCAN_FRAMES, ge=1, le=4096, description="Most depth frames of one scan (422 `too_many_frames` above it).")
    link_secret: SecretStr | None = Field(default=None, min_length=32, description="Secret signing the pages' links (at least 32 characters; every replica needs the same). Unset: generated once into `<data_dir>/link-secret`.")
    page_link_ttl_s: int = Field(default=3600, ge=60, le=7 * 86400, description="Lifetime of a signed page link (`page_url`), seconds.")
    max_frame_side: int = Field(default=limits.MAX_FRAME_SIDE, ge=16, le=8192, description="Largest side of a depth image or scan camera, pixels (422 `image_too_large` above it).")

    def resolved_database_url(self) -> str:
        """The SQLAlchemy URL of the store (SQLite file under ``data_dir`` by default)."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(Path(self.data_dir) / 'tpvp.sqlite3').resolve()}"

    def link_key(self) -> bytes:
        """The key of the page links: ``link_secret``, else the secret in ``<data_dir>/link-secret``
        (32 random bytes, hex, written once with mode 0600; kept across restarts)."""
        if self.link_secret is not None:
            return self.link_secret.get_secret_value().encode()
        path = Path(self.data_dir) / LINK_SECRET_FILE
        if not path.exists():
            _write_once(path, secrets.token_hex(32))
        secret = path.read_text(encoding="ascii").strip()
        if len(secret) < 32:
            raise ValueError(f"{path}: the link secret is shorter than 32 characters; delete the file to "
                             "generate a new one (links signed before stop working)")
        return secret.encode()

    def retention(self):
        """The :class:`~tpvp_service.storage.Retention` every tenant's plants get."""
        from ..storage import Retention

        day = 86400.0
        return Retention(prior_versions=self.keep_prior_versions or None,
                         prior_max_age_s=self.prior_max_age_days * day or None,
                         registrations=self.keep_registrations,
                         registration_max_age_s=self.registration_max_age_days * day or None,
                         plans=self.keep_plans)

    def open_store(self):
        """The :class:`~tpvp_service.storage.Store` these settings name (database, blob store, retention)."""
        from ..storage import Store, open_blob_store

        blobs = open_blob_store(self.blob_url, self.data_dir, bucket=self.blob_bucket)
        return Store(self.resolved_database_url(), blobs=blobs, retention=self.retention())


def _write_once(path: Path, text: str) -> None:
    """Write ``path`` unless it exists; of concurrent writers (uvicorn workers) one wins and the
    others keep its file (a hard link publishes the complete file atomically)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    draft = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    fd = os.open(draft, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(text + "\n")
        os.link(draft, path)
    except FileExistsError:
        pass
    finally:
        draft.unlink(missing_ok=True)


def is_loopback(host: str) -> bool:
    """True when ``host`` only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@lru_cache
def get_settings() -> Settings:
    return Settings()
