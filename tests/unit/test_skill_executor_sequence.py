"""The skill-execution node's goal logic without ROS: library reading, goal plans, and
SkillSequence chaining executors against the simulated cell in process (pair, auto with a fake
classifier, cancel, force limit, stale inputs)."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from peghole_dmp.dmp import DMP
from peghole_dmp.executor_params import settings_from_parameters
from peghole_dmp.kinematics import flange_transform
from peghole_dmp.skill_library import LibraryReadError, load_skill_library
from peghole_dmp.skill_sequence import (
    Classification,
    GoalError,
    SequenceSettings,
    SkillSequence,
    plan_goal,
    reason_code,
)

cell_module = pytest.importorskip("peghole_sim_bridge.cell")

TAGS = ("d030", "d120")


def _search_profile(direction_deg: float, n: int = 50) -> np.ndarray:
    """A 5 degree tilt toward ``direction_deg`` and back (rotation vector, tool frame)."""
    s = np.sin(np.pi * np.linspace(0.0, 1.0, n)) ** 2
    axis = np.array([np.sin(np.radians(direction_deg)), -np.cos(np.radians(direction_deg)), 0.0])
    return np.radians(5.0) * s[:, None] * axis


def _insertion_profile(n: int = 60) -> np.ndarray:
    x = np.zeros((n, 6))
    x[:, 2] = -8.0  # press down (the force the peg exerts, world frame)
    return x


def write_library(root, tags=TAGS) -> None:
    """A library in the learner's format (library.json, skill.json, dmp.json), no HMMs."""
    ids = []
    for tag in tags:
        direction = float(int(tag[1:]))
        for skill_type, profile in (("hole_search", _search_profile(direction)),
                                    ("peg_insertion", _insertion_profile())):
            skill_id = f"{skill_type}_{tag}"
            d = root / "skills" / skill_id
            d.mkdir(parents=True)
            dmp = DMP(profile.shape[1], 10).fit(profile)
            dmp.save(d / "dmp.json")
            (d / "skill.json").write_text(json.dumps({
                "skill_id": skill_id, "skill_type": skill_type, "target": dmp.goal_.tolist(),
                "length": int(dmp.n_steps_), "direction_deg": direction, "has_hmm": False, "meta": {}}))
            ids.append(skill_id)
    (root / "library.json").write_text(json.dumps({"format": "peghole-skill-library", "version": 3,
                                                   "skills": sorted(ids)}))


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("lib")
    write_library(root)
    return load_skill_library(root)


@pytest.fixture(scope="module")
def cell():
    return cell_module.Cell(cell_module.CellConfig(start_height_m=0.004))


def _settings(cell, **safety) -> SequenceSettings:
    settings = settings_from_parameters({"tcp_xyz_m": cell.tcp_transform[:3, 3].tolist()})
    if safety:
        cfg = settings.config
        settings = replace(settings, config=replace(cfg, safety=replace(cfg.safety, **safety)))
    return settings


def _reset(cell, seed=5):
    cell.reset_offset_from_hole("rect", seed, np.radians(30.0), 0.0075, start_height_m=0.004)


def run(cell, sequence, before_tick=None, wrench_stamp=None, max_ticks=20000):
    """Tick ``sequence`` against the cell; returns the (position, velocity) commands."""
    commands = []
    while not sequence.done and len(commands) < max_ticks:
        if before_tick is not None:
            before_tick(cell, sequence, len(commands))
        t = cell.time
        stamp = wrench_stamp(t) if wrench_stamp is not None else t
        out = sequence.tick(t, cell.joint_positions(), cell.wrench(), t, stamp, stamp)
        if out is None:
            break
        commands.append((np.array(out[0]), np.array(out[1]), t))
        cell.command_joint_positions(*out)
        cell.step(2)
    return commands


