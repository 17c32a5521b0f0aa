"""How ``peghole reproduce`` schedules its learning runs (peghole_learner.reproduce.Runner) and
how its process pool stops (peghole_learner.rollouts.RolloutPool): no physics, stub runs.

``reproduce all`` asks for the same run from several threads (Table 3's "improve rect" is Table
2's iPoWER run; Figure 10/11's generalisations of the triangle and the star are Table 3's "from
initial rect"), and
a Ctrl-C must end it without waiting for a pool that will never answer.
"""
from __future__ import annotations

import os
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from peghole_learner.reproduce import (DIRECTIONS, Fig10_11, Runner, RunSpec, Settings, Table3, _wait_or_stop,
                                      adopted, failed_skill)
from peghole_learner.rollouts import PoolStopped, RolloutContext, RolloutPool


def _stub_runner(tmp_path, pool, seconds=0.3):
    """A Runner whose runs take ``seconds`` and return their start (init) parameters + 1."""
    runner = Runner(Settings(library=str(tmp_path)), pool, cache_dir=tmp_path / "cache")
    runner._libraries[str(tmp_path)] = {"hole_search_d030": None}  # _initial reads the skill first
    calls = []

    def execute(spec):
        weights, target, length = runner._initial(spec) if spec.init not in ("skill", "random") else (
            [[float(spec.seed)]], [0.0], 10)
        calls.append(spec.learning_key)
        time.sleep(seconds)
        result = {"key": spec.key, "learning_key": spec.learning_key, "case": spec.case,
                  "final_weights": [[w[0] + 1.0 for w in weights]], "final_target": list(target),
                  "final_length": int(length) - 1, "fingerprint": runner.fingerprint}
        with runner._lock:
            runner.cache[spec.key] = result
            runner._store(result)
        return result

    runner._execute = execute
    return runner, calls


def _spec(tmp_path, case="ipower", shape="rect", init="skill", seed=0):
    return RunSpec(case, "ipower", str(tmp_path), "hole_search_d030", shape, 30.0, seed, init=init)


def test_a_run_asked_for_by_several_threads_runs_once(tmp_path):
    with RolloutPool(2) as pool:
        runner, calls = _stub_runner(tmp_path, pool)
        base = _spec(tmp_path)
        alias = _spec(tmp_path, case="improve rect")  # the same learning under another name
        later = _spec(tmp_path, case="from improved", init=base.key)
        other = _spec(tmp_path, seed=1)
        with ThreadPoolExecutor(3) as ex:
            jobs = [ex.submit(runner.run_many, [base, other])]
            while base.learning_key not in runner._in_flight:  # the base run has started
                time.sleep(0.01)
            jobs += [ex.submit(runner.run_many, [alias, later]), ex.submit(runner.run, base)]
            results = [job.result() for job in jobs]
    assert sorted(calls) == sorted([base.learning_key, other.learning_key, later.learning_key])
    assert results[1][0]["case"] == "improve rect" and results[1][0]["same_run_as"] == "ipower"
    assert results[1][0]["final_weights"] == results[0][0]["final_weights"]
    # The dependent run started from the base run's final parameters, not the skill's.
    assert results[1][1]["final_weights"] == [[2.0]] and results[1][1]["final_length"] == 8
    assert results[2] is runner.cache[base.key]
    # Every case is in the cache on disk, so a resumed reproduction finds all of them.
    with RolloutPool(1) as pool:
        resumed = Runner(Settings(library=str(tmp_path)), pool, cache_dir=tmp_path / "cache")
    assert {base.key, alias.key, later.key, other.key} <= set(resumed.cache)


def test_a_failed_run_is_not_taken_for_a_result(tmp_path):
    with RolloutPool(1) as pool:
        runner, calls = _stub_runner(tmp_path, pool)

        def fail(spec):
            calls.append(spec.learning_key)
            raise RuntimeError("physics")

        def slow_fail(spec):
            time.sleep(0.3)
            fail(spec)

        runner._execute = slow_fail
        spec = _spec(tmp_path)
        with ThreadPoolExecutor(2) as ex:
            jobs = [ex.submit(runner.run, spec), ex.submit(runner.run, _spec(tmp_path, case="alias"))]
            errors = []
            for job in jobs:
                with pytest.raises(RuntimeError) as info:
                    job.result()
                errors.append(info.value)
        # Run once: the other case, waiting on it, is told it failed instead of running it again.
        assert calls == [spec.learning_key]
        assert sorted(type(e).__name__ for e in errors) == ["RunFailedElsewhere", "RuntimeError"]
        assert not runner.cache and not runner._in_flight
        with pytest.raises(RuntimeError, match="failed in another thread"):
            runner.run(spec)
        with pytest.raises(RuntimeError, match="failed in another thread"):
            runner._initial(_spec(tmp_path, case="later", init=spec.key))
        runner._specs.clear()
        with pytest.raises(ValueError, match="which failed"):
            runner._initial(_spec(tmp_path, case="later", init=spec.key))
        with pytest.raises(ValueError, match="has not been run"):
            runner._initial(_spec(tmp_path, case="later", init=_spec(tmp_path, seed=9).key))


