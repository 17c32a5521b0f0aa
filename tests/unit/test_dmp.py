"""Tests of peghole_dmp.dmp: eq. 1-5 of the paper, the PoWER-facing rollout API, serialisation,
and a comparison with an independent implementation (movement_primitives).

Whole file: a few seconds on one core (hypothesis examples are capped and derandomised).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from peghole_dmp.alignment import average_demonstrations
from peghole_dmp.dmp import DMP, DMPRunner

DT = 0.02
PROPERTY_SETTINGS = settings(max_examples=25, deadline=None, derandomize=True)


def min_jerk(u):
    """Minimum-jerk profile on [0, 1]: zero velocity and acceleration at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def tilt_demo(n_samples=150, amplitude_scale=1.0):
    """A hole-search-like rotation demo (rad), at rest at both ends.

    rx: tilt 6 deg and come back to 0.3 deg (near-degenerate goal, below the threshold);
    ry: tilt -3 deg and back to exactly the start (degenerate goal Xg == X0);
    rz: a plain 2 deg point-to-point move (goal-scaled axis).
    """
    u = min_jerk(np.linspace(0.0, 1.0, n_samples))
    bump = np.sin(np.pi * u) ** 2
    demo = amplitude_scale * np.deg2rad(
        np.stack([6.0 * bump + 0.3 * u, -3.0 * np.sin(np.pi * u) ** 4, 2.0 * u], axis=1)
    )
    demo[-1, 1] = demo[0, 1]  # sin(pi)^4 is 1e-65, not 0: make Xg == X0 exact
    return demo


def noisy_demos(rng, count=6):
    """Demonstrations of different durations and amplitudes with small sensor noise."""
    demos = []
    for _ in range(count):
        n = int(rng.integers(130, 171))
        demo = tilt_demo(n, amplitude_scale=rng.uniform(0.95, 1.05))
        demos.append(demo + rng.normal(0.0, np.deg2rad(0.005), demo.shape))
    return demos


@pytest.fixture(scope="module")
def fitted():
    return DMP(3, 30).fit(tilt_demo())


def relative_rmse(actual, expected):
    return np.sqrt(np.mean((actual - expected) ** 2, axis=0)) / np.ptp(expected, axis=0)


# --------------------------------------------------------------------------- fit


def test_fit_reproduces_average_of_demonstrations_within_one_percent():
    rng = np.random.default_rng(7)
    demos = noisy_demos(rng)
    dmp = DMP(3, 30).fit(demos)
    average = average_demonstrations(demos)
    report = dmp.reproduction_error(average)
    assert dmp.n_steps_ == average.shape[0]
    assert report["max_relative_rmse"] < 0.01, report
    # With margin: measured 0.22 % (on ry, the sharpest shape; the sensor noise of the
    # demonstrations is part of what is not reproduced).
    assert report["max_relative_rmse"] < 0.005, report


def test_trajectory_fit_removes_the_start_transient_of_a_moving_demonstration():
    # A force trace that is already changing when the skill starts: the rollout starts at rest,
    # so the textbook forcing fit leaves a transient; the trajectory fit solves for the rollout.
    t = np.linspace(0.0, 1.0, 200)
    demo = np.stack([-1.0 + 3.0 * t - 2.5 * np.sin(3 * np.pi * t) * (1 - t), 0.5 * np.sin(2 * np.pi * t)], axis=1)
    forcing = DMP(2, 30).fit(demo, method="forcing").reproduction_error(demo)["max_relative_rmse"]
    trajectory = DMP(2, 30).fit(demo).reproduction_error(demo)["max_relative_rmse"]
    assert trajectory < 0.01
    assert trajectory < 0.5 * forcing, (trajectory, forcing)


def test_fit_method_is_validated():
    with pytest.raises(ValueError, match="method"):
        DMP(3, 10).fit(tilt_demo(), method="magic")


def test_fit_of_single_demo_is_near_exact(fitted):
    rollout = fitted.rollout()
    assert np.all(relative_rmse(rollout.positions, tilt_demo()) < 1e-3)


