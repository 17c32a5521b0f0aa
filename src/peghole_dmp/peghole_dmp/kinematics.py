"""UR3 kinematics: DH constants, forward kinematics, and guarded inverse kinematics.

Forward kinematics is written out from the published DH table (it is short and the simulated
cell's model is built from the same table, so the two are tested against each other). Inverse
kinematics is the closed form (all eight solutions, the one closest to the current joints) with
what a robot command path needs on top: joint-limit filtering, a singularity guard, and a bound
on how far the chosen solution may be from the current configuration. Both run compiled
(:mod:`.kinematics_kernels`, which says why not through ``ur-analytic-ik``'s binding; that
library is the tests' oracle).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from peghole_dmp import kinematics_kernels as _kernels

#: UR3 DH parameters (Universal Robots' published table), metres and radians.
DH_D = np.array([0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819])
DH_A = np.array([0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

#: Joint names as the UR ROS 2 driver publishes them.
JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
#: UR3 joint position limits (rad): +-360 deg on every joint, wrist 3 infinite on the real
#: robot but limited here to +-360 deg as the driver's URDF does.
JOINT_LOWER = np.full(6, -2 * np.pi)
JOINT_UPPER = np.full(6, 2 * np.pi)
#: UR3 joint speed limits (rad/s): 180 deg/s on the base joints, 360 deg/s on the wrists.
JOINT_VELOCITY_MAX = np.radians([180.0, 180.0, 180.0, 360.0, 360.0, 360.0])
#: Torque limits (N m) from ur_description.
JOINT_TORQUE_MAX = np.array([56.0, 56.0, 28.0, 12.0, 12.0, 12.0])
#: Link masses (kg) from ur_description.
LINK_MASSES = np.array([2.0, 3.42, 1.26, 0.8, 0.8, 0.35])


class IKError(ValueError):
    """No admissible inverse-kinematics solution for a requested pose."""


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``.

    Returns
    -------
    T : ndarray, shape (4, 4)
    """
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def validate_joints(q: np.ndarray, name: str = "q") -> np.ndarray:
    """Return ``q`` as a float array of shape (6,), or raise ValueError naming what is wrong."""
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"{name} must have shape (6,), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} has non-finite values: {q}")
    return q


