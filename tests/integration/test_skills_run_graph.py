"""`peghole skills run --runner graph`: trials through the sim bridge and the skill-execution node
(real processes, real time, loopback only, a leased domain), one per direction here. The CLI runs
as its own process, as a user runs it; asserted: every trial ran to a result with a reason, the
figures are consistent, and no process is left behind."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def library(tiny_rect_library):
    return tiny_rect_library  # read only: skills run writes nothing into the library


def test_trials_on_the_node_graph_report_every_result(library):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([str(ROOT / ".venv" / "bin" / "peghole"), "skills", "run", "--library", str(library),
                           "--trials", "4", "--seed", "11", "--runner", "graph", "--json", "--quiet"],
                          capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["runner"] == "graph" and result["trials"] == 4
    assert 0 <= result["successes"] <= 4 and len(result["failures"]) == 4 - result["successes"]
    assert all(f["reason"] and f["reason"] != "done" for f in result["failures"])
    assert set(result["per_direction"]) == {"30", "120", "210", "300"}
    # The FT topic was read during the goals: every hole search presses with 10 N.
    assert result["max_force_n"] > 5.0
    # Every node process ended (stopped by PID by the CLI itself).
    leftover = subprocess.run(["pgrep", "-f", f"skill_executor.*{library}"], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", leftover.stdout


def test_auto_trials_start_the_classifier_and_record_its_choice(library):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([str(ROOT / ".venv" / "bin" / "peghole"), "skills", "run", "--library", str(library),
                           "--trials", "2", "--seed", "11", "--runner", "graph", "--auto", "--json", "--quiet"],
                          capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["goal"] == "auto" and result["trials"] == 2
    right, total = (int(x) for x in result["chosen_correct"].split("/"))
    assert total == 2 and 0 <= right <= 2
    hole_searches = {f"hole_search_d{d:03d}" for d in (30, 120, 210, 300)}
    for f in result["failures"]:  # a failed goal still says what the classifier chose (or that it chose nothing)
        assert f["skills"] == "auto" and (f["chosen_skill"] in hole_searches or f["chosen_skill"] == "")
    leftover = subprocess.run(["pgrep", "-f", f"classifier.*{library}"], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", leftover.stdout


def test_slide_gives_the_execution_node_the_shapes_outline_and_its_search_slides(library):
    # The triangle toward 30 degrees points a vertex at the hole: from this start the rectangle's
    # tilt leaves the whole peg on the plate (in process: the same start slides), so the goal's
    # feedback names the "slide" phase.
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([str(ROOT / ".venv" / "bin" / "peghole"), "skills", "run", "--library", str(library),
                           "--shape", "triangle", "--trials", "1", "--seed", "11", "--runner", "graph", "--slide",
                           "--json", "--quiet"], capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["slide"] is True and result["shape"] == "triangle"
    (row,) = result["rows"]
    assert row["search_slid"] is True and result["slid_searches"] == 1, row
    assert "slide" in row["max_force_by_phase_n"]
    log = (Path(result["logs"]) / "skill_executor.log").read_text()
    assert "hole search slides with a 3-vertex peg outline" in log


def test_auto_needs_the_graph_runner(library):
    proc = subprocess.run([str(ROOT / ".venv" / "bin" / "peghole"), "skills", "run", "--library", str(library),
                           "--trials", "1", "--auto"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode != 0 and "--auto needs --runner graph" in proc.stderr
