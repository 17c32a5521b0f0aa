"""Kinesthetic-teaching stand-in: a scripted "human hand" guiding the compliant arm.

It performs the paper's two strategies, with a person's variability:

* hole search (tilt search): the peg, resting on the plate next to the hole with a 5-10 mm
  offset, is pressed down, wobbled once around a small cone (about 1.5 degrees: the side over
  the hole finds no support, which tells the direction whatever the yaw error; the robot's
  executor probes the contact the same way, ExecutionConfig.contact_probe_deg), and tilted
  (about 10 degrees) so that the corner facing the hole leads, without moving its position,
  until that corner drops into the hole;
* peg insertion (two-point contact): a lateral push toward the hole centre wedges the
  lowered corner into the hole's corner (two walls fix x and y) while the opposite side
  rests on the rim; the peg is tilted back upright with the arm compliant in x, y, z and
  nearly free in yaw, so the edges next to the corner slide along the walls and align the
  yaw; then it is pushed down to full depth, with a yaw wiggle if it sticks (pentagon and
  star under the 2-3 degree vision error need it). If it still does not go in (it slipped
  out while uprighting, or went in tilted and jammed), the person lifts it and searches again.

The teacher sees what a person sees: the hole's true direction from the peg (the person looks
at it), but not the exact offset, and it feels the wrench through the arm. It moves the arm
only through the freedrive emulation (:mod:`peghole_sim_bridge.freedrive`), with the robot's
own kinematics (no simulator internals), so the same controller can run in process or behind
the bridge's topics. Phases are recorded so demonstrations can be cut into the two skills.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from peghole_dmp.command_kernels import ARM_KINEMATICS, ik_guard_array
from peghole_dmp.kinematics import (DH_A, DH_ALPHA, DH_D, IKGuard, cross3, flange_transform, ik_failure,
                                    inverse_transform_cached)
from peghole_dmp.kinematics_kernels import IK_OK
from peghole_dmp.probe import probe_tilt
from peghole_sim_bridge.freedrive import AdmittanceGains, CartesianAdmittance
from peghole_sim_bridge.hand_kernels import hand_command, hand_sense, turned
from peghole_sim_bridge.shapes import ShapeSpec, lowest_vertex_depth, signed_distance
from peghole_sim_bridge.transforms import rotz

#: Skill of each phase ("hole search" = tilt search, "peg insertion" = two-point contact).
PHASE_SKILL = {
    "approach": None,
    "press": "hole_search",
    "probe": "hole_search",
    "tilt": "hole_search",
    "slide": "hole_search",
    "two_point": "peg_insertion",
    "align": "peg_insertion",
    "upright": "peg_insertion",
    "push": "peg_insertion",
    "done": None,
    "failed": None,
}
CONTROL_DT = 0.002  # 500 Hz, the UR's command rate
PROBE_RAMP_S = 0.2  # the wobble's tilt grows (and shrinks back) over this long


@dataclass(frozen=True)
class TeachingPlan:
    """One demonstration's intent and a person's variability.

    Attributes
    ----------
    hole_xy_seen : tuple of float
        Hole centre (world, m) as the person sees it (to about a millimetre).
    yaw : float
        Peg yaw the person holds (from the vision estimate; error 2-3 degrees).
    tilt : float
        Tilt-search angle (rad).
    tilt_time : float
        Time to reach ``tilt`` (s): slow (about 5 deg/s), below the in-contact rotation limit,
        so the commanded tilt never runs ahead of the peg.
    timeout_s : float
        Give up after this long (s); a demonstration with one retry takes 20-25 s.
    max_retries : int
        How often the hole search is started again after the peg failed to go in.
    insert_press_ratio : float
        Fraction of ``press_force`` kept during the two-point push and the yaw alignment: pressing
        harder wedges the tilted peg across the hole, and the squeeze (which the net wrench does
        not show) then holds it by friction.
    two_point_speed : float
        Speed limit (m/s) while sliding the tilted peg over the rim into two-point contact.
    corner_depth_m : float
        How deep (m, scaled by tan of the corner's half angle) the leading corner goes in before
        the tilt stops growing.
    probe_deg : float
        Half-angle (degrees) of the wobble after the press (0: none).
    probe_period : float
        Seconds of the wobble's one revolution (ramped in and out over 0.2 s each).
    keep_offset : bool
        Start the tilt search where the peg is when its leading corner already hangs at least
        ``corner_inside_m`` inside the hole (staged demonstrations: the robot will start 5-10 mm
        off too, so the demonstration must show the whole slide into two-point contact, not a
        slide from the few millimetres a re-aimed start leaves).
    """

    hole_xy_seen: tuple[float, float]
    yaw: float
    corner_inside_m: float = 0.0025
    tilt: float = np.radians(10.0)
    press_force: float = 10.0
    contact_force: float = 3.0
    tilt_time: float = 1.9
    lateral_force: float = 4.0
    upright_time: float = 1.5
    push_force: float = 15.0
    tremor_m: float = 0.0002
    timeout_s: float = 30.0
    max_retries: int = 2
    insert_press_ratio: float = 0.4
    two_point_speed: float = 0.0025
    corner_depth_m: float = 0.002
    probe_deg: float = 1.5
    probe_period: float = 1.0
    keep_offset: bool = False

    @classmethod
    def sample(cls, rng: np.random.Generator, hole_xy: np.ndarray, yaw: float) -> "TeachingPlan":
        """A person's variability: angles, forces and timings vary by 10-20 %, and the hole
        is seen to within about a millimetre (0.7 mm standard deviation per axis)."""
        seen = np.asarray(hole_xy, dtype=float) + rng.normal(0.0, 0.0007, 2)
        return cls(
            hole_xy_seen=(float(seen[0]), float(seen[1])),
            yaw=float(yaw),
            corner_inside_m=float(rng.uniform(0.002, 0.003)),
            tilt=float(np.radians(rng.uniform(8.5, 11.5))),
            press_force=float(rng.uniform(8.5, 11.5)),
            tilt_time=float(rng.uniform(1.6, 2.2)),
            lateral_force=float(rng.uniform(3.5, 4.5)),
            upright_time=float(rng.uniform(1.3, 1.8)),
            push_force=float(rng.uniform(13.0, 17.0)),
            # Drawn last, so the draws above are those of plans from before the probe.
            probe_deg=float(rng.uniform(1.3, 1.7)),
            probe_period=float(rng.uniform(0.9, 1.1)),
        )


@dataclass
class Observation:
    """What the controller reads each command period."""

    t: float
    q: np.ndarray  # (6,) joint positions
    wrench: np.ndarray  # (6,) FT reading, sensor frame


@dataclass
class TeacherLog:
    t: list = field(default_factory=list)
    phase: list = field(default_factory=list)


#: The hand's rotational stiffness (N m/rad) while it probes, tilts, slides and holds the tilt
#: on the rim. 20 with the cell's phase-free FT reading (CellConfig.ft_average_steps = 2); it
#: was 12 on the raw reading, which, read on the command's physics step, showed less contact
#: moment than the two steps' mean, so the hand yielded less than its nominal gain says (12
#: then behaved as 20 does now; the executor's search stiffness moved the same way, measured:
#: at 12 a 6 deg tilt falls 0.51 deg short, at 20 0.03 deg).
SEARCH_K_ROT = np.array([20.0, 20.0, 2.0])
SEARCH_K_ROT.setflags(write=False)  # shared by every tick: never modified in place
#: How much harder than the two-point slide the hand pushes the corner into the hole's corner
#: while the walls turn the yaw free peg into alignment. 1.0 sufficed on the raw reading, whose
#: step-to-step alternation dithered the contact; with the phase-free reading rim friction held
#: a hexagon's yaw 2-3 deg off in 3 of 20 episodes (it then stuck on the rim); 1.5 pushes a
#: pentagon's corner through the wall (penetration 1.7 mm).
ALIGN_PUSH_RATIO = 1.25


def _gains(*values: float) -> np.ndarray:
    """A per-axis gain vector shared by every tick (read-only: no one may change it in place)."""
    gains = np.array(values, dtype=float)
    gains.setflags(write=False)
    return gains


# The hand's grips, per world axis (x, y, z). Built once: a tick runs every 2 ms of every
# demonstration, and rebuilding these arrays was a measurable part of its cost.
_ZERO3 = _gains(0.0, 0.0, 0.0)
_K_LIN_HAND = _gains(2000.0, 2000.0, 0.0)  # holds x, y; z force-controlled
_K_LIN_STIFF = _gains(2000.0, 2000.0, 2000.0)
_K_LIN_SLIDE = _gains(600.0, 600.0, 0.0)
_K_LIN_PUSH = _gains(800.0, 800.0, 0.0)
_K_ROT_HAND = _gains(6.0, 6.0, 2.0)
_K_ROT_ALIGN = _gains(12.0, 12.0, 0.0)
_D_ROT_ALIGN = _gains(0.6, 0.6, 0.08)
_K_ROT_UPRIGHT = _gains(8.0, 8.0, 0.02)
_K_ROT_PUSH = _gains(1.5, 1.5, 0.02)
#: The push's tilt stiffness for a hand that feels the wrench late (over topics, 5-10 ms): with
#: the soft one a pentagon wedged at its entry tilt (5 deg) chattered and worked down 0.35 mm/s,
#: and 9 of 10 timed out with the wrench 10 ms late; with this one 10 of 10, every shape. In
#: process (no delay) the soft one inserts every shape 20 of 20 and is kept.
K_ROT_PUSH_LATE_SENSOR = _gains(4.0, 4.0, 0.02)
_K_ROT_WIGGLE = _gains(4.0, 4.0, 6.0)
_D_ROT_FREE_YAW = _gains(0.6, 0.6, 0.3)
_PEG_DOWN = np.diag([1.0, -1.0, -1.0])  # the peg's z axis pointing down, at zero yaw
_PEG_DOWN.setflags(write=False)
#: Tremor normals drawn per block: the stream is the same as one draw of 3 per tick (the
#: teacher's rng is drawn by nothing else once the teacher exists).
_TREMOR_BLOCK = 256
#: The IK guard, also as :func:`~peghole_sim_bridge.hand_kernels.hand_command` takes it.
_IK_GUARD = IKGuard()
_GUARD = ik_guard_array(_IK_GUARD)


def _contiguous(values, shape: tuple, what: str) -> np.ndarray:
    """A contiguous float array of ``shape`` (no copy when it already is one), as the kernels take them."""
    array = np.ascontiguousarray(values, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {array.shape}")
    return array


def _turned(axis: np.ndarray, angle: float, rotation: np.ndarray) -> np.ndarray:
    """The orientation (3, 3) ``rotation`` turned by ``angle`` (rad) about the world ``axis`` (3,) (unit,
    or any rotation vector with ``angle`` 1)."""
    out = np.empty((3, 3))
    turned(float(axis[0]) * angle, float(axis[1]) * angle, float(axis[2]) * angle, rotation, out)
    return out


class ScriptedTeacher:
    """The scripted hand. Call :meth:`tick` every :data:`CONTROL_DT` seconds.

    Parameters
    ----------
    spec : ShapeSpec
        The peg and hole (the person knows the peg they hold and the hole depth).
    plan : TeachingPlan
    tcp : ndarray, shape (4, 4)
        TCP (peg tip) in the flange frame.
    plate_top_z : float
        Height of the plate's top surface (the table is known).
    rng : numpy.random.Generator
        For the hand tremor.
    late_sensor : bool
        The hand feels the wrench late (over topics): it pushes with a firmer tilt
        (:data:`K_ROT_PUSH_LATE_SENSOR`).
    """

    def __init__(self, spec: ShapeSpec, plan: TeachingPlan, tcp: np.ndarray, plate_top_z: float,
                 rng: np.random.Generator, late_sensor: bool = False):
        self.spec, self.plan = spec, plan
        self._k_rot_push = K_ROT_PUSH_LATE_SENSOR if late_sensor else _K_ROT_PUSH
        self.tcp = np.ascontiguousarray(tcp, dtype=float)
        if self.tcp.shape != (4, 4) or not np.all(np.isfinite(self.tcp)):
            raise ValueError(f"tcp must be a finite (4, 4) transform, got shape {self.tcp.shape}")
        self._tcp_inverse = inverse_transform_cached(self.tcp)
        self.top = plate_top_z
        self.rng = rng
        self.phase = "approach"
        self.reason = ""
        self._phase_t0 = 0.0
        self._t0 = None
        self.admittance: CartesianAdmittance | None = None
        self._w_filt = np.zeros(6)
        self._sense_scratch = np.empty((4, 4)), np.empty((4, 4)), np.empty(3), np.empty(3)
        self._command_scratch = np.empty(3), np.empty((4, 4))
        self._tremor = np.zeros(3)
        self._tremor_draws = np.empty((0, 3))
        self._tremor_i = 0
        self._q_prev = None
        self.log = TeacherLog()
        self.hole_seen = np.array(plan.hole_xy_seen, dtype=float)
        self.R_vertical = rotz(plan.yaw) @ _PEG_DOWN
        # The peg's bottom outline in the TCP frame (z = 0), for the lowest-point test.
        self._outline3 = np.column_stack([spec.peg_outline, np.zeros(len(spec.peg_outline))])
        self.c = self.u = self.tilt_axis = self.aim_xy = None  # set from the start pose
        self._anchor_xy = None
        self._stuck_since = None
        self._best_z = np.inf
        self._push_anchor = None
        self._tilt = 0.0  # commanded tilt (rad): changed only at bounded rates, never jumps
        self._tilt0 = 0.0  # tilt when uprighting began
        self.retries = 0
        self._descending = False  # approach: over the aim point, going down

    def plan_corner(self, peg_xy: np.ndarray) -> None:
        """Choose the leading corner and where to put the peg so it hangs over the hole.

        A person leads with the corner that faces the hole from where the peg is (least
        motion) and places the peg so that this corner is ``corner_inside_m`` inside the
        hole's matching corner, with the rest of the peg on the plate: tilting then lowers
        the corner into the hole (the design notes' "aim the corner inside the hole corner").
        The corner is moved inward along its bisector; the distance follows from the
        corner's interior angle, so sharp corners (star tips) are aimed further in.
        """
        peg = (self.R_vertical[:2, :2] @ self.spec.peg_outline.T).T
        to_hole = self.hole_seen - peg_xy
        dist = np.linalg.norm(to_hole)
        u = to_hole / dist if dist > 1e-9 else np.array([1.0, 0.0])
        dirs = peg / np.linalg.norm(peg, axis=1, keepdims=True)
        # Only convex corners can lead (a star's valleys are vertices too, but tilting toward
        # one lowers the two tips beside it).
        e_in = peg - np.roll(peg, 1, axis=0)
        e_out = np.roll(peg, -1, axis=0) - peg
        turn = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
        orientation = np.sign(np.sum(peg[:, 0] * np.roll(peg[:, 1], -1) - np.roll(peg[:, 0], -1) * peg[:, 1]))
        score = np.where(turn * orientation > 0, dirs @ u, -np.inf)
        k = int(np.argmax(score))
        prev, nxt = peg[k - 1] - peg[k], peg[(k + 1) % len(peg)] - peg[k]
        half_angle = 0.5 * np.arccos(np.clip(prev @ nxt / (np.linalg.norm(prev) * np.linalg.norm(nxt)), -1, 1))
        shift = float(np.clip(self.plan.corner_inside_m / np.sin(half_angle), 0.003, 0.010))
        self.lead_corner = k
        self.corner_half_angle = float(half_angle)
        self.c = np.array([dirs[k, 0], dirs[k, 1], 0.0])
        self.aim_xy = self.hole_seen - dirs[k] * shift
        if self.plan.keep_offset and self.retries == 0:
            # The hole as seen: the peg's outline at the hole (the 0.1 mm gap does not matter here).
            inside = float(signed_distance(peg + self.hole_seen, (peg_xy + peg[k])[None, :])[0])
            if inside >= self.plan.corner_inside_m and dist > 1e-4:
                self.aim_xy = np.asarray(peg_xy, dtype=float).copy()
                shift = dist
        self.shift = shift
        self.u = np.array([*(self.hole_seen - self.aim_xy) / shift, 0.0])
        # Tilting by +angle about z x c lowers the peg's side toward c (the leading corner).
        self.tilt_axis = cross3(np.array([0.0, 0.0, 1.0]), self.c)

    # ------------------------------------------------------------------ helpers
    @property
    def done(self) -> bool:
        return self.phase in ("done", "failed")

    @property
    def skill(self) -> str | None:
        return PHASE_SKILL[self.phase]

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self._phase_t0 = phase, t
        self._stuck_since = None

    def _lowest_point_depth(self, T_tcp: np.ndarray) -> float:
        """How far the peg's lowest bottom vertex is below the plate top (m, >0 = in hole)."""
        return lowest_vertex_depth(self._outline3, T_tcp[:3, :3], T_tcp[:3, 3], self.top)

    def _retry(self, T_tcp: np.ndarray, t: float) -> None:
        """Lift the peg a few millimetres and start the hole search again from where it is."""
        self.retries += 1
        self._hand_pos = T_tcp[:3, 3].copy()
        self._hand_pos[2] = self.top + 0.003
        self.plan_corner(T_tcp[:2, 3])
        self._tilt = self._tilt0 = 0.0
        self._push_anchor = None
        self._best_z = np.inf
        self._descending = False
        self._enter("approach", t)

    def _tremor_normal(self) -> np.ndarray:
        """The next tremor draw (3,), N(0, tremor_m), from a pre-drawn block."""
        if self._tremor_i >= len(self._tremor_draws):
            self._tremor_draws = self.rng.normal(0, self.plan.tremor_m, (_TREMOR_BLOCK, 3))
            self._tremor_i = 0
        self._tremor_i += 1
        return self._tremor_draws[self._tremor_i - 1]

    # ------------------------------------------------------------------ control
    def _command(self, hand_pos, hand_rot, f_hand, f_c, m_c, k_lin, k_rot, d_rot, v_max, w_max):
        """The freedrive admittance's step toward the hand (its aim plus tremor) and the joints for it.

        Returns (q (6,), qd (6,)), or (None, None) with ``self.reason`` set when the IK refuses
        the pose (the admittance has moved on either way, as the arm's controller would).
        """
        law = self.admittance.law
        g = law.gains
        pos, vel, rot, omega = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty(3)
        q, qd = np.empty(6), np.empty(6)
        info, T_cmd = self._command_scratch  # read only when the IK refuses, at once
        status = hand_command(
            CONTROL_DT, g.mass, g.inertia, law.position, law.velocity, law.rotation, law.angular_velocity,
            _contiguous(hand_pos, (3,), "hand position"), self._tremor,
            _contiguous(hand_rot, (3, 3), "hand rotation"), f_c, f_hand, k_lin, g.damping, m_c, _ZERO3, k_rot,
            g.rotational_damping if d_rot is None else d_rot, g.max_speed if v_max is None else float(v_max),
            g.max_angular_speed if w_max is None else float(w_max), pos, vel, rot, omega, self._tcp_inverse,
            self._q_prev, ARM_KINEMATICS, _GUARD, T_cmd, q, qd, info)
        # New arrays every step, as the law's own update does: callers may keep the previous pose.
        law.position, law.velocity, law.rotation, law.angular_velocity = pos, vel, rot, omega
        if status != IK_OK:
            self.reason = f"IK: {ik_failure(status, T_cmd, q, info, _IK_GUARD)}"
            return None, None
        return q, qd

    def tick(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """One command period: returns (joint setpoint (6,), setpoint velocity (6,))."""
        if self._t0 is None:
            self._t0 = obs.t
            T = flange_transform(obs.q) @ self.tcp
            self.admittance = CartesianAdmittance(T[:3, 3], T[:3, :3], AdmittanceGains())
            self._hand_pos = T[:3, 3].copy()
            self._q_prev = obs.q.copy()
            self.plan_corner(T[:2, 3])
            self._enter("approach", obs.t)
        t = obs.t - self._t0
        tp = obs.t - self._phase_t0
        p = self.plan
        # Scratch of this tick only (nothing keeps a reference: what outlives the tick is copied).
        T_flange, T_tcp, f_c, m_c = self._sense_scratch
        # Forward kinematics, the wrench filter (light, 2 ms: more would add lag to a stiff
        # contact loop and make it chatter), the tremor and the contact wrench, in one call.
        hand_sense(_contiguous(obs.q, (6,), "joint positions"), _contiguous(obs.wrench, (6,), "wrench"), self.tcp,
                   DH_D, DH_A, DH_ALPHA, self._w_filt, self._tremor_normal(), self._tremor, T_flange, T_tcp, f_c, m_c)
        press = f_c[2]  # how hard the plate pushes back up = how hard we press
        depth = self.top - T_tcp[2, 3]  # tip below the plate surface
        adm = self.admittance
        hand_pos = self._hand_pos.copy()
        hand_rot = self.R_vertical
        f_hand = np.zeros(3)
        k_lin = _K_LIN_HAND
        k_rot = _K_ROT_HAND
        d_rot = None
        # Inside the hole (0.1 mm per side) any speed wedges the peg: a person slows down.
        v_max = 0.008 if depth > 0.001 else None
        w_max = None
        if self.phase == "approach" and depth > -0.003:
            v_max = 0.004  # slow down over the last 3 mm above the plate: softer first contact
        elif self.phase != "approach":
            # In contact a person moves slowly: a corner that drops or a tilt that runs away
            # at full speed hits the wall hard enough to dent it (the stiff servo does not
            # yield). 0.1 rad/s (6 deg/s) is just above the scripted tilt rates.
            v_max = min(v_max or 0.01, 0.01)
            w_max = 0.1
            if self.phase in ("two_point", "align"):
                # Sliding the tilted peg over the rim: an edge that crosses the rim's edge at a
                # small angle (the yaw error) drops in abruptly when pushed fast.
                v_max = p.two_point_speed

        if t > p.timeout_s and not self.done:
            self.reason = f"timeout in phase {self.phase}"
            self._enter("failed", obs.t)

        if self.phase == "approach":
            # Move over the aim point first (clear of the plate), then push down gently.
            dx, dy = T_tcp[0, 3] - self.aim_xy[0], T_tcp[1, 3] - self.aim_xy[1]
            self._descending |= math.sqrt(dx * dx + dy * dy) < 0.0007  # == np.linalg.norm, bit for bit
            if self._descending:
                hand_pos[:2] = self.aim_xy
                f_hand[2] = -12.0  # about 15 mm/s in free space
            else:
                k_lin = _K_LIN_STIFF
                # On a retry the peg starts on the plate, maybe tilted with a corner in the hole:
                # lift it until its lowest corner is clear before moving sideways.
                clear = self._lowest_point_depth(T_tcp) < -0.001
                hand_pos[:2] = self.aim_xy if clear else T_tcp[:2, 3]
            if self._descending and press > p.contact_force:
                self._anchor_xy = T_tcp[:2, 3].copy()
                self._enter("press", obs.t)
            elif depth > 0.004:  # went straight into the hole (small error): finish the insertion
                self._enter("push", obs.t)
        elif self.phase == "press":
            f_hand[2] = -min(p.press_force, 6.0 + (p.press_force - 6.0) * tp / 0.3)
            hand_pos[:2] = self._anchor_xy
            if tp > 0.4:
                self._enter("probe" if p.probe_deg > 0.0 else "tilt", obs.t)
        elif self.phase == "probe":
            f_hand[2] = -p.press_force
            hand_pos[:2] = self._anchor_xy
            tilt, done = probe_tilt(tp, np.radians(p.probe_deg), p.probe_period, PROBE_RAMP_S)
            hand_rot = _turned(self.R_vertical @ tilt, 1.0, self.R_vertical)
            k_rot = SEARCH_K_ROT
            w_max = 0.25  # the wobble turns the tilt at 0.16 rad/s
            if done:
                self._enter("tilt", obs.t)
        elif self.phase in ("tilt", "slide"):
            f_hand[2] = -p.press_force
            self._tilt = min(p.tilt, self._tilt + p.tilt / p.tilt_time * CONTROL_DT)
            hand_rot = _turned(self.tilt_axis, self._tilt, self.R_vertical)
            k_rot = SEARCH_K_ROT
            if self.phase == "tilt":
                hand_pos[:2] = self._anchor_xy
            else:  # slide slowly toward the hole when the tilt alone did not find it
                hand_pos[:2] = self._anchor_xy + self.u[:2] * min(0.012, 0.004 * tp)
                k_lin = _K_LIN_SLIDE  # a push of a few newtons, not a shove
            # 1 mm: far more than any dent in the plate, and a blunt corner tilted over the
            # hole's centre with the far side on the rim gets no deeper than about 1.3 mm.
            if self._lowest_point_depth(T_tcp) > 0.001 and tp > 0.3:
                self._anchor_xy = T_tcp[:2, 3].copy()
                self._enter("two_point", obs.t)
            elif self.phase == "tilt" and tp > p.tilt_time + 0.5:
                self._enter("slide", obs.t)
            elif self.phase == "slide" and tp > 4.0:
                if self.retries < p.max_retries:
                    self._retry(T_tcp, obs.t)
                else:
                    self.reason = "hole not found"
                    self._enter("failed", obs.t)
        elif self.phase == "two_point":
            f_hand[2] = -p.insert_press_ratio * p.press_force
            f_hand[:2] = self.u[:2] * p.lateral_force
            k_lin = _ZERO3
            # Tilt on at the same slow rate until the corner is in deep enough, then hold. A
            # blunt corner's edges climb out of the hole close to the corner, so it must go
            # deeper to be held (pentagon: about 3 mm); a sharp corner (triangle, star tip) is
            # held at once and tilting on would plunge it deep and wedge the tilted peg.
            if self._lowest_point_depth(T_tcp) < p.corner_depth_m * np.tan(self.corner_half_angle):
                self._tilt = min(p.tilt, self._tilt + p.tilt / p.tilt_time * CONTROL_DT)
            hand_rot = _turned(self.tilt_axis, self._tilt, self.R_vertical)
            # Yaw stays stiff while sliding: rim friction would otherwise twist the peg.
            k_rot = SEARCH_K_ROT
            # 5 s: a staged start 10 mm off slides about 8 mm at 2.5 mm/s before the corner meets the wall.
            vx, vy = adm.vel[0], adm.vel[1]
            if (tp > 0.6 and math.sqrt(vx * vx + vy * vy) < 0.002) or tp > 5.0:
                self._enter("align", obs.t)
        elif self.phase == "align":
            # The corner sits in the hole's corner; pushed into it with the yaw free, the walls
            # touching the two edges next to the corner turn the peg into alignment.
            f_hand[2] = -p.insert_press_ratio * p.press_force
            f_hand[:2] = self.c[:2] * p.lateral_force * ALIGN_PUSH_RATIO
            k_lin = _ZERO3
            hand_rot = _turned(self.tilt_axis, self._tilt, self.R_vertical)
            k_rot = _K_ROT_ALIGN
            d_rot = _D_ROT_ALIGN  # light: the alignment torques are small
            if tp > 0.3 and abs(adm.omega[2]) < np.radians(0.5) or tp > 1.5:
                self._tilt0 = self._tilt
                self._enter("upright", obs.t)
        elif self.phase == "upright":
            f_hand[2] = -p.press_force
            f_hand[:2] = self.c[:2] * 0.5 * p.lateral_force
            k_lin = _ZERO3
            s = min(1.0, tp / p.upright_time)
            # Upright about the current yaw (the walls' alignment), not the estimate.
            yaw_now = np.arctan2(adm.rot[1, 0], adm.rot[0, 0])
            R_upright = rotz(yaw_now) @ _PEG_DOWN
            hand_rot = _turned(self.tilt_axis, self._tilt0 * (1 - s), R_upright)
            # Nearly free and lightly damped in yaw: the walls at the corner align it.
            k_rot = _K_ROT_UPRIGHT
            d_rot = _D_ROT_FREE_YAW
            if s >= 1.0 and tp > p.upright_time + 0.2:
                self._enter("push", obs.t)
        elif self.phase == "push":
            f_hand[2] = -p.push_force
            if self._push_anchor is None:
                # Where uprighting left the peg is (within the clearance) where the hole is:
                # hold it there gently, vertical, while pushing and rocking.
                yaw_now = np.arctan2(adm.rot[1, 0], adm.rot[0, 0])
                self._push_anchor = (adm.pos[:2].copy(), rotz(yaw_now) @ _PEG_DOWN)
            hand_pos[:2] = self._push_anchor[0]
            k_lin = _K_LIN_PUSH
            k_rot = self._k_rot_push  # soft tilt (firmer for a late sensor): the hole's axis aligns the peg
            d_rot = _D_ROT_FREE_YAW
            hand_rot = self._push_anchor[1]
            # Yaw wiggle when stuck: a person rocks the peg about its axis until it drops.
            if depth > self._best_z + 0.0003 or not np.isfinite(self._best_z):
                self._best_z = depth
                self._stuck_since = obs.t
            stuck = obs.t - (self._stuck_since or obs.t)
            # Only while still on the rim: twisting a peg that is already in the hole wedges it.
            if stuck > 0.3 and depth < 0.001:
                # Rock lightly (less push, so rim friction does not hold the yaw) through
                # +-3.5 degrees about the yaw the walls left, which brackets what is left of
                # the 2-3 degree error.
                f_hand[2] = -0.5 * p.push_force
                wiggle = np.radians(3.5) * np.sin(2 * np.pi * 0.5 * (stuck - 0.3))
                hand_rot = rotz(wiggle) @ self._push_anchor[1]
                k_rot = _K_ROT_WIGGLE
                d_rot = _D_ROT_FREE_YAW
            if depth >= self.spec.depth - 0.0005:
                if tp > 0.1:
                    self._enter("done", obs.t)
            elif stuck > 2.3 and depth < 0.004 and self.retries < p.max_retries:
                # A full rock did not drop it, or it is wedged just inside: the peg slipped out of
                # the hole while uprighting and sits on the plate beside it, or went in tilted and
                # jammed. A person pulls it out and searches again.
                self._retry(T_tcp, obs.t)
        if self.done:
            # Hold still: stop pushing, keep the pose.
            f_hand[:] = 0.0
            hand_pos = adm.pos.copy()
            hand_rot = adm.rot.copy()
            k_lin = k_rot = m_c = f_c = _ZERO3

        q, qd = self._command(hand_pos, hand_rot, f_hand, f_c, m_c, k_lin, k_rot, d_rot, v_max, w_max)
        if q is None:
            self._enter("failed", obs.t)
            q, qd = self._q_prev.copy(), np.zeros(6)
        self._q_prev = q
        self.log.t.append(t)
        self.log.phase.append(self.phase)
        return q, qd
