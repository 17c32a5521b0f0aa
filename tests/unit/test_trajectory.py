"""JointTrajectory planning of the sim bridge (pure logic, no ROS)."""
import math

import numpy as np
import pytest

from peghole_sim_bridge.trajectory import (
    JointTrajectoryPlan,
    TrajectoryPoint,
    TrajectoryRejected,
    plan_joint_trajectory,
    validate_plan,
)

NAMES = ["a", "b", "c"]
LOWER, UPPER = np.full(3, -3.0), np.full(3, 3.0)
VMAX = np.full(3, 2.0)


def test_positions_only_interpolates_linearly_from_the_start_and_reorders_names():
    start = np.array([0.0, 0.0, 0.0])
    # The message lists joints as c, a, b.
    points = [TrajectoryPoint(1.0, [3.0, 1.0, 2.0]), TrajectoryPoint(2.0, [0.0, 0.0, 0.0])]
    plan = plan_joint_trajectory(["c", "a", "b"], NAMES, points, start)
    assert plan.interpolation == "linear" and plan.duration == 2.0
    np.testing.assert_allclose(plan.sample(0.0), start)
    np.testing.assert_allclose(plan.sample(0.5), [0.5, 1.0, 1.5])
    np.testing.assert_allclose(plan.sample(1.0), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(plan.sample(1.5), [0.5, 1.0, 1.5])
    np.testing.assert_allclose(plan.sample(9.0), plan.final_position())


def test_velocities_give_cubic_hermite_through_the_points_with_their_slopes():
    points = [TrajectoryPoint(1.0, [1.0, 0, 0], [0.5, 0, 0]), TrajectoryPoint(2.0, [2.0, 0, 0], [0.0, 0, 0])]
    plan = plan_joint_trajectory(NAMES, NAMES, points, np.zeros(3))
    assert plan.interpolation == "cubic"
    h = 1e-6
    np.testing.assert_allclose(plan.sample(1.0)[0], 1.0)
    slope_left = (plan.sample(1.0)[0] - plan.sample(1.0 - h)[0]) / h
    slope_right = (plan.sample(1.0 + h)[0] - plan.sample(1.0)[0]) / h
    assert slope_left == pytest.approx(0.5, abs=1e-4) and slope_right == pytest.approx(0.5, abs=1e-4)
    assert (plan.sample(h)[0] - plan.sample(0.0)[0]) / h == pytest.approx(0.0, abs=1e-4)  # starts from rest


def test_accelerations_give_a_quintic_matching_accelerations():
    points = [TrajectoryPoint(1.0, [1.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0])]
    plan = plan_joint_trajectory(NAMES, NAMES, points, np.zeros(3))
    assert plan.interpolation == "quintic"
    ts = np.linspace(0, 1, 1001)
    q = plan.sample_many(ts)[:, 0]
    # Minimum-jerk rest-to-rest: 10 s^3 - 15 s^4 + 6 s^5.
    np.testing.assert_allclose(q, 10 * ts**3 - 15 * ts**4 + 6 * ts**5, atol=1e-12)


@pytest.mark.parametrize("names, points, needle", [
    (["a", "b"], [TrajectoryPoint(1.0, [0, 0])], "missing ['c']"),
    (["a", "b", "x"], [TrajectoryPoint(1.0, [0, 0, 0])], "unknown ['x']"),
    (["a", "a", "b"], [TrajectoryPoint(1.0, [0, 0, 0])], "duplicate"),
    (NAMES, [], "no points"),
    (NAMES, [TrajectoryPoint(1.0, [0, 0])], "2 positions"),
    (NAMES, [TrajectoryPoint(1.0, [0, float("nan"), 0])], "non-finite"),
    (NAMES, [TrajectoryPoint(1.0, [0, 0, 0]), TrajectoryPoint(1.0, [0, 0, 0])], "strictly increasing"),
    (NAMES, [TrajectoryPoint(-1.0, [0, 0, 0])], ">= 0"),
    (NAMES, [TrajectoryPoint(1.0, [0, 0, 0], [0, 0, 0]), TrajectoryPoint(2.0, [0, 0, 0])], "every point or for none"),
])
def test_malformed_goals_are_rejected_with_the_reason(names, points, needle):
    with pytest.raises(TrajectoryRejected, match=None) as info:
        plan_joint_trajectory(names, NAMES, points, np.zeros(3))
    assert needle in str(info.value)


def test_validation_rejects_limit_violations_and_speeding_including_the_first_step():
    ok = plan_joint_trajectory(NAMES, NAMES, [TrajectoryPoint(1.0, [1.0, 0, 0])], np.zeros(3))
    validate_plan(ok, np.zeros(3), 0.001, LOWER, UPPER, VMAX)  # 1 rad/s < 2 rad/s
    fast = plan_joint_trajectory(NAMES, NAMES, [TrajectoryPoint(0.25, [1.0, 0, 0])], np.zeros(3))
    with pytest.raises(TrajectoryRejected, match="joint 0 needs 4 rad/s"):
        validate_plan(fast, np.zeros(3), 0.001, LOWER, UPPER, VMAX)
    jump_at_zero = plan_joint_trajectory(NAMES, NAMES, [TrajectoryPoint(0.0, [0.5, 0, 0]), TrajectoryPoint(1.0, [0.5, 0, 0])], np.zeros(3))
    with pytest.raises(TrajectoryRejected, match="rad/s"):
        validate_plan(jump_at_zero, np.zeros(3), 0.001, LOWER, UPPER, VMAX)
    beyond = plan_joint_trajectory(NAMES, NAMES, [TrajectoryPoint(5.0, [0, 0, 3.5])], np.zeros(3))
    with pytest.raises(TrajectoryRejected, match="joint 2 reaches"):
        validate_plan(beyond, np.zeros(3), 0.001, LOWER, UPPER, VMAX)


def test_plan_constructor_checks_times():
    with pytest.raises(ValueError):
        JointTrajectoryPlan(np.array([0.0, 1.0, 1.0]), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        JointTrajectoryPlan(np.array([0.5, 1.0]), np.zeros((2, 3)))
    single = JointTrajectoryPlan(np.array([0.0]), np.ones((1, 3)))
    np.testing.assert_allclose(single.sample(math.pi), np.ones(3))
