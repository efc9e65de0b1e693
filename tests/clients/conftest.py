"""Fixtures: one real TPVP service process on a free loopback port for the clients' tests."""

from __future__ import annotations

import numpy as np
import pytest

from tpvp_scanner.server import ServiceProcess


@pytest.fixture(scope="session")
def service(tmp_path_factory):
    """``tpvp serve`` with SQLite in a temporary directory and a key of tenant ``t1``."""
    data = tmp_path_factory.mktemp("tpvp-service")
    proc = ServiceProcess(data, tenant="t1", env={"TPVP_COMPUTE_WORKERS": "1", "TPVP_QUEUE_SIZE": "8"})
    proc.start()
    yield proc
    code = proc.stop()
    assert code is not None


@pytest.fixture()
def client(service):
    import tpvp_client as tc

    with tc.Client(service.base_url, api_key=service.api_key, timeout=300) as c:
        yield c


@pytest.fixture()
def plant_id(request):
    """A plant id unique to the test."""
    name = request.node.name.replace("[", "-").replace("]", "").replace("_", "-")
    return f"t-{name}"[:64]


@pytest.fixture(scope="session")
def small_cloud():
    """A seeded blob of 2000 points within 5 cm of the origin (metres)."""
    rng = np.random.default_rng(7)
    return rng.uniform(-0.05, 0.05, size=(2000, 3))


@pytest.fixture(scope="session")
def tomato_case():
    """A real cycle's inputs: the bundled tomato's 03-05 scan as prior, and the observation of
    03-06 from two hemisphere views (initial view 17 and view 4), in the series' one frame."""
    from tpvp_scanner.simulate import series_frame
    from tpvp.data.series import bundled_series
    from tpvp.sim.scanner import GroundTruth, Scanner
    from tpvp.viewspace import hemisphere

    series = next(s for s in bundled_series() if s.name == "tomato")
    sim = series_frame(series)
    prior = sim.apply(series.frames[0].load())
    current = sim.apply(series.frames[1].load())
    space = hemisphere(32)
    scanner = Scanner(GroundTruth.from_points(current), table=True)
    observation = np.vstack([scanner.capture(space.get(v)).points for v in ("17", "4")])
    return {"prior": prior, "current": current, "observation": observation, "space": space,
            "visited": ["17", "4"]}


@pytest.fixture(scope="session")
def row_inputs():
    """A row of two real plants (the bundled tomato and maize, 0.24 m apart) as ``tpvp bench rows
    --quick`` builds it, over 200 candidates: plants, view space, initial views, observation."""
    from tpvp.bench.rows import row_case
    from tpvp.data.series import bundled_series, series_pairs

    series = {s.name: s for s in bundled_series()}
    pairs = [series_pairs(series[k], last=1, kind=k)[0] for k in ("tomato", "maize")]
    plants, _, space, _, initial, observation = row_case(pairs, 2, n_views=200)
    return {"plants": plants, "space": space, "initial": initial, "observation": observation}
