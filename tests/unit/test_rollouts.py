"""In-process self-learning episodes on the MuJoCo cell (peghole_learner.rollouts).

Builds its own small library (8 taught demonstrations, one self-reproduction per cluster, ~20 s)
so it runs on a fresh clone.
"""
from __future__ import annotations

import argparse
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
    for fn in (CellRollout(RolloutContext(path, search.skill_id)),
               CellRollout(RolloutContext(path, search.skill_id, verification="corner"))):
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


def test_corner_verification_judges_the_search_by_its_own_end(library):
    path, search, _ = library
    request = _request(search, 9, stop=False)
    by_insertion = run_rollout(RolloutContext(path, search.skill_id), request)
    by_corner = run_rollout(RolloutContext(path, search.skill_id, verification="corner"), request)
    # The same search (same start and seed), judged at its end; no insertion runs after it.
    assert by_corner.info["corner_depth_mm"] == by_insertion.info["corner_depth_mm"]
    assert "insertion_steps" in by_insertion.info and "insertion_steps" not in by_corner.info
    assert by_corner.reached_target and by_corner.info["verified"] is True, \
        f"the library's own search (seeded start) left no corner in the hole: {by_corner.info}"
    assert by_corner.info["corner_depth_mm"] > 0.3
    assert np.array_equal(by_corner.rewards * (1.0 if by_insertion.reached_target else 1e-3), by_insertion.rewards)
    # Tilted away from the hole, the corner stays on the plate: not verified, rewards penalised.
    away = RolloutRequest(weights=-search.dmp.weights_, exploration=None, length=search.length,
                          target=-search.target, seed=5, stop_at_target=False, stop_tolerance=1e-3,
                          iteration=0, index=0)
    out = run_rollout(RolloutContext(path, search.skill_id, verification="corner"), away)
    assert out.info["corner_depth_mm"] < 0.3
    assert not out.reached_target and out.info["verified"] is False
    assert np.all(out.rewards <= 1e-3) and np.all(out.rewards > 0.0)


def test_staged_verification_skips_the_insertion_only_after_a_search_that_stayed_on_the_plate(library):
    path, search, _ = library
    # The library's own search puts a corner into the hole: the insertion verifies it, and the
    # rollout is the insertion-verified one, sample for sample.
    request = _request(search, 9, stop=False)
    by_insertion = run_rollout(RolloutContext(path, search.skill_id), request)
    staged = run_rollout(RolloutContext(path, search.skill_id, verification="staged"), request)
    assert staged.info["corner_depth_mm"] > 0.1
    assert _same(staged, by_insertion)
    assert staged.info["insertion_steps"] == by_insertion.info["insertion_steps"] > 0
    assert staged.info["insertion_status"] == by_insertion.info["insertion_status"] != "skipped"
    # Tilted away from the hole, the whole peg stays on the plate: failed, and no insertion ran.
    away = RolloutRequest(weights=-search.dmp.weights_, exploration=None, length=search.length,
                          target=-search.target, seed=5, stop_at_target=False, stop_tolerance=1e-3,
                          iteration=0, index=0)
    staged = run_rollout(RolloutContext(path, search.skill_id, verification="staged"), away)
    by_corner = run_rollout(RolloutContext(path, search.skill_id, verification="corner"), away)
    assert staged.info["corner_depth_mm"] <= 0.1
    assert staged.info["insertion_status"] == "skipped" and staged.info["insertion_steps"] == 0
    assert not staged.reached_target and staged.info["verified"] is False and staged.info["success"] is False
    assert _same(staged, by_corner)  # the search's rewards, times the verification penalty
    assert np.all(staged.rewards <= 1e-3) and np.all(staged.rewards > 0.0)


@pytest.mark.parametrize("bad", [{"verification": "vision"}, {"verify_corner_depth_mm": 0.0},
                                 {"verify_corner_depth_mm": float("nan")}])
def test_bad_verification_settings_are_refused(bad):
    with pytest.raises(ValueError, match="verif"):
        RolloutContext("lib", "hole_search_d030", **bad)


