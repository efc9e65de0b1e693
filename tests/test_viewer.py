"""The 3D plan pages: their HTML, the layer split, the frusta, and (slow) the page in chromium."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tpvp import viewspace
from tpvp.sim.camera import Camera
from tpvp.viewer import PLOTLY_JS_NAME, _frustum_lines, plan_page, split_approximation, viewer_page, write_plotly_js

from browser_testlib import chromium_or_skip, distinct_colours, open_page

SPACE = viewspace.hemisphere()


def _page(**kw) -> str:
    rng = np.random.default_rng(0)
    args = dict(title="t", clouds={"observation": rng.normal(size=(50, 3)) * 0.05}, candidates=list(SPACE),
                visited=["17", "8"], planned=["3", "5", "9"])
    return viewer_page(**{**args, **kw})


def test_inline_page_carries_plotly_and_loads_nothing_else():
    from plotly.offline import get_plotlyjs

    html = _page(title="a <b> & c")
    assert get_plotlyjs()[:500] in html
    assert re.search(r"<script[^>]*\bsrc=", html) is None
    assert re.search(r"<link[^>]*\bhref=", html) is None
    assert "<title>a &lt;b&gt; &amp; c</title>" in html


def test_directory_page_points_at_the_bundle_beside_it(tmp_path):
    html = _page(plotly_js="directory")
    assert re.findall(r"<script[^>]*\bsrc=\"([^\"]+)\"", html) == [PLOTLY_JS_NAME]
    from plotly.offline import get_plotlyjs

    assert write_plotly_js(tmp_path).read_text() == get_plotlyjs()


def test_url_page_loads_plotly_from_that_path_only():
    html = _page(plotly_js="/static/plotly-1.2.3.min.js")
    assert re.findall(r"<script[^>]*\bsrc=\"([^\"]+)\"", html) == ["/static/plotly-1.2.3.min.js"]
    from plotly.offline import get_plotlyjs

    assert get_plotlyjs()[:500] not in html
    assert len(html) < len(_page()) - 3_000_000


@pytest.mark.parametrize("value", ["cdn", "//cdn.example.org/plotly.js", "static/plotly.js", ""])
def test_plotly_js_other_than_a_same_origin_path_is_refused(value):
    with pytest.raises(ValueError, match="plotly_js must be 'inline', 'directory' or a URL path"):
        _page(plotly_js=value)


def test_missing_layers_and_downsampling_are_stated():
    cloud = np.random.default_rng(1).normal(size=(500, 3))
    html = _page(clouds={"prior": cloud}, missing={"warped": "registration pruned by retention"}, max_points=100)
    missing = re.search(r'<ul id="tpvp-missing"[^>]*>(.*?)</ul>', html).group(1)
    assert missing == "<li>warped prior P~: registration pruned by retention</li>"
    assert "prior P (previous cycle): 500 points, 100 drawn (random sample)" in html
    assert "tpvp-missing" not in _page()
    assert "growth points I: 0 points (nothing to draw)" in _page(clouds={"growth": np.zeros((0, 3))})


@pytest.mark.parametrize("kw, match", [
    (dict(clouds={"colour": np.zeros((3, 3))}), "clouds: unknown layers"),
    (dict(clouds={"prior": np.zeros((3, 2))}), r"clouds\['prior'\] must have shape"),
    (dict(visited=["17", "nope"]), r"visited: ids \['nope'\]"),
    (dict(planned=["x"]), r"planned: ids \['x'\]"),
    (dict(path_metric="manhattan"), "path_metric"),
    (dict(max_points=0), "max_points"),
])
def test_bad_input_names_the_argument(kw, match):
    with pytest.raises(ValueError, match=match):
        _page(**kw)


def test_split_approximation_recovers_the_stacked_parts():
    rng = np.random.default_rng(2)
    warped, obs, growth = rng.random((40, 3)), rng.random((15, 3)), rng.random((6, 3))
    parts = split_approximation(np.vstack([warped, obs, growth]), obs, 40)
    assert np.array_equal(parts[0], warped) and np.array_equal(parts[1], growth)
    w, g = split_approximation(warped, obs, 40)  # no inflation: P~ alone
    assert np.array_equal(w, warped) and g.shape == (0, 3)
    assert split_approximation(np.vstack([warped, obs[::-1], growth]), obs, 40) is None
    assert split_approximation(np.vstack([warped, obs]), obs, 41) is None
    with pytest.raises(ValueError, match="warped_points"):
        split_approximation(warped, obs, -1)


def test_frustum_corners_lie_on_the_image_rectangle_at_depth():
    view, camera, depth = SPACE.get("8"), Camera(), 0.05
    lines = _frustum_lines([view], depth, camera)
    pts = lines[~np.isnan(lines).any(axis=1)]
    local = (pts - view.position) @ view.rotation  # into the optical frame
    corners = np.unique(np.round(local[np.abs(local[:, 2]) > 1e-12], 12), axis=0)
    assert len(corners) == 4
    assert np.allclose(corners[:, 2], depth, atol=1e-12)
    half_w, half_h = 0.5 * camera.width / camera.fx * depth, 0.5 * camera.height / camera.fy * depth
    assert np.allclose(np.sort(np.abs(corners[:, 0])), half_w) and np.allclose(np.abs(corners[:, 1]), half_h)
    apex = local[np.abs(local[:, 2]) <= 1e-12]
    assert np.allclose(apex, 0.0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# In the browser


@pytest.fixture(scope="module")
def browser():
    b = chromium_or_skip()
    yield b
    b.close()


@pytest.fixture(scope="module")
def real_plan():
    """A plan of the bundled tomato (the library, no service): initial view 8 + prior-guided NBV."""
    from tpvp import nbv
    from tpvp.data.series import paper_pairs
    from tpvp.cycle import plan_cycle
    from tpvp.sim.scanner import GroundTruth, Scanner

    pair = paper_pairs(quick=True)[-1]
    scanner = Scanner(GroundTruth.from_points(pair.current), table=True)
    first = scanner.capture(SPACE.get("8")).points
    second = nbv.prior_guided(pair.prior, first, SPACE, ["8"]).view_id
    obs = np.vstack([first, scanner.capture(SPACE.get(second)).points])
    visited = ["8", second]
    return pair, obs, visited, plan_cycle(pair.prior, obs, SPACE, visited=visited)


@pytest.mark.slow
def test_plan_page_in_chromium(browser, real_plan, tmp_path):
    pair, obs, visited, plan = real_plan
    path = tmp_path / "plan.html"
    path.write_text(plan_page(plan, SPACE, title="plan", prior=pair.prior, observation=obs, visited=visited))
    with open_page(browser, path.as_uri()) as page:
        assert page.requests == [path.as_uri()]  # plotly.js is inline: nothing else is fetched
        before = page.screenshot()
        assert distinct_colours(before) > 50
        traces = page.traces()
        assert len(traces["candidate views"]["text"]) == len(SPACE)
        assert traces["planned views (path order): labels"]["text"] == [str(k) for k in range(1, len(plan.views) + 1)]
        assert traces["initial + next-best views: labels"]["text"] == ["init", "NBV"]
        assert traces["approximation P~+"]["visible"] == "legendonly"
        # a click on a legend entry hides that layer
        page.toggle_legend("planned views (path order)")
        after = page.screenshot()
        assert page.traces()["planned views (path order)"]["visible"] == "legendonly"
        assert (np.abs(after.astype(int) - before.astype(int)).sum(axis=2) > 30).sum() > 500


@pytest.mark.slow
def test_directory_pages_load_only_their_bundle(browser, real_plan, tmp_path):
    pair, obs, visited, plan = real_plan
    write_plotly_js(tmp_path)
    path = tmp_path / "cycle.html"
    path.write_text(plan_page(plan, SPACE, title="plan", prior=None, observation=obs, visited=visited,
                              plotly_js="directory"))
    with open_page(browser, path.as_uri()) as page:
        assert page.requests == [path.as_uri(), (tmp_path / PLOTLY_JS_NAME).as_uri()]
        assert distinct_colours(page.screenshot()) > 50
        assert "prior P (previous cycle): no prior (first cycle)" in page.page.inner_text("#tpvp-missing")


def test_stored_plan_without_its_scene_draws_the_planned_views_and_says_so():
    from tpvp.viewer import stored_plan_page

    views = [{"id": v.id, "position": v.position.tolist(), "orientation": v.orientation.tolist()}
             for v in (SPACE.get("3"), SPACE.get("5"))]
    plan = {"views": views, "predicted_coverage": 0.987, "solver_status": "optimal",
            "stage_seconds": {"setcover": 0.25}, "path": None}
    html = stored_plan_page(plan, None, title="old plan", clouds={})
    assert "candidate and visited views were not stored with this plan" in html
    assert '<td>planned views</td><td class="v">2</td>' in html
    assert '<td>predicted coverage</td><td class="v">98.70 %</td>' in html
    assert '"text":["1","2"]' in html.replace(" ", "")
