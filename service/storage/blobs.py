"""Blob stores: where the clouds' bytes live, content-addressed by SHA-256.

SQL keeps a cloud's metadata and its blob key; the bytes live here. A key is
``<namespace>/<sha256 of the bytes>``; :meth:`BlobStore.get` recomputes the hash and raises
:class:`BlobCorrupt` when the bytes do not match, so a damaged blob is never served as valid.

Two implementations behind one small interface:

- :class:`FileBlobStore`, the embedded default: files under a directory, each written to a
  temporary name, fsynced, renamed into place and the directory fsynced, so no partial file is
  ever visible under a key and an acknowledged write survives a crash.
- :class:`S3BlobStore`: any S3-compatible object store (AWS S3, SeaweedFS, MinIO, Ceph) through
  boto3; credentials come from the standard AWS environment variables.

Either raises :class:`BlobUnavailable` when the backend cannot be reached (the service answers
503 with ``Retry-After``) and :class:`BlobMissing` for a key that is not there.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .errors import StoreError

_KEY = re.compile(r"^[0-9a-f]{2,64}/[0-9a-f]{64}$")


class BlobUnavailable(StoreError):
    """The blob store cannot be reached (network, permissions, disk): retry later."""


class BlobMissing(StoreError):
    """A blob key that metadata refers to is not in the blob store."""


class BlobCorrupt(StoreError):
    """A blob's bytes do not hash to its key."""


@dataclass(frozen=True)
class BlobInfo:
    key: str
    size: int
    modified: datetime


def blob_key(namespace: str, data: bytes) -> str:
    """The content address of ``data`` inside ``namespace`` (lowercase hex)."""
    return f"{namespace}/{hashlib.sha256(data).hexdigest()}"


def check_key(key: str) -> str:
    if not _KEY.match(key):
        raise ValueError(f"key: not a blob key: {key!r}")
    return key


def verified(key: str, data: bytes) -> bytes:
    """``data`` when it hashes to ``key``; :class:`BlobCorrupt` otherwise."""
    actual = hashlib.sha256(data).hexdigest()
    if actual != key.rsplit("/", 1)[-1]:
        raise BlobCorrupt(f"blob {key} is corrupt: its bytes hash to {actual[:16]}...")
    return data


class BlobStore:
    """The interface: ``put`` (idempotent), ``get`` (hash-verified), ``delete``, ``list``, ``check``."""

    #: Where the blobs live, for logs and readiness (no credentials).
    location: str = ""

    def put(self, key: str, data: bytes) -> None:
        raise NotImplementedError

    def get(self, key: str) -> bytes:
        raise NotImplementedError

    def delete(self, key: str) -> None:
        """Remove ``key``; a missing key is not an error."""
        raise NotImplementedError

    def list(self) -> Iterator[BlobInfo]:
        raise NotImplementedError

    def check(self) -> str | None:
        """None when the store answers, else why not (for ``/readyz``)."""
        raise NotImplementedError

    def close(self) -> None:
        pass


