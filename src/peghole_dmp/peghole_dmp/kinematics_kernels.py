"""Compiled UR3 forward and inverse kinematics for the 500 Hz command path (numba).

Why not ``ur-analytic-ik`` here: its closed form is right (it stays this module's test oracle,
``tests/unit/test_kinematics.py``), but each call through its binding builds Eigen matrices
and a Python list of numpy arrays for all eight solutions: 20 us per inverse and 5 us per
forward solution on a 2-core VM, and with the guard's Python checks around it 50 us of every
2 ms command, in the teaching hand, the skill executor and every learning rollout. The same
closed form (K. P. Hawkins, "Analytic Inverse Kinematics for the Universal Robots UR-5/UR-10
Arms", 2013, for the UR's DH layout: shoulder pan from the wrist centre, wrists 2 and 3 from
the orientation, then a planar two-link arm for joints 2-4) compiled together with the
guard's checks takes about a microsecond (6-7 us per call from Python, with the argument
checks), allocating only two small scratch arrays.

Signatures are explicit, so the kernels compile (or load from numba's on-disk cache) when
this module is imported, never inside a control loop.
"""
from __future__ import annotations

import math

import numba
import numpy as np

_f8_1d = numba.float64[::1]
_f8_2d = numba.float64[:, ::1]
# Inputs are typed read-only so that frozen arrays pass without a copy (writable ones convert).
_in_1d = numba.types.Array(numba.float64, 1, "C", readonly=True)
_in_2d = numba.types.Array(numba.float64, 2, "C", readonly=True)

#: Status codes of :func:`guarded_ik`.
IK_OK, IK_UNREACHABLE, IK_NONFINITE, IK_LIMITS, IK_JUMP, IK_SINGULAR = 0, 1, 2, 3, 4, 5

_TWO_PI = 2.0 * math.pi


@numba.njit(numba.void(_in_1d, _in_1d, _in_1d, _in_1d, _f8_2d), cache=True, nogil=True)
def dh_chain(q, d, a, alpha, out):
    """``out`` (4, 4) = product over i of Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)."""
    for r in range(4):
        for c in range(4):
            out[r, c] = 1.0 if r == c else 0.0
    A = np.empty((4, 4))
    tmp = np.empty((4, 4))
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
        A[0, 0], A[0, 1], A[0, 2], A[0, 3] = ct, -st * ca, st * sa, a[i] * ct
        A[1, 0], A[1, 1], A[1, 2], A[1, 3] = st, ct * ca, -ct * sa, a[i] * st
        A[2, 0], A[2, 1], A[2, 2], A[2, 3] = 0.0, sa, ca, d[i]
        A[3, 0], A[3, 1], A[3, 2], A[3, 3] = 0.0, 0.0, 0.0, 1.0
        for r in range(4):
            for c in range(4):
                tmp[r, c] = out[r, 0] * A[0, c] + out[r, 1] * A[1, c] + out[r, 2] * A[2, c] + out[r, 3] * A[3, c]
        out[:, :] = tmp


@numba.njit(cache=True, nogil=True)
def _wrap(x):
    """Angle in [-pi, pi)."""
    return (x + math.pi) % _TWO_PI - math.pi


