"""Ruckig smoothing: limits never exceeded, targets reached, little lag, stops that always work."""
from __future__ import annotations

import numpy as np
import pytest

from peghole_dmp.smoothing import UR3_LIMITS, JointLimits, JointSmoother

DT = 0.002
TOL = 1e-6  # relative slack for floating point on the limits


def _run(smoother, targets):
    positions, velocities, accelerations = [], [], []
    for q in targets:
        p, v = smoother.update(q)
        positions.append(p.copy())
        velocities.append(v.copy())
        accelerations.append(smoother.acceleration.copy())
    return np.array(positions), np.array(velocities), np.array(accelerations)


def _assert_within_limits(positions, start, limits=UR3_LIMITS):
    """Limits as the servo sees them: backward differences of the setpoint sequence."""
    sequence = np.vstack([start, start, start, positions])
    velocity = np.diff(sequence, axis=0) / DT
    acceleration = np.diff(velocity, axis=0) / DT
    jerk = np.diff(acceleration, axis=0) / DT
    assert np.all(np.abs(velocity) <= limits.velocity * (1 + TOL)), np.abs(velocity).max(axis=0)
    assert np.all(np.abs(acceleration) <= limits.acceleration * (1 + TOL)), np.abs(acceleration).max(axis=0)
    assert np.all(np.abs(jerk) <= limits.jerk * (1 + 1e-3)), np.abs(jerk).max(axis=0)


def test_large_step_respects_every_limit_and_reaches_the_target():
    start = np.zeros(6)
    goal = np.array([1.0, -0.8, 0.5, 2.0, -1.5, 3.0])
    smoother = JointSmoother(start)
    positions, velocities, accelerations = _run(smoother, [goal] * 1500)
    _assert_within_limits(positions, start)
    # ruckig's own (continuous) state too
    assert np.all(np.abs(velocities) <= UR3_LIMITS.velocity * (1 + TOL))
    assert np.all(np.abs(accelerations) <= UR3_LIMITS.acceleration * (1 + TOL))
    assert np.allclose(positions[-1], goal, atol=1e-9)
    assert np.allclose(velocities[-1], 0.0, atol=1e-9)
    assert smoother.shaped_ticks > 0


def test_smooth_target_within_limits_passes_through_without_lag():
    t = np.arange(2000) * DT
    amplitude = 0.2 * np.array([1.0, 0.5, 0.2, 1.0, -1.0, 0.3])
    ramp_in = 1.0 - np.exp(-t / 0.1)
    targets = amplitude * (np.sin(2 * np.pi * 0.5 * t) * ramp_in)[:, None]
    smoother = JointSmoother(np.zeros(6))
    positions, _, _ = _run(smoother, targets)
    _assert_within_limits(positions, np.zeros(6))
    error = np.abs(positions - targets)
    assert error[500:].max() < 1e-9  # zero lag once past the limited start
    assert error.max() < 5e-3


def test_noisy_admittance_like_stream_passes_through():
    # The cell's admittance stream: a slow motion plus white joint acceleration noise of
    # ~1 rad/s^2 (measured), i.e. position noise of a few 1e-7 rad.
    rng = np.random.default_rng(1)
    n = 1000
    acceleration = rng.normal(0.0, 1.0, (n, 6))
    velocity = 0.02 + np.cumsum(acceleration, axis=0) * DT * 0.1
    targets = np.cumsum(velocity, axis=0) * DT
    smoother = JointSmoother(targets[0])
    smoother.reset(targets[0], velocity=velocity[0])
    positions, _, _ = _run(smoother, targets[1:])
    assert np.abs(positions - targets[1:]).max() < 1e-6
    assert smoother.passed_ticks > 0.95 * (n - 1)


def test_stop_from_high_speed_comes_to_rest_within_the_expected_time():
    velocity = UR3_LIMITS.velocity * np.array([0.95, -0.95, 0.95, -0.95, 0.95, -0.95])
    smoother = JointSmoother(np.zeros(6))
    smoother.reset(np.zeros(6), velocity=velocity)
    ticks, positions = 0, []
    while not smoother.at_rest:
        p, _ = smoother.stop_step()
        positions.append(p.copy())
        ticks += 1
        assert ticks < 1000
    assert ticks * DT <= UR3_LIMITS.stopping_time(velocity) + 2 * DT
    assert not smoother.fault
    # and it stays put afterwards, and refuses tracking until reset
    p, v = smoother.stop_step()
    assert np.allclose(p, positions[-1]) and not np.any(v)
    with pytest.raises(RuntimeError, match="stopping"):
        smoother.update(np.zeros(6))


