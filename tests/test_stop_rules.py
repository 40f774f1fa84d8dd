"""benchmarks/stop_rules.py replays stop rules on recorded beliefs: an episode stops at the first reading
where its rule holds, is judged by the checkpoint's discriminator there, and fails when nothing stops it."""
from __future__ import annotations

import pytest

from conftest import import_benchmark


@pytest.fixture(scope="module")
def stop_rules():
    return import_benchmark("stop_rules")


# belief rows: step, prediction, confidence, the gate's prediction, the gate's confidence
SURE_AND_WRONG_THEN_RIGHT = dict(object_id=2, steps=50, beliefs=[
    [10, 5, 0.99, 5, 0.60],   # sure and wrong, and the gate names the same wrong object
    [20, 5, 0.99, 2, 0.70],   # sure and wrong, the gate disagrees
    [30, 2, 0.995, 2, 0.99],  # sure, right, the gate sure too
])
NEVER_SURE = dict(object_id=1, steps=40, beliefs=[[5, 1, 0.5, 1, 0.9]])


def test_each_rule_stops_at_its_first_reading_and_is_judged_there(stop_rules):
    rules = stop_rules.rules(0.98, 0, vetoes=(0.0, 0.65))
    replay = lambda name, episodes: stop_rules.replay(episodes, rules[name])  # noqa: E731
    assert replay("paper's", [SURE_AND_WRONG_THEN_RIGHT]) == dict(success_rate=0.0, actions_mean=10.0, not_stopped=0.0)
    # agreement alone lets the shared mistake through; a confidence the wrong gate lacks vetoes it
    assert replay("veto 0", [SURE_AND_WRONG_THEN_RIGHT])["actions_mean"] == 10.0
    assert replay("veto 0.65", [SURE_AND_WRONG_THEN_RIGHT]) == dict(success_rate=1.0, actions_mean=30.0,
                                                                    not_stopped=0.0)
    assert replay("gate alone", [SURE_AND_WRONG_THEN_RIGHT])["actions_mean"] == 30.0
    means = stop_rules.rules(0.98, 0, vetoes=(), means=(0.8,))
    # the ensemble's mean (0.99 + 0.60) / 2 does not pass 0.8, nor does a disagreement; (0.995 + 0.99) / 2 does
    assert stop_rules.replay([SURE_AND_WRONG_THEN_RIGHT], means["mean 0.8"])["actions_mean"] == 30.0
    assert stop_rules.replay([SURE_AND_WRONG_THEN_RIGHT], means["alone 0.8"])["actions_mean"] == 10.0


def test_an_episode_no_rule_stops_is_a_failure_at_its_last_step(stop_rules):
    rules = stop_rules.rules(0.98, 0, vetoes=(0.0,))
    result = stop_rules.replay([NEVER_SURE, SURE_AND_WRONG_THEN_RIGHT], rules["veto 0"])
    assert result == dict(success_rate=0.0, actions_mean=25.0, not_stopped=0.5)
    # the gate reads its own columns: a second gate's rows are further right
    second = stop_rules.rules(0.98, 1, vetoes=(0.0,))
    row = [7, 3, 0.99, 0, 0.1, 3, 0.99]
    assert second["veto 0"](row) and not rules["veto 0"](row)