def test_corner_verification_is_refused_where_it_cannot_run(library, tmp_path):
    from peghole_learner.graph_rollout import GraphRollout
    from peghole_learner.learning_run import LearningSpec
    from peghole_learner.reproduce import Settings

    path, search, insertion = library
    # The node graph's pair goal verifies a search by its insertion only.
    with pytest.raises(ValueError, match="in-process runner only"):
        GraphRollout(None, RolloutContext(path, search.skill_id, verification="corner"))
    GraphRollout(None, RolloutContext(path, insertion.skill_id, verification="corner"))  # no search to verify
    with pytest.raises(ValueError, match="verification"):
        LearningSpec(path, search.skill_id, "improve", "rect", 0, str(tmp_path), verification="camera")
    with pytest.raises(ValueError, match="--verification"):
        Settings(library=path, verification="camera")
    # The command line refuses it on the graph before starting anything (the node has no corner check).
    from peghole_learner.learn_cli import learn

    args = argparse.Namespace(runner="graph", verification="corner", process="improve", skill=search.skill_id,
                              library=path)
    with pytest.raises(ValueError, match="needs --runner inprocess"):
        learn(args)


def _fake_run(returns, converged, initial=0.5, final=0.8):
    history = [{"return_report": r, "return_rows": r, "execution_steps": 100 - i, "success": True} for i, r in enumerate(returns)]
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


# ----------------------------------------------------------------------------- the graph runner's path
@pytest.mark.parametrize("which", ["hole_search", "peg_insertion"])
def test_graph_result_round_trip_gives_the_in_process_outcome(library, which):
    # What the learner node does with an ExecuteSkill result (the node's SkillSequence with the
    # learner's override, its trace packed into the action result, unpacked and rewarded) must
    # give the outcome the in-process definitions give for the same executed stage.
    from peghole_dmp.executor_params import settings_from_parameters
    from peghole_dmp.node import fill_learning_trace
    from peghole_dmp.skill_library import load_skill_library
    from peghole_dmp.skill_sequence import SkillSequence, plan_goal
    from peghole_interfaces.action import ExecuteSkill
    from peghole_learner.graph_rollout import goal_for_request, outcome_from_result, start_for_seed
    from peghole_learner.rollouts import _cell, reward_for, skill_outcome
    from peghole_sim_bridge.shapes import ShapeCatalogue

    path, search, insertion = library
    skill = search if which == "hole_search" else insertion
    context = RolloutContext(path, skill.skill_id)
    rng = np.random.default_rng(4)
    eps = rng.standard_normal(skill.dmp.weights_.shape) * 0.02 * np.abs(skill.dmp.weights_).mean()
    request = _request(skill, 21, eps, stop=True, index=1)
    goal = goal_for_request(context, skill, insertion if skill is search else search, request, ExecuteSkill.Goal)
    assert goal.skill_id == f"pair:{skill.skill_id.split('_')[-1]}" and goal.learned_skill_id == skill.skill_id
    assert len(goal.exploration) == eps.size and goal.learned_length == skill.length
    assert goal.stop_depth_m == (0.005 if which == "hole_search" else 0.0)

    view = load_skill_library(path)
    from peghole_dmp.node import learning_override

    plan = plan_goal(goal.skill_id, view, 0, learning_override(goal, view))
    cell = _cell()
    azimuth, radius = start_for_seed(request.seed, skill.direction_deg)
    cell.reset_offset_from_hole("rect", request.seed, np.radians(azimuth), radius * 1e-3, start_height_m=0.004)
    settings = settings_from_parameters({"tcp_xyz_m": cell.tcp_transform[:3, 3].tolist()})
    seq = SkillSequence(plan, view, settings)
    while not seq.done:
        t = cell.time
        out = seq.tick(t, cell.joint_positions(), cell.wrench(), t, t, t)
        if out is None:
            break
        cell.command_joint_positions(*out)
        cell.step(2)
    outcome_seq = seq.result()
    result = ExecuteSkill.Result()
    result.success, result.steps, result.reason = outcome_seq.success, outcome_seq.steps, outcome_seq.reason
    fill_learning_trace(result, plan, outcome_seq, view)
    depth = ShapeCatalogue.from_yaml()["rect"].depth
    got = outcome_from_result(context, skill, request, result, depth, {}).validated(request, skill.dmp.n_weights)

    stage = dict(outcome_seq.stages)[skill.skill_type]
    reward = reward_for(context, skill.skill_type)
    rl = stage.log.rl_state
    if which == "peg_insertion":
        from dataclasses import replace

        rows = replace(reward, z_target=outcome_seq.surface_height - depth)(rl[:, :3], rl[:, 3:6], rl[:, 6])
        factor = 1.0
    else:
        rows = reward(rl[:, :3], rl[:, 3:6], rl[:, 6:9])
        factor = 1.0 if outcome_seq.success else context.verification_penalty
    want = skill_outcome(stage, rows, request, outcome_seq.success, factor, {},
                         measured_states=which == "peg_insertion")
    assert got.reached_target == outcome_seq.success
    assert np.allclose(got.rewards, want.rewards, rtol=1e-12, atol=0.0)
    assert np.allclose(got.activations, want.activations, atol=1e-12)  # recomputed from the phase
    assert np.array_equal(got.states, want.states) and np.array_equal(got.reactions, want.reactions)


