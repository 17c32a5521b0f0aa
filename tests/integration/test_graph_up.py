"""`peghole graph up`: starts the profile's nodes, prefixes their logs, stops all cleanly, and
stops everything when one node dies."""
from __future__ import annotations

import io

import numpy as np

from peghole_classifier.library_io import save_hmm_library
from peghole_classifier.synthetic import random_skill_hmm
from peghole_learner.bringup import graph_up


def _library(path):
    rng = np.random.default_rng(0)
    save_hmm_library([random_skill_hmm(rng, f"skill_{k}", n_states=3) for k in range(2)], path)
    return path


def test_sim_profile_runs_both_nodes_and_stops_them_cleanly(tmp_path):
    out = io.StringIO()
    summary = graph_up("sim", str(_library(tmp_path / "lib")), duration=6.0, out=out, log_root=tmp_path / "logs")
    text = out.getvalue()
    assert summary["ok"] and summary["nodes"] == ["sim_bridge", "classifier"]
    assert summary["exit_codes"] == {"classifier": 0, "sim_bridge": 0}
    assert "[sim_bridge  ]" in text and "[classifier  ]" in text
    assert "classifying 2 skills" in text
    assert sorted(p.name for p in (tmp_path / "logs").glob("*/*.log")) == ["classifier.log", "sim_bridge.log"]


def test_realtime_priority_reaches_every_node(tmp_path):
    """Each node applies the priority or says why it may not (no CAP_SYS_NICE): never silent."""
    out = io.StringIO()
    summary = graph_up("sim", str(_library(tmp_path / "lib")), duration=6.0, out=out, realtime_priority=7,
                       log_root=tmp_path / "logs")
    assert summary["ok"] and summary["realtime_priority"] == 7
    lines = out.getvalue().splitlines()
    for name in ("sim_bridge", "classifier"):
        own = [line for line in lines if line.startswith(f"[{name:<12}]")]
        assert any("SCHED_FIFO priority 7" in line or "SCHED_FIFO not" in line for line in own), (name, own)


def test_impossible_priority_is_refused_before_anything_starts(tmp_path):
    for bad in (-1, 100, 2.5, True):
        try:
            graph_up("sim", str(_library(tmp_path / "lib")), duration=1.0, out=io.StringIO(), realtime_priority=bad,
                     log_root=tmp_path / "logs")
        except ValueError as exc:
            assert "realtime_priority" in str(exc)
        else:
            raise AssertionError(f"realtime_priority={bad!r} accepted")


def test_a_dying_node_stops_the_graph_and_is_named(tmp_path):
    lib = _library(tmp_path / "lib")
    (lib / "hmm_library.json").write_text("{ corrupt")
    out = io.StringIO()
    summary = graph_up("sim", str(lib), duration=30.0, out=out, log_root=tmp_path / "logs")
    assert not summary["ok"] and summary["died"] == "classifier"
    assert summary["exit_codes"]["sim_bridge"] == 0  # stopped cleanly by the supervisor
    assert "corrupt JSON" in out.getvalue() or "classifier:" in out.getvalue()
