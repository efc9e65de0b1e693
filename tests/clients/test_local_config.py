"""The in-process backend reads `config` overrides exactly as the service does."""

import numpy as np
import pytest

from tpvp_client.errors import UnprocessableError
from tpvp_client.local import LocalBackend
from tpvp.cycle import get_profile
from tpvp.handlers import request_config


@pytest.mark.parametrize("overrides", [None, {"profile": "fine"}, {"setcover": {"time_limit_s": 3}},
                                       {"profile": "fine", "path": {"metric": "euclidean"}}])
def test_same_config_as_the_service(overrides):
    assert LocalBackend()._backend().config(overrides) == request_config(overrides)


def test_profile_overrides_a_configured_base_and_errors_stay_422():
    backend = LocalBackend(planner_config=get_profile("fine"))
    assert backend._backend().config({"profile": "paper"}) == get_profile("paper")
    observation = np.random.default_rng(2).uniform(-0.02, 0.02, (400, 3))
    with pytest.raises(UnprocessableError, match="config.nope is not a known setting"):
        backend.register("p", observation, config={"nope": 1})
    with pytest.raises(UnprocessableError, match="config: "):
        backend.register("p", observation, config={"setcover": {"time_limit_s": -1}})


def test_camera_reaches_the_library_and_bad_cameras_stay_422():
    import numpy as np

    from tpvp_client import _ops
    from tpvp_client.client import Client
    from tpvp.sim.camera import Camera
    from tpvp.viewspace import hemisphere

    assert _ops.camera_body(Camera.preset("realsense_d405")) == Camera.preset("realsense_d405").to_dict()
    assert _ops.camera_body("paper") == "paper"
    plant = np.random.default_rng(1).uniform(-0.02, 0.02, (400, 3))
    with Client.in_process() as client:
        near = hemisphere(radius=0.12)
        ok = client.nbv("seedling", plant, near, visited=["17"], method="information_gain", camera="realsense_d405")
        assert ok.view.id in near.ids and ok.gain > 0
        with pytest.raises(UnprocessableError, match="camera cannot see the plant"):
            client.nbv("seedling", plant, hemisphere(radius=2.0), visited=["17"], method="information_gain",
                       camera="realsense_d405")
        with pytest.raises(UnprocessableError, match=r"camera\.fx"):
            client.nbv("seedling", plant, near, visited=["17"], method="information_gain",
                       camera={**Camera().to_dict(), "fx": -1.0})
