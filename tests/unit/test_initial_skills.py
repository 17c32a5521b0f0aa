"""The initial motor skills end to end in process: teach, cluster, fit, self-reproduce, train the
HMMs, write the library; run it; classify held-out reactions. One small module fixture (about a
minute on one core): 3 demonstrations per direction, 1 self-reproduction per cluster."""
from __future__ import annotations

import json

import numpy as np
import pytest

from peghole_learner.classify_eval import EvalConfig, evaluate
from peghole_learner.imitation import N_WEIGHTS
from peghole_learner.library import SkillLibrary
from peghole_learner.skills import learn_initial_skills
from peghole_learner.skills_cli import pair_for_direction, run_trials, teach_demonstrations


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    demos = teach_demonstrations("rect", 3, seed=4, quiet=True)
    out = tmp_path_factory.mktemp("lib")
    report = learn_initial_skills(demos, out, seed=0, self_reproductions=1)
    return demos, out, report


def test_the_library_holds_the_eight_skills_with_dmp_hmm_target_length(learned):
    _demos, out, report = learned
    library = SkillLibrary.load(out)
    assert len(library) == 8
    for skill_type, dims in (("hole_search", 3), ("peg_insertion", 6)):
        skills = library.of_type(skill_type)
        assert len(skills) == 4
        for skill in skills:
            assert skill.hmm is not None and skill.hmm.n_features == 6
            assert skill.dmp.n_dims == dims and skill.target.shape == (dims,)
            assert skill.length >= skill.dmp.n_steps_
    assert sorted(s.direction_deg for s in library.of_type("hole_search")) == [30.0, 120.0, 210.0, 300.0]
    assert (out / "training" / "hole_search_d030" / "reactions.npz").exists()


def test_report_figures_are_in_range(learned):
    _demos, _out, report = learned
    assert 0.25 <= report["cluster_purity"] <= 1.0
    for entry in report["skills"].values():
        assert 0.0 <= entry["dmp_reproduction_max_percent"] <= entry["dmp_reproduction_max_percent_unsmoothed"] + 1e-9
        assert entry["hmm_states"] == min(entry["hmm_bic_curve"], key=lambda c: (c["bic"], c["n_states"]))["n_states"]
        ok, total = map(int, entry["self_reproduction_successes"].split("/"))
        assert 0 <= ok <= total == 1
    json.dumps(report)


def test_every_dmp_reproduces_its_average_within_one_percent(learned):
    # Issue 3's goal for both skill types; the insertions need N_WEIGHTS' 80 basis functions
    # (with the searches' 30 their force axes stay at 2-3 %).
    _demos, out, report = learned
    assert report["dmp_weights"] == N_WEIGHTS
    library = SkillLibrary.load(out)
    for sid, entry in report["skills"].items():
        assert library[sid].dmp.n_weights == N_WEIGHTS[library[sid].skill_type]
        assert entry["dmp_reproduction_max_percent"] < 1.0, (sid, entry)


