"""Command guard, watchdog and log throttle of the sim bridge (pure logic, no ROS)."""
import math

import numpy as np
import pytest

from peghole_sim_bridge.command_guard import CommandGuard, CommandWatchdog, LogThrottle

LOWER, UPPER = np.full(6, -2 * math.pi), np.full(6, 2 * math.pi)


def make_guard(step=0.05):
    guard = CommandGuard(LOWER, UPPER, step)
    guard.set_reference(np.zeros(6))
    return guard


def test_accepts_a_small_step_and_moves_the_reference():
    guard = make_guard()
    q = np.array([0.01, -0.02, 0.0, 0.0, 0.03, 0.0])
    verdict = guard.submit(q)
    assert verdict.accepted and verdict.kind == ""
    np.testing.assert_array_equal(verdict.setpoint, q)
    np.testing.assert_array_equal(guard.reference, q)
    assert guard.accepted == 1 and guard.rejected_total == 0


@pytest.mark.parametrize("values, kind, needle", [
    ([0.0] * 5, "length", "got 5"),
    ([0.0] * 7, "length", "got 7"),
    ([0.0, float("nan"), 0, 0, 0, 0], "not_finite", "joint 1"),
    ([0.0, 0, 0, float("-inf"), 0, 0], "not_finite", "joint 3"),
    ([0.0, 0, 7.0, 0, 0, 0], "limits", "joint 2 value 7"),
    ([0.0, 0, 0, 0, 0, 0.2], "jump", "joint 5 jumps 0.2"),
    (["a"] * 6, "not_finite", "not numbers"),
])
def test_rejects_bad_commands_with_a_reason_and_keeps_the_reference(values, kind, needle):
    guard = make_guard()
    verdict = guard.submit(values)
    assert not verdict.accepted and verdict.kind == kind and verdict.setpoint is None
    assert needle in verdict.reason
    np.testing.assert_array_equal(guard.reference, np.zeros(6))
    assert guard.rejected[kind] == 1 and guard.accepted == 0


def test_jump_is_measured_from_the_last_accepted_setpoint_not_the_rejected_one():
    guard = make_guard(step=0.05)
    assert guard.submit([0.04] + [0.0] * 5).accepted
    assert not guard.submit([0.2] + [0.0] * 5).accepted  # 0.16 from 0.04
    assert guard.submit([0.085] + [0.0] * 5).accepted  # 0.045 from 0.04


def test_no_jump_check_before_a_reference_exists():
    guard = CommandGuard(LOWER, UPPER, 0.05)
    assert guard.check([1.0] * 6).accepted


def test_check_does_not_count_or_move():
    guard = make_guard()
    guard.check([0.01] * 6)
    assert guard.accepted == 0 and np.all(guard.reference == 0)


@pytest.mark.parametrize("kwargs", [
    dict(lower=[0.0] * 6, upper=[0.0] * 6, max_step_rad=0.1),
    dict(lower=LOWER, upper=UPPER[:5], max_step_rad=0.1),
    dict(lower=LOWER, upper=UPPER, max_step_rad=0.0),
    dict(lower=LOWER, upper=UPPER, max_step_rad=float("nan")),
])
def test_bad_guard_settings_raise_value_error(kwargs):
    with pytest.raises(ValueError):
        CommandGuard(**kwargs)


def test_watchdog_is_armed_by_the_first_command_and_trips_once_per_silence():
    dog = CommandWatchdog(0.1)
    assert not dog.poll(100.0)  # never fed: nobody is commanding, nothing to time out
    dog.feed(0.0)
    assert not dog.poll(0.1)
    assert dog.poll(0.1001)
    assert dog.tripped and not dog.poll(5.0)  # reported once
    dog.feed(6.0)
    assert not dog.tripped and not dog.poll(6.05)
    assert dog.poll(6.2) and dog.trips == 2
    dog.disarm()
    assert not dog.poll(100.0)


def test_throttle_lets_one_message_per_period_and_counts_the_rest():
    throttle = LogThrottle(1.0)
    assert throttle.allow("jump", 0.0) == (True, 0)
    assert throttle.allow("jump", 0.5) == (False, 0)
    assert throttle.allow("jump", 0.9) == (False, 0)
    assert throttle.allow("limits", 0.9) == (True, 0)  # keys are independent
    assert throttle.allow("jump", 1.0) == (True, 2)
