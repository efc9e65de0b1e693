"""A database restart under load: only 503 ``database_unavailable`` with ``Retry-After`` while it
is down, and the service recovers by itself (no restart) once it is back."""

from __future__ import annotations

import time

import httpx
import pytest

from tpvp_service.storage import Store
from tpvp.data.readers import encode_cloud

from reliability_testlib import Load, private_cluster
from service_testlib import cloud, start_server, stop_server

pytestmark = pytest.mark.slow

NPY = {"Content-Type": "application/x-npy"}


def test_a_database_restart_under_load_answers_503_and_recovers(tmp_path):
    with private_cluster() as cluster:
        store = Store(cluster.url)
        store.migrate()
        _, key = store.create_key("outage")
        store.close()
        auth = {"Authorization": f"Bearer {key}"}
        proc, base = start_server({"TPVP_DATA_DIR": str(tmp_path), "TPVP_DATABASE_URL": cluster.url})
        try:
            for i in range(4):
                r = httpx.put(f"{base}/v1/plants/p{i}/prior", content=encode_cloud(cloud(300, i), "npy"),
                              headers={**auth, **NPY})
                assert r.status_code == 201, r.text

            def get_then_put(http: httpx.Client, i: int) -> httpx.Response:
                got = http.get(f"{base}/v1/plants/p{i}", headers=auth)
                if got.status_code != 200:
                    return got
                return http.put(f"{base}/v1/plants/p{i}/prior", content=encode_cloud(cloud(300, i), "npy"),
                                headers={**auth, **NPY, "If-Match": got.headers["etag"]})

            with Load(get_then_put, threads=4) as load:
                time.sleep(1.5)
                down = time.monotonic()
                cluster.stop("fast")
                time.sleep(2.0)
                cluster.start()
                up = time.monotonic()
                time.sleep(3.0)
            statuses = [a[1] for a in load.answers]
            during = [a for a in load.answers if down <= a[0] <= up]
            failures = [a for a in load.answers if a[1] not in (200, 201)]
            assert set(statuses) <= {200, 201, 503}, sorted(set(statuses))
            assert all(a[1:] == (503, "database_unavailable", "5") for a in failures), failures[:5]
            assert any(a[1] == 503 for a in during), "the outage was not observed"
            after = [a for a in load.answers if a[0] > up + 2.0]
            assert after and all(a[1] in (200, 201) for a in after), after[:5]
            assert proc.poll() is None  # the same server process throughout
        finally:
            stop_server(proc)