@pytest.mark.parametrize("n_weights, message", [
    ({"peg_insertion": 80, "tilt": 30}, "unknown skill types"),
    ({"peg_insertion": 1}, r"n_weights\['peg_insertion'\] must be an integer >= 2"),
    (2.5, r"must be an integer >= 2, got 2.5"),
])
def test_impossible_basis_counts_are_refused_before_any_work(n_weights, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        learn_initial_skills([], tmp_path, n_weights=n_weights)
    assert not any(tmp_path.iterdir())


def test_run_trials_reports_every_trial_and_stays_within_the_gap(learned):
    _demos, out, _report = learned
    library = SkillLibrary.load(out)
    result = run_trials(library, "rect", 4, seed=11, quiet=True)
    assert result["trials"] == 4 and 0 <= result["successes"] <= 4
    assert len(result["failures"]) == 4 - result["successes"]
    assert all(f["reason"] for f in result["failures"])
    assert result["max_penetration_mm"] <= 0.1
    assert set(result["per_direction"]) == {"30", "120", "210", "300"}
    # The run records how it executed the skills (the execution settings, plain JSON).
    recorded = json.loads(json.dumps(result["execution_config"]))
    assert recorded["rim_rock_deg"] == 3.5 and recorded["safety"]["max_moment"] == 6.0
    assert recorded["deep_rotational_stiffness"] == [6.0, 6.0, 0.05]


def test_run_trials_slides_the_search_only_when_asked(learned):
    # The triangle toward 30 degrees points a vertex at the hole: from this start the rectangle's
    # tilt leaves the whole peg on the plate, so with the outline the search slides sideways.
    library = SkillLibrary.load(learned[1])
    tilt = run_trials(library, "triangle", 1, seed=11, quiet=True)
    assert tilt["slide"] is False and tilt["slid_searches"] == 0
    (row,) = tilt["rows"]
    assert not row["success"] and row["search_slid_samples"] == 0 and row["search_slide_found"] is None
    slid = run_trials(library, "triangle", 1, seed=11, quiet=True, slide=True)
    assert slid["slide"] is True and slid["slid_searches"] == 1
    (row,) = slid["rows"]  # the slide found the hole or not; either way it is reported
    assert row["search_slid_samples"] > 0 and row["search_slide_found"] in (True, False)
    assert row["search_steps"] > tilt["rows"][0]["search_steps"]  # the slid samples count as the search's


def test_pair_for_direction_takes_the_nearest_direction(learned):
    library = SkillLibrary.load(learned[1])
    search, insertion = pair_for_direction(library, 295.0)
    assert search.skill_id == "hole_search_d300" and insertion.skill_id == "peg_insertion_d300"


def test_classify_eval_figures_are_fractions(learned):
    demos, out, _report = learned
    library = SkillLibrary.load(out)
    clean = [d for d in demos if d.success and not d.retried]
    result = evaluate(library, clean[:4], [], EvalConfig())
    assert 0.0 <= result["direction_accuracy"] <= 1.0 and 0.0 <= result["familiar_rate"] <= 1.0
    assert result["unfamiliar_rate"] is None
    assert all(r["latency_samples"] >= 0 for r in result["rows"])


def test_the_robot_presses_flat_and_its_hole_search_hmms_learned_that_contact(learned):
    # The skills press the peg flat for contact_settle after contact; the HMMs' training
    # reactions start PRE_CONTACT_SAMPLES before that contact (the window the classifier sees).
    from peghole_learner.classify_eval import evaluate_robot, robot_first_contacts
    from peghole_learner.skills import PRE_CONTACT_SAMPLES, execution_config

    _demos, out, _report = learned
    settle = int(round(execution_config().contact_settle / 0.02))
    assert settle >= 15
    with np.load(out / "training" / "hole_search_d030" / "reactions.npz") as z:
        first = z[z.files[0]]
    assert np.all(np.abs(first[:PRE_CONTACT_SAMPLES - 1, 2]) < 3.0)  # free air ...
    assert first[PRE_CONTACT_SAMPLES, 2] >= 3.0  # ... then the contact
    contacts = robot_first_contacts("rect", 2, seed=11)
    assert [c["direction_deg"] for c in contacts] == [30.0, 120.0]
    for c in contacts:
        pressed = c["wrench"][c["contact"] + settle - 5:c["contact"] + settle, 2]
        assert abs(pressed.mean() - 10.0) < 1.5  # the press force, held through the settle
    result = evaluate_robot(SkillLibrary.load(out), contacts, contacts[:1], dwell_samples=15)
    assert result["contacts"] == 2 and result["unfamiliar_contacts"] == 1
    assert 0.0 <= result["direction_accuracy"] <= 1.0 and 0.0 <= result["unfamiliar_rate"] <= 1.0
    # Every contact's decision (familiar ones first), consistent with the rates.
    rows = result["rows"]
    assert len(rows) == 3 and result["familiar_rate"] == round(sum(r["familiar"] for r in rows[:2]) / 2, 4)
    # A threshold above every margin (the margin is best skill - TM, before delta) rejects them all.
    from peghole_learner.classify_eval import EvalConfig

    strict = evaluate_robot(SkillLibrary.load(out), contacts, contacts[:1], dwell_samples=15,
                            config=EvalConfig(delta=max(r["margin"] for r in rows) + 10.0))
    assert strict["familiar_rate"] == 0.0 and strict["unfamiliar_rate"] == 1.0
    assert [r["margin"] for r in strict["rows"]] == [r["margin"] for r in rows]


def test_demo_self_learning_part_classifies_learns_and_versions_the_library(learned, tmp_path):
    # The last part of `peghole demo` on this library, with tiny budgets: it must classify the
    # two reactions, run Algorithm 1 twice, and save each change as a new library version.
    import shutil

    from peghole_learner.demo_learning import classify_reaction, self_learning_part

    _demos, out, _report = learned
    lib_dir = tmp_path / "lib"
    shutil.copytree(out, lib_dir)
    version = SkillLibrary.load(lib_dir).version
    lines: list = []
    result = self_learning_part(lib_dir, seed=3, lines=lines, say=lambda _msg: None, improve_iterations=2,
                                generalise_iterations=2, trials=1)
    library = SkillLibrary.load(lib_dir)
    # Each case is a new library version if a rollout of its run reached the target (the gate).
    committed = [result[case]["learning"]["committed"] for case in ("rect", "star")]
    assert library.version == version + sum(committed)
    for case in ("rect", "star"):
        r = result[case]
        assert r["classification"]["decision"] in ("familiar", "unfamiliar")
        # The skill chosen is of the direction searched (30 degrees), whatever HMM explained it best.
        assert library[r["classification"]["best_skill"]].direction_deg == 30.0
        assert r["learning"]["process"] == ("improve" if r["classification"]["decision"] == "familiar" else "generalise")
        assert r["learning"]["committed"] == (r["learning"]["rollouts_reached"] >= 1)
        assert (r["learning"]["skill"] in library.skills) == r["learning"]["committed"]
        assert r["learning"]["iterations"] == 2
        for phase in ("before", "after"):
            # A failed run of this tiny library's skills scores ~0 (eq. 8 terms near their floor).
            assert r[phase]["trials"] == 1 and 0.0 <= r[phase]["return"] <= 1.0
            assert 0.0 <= r[phase]["return_rows_mean"] <= 1.0 and "hold" in r[phase]["return_definition"]
            assert r[phase]["successes"] in (0, 1) and r[phase]["steps"] > 0
    assert any(line.startswith("| rect |") for line in lines) and any(line.startswith("| star |") for line in lines)
    with pytest.raises(ValueError, match="no wrench sample"):
        classify_reaction(library, np.full((5, 6), np.nan))