def test_graph_goal_needs_a_partner_of_the_same_tag(library):
    from dataclasses import replace

    from peghole_interfaces.action import ExecuteSkill
    from peghole_learner.graph_rollout import goal_for_request

    path, search, insertion = library
    other = replace(insertion, skill_id="peg_insertion_d999")
    with pytest.raises(ValueError, match="pair:<tag>"):
        goal_for_request(RolloutContext(path, search.skill_id), search, other, _request(search, 1), ExecuteSkill.Goal)


@pytest.mark.parametrize("process", ["improve", "generalise"])
def test_learn_skill_in_process_writes_the_run_and_a_new_library_version(library, tmp_path, process):
    import json
    import shutil

    from peghole_learner.learning_run import LearningSpec, learn_skill
    from peghole_learner.library import SkillLibrary

    path, search, _insertion = library
    lib = tmp_path / "lib"
    shutil.copytree(path, lib)
    before = SkillLibrary.load(lib)
    spec = LearningSpec(library=str(lib), skill_id=search.skill_id, process=process, shape="rect", seed=2,
                        out=str(tmp_path / "run"), iterations=2, rollouts_per_iteration=1, evaluate_every=1)
    seen = []
    record = learn_skill(spec, CellRollout(spec.context()), on_iteration=seen.append)
    after = SkillLibrary.load(lib)
    assert [m.iteration for m in seen] == [0, 1] and record["iterations"] == 2
    assert after.version == before.version + 1 and record["library_version"] == after.version
    on_disk = json.loads((tmp_path / "run" / "run.json").read_text())
    assert on_disk["status"] == "done" and on_disk["seed"] == 2 and len(on_disk["history"]) == 2
    assert on_disk["config"]["max_iterations"] == 2 and (tmp_path / "run" / "checkpoint" / "state.json").exists()
    if process == "improve":
        assert record["skill"] == search.skill_id
    else:  # a new skill; its HMM is its own (retrained) or none, never the parent's
        assert record["skill"] == f"{search.skill_id}_g1" and record["skill"] in after.skills
        new = after[record["skill"]]
        assert (new.hmm is None) == (not record["hmm_retrained"])
        if new.hmm is not None:
            assert new.hmm.skill_id == record["skill"]
    with pytest.raises(ValueError, match="process must be"):
        LearningSpec(library=str(lib), skill_id=search.skill_id, process="both", shape="rect", seed=0, out="x")


def test_a_skill_gets_its_horizon_and_overrun_before_a_timeout():
    from peghole_learner.rollouts import skill_time_limit
    from peghole_learner.skills import execution_config

    config = execution_config()
    # An initial insertion of 686 samples plus the overrun (750 samples): 28.7 s, longer than 12 s.
    limit = skill_time_limit(686, config, 12.0)
    assert limit >= (686 + config.insertion_overrun_steps) * 0.02 + config.approach_timeout
    assert skill_time_limit(10, config, 40.0) == 40.0  # the floor for short skills


