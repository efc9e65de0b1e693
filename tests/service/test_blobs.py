"""The two blob stores behind one interface: the filesystem and S3 (a real SeaweedFS server)."""

from __future__ import annotations

import os

import pytest

from tpvp_service.storage import BlobCorrupt, BlobMissing, BlobUnavailable, FileBlobStore, S3BlobStore, open_blob_store
from tpvp_service.storage.blobs import blob_key

from service_testlib import free_port


@pytest.fixture(params=["file", "s3"])
def blobs(request, tmp_path):
    store = FileBlobStore(tmp_path / "blobs") if request.param == "file" else request.getfixturevalue("s3").blob_store()
    yield store
    store.close()


def test_put_get_list_delete(blobs):
    data = os.urandom(100_000)
    key = blob_key("0" * 32, data)
    blobs.put(key, data)
    blobs.put(key, data)  # idempotent: the same content has the same key
    assert blobs.get(key) == data
    assert [(b.key, b.size) for b in blobs.list()] == [(key, len(data))]
    blobs.delete(key)
    blobs.delete(key)  # deleting a missing key is no error
    with pytest.raises(BlobMissing, match=key):
        blobs.get(key)
    assert list(blobs.list()) == [] and blobs.check() is None


def test_a_blob_whose_bytes_do_not_match_its_key_is_corrupt(blobs):
    key = blob_key("1" * 32, b"the real bytes")
    blobs.put(key, b"other bytes")  # as if the medium had flipped them
    with pytest.raises(BlobCorrupt, match="corrupt"):
        blobs.get(key)


def test_keys_are_checked(blobs):
    with pytest.raises(ValueError, match="not a blob key"):
        blobs.put("../../etc/passwd", b"x")


def test_a_failed_file_write_leaves_nothing_under_the_key(tmp_path, monkeypatch):
    store = FileBlobStore(tmp_path)
    key = blob_key("2" * 32, b"payload")

    def crash(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(BlobUnavailable, match="No space left"):
        store.put(key, b"payload")
    assert list((tmp_path / ("2" * 32)).iterdir()) == []  # neither the key nor a temporary file


def test_an_unreachable_object_store_is_unavailable_not_missing():
    port = free_port()  # nothing listens there
    store = S3BlobStore(f"http://127.0.0.1:{port}", "tpvp", connect_timeout_s=0.5)
    key = blob_key("3" * 32, b"x")
    with pytest.raises(BlobUnavailable, match="object store"):
        store.put(key, b"x")
    with pytest.raises(BlobUnavailable):
        store.get(key)
    assert "object store" in store.check()


def test_blob_urls():
    assert isinstance(open_blob_store(None, "/data"), FileBlobStore)
    assert open_blob_store("file:///srv/blobs", "/data").location == "/srv/blobs"
    s3 = open_blob_store("http://127.0.0.1:8333", "/data", bucket="clouds")
    assert isinstance(s3, S3BlobStore) and s3.bucket == "clouds"
    with pytest.raises(ValueError, match="blob_url"):
        open_blob_store("ftp://x", "/data")