# ----------------------------------------------------------------------------- library, goals
def test_library_view_reads_the_learner_format_and_pairs_by_tag(library):
    assert library.version == 3
    assert library.ids_of_type("hole_search") == ["hole_search_d030", "hole_search_d120"]
    assert library.partner("hole_search_d030") == "peg_insertion_d030"
    assert library.partner("peg_insertion_d120") == "hole_search_d120"
    skill = library["peg_insertion_d030"]
    assert skill.skill_type == "peg_insertion" and skill.dmp.n_dims == 6 and skill.target.shape == (6,)
    assert skill.tag == "d030" and skill.direction_deg == 30.0


def test_library_errors_name_the_file(tmp_path):
    with pytest.raises(LibraryReadError, match="not found"):
        load_skill_library(tmp_path / "missing")
    write_library(tmp_path, tags=("d030",))
    (tmp_path / "skills" / "hole_search_d030" / "dmp.json").write_text("{ corrupt")
    with pytest.raises(LibraryReadError, match="hole_search_d030"):
        load_skill_library(tmp_path)
    (tmp_path / "library.json").write_text("{ corrupt")
    with pytest.raises(LibraryReadError, match="corrupt JSON"):
        load_skill_library(tmp_path)


def test_goal_plans(library):
    assert plan_goal("auto", library).skill_ids == ("hole_search_d030", "hole_search_d120")
    assert plan_goal("pair:d120", library).skill_ids == ("hole_search_d120", "peg_insertion_d120")
    single = plan_goal("hole_search_d030", library, length=40)
    assert single.mode == "skill" and single.length == 40
    for bad in ("nope", "pair:d999", "pair:", ""):
        with pytest.raises(GoalError):
            plan_goal(bad, library)
    with pytest.raises(GoalError, match="length"):
        plan_goal("hole_search_d030", library, length=1)


def test_reason_codes():
    assert reason_code("force limit: |F| = 6.0 N > 5.0 N") == "force_limit"
    assert reason_code("stale wrench: 60.0 ms old (limit 50.0 ms)") == "stale_wrench"
    assert reason_code("stale joint state: 60.0 ms old (limit 50.0 ms)") == "stale_joint_states"
    assert reason_code("IK: unreachable") == "ik_failure"
    assert reason_code("something else") == "safety"


# ----------------------------------------------------------------------------- sequences
def test_pair_runs_search_then_insertion_from_its_last_command(cell, library):
    _reset(cell)
    seq = SkillSequence(plan_goal("pair:d030", library), library, _settings(cell))
    phases = []
    commands = run(cell, seq, before_tick=lambda c, s, k: phases.append(s.phase))
    r = seq.result()
    assert [name for name, _ in r.stages] == ["hole_search", "peg_insertion"]
    search, insertion = r.stages[0][1], r.stages[1][1]
    assert search.status == "completed" and search.n_steps == library["hole_search_d030"].length
    assert r.steps == search.n_steps + insertion.n_steps
    assert {"approach", "search", "insert", "stopping"} <= set(phases)
    # No jump between the stages: the insertion starts from the search's last setpoint.
    steps = np.abs(np.diff([c[0] for c in commands], axis=0)).max(axis=1)
    assert steps.max() < 0.01
    # The run ends at rest and the sequence then sends nothing.
    assert np.allclose(commands[-1][1], 0.0)
    assert seq.tick(cell.time, cell.joint_positions(), cell.wrench()) is None
    # The insertion ran its DMP (this synthetic skill does not insert the peg).
    assert r.reason in ("done", "not_inserted") and r.final_tcp_z is not None


def test_a_stage_gets_at_least_the_time_the_skill_gets_in_process(cell, library):
    """max_stage_time_s below a skill's own bound (ExecutionConfig.time_limit) does not cut it
    short: the node gives a skill the time the in-process runners give it."""
    _reset(cell)
    settings = replace(_settings(cell), max_stage_time_s=0.5)
    seq = SkillSequence(plan_goal("pair:d030", library), library, settings)
    run(cell, seq)
    r = seq.result()
    search = r.stages[0][1]
    assert search.status == "completed" and search.n_steps == library["hole_search_d030"].length
    assert r.reason != "timeout" and len(r.stages) == 2


