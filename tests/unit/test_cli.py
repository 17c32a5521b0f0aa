"""The `peghole` command line: help a new user can follow, JSON figures, clear errors."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

PEGHOLE = Path(sys.executable).parent / "peghole"


def run(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(PEGHOLE), *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args", [["--help"], ["sim", "--help"], ["sim", "teach", "--help"], ["bench", "--help"],
                                  ["bench", "sim", "--help"], ["bench", "bridge", "--help"], ["demo", "--help"],
                                  ["graph", "up", "--help"], ["bench", "classifier", "--help"], ["demos", "--help"],
                                  ["learn", "--help"]])
def test_every_command_has_help(args):
    out = run(*args)
    assert out.returncode == 0, out.stderr
    assert "usage: peghole" in out.stdout


def test_sim_teach_prints_the_issue_figures_as_json():
    out = run("sim", "teach", "--shape", "rect", "--trials", "1", "--seed", "7", "--json")
    assert out.returncode in (0, 1), out.stderr
    doc = json.loads(out.stdout)
    for key in ("shape", "trials", "successes", "max_penetration_mm", "realtime_factor", "success_criterion", "seed"):
        assert key in doc
    assert doc["shape"] == "rect" and doc["trials"] == 1
    assert 0 <= doc["successes"] <= 1
    assert doc["max_penetration_mm"] <= 0.1 + 1e-9 or doc["failures"]
    assert doc["realtime_factor"] > 1.0  # in process, faster than real time


@pytest.mark.parametrize("args,needle", [
    (["sim", "teach", "--shape", "octagon", "--trials", "1"], "unknown shape"),
    (["sim", "teach", "--trials", "0"], "--trials"),
    (["sim", "teach", "--seed", "-3", "--trials", "1"], "--seed"),
    (["learn", "--library", "LIB", "--process", "auto", "--out", "RUN"], "--runner graph"),
    (["learn", "--library", "LIB", "--process", "auto", "--runner", "graph", "--skill", "hole_search_d030",
      "--out", "RUN"], "leave out --skill"),
    (["learn", "--library", "LIB", "--out", "RUN"], "--skill is required"),
    (["skills", "learn", "--teach", "1", "--out", "LIB", "--insertion-weights", "1"], "--insertion-weights must be"),
])
def test_bad_arguments_give_a_clear_error(args, needle):
    out = run(*args)
    assert out.returncode == 2
    assert needle in out.stderr
    assert "Traceback" not in out.stderr
