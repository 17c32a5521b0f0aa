"""Compiled arithmetic of the skill executor's 500 Hz tick (numba): sense, command, smooth, check.

Why compiled and fused: :meth:`~peghole_dmp.execution.SkillExecutor.tick` called forward
kinematics, a 4 x 4 product, the workspace check, the wrench filter, the contact-wrench
transform, the admittance step, the pose matrix, the IK, the smoother's pass-through test and
the safety monitor's input and command checks one by one, each a compiled kernel or Python on
six-element lists behind argument checks: about 130 us of every 2 ms command on a 2-core VM,
more than the two physics steps of the cell, in every learning rollout (thousands per
``peghole reproduce``) and on the node graph. Each function here does the arithmetic of one
of those steps, or of a run of them, in one call; the Python around it keeps every decision
that is not arithmetic (the executor's phases, ruckig's shaped motion, the stop), and every
failure goes back to the original Python, which finds the same failure and words its message.

Each function is the arithmetic of the code it stands in for, operation for operation (the
same IEEE operations in the same order, no fast-math), so the executor's setpoints are
bit-identical to the unfused path (``tests/unit/test_command_kernels.py``), with one
exception: 4 x 4 products are summed in index order where numpy's ``@`` uses BLAS, which agree
exactly for this cell's TCP and sensor frames (:func:`transform_product`). Signatures are
explicit: the kernels compile (or load from numba's on-disk cache) on import, never in a
control loop.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from peghole_dmp import admittance_kernels, kinematics_kernels
from peghole_dmp.admittance_kernels import admittance_step, contact_wrench
from peghole_dmp.kernel_cache import drop_stale_cache
from peghole_dmp.kinematics import DH_A, DH_D, JOINT_LOWER, JOINT_UPPER, IKGuard
from peghole_dmp.kinematics_kernels import IK_OK, dh_chain, guarded_ik

# These kernels compile the two modules' kernels into themselves: recompile after an edit there.
drop_stale_cache(__file__, [admittance_kernels.__file__, kinematics_kernels.__file__])

__all__ = ["IK_OK", "ARM_KINEMATICS", "ZERO3", "ik_guard_array", "is_float_vector", "executor_sense",
           "admittance_to_joints", "transform_product", "pass_through_step", "inputs_within_limits",
           "command_within_limits"]

_f8 = numba.float64
_i8 = numba.int64
_b1 = numba.boolean
_f8_1d = numba.float64[::1]
_f8_2d = numba.float64[:, ::1]
_in_1d = numba.types.Array(numba.float64, 1, "C", readonly=True)
_in_2d = numba.types.Array(numba.float64, 2, "C", readonly=True)

#: Rows of the ``kinematics`` argument of :func:`admittance_to_joints`.
KIN_D, KIN_A, KIN_LOWER, KIN_UPPER = 0, 1, 2, 3
#: Entries of the ``guard`` argument of :func:`admittance_to_joints` (:class:`~peghole_dmp.kinematics.IKGuard`).
GUARD_JUMP, GUARD_SIN_ELBOW, GUARD_SIN_WRIST, GUARD_WRIST_RADIUS = 0, 1, 2, 3
#: The UR3's kinematics as :func:`admittance_to_joints` takes them (rows KIN_*).
ARM_KINEMATICS = np.ascontiguousarray(np.vstack([DH_D, DH_A, JOINT_LOWER, JOINT_UPPER]), dtype=float)
ARM_KINEMATICS.setflags(write=False)
#: A zero 3-vector for read-only kernel arguments (no exerted force or moment, no offset).
ZERO3 = np.zeros(3)
ZERO3.setflags(write=False)


def ik_guard_array(guard: IKGuard) -> np.ndarray:
    """``guard`` as :func:`admittance_to_joints` takes it (entries GUARD_*), read-only."""
    array = np.array([guard.max_joint_jump, guard.min_sin_elbow, guard.min_sin_wrist, guard.min_wrist_radius],
                     dtype=float)
    array.setflags(write=False)
    return array


def is_float_vector(value, size: int) -> bool:
    """True for a contiguous float64 array of shape (size,): what the kernels take without conversion."""
    return (type(value) is np.ndarray and value.shape == (size,) and value.dtype == np.float64
            and value.flags.c_contiguous)


#: Wrench filter modes of :func:`executor_sense`: none, start the filter at this reading, filter.
FILTER_NONE, FILTER_START, FILTER_UPDATE = 0, 1, 2
#: Results of :func:`pass_through_step`.
TARGET_NOT_FINITE, TARGET_SHAPED, TARGET_PASSED = -1, 0, 1


@numba.njit(numba.void(_in_2d, _in_2d, _f8_2d), cache=True, nogil=True)
def transform_product(A, B, out):
    """``out`` (4, 4) = ``A`` ``B``, summed in index order.

    numpy's ``@`` goes through BLAS, which can round differently in the last bit: for this cell's
    TCP (a translation along the flange's z only) the two agree exactly (tested on random
    poses), for a general transform they mostly do not.
    """
    for r in range(4):
        for c in range(4):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c] + A[r, 3] * B[3, c]


@numba.njit(_b1(_in_1d, _in_1d, _in_2d, _in_2d, _b1, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _f8, _i8,
                _f8_1d, _f8_1d, _f8_2d, _f8_2d, _f8_2d, _f8_1d, _f8_1d), cache=True, nogil=True)
def executor_sense(q, wrench, tcp, sensor_in_flange, sensor_at_flange, dh_d, dh_a, dh_alpha, box_lo, box_hi,
                   filter_gain, filter_mode, filtered, wrench_bin, T_flange, T_tcp, sensor, force, moment):
    """What the executor measures at the joints ``q`` (6,) with the FT ``wrench`` (6,).

    Writes the flange pose ``T_flange`` (4, 4), the TCP pose ``T_tcp`` = T_flange ``tcp``, the
    sensor pose ``sensor`` = T_flange ``sensor_in_flange`` (T_flange itself when
    ``sensor_at_flange``). Returns False, with nothing else changed, when the TCP lies outside
    the workspace box [``box_lo``, ``box_hi``] (3,) (NaN included). Otherwise adds the wrench to
    ``wrench_bin`` (6,), filters it (``filter_mode``: ``FILTER_NONE`` uses the reading itself,
    ``FILTER_START`` copies it into ``filtered`` (6,), ``FILTER_UPDATE`` does filtered +=
    ``filter_gain`` (wrench - filtered)), writes the world-frame contact ``force`` and ``moment``
    about the TCP (3,) of the used wrench, and returns True.
    """
    dh_chain(q, dh_d, dh_a, dh_alpha, T_flange)
    transform_product(T_flange, tcp, T_tcp)
    for i in range(3):
        x = T_tcp[i, 3]
        if not (box_lo[i] <= x <= box_hi[i]):
            return False
    if sensor_at_flange:
        sensor[:, :] = T_flange
    else:
        transform_product(T_flange, sensor_in_flange, sensor)
    for i in range(6):
        wrench_bin[i] += wrench[i]
    if filter_mode == FILTER_START:
        for i in range(6):
            filtered[i] = wrench[i]
    elif filter_mode == FILTER_UPDATE:
        for i in range(6):
            filtered[i] += filter_gain * (wrench[i] - filtered[i])
    used = wrench if filter_mode == FILTER_NONE else filtered
    contact_wrench(used, np.ascontiguousarray(sensor[:3, :3]), sensor[:3, 3].copy(), T_tcp[:3, 3].copy(),
                   force, moment)
    return True


@numba.njit(_i8(_f8, _f8, _in_1d, _in_1d, _in_1d, _in_2d, _in_1d, _in_1d, _in_1d, _in_2d,
                _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _f8, _f8,
                _f8_1d, _f8_1d, _f8_2d, _f8_1d, _in_2d, _in_1d, _in_2d, _in_1d,
                _f8_2d, _f8_1d, _f8_1d, _f8_1d), cache=True, nogil=True)
def admittance_to_joints(dt, mass, inertia, position, velocity, rotation, omega, reference, offset, reference_rotation,
                         force, exerted, k, d, moment, exerted_moment, k_r, d_r, v_cap, w_cap,
                         position_out, velocity_out, rotation_out, omega_out, tcp_inverse, q_reference, kinematics,
                         guard, T_command, q_out, qd_out, info):
    """One admittance step toward ``reference + offset``, then the joints that command it.

    The admittance arguments are :func:`~peghole_dmp.admittance_kernels.admittance_step`'s (the
    reference position is ``reference`` + ``offset``: the teaching hand's aim plus its tremor,
    the executor's hold position plus zeros); the new state goes to the four ``*_out`` arrays.
    The new commanded TCP pose is written to ``T_command`` (4, 4) and solved by
    :func:`~peghole_dmp.kinematics_kernels.guarded_ik` next to ``q_reference`` (6,) with
    ``kinematics`` (4, 6: DH d, DH a, lower and upper joint limits) and ``guard`` (4,: max jump,
    min |sin q3|, min |sin q5|, min wrist radius). Writes ``q_out`` (6,), ``qd_out`` = (q_out -
    q_reference) / dt and ``info`` (3,), and returns guarded_ik's status.
    """
    target = np.empty(3)
    for i in range(3):
        target[i] = reference[i] + offset[i]
    admittance_step(dt, mass, inertia, position, velocity, rotation, omega, target, reference_rotation, force,
                    exerted, k, d, moment, exerted_moment, k_r, d_r, v_cap, w_cap,
                    position_out, velocity_out, rotation_out, omega_out)
    for r in range(3):
        for c in range(3):
            T_command[r, c] = rotation_out[r, c]
        T_command[r, 3] = position_out[r]
        T_command[3, r] = 0.0
    T_command[3, 3] = 1.0
    status = guarded_ik(T_command, tcp_inverse, True, q_reference, kinematics[KIN_D], kinematics[KIN_A],
                        kinematics[KIN_LOWER], kinematics[KIN_UPPER], guard[GUARD_JUMP], guard[GUARD_SIN_ELBOW],
                        guard[GUARD_SIN_WRIST], guard[GUARD_WRIST_RADIUS], q_out, info)
    for j in range(6):
        qd_out[j] = (q_out[j] - q_reference[j]) / dt
    return status


@numba.njit(_i8(_in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _f8, _f8, _b1,
                _f8_1d, _f8_1d, _f8_1d), cache=True, nogil=True)
def pass_through_step(target, lower, upper, setpoint, velocity, acceleration, v_max, a_max, j_max, margin, inv_dt,
                      try_pass, q_out, v_out, a_out):
    """The smoother's target clipping and pass-through test (:meth:`~peghole_dmp.smoothing.JointSmoother.update`).

    ``target`` (6,) is clipped into [``lower``, ``upper``] into ``q_out``. With ``try_pass``, the
    backward differences from the last ``setpoint`` and its discrete ``velocity`` and
    ``acceleration`` (6,) go to ``v_out`` and ``a_out``, and the target passes when on every
    joint |jerk| <= margin ``j_max``, |acceleration| <= margin ``a_max`` and the velocity after
    braking the acceleration to zero stays within ``v_max``. Returns ``TARGET_NOT_FINITE``
    (nothing written), ``TARGET_PASSED`` or ``TARGET_SHAPED`` (ruckig must shape it, or
    ``try_pass`` is False).
    """
    total = 0.0
    for i in range(6):
        total += target[i]
    if not math.isfinite(total):
        return TARGET_NOT_FINITE
    for i in range(6):
        x = target[i]
        q_out[i] = lower[i] if x < lower[i] else upper[i] if x > upper[i] else x
    if not try_pass:
        return TARGET_SHAPED
    for i in range(6):
        v_out[i] = (q_out[i] - setpoint[i]) * inv_dt
    for i in range(6):
        a_out[i] = (v_out[i] - velocity[i]) * inv_dt
    for i in range(6):
        v, acc = v_out[i], a_out[i]
        if (abs((acc - acceleration[i]) * inv_dt) > margin * j_max[i] or abs(acc) > margin * a_max[i]
                or abs(v + acc * abs(acc) / (2.0 * j_max[i])) > v_max[i]):
            return TARGET_SHAPED
    return TARGET_PASSED


@numba.njit(cache=True, nogil=True)
def _sum_finite(x):
    # One check per vector, as the monitor's: the running sum is NaN/inf whenever an element is.
    total = 0.0
    for i in range(x.shape[0]):
        total += x[i]
    return math.isfinite(total)


@numba.njit(cache=True, nogil=True)
def _joints_within(q, lower, upper):
    for i in range(6):
        if q[i] < lower[i] or q[i] > upper[i]:
            return False
    return True


@numba.njit(_b1(_f8, _b1, _f8, _in_1d, _in_1d, _b1, _f8, _f8, _b1, _f8, _f8, _f8, _f8, _in_1d, _in_1d),
            cache=True, nogil=True)
def inputs_within_limits(t, has_last_time, last_time, q, wrench, has_q_stamp, q_stamp, q_age_limit, has_wrench_stamp,
                         wrench_stamp, wrench_age_limit, max_force, max_moment, lower, upper):
    """True when :meth:`~peghole_dmp.safety.SafetyMonitor.check_inputs` would pass this tick.

    ``last_time`` is the previous tick's time (when ``has_last_time``), ``q_stamp`` /
    ``wrench_stamp`` the measurement times (checked when given: ``has_*``), ``q_age_limit`` /
    ``wrench_age_limit`` their timeouts, ``lower`` / ``upper`` (6,) the joint limits minus the
    margin. False on anything the monitor would trip on (the monitor then runs its own checks,
    which name it).
    """
    if not math.isfinite(t) or not _sum_finite(q) or not _sum_finite(wrench):
        return False
    if has_last_time and t < last_time:
        return False
    if has_q_stamp and (not math.isfinite(q_stamp) or t - q_stamp > q_age_limit):
        return False
    if has_wrench_stamp and (not math.isfinite(wrench_stamp) or t - wrench_stamp > wrench_age_limit):
        return False
    fx, fy, fz = wrench[0], wrench[1], wrench[2]
    if math.sqrt(fx * fx + fy * fy + fz * fz) > max_force:
        return False
    mx, my, mz = wrench[3], wrench[4], wrench[5]
    if math.sqrt(mx * mx + my * my + mz * mz) > max_moment:
        return False
    return _joints_within(q, lower, upper)


@numba.njit(_b1(_in_1d, _in_1d, _in_1d, _in_1d, _b1, _in_1d, _in_1d, _in_1d, _in_1d, _f8, _f8),
            cache=True, nogil=True)
def command_within_limits(q_command, q_previous, q_measured, tcp_command, check_tcp, lower, upper, box_lo, box_hi,
                          max_step, max_following_error):
    """True when :meth:`~peghole_dmp.safety.SafetyMonitor.check_command` would pass this setpoint.

    All joint arrays (6,); ``tcp_command`` (3,) is checked against the box [``box_lo``,
    ``box_hi``] only with ``check_tcp``.
    """
    if not _sum_finite(q_command) or not _joints_within(q_command, lower, upper):
        return False
    step = 0.0
    error = 0.0
    for i in range(6):
        step = max(step, abs(q_command[i] - q_previous[i]))
        error = max(error, abs(q_command[i] - q_measured[i]))
    if step > max_step or error > max_following_error:
        return False
    if check_tcp:
        for i in range(3):
            if not (box_lo[i] <= tcp_command[i] <= box_hi[i]):
                return False
    return True