def test_stop_ends_the_maps_other_threads_wait_on(tmp_path):
    pool = RolloutPool(2)
    try:
        with ThreadPoolExecutor(1) as ex:
            waiting = ex.submit(pool.map, time.sleep, [30.0, 30.0, 30.0])
            time.sleep(0.5)
            started = time.perf_counter()
            pool.stop()
            with pytest.raises(PoolStopped):
                waiting.result(timeout=10)
            assert time.perf_counter() - started < 10
        with pytest.raises(PoolStopped):
            pool.map(time.sleep, [0.0])
    finally:
        pool.terminate()


def test_workers_ignore_ctrl_c_and_the_pool_counts_their_busy_time():
    # A terminal's Ctrl-C reaches the whole process group; the workers leave it to the parent.
    with RolloutPool(2) as pool:
        assert pool.map(abs, [-1, -2]) == [1, 2]
        for worker in pool._pool._pool:
            os.kill(worker.pid, signal.SIGINT)
        time.sleep(0.2)
        assert pool.map(time.sleep, [0.2] * 4) == [None] * 4
        assert pool.items_done == 6
        assert pool.busy_s >= 0.8
        assert 0.0 < pool.utilisation() <= 1.0


def test_a_failure_in_one_thread_stops_the_pool_for_the_others():
    pool = RolloutPool(2)
    try:
        with ThreadPoolExecutor(2) as ex:
            slow = ex.submit(pool.map, time.sleep, [30.0, 30.0])

            def fail():
                time.sleep(0.3)
                raise KeyError("bad run")

            started = time.perf_counter()
            with pytest.raises(KeyError, match="bad run"):
                _wait_or_stop(pool, [slow, ex.submit(fail)])
            with pytest.raises(PoolStopped):
                slow.result(timeout=10)
            assert time.perf_counter() - started < 10
    finally:
        pool.terminate()


def test_the_stop_reaches_a_serial_pool_between_items():
    pool = RolloutPool(1)
    with ThreadPoolExecutor(1) as ex:
        mapping = ex.submit(pool.map, time.sleep, [0.2] * 20)
        time.sleep(0.3)
        pool.stop()
        with pytest.raises(PoolStopped):
            mapping.result(timeout=10)
    assert pool.items_done == 0 and pool.busy_s == 0.0  # nothing counted for an unfinished map
    done = threading.Event()
    with pytest.raises(PoolStopped):
        pool.map(done.set, [None])
    assert not done.is_set()


def test_an_evaluation_of_the_same_policy_from_the_same_starts_runs_once(tmp_path):
    """iPoWER's and PoWER's runs of one skill and seed evaluate the same initial policy, and a
    gPoWER run that collected nothing ends where it began: one evaluation each, not two."""
    with RolloutPool(1) as pool:
        runner = Runner(Settings(library=str(tmp_path)), pool)
        calls = []

        def evaluate(context, weights, target, length, stop_at_target, hold_horizon, seeds):
            calls.append(float(weights.sum()))
            time.sleep(0.2)
            return {"return": float(weights.sum()), "per_start": [{"seed": s} for s in seeds]}

        runner._evaluate = evaluate
        spec = _spec(tmp_path)
        context = RolloutContext(str(tmp_path), "hole_search_d030", shape="rect")
        args = (context, np.ones((3, 2)), np.zeros(3), 10, True)
        with ThreadPoolExecutor(3) as ex:
            results = [job.result() for job in [ex.submit(runner.evaluate, spec, *args) for _ in range(3)]]
        assert len(calls) == 1 and results[1] == results[0] == results[2]
        results[0]["per_start"][0]["seed"] = -1  # a caller's edit stays its own
        assert runner.evaluate(spec, *args)["per_start"][0]["seed"] != -1 and len(calls) == 1
        # Another policy, context, seed (starts) or stop rule: each its own evaluation.
        runner.evaluate(spec, context, np.full((3, 2), 2.0), np.zeros(3), 10, True)
        runner.evaluate(spec, replace(context, shape="star"), *args[1:])
        runner.evaluate(_spec(tmp_path, seed=1), *args)
        runner.evaluate(spec, *args[:4], False)
        assert len(calls) == 5

        def fail(*_):
            raise RuntimeError("physics")

        runner._evaluate = fail
        failing = (context, np.zeros((3, 2)), np.zeros(3), 10, True)
        with pytest.raises(RuntimeError, match="physics"):
            runner.evaluate(spec, *failing)
        runner._evaluate = evaluate  # a failure is not kept as a result: the next asks again
        assert runner.evaluate(spec, *failing)["return"] == 0.0 and len(calls) == 6