def test_scaling_decision_per_axis(fitted):
    # rx returns to 0.3 deg of a 6 deg tilt (5 % < 10 %), ry returns exactly: both fixed
    # amplitude; rz is an ordinary point-to-point move.
    np.testing.assert_array_equal(fitted.scale_with_goal_, [False, False, True])
    np.testing.assert_allclose(fitted.amplitude_[:2], fitted.range_[:2])
    assert fitted.amplitude_[2] == pytest.approx(fitted.goal_[2] - fitted.start_[2])


def test_integration_matches_an_independent_ode_solver(fitted):
    """The precomposed RK4 sub-steps against scipy's DOP853 on eq. 1-4 written out plainly."""
    rng = np.random.default_rng(3)
    eps = rng.normal(0.0, 5.0, (3, fitted.n_weights))
    n_steps = fitted.n_steps_
    tau = fitted.default_tau(n_steps)
    goal, start = fitted.goal_ + 0.01, fitted.start_ - 0.02
    amplitude = fitted.amplitude(start, goal)
    weights = fitted.weights_ + eps

    def rhs(t, y):
        x, v = y[:3], y[3:]
        s = math.exp(-fitted.alpha_phase * t / tau)
        psi = np.exp(-fitted.widths * (s - fitted.centres) ** 2)
        zeta = weights @ psi * s / psi.sum()
        acceleration = fitted.stiffness * (goal - x) - fitted.damping * v + amplitude * zeta
        return np.concatenate([v / tau, acceleration / tau])

    times = np.arange(n_steps) * DT
    reference = solve_ivp(rhs, (0.0, times[-1]), np.concatenate([start, np.zeros(3)]), t_eval=times,
                          method="DOP853", rtol=1e-11, atol=1e-13).y[:3].T
    rollout = fitted.rollout(start=start, goal=goal, exploration=eps)
    scale = np.ptp(reference, axis=0)
    assert np.abs(rollout.positions - reference).max(axis=0).max() < 1e-8 * scale.max()


def test_zero_weights_is_a_critically_damped_spring():
    dmp = DMP(2, 10).fit(tilt_demo()[:, 1:])
    spring = dmp.with_weights(np.zeros((2, 10)))
    start, goal = np.array([0.3, -1.0]), np.array([-0.2, 2.0])
    n_steps = 120
    rollout = spring.rollout(n_steps, start=start, goal=goal)
    omega = math.sqrt(spring.stiffness) / rollout.tau  # D = 2 sqrt(K): double pole at -omega
    t = rollout.times[:, np.newaxis]
    expected = goal + (start - goal) * (1.0 + omega * t) * np.exp(-omega * t)
    np.testing.assert_allclose(rollout.positions, expected, atol=1e-9)
    expected_velocity = (start - goal) * (-(omega**2) * t) * np.exp(-omega * t)
    np.testing.assert_allclose(rollout.velocities, expected_velocity, atol=1e-7)


# ---------------------------------------------------------------- degenerate goal


def test_goal_equal_to_start_reproduces_the_shape():
    demo = tilt_demo()[:, 1:2]  # ry: tilt and return exactly, Xg == X0
    assert demo[-1, 0] == demo[0, 0]
    dmp = DMP(1, 30).fit(demo)
    assert not dmp.scale_with_goal_[0]
    # Finite and of the usual order (zeta grows like 1 / s towards the end); pydmps' weights
    # are nan_to_num(x / 0) = +-1.8e308 here.
    assert np.all(np.isfinite(dmp.weights_)) and np.abs(dmp.weights_).max() < 1e5
    rollout = dmp.rollout()
    assert relative_rmse(rollout.positions, demo)[0] < 1e-3
    # The tilt is really there (a goal-scaled DMP would have erased it: A = 0).
    assert rollout.positions.min() == pytest.approx(demo.min(), rel=5e-3)


