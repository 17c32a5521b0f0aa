"""Compiled FT300 stand-in arithmetic: the payload-compensated wrench and the noisy reading (numba).

Why compiled: both run once per 2 ms command in every teaching episode and rollout, and on
the bridge's 500 Hz publishing thread. As numpy calls on 3- and 6-vectors (about twenty of
them, ~1 us each for dispatch and temporaries) they cost 20-55 us per reading on a 2-core VM,
a quarter of the budget that the physics leaves; the same arithmetic compiled is about a
microsecond. The formulas are those of :meth:`~peghole_sim_bridge.cell.Cell.true_wrench` and
:class:`~peghole_sim_bridge.ft_sensor.FTSensorModel`, in the same order of operations (only
the two vector-matrix products are summed in index order rather than by BLAS).
"""
from __future__ import annotations

import math

import numba

_f8 = numba.float64
_f8_1d = numba.float64[::1]
_in_1d = numba.types.Array(numba.float64, 1, "C", readonly=True)


@numba.njit(numba.void(_in_1d, numba.int64, numba.int64, _in_1d, numba.boolean, _in_1d, _in_1d, _in_1d, _f8,
                       _in_1d, _f8_1d), cache=True, nogil=True)
def payload_compensated_wrench(sensordata, force_adr, torque_adr, previous, average, site_xmat, subtree_com,
                               site_xpos, payload_mass, gravity, out):
    """Force and torque the flange exerts on the tool, the payload's weight removed, into ``out`` (6,).

    ``site_xmat`` (9,) is the sensor site's row-major rotation; ``previous`` (6,) the raw
    values of the previous physics step, averaged in when ``average``.
    """
    c0, c1, c2 = subtree_com[0] - site_xpos[0], subtree_com[1] - site_xpos[1], subtree_com[2] - site_xpos[2]
    g0, g1, g2 = payload_mass * gravity[0], payload_mass * gravity[1], payload_mass * gravity[2]
    com = (c0 * site_xmat[0] + c1 * site_xmat[3] + c2 * site_xmat[6],
           c0 * site_xmat[1] + c1 * site_xmat[4] + c2 * site_xmat[7],
           c0 * site_xmat[2] + c1 * site_xmat[5] + c2 * site_xmat[8])
    w = (g0 * site_xmat[0] + g1 * site_xmat[3] + g2 * site_xmat[6],
         g0 * site_xmat[1] + g1 * site_xmat[4] + g2 * site_xmat[7],
         g0 * site_xmat[2] + g1 * site_xmat[5] + g2 * site_xmat[8])
    for i in range(3):
        f, m = sensordata[force_adr + i], sensordata[torque_adr + i]
        if average:
            f = 0.5 * (f + previous[i])
            m = 0.5 * (m + previous[3 + i])
        out[i] = f + w[i]
        out[3 + i] = m
    out[3] += com[1] * w[2] - com[2] * w[1]
    out[4] += com[2] * w[0] - com[0] * w[2]
    out[5] += com[0] * w[1] - com[1] * w[0]


@numba.njit(numba.void(_in_1d, _in_1d, _f8_1d, _in_1d, _in_1d, _in_1d, _f8, _f8, _in_1d, _f8_1d),
            cache=True, nogil=True)
def noisy_reading(true_wrench, offset, bias, white_std, bias_std, normals, dt, time_constant, tare, out):
    """FT reading into ``out`` (6,): true + offset + drifting bias + white noise - tare.

    ``normals`` (12,): six for the white noise, six for the bias innovation. When ``dt`` > 0
    the bias takes an exact Ornstein-Uhlenbeck step over ``dt`` (in place).
    """
    if dt > 0:
        a = math.exp(-dt / time_constant)
        s = math.sqrt(1 - a * a)
        for i in range(6):
            bias[i] = a * bias[i] + s * bias_std[i] * normals[6 + i]
    for i in range(6):
        out[i] = true_wrench[i] + offset[i] + bias[i] + white_std[i] * normals[i] - tare[i]


#: Status codes of :func:`servo_setpoint`.
COMMAND_OK, COMMAND_NONFINITE, COMMAND_LIMITS, FEEDFORWARD_NONFINITE = 0, 1, 2, 3


@numba.njit(numba.int64(_in_1d, _in_1d, numba.boolean, _in_1d, _in_1d, _in_1d, _f8_1d), cache=True, nogil=True)
def servo_setpoint(q, qd, with_feedforward, lower, upper, kv_over_kp, ctrl_out):
    """Check a joint command (6,) and write the position actuators' setpoint ``q + (kv/kp) qd``.

    Returns a status code (``COMMAND_*``); ``ctrl_out`` is written only when it is
    ``COMMAND_OK``, so a rejected command never reaches the physics.
    """
    for i in range(6):
        if not math.isfinite(q[i]):
            return COMMAND_NONFINITE
    for i in range(6):
        if q[i] < lower[i] or q[i] > upper[i]:
            return COMMAND_LIMITS
    if with_feedforward:
        for i in range(6):
            if not math.isfinite(qd[i]):
                return FEEDFORWARD_NONFINITE
        for i in range(6):
            ctrl_out[i] = q[i] + kv_over_kp[i] * qd[i]
    else:
        for i in range(6):
            ctrl_out[i] = q[i]
    return COMMAND_OK


@numba.njit(numba.void(_in_1d, numba.int64, numba.int64, _in_1d, numba.boolean, _in_1d, _in_1d, _in_1d, _f8, _in_1d,
                       _in_1d, _f8_1d, _in_1d, _in_1d, _in_1d, _f8, _f8, _in_1d, _f8_1d, _f8_1d), cache=True, nogil=True)
def ft300_reading(sensordata, force_adr, torque_adr, previous, average, site_xmat, subtree_com, site_xpos, payload_mass,
                  gravity, offset, bias, white_std, bias_std, normals, dt, time_constant, tare, true_out, out):
    """:func:`payload_compensated_wrench` into ``true_out`` (6,), then :func:`noisy_reading` of it into ``out`` (6,).

    One call for the cell's every reading (its two parts are each a few flops; the calls were the cost).
    """
    payload_compensated_wrench(sensordata, force_adr, torque_adr, previous, average, site_xmat, subtree_com,
                               site_xpos, payload_mass, gravity, true_out)
    noisy_reading(true_out, offset, bias, white_std, bias_std, normals, dt, time_constant, tare, out)