def test_evaluate_every_0_evaluates_at_iteration_0_only():
    settings = Settings(library="lib", iterations=60)
    assert settings.evaluate_every == 0 and settings.learner_config().evaluate_every == 60
    assert Settings(library="lib", evaluate_every=7).learner_config().evaluate_every == 7
    with pytest.raises(ValueError, match="--evaluate-every"):
        Settings(library="lib", evaluate_every=-1)


def test_figure_10_11s_triangle_and_star_generalisations_are_table_3s_runs(tmp_path):
    """Under ``reproduce all`` they run once (and Figure 10/11 learns each direction with its own seed)."""
    rect, triangle, star = (str(tmp_path / name) for name in ("rect", "triangle", "star"))
    skills = SimpleNamespace(skills={f"hole_search_d{d:03d}": None for d in (30, 120, 210, 300)})
    with RolloutPool(1) as pool:
        runner = Runner(Settings(library=rect, seeds=5, shape_libraries={"triangle": triangle, "star": star}), pool)
        runner._libraries.update({rect: skills, triangle: skills, star: skills})
        table3 = {s.learning_key for s in Table3(runner, tmp_path / "table3").specs()
                  if s.case.endswith("from initial rect")}
        fig = Fig10_11(runner, tmp_path / "fig10_11")
        for shape in ("triangle", "star"):
            for j in range(4):
                spec = fig.generalisation_spec(shape, j)
                assert spec.learning_key in table3 and spec.skill_id == f"hole_search_d{DIRECTIONS[j]:03.0f}"
        assert [fig.generalisation_spec("pentagon", j).seed for j in range(4)] == [0, 1, 2, 3]


def test_a_failed_trial_is_put_down_to_the_search_only_when_it_left_the_peg_on_the_plate():
    plate = 0.1  # mm, the cell's allowed penetration
    assert failed_skill({"reached_target": True, "corner_depth_mm": 0.0}, plate) is None
    assert failed_skill({"reached_target": False, "corner_depth_mm": 0.003}, plate) == "hole_search"
    assert failed_skill({"reached_target": False, "corner_depth_mm": 0.1}, plate) == "hole_search"
    assert failed_skill({"reached_target": False, "corner_depth_mm": 0.25}, plate) == "peg_insertion"


def test_a_generalised_skill_is_adopted_only_when_its_own_evaluation_succeeds_more_often():
    def run(before, after, j_before=0.5, j_after=0.5):
        return {"initial_eval": {"success_rate": before, "return": j_before},
                "final_eval": {"success_rate": after, "return": j_after}}

    assert adopted(run(0.5, 0.75)) and adopted(run(0.5, 0.75, j_after=0.1)) and adopted(run(0.0, 0.25))
    # A tie keeps the parent, whatever the return did (the star's d300 insertion: 3/4 -> 3/4, J up).
    assert not adopted(run(0.75, 0.75, 0.465, 0.487)) and not adopted(run(0.75, 0.75, 0.465, 0.429))
    assert not adopted(run(1.0, 0.5, 0.489, 0.493)) and not adopted(run(0.0, 0.0))


def test_figure_10_11_generalises_the_insertion_with_its_own_run(tmp_path):
    """The insertion's gPoWER is a run of its own (staged by the rect search), seeded as the search's."""
    rect = str(tmp_path / "rect")
    skills = SimpleNamespace(skills={f"{t}_d{d:03d}": None for t in ("hole_search", "peg_insertion")
                                     for d in (30, 120, 210, 300)})
    with RolloutPool(1) as pool:
        runner = Runner(Settings(library=rect, seeds=5), pool)
        runner._libraries.update({rect: skills})
        fig = Fig10_11(runner, tmp_path / "fig10_11")
        for j in range(4):
            search, insertion = fig.generalisation_spec("hexagon", j), fig.insertion_generalisation_spec("hexagon", j)
            assert insertion.skill_id == f"peg_insertion_d{DIRECTIONS[j]:03.0f}" and insertion.algorithm == "gpower"
            assert insertion.seed == search.seed and insertion.learning_key != search.learning_key
            # Staged as the figure's trials are (a search that found nothing slides); the searches'
            # runs are Table 3's, which learn the tilt alone.
            assert insertion.sweep_search and not search.sweep_search


def test_only_a_sliding_run_has_a_new_learning_key():
    spec = RunSpec("c", "gpower", "/x/lib", "peg_insertion_d030", "hexagon", 30.0, 2)
    # The key every cached run was written under is unchanged.
    assert spec.learning_key == "gpower|lib|peg_insertion_d030|hexagon|30|2|None|skill"
    assert replace(spec, sweep_search=True).learning_key == spec.learning_key + "|sweep"


