"""The skill executor's compiled tick agrees with the Python it stands in for.

``executor_sense`` against forward kinematics, the TCP product, the wrench filter and
``contact_wrench_at_tcp``; ``pass_through_step`` (inside ``JointSmoother.update``) against the
list arithmetic it replaced; the safety monitor's compiled all-clear checks against its own
Python checks on inputs that break each limit in turn. (``admittance_to_joints`` is the hand's
``hand_command``: tests/unit/test_hand_kernels.py.)
"""
import math

import numpy as np
import pytest

from peghole_dmp import command_kernels as K
from peghole_dmp.admittance import contact_wrench_at_tcp
from peghole_dmp.kinematics import DH_A, DH_ALPHA, DH_D, flange_transform
from peghole_dmp.safety import SafetyLimits, SafetyMonitor
from peghole_dmp.smoothing import UR3_LIMITS, JointSmoother
from peghole_sim_bridge.transforms import rot_from_rotvec

Q_HOME = np.array([0.3, -1.6, 1.7, -1.67, -1.57, 0.2])
TCP = np.eye(4)
TCP[2, 3] = 0.2175
BOX_LO, BOX_HI = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])


def _sense(q, wrench, sensor_in_flange, mode, filtered, box_lo=BOX_LO, box_hi=BOX_HI, gain=0.3):
    out = [np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty(3), np.empty(3)]
    wrench_bin = np.ones(6)
    inside = K.executor_sense(q, wrench, TCP, sensor_in_flange, bool(np.array_equal(sensor_in_flange, np.eye(4))),
                              DH_D, DH_A, DH_ALPHA, box_lo, box_hi, gain, mode, filtered, wrench_bin, *out)
    return inside, wrench_bin, out


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("mode", [K.FILTER_NONE, K.FILTER_START, K.FILTER_UPDATE])
def test_executor_sense_is_fk_tcp_bin_filter_and_contact_wrench(seed, mode):
    rng = np.random.default_rng(seed)
    q, wrench, previous = Q_HOME + rng.normal(0.0, 0.2, 6), rng.normal(0.0, 5.0, 6), rng.normal(0.0, 5.0, 6)
    filtered = previous.copy()
    inside, wrench_bin, (T_flange, T_tcp, sensor, force, moment) = _sense(q, wrench, np.eye(4), mode, filtered)
    assert inside
    F = flange_transform(q)
    np.testing.assert_array_equal(T_flange, F)
    np.testing.assert_array_equal(T_tcp, F @ TCP)  # exact for a translation-only TCP, as the executor's
    np.testing.assert_array_equal(sensor, F)
    np.testing.assert_array_equal(wrench_bin, 1.0 + wrench)
    used = {K.FILTER_NONE: wrench, K.FILTER_START: wrench, K.FILTER_UPDATE: previous + 0.3 * (wrench - previous)}[mode]
    if mode != K.FILTER_NONE:
        np.testing.assert_array_equal(filtered, used)
    else:
        np.testing.assert_array_equal(filtered, previous)  # not touched
    f, m = contact_wrench_at_tcp(used, F[:3, :3], F[:3, 3], (F @ TCP)[:3, 3])
    np.testing.assert_array_equal(force, f)
    np.testing.assert_array_equal(moment, m)


def test_executor_sense_with_the_sensor_off_the_flange():
    rng = np.random.default_rng(7)
    q, wrench = Q_HOME + rng.normal(0.0, 0.2, 6), rng.normal(0.0, 5.0, 6)
    S = np.eye(4)
    S[:3, :3] = rot_from_rotvec(rng.normal(0.0, 0.5, 3))
    S[:3, 3] = [0.0, 0.0, 0.03]
    inside, _bin, (T_flange, T_tcp, sensor, force, moment) = _sense(q, wrench, S, K.FILTER_NONE, np.zeros(6))
    assert inside
    expected = flange_transform(q) @ S
    np.testing.assert_allclose(sensor, expected, rtol=0.0, atol=1e-15)
    f, m = contact_wrench_at_tcp(wrench, sensor[:3, :3], sensor[:3, 3], T_tcp[:3, 3])
    np.testing.assert_array_equal(force, f)
    np.testing.assert_array_equal(moment, m)


