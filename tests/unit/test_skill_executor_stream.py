"""The skill-execution node's command thread (absolute deadlines, urgent ticks, idle) and its
parameters (config/skill_executor.yaml = the node's PARAMETERS = the skills' execution settings)."""
from __future__ import annotations

import threading
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import yaml

from peghole_dmp.command_stream import CommandStream
from peghole_dmp.execution import ExecutionConfig
from peghole_dmp.executor_params import EXECUTION_PREFIX, PARAMETERS, execution_overrides, settings_from_parameters

YAML = Path(__file__).resolve().parents[2] / "config" / "skill_executor.yaml"


# ----------------------------------------------------------------------------- parameters
def _yaml_parameters() -> dict:
    """The node's parameters from the YAML, nested maps flattened to dotted names (as rcl does)."""
    out = {}

    def flatten(prefix, mapping):
        for key, value in mapping.items():
            if isinstance(value, dict):
                flatten(f"{prefix}{key}.", value)
            else:
                out[f"{prefix}{key}"] = value

    flatten("", yaml.safe_load(YAML.read_text())["skill_executor"]["ros__parameters"])
    return out


def test_yaml_sets_every_parameter_with_the_node_defaults():
    params = {k: v for k, v in _yaml_parameters().items() if not k.startswith(EXECUTION_PREFIX)}
    assert set(params) == set(PARAMETERS)
    for name, value in params.items():
        default = PARAMETERS[name][0]
        assert type(value) is type(default), f"{name}: YAML {value!r} vs node default {default!r}"
        assert value == default, f"{name}: the YAML and the node's default disagree"
    assert execution_overrides(_yaml_parameters())  # every execution.<field> is a real field


def test_every_parameter_is_commented_in_the_yaml():
    lines = YAML.read_text().splitlines()
    names = list(PARAMETERS) + [k[len(EXECUTION_PREFIX):] for k in _yaml_parameters() if k.startswith(EXECUTION_PREFIX)]
    for name in names:
        index = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{name}:"))
        assert "#" in lines[index] or lines[index - 1].strip().startswith("#"), f"{name} is not documented"


def test_settings_are_the_skills_execution_settings_except_the_approach():
    """config/skill_executor.yaml runs the skills with peghole_learner.skills.execution_config()."""
    skills = pytest.importorskip("peghole_learner.skills")
    cell_module = pytest.importorskip("peghole_sim_bridge.cell")
    settings = settings_from_parameters(_yaml_parameters())
    ours, theirs = settings.config, skills.execution_config()
    differ = {"approach_speed", "approach_timeout", "approach_surface_z", "safety"}
    for f in fields(ExecutionConfig):
        if f.name in differ:
            continue
        a, b = getattr(ours, f.name), getattr(theirs, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f.name
        elif f.name == "gains":
            for g in fields(a):
                assert np.array_equal(np.asarray(getattr(a, g.name)), np.asarray(getattr(b, g.name))), f"gains.{g.name}"
        elif f.name == "joint_limits":
            for g in fields(a):
                assert np.array_equal(np.asarray(getattr(a, g.name)), np.asarray(getattr(b, g.name))), g.name
        else:
            assert a == b, f"{f.name}: {a!r} (skill_executor.yaml) vs {b!r} (execution_config)"
    for f in fields(type(ours.safety)):
        if f.name not in ("wrench_timeout", "joint_state_timeout"):  # receive-time watchdog: 100 ms
            assert getattr(ours.safety, f.name) == getattr(theirs.safety, f.name), f"safety.{f.name}"
    assert ours.approach_speed > theirs.approach_speed and ours.approach_timeout > theirs.approach_timeout
    # ... through free space: the node lands on the plate (its top at z = 0) at the skills' speed.
    assert theirs.approach_surface_z is None and ours.approach_surface_z == 0.0
    assert ours.approach_contact_speed == theirs.approach_speed and ours.approach_slow_distance > 0.0
    assert ours.safety.wrench_timeout == 0.1 and ours.safety.joint_state_timeout == 0.1
    assert np.allclose(settings.tcp, cell_module.Cell().tcp_transform)


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="command_rate_hz"):
        settings_from_parameters({"command_rate_hz": 333.0})  # 0.02 s is not a multiple of 1/333
    with pytest.raises(ValueError, match="tcp_xyz_m"):
        settings_from_parameters({"tcp_xyz_m": [0.0, 0.1]})
    with pytest.raises(ValueError, match="no settable field"):
        settings_from_parameters({"execution.no_such_field": 1.0})
    with pytest.raises(ValueError, match="no settable field"):
        settings_from_parameters({"execution.safety": 1.0})


