"""`peghole learn --runner graph --process auto`: Algorithm 1 on the node graph. The sim bridge,
the skill-execution node, the classifier node and the learner node run as real processes (real
time, loopback only, a leased domain): a probe episode, the classifier's decision on its search
reaction, then iPoWER or gPoWER episodes of the chosen skill. Asserted: the decision follows the
classification (familiar: improve that skill; unfamiliar: generalise from it); the run ends with
its record, checkpoint and a new library version if a rollout reached the target; every episode was scored; the learner logged its
progress; no process is left behind."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from peghole_learner.library import SkillLibrary

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def library(tiny_rect_library, tmp_path):
    return Path(shutil.copytree(tiny_rect_library, tmp_path / "library"))  # the run writes a new version


def test_algorithm1_on_the_graph_probes_classifies_and_learns_the_chosen_skill(library, tmp_path):
    lib = SkillLibrary.load(library)
    candidates = {s.skill_id for s in lib.of_type("hole_search")
                  if f"peg_insertion_{s.skill_id.split('_')[-1]}" in lib.skills}
    run = tmp_path / "run"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([str(ROOT / ".venv" / "bin" / "peghole"), "learn", "--runner", "graph", "--library",
                           str(library), "--process", "auto", "--direction", "30", "--iterations", "2", "--rollouts", "1",
                           "--evaluate-every", "1", "--seed", "4", "--out", str(run), "--json"],
                          capture_output=True, text=True, timeout=900, env=env, cwd=ROOT)
    assert proc.returncode in (0, 1), proc.stderr[-4000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["ok"] and summary["runner"] == "graph" and summary["iterations"] == 2
    record = json.loads((run / "run.json").read_text())
    assert record["status"] == "done" and record["runner"] == "graph" and len(record["history"]) == 2
    # A new library version only if a rollout of the run reached the target (the commit gate,
    # min_successes_to_commit 1); else the library is as it was and the record says why.
    reached = sum(int(h["rollout_reached"] or 0) + int(bool(h["reached_target"]) and h["iteration"] >= 1)
                  for h in record["history"])
    assert record["rollouts_reached"] == reached and record["committed"] == (reached >= 1)
    committed = record["committed"]
    assert summary["library_version"] == SkillLibrary.load(library).version == lib.version + int(committed)
    assert bool(record["refusal"]) == (not committed)
    # Algorithm 1: the decision is the classifier's, on the probe's search reaction.
    c = record["classification"]
    assert c == json.loads((run / "probe.json").read_text())
    assert c["classifications_in_search"] > 0 and c["skill_id"] in candidates
    # The skill is the most likely of the direction the probe's search ran (the "auto" goal's
    # chosen skill); the most likely of all when another direction's explains it better.
    assert c["searched_skill"] in candidates and c["most_likely_skill"] in candidates
    same = {s for s in candidates if lib[s].direction_deg == lib[c["searched_skill"]].direction_deg}
    assert c["skill_id"] in same
    assert c["log_likelihood"] == max(c["log_likelihoods"][s] for s in same)
    assert c["log_likelihoods"][c["most_likely_skill"]] == max(c["log_likelihoods"].values())
    if c["familiar"]:
        assert c["skill_id"] == c["most_likely_skill"]
    assert record["decision"] == ("improve" if c["familiar"] else "generalise") == c["process"]
    assert record["from_skill"] == c["skill_id"] == summary["classification"]["skill_id"]
    if not committed:
        assert record["skill"] is None and "not committed" in record["refusal"]
    elif c["familiar"]:
        assert record["skill"] == c["skill_id"]
    else:
        assert record["skill"].startswith(c["skill_id"] + "_g") and record["skill"] in SkillLibrary.load(library).skills
    for h in record["history"]:  # one evaluation + one exploration episode per iteration, each scored
        assert h["expected_return"] is not None and 0.0 < h["expected_return"] <= 1.0
        assert 0.0 < h["rollout_return_mean"] <= 1.0
    assert (run / "checkpoint" / "state.json").exists()
    # The learner logged every iteration (its progress topic carries the same metrics).
    assert "iteration 0" in proc.stderr and "iteration 1" in proc.stderr and "Algorithm 1" in proc.stderr
    leftover = subprocess.run(["pgrep", "-f", f"learner.*{run}"], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", leftover.stdout