@pytest.mark.parametrize("axis", range(3))
def test_executor_sense_outside_the_box_changes_nothing(axis):
    q, wrench = Q_HOME.copy(), np.arange(6.0)
    tcp = (flange_transform(q) @ TCP)[:3, 3]
    box_hi = BOX_HI.copy()
    box_hi[axis] = tcp[axis] - 1e-6
    filtered = np.full(6, 2.0)
    inside, wrench_bin, (_F, T_tcp, _S, _f, _m) = _sense(q, wrench, np.eye(4), K.FILTER_UPDATE, filtered,
                                                         box_hi=box_hi)
    assert not inside
    np.testing.assert_array_equal(T_tcp[:3, 3], tcp)  # the monitor words the failure from it
    np.testing.assert_array_equal(wrench_bin, np.ones(6))
    np.testing.assert_array_equal(filtered, np.full(6, 2.0))


def _list_smoother_step(state, target, margin, dt=0.002):
    """The pass-through test as JointSmoother.update computed it on lists before it was compiled."""
    lower, upper = UR3_LIMITS.lower.tolist(), UR3_LIMITS.upper.tolist()
    q = [lo if x < lo else hi if x > hi else x for x, lo, hi in zip(target.tolist(), lower, upper)]
    inv_dt = 1.0 / dt
    position, velocity, acceleration = state
    v_c = [(x - p) * inv_dt for x, p in zip(q, position)]
    a_c = [(v - vd) * inv_dt for v, vd in zip(v_c, velocity)]
    for v, acc, ad, v_max, a_max, j_max in zip(v_c, a_c, acceleration, UR3_LIMITS.velocity.tolist(),
                                               UR3_LIMITS.acceleration.tolist(), UR3_LIMITS.jerk.tolist()):
        if (abs((acc - ad) * inv_dt) > margin * j_max or abs(acc) > margin * a_max
                or abs(v + acc * abs(acc) / (2.0 * j_max)) > v_max):
            return q, None
    return q, (q, v_c, a_c)


@pytest.mark.parametrize("seed", range(3))
def test_pass_through_is_the_list_arithmetic_it_replaced(seed):
    """A noisy, drifting target stream with occasional steps: every tick's clipped target and,
    when it passes, its setpoint, velocity and acceleration equal the list code's bit for bit."""
    rng = np.random.default_rng(seed)
    smoother = JointSmoother(Q_HOME)
    state = (Q_HOME.tolist(), [0.0] * 6, [0.0] * 6)
    passed = shaped = 0
    offset = 0.0
    for k in range(400):
        if k % 97 == 50:
            offset += 0.002  # a step ruckig must shape
        target = Q_HOME + offset + 0.02 * (1.0 - math.cos(math.pi * 0.002 * k)) + rng.normal(0.0, 1e-7, 6)
        margin = 1.0 if smoother._settled else 0.5
        q, outcome = _list_smoother_step(state, target, margin)
        position, velocity = smoother.update(target)
        np.testing.assert_array_equal(smoother._history[0], q)
        if outcome is not None:
            passed += 1
            np.testing.assert_array_equal(position, outcome[0])
            np.testing.assert_array_equal(velocity, outcome[1])
            np.testing.assert_array_equal(smoother.acceleration, outcome[2])
        else:
            shaped += 1
        # The next tick starts from the smoother's own state, whichever branch produced it.
        state = (smoother._setpoint.tolist(), smoother._discrete_velocity.tolist(),
                 smoother._discrete_acceleration.tolist())
    assert passed > 50 and shaped > 20, (passed, shaped)  # both branches, and hand-overs between them