# ----------------------------------------------------------------------------- the stream
def _until(predicate, timeout_s: float = 5.0, what: str = "the condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not reached within {timeout_s} s")
        time.sleep(0.001)


class _Recorder:
    def __init__(self, n_ticks: int | None = None):
        self.times: list[int] = []
        self.n_ticks = n_ticks
        self.done = threading.Event()

    def __call__(self, now_ns: int) -> bool:
        self.times.append(now_ns)
        if self.n_ticks is not None and len(self.times) >= self.n_ticks:
            self.done.set()
            return False
        return True


def test_ticks_at_the_rate_on_absolute_deadlines_and_idles_after_the_run():
    """Decided by the schedule's arithmetic, not by how late a loaded machine wakes the thread:
    with absolute deadlines the run lasts its 249 periods plus the deadlines it skipped (each
    overrun counts them), plus the last tick's lateness within its period; sleeping a period
    after each tick instead would add every tick's lateness (tens of ms over 249 ticks)."""
    rec = _Recorder(n_ticks=250)  # 0.5 s at 500 Hz
    stream = CommandStream(0.002, rec)
    stream.start()
    try:
        time.sleep(0.05)
        assert rec.times == []  # idle: no ticks before activation
        stream.activate()
        assert rec.done.wait(5.0)
        _until(lambda: not stream.active, what="the stream idle after its last tick")
        time.sleep(0.05)  # a chance for a tick after the run, which must not come
        assert not stream.active and len(rec.times) == 250  # nothing after the run ended
        t = np.array(rec.times) * 1e-9
        span = t[-1] - t[0]
        stats = stream.stats()
        assert stats["ticks"] == 250 and stats["urgent_ticks"] == 0
        # (The tolerances below zero, a period: the first tick runs a moment after the run's t0,
        # more than a moment on a loaded machine, and the others are timed from it.)
        assert np.all(t - t[0] >= 0.002 * np.arange(250) - 0.002)  # no tick before its deadline
        # The last tick's lateness past its deadline t0 + (249 + skipped) periods: under a period.
        residue = span - (249 + stats["skipped_deadlines"]) * 0.002
        assert -0.002 <= residue < 0.002, (residue, stats)
        # The rate is the ticks over their span: never above the command rate.
        assert stats["rate_hz"] == pytest.approx(249 / span, rel=1e-3) and stats["rate_hz"] < 500.0 * 1.001
    finally:
        assert stream.shutdown(2.0)


def test_wake_runs_an_urgent_tick_at_once_and_rephases():
    """wake() ticks before the next deadline (an urgent tick; one the deadline beats is an
    ordinary tick), and the schedule then runs from the urgent tick on.

    Decided by the stream's own bookkeeping, not by a latency bound on the wall clock: each tick
    records the urgent count at its start, and the wake is sent just after a tick (a whole
    period before the next deadline), again if a loaded machine let the deadline come first.
    """
    times: list[int] = []
    urgent_seen: list[int] = []
    stream = None

    def tick(now_ns):
        times.append(now_ns)
        urgent_seen.append(stream.urgent_ticks)  # counted before the tick runs
        return True

    stream = CommandStream(0.010, tick)  # 10 ms period: an urgent tick is easy to tell apart
    stream.start()
    try:
        stream.activate()
        _until(lambda: len(times) >= 3, what="3 ticks")
        for _attempt in range(5):
            n = len(times)
            _until(lambda: len(times) > n, what="a tick")  # just after a tick: the deadline is a period away
            before = len(times)
            woke = time.monotonic_ns()
            stream.wake()
            # Two ticks: a wake that lands while a tick runs is taken by the next wait at once.
            _until(lambda: len(times) > before + 1, what="two ticks after the wake")
            if stream.stats()["urgent_ticks"]:
                break
        assert stream.stats()["urgent_ticks"] == 1
        urgent = urgent_seen.index(1)  # the urgent tick
        # The first tick after the wake (the second when the wake came during a tick) ...
        assert urgent in (before, before + 1) and times[urgent] >= woke, (urgent, before)
        # ... at once: before the old schedule's next deadline, at most a period after the last tick.
        assert times[urgent] - times[urgent - 1] < 10_000_000
        _until(lambda: len(times) >= urgent + 5, what="4 ticks after the urgent one")
        # Re-phased: tick k after the urgent one is due at urgent + k periods and never runs before
        # it (the old schedule's next deadline came sooner). A tick the OS wakes late is followed by
        # an on-time one, so the gap between two ticks can be short; the deadlines cannot.
        after = (np.array(times[urgent:]) - times[urgent]) * 1e-6
        assert np.all(after[1:] >= 10.0 * np.arange(1, len(after)) - 0.5), after
        assert stream.stats()["urgent_ticks"] == 1 and urgent_seen[-1] == 1
    finally:
        assert stream.shutdown(2.0)