def test_auto_takes_the_classifier_choice_after_contact_and_dwell(cell, library):
    _reset(cell)
    seen = {}

    def latest():
        # A decision for d120 (better than d030 among the hole searches); an insertion skill
        # scores best overall and must be ignored.
        return Classification(cell.time - 0.002, "peg_insertion_d030",
                              ("hole_search_d030", "hole_search_d120", "peg_insertion_d030"), (-50.0, -20.0, -1.0))

    def watch(c, s, k):
        if s._contact is not None and "contact" not in seen:
            seen["contact"] = s._contact[1]
        if s.chosen_skill and "chosen_at" not in seen:
            seen["chosen_at"] = c.time

    seq = SkillSequence(plan_goal("auto", library), library, _settings(cell), latest)
    run(cell, seq, before_tick=watch)
    r = seq.result()
    assert r.chosen_skill == "hole_search_d120"
    assert [name for name, _ in r.stages] == ["auto_approach", "hole_search", "peg_insertion"]
    assert seen["chosen_at"] - seen["contact"] >= seq.settings.dwell_s  # not before the dwell
    assert r.steps == r.stages[1][1].n_steps + r.stages[2][1].n_steps  # the approach is not counted


def test_auto_keeps_the_upright_pose_its_approach_measured_before_the_probe(cell, library):
    """With the node's settle and probe, "auto" hands the hole search and the insertion the
    upright pose of the approach (before its probe), as a pair goal's search measures it; the
    pose at the search's own first command is bent by the contact moment of the dwell (0.6-0.75
    degrees measured), and the insertion then held the peg that far off vertical."""
    settings = _settings(cell)
    settings = replace(settings, config=replace(settings.config, contact_settle=0.4, contact_probe_deg=1.5))
    results = {}
    for mode in ("pair", "auto"):
        _reset(cell)
        latest = (lambda: Classification(cell.time - 0.002, "hole_search_d030", ("hole_search_d030",), (-1.0,)))
        seq = SkillSequence(plan_goal("pair:d030" if mode == "pair" else "auto", library), library, settings,
                            latest if mode == "auto" else None)
        run(cell, seq)
        results[mode] = seq.result()
    pair, auto = results["pair"], results["auto"]
    assert auto.chosen_skill == "hole_search_d030" and len(auto.stages) == 3
    for name, r in (("pair", pair), ("auto", auto)):
        tilt = np.degrees(np.arccos(min(1.0, -r.upright_rotation[2, 2])))
        assert tilt < 0.1, f"{name}: upright reference {tilt:.2f} deg off vertical"
    assert auto.surface_height == pytest.approx(pair.surface_height, abs=5e-5)


def test_auto_with_a_contact_settle_counts_the_dwell_from_the_first_contact(cell, library):
    # Held flat 0.2 s longer than the dwell: the classification comes while the peg is pressed
    # flat, a dwell after the first contact, not a dwell after the (constant) DMP starts at the
    # settle's end.
    _reset(cell)
    settings = _settings(cell)
    settings = replace(settings, config=replace(settings.config, contact_settle=settings.dwell_s + 0.2))
    seen = {}

    def latest():
        return Classification(cell.time - 0.002, "hole_search_d120", ("hole_search_d030", "hole_search_d120"),
                              (-50.0, -20.0))

    def watch(c, s, k):
        ex = s.executor
        if ex is not None and s.stage == "auto_approach":
            if ex.contact_time is not None and "contact" not in seen:
                seen["contact"] = ex.contact_time
            seen["running"] = seen.get("running") or ex.running
        if s.chosen_skill and "chosen_at" not in seen:
            seen["chosen_at"] = c.time

    seq = SkillSequence(plan_goal("auto", library), library, settings, latest)
    run(cell, seq, before_tick=watch)
    r = seq.result()
    assert r.chosen_skill == "hole_search_d120"
    dwell = seq.settings.dwell_s
    assert dwell <= seen["chosen_at"] - seen["contact"] < dwell + 0.05
    assert not seen["running"]  # chosen while still settling: the constant DMP never ran


