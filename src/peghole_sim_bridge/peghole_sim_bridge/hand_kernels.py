"""Compiled arithmetic of the teaching hand's 500 Hz tick (numba): what it feels, how it commands.

Why compiled and fused: the hand's tick (:meth:`~peghole_sim_bridge.teacher.ScriptedTeacher.tick`)
called forward kinematics, a 4 x 4 product, the wrench filter, the contact-wrench transform,
the admittance step and the inverse kinematics one by one, each a compiled kernel or a numpy
expression on 3-vectors and 4 x 4 transforms: a microsecond of arithmetic and 2-10 us of
argument checks, dispatch and temporaries each, 45 us of every 2 ms command on a 2-core VM.
With the physics at about 50 us per command that made the controller, not MuJoCo, the limit of
``peghole bench sim``. Here the work before the hand's phase logic is one call
(:func:`hand_sense`) and the work after it another (:func:`hand_command`, the skill
executor's :func:`~peghole_dmp.command_kernels.admittance_to_joints`); both call the kernels
the separate functions use (:func:`~peghole_dmp.kinematics_kernels.dh_chain`,
:func:`~peghole_dmp.admittance_kernels.contact_wrench`,
:func:`~peghole_dmp.admittance_kernels.admittance_step`,
:func:`~peghole_dmp.kinematics_kernels.guarded_ik`), so the formulas are theirs. Only the
flange-to-TCP product is summed in index order here, where numpy's ``@`` goes through BLAS:
the two can differ in the last bit.
"""
from __future__ import annotations

import numba
import numpy as np

from peghole_dmp import admittance_kernels, command_kernels, kinematics_kernels
from peghole_dmp.admittance_kernels import contact_wrench, rotation_of
from peghole_dmp.command_kernels import admittance_to_joints, transform_product
from peghole_dmp.kernel_cache import drop_stale_cache
from peghole_dmp.kinematics_kernels import dh_chain

# These kernels compile peghole_dmp's into themselves: recompile after an edit there.
drop_stale_cache(__file__, [admittance_kernels.__file__, command_kernels.__file__, kinematics_kernels.__file__])

_f8 = numba.float64
_f8_1d = numba.float64[::1]
_f8_2d = numba.float64[:, ::1]
_in_1d = numba.types.Array(numba.float64, 1, "C", readonly=True)
_in_2d = numba.types.Array(numba.float64, 2, "C", readonly=True)

#: What the hand commands after its phase logic: one admittance step toward its aim plus its
#: tremor, then the joints (the skill executor's kernel, which the hand shares).
hand_command = admittance_to_joints


@numba.njit(numba.void(_in_1d, _in_1d, _in_2d, _in_1d, _in_1d, _in_1d, _f8_1d, _in_1d, _f8_1d,
                       _f8_2d, _f8_2d, _f8_1d, _f8_1d), cache=True, nogil=True)
def hand_sense(q, wrench, tcp, dh_d, dh_a, dh_alpha, w_filt, tremor_draw, tremor, T_flange, T_tcp, force, moment):
    """What the hand feels at the joints ``q`` (6,) with the FT ``wrench`` (6,).

    Writes the flange pose ``T_flange`` (4, 4), the TCP pose ``T_tcp`` = T_flange ``tcp`` (4, 4),
    and the contact ``force`` and ``moment`` (3,) the plate exerts (world, about the TCP) from the
    filtered wrench; updates in place the wrench filter ``w_filt`` (6,) (w += 0.5 (wrench - w))
    and the hand's tremor ``tremor`` (3,) (t += 0.05 (draw - t)).
    """
    dh_chain(q, dh_d, dh_a, dh_alpha, T_flange)
    transform_product(T_flange, tcp, T_tcp)
    for i in range(6):
        w_filt[i] += 0.5 * (wrench[i] - w_filt[i])
    for i in range(3):
        tremor[i] += 0.05 * (tremor_draw[i] - tremor[i])
    rotation = np.ascontiguousarray(T_flange[:3, :3])
    contact_wrench(w_filt, rotation, T_flange[:3, 3].copy(), T_tcp[:3, 3].copy(), force, moment)


@numba.njit(numba.void(_f8, _f8, _f8, _in_2d, _f8_2d), cache=True, nogil=True)
def turned(x, y, z, rotation, out):
    """``out`` (3, 3) = the rotation of rotation vector (x, y, z) (world) applied to ``rotation`` (3, 3).

    The hand's tilts: Rodrigues' formula (:func:`~peghole_dmp.admittance_kernels.rotation_of`)
    followed by the 3 x 3 product in index order.
    """
    D = np.empty((3, 3))
    rotation_of(x, y, z, D)
    for r in range(3):
        for c in range(3):
            out[r, c] = D[r, 0] * rotation[0, c] + D[r, 1] * rotation[1, c] + D[r, 2] * rotation[2, c]
