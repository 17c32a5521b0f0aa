"""The length landscape: requests per length, the learner's return per row, the summary."""
from types import SimpleNamespace

import numpy as np
import pytest

from peghole_learner.length_landscape import FRACTIONS, landscape_rows, length_requests, summarise
from peghole_learner.power import reward_to_go
from peghole_learner.self_learning import RolloutOutcome


def _skill(length=60, skill_type="hole_search", skill_id="hole_search_d030"):
    return SimpleNamespace(skill_id=skill_id, skill_type=skill_type, length=length, target=np.array([0.06, 0.08, 0.0]),
                           dmp=SimpleNamespace(weights_=np.zeros((3, 4))))


def _outcome(rewards, reached=True, steps=None, lag=None):
    n = len(rewards)
    info = {"steps": steps if steps is not None else n}
    if lag is not None:
        info["max_setpoint_lag"] = lag
    return RolloutOutcome(rewards=np.asarray(rewards, dtype=float), activations=np.ones((n, 4)),
                          states=np.zeros((n, 3)), reached_target=reached, info=info)


def test_length_requests_cover_every_fraction_and_start_with_the_skills_own_policy():
    skill = _skill(60)
    requests = length_requests(skill, [11, 12], stop_tolerance=2e-3, hold_until=True)
    lengths = sorted({T for _, T, _ in requests}, reverse=True)
    assert lengths == [60, 40, 30, 20, 12]
    assert {f for f, _, _ in requests} == set(FRACTIONS)
    for f, T, r in requests:
        assert r.length == T and r.exploration is None and r.stop_at_target
        assert r.stop_tolerance == 2e-3 and r.hold_until == 60
        np.testing.assert_array_equal(r.target, skill.target)
    assert sorted(r.seed for _, T, r in requests if T == 30) == [11, 12]


def test_length_requests_merge_lengths_that_round_alike_and_respect_the_minimum():
    requests = length_requests(_skill(12), [1], fractions=(1.0, 0.2, 0.1), min_length=5)
    assert [(f, T) for f, T, _ in requests] == [(1.0, 12), (0.2, 5)]  # 0.2 and 0.1 both give the minimum


@pytest.mark.parametrize("fractions", [(), (0.0,), (1.5,), (-0.2, 1.0)])
def test_length_requests_refuse_bad_fractions(fractions):
    with pytest.raises(ValueError, match="fractions"):
        length_requests(_skill(), [1], fractions=fractions)


def test_length_requests_refuse_no_starts():
    with pytest.raises(ValueError, match="seeds"):
        length_requests(_skill(), [])


def test_rows_score_each_rollout_as_the_learner_does_and_summarise_the_gain():
    skill = _skill(4)
    requests = length_requests(skill, [1, 2], fractions=(1.0, 0.5), min_length=2)
    slow = [0.2, 0.3, 0.4, 0.5]
    fast = [0.2, 0.9]
    outcomes = [_outcome(slow, lag=0.01), _outcome(slow, lag=0.02), _outcome(fast, lag=0.03), _outcome(fast, False)]
    rows = landscape_rows(skill, requests, outcomes, "hold")
    by_t = {r["T"]: r for r in rows}
    assert set(by_t) == {4, 2}
    expected_slow = float(reward_to_go(slow, "hold", 4)[0])
    expected_fast = float(reward_to_go(fast, "hold", 4)[0])  # held to T_0 = 4 with its last reward
    assert by_t[4]["return_mean"] == pytest.approx(expected_slow, abs=1e-4)
    assert by_t[2]["return_mean"] == pytest.approx(expected_fast, abs=1e-4)
    assert by_t[2]["reached"] == 1 and by_t[4]["reached"] == 2
    assert by_t[4]["max_setpoint_lag_rad"] == 0.02 and by_t[2]["max_setpoint_lag_rad"] == 0.03
    assert by_t[2]["last_reward_mean"] == pytest.approx(0.9)
    summary = summarise(rows)["hole_search"]
    assert summary["return_at_T0"] == pytest.approx(expected_slow, abs=1e-4)
    assert summary["best_fraction"] == 0.5
    assert summary["best_gain"] == pytest.approx(expected_fast - expected_slow, abs=2e-4)


def test_summary_gain_is_zero_when_shortening_never_pays():
    skill = _skill(4)
    requests = length_requests(skill, [1], fractions=(1.0, 0.5), min_length=2)
    rows = landscape_rows(skill, requests, [_outcome([0.5, 0.6, 0.7, 0.8]), _outcome([0.5, 0.1])], "hold")
    summary = summarise(rows)["hole_search"]
    assert summary["best_fraction"] == 1.0 and summary["best_gain"] == 0.0


def test_rows_refuse_a_mismatched_outcome_list():
    skill = _skill(4)
    requests = length_requests(skill, [1], fractions=(1.0,))
    with pytest.raises(ValueError, match="outcomes"):
        landscape_rows(skill, requests, [], "hold")
