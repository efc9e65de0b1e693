"""`config.profile` in register/plan picks the planner profile the overrides merge onto."""

import pytest

from tpvp.cycle import PlannerConfig, get_profile
from tpvp.handlers import request_config as planner_config


def test_profile_picks_the_base_and_overrides_still_apply():
    # no profile: PlannerConfig(), the preset "fine"; "paper" stays selectable
    assert planner_config(None) == get_profile("fine") == PlannerConfig() != get_profile("paper")
    assert planner_config({"profile": "paper"}) == get_profile("paper")
    assert planner_config({"setcover": {"time_limit_s": 3}}).visibility == get_profile("fine").visibility
    fine = planner_config({"profile": "fine"})
    assert fine == get_profile("fine") and fine != get_profile("paper")
    tuned = planner_config({"profile": "fine", "setcover": {"time_limit_s": 3}})
    assert tuned.setcover.time_limit_s == 3
    assert tuned.visibility == get_profile("fine").visibility


def test_unknown_profile_is_a_clear_error():
    with pytest.raises(ValueError, match="paper"):
        planner_config({"profile": "turbo"})
    with pytest.raises(ValueError, match="profile name"):
        planner_config({"profile": 3})
