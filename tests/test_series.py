"""Plant series, normalisation and the bundled sample."""

import numpy as np
import pytest

from tpvp.data.readers import write_cloud
from tpvp.data.series import (bundled_series, load_series, normalise_pair, paper_pairs)


def test_bundled_sample_loads():
    series = {s.name: s for s in bundled_series()}
    assert set(series) == {"tomato", "maize"}
    assert [f.name for f in series["tomato"].frames] == ["03-05", "03-06", "03-08", "03-10"]
    assert all(len(f.load()) > 1000 for s in series.values() for f in s.frames)


def test_normalisation_puts_current_at_origin_with_radius_012():
    rng = np.random.default_rng(1)
    current = rng.normal(size=(500, 3)) * 40 + [100, -700, 20]
    prior = current[:300] * 0.9
    p, c, sim = normalise_pair(prior, current)
    np.testing.assert_allclose(c.mean(axis=0), 0, atol=1e-12)
    assert np.linalg.norm(c, axis=1).max() == pytest.approx(0.12)
    np.testing.assert_allclose(sim.apply(prior), p)
    np.testing.assert_allclose(sim.invert(p), prior)


def test_series_directory_orders_by_name_and_skips_side_files(tmp_path):
    for name in ["b.ply", "a.xyz", "c.npy"]:
        write_cloud(tmp_path / name, np.random.default_rng(0).normal(size=(10, 3)))
    (tmp_path / "LICENSE.txt").write_text("licence")
    (tmp_path / "x.graph.txt").write_text("v 0 0 0 1")
    series = load_series(tmp_path)
    assert [f.name for f in series.frames] == ["a", "b", "c"]
    assert len(series.pairs()) == 2
    with pytest.raises(ValueError, match="no point-cloud files"):
        load_series(tmp_path / "x.graph.txt" if False else _empty(tmp_path))
    with pytest.raises(ValueError, match="does not exist"):
        load_series(tmp_path / "nope")


def _empty(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    return d


def test_paper_pairs_are_the_papers_protocol(shared_plants):
    pairs = paper_pairs(shared_plants)
    assert [p.label.split("/")[0] for p in pairs] == ["tomato"] * 3 + ["maize"] * 3
    assert pairs[0].label == "tomato/03-05->03-06"
    for pair in pairs:
        assert np.linalg.norm(pair.current, axis=1).max() == pytest.approx(0.12)
    quick = paper_pairs(quick=True)
    assert len(quick) == 4