def test_auto_without_a_usable_classification_after_contact_stops_the_arm(cell, library):
    _reset(cell)
    settings = replace(_settings(cell), classification_timeout_s=0.3)
    seen = {}

    def unusable():  # a live classifier, but it names no hole search
        return Classification(cell.time - 0.002, "peg_insertion_d030", ("peg_insertion_d030",), (0.0,))

    def watch(c, s, k):
        seen["contact"] = s._contact

    seq = SkillSequence(plan_goal("auto", library), library, settings, unusable)
    commands = run(cell, seq, before_tick=watch)
    r = seq.result()
    assert not r.success and r.reason == "no_classification"
    assert seen["contact"] is not None and "after" in r.detail  # it waited at the plate
    assert r.stop.code == "no_classification" and np.allclose(commands[-1][1], 0.0)


def test_auto_with_a_silent_classifier_stops_before_contact(cell, library):
    _reset(cell)
    settings = replace(_settings(cell), classification_timeout_s=0.3)
    old = Classification(-1.0, "hole_search_d030", ("hole_search_d030",), (0.0,))  # it went silent
    seen = {"max_fz": 0.0}

    def watch(c, s, k):
        seen["contact"] = s._contact
        seen["max_fz"] = max(seen["max_fz"], abs(float(c.wrench()[2])))

    seq = SkillSequence(plan_goal("auto", library), library, settings, lambda: old)
    commands = run(cell, seq, before_tick=watch)
    r = seq.result()
    assert not r.success and r.reason == "no_classification" and "silent" in r.detail
    assert seen["contact"] is None and seen["max_fz"] < settings.config.contact_force
    assert r.stop.code == "no_classification" and np.allclose(commands[-1][1], 0.0)


def test_cancel_starts_the_ruckig_stop_on_the_next_tick(cell, library):
    _reset(cell)
    seq = SkillSequence(plan_goal("pair:d030", library), library, _settings(cell))
    cancel_at = 600  # ticks (1.2 s: in the hole search)

    def cancel(c, s, k):
        if k == cancel_at:
            s.request_stop("canceled", "test")

    commands = run(cell, seq, before_tick=cancel)
    r = seq.result()
    assert not r.success and r.reason == "canceled" and len(r.stages) == 1
    assert r.stop.code == "canceled" and r.stop.tick == cancel_at + 1
    assert np.allclose(commands[-1][1], 0.0)
    assert len(commands) - cancel_at < 500  # at rest within a second


def test_force_limit_stops_on_the_tick_of_the_offending_sample(cell, library):
    _reset(cell)
    limit = 5.0
    seq = SkillSequence(plan_goal("pair:d030", library), library, _settings(cell, max_force=limit))
    first_over = {}

    def watch(c, s, k):
        if "tick" not in first_over and np.linalg.norm(c.wrench()[:3]) > limit:
            first_over["tick"] = s.ticks + 1  # the tick about to run sees this sample

    run(cell, seq, before_tick=watch)
    r = seq.result()
    assert r.reason == "force_limit" and r.stop.code == "force_limit"
    assert r.stop.tick == first_over["tick"]
    assert np.linalg.norm(r.stop.wrench[:3]) > limit


def test_stale_wrench_stops_the_arm(cell, library):
    _reset(cell)
    seq = SkillSequence(plan_goal("hole_search_d030", library), library, _settings(cell))
    frozen = {}

    def stamp(t):  # the wrench stream "dies" 0.5 s into the run
        if t - cell_start < 0.5:
            return t
        return frozen.setdefault("stamp", t)

    cell_start = cell.time
    commands = run(cell, seq, wrench_stamp=stamp)
    r = seq.result()
    assert r.reason == "stale_wrench" and r.stop.code == "stale_wrench"
    assert r.stop.t - frozen["stamp"] <= seq.settings.config.safety.wrench_timeout + 0.0025
    assert np.allclose(commands[-1][1], 0.0)


