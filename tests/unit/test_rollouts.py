"""In-process self-learning episodes on the MuJoCo cell (peghole_learner.rollouts).

Builds its own small library (8 taught demonstrations, one self-reproduction per cluster, ~20 s)
so it runs on a fresh clone.
"""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from peghole_learner.rollouts import CellRollout, RolloutContext, RolloutPool, _per_sample, run_rollout
from peghole_learner.self_learning import RolloutRequest


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    from peghole_learner.library import SkillLibrary
    from peghole_learner.skills import learn_initial_skills
    from peghole_learner.skills_cli import teach_demonstrations

    out = tmp_path_factory.mktemp("rollout_lib") / "lib"
    demos = teach_demonstrations("rect", 2, 3, quiet=True)
    learn_initial_skills(demos, out, seed=3, self_reproductions=1)
    lib = SkillLibrary.load(out)
    searches = [s for s in lib.of_type("hole_search") if s.direction_deg is not None]
    assert searches, "the tiny library has no hole-search skill with a direction"
    search = searches[0]
    insertion = lib[search.skill_id.replace("hole_search", "peg_insertion")]
    return str(out), search, insertion


def _request(skill, seed, exploration=None, length=None, stop=True, index=0):
    return RolloutRequest(weights=skill.dmp.weights_.copy(), exploration=exploration,
                          length=int(length or skill.length), target=skill.target.copy(), seed=seed,
                          stop_at_target=stop, stop_tolerance=1e-3, iteration=0, index=index)


def _same(a, b):
    return (a.n_steps == b.n_steps and a.reached_target == b.reached_target
            and np.array_equal(a.rewards, b.rewards) and np.array_equal(a.activations, b.activations)
            and np.array_equal(a.states, b.states))


def test_per_sample_means_rows_of_each_dmp_sample():
    # rows 0, 1, 1 (a held sample), 2, 2, 2 (overrun on the last sample)
    values = np.array([1.0, 2.0, 4.0, 3.0, 5.0, 7.0])
    index = np.array([0, 1, 1, 2, 2, 2])
    assert np.allclose(_per_sample(values, index, 3), [1.0, 3.0, 5.0])
    # a sample with no row takes the previous sample's value; rows beyond n fold into the last
    assert np.allclose(_per_sample(np.array([1.0, 2.0, 9.0]), np.array([0, 2, 5]), 3), [1.0, 1.0, 5.5])


def test_context_pickles_small(library):
    path, search, _ = library
    fn = CellRollout(RolloutContext(path, search.skill_id))
    assert len(pickle.dumps(fn)) < 1000
    assert pickle.loads(pickle.dumps(fn)) == fn


def test_rollout_is_deterministic_and_valid(library):
    path, search, insertion = library
    ctx = RolloutContext(path, insertion.skill_id)
    rng = np.random.default_rng(0)
    eps = rng.standard_normal(insertion.dmp.weights_.shape) * 0.02 * np.abs(insertion.dmp.weights_).mean()
    a = run_rollout(ctx, _request(insertion, 11, eps))
    b = run_rollout(ctx, _request(insertion, 11, eps))
    assert _same(a, b)
    req = _request(insertion, 11, eps)
    out = a.validated(req, insertion.dmp.n_weights)
    assert 2 <= out.n_steps <= req.length
    assert np.all(out.rewards > 0.0) and np.all(out.rewards <= 1.0)
    assert np.allclose(out.activations.sum(axis=1), 1.0)
    assert out.reactions.shape == (out.n_steps, 6)
    assert {"steps", "success", "status", "search_steps"} <= set(out.info)
    if out.reached_target:  # stopped at the bottom: fewer samples than T (or T when reached after it)
        assert out.info["depth_mm"] >= 19.0


def test_serial_equals_two_worker_pool(library):
    path, search, insertion = library
    rng = np.random.default_rng(1)
    jobs = []
    for i, skill in enumerate((search, insertion, search, insertion)):
        eps = None if i < 2 else rng.standard_normal(skill.dmp.weights_.shape) * 0.02 * np.abs(skill.dmp.weights_).mean()
        jobs.append((CellRollout(RolloutContext(path, skill.skill_id)), _request(skill, 20 + i, eps, index=i)))

    def call(job):
        return job[0](job[1])

    serial = [call(j) for j in jobs]
    from peghole_learner.reproduce import _bench_call

    with RolloutPool(2) as pool:
        parallel = pool.map(_bench_call, jobs)
    assert all(_same(a, b) for a, b in zip(serial, parallel))
    for (fn, req), out in zip(jobs, serial):
        skill = search if fn.context.skill_id == search.skill_id else insertion
        out.validated(req, skill.dmp.n_weights)
        assert np.all(out.rewards > 0.0) and np.all(out.rewards <= 1.0)


def test_failed_rollouts_are_flagged(library):
    path, search, insertion = library
    # An insertion DMP 5 samples long cannot bring the peg to the bottom of the hole.
    short = run_rollout(RolloutContext(path, insertion.skill_id), _request(insertion, 5, length=5))
    assert not short.reached_target and not short.info["success"]
    assert 2 <= short.n_steps <= 5
    # A hole search that tilts away from the hole (target and weights negated) does not find
    # it: the verifying insertion fails, and the rewards carry the verification penalty.
    away = RolloutRequest(weights=-search.dmp.weights_, exploration=None, length=search.length,
                          target=-search.target, seed=5, stop_at_target=False, stop_tolerance=1e-3,
                          iteration=0, index=0)
    out = run_rollout(RolloutContext(path, search.skill_id, verification_penalty=1e-3), away)
    if out.reached_target:  # the peg slid in anyway from this start: nothing to flag
        pytest.skip("the reversed search happened to find the hole from this start")
    assert out.info["verified"] is False and out.info["success"] is False
    assert np.all(out.rewards <= 1e-3) and np.all(out.rewards > 0.0)


def _fake_run(returns, converged, initial=0.5, final=0.8):
    history = [{"return_rows": r, "execution_steps": 100 - i, "success": True} for i, r in enumerate(returns)]
    return {"history": history, "iterations_run": len(returns), "converged": converged,
            "iterations_to_converge": len(returns) if converged else None,
            "initial_eval": {"return": initial, "steps": 100.0, "success_rate": 1.0},
            "final_eval": {"return": final, "steps": 90.0, "success_rate": 0.75}}


def test_table_rows_follow_the_carry_forward_rule():
    from peghole_learner.reproduce import _convergence, _value_at

    done = _fake_run([0.5, 0.6, 0.7], converged=True)
    assert _value_at(done, 1, "return") == (0.5, "initial")
    assert _value_at(done, 2, "return") == (0.6, "run")
    assert _value_at(done, 50, "return") == (0.8, "carried")
    cut = _fake_run([0.5, 0.6], converged=False)
    assert _value_at(cut, 300, "steps") == (90.0, "last run")
    conv = _convergence([done, cut], budget=10)
    assert conv["per_seed"] == [3, None] and conv["censored"] == 1 and conv["mean"] == 6.5


def test_cli_registration():
    import argparse

    from peghole_learner import cli, reproduce

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "reproduce" not in sub.choices:
        reproduce.add_parser(sub)
    args = parser.parse_args(["reproduce", "table2", "--seeds", "2", "--iterations", "3", "--json"])
    assert args.func is reproduce.cmd_reproduce and args.seeds == 2 and args.iterations == 3
    args = parser.parse_args(["bench", "rollouts", "--rollouts", "4", "--json"])
    assert args.func is reproduce.cmd_bench_rollouts and args.rollouts == 4