class FileBlobStore(BlobStore):
    """Blobs as files ``<root>/<namespace>/<sha256>``."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.location = str(self.root)

    def _path(self, key: str) -> Path:
        return self.root / check_key(key)

    def put(self, key: str, data: bytes) -> None:
        path = self._path(key)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, path)
            except BaseException:
                with contextlib.suppress(Exception):
                    os.unlink(tmp)
                raise
            _fsync_dir(path.parent)
        except OSError as exc:
            raise BlobUnavailable(f"blob store {self.location}: cannot write {key}: {exc.strerror or exc}") from exc

    def get(self, key: str) -> bytes:
        try:
            data = self._path(key).read_bytes()
        except FileNotFoundError:
            raise BlobMissing(f"blob {key} is missing from {self.location}") from None
        except OSError as exc:
            raise BlobUnavailable(f"blob store {self.location}: cannot read {key}: {exc.strerror or exc}") from exc
        return verified(key, data)

    def delete(self, key: str) -> None:
        try:
            self._path(key).unlink(missing_ok=True)
        except OSError as exc:
            raise BlobUnavailable(f"blob store {self.location}: cannot delete {key}: {exc.strerror or exc}") from exc

    def list(self) -> Iterator[BlobInfo]:
        if not self.root.is_dir():
            return
        for folder in sorted(self.root.iterdir()):
            if not folder.is_dir():
                continue
            for path in sorted(folder.iterdir()):
                key = f"{folder.name}/{path.name}"
                if _KEY.match(key):
                    st = path.stat()
                    yield BlobInfo(key, st.st_size, datetime.fromtimestamp(st.st_mtime, timezone.utc))
                elif path.name.startswith(".tmp-") and time.time() - path.stat().st_mtime > 3600:
                    with contextlib.suppress(Exception):  # a temporary file left by a crash mid-write
                        path.unlink()

    def check(self) -> str | None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            if not os.access(self.root, os.W_OK):
                return f"blob directory {self.root} is not writable"
        except OSError as exc:
            return f"blob directory {self.root}: {exc.strerror or exc}"
        return None


class S3BlobStore(BlobStore):
    """Blobs as objects ``<prefix><namespace>/<sha256>`` in one bucket of an S3-compatible store."""

    def __init__(self, endpoint_url: str | None, bucket: str, *, prefix: str = "", region: str | None = None,
                 connect_timeout_s: float = 3.0, read_timeout_s: float = 30.0, client: Any = None) -> None:
        if not bucket:
            raise ValueError("bucket: an S3 blob store needs a bucket name (TPVP_BLOB_BUCKET)")
        self.bucket = bucket
        self.prefix = prefix
        self.location = f"{endpoint_url or 's3'}/{bucket}/{prefix}"
        self._client = client or _s3_client(endpoint_url, region, connect_timeout_s, read_timeout_s)

    def _object(self, key: str) -> str:
        return self.prefix + check_key(key)

    def _unavailable(self, action: str, key: str, exc: BaseException) -> BlobUnavailable:
        return BlobUnavailable(f"object store {self.location}: cannot {action} {key}: {_describe(exc)}")

    def put(self, key: str, data: bytes) -> None:
        name = self._object(key)
        try:
            self._client.put_object(Bucket=self.bucket, Key=name, Body=data,
                                    ContentType="application/octet-stream")
        except Exception as exc:  # noqa: BLE001 - botocore raises many kinds; all mean: not stored
            raise self._unavailable("write", key, exc) from exc

    def get(self, key: str) -> bytes:
        name = self._object(key)
        try:
            data = self._client.get_object(Bucket=self.bucket, Key=name)["Body"].read()
        except Exception as exc:  # noqa: BLE001
            if _error_code(exc) in ("NoSuchKey", "404", "NotFound"):
                raise BlobMissing(f"blob {key} is missing from {self.location}") from None
            raise self._unavailable("read", key, exc) from exc
        return verified(key, data)

    def delete(self, key: str) -> None:
        name = self._object(key)
        try:
            self._client.delete_object(Bucket=self.bucket, Key=name)
        except Exception as exc:  # noqa: BLE001
            if _error_code(exc) not in ("NoSuchKey", "404", "NotFound"):
                raise self._unavailable("delete", key, exc) from exc

    def list(self) -> Iterator[BlobInfo]:
        try:
            pages = self._client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=self.prefix)
            for page in pages:
                for obj in page.get("Contents", ()):
                    key = obj["Key"][len(self.prefix):]
                    if _KEY.match(key):
                        yield BlobInfo(key, int(obj["Size"]), obj["LastModified"])
        except Exception as exc:  # noqa: BLE001
            raise self._unavailable("list", "the bucket", exc) from exc

    def check(self) -> str | None:
        try:
            self._client.head_bucket(Bucket=self.bucket)
        except Exception as exc:  # noqa: BLE001 - readiness reports any failure
            return f"object store {self.location}: {_describe(exc)}"
        return None

    def ensure_bucket(self) -> None:
        """Create the bucket when it does not exist (``tpvp migrate``, tests)."""
        if self.check() is None:
            return
        try:
            self._client.create_bucket(Bucket=self.bucket)
        except Exception as exc:  # noqa: BLE001
            if _error_code(exc) not in ("BucketAlreadyOwnedByYou", "BucketAlreadyExists"):
                raise self._unavailable("create", "the bucket", exc) from exc

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._client.close()


def open_blob_store(url: str | None, data_dir: str | os.PathLike, *, bucket: str | None = None) -> BlobStore:
    """The blob store a URL names: unset or ``file://PATH`` a directory (default
    ``<data_dir>/blobs``), ``http(s)://endpoint`` or ``s3://`` (AWS) an S3 bucket."""
    if not url:
        return FileBlobStore(Path(data_dir) / "blobs")
    if url.startswith("file://"):
        return FileBlobStore(url[len("file://"):])
    if url.startswith(("http://", "https://")):
        return S3BlobStore(url, bucket or "")
    if url.startswith("s3://"):
        name, _, prefix = url[len("s3://"):].partition("/")
        return S3BlobStore(None, bucket or name, prefix=(prefix.rstrip("/") + "/") if prefix else "")
    raise ValueError(f"blob_url: {url!r} is neither file://PATH, http(s)://ENDPOINT nor s3://BUCKET")


def _s3_client(endpoint_url: str | None, region: str | None, connect_timeout_s: float, read_timeout_s: float,
               *, access_key: str | None = None, secret_key: str | None = None):
    """A boto3 S3 client; credentials from the arguments, else boto3's chain (AWS_* variables)."""
    import boto3
    from botocore.config import Config

    config = Config(connect_timeout=connect_timeout_s, read_timeout=read_timeout_s,
                    retries={"max_attempts": 2, "mode": "standard"}, s3={"addressing_style": "path"},
                    max_pool_connections=32)
    return boto3.session.Session().client("s3", endpoint_url=endpoint_url, config=config,
                                          aws_access_key_id=access_key, aws_secret_access_key=secret_key,
                                          region_name=region or os.environ.get("AWS_REGION") or "us-east-1")


def _error_code(exc: BaseException) -> str | None:
    response = getattr(exc, "response", None)
    if isinstance(response, dict):
        return str(response.get("Error", {}).get("Code"))
    return None


def _describe(exc: BaseException) -> str:
    code = _error_code(exc)
    return f"{code}: {exc}" if code else f"{type(exc).__name__}: {exc}"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
