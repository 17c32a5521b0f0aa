r"""Robot-side Cartesian admittance about the TCP (world frame), with per-axis force control.

The UR is a stiff position-controlled arm; compliance comes from an admittance law that turns
the measured contact wrench into a motion of the commanded TCP pose (x, R), integrated at the
command rate (500 Hz) and sent through IK to the joint servo:

    M a + D v = K (x_ref - x) + f_contact + f_exert                  (translation, world)
    J w' + D_r w = K_r log(R_ref R^T) + m_contact + m_exert          (rotation, world, about TCP)

* ``f_contact``, ``m_contact``: the wrench the environment exerts on the tool, world frame,
  moment about the TCP (:func:`contact_wrench_at_tcp` from the FT reading).
* ``f_exert``, ``m_exert``: the wrench the tool should *exert on the environment*. In steady
  contact the law settles where f_contact = -f_exert (+ the spring term), i.e. the peg pushes on
  the environment with f_exert. Pressing 10 N down is f_exert = (0, 0, -10) in the world (z up).
  In the brief's notation ``F_contact - F_ref`` with F_ref = -f_exert.
* Per axis: K > 0 tracks the reference pose with that stiffness (compliant to contact forces);
  K = 0 is pure force control on that axis (the axis moves until the contact force balances
  f_exert; in free space it moves at f_exert / D). The same holds for rotation with K_r and
  m_exert. Gains are per world axis (for a peg pointing down, world z is the peg's axis).

Why these dynamics (the stability reasoning of the simulated cell's freedrive, same law):

* A virtual mass well above the tool's mass. The FT sensor also feels the tool's own inertia
  (m_tool a); a massless law (v = F / D) feeds that back with loop gain m_tool / (D dt), which
  is above 1 for any usefully soft D at 500 Hz; with a virtual mass M the gain is m_tool / M.
* Semi-implicit Euler (the damping uses the new velocity): v' = (M v + dt F) / (M + dt D) is
  stable for any D, and the commanded pose is integrated from the new velocity.
* At most a light wrench smoothing (the executor's default averages the last two 500 Hz
  samples, 2 ms: on the cell the contact force alternates between the two physics steps of a
  tick); anything heavier adds lag inside a stiff contact loop and makes it chatter. The
  damping D already averages the sensor noise (0.15 N / 800 N s/m is 0.2 mm/s).
* A small virtual yaw inertia: the tool's inertia about its own axis is ~0.001 kg m^2; a large
  virtual yaw inertia stores momentum and coasts into the hole's walls.
* Speed caps on |v| and |w|: no wrench, however wrong, can fling the arm.

Per-tick cost matters (thousands of in-process rollouts): the rotation maps are scalar
formulas (math module) on 3x3 matrices, not general-purpose array code.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from peghole_dmp import admittance_kernels as _kernels


__all__ = [
    "AdmittanceGains",
    "CartesianAdmittance",
    "OrientationHold",
    "contact_wrench_at_tcp",
    "rotation_matrix_from_rotvec",
    "rotvec_from_rotation_matrix",
]


def _axis_vector(value, name: str) -> np.ndarray:
    # Contiguous, so the compiled step takes the gains as they are (no per-step conversion).
    array = np.ascontiguousarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(3, float(array))
    if array.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {array.shape}")
    if not np.all(np.isfinite(array)) or np.any(array < 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {array}")
    return array


@dataclass(frozen=True)
class AdmittanceGains:
    """Gains of :class:`CartesianAdmittance`, per world axis.

    Attributes
    ----------
    mass : float
        Virtual mass M (kg); several times the 1.35 kg tool (see the module docstring).
    inertia : ndarray, shape (3,)
        Virtual rotational inertia J per world axis (kg m^2): about 4x the tool's inertia about
        the peg tip for tilt; small about the peg axis (world z for a peg pointing down).
    stiffness : ndarray, shape (3,)
        K (N/m); 0 on an axis = force control on that axis.
    damping : ndarray, shape (3,)
        D (N s/m). Free-space speed under force control is |f_exert| / D.
    rotational_stiffness : ndarray, shape (3,)
        K_r (N m/rad); 0 = moment control on that axis.
    rotational_damping : ndarray, shape (3,)
        D_r (N m s/rad).
    max_speed : float
        Cap on |v| (m/s).
    max_angular_speed : float
        Cap on |w| (rad/s).
    """

    mass: float = 5.0
    inertia: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1, 0.005]))
    stiffness: np.ndarray = field(default_factory=lambda: np.array([2000.0, 2000.0, 2000.0]))
    damping: np.ndarray = field(default_factory=lambda: np.array([800.0, 800.0, 800.0]))
    rotational_stiffness: np.ndarray = field(default_factory=lambda: np.array([6.0, 6.0, 2.0]))
    rotational_damping: np.ndarray = field(default_factory=lambda: np.array([0.6, 0.6, 0.3]))
    max_speed: float = 0.05
    max_angular_speed: float = 0.6

    def __post_init__(self):
        for name in ("mass", "max_speed", "max_angular_speed"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"AdmittanceGains.{name} must be a positive finite number, got {value!r}")
            object.__setattr__(self, name, value)
        for name in ("inertia", "stiffness", "damping", "rotational_stiffness", "rotational_damping"):
            object.__setattr__(self, name, _axis_vector(getattr(self, name), f"AdmittanceGains.{name}"))
        if np.any(self.inertia <= 0.0):
            raise ValueError(f"AdmittanceGains.inertia must be > 0 on every axis, got {self.inertia}")

    def with_(self, **changes) -> "AdmittanceGains":
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)


def rotation_matrix_from_rotvec(rotvec) -> np.ndarray:
    """Exp map (Rodrigues): rotation vector (axis * angle, rad) to a rotation matrix.

    Below an angle of 1e-8 rad the second-order series R = I + [r]x + [r]x^2 / 2 (exact to
    ~1e-24 there). Compiled (:func:`.admittance_kernels.rotation_of`).

    Parameters
    ----------
    rotvec : array-like, shape (3,)

    Returns
    -------
    R : ndarray, shape (3, 3)
    """
    out = np.empty((3, 3))
    _kernels.rotation_of(float(rotvec[0]), float(rotvec[1]), float(rotvec[2]), out)
    return out


def rotvec_from_rotation_matrix(R) -> np.ndarray:
    """Log map: rotation matrix to its principal rotation vector (angle in [0, pi]).

    Goes through the quaternion (Shepperd's branch choice), which stays accurate both for tiny
    angles and near pi, where the trace formula loses precision. Compiled
    (:func:`.admittance_kernels.rotvec_of`).

    Parameters
    ----------
    R : array-like, shape (3, 3)

    Returns
    -------
    rotvec : ndarray, shape (3,)
    """
    out = np.empty(3)
    _kernels.rotvec_of(_mat3(R), out)
    return out


def contact_wrench_at_tcp(reading, sensor_rotation, sensor_position, tcp_position):
    """Wrench the environment exerts on the tool, in the world frame, about the TCP.

    The FT reading is the force the flange exerts on the tool (payload-compensated, sensor
    frame; +Fz when pressing down with the tool z pointing down). Quasi-statically the
    environment's wrench on the tool balances it, hence the minus sign; the moment is moved
    from the sensor origin to the TCP.

    Parameters
    ----------
    reading : array-like, shape (6,)
        FT reading (fx, fy, fz, mx, my, mz), sensor frame.
    sensor_rotation : ndarray, shape (3, 3)
        Sensor frame orientation in the world.
    sensor_position : ndarray, shape (3,)
        Sensor origin in the world.
    tcp_position : ndarray, shape (3,)
        TCP in the world.

    Returns
    -------
    force : ndarray, shape (3,)
        World frame, N.
    moment : ndarray, shape (3,)
        World frame, about the TCP, N m.
    """
    reading = np.ascontiguousarray(reading, dtype=float)
    if reading.shape != (6,):
        raise ValueError(f"reading must have shape (6,), got {reading.shape}")
    force, moment_at_tcp = np.empty(3), np.empty(3)
    _kernels.contact_wrench(reading, _mat3(sensor_rotation), _vec3(sensor_position), _vec3(tcp_position),
                            force, moment_at_tcp)
    return force, moment_at_tcp


class CartesianAdmittance:
    """Second-order Cartesian admittance of the commanded TCP pose (see the module docstring).

    Parameters
    ----------
    position : array-like, shape (3,)
        Initial commanded TCP position (world, m).
    rotation : array-like, shape (3, 3)
        Initial commanded TCP orientation (world).
    gains : AdmittanceGains, optional

    Attributes
    ----------
    position : ndarray, shape (3,)
        Commanded TCP position x.
    rotation : ndarray, shape (3, 3)
        Commanded TCP orientation R.
    velocity : ndarray, shape (3,)
        v (m/s).
    angular_velocity : ndarray, shape (3,)
        w (rad/s, world frame).
    """

    def __init__(self, position, rotation, gains: AdmittanceGains | None = None):
        self.gains = gains or AdmittanceGains()
        self.reset(position, rotation)

    def reset(self, position, rotation, velocity=None, angular_velocity=None) -> None:
        """Restart from a pose, at rest unless velocities are given.

        Parameters
        ----------
        position : array-like, shape (3,)
        rotation : array-like, shape (3, 3)
        velocity, angular_velocity : array-like, shape (3,), optional
        """
        position = np.asarray(position, dtype=float)
        rotation = np.asarray(rotation, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(f"position must be finite with shape (3,), got {position}")
        if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
            raise ValueError(f"rotation must be a finite (3, 3) matrix, got shape {rotation.shape}")
        if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6:
            raise ValueError("rotation must be orthonormal")
        self.position = position.copy()
        self.rotation = rotation.copy()
        self.velocity = np.zeros(3) if velocity is None else np.asarray(velocity, dtype=float).copy()
        self.angular_velocity = (
            np.zeros(3) if angular_velocity is None else np.asarray(angular_velocity, dtype=float).copy()
        )

    def pose_matrix(self) -> np.ndarray:
        """The commanded TCP pose as a homogeneous transform, shape (4, 4)."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T

    def update(
        self,
        dt: float,
        reference_position,
        reference_rotation,
        contact_force,
        contact_moment,
        exerted_force=None,
        exerted_moment=None,
        *,
        stiffness=None,
        rotational_stiffness=None,
        damping=None,
        rotational_damping=None,
        max_speed: float | None = None,
        max_angular_speed: float | None = None,
    ):
        """Advance the commanded pose by ``dt`` (semi-implicit Euler).

        Parameters
        ----------
        dt : float
            Command period (s), e.g. 0.002.
        reference_position : ndarray, shape (3,)
            x_ref (world); irrelevant on axes with zero stiffness.
        reference_rotation : ndarray, shape (3, 3)
            R_ref (world); irrelevant on axes with zero rotational stiffness.
        contact_force, contact_moment : ndarray, shape (3,)
            Wrench the environment exerts on the tool, world, about the TCP.
        exerted_force, exerted_moment : ndarray, shape (3,), optional
            Wrench the tool should exert on the environment (world); default zero.
        stiffness, rotational_stiffness, damping, rotational_damping : ndarray, shape (3,), optional
            Per-call overrides of the gains (e.g. K = 0 on force-controlled axes).
        max_speed, max_angular_speed : float, optional
            Per-call overrides of the speed caps.

        Returns
        -------
        position : ndarray, shape (3,)
            New commanded TCP position (the attribute itself: copy it to keep it).
        rotation : ndarray, shape (3, 3)
            New commanded TCP orientation (the attribute itself).
        """
        g = self.gains  # validated contiguous (3,) float arrays: only the overrides are converted
        k = g.stiffness if stiffness is None else _vec3(stiffness)
        k_r = g.rotational_stiffness if rotational_stiffness is None else _vec3(rotational_stiffness)
        d = g.damping if damping is None else _vec3(damping)
        d_r = g.rotational_damping if rotational_damping is None else _vec3(rotational_damping)
        v_cap = g.max_speed if max_speed is None else max_speed
        w_cap = g.max_angular_speed if max_angular_speed is None else max_angular_speed
        position, velocity = np.empty(3), np.empty(3)
        rotation, omega = np.empty((3, 3)), np.empty(3)
        _kernels.admittance_step(
            float(dt), g.mass, g.inertia, self.position, self.velocity, self.rotation, self.angular_velocity,
            _vec3(reference_position), _mat3(reference_rotation), _vec3(contact_force),
            _ZERO3 if exerted_force is None else _vec3(exerted_force), k, d, _vec3(contact_moment),
            _ZERO3 if exerted_moment is None else _vec3(exerted_moment), k_r, d_r,
            float(v_cap), float(w_cap), position, velocity, rotation, omega)
        # New arrays every step: callers may keep the previous pose.
        self.position, self.velocity, self.rotation, self.angular_velocity = position, velocity, rotation, omega
        return self.position, self.rotation


class OrientationHold:
    """Integral correction of a commanded orientation against the servo's static deflection.

    The joint servo is stiff but not rigid: a peg pressed on the plate with 10 N, or an arm
    lowering at 5 mm/s, sits 0.07-0.1 degrees off its commanded orientation (measured on the
    cell). Across a 30 mm peg face that is 0.05 mm, more than the contact's give, so the face
    meets the plate at one corner, the same corner whatever the hole's direction. Holding the
    peg flat needs the measured orientation (forward kinematics of the measured joints) in the
    loop: each update turns the command by ``gain`` times the remaining error, the correction
    bounded by ``limit`` (rad) so that a wrong measurement cannot turn the tool far.

    Parameters
    ----------
    gain : float
        Fraction of the measured error added to the correction per update, in (0, 1].
    limit : float
        Largest correction (rad).

    Attributes
    ----------
    correction_ : ndarray, shape (3,)
        Current correction (rotation vector, world frame), applied on the left.
    """

    def __init__(self, gain: float = 0.1, limit: float = math.radians(1.0)):
        if not (0.0 < float(gain) <= 1.0):
            raise ValueError(f"gain must be in (0, 1], got {gain!r}")
        if not (math.isfinite(float(limit)) and float(limit) > 0.0):
            raise ValueError(f"limit must be a positive angle in rad, got {limit!r}")
        self.gain = float(gain)
        self.limit = float(limit)
        self.correction_ = np.zeros(3)

    def update(self, desired, measured) -> np.ndarray:
        """The command (3, 3) that brings the ``measured`` orientation (3, 3) to ``desired`` (3, 3)."""
        error = rotvec_from_rotation_matrix(np.asarray(desired) @ np.asarray(measured).T)
        if np.all(np.isfinite(error)):
            c = self.correction_ + self.gain * error
            norm = float(np.linalg.norm(c))
            self.correction_ = c if norm <= self.limit else c * (self.limit / norm)
        return rotation_matrix_from_rotvec(self.correction_) @ desired


_ZERO3 = np.zeros(3)  # read by the kernel, never written


def _vec3(value) -> np.ndarray:
    """A contiguous float (3,) array (no copy when it already is one)."""
    v = np.ascontiguousarray(value, dtype=float)
    if v.shape != (3,):
        raise ValueError(f"expected a 3-vector, got shape {v.shape}")
    return v


def _mat3(value) -> np.ndarray:
    """A contiguous float (3, 3) array (no copy when it already is one)."""
    m = np.ascontiguousarray(value, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"expected a (3, 3) matrix, got shape {m.shape}")
    return m