def test_a_fixed_length_insertion_is_judged_by_depth_not_cut_by_a_timeout(library):
    # Figure 8's PoWER runs the insertion to its horizon (no stop at the target). Run to T, the
    # rollout must end by its horizon and overrun, never by the rollout's time bound.
    path, search, insertion = library
    long = insertion.length + 150  # past the old fixed 12 s bound even without the overrun
    outcome = CellRollout(RolloutContext(path, insertion.skill_id))(_request(insertion, 5, length=long, stop=False))
    assert outcome.info["status"] != "timeout", outcome.info["reason"]


def test_a_worker_sees_a_skill_committed_after_its_first_rollout(library, tmp_path):
    # The per-process library copy follows the index: a skill added (and saved) later is found.
    import shutil
    from dataclasses import replace

    from peghole_learner.library import SkillLibrary
    from peghole_learner.rollouts import _library

    path, search, _insertion = library
    root = tmp_path / "lib"
    shutil.copytree(path, root)
    first = _library(str(root))
    assert "hole_search_new" not in first.skills
    lib = SkillLibrary.load(root)
    lib.put(replace(lib[search.skill_id], skill_id="hole_search_new"), "test: a new skill")
    lib.save()
    again = _library(str(root))
    assert "hole_search_new" in again.skills and again.version == first.version + 1
    assert _library(str(root)) is again  # unchanged index: the same copy


def test_a_hole_search_held_at_its_target_is_rewarded_on_what_it_measured(library):
    """RolloutRequest.hold_until (target_hold "measured"): after the stop signal the search holds
    the target, those rows are rewarded on the target's sample and are not execution steps;
    without it the rollout ends at the stop signal. The graph runner refuses the hold."""
    from dataclasses import replace

    from peghole_learner.graph_rollout import GraphRollout

    path, search, _insertion = library
    ctx = RolloutContext(path, search.skill_id)
    plain = run_rollout(ctx, _request(search, 5))
    held = run_rollout(ctx, replace(_request(search, 5), hold_until=search.length + 25))
    assert plain.info["held_samples"] == 0
    assert held.info["held_samples"] >= 25 and held.info["steps"] == plain.info["steps"]
    assert held.n_steps == plain.n_steps + 1  # the target's sample, held
    np.testing.assert_array_equal(held.rewards[:-1], plain.rewards)
    assert held.rewards[-1] != plain.rewards[-1]
    with pytest.raises(ValueError, match="in-process runner only"):
        GraphRollout.__call__(object.__new__(GraphRollout), replace(_request(search, 5), hold_until=10))


def test_reproduce_caches_are_kept_apart_by_verification(tmp_path):
    # A finished run is reused only under the same settings: a corner-verified run must never
    # stand in for an insertion-verified one (nor the reverse).
    from peghole_learner.reproduce import Runner, Settings

    with RolloutPool(1) as pool:
        prints = {v: Runner(Settings(library=str(tmp_path), verification=v), pool).fingerprint
                  for v in ("insertion", "corner", "staged")}
    assert len(set(prints.values())) == 3


def test_given_partner_parameters_are_what_the_partner_runs(library):
    """RolloutRequest.partner replaces the library partner's policy (Figures 10/11 pair a
    generalised search with a generalised insertion): the library's own parameters give the
    same episode as none, other ones change it, and parameters of the wrong shape are refused."""
    from dataclasses import replace

    path, search, insertion = library
    own_search = (search.dmp.weights_.copy(), search.target.copy(), search.length)
    own_insertion = (insertion.dmp.weights_.copy(), insertion.target.copy(), insertion.length)
    staged = RolloutContext(path, insertion.skill_id)
    verified = RolloutContext(path, search.skill_id)
    plain = run_rollout(staged, _request(insertion, 11))
    assert _same(plain, run_rollout(staged, replace(_request(insertion, 11), partner=own_search)))
    found = run_rollout(verified, _request(search, 11, stop=False))
    assert _same(found, run_rollout(verified, replace(_request(search, 11, stop=False), partner=own_insertion)))
    # A staging search 10 samples longer runs 10 more rows before the same insertion.
    longer = run_rollout(staged, replace(_request(insertion, 11), partner=own_search[:2] + (search.length + 10,)))
    assert longer.info["search_steps"] == plain.info["search_steps"] + 10
    assert "given parameters" in longer.info["partner"]
    for bad, match in (((own_search[0][:, :-1], own_search[1], search.length), "weights of shape"),
                       ((own_search[0], own_search[1][:-1], search.length), "target of shape"),
                       ((own_search[0] * np.nan, own_search[1], search.length), "not finite"),
                       ((own_search[0], own_search[1], 1), "at least 2"),
                       (own_search[:2], r"\(weights, target, length\)")):
        with pytest.raises(ValueError, match=match):
            run_rollout(staged, replace(_request(insertion, 11), partner=bad))


