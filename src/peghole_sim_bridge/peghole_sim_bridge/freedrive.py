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

The law itself is the robot's (:class:`peghole_dmp.admittance.CartesianAdmittance`, also used
by the skill executor): a UR in freedrive is the same admittance with the person's hand as its
input. This module only names its inputs the way the teacher thinks of them (a hand spring
``k_lin``/``k_rot`` toward a hand pose, plus a hand push).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from peghole_dmp.admittance import AdmittanceGains as RobotAdmittanceGains
from peghole_dmp.admittance import CartesianAdmittance as RobotAdmittance
from peghole_dmp.admittance import contact_wrench_at_tcp  # noqa: F401  (part of the freedrive emulation's API)


@dataclass
class AdmittanceGains:
    """Stiffness K (N/m, N m/rad), damping D (N s/m, N m s/rad) per world axis."""

    mass: float = 5.0  # kg, several times the 1.35 kg tool (see module docstring)
    # kg m^2 per world axis: about 4x the tool's inertia about the peg tip for tilt; the tool's
    # inertia about its own axis is ~0.001, and a large virtual yaw inertia coasts into walls.
    inertia: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1, 0.005]))
    k_lin: np.ndarray = field(default_factory=lambda: np.array([2000.0, 2000.0, 2000.0]))
    # Vertical: firmer than sideways. The hand over topics feels the wrench a few ms late (10 ms
    # on a loaded machine), and at 800 N s/m the peg bounces on the plate (fz 0.5 <-> 30 N at
    # 4 Hz) and never drops in. Measured in process, five shapes, wrench 10 ms late: 1600
    # inserts 13/15 (800: 5/10, 2500: 10/10 but a penetration on time); on time 15/15 with
    # lower peak forces (13-27 N against 12-35 N).
    d_lin: np.ndarray = field(default_factory=lambda: np.array([800.0, 800.0, 1600.0]))
    k_rot: np.ndarray = field(default_factory=lambda: np.array([6.0, 6.0, 2.0]))
    d_rot: np.ndarray = field(default_factory=lambda: np.array([0.6, 0.6, 0.3]))  # yaw: damping ratio ~0.5 against a peg in its slot
    v_max: float = 0.05
    w_max: float = 0.6

    def robot_gains(self) -> RobotAdmittanceGains:
        return RobotAdmittanceGains(mass=self.mass, inertia=np.asarray(self.inertia, dtype=float),
                                    stiffness=np.asarray(self.k_lin, dtype=float),
                                    damping=np.asarray(self.d_lin, dtype=float),
                                    rotational_stiffness=np.asarray(self.k_rot, dtype=float),
                                    rotational_damping=np.asarray(self.d_rot, dtype=float),
                                    max_speed=self.v_max, max_angular_speed=self.w_max)


class CartesianAdmittance:
    """The freedrive admittance about the TCP, driven by a hand.

    Parameters
    ----------
    pos : ndarray, shape (3,)
        Initial commanded TCP position (world).
    rot : ndarray, shape (3, 3)
        Initial commanded TCP orientation (world).
    """

    def __init__(self, pos: np.ndarray, rot: np.ndarray, gains: AdmittanceGains | None = None):
        self.gains = gains or AdmittanceGains()
        self._law = RobotAdmittance(pos, rot, self.gains.robot_gains())

    @property
    def law(self) -> RobotAdmittance:
        """The robot-side admittance law this hand drives (its state and gains)."""
        return self._law

    @property
    def pos(self) -> np.ndarray:
        return self._law.position

    @property
    def rot(self) -> np.ndarray:
        return self._law.rotation

    @property
    def vel(self) -> np.ndarray:
        return self._law.velocity

    @property
    def omega(self) -> np.ndarray:
        return self._law.angular_velocity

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

        The returned arrays are the law's state (new ones every step, so a caller may keep
        them; it must not modify them).

        The hand is a spring ``k_lin``/``k_rot`` toward (``hand_pos``, ``hand_rot``) plus a push
        (``hand_force``, ``hand_moment``: what the peg is pushed to exert on the environment).
        ``k_lin``, ``k_rot``, ``d_rot``, ``v_max`` (m/s) and ``w_max`` (rad/s) override the gains
        for this step (the hand changes its grip from phase to phase).
        """
        return self._law.update(dt, hand_pos, hand_rot, contact_force, contact_moment, hand_force, hand_moment,
                                stiffness=k_lin, rotational_stiffness=k_rot, rotational_damping=d_rot,
                                max_speed=v_max, max_angular_speed=w_max)