def test_unusable_first_input_sends_nothing(cell, library):
    _reset(cell)
    seq = SkillSequence(plan_goal("pair:d030", library), library, _settings(cell))
    assert seq.tick(1.0, np.full(6, np.nan), np.zeros(6)) is None
    assert seq.done and seq.result().reason == "invalid_input"
    seq = SkillSequence(plan_goal("pair:d030", library), library, _settings(cell))
    assert seq.tick(1.0, cell.joint_positions(), np.zeros(6), q_stamp=1.0, wrench_stamp=0.5) is None
    assert seq.result().reason == "stale_wrench" and seq.published == 0
    seq = SkillSequence(plan_goal("pair:d030", library), library, _settings(cell))
    seq.request_stop()
    assert seq.tick(1.0, cell.joint_positions(), np.zeros(6)) is None
    assert seq.result().reason == "canceled"


def test_insertion_goal_height_ends_the_goal_with_success(cell, library):
    """With the goal height above the start, the insertion stops at once with success."""
    _reset(cell)
    q = cell.joint_positions()
    z0 = float((flange_transform(q) @ cell.tcp_transform)[2, 3])
    settings = replace(_settings(cell), insertion_goal_z=z0 + 0.01)
    seq = SkillSequence(plan_goal("peg_insertion_d030", library), library, settings)
    commands = run(cell, seq)
    r = seq.result()
    assert r.success and r.reason == "done" and r.stop.code == "inserted"
    assert np.allclose(commands[-1][1], 0.0)


# ----------------------------------------------------------------------------- learning overrides
def test_learning_override_is_validated_against_the_skill(library):
    from peghole_dmp.skill_sequence import LearningOverride

    w = library["hole_search_d030"].dmp.weights_
    plan = plan_goal("pair:d030", library, learning=LearningOverride("hole_search_d030", weights=w + 0.1,
                                                                     exploration=np.zeros_like(w), length=30))
    assert plan.learning.length == 30 and plan.learning.weights.shape == w.shape
    with pytest.raises(GoalError, match=r"weights must be finite with shape \(3, 10\)"):
        plan_goal("pair:d030", library, learning=LearningOverride("hole_search_d030", weights=np.zeros((3, 9))))
    with pytest.raises(GoalError, match="exploration"):
        plan_goal("pair:d030", library, learning=LearningOverride("hole_search_d030", exploration=np.zeros((7, 3, 10))))
    with pytest.raises(GoalError, match="not a skill of goal"):
        plan_goal("pair:d120", library, learning=LearningOverride("hole_search_d030"))
    with pytest.raises(GoalError, match="not a skill of goal"):
        plan_goal("auto", library, learning=LearningOverride("hole_search_d030"))
    with pytest.raises(GoalError, match="stop_depth"):
        plan_goal("pair:d030", library, learning=LearningOverride("hole_search_d030", stop_depth=-0.001))


def test_node_goal_fields_become_a_learning_override(library):
    from types import SimpleNamespace

    from peghole_dmp.node import learning_override

    w = library["hole_search_d030"].dmp.weights_
    goal = SimpleNamespace(learned_skill_id="hole_search_d030", weights=w.ravel().tolist(), exploration=[],
                           learned_target=[0.01, 0.0, 0.0], learned_length=0, stop_at_target=True,
                           stop_tolerance=0.0, stop_depth_m=0.005)
    override = learning_override(goal, library)
    assert np.array_equal(override.weights, w) and override.exploration is None
    assert override.target.shape == (3,) and override.stop_tolerance == 1e-3 and override.stop_depth == 0.005
    n = library["hole_search_d030"].length
    goal.exploration = np.ones(n * w.size).tolist()  # per step
    assert learning_override(goal, library).exploration.shape == (n,) + w.shape
    goal.weights = [0.0] * 7
    with pytest.raises(GoalError, match="weights of hole_search_d030: 7 values"):
        learning_override(goal, library)
    assert learning_override(SimpleNamespace(learned_skill_id=""), library) is None