def test_goal_almost_equal_to_start_is_continuous_with_exactly_equal():
    demo = tilt_demo()[:, 1:2]
    nudged = demo + np.linspace(0.0, 1e-9, len(demo))[:, np.newaxis]
    exact = DMP(1, 30).fit(demo).rollout().positions
    near = DMP(1, 30).fit(nudged).rollout().positions
    np.testing.assert_allclose(near, exact, atol=1e-8)


def test_forcing_goal_scaling_on_a_degenerate_axis_is_refused():
    with pytest.raises(ValueError, match="axis 0.*goal equals its start"):
        DMP(1, 30, scaling="goal").fit(tilt_demo()[:, 1:2])


def test_moving_the_goal_of_a_degenerate_axis_keeps_the_shape(fitted):
    base = fitted.rollout()
    shift = np.array([0.0, np.deg2rad(0.5), 0.0])
    moved = fitted.rollout(goal=fitted.goal_ + shift)
    assert moved.positions[-1, 1] == pytest.approx(fitted.goal_[1] + shift[1], abs=1e-5)
    # The -3 deg tilt keeps its depth to within the goal shift.
    assert abs(moved.positions[:, 1].min() - base.positions[:, 1].min()) <= shift[1]
    # Exactly: with a fixed amplitude the forcing does not depend on the goal, so moving the
    # goal only adds the spring's response to the goal step (eq. 1 is linear).
    spring = fitted.with_weights(np.zeros_like(fitted.weights_))
    spring_step = spring.rollout(goal=fitted.goal_ + shift).positions - spring.rollout().positions
    np.testing.assert_allclose(moved.positions - base.positions, spring_step, atol=1e-12)


# --------------------------------------------------------------------- properties

finite_offsets = st.floats(-2.0, 2.0, allow_nan=False)


@PROPERTY_SETTINGS
@given(
    start=st.lists(finite_offsets, min_size=3, max_size=3),
    goal=st.lists(finite_offsets, min_size=3, max_size=3),
    weight_seed=st.integers(0, 2**32 - 1),
)
def test_converges_to_any_goal_from_any_start(fitted, start, goal, weight_seed):
    rng = np.random.default_rng(weight_seed)
    dmp = fitted.with_weights(rng.uniform(-100.0, 100.0, fitted.weights_.shape))
    n_steps = fitted.n_steps_
    tau = fitted.default_tau(n_steps)
    # Run three motion durations: the phase is then 1e-6 and the spring has settled.
    rollout = dmp.rollout(3 * (n_steps - 1) + 1, start=start, goal=goal, tau=tau)
    scale = 1.0 + np.abs(np.subtract(goal, start)) + fitted.range_
    assert np.all(np.abs(rollout.positions[-1] - goal) < 1e-4 * scale)
    assert np.all(np.abs(rollout.velocities[-1]) < 1e-3 * scale / tau)


@PROPERTY_SETTINGS
@given(n_steps=st.integers(20, 200), factor=st.sampled_from([2, 3]))
def test_time_scaling_replays_the_same_path(fitted, n_steps, factor):
    fast = fitted.rollout(n_steps)
    slow = fitted.rollout(factor * (n_steps - 1) + 1)
    np.testing.assert_allclose(slow.positions[::factor], fast.positions, atol=1e-7 * fitted.range_.max())
    # Velocities scale with 1 / factor.
    np.testing.assert_allclose(factor * slow.velocities[::factor], fast.velocities,
                               atol=1e-5 * fitted.range_.max())
    np.testing.assert_allclose(slow.phase[::factor], fast.phase, rtol=1e-12)


@PROPERTY_SETTINGS
@given(offset=st.lists(finite_offsets, min_size=3, max_size=3),
       ratio=st.floats(-3.0, 3.0).filter(lambda a: abs(a) > 1e-3))
