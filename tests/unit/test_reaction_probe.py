"""Algorithm 1's decision from a classification message (the learner node's process auto)."""
from __future__ import annotations

import math

import pytest

from peghole_learner.reaction_probe import decision_from_classification, probe_start, within_searched_direction

IDS = ["hole_search_d030", "hole_search_d120", "peg_insertion_d030", "hole_search_x"]
CANDIDATES = {"hole_search_d030", "hole_search_d120"}


def test_familiar_improves_the_best_candidate_and_ignores_other_skills():
    # The insertion and the partnerless search score higher, but cannot be chosen.
    d = decision_from_classification(IDS, [-50.0, -40.0, -10.0, -5.0], -60.0, True, CANDIDATES)
    assert (d["process"], d["skill_id"]) == ("improve", "hole_search_d120")
    assert d["log_likelihood"] == -40.0 and d["tm_log_likelihood"] == -60.0
    assert set(d["log_likelihoods"]) == CANDIDATES


def test_unfamiliar_generalises_from_the_most_likely_skill():
    d = decision_from_classification(IDS, [-30.0, -40.0, -10.0, -5.0], -20.0, False, CANDIDATES)
    assert (d["process"], d["skill_id"], d["familiar"]) == ("generalise", "hole_search_d030", False)


DIRECTIONS = {"hole_search_d030": 30.0, "hole_search_d120": 120.0, "hole_search_d030_g1": 30.0}


def test_the_skill_is_chosen_among_those_of_the_searched_direction():
    # The search ran d030; d120 explains the reaction best: the reaction is unfamiliar to d030's
    # direction, and Algorithm 1 generalises from the best skill of that direction.
    d = decision_from_classification(IDS, [-50.0, -40.0, -10.0, -5.0], -60.0, True, CANDIDATES,
                                     searched_skill="hole_search_d030", directions=DIRECTIONS)
    assert (d["process"], d["skill_id"], d["familiar"]) == ("generalise", "hole_search_d030", False)
    assert d["most_likely_skill"] == "hole_search_d120" and d["log_likelihood"] == -50.0
    # The searched direction's skill is the most likely: the classifier's decision stands.
    d = decision_from_classification(IDS, [-30.0, -40.0, -10.0, -5.0], -60.0, True, CANDIDATES,
                                     searched_skill="hole_search_d030", directions=DIRECTIONS)
    assert (d["process"], d["skill_id"]) == ("improve", "hole_search_d030")
    # No searched skill, or one without a direction: the most likely candidate, as before.
    # A searched direction that no scored candidate has: the same.
    d = decision_from_classification(IDS, [-50.0, -40.0, -10.0, -5.0], -60.0, True, CANDIDATES,
                                     searched_skill="hole_search_d210", directions={**DIRECTIONS,
                                                                                    "hole_search_d210": 210.0})
    assert (d["process"], d["skill_id"]) == ("improve", "hole_search_d120")
    for searched in ("", "hole_search_x"):
        d = decision_from_classification(IDS, [-50.0, -40.0, -10.0, -5.0], -60.0, True, CANDIDATES,
                                         searched_skill=searched, directions=DIRECTIONS)
        assert (d["process"], d["skill_id"]) == ("improve", "hole_search_d120")


def test_within_searched_direction_takes_the_best_of_that_direction_and_names_bad_input():
    logliks = {"hole_search_d030": -9.0, "hole_search_d030_g1": -7.0, "hole_search_d120": -8.0}
    assert within_searched_direction(logliks, DIRECTIONS, "hole_search_d030", True) == ("hole_search_d030_g1", True)
    logliks["hole_search_d120"] = -1.0
    assert within_searched_direction(logliks, DIRECTIONS, "hole_search_d030", True) == ("hole_search_d030_g1", False)
    with pytest.raises(ValueError, match="has no direction"):
        within_searched_direction(logliks, DIRECTIONS, "hole_search_x", True)
    with pytest.raises(ValueError, match="no scored skill"):
        within_searched_direction({"hole_search_d120": -1.0}, DIRECTIONS, "hole_search_d030", True)


def test_ties_go_to_the_smallest_id_and_non_finite_scores_do_not_count():
    d = decision_from_classification(IDS, [-30.0, -30.0, 0.0, 0.0], -50.0, True, CANDIDATES)
    assert d["skill_id"] == "hole_search_d030"
    d = decision_from_classification(IDS, [math.nan, -30.0, 0.0, 0.0], -50.0, True, CANDIDATES)
    assert d["skill_id"] == "hole_search_d120"


@pytest.mark.parametrize("ids, values, tm, match", [
    (IDS, [-1.0, -2.0], -3.0, "shape"),
    (["peg_insertion_d030"], [-1.0], -3.0, "none of the candidate"),
    (IDS, [-1.0, -2.0, -3.0, -4.0], math.inf, "TM log-likelihood"),
])
def test_bad_messages_are_refused_with_a_reason(ids, values, tm, match):
    with pytest.raises(ValueError, match=match):
        decision_from_classification(ids, values, tm, True, CANDIDATES)


def test_the_probe_start_is_seeded_and_in_the_vision_error_band():
    assert probe_start(4, 30.0) == probe_start(4, 30.0)
    assert probe_start(4, 30.0)[0] != probe_start(5, 30.0)[0]
    for seed in range(20):
        _, azimuth, radius = probe_start(seed, 120.0)
        assert abs(azimuth - 120.0) <= 8.0 and 5.0 <= radius <= 10.0
        _, azimuth, radius = probe_start(seed, None)
        assert 0.0 <= azimuth < 360.0 and 5.0 <= radius <= 10.0


def test_a_probe_stopped_before_its_search_is_run_again_up_to_the_attempts():
    from peghole_learner.reaction_probe import ProbeStopped, run_probe

    reasons = iter(["stale_joint_states: 101 ms", "no_classification: none within 3 s"])
    calls, retries = [], []

    def flaky():
        calls.append(1)
        if len(calls) <= 2:
            raise ProbeStopped("stopped", next(reasons))
        return {"skill_id": "hole_search_d030"}

    decision = run_probe(flaky, 3, lambda k, r: retries.append((k, r)))
    assert len(calls) == 3 and decision["probe_attempts"] == 3
    assert decision["probe_stopped"] == ["stale_joint_states: 101 ms", "no_classification: none within 3 s"]
    assert [k for k, _ in retries] == [1, 2]
    # Out of attempts: the last stop propagates, with its reason.
    calls.clear()
    reasons = iter(["a", "b"])
    with pytest.raises(ProbeStopped) as info:
        run_probe(flaky, 2)
    assert info.value.reason == "b" and len(calls) == 2
    # Anything else (a bug, a missing classifier) is not retried.
    def broken():
        calls.append(1)
        raise RuntimeError("no classification arrived")
    calls.clear()
    with pytest.raises(RuntimeError, match="no classification arrived"):
        run_probe(broken, 5)
    assert len(calls) == 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="attempts"):
            run_probe(flaky, bad)
