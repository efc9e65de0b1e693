"""Several replicas on one PostgreSQL and one S3 object store (the compose deployment): started
together they create the schema once, and an ETag race across replicas has exactly one winner."""

from __future__ import annotations

import io
import threading

import httpx
import numpy as np
import pytest
from sqlalchemy import text

from tpvp_service.storage import Store
from tpvp_service.storage.schema import SCHEMA_VERSION
from tpvp.data.readers import encode_cloud

from service_testlib import cloud, fresh_database, spawn_server, stop_server, wait_live

pytestmark = pytest.mark.postgres

NPY = {"Content-Type": "application/x-npy"}


@pytest.fixture
def replicas(tmp_path, s3):
    with fresh_database("postgres", tmp_path, "tpvp_replicas") as url:
        bucket = s3.blob_store().bucket
        env = {"TPVP_DATABASE_URL": url, "TPVP_WARM_WORKERS": "false", "TPVP_DATA_DIR": str(tmp_path),
               "TPVP_BLOB_URL": s3.endpoint, "TPVP_BLOB_BUCKET": bucket, **s3.env}
        servers = [spawn_server(env) for _ in range(3)]  # all three migrate at once
        try:
            for proc, base in servers:
                wait_live(proc, base)
            store = Store(url)
            _, key = store.create_key("greenhouse-r")
            store.close()
            yield [base for _, base in servers], key, url
        finally:
            for proc, _ in servers:
                stop_server(proc)


def test_replicas_share_one_schema_and_one_winner(replicas):
    urls, key, db_url = replicas
    headers = {"Authorization": f"Bearer {key}"}
    store = Store(db_url)
    try:
        assert store.schema_version() == SCHEMA_VERSION
        with store.engine.connect() as conn:
            assert conn.execute(text("SELECT count(*) FROM tpvp_schema")).scalar() == 1
    finally:
        store.close()
    first = httpx.put(f"{urls[0]}/v1/plants/shared/prior", content=encode_cloud(cloud(50), "npy"),
                      headers={**headers, **NPY}, timeout=30)
    assert first.status_code == 201
    etag = first.headers["etag"]
    for base in urls:  # every replica sees the plant
        assert httpx.get(f"{base}/v1/plants/shared", headers=headers, timeout=30).headers["etag"] == etag
    barrier = threading.Barrier(len(urls))
    statuses: dict[int, int] = {}

    def write(i: int) -> None:
        body = encode_cloud(cloud(50, seed=100 + i), "npy")
        barrier.wait()
        r = httpx.put(f"{urls[i]}/v1/plants/shared/prior", content=body,
                      headers={**headers, **NPY, "If-Match": etag}, timeout=30)
        statuses[i] = r.status_code

    threads = [threading.Thread(target=write, args=(i,)) for i in range(len(urls))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(statuses.values()) == [200, 412, 412]
    winner = next(i for i, s in statuses.items() if s == 200)
    latest = httpx.get(f"{urls[(winner + 1) % 3]}/v1/plants/shared/prior/versions/2/cloud", headers=headers, timeout=30)
    assert np.array_equal(np.load(io.BytesIO(latest.content)), cloud(50, seed=100 + winner))