def test_pass_through_rejects_a_nonfinite_target_without_touching_the_state():
    smoother = JointSmoother(Q_HOME)
    history = smoother._history
    bad = Q_HOME.copy()
    bad[3] = math.nan
    with pytest.raises(ValueError, match="target_position must be finite"):
        smoother.update(bad)
    assert smoother._history is history and smoother._n_targets == 0


def _input_cases(rng):
    lim = SafetyLimits()
    q, wrench = Q_HOME.copy(), np.array([1.0, -2.0, 8.0, 0.1, 0.05, -0.02])
    yield "clear", q, wrench, 1.0, 1.0, 1.0
    yield "stamps none", q, wrench, 1.0, None, None
    for i in range(6):
        bad = q.copy()
        bad[i] = [math.nan, math.inf, -math.inf][i % 3]
        yield f"q[{i}] not finite", bad, wrench, 1.0, 1.0, 1.0
        bad = wrench.copy()
        bad[i] = math.nan
        yield f"wrench[{i}] NaN", q, bad, 1.0, 1.0, 1.0
    yield "time NaN", q, wrench, math.nan, 1.0, 1.0
    yield "backwards", q, wrench, 0.4, 0.4, 0.4
    yield "stale q", q, wrench, 1.0, 1.0 - 1.5 * lim.joint_state_timeout, 1.0
    yield "stale wrench", q, wrench, 1.0, 1.0, 1.0 - 1.5 * lim.wrench_timeout
    yield "q stamp inf", q, wrench, 1.0, math.inf, 1.0
    yield "wrench stamp NaN", q, wrench, 1.0, 1.0, math.nan
    yield "force", q, wrench * (lim.max_force / np.linalg.norm(wrench[:3]) + 0.01), 1.0, 1.0, 1.0
    yield "moment", q, np.r_[wrench[:3], wrench[3:] * (lim.max_moment / np.linalg.norm(wrench[3:]) + 0.01)], 1.0, 1.0, 1.0
    for i in range(6):
        bad = q.copy()
        bad[i] = (1 if i % 2 else -1) * (2 * math.pi - 0.5 * lim.joint_margin)
        yield f"joint {i} in the margin", bad, wrench, 1.0, 1.0, 1.0
    for k in range(20):
        yield f"random {k}", q + rng.normal(0.0, 0.5, 6), rng.normal(0.0, 40.0, 6), 1.0, 1.0 - rng.uniform(0, 0.03), 1.0


def test_input_check_all_clear_agrees_with_the_python_checks():
    for name, q, wrench, t, q_stamp, w_stamp in _input_cases(np.random.default_rng(3)):
        fast, slow = SafetyMonitor(), SafetyMonitor()
        for monitor in (fast, slow):
            monitor.check_inputs(0.5, Q_HOME, np.zeros(6))  # a previous tick at 0.5 s
        # Lists take the Python checks; contiguous float arrays the compiled all-clear first.
        expected = slow.check_inputs(t, q.tolist(), wrench.tolist(), q_stamp, w_stamp)
        got = fast.check_inputs(t, q, wrench, q_stamp, w_stamp)
        assert got == expected, name
        assert (fast.tripped, fast.reason, fast._last_time) == (slow.tripped, slow.reason, slow._last_time), name


