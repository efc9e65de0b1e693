"""The in-process backend reads `config` overrides exactly as the service does."""

import pytest

from clients.sdk.errors import UnprocessableError
from clients.sdk.local import LocalBackend
from service.tasks import planner_config
from tpvp.planner import get_profile


@pytest.mark.parametrize("overrides", [None, {"profile": "fine"}, {"setcover": {"time_limit_s": 3}},
                                       {"profile": "fine", "path": {"metric": "euclidean"}}])
def test_same_config_as_the_service(overrides):
    assert LocalBackend()._planner_config(overrides) == planner_config(overrides)


def test_profile_overrides_a_configured_base_and_errors_stay_422():
    backend = LocalBackend(planner_config=get_profile("fine"))
    assert backend._planner_config({"profile": "paper"}) == get_profile("paper")
    with pytest.raises(UnprocessableError, match="config.nope is not a known setting"):
        backend._planner_config({"nope": 1})
    with pytest.raises(UnprocessableError, match="config: "):
        backend._planner_config({"setcover": {"time_limit_s": -1}})
