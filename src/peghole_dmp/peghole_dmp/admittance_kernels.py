"""Compiled step of :class:`~peghole_dmp.admittance.CartesianAdmittance` (numba).

Why compiled: the law is a few dozen flops per command, but even written on Python scalars
(its previous form) the step cost 22-30 us on a 2-core VM, every 2 ms, in the teaching hand,
the skill executor and every learning rollout. Compiled it is a microsecond plus the call.
The arithmetic is the module docstring's of :mod:`peghole_dmp.admittance`, term for term
(semi-implicit Euler, speed caps, the quaternion log map with Shepperd's branch choice); only
the 3 x 3 products are summed in index order rather than by BLAS, which can differ from
numpy's ``@`` in the last bit.
"""
from __future__ import annotations

import math

import numba

_f8 = numba.float64
_f8_1d = numba.float64[::1]
_f8_2d = numba.float64[:, ::1]
# Inputs are typed read-only so that frozen arrays (gains, constants) pass without a copy;
# writable arrays convert to these types too.
_in_1d = numba.types.Array(numba.float64, 1, "C", readonly=True)
_in_2d = numba.types.Array(numba.float64, 2, "C", readonly=True)


@numba.njit(numba.void(_in_2d, _f8_1d), cache=True, nogil=True)
def rotvec_of(R, out):
    """Principal rotation vector of ``R`` (3, 3) into ``out`` (3,), angle in [0, pi]."""
    r00, r01, r02 = R[0, 0], R[0, 1], R[0, 2]
    r10, r11, r12 = R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22 = R[2, 0], R[2, 1], R[2, 2]
    trace = r00 + r11 + r22
    if trace >= r00 and trace >= r11 and trace >= r22:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 0.0))
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 0.0))
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    vector_norm = math.sqrt(x * x + y * y + z * z)
    if vector_norm < 1e-12:
        scale = 2.0 / w
    else:
        scale = 2.0 * math.atan2(vector_norm, w) / vector_norm
    out[0], out[1], out[2] = scale * x, scale * y, scale * z


@numba.njit(numba.void(_f8, _f8, _f8, _f8_2d), cache=True, nogil=True)
def rotation_of(x, y, z, out):
    """Rodrigues: rotation vector (x, y, z) to ``out`` (3, 3)."""
    angle2 = x * x + y * y + z * z
    if angle2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        angle = math.sqrt(angle2)
        a = math.sin(angle) / angle
        b = (1.0 - math.cos(angle)) / angle2
    out[0, 0], out[0, 1], out[0, 2] = 1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z
    out[1, 0], out[1, 1], out[1, 2] = a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z
    out[2, 0], out[2, 1], out[2, 2] = -a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)


@numba.njit(numba.void(_f8, _f8, _in_1d, _in_1d, _in_1d, _in_2d, _in_1d, _in_1d, _in_2d, _in_1d, _in_1d,
                       _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _in_1d, _f8, _f8, _f8_1d, _f8_1d, _f8_2d, _f8_1d),
            cache=True, nogil=True)
def admittance_step(dt, mass, inertia, position, velocity, rotation, omega, reference, reference_rotation,
                    force, exerted, k, d, moment, exerted_moment, k_r, d_r, v_cap, w_cap,
                    position_out, velocity_out, rotation_out, omega_out):
    """One semi-implicit Euler step of the admittance; writes the four ``*_out`` arrays."""
    for i in range(3):
        velocity_out[i] = ((mass * velocity[i] + dt * (k[i] * (reference[i] - position[i]) + force[i] + exerted[i]))
                           / (mass + dt * d[i]))
    speed = math.sqrt(velocity_out[0] * velocity_out[0] + velocity_out[1] * velocity_out[1]
                      + velocity_out[2] * velocity_out[2])
    if speed > v_cap:
        scale = v_cap / speed
        for i in range(3):
            velocity_out[i] = velocity_out[i] * scale
    # World-frame orientation error R_ref R^T, as a rotation vector.
    E = rotation_out  # scratch until the final product below
    for r in range(3):
        for c in range(3):
            E[r, c] = (reference_rotation[r, 0] * rotation[c, 0] + reference_rotation[r, 1] * rotation[c, 1]
                       + reference_rotation[r, 2] * rotation[c, 2])
    error = omega_out  # scratch, overwritten below
    rotvec_of(E, error)
    e0, e1, e2 = error[0], error[1], error[2]
    for i, ei in enumerate((e0, e1, e2)):
        omega_out[i] = ((inertia[i] * omega[i] + dt * (k_r[i] * ei + moment[i] + exerted_moment[i]))
                        / (inertia[i] + dt * d_r[i]))
    rate = math.sqrt(omega_out[0] * omega_out[0] + omega_out[1] * omega_out[1] + omega_out[2] * omega_out[2])
    if rate > w_cap:
        scale = w_cap / rate
        for i in range(3):
            omega_out[i] = omega_out[i] * scale
    for i in range(3):
        position_out[i] = position[i] + velocity_out[i] * dt
    rotation_of(omega_out[0] * dt, omega_out[1] * dt, omega_out[2] * dt, E)
    D00, D01, D02 = E[0, 0], E[0, 1], E[0, 2]
    D10, D11, D12 = E[1, 0], E[1, 1], E[1, 2]
    D20, D21, D22 = E[2, 0], E[2, 1], E[2, 2]
    for c in range(3):
        a0, a1, a2 = rotation[0, c], rotation[1, c], rotation[2, c]
        rotation_out[0, c] = D00 * a0 + D01 * a1 + D02 * a2
        rotation_out[1, c] = D10 * a0 + D11 * a1 + D12 * a2
        rotation_out[2, c] = D20 * a0 + D21 * a1 + D22 * a2


@numba.njit(numba.void(_in_1d, _in_2d, _in_1d, _in_1d, _f8_1d, _f8_1d), cache=True, nogil=True)
def contact_wrench(reading, sensor_rotation, sensor_position, tcp_position, force_out, moment_out):
    """World-frame contact force and moment about the TCP from a sensor-frame reading (6,)."""
    R = sensor_rotation
    for i in range(3):
        force_out[i] = -(R[i, 0] * reading[0] + R[i, 1] * reading[1] + R[i, 2] * reading[2])
        moment_out[i] = -(R[i, 0] * reading[3] + R[i, 1] * reading[4] + R[i, 2] * reading[5])
    r0 = sensor_position[0] - tcp_position[0]
    r1 = sensor_position[1] - tcp_position[1]
    r2 = sensor_position[2] - tcp_position[2]
    f0, f1, f2 = force_out[0], force_out[1], force_out[2]
    moment_out[0] += r1 * f2 - r2 * f1
    moment_out[1] += r2 * f0 - r0 * f2
    moment_out[2] += r0 * f1 - r1 * f0
