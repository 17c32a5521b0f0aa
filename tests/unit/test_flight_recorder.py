"""The skill-execution node's flight recorder: a ring of the last ticks and its summary."""
import numpy as np
import pytest

from peghole_dmp.flight_recorder import COLUMNS, STATE_CODES, FlightRecorder


def _fill(recorder, n, period=0.002, late_at=None, late_s=0.0, blind_at=(), force_at=None):
    t = 0.0
    for k in range(n):
        t += period + (late_s if k == late_at else 0.0)
        force = 60.0 if k == force_at else 10.0 + 0.01 * k
        recorder.record(t, np.full(6, 0.1 * k), t - 0.001, np.array([0.0, 0.0, force, 0.0, 0.0, 0.0]),
                        t - 0.0005, 0.0007, np.full(6, 0.001 * k), k in blind_at,
                        "contact" if k > 10 else "approach")
    return t


def test_the_ring_keeps_the_newest_rows_oldest_first():
    rec = FlightRecorder(capacity=50)
    t_end = _fill(rec, 120)
    snap = rec.snapshot()
    assert set(snap) == set(COLUMNS) and rec.count_ == 120
    assert snap["t"].shape == (50,) and snap["t"][-1] == pytest.approx(t_end)
    assert np.all(np.diff(snap["t"]) > 0)
    assert snap["q0"][0] == pytest.approx(0.1 * 70) and snap["cmd5"][-1] == pytest.approx(0.001 * 119)
    rec.clear()
    assert rec.count_ == 0 and rec.snapshot()["t"].shape == (0,) and rec.summary(1.0) == {"ticks": 0}


def test_the_summary_names_the_late_tick_the_blind_ticks_and_the_force_before_the_event():
    rec = FlightRecorder(capacity=1000)
    t_end = _fill(rec, 400, late_at=300, late_s=0.040, blind_at=(310, 311, 312), force_at=399)
    s = rec.summary(t_end)
    assert s["ticks"] in (230, 231)  # 0.5 s window at 2 ms, 0.040 s of it without ticks
    assert s["max_gap_ms"] == pytest.approx(42.0) and s["max_gap_end_ms"] == pytest.approx(198.0, abs=0.2)
    assert s["blind_ticks"] == 3
    assert s["max_q_age_ms"] == pytest.approx(1.0) and s["max_wrench_age_ms"] == pytest.approx(0.5)
    assert s["max_wrench_delivery_ms"] == pytest.approx(0.7)
    assert s["state"] == "contact" and s["states"] == ["contact"]
    assert s["force_n_before_ms"]["2"] == pytest.approx(10.0 + 3.98) and s["max_force_n"] == pytest.approx(60.0)
    assert s["max_command_step_rad"] == pytest.approx(0.001)
    # Only ticks at or before the event count.
    assert rec.summary(t_end - 0.1)["max_force_n"] < 60.0


def test_unknown_inputs_and_states_are_recorded_as_such():
    rec = FlightRecorder(capacity=4)
    rec.record(0.0, np.full(6, np.nan), None, np.full(6, np.nan), None, None, None, False, "no such")
    snap = rec.snapshot()
    assert np.isnan(snap["q_age"][0]) and np.isnan(snap["cmd0"][0])
    assert STATE_CODES[int(snap["state"][0])] == "none"
    with pytest.raises(ValueError, match="capacity"):
        FlightRecorder(capacity=1)