def test_late_wake_ups_are_stalls_starved_or_busy_beside_the_overruns():
    """A wake-up later than stall_s is a stall: "starved" when the process hardly ran meanwhile
    (here the tick sleeps: nothing of the process runs), "busy" when the process ran (here the
    tick spins: its own work held the thread); a short delay is only an overrun."""
    stall_s = 0.1

    def spin(seconds):  # CPU time of this process, not wall time
        end = time.process_time() + seconds
        while time.process_time() < end:
            pass

    blocks = {3: lambda: time.sleep(0.03), 6: lambda: time.sleep(1.5 * stall_s), 9: lambda: spin(1.5 * stall_s)}
    ticks = []

    def tick(now_ns):
        ticks.append(now_ns)
        blocks.get(len(ticks), lambda: None)()
        return len(ticks) < 12

    stream = CommandStream(0.002, tick, stall_s=stall_s)
    stream.start()
    try:
        stream.activate()
        deadline = time.monotonic() + 5.0
        while stream.active and time.monotonic() < deadline:
            time.sleep(0.01)
        stats = stream.stats()
        assert len(ticks) == 12
        # (>= rather than ==: a loaded machine may add a late wake-up of its own.)
        assert stats["stalls"] >= 1, stats  # after the sleep
        assert stats["busy_stalls"] >= 1, stats  # after the spin
        # Each block skips about its length in periods (14 + 74 + 74; a period less at each edge).
        assert stats["overruns"] >= 3 and stats["skipped_deadlines"] >= 14 + 2 * 74 - 3, stats
    finally:
        assert stream.shutdown(2.0)


def test_a_stall_limit_within_a_period_is_refused():
    with pytest.raises(ValueError, match="stall_s"):
        CommandStream(0.01, lambda _now: False, stall_s=0.005)


def test_a_failing_tick_stops_the_stream_and_is_reported():
    errors = []

    def tick(now_ns):
        raise RuntimeError("boom")

    stream = CommandStream(0.002, tick, on_error=errors.append)
    stream.start()
    try:
        stream.activate()
        # on_error runs on the stream's thread before it counts the tick and goes idle: wait for both.
        _until(lambda: errors and not stream.active, timeout_s=5.0, what="the error reported, the stream idle")
        time.sleep(0.02)  # a chance for another tick, which must not come
        assert "boom" in errors[0] and len(errors) == 1 and not stream.active and stream.ticks == 1
    finally:
        assert stream.shutdown(2.0)


def test_custom_wait_and_idle_hooks():
    """The node's input wait: an early return without urgency waits again; True ticks now.

    Decided by counts, not by sleeps of fixed length (a loaded machine stretches those): an
    input wakes the wait every 0.5 ms, twenty times per 10 ms period, yet only the deadlines
    tick; a wait that returns True ticks at once, as an urgent tick.
    """
    calls = {"wait": 0, "idle": 0}
    urgent_at = {"n": None}
    rec = _Recorder()

    def wait(timeout_s):
        calls["wait"] += 1
        time.sleep(min(timeout_s, 0.0005))  # "an input arrived" every 0.5 ms
        if urgent_at["n"] is not None and calls["wait"] == urgent_at["n"]:
            return True
        return False

    def idle():
        calls["idle"] += 1

    stream = CommandStream(0.010, rec, wait=wait, on_idle=idle, idle_period_s=0.01)
    stream.start()
    try:
        _until(lambda: calls["idle"] >= 3, what="3 idle polls")
        assert rec.times == [] and calls["wait"] == 0  # idle: no waits, no ticks
        stream.activate()
        _until(lambda: len(rec.times) >= 6, what="6 ticks")
        waits, ticks = calls["wait"], len(rec.times)
        assert waits >= 3 * ticks, (waits, ticks)  # the early wake-ups did not tick
        assert stream.stats()["urgent_ticks"] == 0
        # A True return ticks at once (urgent) unless the deadline came first (then an ordinary
        # tick): try until one lands between deadlines, as nearly every one does.
        for _attempt in range(5):
            urgent_at["n"] = calls["wait"] + 2
            _until(lambda: calls["wait"] > urgent_at["n"], what="the urgent wait")
            if stream.stats()["urgent_ticks"]:
                break
        assert stream.stats()["urgent_ticks"] == 1
    finally:
        assert stream.shutdown(2.0)
