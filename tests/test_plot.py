"""SVG pictures of plans and the routes drawn in them."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from tpvp.metrics import segment_cost
from tpvp.plot import plan_svg, route_polyline


def test_plan_svg_is_well_formed_and_marks_every_view():
    rng = np.random.default_rng(0)
    views = rng.normal(size=(10, 3))
    svg = plan_svg(rng.normal(size=(50, 3)) * 0.1, views, visited=[0], planned=[3, 5], title="a & b")
    root = ET.fromstring(svg)
    circles = root.findall(".//{http://www.w3.org/2000/svg}circle")
    assert len(circles) == 50 + 10 + 0  # points + one marker per view
    labels = [t.text for t in root.iter("{http://www.w3.org/2000/svg}text")]
    assert labels == ["a & b", "1", "2"]


def test_route_polyline_length_matches_the_sphere_metric():
    a, b = np.array([0.4, 0.0, 0.0]), np.array([-0.3, 0.2, 0.1])
    line = route_polyline(np.array([a, b]), radius=0.17, samples=400)
    length = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
    assert length == pytest.approx(segment_cost(a, b, radius=0.17), rel=1e-4)
    assert np.linalg.norm(line, axis=1).min() >= 0.17 - 1e-9
    straight = route_polyline(np.array([a, b]), metric="euclidean")
    assert len(straight) == 2
