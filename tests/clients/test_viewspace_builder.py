"""The SDK's Poisson-disk view-space helpers: the body the service validates, and the in-process
backend building the library's space from it."""

import numpy as np
import pytest

from tpvp_client.local import _candidates, _library
from tpvp_client.models import ViewSpaceSpec
from tpvp_service.models import ViewSpaceCreate
from tpvp import viewspace


def test_box_spec_is_a_valid_body_and_builds_the_librarys_space():
    spec = ViewSpaceSpec.box((0.0, 0.0, 0.25), np.array([0.8, 0.6, 0.5]), n=300, yaw_deg=20, side="left",
                             aim="axis", axis_z=(0.0, 0.2), clearance=0.15, bands=[("low", 0.0, 0.2), ("high", 0.2, 1.0)],
                             seed=4)
    assert repr(spec) == "ViewSpaceSpec.box(n=300, ...)"
    parsed = ViewSpaceCreate.model_validate(spec.body)  # the service accepts the body as sent
    assert parsed.builder.kind == "box" and [b.label for b in parsed.builder.bands] == ["low", "high"]
    candidates = _view_space(spec.body)
    local, forbidden, costs = candidates.space, list(candidates.unreachable), candidates.costs or {}
    library = viewspace.box([0, 0, 0.25], [0.8, 0.6, 0.5], n=300, yaw_deg=20, side="left", aim="axis",
                            axis_z=(0.0, 0.2), clearance=0.15, seed=4,
                            bands=[viewspace.HeightBand("low", 0.0, 0.2), viewspace.HeightBand("high", 0.2, 1.0)])
    assert local.views == library.views and forbidden == [] and costs == {}
    served = viewspace.build("box", **parsed.builder.params())  # what the server builds
    assert served.views == library.views


def test_shell_spec_round_trips_and_the_local_limit_holds():
    spec = ViewSpaceSpec.shell([0, 0, 0], 0.3, 0.5, n=50, min_elevation_deg=0)
    ViewSpaceCreate.model_validate(spec.body)
    assert _view_space(spec.body).space.views == viewspace.shell([0, 0, 0], 0.3, 0.5, n=50, min_elevation_deg=0).views
    from tpvp_client.errors import APIStatusError

    with pytest.raises(APIStatusError, match="exceed the limit of 2000"):
        _view_space(ViewSpaceSpec.shell([0, 0, 0], 0.3, 0.5, n=2001).body)


def _view_space(body):
    """The in-process backend's candidates of a ``view_space`` body (its errors as the service's)."""
    return _library(_candidates, body)