def test_learned_hole_search_runs_the_learner_policy_and_stops_at_its_target(cell, library):
    from peghole_dmp.skill_sequence import LearningOverride

    skill = library["hole_search_d030"]
    weights = skill.dmp.weights_ * 0.5
    # A new target 2.3 deg away on x: the stop fires once the set-point is within 0.01 rad of it.
    target = np.array([0.04, 0.0, 0.0])
    learn = LearningOverride("hole_search_d030", weights=weights, target=target, length=skill.length + 10,
                             stop_at_target=True, stop_tolerance=0.01)
    _reset(cell)
    seq = SkillSequence(plan_goal("pair:d030", library, learning=learn), library, _settings(cell))
    run(cell, seq)
    r = seq.result()
    search = dict(r.stages)["hole_search"]
    assert search.status == "stop_requested" and 2 <= search.n_steps < skill.length + 10
    assert r.surface_height is not None and np.isfinite(r.surface_height)
    # The executed set-points are those of the learner's weights, not the library's.
    expected = skill.dmp.with_weights(weights).rollout(skill.length + 10, start=search.rollout.positions[0],
                                                       goal=target).positions
    got = search.rollout.positions
    assert np.allclose(got, expected[: len(got)], atol=1e-9)
    # The stop fired on the first set-point within the tolerance (the runner's next sample).
    errors = np.max(np.abs(expected - target), axis=1)
    assert errors[len(got)] <= 0.01 and np.all(errors[: len(got)] > 0.01)


def test_stop_depth_sets_the_insertion_goal_below_the_surface(cell, library):
    from peghole_dmp.skill_sequence import LearningOverride

    settings = replace(_settings(cell), insertion_goal_z=-0.0195)
    learn = LearningOverride("hole_search_d030", stop_depth=0.005)
    seq = SkillSequence(plan_goal("pair:d030", library, learning=learn), library, settings)
    assert seq._insertion_goal_z() == -0.0195  # no surface yet: full depth
    seq._surface_height = 0.001
    assert seq._insertion_goal_z() == pytest.approx(-0.004)  # 5 mm below where the search met the plate
    plain = SkillSequence(plan_goal("pair:d030", library), library, settings)
    plain._surface_height = 0.001
    assert plain._insertion_goal_z() == -0.0195


def _hole_search_executor(seq, cell):
    """Tick ``seq`` until its hole-search stage has an executor; that executor."""
    for _ in range(20000):
        if seq.stage == "hole_search" and seq.executor is not None:
            return seq.executor
        t = cell.time
        out = seq.tick(t, cell.joint_positions(), cell.wrench(), t, t, t)
        assert out is not None, "the goal ended before its hole search"
        cell.command_joint_positions(*out)
        cell.step(2)
    raise AssertionError("no hole search within 20000 ticks")


def test_a_peg_outline_reaches_the_search_of_a_goal_that_learns_nothing_only(cell, library):
    from peghole_dmp.skill_sequence import LearningOverride

    rect = "15,10; -15,10; -15,-10; 15,-10"
    settings = settings_from_parameters({"tcp_xyz_m": cell.tcp_transform[:3, 3].tolist(), "peg_outline_mm": rect})
    assert settings.peg_outline.shape == (4, 2) and settings.peg_outline[0].tolist() == [0.015, 0.010]
    _reset(cell)
    search = _hole_search_executor(SkillSequence(plan_goal("pair:d030", library), library, settings), cell)
    assert search._peg_outline is not None
    # A learning goal's search (rollouts at the blocked location too) never slides, as in process.
    _reset(cell)
    learn = LearningOverride("hole_search_d030", weights=library["hole_search_d030"].dmp.weights_)
    search = _hole_search_executor(SkillSequence(plan_goal("pair:d030", library, learning=learn), library,
                                                 settings), cell)
    assert search._peg_outline is None
    # Without the parameter no search has it (the paper's tilt search).
    _reset(cell)
    search = _hole_search_executor(SkillSequence(plan_goal("pair:d030", library), library, _settings(cell)), cell)
    assert search._peg_outline is None