def test_translation_and_goal_scaling_equivariance(fitted, offset, ratio):
    base = fitted.rollout()
    shifted = fitted.rollout(start=fitted.start_ + offset, goal=fitted.goal_ + offset)
    np.testing.assert_allclose(shifted.positions, base.positions + offset, atol=1e-10)
    # On the goal-scaled axis (rz), scaling Xg - X0 by a scales X - X0 by a (eq. 1 is linear).
    goal = fitted.goal_.copy()
    goal[2] = fitted.start_[2] + ratio * (fitted.goal_[2] - fitted.start_[2])
    scaled = fitted.rollout(goal=goal)
    np.testing.assert_allclose(scaled.positions[:, 2] - fitted.start_[2],
                               ratio * (base.positions[:, 2] - fitted.start_[2]), atol=1e-10)


def test_rollout_is_affine_in_the_exploration(fitted):
    rng = np.random.default_rng(11)
    shape = (fitted.n_steps_, 3, fitted.n_weights)
    eps_a, eps_b = rng.normal(0.0, 10.0, shape), rng.normal(0.0, 10.0, shape)
    base = fitted.rollout().positions
    a = fitted.rollout(exploration=eps_a).positions - base
    b = fitted.rollout(exploration=eps_b).positions - base
    both = fitted.rollout(exploration=eps_a + eps_b).positions - base
    np.testing.assert_allclose(both, a + b, atol=1e-10)
    doubled = fitted.rollout(exploration=2.0 * eps_a).positions - base
    np.testing.assert_allclose(doubled, 2.0 * a, atol=1e-10)


# ----------------------------------------------------------- exploration and PoWER


def test_rollout_outputs_have_the_documented_shapes(fitted):
    T, L = 77, fitted.n_weights
    rollout = fitted.rollout(T)
    assert rollout.n_steps == T
    assert rollout.times.shape == (T,) and rollout.phase.shape == (T,)
    for name in ("positions", "velocities", "accelerations"):
        assert getattr(rollout, name).shape == (T, 3)
    assert rollout.activations.shape == (T, L) and rollout.features.shape == (T, L)
    assert rollout.exploration.shape == (T, 3, L)
    np.testing.assert_allclose(rollout.activations.sum(axis=1), 1.0)
    np.testing.assert_allclose(rollout.features, rollout.phase[:, None] * rollout.activations)
    np.testing.assert_allclose(rollout.phase, fitted.phase(rollout.times, rollout.tau), rtol=1e-12)
    assert rollout.phase[-1] == pytest.approx(0.01)  # s(tau) = exp(-alpha)
    np.testing.assert_allclose(rollout.positions[-1], fitted.goal_, atol=2e-3 * fitted.range_.max())


def test_constant_exploration_equals_changed_weights_and_repeated_per_step_noise(fitted):
    rng = np.random.default_rng(5)
    eps = rng.normal(0.0, 20.0, (3, fitted.n_weights))
    constant = fitted.rollout(exploration=eps)
    per_step = fitted.rollout(exploration=np.repeat(eps[None], fitted.n_steps_, axis=0))
    moved_weights = fitted.with_weights(fitted.weights_ + eps).rollout()
    np.testing.assert_array_equal(constant.positions, per_step.positions)
    np.testing.assert_allclose(constant.positions, moved_weights.positions, atol=1e-12)
    np.testing.assert_array_equal(constant.exploration[17], eps)


def test_per_step_exploration_is_causal(fitted):
    """eps[k] is the action from sample k to k + 1: it changes nothing before k + 1."""
    rng = np.random.default_rng(9)
    T, k = fitted.n_steps_, 40
    eps = rng.normal(0.0, 10.0, (T, 3, fitted.n_weights))
    changed = eps.copy()
    changed[k] += rng.normal(0.0, 50.0, changed[k].shape)
    a = fitted.rollout(exploration=eps).positions
    b = fitted.rollout(exploration=changed).positions
    np.testing.assert_array_equal(a[: k + 1], b[: k + 1])
    assert np.abs(a[k + 1] - b[k + 1]).max() > 0.0
    # The last row acts only past the horizon.
    changed_last = eps.copy()
    changed_last[-1] += 100.0
    np.testing.assert_array_equal(fitted.rollout(exploration=changed_last).positions, a)