def test_an_insertions_states_are_what_was_measured_at_each_samples_last_row():
    """gPoWER's new target comes from ``states``: the insertion's are measured (the executor
    overrides its force set-point on the rim and in the hole), the search's are set-points."""
    from types import SimpleNamespace

    from peghole_learner.rollouts import skill_outcome

    positions = np.arange(6.0).reshape(3, 2)  # 3 DMP samples, 2 dimensions
    measured = 100.0 + np.arange(10.0).reshape(5, 2)  # rows 0, 1, 1, 2, 2: held and overrun rows
    result = SimpleNamespace(
        rollout=SimpleNamespace(n_steps=3, positions=positions, activations=np.full((3, 4), 0.25)),
        log=SimpleNamespace(dmp_index=np.array([0, 1, 1, 2, 2]), wrench=np.zeros((5, 6)), dmp_measured=measured))
    request = RolloutRequest(weights=np.zeros((2, 4)), exploration=None, length=3, target=np.zeros(2), seed=0,
                             stop_at_target=False, stop_tolerance=1e-3, iteration=0, index=0)
    rows = np.full(5, 0.5)
    assert np.array_equal(skill_outcome(result, rows, request, True, 1.0, {}).states, positions)
    got = skill_outcome(result, rows, request, True, 1.0, {}, measured_states=True).states
    assert np.array_equal(got, measured[[0, 2, 4]])


def test_only_a_sweep_search_context_slides_and_a_search_that_found_the_hole_runs_as_without_it(library):
    path, search, _ = library
    request = _request(search, 9, stop=False)
    plain = run_rollout(RolloutContext(path, search.skill_id, verification="corner"), request)
    swept = run_rollout(RolloutContext(path, search.skill_id, verification="corner", sweep_search=True), request)
    assert "sweep_samples" not in plain.info  # learning rollouts never get the outline
    assert plain.reached_target and swept.info["sweep_found"] is True and swept.info["sweep_samples"] == 0
    assert _same(plain, swept)
    # Tilted away from the hole nothing is found and the peg is slid, both ways, with the tilt held.
    away = RolloutRequest(weights=-search.dmp.weights_, exploration=None, length=search.length,
                          target=-search.target, seed=5, stop_at_target=False, stop_tolerance=1e-3,
                          iteration=0, index=0)
    out = run_rollout(RolloutContext(path, search.skill_id, verification="corner", sweep_search=True), away)
    assert out.info["status"] == "completed" and out.info["sweep_samples"] > 0
    assert out.info["sweep_found"] is (out.info["corner_depth_mm"] >= 0.3)


def test_a_sweep_search_context_stages_an_insertion_with_the_sliding_search(library):
    path, search, insertion = library
    request = _request(insertion, 9, stop=False)
    plain = run_rollout(RolloutContext(path, insertion.skill_id), request)
    swept = run_rollout(RolloutContext(path, insertion.skill_id, sweep_search=True), request)
    assert "search_sweep_samples" not in plain.info
    # This library's search finds the hole from the seeded start: nothing slides, the same rollout.
    assert swept.info["search_sweep_found"] is True and swept.info["search_sweep_samples"] == 0
    assert _same(plain, swept)