def test_settled_iterations_counts_up_to_the_last_change_plus_the_patience_that_shows_it():
    from peghole_learner.reproduce import settled_iterations

    # Changed at iterations 0 and 4, then 6 unchanged: settled after 5 + 3 with patience 3.
    flags = [False, True, True, True, False, True, True, True, True, True, True]
    assert settled_iterations(flags, 3) == 8
    assert settled_iterations(flags, 6) == 11  # exactly the run's length: still shown
    assert settled_iterations(flags, 7) is None  # not shown within the run: censored
    # A late change moves it: what the stopping test saw early (iterations 1-3) does not count.
    assert settled_iterations(flags[:5] + [True] * 2 + [False] + [True] * 3, 3) == 11
    assert settled_iterations([True] * 4, 3) == 3  # never changed, but collected (stable flags)
    assert settled_iterations([False] * 12, 3) is None  # never collected: no stable iteration at all
    assert settled_iterations([], 3) is None
    with pytest.raises(ValueError, match="patience"):
        settled_iterations(flags, 0)


@pytest.mark.parametrize("setting", [{"search_sweep_distance": 0.004}, {"corner_align_deg": 15.0},
                                     {"corner_align_ramp_s": 1.0}])
def test_a_cached_sweep_run_is_reused_only_under_the_same_slide_settings(tmp_path, monkeypatch, setting):
    # The slide's and the corner alignment's settings decide only the runs whose executors get
    # the peg's outline (RunSpec.sweep_search): when they change, those are run again and every
    # other cached run stays valid.
    from peghole_learner import skills

    plain = _spec(tmp_path)
    swept = replace(plain, sweep_search=True)
    old = replace(plain, case="cached before the slide fingerprint", sweep_search=True)
    with RolloutPool(1) as pool:
        runner = Runner(Settings(library=str(tmp_path)), pool, cache_dir=tmp_path / "cache")
        for spec in (plain, swept):
            runner._store({"key": spec.key, "sweep_search": spec.sweep_search, "fingerprint": runner.fingerprint,
                           **({"sweep_fingerprint": runner.sweep_fingerprint} if spec.sweep_search else {})})
        runner._store({"key": old.key, "sweep_search": True, "fingerprint": runner.fingerprint})
        same = Runner(Settings(library=str(tmp_path)), pool, cache_dir=tmp_path / "cache")
        assert set(same.cache) == {plain.key, swept.key}
        original = skills.execution_config
        monkeypatch.setattr(skills, "execution_config",
                            lambda: replace(original(), **setting))
        changed = Runner(Settings(library=str(tmp_path)), pool, cache_dir=tmp_path / "cache")
    assert changed.fingerprint == runner.fingerprint and changed.sweep_fingerprint != runner.sweep_fingerprint
    assert set(changed.cache) == {plain.key}


def test_figure_10_11_keeps_a_new_search_only_if_it_also_does_better_sliding(tmp_path):
    """A search's run (Table 3's) learned and was judged with the tilt search alone; the figure
    executes it sliding, so the new search must beat its parent that way too, from the run's
    own starts."""
    calls = []

    def trials(library, skill_id, shape, direction, seeds, parameters=None, sweep_search=False):
        calls.append((shape, direction, parameters is None, tuple(seeds), sweep_search))
        scripted = {("triangle", 30.0): (3, 3), ("star", 120.0): (1, 3)}[shape, direction]
        wins = scripted[0] if parameters is None else scripted[1]
        return [{"reached_target": i < wins} for i in range(len(seeds))]

    runner = SimpleNamespace(trials=trials, eval_seeds=lambda spec: [spec.seed * 10 + i for i in range(4)])
    fig = Fig10_11.__new__(Fig10_11)
    fig.runner = runner
    run = {"final_weights": [[0.0]], "final_target": [0.0], "final_length": 10}
    specs = {("triangle", 30.0, "hole_search"): RunSpec("g", "gpower", "/l", "hole_search_d030", "triangle", 30.0, 0),
             ("star", 120.0, "hole_search"): RunSpec("g", "gpower", "/l", "hole_search_d120", "star", 120.0, 1),
             ("star", 120.0, "peg_insertion"): RunSpec("g", "gpower", "/l", "peg_insertion_d120", "star", 120.0, 1)}
    learned = {k: run for k in specs}
    checks = fig.check_searches_sliding(learned, specs)
    assert checks == {("triangle", 30.0, "hole_search"): (3, 3, 4), ("star", 120.0, "hole_search"): (1, 3, 4)}
    # The tie goes to the parent; the insertion (its run was staged sliding) is not re-checked.
    assert set(learned) == {("star", 120.0, "hole_search"), ("star", 120.0, "peg_insertion")}
    assert all(c[4] for c in calls) and {c[3] for c in calls} == {(0, 1, 2, 3), (10, 11, 12, 13)}
