"""Safety monitor: each limit trips, with a reason, and the stop latches until reset."""
from __future__ import annotations

import numpy as np
import pytest

from peghole_dmp.safety import SafetyLimits, SafetyMonitor

Q = np.array([0.0, -1.3, 1.6, -1.87, -1.57, 0.0])
W = np.zeros(6)
TCP = np.array([0.3, 0.0, 0.05])


def _inputs(monitor, t=0.0, q=Q, wrench=W, q_stamp=None, wrench_stamp=None, tcp=TCP):
    return monitor.check_inputs(t, q, wrench, q_stamp, wrench_stamp, tcp)


@pytest.mark.parametrize(
    "change, expected",
    [
        (dict(wrench=np.array([0.0, 0.0, 41.0, 0.0, 0.0, 0.0])), "force limit"),
        (dict(wrench=np.array([30.0, 30.0, 0.0, 0.0, 0.0, 0.0])), "force limit"),
        (dict(wrench=np.array([0.0, 0.0, 0.0, 2.5, 2.5, 0.0])), "moment limit"),
        (dict(wrench=np.array([0.0, np.nan, 0.0, 0.0, 0.0, 0.0])), "non-finite wrench"),
        (dict(wrench=np.array([0.0, 0.0, np.inf, 0.0, 0.0, 0.0])), "non-finite wrench"),
        (dict(q=np.array([0.0, -1.3, np.nan, -1.87, -1.57, 0.0])), "non-finite joint"),
        (dict(q=np.array([0.0, -1.3, 1.6, -1.87, -1.57, 6.27])), "outside"),
        (dict(t=1.0, wrench_stamp=0.95), "stale wrench"),
        (dict(t=1.0, q_stamp=0.9), "stale joint state"),
        (dict(tcp=np.array([0.3, 0.0, 0.5])), "workspace"),
        (dict(tcp=np.array([0.3, np.nan, 0.05])), "workspace"),
        (dict(t=float("nan")), "non-finite time"),
    ],
)
def test_each_input_limit_trips_and_latches(change, expected):
    monitor = SafetyMonitor()
    assert _inputs(monitor) == (True, "")
    ok, reason = _inputs(monitor, **{"t": 0.002, **change})
    assert not ok and expected in reason
    assert monitor.tripped
    # latched: even perfectly good inputs keep the stop, with the first reason
    assert _inputs(monitor, t=0.004) == (False, reason)
    assert monitor.check_command(0.004, Q, Q, Q) == (False, reason)
    monitor.reset()
    assert _inputs(monitor, t=0.006) == (True, "")


def test_limits_are_inclusive_below_and_fresh_inputs_pass():
    monitor = SafetyMonitor(SafetyLimits(max_force=40.0))
    assert _inputs(monitor, wrench=np.array([0.0, 0.0, 39.9, 0.0, 0.0, 2.9]))[0]
    assert _inputs(monitor, t=1.0, q_stamp=0.99, wrench_stamp=0.99)[0]


def test_time_running_backwards_trips():
    monitor = SafetyMonitor()
    assert _inputs(monitor, t=1.0)[0]
    ok, reason = _inputs(monitor, t=0.5)
    assert not ok and "backwards" in reason


@pytest.mark.parametrize(
    "command, previous, measured, tcp, expected",
    [
        (Q + np.array([0, 0, 0, 0, 0, 0.02]), Q, Q, None, "joint step"),
        (Q + 0.01, Q + 0.01, Q - 0.05, None, "following error"),
        (np.array([0.0, -1.3, 1.6, -1.87, -1.57, -6.26]), np.array([0.0, -1.3, 1.6, -1.87, -1.57, -6.26]), Q * 0 + np.array([0.0, -1.3, 1.6, -1.87, -1.57, -6.26]), None, "outside"),
        (Q, Q, Q, np.array([0.05, 0.0, 0.05]), "workspace"),
        (np.full(6, np.nan), Q, Q, None, "non-finite joint command"),
    ],
)
def test_each_command_limit_trips(command, previous, measured, tcp, expected):
    monitor = SafetyMonitor()
    ok, reason = monitor.check_command(0.0, command, previous, measured, tcp)
    assert not ok and expected in reason and monitor.tripped


def test_external_trip_keeps_the_first_reason():
    monitor = SafetyMonitor()
    monitor.trip("IK: out of reach", 0.1)
    monitor.trip("later", 0.2)
    assert monitor.reason == "IK: out of reach" and monitor.trip_time == 0.1


def test_limits_from_dict_and_validation():
    limits = SafetyLimits.from_dict({"max_force": 30.0, "workspace_min": [0.0, -0.1, -0.1]})
    assert limits.max_force == 30.0 and limits.workspace_min == (0.0, -0.1, -0.1)
    with pytest.raises(ValueError, match="unknown safety settings"):
        SafetyLimits.from_dict({"max_forse": 30.0})
    with pytest.raises(ValueError, match="max_force"):
        SafetyLimits(max_force=-1.0)
    with pytest.raises(ValueError, match="workspace_min"):
        SafetyLimits(workspace_min=(1.0, 0.0, 0.0), workspace_max=(0.5, 1.0, 1.0))
    with pytest.raises(ValueError, match=r"\(6,\)"):
        SafetyMonitor().check_inputs(0.0, np.zeros(5), W)