@pytest.mark.parametrize("shape", [(3, 29), (2, 30), (150, 3, 29), (149, 3, 30), (3,), (150, 3, 30, 1)])
def test_exploration_with_a_wrong_shape_is_rejected_naming_it(fitted, shape):
    named = r"exploration must have shape .*got \(" + ", ".join(map(str, shape))
    with pytest.raises(ValueError, match=named):
        fitted.rollout(exploration=np.zeros(shape))


def test_exploration_with_nan_is_rejected(fitted):
    eps = np.zeros((3, fitted.n_weights))
    eps[1, 4] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        fitted.rollout(exploration=eps)


def test_changeable_length_goal_and_start(fitted):
    goal = fitted.goal_ + np.deg2rad([1.0, -1.0, 0.5])
    start = fitted.start_ + np.deg2rad([0.2, 0.2, -0.2])
    for n_steps in (10, 40, 300):
        rollout = fitted.rollout(n_steps, start=start, goal=goal)
        assert rollout.positions.shape == (n_steps, 3)
        np.testing.assert_array_equal(rollout.positions[0], start)
        assert rollout.tau == pytest.approx((n_steps - 1) * DT)
        np.testing.assert_allclose(rollout.positions[-1], goal, atol=3e-3 * fitted.range_.max())


def test_short_horizons_get_more_substeps(fitted):
    assert fitted.substeps_per_period(fitted.default_tau(150)) == fitted.n_substeps
    assert fitted.substeps_per_period(fitted.default_tau(10)) > fitted.n_substeps


# ------------------------------------------------------------------ runner, stops


def test_runner_steps_reproduce_the_rollout_and_stop_early(fitted):
    rollout = fitted.rollout()
    runner = fitted.runner()
    assert isinstance(runner, DMPRunner)
    setpoints = [runner.step() for _ in range(40)]
    np.testing.assert_array_equal(np.array(setpoints), rollout.positions[1:41])
    np.testing.assert_array_equal(runner.position, rollout.positions[40])
    assert runner.step_index == 40 and runner.time == pytest.approx(0.8) and not runner.done
    partial = runner.result(stopped_early=True)
    assert partial.n_steps == 41 and partial.stopped_early
    np.testing.assert_array_equal(partial.activations, rollout.activations[:41])
    while not runner.done:
        runner.step()
    np.testing.assert_array_equal(runner.result().positions, rollout.positions)


def test_rollout_stop_condition_truncates(fitted):
    target = fitted.goal_.copy()

    def reached(k, position):
        return k > 20 and np.all(np.abs(position - target) < 0.05 * fitted.range_)

    rollout = fitted.rollout(stop_when=reached)
    assert rollout.stopped_early and rollout.n_steps < fitted.n_steps_
    assert reached(rollout.n_steps - 1, rollout.positions[-1])
    assert not reached(rollout.n_steps - 2, rollout.positions[-2])


def test_phase_coupling_slows_the_phase_under_tracking_error(fitted):
    free = fitted.runner(phase_coupling=20.0)
    blocked = fitted.runner(phase_coupling=20.0)
    uncoupled = fitted.rollout()
    for _ in range(30):
        free.step(measured_position=free.position)  # perfect tracking: no slowing
        blocked.step(measured_position=blocked.start)  # the arm is stuck at the start
    assert free.phase_value == pytest.approx(uncoupled.phase[30], rel=1e-12)
    np.testing.assert_allclose(free.position, uncoupled.positions[30], atol=1e-15)
    assert blocked.phase_value > free.phase_value
    # Phase stopping slows the motion: the blocked runner is behind on the tilt.
    assert abs(blocked.position[0] - fitted.start_[0]) < abs(free.position[0] - fitted.start_[0])


