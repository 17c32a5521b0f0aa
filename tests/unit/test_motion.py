"""Setpoint arbitration of the sim bridge: stream, trajectory, watchdog hold (pure, no ROS)."""

import numpy as np
import pytest

from peghole_sim_bridge.command_guard import CommandGuard, CommandWatchdog
from peghole_sim_bridge.motion import MODE_HOLD, MODE_IDLE, MODE_STREAM, MODE_TRAJECTORY, SetpointArbiter
from peghole_sim_bridge.trajectory import TrajectoryPoint, plan_joint_trajectory

DT = 0.001
NAMES = [f"j{i}" for i in range(6)]


def make(hold_mode="current_position"):
    guard = CommandGuard(np.full(6, -6.0), np.full(6, 6.0), 0.05)
    return SetpointArbiter(guard, CommandWatchdog(0.1), hold_mode, np.zeros(6))


def test_after_reset_the_start_pose_is_applied_once_then_nothing_changes():
    arb = make()
    first = arb.tick(0.0, DT, np.zeros(6))
    assert arb.mode == MODE_IDLE and first.setpoint is not None
    assert arb.tick(0.001, DT, np.zeros(6)).setpoint is None


def test_streamed_setpoint_is_applied_on_the_next_step():
    arb = make()
    arb.tick(0.0, DT, np.zeros(6))
    q = np.full(6, 0.01)
    assert arb.submit_stream(q, 0.0).accepted
    np.testing.assert_array_equal(arb.tick(0.001, DT, np.zeros(6)).setpoint, q)
    assert arb.mode == MODE_STREAM


def test_rejected_setpoint_never_reaches_the_servo_nor_feeds_the_watchdog():
    arb = make()
    arb.tick(0.0, DT, np.zeros(6))
    assert arb.submit_stream(np.full(6, 0.01), 0.0).accepted
    arb.tick(0.001, DT, np.zeros(6))
    assert not arb.submit_stream(np.full(6, 1.0), 0.05).accepted  # a jump
    assert arb.tick(0.06, DT, np.zeros(6)).setpoint is None
    assert arb.tick(0.101, DT, np.zeros(6)).watchdog_tripped  # silence counted from 0.0


@pytest.mark.parametrize("hold_mode", ["current_position", "last_setpoint"])
def test_watchdog_holds_the_chosen_position_once(hold_mode):
    arb = make(hold_mode)
    arb.submit_stream(np.full(6, 0.04), 0.0)
    arb.tick(0.001, DT, np.zeros(6))
    measured = np.full(6, 0.03)  # the arm lags its setpoint
    result = arb.tick(0.2, DT, measured)
    assert result.watchdog_tripped and arb.mode == MODE_HOLD
    expected = measured if hold_mode == "current_position" else np.full(6, 0.04)
    np.testing.assert_array_equal(result.setpoint, expected)
    assert not arb.tick(0.3, DT, measured).watchdog_tripped
    # The jump guard now measures from the hold: a stream resuming far away is refused.
    assert not arb.submit_stream(expected + 0.06, 0.4).accepted
    assert arb.submit_stream(expected + 0.01, 0.4).accepted and arb.mode == MODE_STREAM


def test_trajectory_runs_to_its_end_then_holds_and_a_stream_preempts_it():
    arb = make()
    plan = plan_joint_trajectory(NAMES, NAMES, [TrajectoryPoint(0.01, [0.01] * 6)], np.zeros(6))
    arb.start_trajectory(plan)
    assert arb.mode == MODE_TRAJECTORY
    setpoints = [arb.tick(k * DT, DT, np.zeros(6)) for k in range(1, 12)]
    np.testing.assert_allclose(setpoints[4].setpoint, np.full(6, 0.005), atol=1e-12)
    finished = [r.trajectory_finished for r in setpoints]
    assert finished.index(True) == 9 and arb.mode == MODE_HOLD
    assert arb.counters.trajectories_completed == 1
    # Half speed scaling takes twice as long.
    arb.start_trajectory(plan_joint_trajectory(NAMES, NAMES, [TrajectoryPoint(0.01, [0.0] * 6)], arb.setpoint))
    steps = 0
    while arb.mode == MODE_TRAJECTORY:
        arb.tick(1.0, DT, np.zeros(6), speed_scaling=0.5)
        steps += 1
    assert steps == 20
    arb.start_trajectory(plan_joint_trajectory(NAMES, NAMES, [TrajectoryPoint(1.0, [0.5] * 6)], arb.setpoint))
    arb.tick(2.0, DT, np.zeros(6))
    assert arb.submit_stream(arb.setpoint + 0.001, 2.0).accepted
    assert arb.mode == MODE_STREAM and arb.counters.trajectories_preempted == 1


def test_bad_hold_mode_raises():
    with pytest.raises(ValueError, match="hold_mode"):
        SetpointArbiter(CommandGuard([-1.0] * 6, [1.0] * 6, 0.1), CommandWatchdog(0.1), "freeze", np.zeros(6))