def test_command_check_all_clear_agrees_with_the_python_checks():
    lim = SafetyLimits()
    rng = np.random.default_rng(4)
    tcp_inside = np.array([0.3, 0.0, 0.1])
    cases = [("clear", Q_HOME + 0.001, Q_HOME, Q_HOME, tcp_inside), ("no tcp", Q_HOME + 0.001, Q_HOME, Q_HOME, None),
             ("step", Q_HOME + 1.5 * lim.max_joint_step, Q_HOME + lim.max_joint_step, Q_HOME, None),
             ("following", Q_HOME + 0.9 * lim.max_joint_step, Q_HOME + 0.9 * lim.max_joint_step - 0.001,
              Q_HOME - lim.max_following_error, None),
             ("nan", np.r_[Q_HOME[:5], math.nan], Q_HOME, Q_HOME, None),
             ("limit", np.r_[Q_HOME[:5], 2 * math.pi], np.r_[Q_HOME[:5], 2 * math.pi], Q_HOME, None)]
    for axis in range(3):
        outside = tcp_inside.copy()
        outside[axis] = 5.0
        cases.append((f"tcp {axis}", Q_HOME, Q_HOME, Q_HOME, outside))
    cases += [(f"random {k}", Q_HOME + rng.normal(0, 0.01, 6), Q_HOME + rng.normal(0, 0.01, 6),
               Q_HOME + rng.normal(0, 0.03, 6), rng.uniform(-0.3, 0.6, 3)) for k in range(30)]
    for name, command, previous, measured, tcp in cases:
        fast, slow = SafetyMonitor(), SafetyMonitor()
        expected = slow.check_command(1.0, command.tolist(), previous.tolist(), measured.tolist(),
                                      None if tcp is None else tcp.tolist())
        assert fast.check_command(1.0, command, previous, measured, tcp) == expected, name
        assert (fast.tripped, fast.reason) == (slow.tripped, slow.reason), name


def _approach_and_search(shape: str, direction_deg: float, compiled: bool):
    from peghole_dmp.execution import SkillExecutor, run_skill_in_process
    from peghole_dmp.skill_sequence import constant_dmp
    from peghole_learner.skills import execution_config, random_start
    from peghole_sim_bridge.cell import Cell

    config = execution_config()
    cell = Cell()
    random_start(cell, shape, direction_deg, np.random.default_rng(5), seed=5)
    n = 30
    executor = SkillExecutor("hole_search", constant_dmp(3, n), cell.tcp_transform, n_steps=n, config=config)
    executor.compiled_command = compiled
    return run_skill_in_process(cell, executor, config.approach_timeout + 2.0)


def test_the_executors_compiled_command_gives_the_python_classes_setpoints():
    """The executor's arguments to admittance_to_joints (the hold position, the reference, the
    gains and caps of each phase) against CartesianAdmittance.update + pose_matrix +
    inverse_kinematics: a seeded approach, contact probe and hole search, bit for bit."""
    compiled = _approach_and_search("rect", 120.0, True)
    python = _approach_and_search("rect", 120.0, False)
    assert compiled.status == python.status and len(compiled.log.q) > 20
    for name in ("q", "wrench", "tcp_position", "dmp_setpoint"):
        np.testing.assert_array_equal(getattr(compiled.log, name), getattr(python.log, name), err_msg=name)


def test_a_kernel_modules_cache_older_than_a_module_it_calls_is_dropped(tmp_path):
    import os

    from peghole_dmp.kernel_cache import drop_stale_cache

    module, dependency = tmp_path / "caller_kernels.py", tmp_path / "callee_kernels.py"
    module.write_text("")
    dependency.write_text("")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    entries = [cache / name for name in ("caller_kernels.step-12.py311.nbi", "caller_kernels.step-12.py311.1.nbc")]
    others = [cache / "callee_kernels.step-3.py311.nbi", cache / "caller_kernels.cpython-311.pyc"]
    for path in entries + others:
        path.write_text("x")
    for path in entries + others + [module]:
        os.utime(path, (1_000.0, 1_000.0))
    os.utime(dependency, (500.0, 500.0))  # the callee older than the cache: nothing to do
    assert drop_stale_cache(str(module), [str(dependency)]) == 0
    os.utime(dependency, (2_000.0, 2_000.0))  # edited after the caller was cached
    assert drop_stale_cache(str(module), [str(dependency)]) == 2
    assert not any(p.exists() for p in entries) and all(p.exists() for p in others)