def test_stop_from_a_fault_state_still_brakes():
    smoother = JointSmoother(np.zeros(6))
    smoother.reset(np.zeros(6), velocity=np.full(6, 1.0))
    smoother.velocity = np.array([np.nan, 1.0, 1.0, 1.0, 1.0, 1.0])  # a corrupted state
    ticks = 0
    while not smoother.at_rest:
        p, _ = smoother.stop_step()
        assert np.all(np.isfinite(p))
        ticks += 1
        assert ticks < 1000
    assert "non-finite" in smoother.fault
    # beyond the velocity limit (e.g. a state taken from a measurement): ruckig brakes first
    smoother = JointSmoother(np.zeros(6))
    smoother.reset(np.zeros(6), velocity=UR3_LIMITS.velocity * 1.3)
    for _ in range(1000):
        smoother.stop_step()
        if smoother.at_rest:
            break
    assert smoother.at_rest


def test_bad_inputs_raise_value_error():
    smoother = JointSmoother(np.zeros(6))
    with pytest.raises(ValueError, match=r"\(6,\)"):
        smoother.update(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        smoother.update(np.full(6, np.nan))
    with pytest.raises(ValueError, match="synchronization"):
        JointSmoother(np.zeros(6), synchronization="fast")
    with pytest.raises(ValueError, match="jerk"):
        JointLimits(jerk=np.zeros(6))


def test_a_state_at_the_acceleration_limit_that_ruckig_raises_on_is_still_tracked():
    """Ruckig 0.19 raises RuckigError ("error in step 1") on this state, recorded in `make demo`
    (joint 6 at its 24 rad/s^2 limit, target 21.6): the smoother must plan on (the current
    acceleration clipped 0.1 % inside the limit), not raise out of the command path."""
    from ruckig import InputParameter, OutputParameter, Ruckig, RuckigError

    current = dict(
        position=[2.548246258057323, -1.713429298785604, 2.201751975495283, -2.092737822403275,
                  -1.441707338566356, -2.075796732827128],
        velocity=[0.006258909773759702, 0.01191027359861051, -0.003430012845103414, -0.007249152044636806,
                  -0.003202828818040559, -0.02101137182210987],
        acceleration=[0.0, -3.066188244614273, 2.483535535387136, 0.0, 0.0, 24.0])
    target = dict(
        position=[2.548273946744322, -1.713423806913355, 2.201762026424058, -2.092772510563231,
                  -1.441726236970488, -2.075729872217939],
        velocity=[0.01003853751169181, -0.009065374662498016, 0.01009846630650735, -0.01321320974989604,
                  -0.008053585594192114, 0.06014281918653719],
        acceleration=[0.9608916842207549, -6.058203917636007, 4.070556307800288, -1.505282682945364,
                      -1.241099123694411, 21.6])
    # The planner itself raises on it (so the check below is not vacuous) ...
    otg, inp, out = Ruckig(6, 0.002), InputParameter(6), OutputParameter(6)
    inp.max_velocity = UR3_LIMITS.velocity.tolist()
    inp.max_acceleration = UR3_LIMITS.acceleration.tolist()
    inp.max_jerk = UR3_LIMITS.jerk.tolist()
    inp.minimum_duration = 0.002
    for key in ("position", "velocity", "acceleration"):
        setattr(inp, f"current_{key}", current[key])
        setattr(inp, f"target_{key}", target[key])
    with pytest.raises(RuckigError):
        otg.update(inp, out)
    # ... and the smoother, in that state, tracks the target on.
    smoother = JointSmoother(current["position"], UR3_LIMITS, pass_through=False)
    smoother.velocity = np.array(current["velocity"])
    smoother.acceleration = np.array(current["acceleration"])
    smoother._continuous = True  # the state at the end of a shaped tick, as in the demo
    position, velocity = smoother.update(target["position"], target["velocity"], target["acceleration"])
    assert smoother.fault == "" and not smoother.stopping
    assert np.all(np.isfinite(position)) and np.all(np.abs(smoother.acceleration) <= UR3_LIMITS.acceleration + 1e-9)
    assert np.abs(position - np.array(current["position"])).max() < 1e-3