@pytest.mark.parametrize("text", ["1,2; 3,4", "1,2; 3; 5,6", "a,b; 1,2; 3,4", "1,2; 3,4; nan,5"])
def test_a_bad_peg_outline_parameter_is_named(text):
    with pytest.raises(ValueError, match="peg_outline_mm"):
        settings_from_parameters({"peg_outline_mm": text})
    assert settings_from_parameters({"peg_outline_mm": "  "}).peg_outline is None


def test_an_outline_written_as_the_parameter_reads_back_the_same():
    from peghole_dmp.executor_params import format_outline_mm, parse_outline_mm
    from peghole_sim_bridge.shapes import ShapeCatalogue

    for name in ("rect", "triangle", "star"):
        outline = ShapeCatalogue.from_yaml()[name].peg_outline
        np.testing.assert_allclose(parse_outline_mm(format_outline_mm(outline)), outline, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="peg_outline"):
        format_outline_mm(np.zeros((2, 2)))


def test_the_feedback_phase_names_the_slide_of_a_search_that_found_no_hole(cell, library):
    # 25 mm from the hole no tilt reaches it: the search's DMP ends with the peg on the plate,
    # then slides ("slide"), after the tilt ("search").
    rect = "15,10; -15,10; -15,-10; 15,-10"
    settings = settings_from_parameters({"tcp_xyz_m": cell.tcp_transform[:3, 3].tolist(), "peg_outline_mm": rect,
                                         "execution.search_sweep_distance": 0.006})  # as config/skill_executor.yaml
    cell.reset_offset_from_hole("rect", 5, np.radians(30.0), 0.025, start_height_m=0.004)
    seq = SkillSequence(plan_goal("pair:d030", library), library, settings)
    phases, search = [], None
    for _ in range(40000):
        t = cell.time
        out = seq.tick(t, cell.joint_positions(), cell.wrench(), t, t, t)
        if out is None or seq.done or seq.stage not in (None, "hole_search"):
            break
        if seq.stage == "hole_search" and seq.executor is not None:
            search = seq.executor
        if not phases or phases[-1] != seq.phase:
            phases.append(seq.phase)
        cell.command_joint_positions(*out)
        cell.step(2)
    assert phases[:3] == ["approach", "search", "slide"], phases
    assert search.sweep_samples > 0 and search.sweep_found is False


def _insertion_executor(seq, cell):
    """Tick ``seq`` until its insertion stage's executor is running; that executor."""
    for _ in range(40000):
        if seq.stage == "peg_insertion" and seq.executor is not None and seq.executor.running:
            return seq.executor
        t = cell.time
        out = seq.tick(t, cell.joint_positions(), cell.wrench(), t, t, t)
        assert out is not None and not seq.done, "the goal ended before its insertion"
        cell.command_joint_positions(*out)
        cell.step(2)
    raise AssertionError("no running insertion within 40000 ticks")


def test_the_outline_reaches_the_insertion_of_a_goal_that_learns_nothing_only(cell, library):
    from peghole_dmp.executor_params import parse_outline_mm
    from peghole_dmp.skill_sequence import LearningOverride

    rect = "15,10; -15,10; -15,-10; 15,-10"
    settings = settings_from_parameters({"tcp_xyz_m": cell.tcp_transform[:3, 3].tolist(), "peg_outline_mm": rect,
                                         "execution.corner_align_deg": 10.0})  # as config/skill_executor.yaml
    _reset(cell)
    insertion = _insertion_executor(SkillSequence(plan_goal("pair:d030", library), library, settings), cell)
    # This library's search leaves the peg on the plate (no corner in, no offset measured), but
    # the insertion has the outline to judge it by.
    np.testing.assert_allclose(insertion.peg_outline, parse_outline_mm(rect))
    assert insertion.corner_turned is False
    _reset(cell)
    learn = LearningOverride("hole_search_d030")
    insertion = _insertion_executor(SkillSequence(plan_goal("pair:d030", library, learning=learn), library,
                                                  settings), cell)
    assert insertion.peg_outline is None and insertion.corner_offset_deg is None  # no outline