def forward_kinematics(q: np.ndarray, tcp: np.ndarray | None = None) -> np.ndarray:
    """Pose of the flange (tool0), or of ``tcp`` given in the flange frame, in the base frame.

    Parameters
    ----------
    q : array_like, shape (6,)
        Joint positions (rad).
    tcp : ndarray, shape (4, 4), optional
        TCP transform in the flange frame.

    Returns
    -------
    T : ndarray, shape (4, 4)
    """
    q = validate_joints(q)
    T = np.eye(4)
    for i in range(6):
        T = T @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
    return T if tcp is None else T @ tcp


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (numpy.cross costs ~50x more for this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def singularity_distances(q: np.ndarray) -> np.ndarray:
    """Distances from the UR's three singularities, shape (3,).

    ``[|sin q3| (elbow stretched/folded), |sin q5| (wrist axes 4 and 6 aligned), radial
    distance (m) of the wrist centre from the base axis (shoulder singularity)]``. Closed form
    for the UR geometry, so it is cheap enough to check on every command.
    """
    q = validate_joints(q)
    T = flange_transform(q)
    # The wrist centre (intersection of axes 5 and 6) is d6 behind the flange along its z.
    wrist = T[:3, 3] - DH_D[5] * T[:3, 2]
    # The shoulder singularity: the wrist centre on the base axis (UR's d4 shoulder offset
    # keeps the radial distance away from zero elsewhere).
    radial = float(np.hypot(wrist[0], wrist[1]))
    return np.array([abs(np.sin(q[2])), abs(np.sin(q[4])), radial])


def flange_transform(q: np.ndarray) -> np.ndarray:
    """Flange pose (4, 4) in the base frame, compiled (no validation: the command path's FK)."""
    out = np.empty((4, 4))
    _kernels.dh_chain(np.ascontiguousarray(q, dtype=float), DH_D, DH_A, DH_ALPHA, out)
    return out


def manipulability(q: np.ndarray) -> float:
    """Yoshikawa manipulability sqrt(det(J J^T)) of the flange Jacobian (base frame)."""
    J = geometric_jacobian(q)
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def geometric_jacobian(q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian of the flange in the base frame.

    Returns
    -------
    J : ndarray, shape (6, 6)
        Rows: linear velocity (3), angular velocity (3); columns: joints.
    """
    q = validate_joints(q)
    frames = [np.eye(4)]
    for i in range(6):
        frames.append(frames[-1] @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i]))
    p_end = frames[-1][:3, 3]
    J = np.zeros((6, 6))
    for i in range(6):
        z = frames[i][:3, 2]
        J[:3, i] = cross3(z, p_end - frames[i][:3, 3])
        J[3:, i] = z
    return J


@dataclass(frozen=True)
class IKGuard:
    """Limits an IK solution must respect to be commanded.

    Attributes
    ----------
    max_joint_jump : float
        Largest allowed change of any joint from the reference configuration (rad). A larger
        one means a branch switch or an unreachable target; commanding it would fling the arm.
    min_sin_elbow, min_sin_wrist : float
        Minimum |sin q3| and |sin q5| (elbow and wrist singularities).
    min_wrist_radius : float
        Minimum distance (m) of the wrist centre from the base axis (shoulder singularity).
    """

    max_joint_jump: float = 0.5
    min_sin_elbow: float = 0.05
    min_sin_wrist: float = 0.05
    min_wrist_radius: float = 0.05


def inverse_kinematics(
    T_target: np.ndarray,
    q_reference: np.ndarray,
    tcp: np.ndarray | None = None,
    guard: IKGuard = IKGuard(),
) -> np.ndarray:
    """The admissible IK solution closest to ``q_reference``.

    Parameters
    ----------
    T_target : ndarray, shape (4, 4)
        Desired pose of the TCP (or flange when ``tcp`` is None) in the base frame.
    q_reference : array_like, shape (6,)
        Usually the current joint positions; the solution closest to it is returned, with
        each joint unwrapped by multiples of 2 pi to the nearest equivalent angle.
    tcp : ndarray, shape (4, 4), optional
        TCP transform in the flange frame.
    guard : IKGuard

    Returns
    -------
    q : ndarray, shape (6,)

    Raises
    ------
    ValueError
        Malformed input (shape, non-finite values).
    IKError
        Unreachable pose, every solution outside the joint limits, too far from the
        reference, or near a singularity.
    """
    # This runs at the command rate (500 Hz) and in thousands of rollouts: only the input
    # checks are Python, the solution and its guard are one compiled call.
    T_c = np.ascontiguousarray(T_target, dtype=float)
    if T_c.shape != (4, 4):
        raise ValueError(f"T_target must be a (4, 4) transform, got shape {T_c.shape}")
    ref = np.asarray(q_reference, dtype=float)
    if ref.shape != (6,):
        raise ValueError(f"q_reference must have shape (6,), got {ref.shape}")
    r = ref.tolist()
    if not all(map(math.isfinite, r)):
        raise ValueError(f"q_reference has non-finite values: {r}")
    if tcp is None:
        tcp_inv, with_tcp = _IDENTITY, False
    else:
        tcp_inv, with_tcp = inverse_transform_cached(np.ascontiguousarray(tcp, dtype=float)), True
    q = np.empty(6)
    info = np.empty(3)
    status = _kernels.guarded_ik(T_c, tcp_inv, with_tcp, np.ascontiguousarray(ref), DH_D, DH_A, JOINT_LOWER,
                                 JOINT_UPPER, float(guard.max_joint_jump), float(guard.min_sin_elbow),
                                 float(guard.min_sin_wrist), float(guard.min_wrist_radius), q, info)
    if status == _kernels.IK_OK:
        return q
    raise ik_failure(status, T_c, q, info, guard)


def ik_failure(status: int, T_target: np.ndarray, q: np.ndarray, info: np.ndarray, guard: IKGuard) -> IKError:
    """The :class:`IKError` for a failed :func:`~peghole_dmp.kinematics_kernels.guarded_ik` call.

    ``status`` is the kernel's code (not ``IK_OK``), ``T_target`` (4, 4) its target, ``q`` (6,)
    and ``info`` (3,) what it wrote.
    """
    if status == _kernels.IK_UNREACHABLE:
        return IKError("pose is out of reach")
    if status == _kernels.IK_NONFINITE:
        return IKError(f"IK got a non-finite target: {np.asarray(T_target).tolist()}")
    if status == _kernels.IK_LIMITS:
        return IKError(f"IK solution outside joint limits: {[round(x, 3) for x in q.tolist()]}")
    if status == _kernels.IK_JUMP:
        return IKError(f"IK solution {info[0]:.3f} rad from the reference (limit {guard.max_joint_jump})")
    return IKError(f"IK solution near a singularity (|sin q3|={info[0]:.3f}, |sin q5|={info[1]:.3f}, "
                   f"wrist radius={info[2]:.3f} m)")


_IDENTITY = np.eye(4)
_TCP_INVERSES: dict[bytes, np.ndarray] = {}


def inverse_transform_cached(T: np.ndarray) -> np.ndarray:
    """The inverse of the rigid transform ``T`` (4, 4), cached by value (TCP transforms repeat)."""
    key = T.tobytes()
    inv = _TCP_INVERSES.get(key)
    if inv is None:
        if len(_TCP_INVERSES) > 64:
            _TCP_INVERSES.clear()
        inv = _TCP_INVERSES[key] = _inverse_transform(T)
    return inv


def _inverse_transform(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti
