"""The SDK's row-plan requests: what ``plan_row`` sends, and bad arguments refused before sending."""

from __future__ import annotations

import numpy as np
import pytest

import tpvp_client as tc
from clients.sdk import _ops

OBS = np.random.default_rng(0).random((20, 3)) * 0.1
ROW = tc.ViewSpaceSpec.row(width=0.8, height=(0.0, 0.5), margin=0.12, n=300, clearance=0.05)


def test_a_row_view_space_goes_as_row_view_space_and_a_preset_as_view_space():
    body = _ops.plan_row(["a", ("b", (0.24, 0.0, 0.0)), {"id": "c", "position": [0.48, 0, 0]}], OBS, ROW,
                         visited=["v1"], monotone=True).spec.json
    assert body["plants"] == [{"id": "a"}, {"id": "b", "position": [0.24, 0.0, 0.0]},
                              {"id": "c", "position": [0.48, 0.0, 0.0]}]
    assert body["row_view_space"] == {"width": 0.8, "height": [0.0, 0.5], "margin": 0.12, "n": 300,
                                      "clearance": 0.05}
    assert "view_space" not in body and body["visited"] == ["v1"] and body["monotone"] is True
    preset = _ops.plan_row(["a"], OBS, tc.ViewSpaceSpec.preset("hemisphere")).spec.json
    assert preset["view_space"] == {"preset": "hemisphere", "center": [0.0, 0.0, 0.0]}
    assert "row_view_space" not in preset


@pytest.mark.parametrize("plants, message", [
    ([], "plants must hold at least one plant"),
    (["bad id"], "plant_id must be 1-64 characters"),
    ([("a", (0.0, 0.0))], "position of plant 'a' must be 3 finite numbers"),
    ([("a", (0.0, np.nan, 0.0))], "position of plant 'a' must be 3 finite numbers"),
    ([3], "each plant must be an id, an \\(id, position\\) pair or a mapping"),
])
def test_bad_plants_are_refused_before_sending(plants, message):
    with pytest.raises(ValueError, match=message):
        _ops.plan_row(plants, OBS, ROW)


def test_a_row_view_space_is_refused_for_one_plant():
    with pytest.raises(ValueError, match=r"ViewSpaceSpec.row\(...\) is the view space of plan_row"):
        _ops.plan("a", ROW, observation=OBS)
    with pytest.raises(ValueError, match=r"ViewSpaceSpec.row\(...\) is the view space of plan_row"):
        _ops.nbv("a", OBS, ROW)