def test_runner_past_the_horizon_settles_on_the_goal(fitted):
    runner = fitted.runner(60)
    for _ in range(400):
        runner.step()
    assert runner.done
    np.testing.assert_allclose(runner.position, fitted.goal_, atol=1e-6)


# -------------------------------------------------------------------- validation


def test_invalid_inputs_are_rejected_with_the_bad_shape_named(fitted):
    with pytest.raises(ValueError, match=r"n_dims=3.*n_dims=2"):
        DMP(2, 10).fit(tilt_demo())
    demo = tilt_demo()
    demo[5, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        DMP(3, 10).fit(demo)
    with pytest.raises(ValueError, match="at least 3 samples"):
        DMP(3, 10).fit(tilt_demo()[:2])
    with pytest.raises(ValueError, match=r"goal must have shape \(n_dims,\) = \(3,\), got \(2,\)"):
        fitted.rollout(goal=[0.0, 0.0])
    with pytest.raises(ValueError, match="n_steps must be an integer >= 2"):
        fitted.rollout(1)
    with pytest.raises(ValueError, match="tau must be a positive"):
        fitted.rollout(tau=-1.0)
    with pytest.raises(ValueError, match=r"weights must have shape \(n_dims, n_weights\) = \(3, 30\)"):
        fitted.with_weights(np.zeros((30, 3)))
    with pytest.raises(ValueError, match="basis_overlap"):
        DMP(3, basis_overlap=1.0)
    with pytest.raises(ValueError, match="n_weights must be an integer >= 2"):
        DMP(3, 1)
    with pytest.raises(ValueError, match="scaling must be one of"):
        DMP(3, scaling=["auto", "goal"])
    with pytest.raises(RuntimeError, match="not fitted"):
        DMP(3).rollout()


# ------------------------------------------------------------------ serialisation


def test_json_round_trip_is_bit_exact(fitted, tmp_path):
    rng = np.random.default_rng(2)
    eps = rng.normal(0.0, 5.0, (fitted.n_steps_, 3, fitted.n_weights))
    expected = fitted.rollout(80, exploration=eps[:80]).positions
    restored = DMP.from_json(json.dumps(json.loads(fitted.to_json())))
    np.testing.assert_array_equal(restored.rollout(80, exploration=eps[:80]).positions, expected)
    path = tmp_path / "skill.json"
    fitted.save(path)
    loaded = DMP.load(path)
    assert loaded.to_dict() == fitted.to_dict()
    assert [p.name for p in tmp_path.iterdir()] == ["skill.json"]  # no temporary left behind
    unfitted = DMP.from_dict(DMP(4, 12, scaling=["auto", "goal", "range", "auto"]).to_dict())
    assert not unfitted.is_fitted and unfitted.scaling == ("auto", "goal", "range", "auto")


def _corrupt(data, path, value):
    *parents, last = path
    node = data
    for key in parents:
        node = node[key]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.mark.parametrize(
    "path, value, message",
    [
        (("format",), "dmpbbo", "format must be 'peghole_dmp.DMP'"),
        (("version",), 2, "unsupported version 2"),
        (("hyperparameters",), KeyError, "lacks the key 'hyperparameters'"),
        (("hyperparameters", "dt"), -0.02, "dt must be a positive"),
        (("hyperparameters", "stiffness"), "stiff", "stiffness must be a positive number"),
        (("hyperparameters", "colour"), 1, r"unknown \['colour'\]"),
        (("fitted", "weights_"), [[0.0] * 29] * 3,
         r"fitted.weights_ has shape \(3, 29\), expected \(n_dims, n_weights\) = \(3, 30\)"),
        (("fitted", "goal_"), [0.0, float("nan"), 0.0], "fitted.goal_ contains non-finite"),
        (("fitted", "start_"), [0.0, 0.0], r"fitted.start_ has shape \(2,\), expected \(n_dims,\) = \(3,\)"),
        (("fitted", "start_"), "abc", "fitted.start_ is not a numeric array"),
        (("fitted", "n_steps_"), 1, "fitted.n_steps_ must be an integer >= 2"),
        (("fitted", "n_steps_"), 150.5, "fitted.n_steps_ must be an integer >= 2"),
        (("fitted", "scale_with_goal_"), [True, False],
         "fitted.scale_with_goal_ must be a list of 3 booleans"),
        (("fitted", "amplitude_"), [0.0, 1.0, 1.0], "fitted.amplitude_ must be non-zero"),
        (("fitted", "range_"), [-1.0, 1.0, 1.0], "fitted.range_ must be >= 0"),
        (("fitted", "weights_"), KeyError, r"fitted: missing \['weights_'\]"),
        (("fitted",), [1, 2], "fitted must be a dict or null"),
    ],
)
def test_corrupt_descriptions_are_rejected_naming_the_field(fitted, path, value, message):
    data = _corrupt(fitted.to_dict(), path, value)
    with pytest.raises(ValueError, match=message):
        DMP.from_dict(data)


def test_malformed_json_and_non_dict_are_rejected():
    with pytest.raises(ValueError, match="malformed"):
        DMP.from_json("{not json")
    with pytest.raises(ValueError, match="must be a dict, got list"):
        DMP.from_dict([])


# ------------------------------------------- comparison with movement_primitives


def _movement_primitives_dmp(demo, n_weights):
    """movement_primitives' DMP set up with the same constants as ours.

    Its transformation system is tau^2 ydd = alpha_y (beta_y (g - y) - tau yd) + f(z) with
    tau = execution time, z = exp(-alpha_z t / tau), alpha_z = -ln(0.01), centres uniform in
    time and widths from overlap 0.8: ours with K = alpha_y beta_y = 156.25, D = alpha_y = 25,
    alpha = ln 100 and basis_overlap = 0.8.
    """
    # Installed by requirements.lock: imported plainly so that a missing install fails
    # instead of skipping.
    import movement_primitives.dmp as mp_dmp
    from movement_primitives.dmp._dmp import DMP_STEP_FUNCTIONS

    assert "euler-cython" in DMP_STEP_FUNCTIONS, "movement_primitives built without its Cython steps"
    times = np.arange(len(demo)) * DT
    reference = mp_dmp.DMP(n_dims=demo.shape[1], execution_time=times[-1], dt=DT,
                           n_weights_per_dim=n_weights, int_dt=2e-4, alpha_y=25.0, beta_y=6.25)
    reference.imitate(times, demo)
    reference.configure(start_y=demo[0], goal_y=demo[-1])
    return reference


def _open_loop(reference, n_steps):
    # movement_primitives' default RK4 step evaluates the forcing term at the end of the
    # period (its phase leads by one control period: 1-4 % of the range at dt = 0.02,
    # shrinking linearly with dt), so its Euler integrator with a 0.2 ms sub-step is used.
    _, positions = reference.open_loop(step_function="euler-cython")
    return positions[:n_steps]


def test_same_shape_as_movement_primitives_on_the_same_demonstration():
    """Independent implementation: movement_primitives 0.9.1 (test-only dependency).

    Formulation differences, and how they are neutralised or measured here:

    - Forcing-term scaling: movement_primitives' forcing term f(z) is in absolute units (no
      (g - y0) factor); ours is A zeta(s) with A = Xg - X0 (eq. 1) or the demo range on a
      degenerate axis. Its weights therefore equal ours times A, and on a goal change only
      ours rescales the shape.
    - Fit: both regress eq. 5 on the same features z phi(z); movement_primitives uses
      first-order np.gradient with the final velocity and acceleration forced to zero and no
      regularisation (pinv), we use second-order differences and ridge 1e-6. The weights of
      the highly overlapping basis (overlap 0.8) then differ, the forcing functions agree.
    - Integration: ours precomposed RK4 sub-steps; theirs semi-implicit Euler at 0.2 ms.

    Tolerances: trajectories within 0.1 % of each axis' range (measured: up to 0.056 % both
    between the two fits and with the same weights, i.e. the difference is movement_primitives'
    first-order Euler error at 0.2 ms, which halves with the sub-step, not the fit).
    """
    demo = np.deg2rad(np.stack([
        5.0 * np.sin(np.pi * min_jerk(np.linspace(0, 1, 150))) ** 2 + 2.0 * min_jerk(np.linspace(0, 1, 150)),
        3.0 * np.sin(2.0 * np.pi * min_jerk(np.linspace(0, 1, 150))),
        2.0 * min_jerk(np.linspace(0, 1, 150)),
    ], axis=1))
    n_steps, span = len(demo), np.ptp(demo, axis=0)
    reference = _movement_primitives_dmp(demo, 30)
    ours = DMP(3, 30, basis_overlap=0.8).fit(demo)
    np.testing.assert_allclose(ours.centres, reference.forcing_term.centers, atol=1e-12)
    np.testing.assert_allclose(ours.widths, reference.forcing_term.widths, rtol=1e-12)

    # 1. Each fitted on its own: same shape, and both reproduce the demonstration.
    theirs = _open_loop(reference, n_steps)
    mine = ours.rollout().positions
    assert np.all(np.abs(theirs - mine).max(axis=0) < 1e-3 * span)
    assert np.all(relative_rmse(theirs, demo) < 1e-3) and np.all(relative_rmse(mine, demo) < 1e-3)

    # 2. The formulations are the same up to the amplitude: our weights times A, run by
    #    movement_primitives, give our trajectory.
    reference.forcing_term.weights_[:, :] = ours.weights_ * ours.amplitude_[:, np.newaxis]
    assert np.all(np.abs(_open_loop(reference, n_steps) - mine).max(axis=0) < 1e-3 * span)

    # 3. A new goal: ours scales the shape by a = (g' - x0) / (g - x0) on goal-scaled axes;
    #    movement_primitives does not, unless its weights are scaled by a as well.
    #    (Axis 1 returns to its start: degenerate, fixed amplitude, goal kept.)
    np.testing.assert_array_equal(ours.scale_with_goal_, [True, False, True])
    ratio = np.array([1.5, 1.0, 1.5])
    new_goal = ours.start_ + ratio * (ours.goal_ - ours.start_)
    mine_scaled = ours.rollout(goal=new_goal).positions
    reference.configure(goal_y=new_goal)
    unscaled = _open_loop(reference, n_steps)
    assert np.abs(unscaled - mine_scaled).max() > 0.05 * span.max()
    reference.forcing_term.weights_[:, :] *= ratio[:, np.newaxis]
    assert np.all(np.abs(_open_loop(reference, n_steps) - mine_scaled).max(axis=0) < 1e-3 * ratio * span)


def test_degenerate_axis_matches_movement_primitives_under_goal_changes():
    """On a degenerate axis (Xg == X0) our forcing term has the fixed amplitude A = range, i.e.
    it is in absolute units like movement_primitives': moving the goal then gives the same
    trajectory in both (a shifted attractor, the same tilt), where pydmps would return a flat
    line (its weights are nan_to_num(x / 0) and its forcing term is multiplied by g - y0 = 0).
    """
    demo = tilt_demo()[:, 1:2]
    reference = _movement_primitives_dmp(demo, 30)
    ours = DMP(1, 30, basis_overlap=0.8).fit(demo)
    span = np.ptp(demo)
    assert not ours.scale_with_goal_[0]
    reference.forcing_term.weights_[:, :] = ours.weights_ * ours.amplitude_[:, np.newaxis]
    new_goal = ours.goal_ + np.deg2rad(1.0)
    reference.configure(goal_y=new_goal)
    theirs = _open_loop(reference, len(demo))
    mine = ours.rollout(goal=new_goal).positions
    assert np.abs(theirs - mine).max() < 1e-3 * span
    # The tilt survives the goal change (its depth moves by at most the goal shift).
    assert mine.min() < demo.min() + np.deg2rad(1.0) + 0.05 * span
