"""Freedrive emulation: the compliant arm a person guides during kinesthetic teaching.

A UR in freedrive yields to the forces on it. Here the "hand" is a Cartesian spring toward a
scripted pose plus a scripted push, and the arm's compliance is an admittance law on the sum of
the hand wrench and the measured contact wrench (from the FT sensor):

    M a + D v = K (x_hand - x) + F_hand + F_contact          (translation, world, at the TCP)
    J w' + D_r w = K_r log(R_hand R^T) + M_hand + M_contact   (rotation, world, about the TCP)

integrated (semi-implicit Euler) at the command rate, then turned into joint setpoints by IK
for the stiff position servo. The virtual mass matters: the sensor also feels the tool's own
inertia, and a massless law (v = F / D) feeds that back with gain m_tool / (D dt), which is
above 1 for any usefully soft D at 500 Hz; with M several times the tool mass the gain is
m_tool / M. Velocities are bounded so no command can fling the arm.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from peghole_dmp.kinematics import cross3

from peghole_sim_bridge.transforms import rot_from_rotvec, rotvec_from_rot


@dataclass
class AdmittanceGains:
    """Stiffness K (N/m, N m/rad), damping D (N s/m, N m s/rad) per world axis."""

    mass: float = 5.0  # kg, several times the 1.35 kg tool (see module docstring)
    # kg m^2 per world axis: about 4x the tool's inertia about the peg tip for tilt; the tool's
    # inertia about its own axis is ~0.001, and a large virtual yaw inertia coasts into walls.
    inertia: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1, 0.005]))
    k_lin: np.ndarray = field(default_factory=lambda: np.array([2000.0, 2000.0, 2000.0]))
    d_lin: np.ndarray = field(default_factory=lambda: np.array([800.0, 800.0, 800.0]))
    k_rot: np.ndarray = field(default_factory=lambda: np.array([6.0, 6.0, 2.0]))
    d_rot: np.ndarray = field(default_factory=lambda: np.array([0.6, 0.6, 0.3]))  # yaw: damping ratio ~0.5 against a peg in its slot
    v_max: float = 0.05
    w_max: float = 0.6


class CartesianAdmittance:
    """First-order Cartesian admittance about the TCP.

    Parameters
    ----------
    pos : ndarray, shape (3,)
        Initial commanded TCP position (world).
    rot : ndarray, shape (3, 3)
        Initial commanded TCP orientation (world).
    """

    def __init__(self, pos: np.ndarray, rot: np.ndarray, gains: AdmittanceGains | None = None):
        self.pos = np.asarray(pos, dtype=float).copy()
        self.rot = np.asarray(rot, dtype=float).copy()
        self.gains = gains or AdmittanceGains()
        self.vel = np.zeros(3)
        self.omega = np.zeros(3)

    def update(
        self,
        dt: float,
        hand_pos: np.ndarray,
        hand_rot: np.ndarray,
        hand_force: np.ndarray,
        hand_moment: np.ndarray,
        contact_force: np.ndarray,
        contact_moment: np.ndarray,
        k_lin: np.ndarray | None = None,
        k_rot: np.ndarray | None = None,
        d_rot: np.ndarray | None = None,
        v_max: float | None = None,
        w_max: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance by ``dt`` and return the new commanded (pos (3,), rot (3, 3)).

        ``k_lin``, ``k_rot``, ``d_rot``, ``v_max`` (m/s) and ``w_max`` (rad/s) override the
        gains for this step (the hand changes its grip from phase to phase).
        """
        g = self.gains
        k_lin = g.k_lin if k_lin is None else k_lin
        k_rot = g.k_rot if k_rot is None else k_rot
        d_rot = g.d_rot if d_rot is None else d_rot
        f = k_lin * (hand_pos - self.pos) + hand_force + contact_force
        # Semi-implicit: the damping term uses the new velocity (stable for any D).
        v = (g.mass * self.vel + dt * f) / (g.mass + dt * g.d_lin)
        v_max = g.v_max if v_max is None else v_max
        speed = np.linalg.norm(v)
        if speed > v_max:
            v *= v_max / speed
        e_rot = rotvec_from_rot(hand_rot @ self.rot.T)
        m = k_rot * e_rot + hand_moment + contact_moment
        w = (g.inertia * self.omega + dt * m) / (g.inertia + dt * d_rot)
        w_max = g.w_max if w_max is None else w_max
        rate = np.linalg.norm(w)
        if rate > w_max:
            w *= w_max / rate
        self.vel, self.omega = v, w
        self.pos = self.pos + v * dt
        self.rot = rot_from_rotvec(w * dt) @ self.rot
        return self.pos.copy(), self.rot.copy()


def contact_wrench_at_tcp(reading: np.ndarray, sensor_rot: np.ndarray, sensor_pos: np.ndarray,
                          tcp_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wrench the environment exerts on the tool, in the world frame, about the TCP.

    Parameters
    ----------
    reading : ndarray, shape (6,)
        FT reading (force the flange exerts on the tool, sensor frame, payload-compensated).
    sensor_rot : ndarray, shape (3, 3)
    sensor_pos, tcp_pos : ndarray, shape (3,)
    """
    force = -(sensor_rot @ reading[:3])
    moment_at_sensor = -(sensor_rot @ reading[3:])
    moment_at_tcp = moment_at_sensor + cross3(sensor_pos - tcp_pos, force)
    return force, moment_at_tcp
