"""`peghole bench graph` end to end on a short run: every figure is measured and plausible.

The goals of the figures (p99 < 5 ms, 500 Hz within 1 %, ...) belong to the benchmark's own
output on a quiet machine, not to a timed test; this checks that the benchmark runs, measures
what its definitions say, and cleans up after itself.
"""
from __future__ import annotations

import math

from peghole_learner.bench_graph import bench_graph
from peghole_sim_bridge.ros_processes import fastdds_shm_files


def test_bench_graph_measures_every_figure_on_a_short_run(tiny_rect_library):
    shm_before = set(fastdds_shm_files())
    # Goals are sent until the duration is over; one that runs takes ~20 s, one stopped at its first
    # contact ~5 s. 14 s leaves room for two such stops before one that runs (a fresh-clone run with
    # 8 s: a 53 N force-limit stop at contact, then a 101 ms stale joint state, both at 0 steps).
    result = bench_graph(tiny_rect_library, duration=14.0, skill_id="pair:d030", realtime_priority=0)
    p50, p99 = result["wrench_to_classification_ms_p50"], result["wrench_to_classification_ms_p99"]
    assert 0.0 < p50 <= p99 < 1000.0, (p50, p99)
    assert abs(result["classification_hz"] - 50.0) < 5.0, result["classification_hz"]
    # Normal scheduling on a shared machine misses deadlines (measured 444.6 Hz in a fresh-clone run):
    # the rate is measured, its goal is the benchmark's own; here only a plausible figure.
    assert 250.0 < result["setpoint_hz"] <= 505.0, result["setpoint_hz"]
    assert 0.0 <= result["setpoint_jitter_ms_p99"] <= result["setpoint_jitter_ms_max"]
    assert result["dropped"] == sum(v for v in result["dropped_detail"].values() if v)
    # Every goal reports its outcome, a failed one its reason. Not every goal has to succeed: under
    # normal scheduling on a loaded machine a goal can stop at the first contact (fresh-clone runs:
    # 0 steps, then the next goal ran), and the skills' success is the insertion tests' business.
    assert result["goals"], "the benchmark sent no goal"
    assert all(g["goal"] == "pair:d030" and g["steps"] >= 0 and (g["success"] or g["reason"])
               for g in result["goals"]), result["goals"]
    assert any(g["steps"] > 0 for g in result["goals"]), result["goals"]  # the graph did execute a skill
    assert all(g["chosen_skill"] == "" for g in result["goals"])  # only "auto" goals name a choice
    assert result["client_receive_threads_fifo"] == []  # realtime_priority 0: nothing promoted
    assert "normal priority" in result["definitions"]["wrench_to_classification_ms"]
    reported = result["executor_reported"]
    assert all(reported[k] is not None for k in ("stream_rate_hz", "stream_stalls", "stream_busy_stalls")), reported
    for name in ("sim_bridge", "classifier", "skill_executor"):
        figures = result["nodes"][name]
        assert 0.0 < figures["cpu_percent"] < 200.0 and figures["rss_mb"] > 20.0, (name, figures)
    assert set(result["targets"]) == {
        "wrench_to_classification_p99_below_5_ms", "classification_hz_within_1_percent_of_50",
        "setpoint_hz_within_1_percent_of_500", "setpoint_jitter_p99_below_2_ms", "no_dropped_messages"}
    assert result["ok"] == all(result["targets"].values())
    assert all(isinstance(v, str) and v for v in result["definitions"].values())
    assert not math.isnan(result["duration_s"]) and result["duration_s"] >= 8.0
    assert set(fastdds_shm_files()) <= shm_before, "the benchmark left shared memory behind"