@numba.njit(numba.int64(_in_2d, _in_1d, _in_1d, _f8_2d), cache=True, nogil=True)
def all_solutions(T, d, a, out):
    """The (up to) eight closed-form solutions for the flange pose ``T`` (4, 4).

    Writes one solution per row of ``out`` (8, 6), angles in [-pi, pi); rows whose pose has no
    such branch hold NaN. Returns the number of finite rows. The DH layout is the UR's
    (alpha = pi/2, 0, 0, pi/2, -pi/2, 0; a1 = a4 = a5 = a6 = 0; d2 = d3 = 0).
    """
    d1, d4, d5, d6 = d[0], d[3], d[4], d[5]
    a2, a3 = a[1], a[2]
    r11, r12, r13 = T[0, 0], T[0, 1], T[0, 2]
    r21, r22, r23 = T[1, 0], T[1, 1], T[1, 2]
    r31, r32, r33 = T[2, 0], T[2, 1], T[2, 2]
    px, py, pz = T[0, 3], T[1, 3], T[2, 3]
    for i in range(8):
        for j in range(6):
            out[i, j] = np.nan
    # Shoulder pan: the wrist centre (d6 behind the flange) lies d4 off the arm's plane.
    wx, wy = px - d6 * r13, py - d6 * r23
    radius2 = wx * wx + wy * wy
    if not (radius2 >= d4 * d4):  # also false for NaN
        return 0
    phi = math.atan2(wy, wx)
    off = math.acos(d4 / math.sqrt(radius2)) if radius2 > 0.0 else 0.0
    n = 0
    for s1_branch in range(2):
        t1 = phi + math.pi / 2.0 + (off if s1_branch == 0 else -off)
        c1, s1 = math.cos(t1), math.sin(t1)
        # Wrist 2 from the tool z axis seen in the plane normal to the arm.
        c5 = s1 * r13 - c1 * r23
        u, v = s1 * r11 - c1 * r21, s1 * r12 - c1 * r22
        s5_abs = math.sqrt(u * u + v * v)
        for s5_branch in range(2):
            s5 = s5_abs if s5_branch == 0 else -s5_abs
            t5 = math.atan2(s5, c5)
            sign5 = 1.0 if s5_branch == 0 else -1.0
            # Wrist 3; at the wrist singularity (s5 = 0) it is arbitrary: atan2 of zeros gives 0.
            h1, h2 = c1 * r22 - s1 * r12, s1 * r11 - c1 * r21
            if abs(h1) < 1e-12:
                h1 = 0.0
            if abs(h2) < 1e-12:
                h2 = 0.0
            t6 = math.atan2(sign5 * h1, sign5 * h2)
            c6, s6 = math.cos(t6), math.sin(t6)
            # Joints 2-4 rotate about parallel axes: their sum from the orientation, then a
            # planar two-link arm (a2, a3) reaching the wrist-1 origin.
            a234 = c1 * r11 + s1 * r21
            t234 = math.atan2(c5 * c6 * r31 - s6 * a234, c5 * c6 * a234 + s6 * r31)
            c234, s234 = math.cos(t234), math.sin(t234)
            kc = c1 * px + s1 * py - s234 * d5 + c234 * s5 * d6
            ks = pz - d1 + c234 * d5 + s234 * s5 * d6
            c3 = (ks * ks + kc * kc - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            rest = 1.0 - c3 * c3
            if abs(rest) < 1e-12:
                rest = 0.0
            if rest < 0.0:
                continue  # the arm cannot reach: no elbow branch
            s3_abs = math.sqrt(rest)
            for s3_branch in range(2):
                t3 = math.atan2(s3_abs if s3_branch == 0 else -s3_abs, c3)
                s3, c3b = math.sin(t3), math.cos(t3)
                t2 = math.atan2(ks, kc) - math.atan2(a3 * s3, a3 * c3b + a2)
                t4 = t234 - t2 - t3
                row = 4 * s1_branch + 2 * s5_branch + s3_branch
                out[row, 0], out[row, 1], out[row, 2] = _wrap(t1), _wrap(t2), _wrap(t3)
                out[row, 3], out[row, 4], out[row, 5] = _wrap(t4), _wrap(t5), _wrap(t6)
                n += 1
    return n


@numba.njit(numba.int64(_in_2d, _in_2d, numba.boolean, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d,
                        numba.float64, numba.float64, numba.float64, numba.float64, _f8_1d, _f8_1d),
            cache=True, nogil=True)
def guarded_ik(T_target, tcp_inverse, with_tcp, reference, d, a, lower, upper, max_jump, min_sin_elbow,
               min_sin_wrist, min_wrist_radius, q_out, info):
    """The admissible solution closest to ``reference``, unwrapped next to it.

    ``T_target`` (4, 4) is the TCP pose (flange pose when ``with_tcp`` is false);
    ``tcp_inverse`` (4, 4) the inverse of the TCP in the flange frame. Closest means the
    smallest sum over joints of the angular distance (each joint's difference wrapped to
    [0, pi]). Writes ``q_out`` (6,) and returns a status code (``IK_*``); ``info`` (3,)
    carries the figures an error message names (the jump, or |sin q3|, |sin q5| and the wrist
    radius).
    """
    F = np.empty((4, 4))
    if with_tcp:
        for r in range(4):
            for c in range(4):
                F[r, c] = (T_target[r, 0] * tcp_inverse[0, c] + T_target[r, 1] * tcp_inverse[1, c]
                           + T_target[r, 2] * tcp_inverse[2, c] + T_target[r, 3] * tcp_inverse[3, c])
    else:
        F[:, :] = T_target
    sols = np.empty((8, 6))
    if all_solutions(F, d, a, sols) == 0:
        for j in range(6):
            q_out[j] = np.nan
        return IK_NONFINITE if not np.all(np.isfinite(F)) else IK_UNREACHABLE
    best, best_dist = -1, np.inf
    for i in range(8):
        if not math.isfinite(sols[i, 0]):
            continue
        dist = 0.0
        for j in range(6):
            diff = abs(_wrap(reference[j]) - sols[i, j])
            dist += _TWO_PI - diff if diff > math.pi else diff
        if dist < best_dist:
            best, best_dist = i, dist
    jump = 0.0
    for j in range(6):
        qj = reference[j] + (sols[best, j] - reference[j] + math.pi) % _TWO_PI - math.pi
        q_out[j] = qj
        jump = max(jump, abs(qj - reference[j]))
    info[0] = jump
    for j in range(6):
        if q_out[j] < lower[j] or q_out[j] > upper[j]:
            return IK_LIMITS
    if jump > max_jump:
        return IK_JUMP
    s_elbow, s_wrist = abs(math.sin(q_out[2])), abs(math.sin(q_out[4]))
    r_wrist = math.hypot(F[0, 3] - d[5] * F[0, 2], F[1, 3] - d[5] * F[1, 2])
    if s_elbow < min_sin_elbow or s_wrist < min_sin_wrist or r_wrist < min_wrist_radius:
        info[0], info[1], info[2] = s_elbow, s_wrist, r_wrist
        return IK_SINGULAR
    return IK_OK
