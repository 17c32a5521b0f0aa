r"""Skill execution: DMP at 50 Hz -> Cartesian references -> admittance -> IK -> ruckig at 500 Hz.

One code path for both runners. :class:`SkillExecutor` is a pure state machine fed one
observation per command tick (time, measured joints, FT reading) that returns the joint
setpoint and its velocity; :func:`run_skill_in_process` ticks it against the simulated cell
directly (faster than real time, deterministic for a seed), and the skill-execution node feeds
it from topics at 500 Hz (with the stamps of the joint state and wrench for the watchdog).

Per tick (2 ms)::

    safety.check_inputs (NaN/inf, stale stamps, |F|, |M|, joints, workspace)
    DMP sample every 20 ms (DMPRunner.step), cubic Hermite between samples (positions and
        velocities of the DMP: the references have continuous velocity)
    references of the skill type (below)  ->  CartesianAdmittance.update(contact wrench)
    inverse_kinematics (closest solution, guards)  ->  JointSmoother.update (ruckig)
    safety.check_command (limits, step, following error, workspace)
Any violation (or an IK failure, or :meth:`SkillExecutor.request_stop`) latches a stop that
brings the arm to rest through ruckig (:meth:`JointSmoother.stop_step`), starting on the same
tick: the stop latency is at most one command period after the offending sample arrives.

Skill types (the paper's Table 1):

``"hole_search"`` (tilt search, no change of position)
    DMP state X = (rx, ry, rz): the TCP rotation relative to the orientation at the start of
    the skill, as a rotation vector in the tool (body) frame, R_ref = R_start exp([X]),
    as :mod:`peghole_dmp.rotations` defines it (``frame="body"``). Position: x, y stiff
    around the start position; z force-controlled, the peg pressing down on the plate with
    ``press_force`` (world -z). With ``start_on_contact`` (default) the executor first lowers
    the peg under the same force control (speed capped) until the plate pushes back with
    ``contact_force``; the DMP (and the step count) starts there.
``"peg_insertion"`` (two-point contact)
    DMP state X = (fx, fy, fz, rx, ry, rz): the force the peg exerts on the environment in the
    world frame (N; pressing down is fz < 0), tracked by force control on all three axes
    (zero stiffness), and the rotation relative to the reference orientation (default the
    orientation at the start of the skill), tracked with rotational stiffness.

Force convention (used by the DMP state, by :func:`measured_dmp_state` and for fitting DMPs
to demonstrations): the force the *peg exerts on the environment*, world frame. The FT
reading is the force the flange exerts on the tool; quasi-statically that is what the tool
passes on to the environment, so F_world = R_sensor @ reading[:3]. Use
:func:`measured_dmp_state` to turn recorded demonstrations into DMP states: the executor's
logs use the same function, so fitting and execution agree by construction.

Cost, measured on a quiet 2-core VM (12-18, one hole search + insertion, 6675 ticks): 185 us of
CPU per executor tick; the cell's two physics steps take 71 us, its FT sample 37 us and the
command 19 us, so an in-process rollout runs ~6x faster than real time on one core. (An
earlier breakdown, 90 us per tick: FK 5, contact wrench 9, admittance 21, IK 31, smoother 7 in
pass-through / 40 when ruckig shapes, safety 18; the contact probe and the insertion's rim and
deep phases have been added since.) The executor holds no global state and draws no
random numbers: a seeded cell gives bit-identical logs.

The 50 Hz log (:class:`ExecutionLog`) holds one row per DMP sample: time, joints, FT reading,
TCP pose, the DMP set-point and the measured DMP state, and the paper's RL state (Table 1):
F, M (the FT reading, sensor frame, as the HMMs see it) with R (hole search: the measured
rotation) or P_z (insertion: TCP height, world). ``n_steps`` of the result is the number of
50 Hz samples the skill ran (the paper's "execution time steps").
"""
from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from peghole_dmp.admittance import (
    OrientationHold,
    AdmittanceGains,
    CartesianAdmittance,
    _mat3,
    _vec3,
    rotation_matrix_from_rotvec,
    rotvec_from_rotation_matrix,
)
from peghole_dmp import command_kernels as _kernels
from peghole_dmp.dmp import DMP, DMPRunner, Rollout
from peghole_dmp.kinematics import (
    DH_A,
    DH_ALPHA,
    DH_D,
    IKError,
    IKGuard,
    flange_transform,
    ik_failure,
    inverse_kinematics,
    inverse_transform_cached,
)
from peghole_dmp.probe import probe_duration, probe_tilt
from peghole_dmp.rotations import quaternion_from_matrix
from peghole_dmp.safety import SafetyLimits, SafetyMonitor
from peghole_dmp.smoothing import JointLimits, JointSmoother, UR3_LIMITS

__all__ = [
    "SKILL_TYPES",
    "SKILL_DIMS",
    "ExecutionConfig",
    "ExecutionLog",
    "ExecutionResult",
    "SkillExecutor",
    "force_frame",
    "measured_dmp_state",
    "peg_outline_array",
    "run_skill_in_process",
]

SKILL_TYPES = ("hole_search", "peg_insertion")
#: DMP dimensions per skill type (Table 1: rotation; force and rotation).
SKILL_DIMS = {"hole_search": 3, "peg_insertion": 6}
#: The hole search's sideways slide (ExecutionConfig.search_sweep_distance): how far (m) its
#: set-point may run ahead of the slide's distance while the plate's friction holds the peg
#: back (measured, 2000 N/m and a 10 N press: 2-4 mm behind at 4 mm/s), and its time bound in
#: distances at the slide's speed (3 for the path, 2 for the lag at its start and its turn).
SWEEP_LEAD_M = 0.005
SWEEP_TIME_FACTOR = 5.0
#: Peg insertion: how much deeper (m) the peg must get to count as progress in the overrun
#: (ExecutionConfig.insertion_overrun_stall_steps): far above the servo's jitter in z.
OVERRUN_PROGRESS_M = 0.001
# The upright hold acts only while the DMP's tilt set-point is above this (rad): below it the
# peg is as good as upright and the hold would only stall the DMP's last samples.
UPRIGHT_HOLD_MIN_TILT_RAD = math.radians(1.0)
# ... and only once the tilt set-point is below this fraction of its peak so far: the DMP's
# tilt plateau wiggles by a few percent, which is not the upright.
UPRIGHT_HOLD_PEAK_FRACTION = 0.9
# ... and only while the DMP pushes sideways with at least this force (N).
UPRIGHT_HOLD_MIN_PUSH_N = 0.5
#: Peg insertion's corner alignment (ExecutionConfig.corner_align_deg): a bottom vertex counts
#: as in the hole this far (m) below the plate (the cell's penetration pressing 20 N is
#: 0.0012 mm, a real plate's flatness a few hundredths), and a peg leaning less than this
#: (rad) off vertical has no lowered side to compare it with.
CORNER_ALIGN_MIN_DEPTH_M = 0.0001
CORNER_ALIGN_MIN_LEAN_RAD = math.radians(1.0)

# Executor states.
_INIT, _APPROACH, _RUNNING, _STOPPING, _DONE = "init", "approach", "running", "stopping", "done"

#: Result statuses; ``success`` is True for the first two.
STATUS_COMPLETED = "completed"  # the DMP horizon T was reached
STATUS_STOP_REQUESTED = "stop_requested"  # the early stop signal (iPoWER's T~ < T), a cancel
STATUS_SAFETY = "safety"  # a safety limit, an IK failure
STATUS_NO_CONTACT = "no_contact"  # hole search: the plate was not found within the approach time
STATUS_TIMEOUT = "timeout"  # the runner's max_time
STATUS_PHYSICS = "physics_error"  # the simulation failed (in-process runner only)


def _triple(value, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(3, float(array))
    if array.shape != (3,) or not np.all(np.isfinite(array)) or np.any(array < 0.0):
        raise ValueError(f"{name} must be 3 finite numbers >= 0, got {value!r}")
    return array


@dataclass(frozen=True)
class ExecutionConfig:
    """Settings of :class:`SkillExecutor`.

    Attributes
    ----------
    command_period : float
        Tick period (s); the DMP period (``dmp.dt``, 0.02 s) must be a whole multiple of it.
    press_force : float
        Hole search: force (N) the peg presses down on the plate with (world -z).
    force_damping : float
        Damping (N s/m) on the force-controlled axes (hole search z; insertion x, y, z);
        free-space speed |f| / D (12.5 mm/s at 10 N, capped by ``approach_speed`` before
        contact). Measured on the cell (6 degree tilt search, 10 N): 800 gives a press-force
        standard deviation of 1.4 N, 2500 gives 4.2 N.
    search_stiffness_xy : float
    search_stiffness_xy : float
        Hole search: stiffness (N/m) holding x and y at the start position.
    search_rotational_stiffness : ndarray, shape (3,)
        Hole search: rotational stiffness (N m/rad, world axes) toward the DMP rotation.
    search_sweep_distance : float
        Hole search given a ``peg_outline``: when the DMP has ended and no vertex of the peg's
        bottom is ``search_found_depth`` below the plate (the tilt found no hole), slide the
        still tilted peg sideways across the tilt's direction, this far (m) to one side, then
        to the other, at ``search_sweep_speed``, until a vertex drops in; the DMP's last tilt is
        held and the position follows the slide with ``search_stiffness_xy``. 0 = off (the
        paper's tilt search: position held). Why: a tilt can put a corner into the hole only if
        some corner is over the opening, and from half of a triangle's 5-10 mm starts (a
        quarter of a star's) none is: the peg is shifted toward one of its vertices, the two
        others lie beyond the hole's edges, and sliding straight toward the hole keeps them
        there; sliding sideways by about 0.6 times the offset brings one over the hole (the
        teaching hand slides when its tilt finds nothing too). Measured on the rectangle
        skills' 20 staged trials per shape (``reproduce fig10_11``'s, 6 mm, 4 mm/s), successes of
        search + insertion, tilt only -> with the slide: rect 19 -> 19, pentagon 19 -> 19,
        hexagon 15 -> 19 (four searches had left a corner only 0.25-0.30 mm in, and the slide
        took it deeper), triangle 11 -> 12, star 12 -> 17; a straight slide toward the hole
        (prototype) gave triangle 13, star 11. Each leg runs until the peg itself (not its
        set-point, which the plate's friction keeps 2-4 mm ahead) is that far to the side.
    search_sweep_speed : float
        Speed (m/s) of that slide (the teaching hand's slide: 4 mm/s).
    search_found_depth : float
        The depth (m) below the plate at which a vertex of the peg counts as in the hole (the
        plate holds its surface to its 0.1 mm penetration limit elsewhere).
    insertion_rotational_stiffness : ndarray, shape (3,)
        Peg insertion: rotational stiffness toward the DMP rotation.
    start_on_contact : bool
        Hole search: lower the peg under force control until contact before starting the DMP.
    contact_force : float
        Hole search: the push-back (N) that counts as contact.
    approach_speed : float
        Hole search: speed cap (m/s) while approaching (a soft first contact).
    contact_settle : float
        Hole search with ``start_on_contact``: after the first contact, press ``press_force``
        with the peg held flat for this long (s) before the DMP starts (0 = start at once).
        While approaching and settling the orientation is held against the servo's deflection
        (:class:`~peghole_dmp.admittance.OrientationHold`, measured joints in the loop) and does
        not yield to the contact moment, so the face lands flat and the plate pushes back on the
        part of the face beside the hole: the reaction then tells the hole's direction (measured
        on the cell, 80 starts, LDA of the wrench 5 samples before the DMP: 0.64 without a
        settle, when the deflection has the peg on one corner, the same for every direction;
        0.81 after 0.3 s, 0.86 after 0.4 s). This is the contact the classifier names the
        skill from.
    contact_probe_deg : float
        Hole search with ``start_on_contact``: after the settle, wobble the pressed peg once
        around a cone of this half-angle (degrees; 0 = no probe) before the DMP starts: the
        tilt's direction turns a full revolution in ``contact_probe_period`` seconds (ramped in
        and out over ``contact_probe_ramp``), yielding to the contact moment as the search does.
        Why: pressed flat, the plate's push-back on the part of the face beside the hole is
        statically indeterminate, and the 2-3 degree vision yaw error moves it as far as a change
        of direction (measured on the cell, 40 starts, leave-one-out nearest mean of the wrench
        trace: 10/40 flat, chance); the wobble lowers each side of the peg in turn and the side
        over the hole finds no support, whatever the yaw (40/40 with 1.5 degrees in 1 s). This
        is the reaction the classifier names the skill from ("auto"), and part of every hole
        search the HMMs learn from.
    contact_probe_period : float
        Seconds of the probe's one revolution.
    contact_probe_ramp : float
        Seconds over which the probe's tilt grows from 0 (and shrinks back to 0 after it).
    approach_timeout : float
        Hole search: give up (status "no_contact") after this long without contact (s).
    max_input_age : float
        While the newest joint state or wrench is older than this (s) at a tick (the sensor
        streams paused: a stalled bridge or driver, a late delivery), the skill stands still: the
        tick re-sends the last setpoint and nothing advances (no admittance or ruckig step, no DMP
        sample; the settle, the contact probe, the rim's stuck timer and rock run on a skill clock
        that stops); it goes on where it was once fresh inputs arrive (the stale-input watchdog,
        ``SafetyLimits.wrench_timeout``, stops it if they do not; the approach timeout and the
        node's stage watchdog stay on wall time: a pause earns no extra time). A stop during a
        pause is the hold itself (ruckig's motion from before the pause is dropped). Must exceed
        the period of the slowest input stream (500 Hz here; a 125 Hz FT300: 0.012 or more), or
        the skill would stand still between its samples. Why: the executor would
        otherwise keep moving its command blind, and when the streams resume the servo closes
        that lead at once. Measured in process with the node's settings, the cell frozen while
        the executor ticks on its last inputs, then caught up: lowering at 8 mm/s 0.05 mm above
        the plate, first contact 26.5 N without a stall, 44.6 N after a 40 ms stall, 74.3 N after
        80 ms; a 60-90 ms stall during the contact probe, with only the translation held, 38-72 N
        in 3 of 12 starts (22-23 N without a stall); with the whole skill held, at most 23.7 N.
        Likewise a late tick (more than 1.5 command periods after the previous one: the
        command thread itself ran late, its inputs fresh) advances the skill clock by one
        period, not by the wall time that passed, since the admittance, ruckig and the DMP
        advance one period per tick: on wall time the probe's wobble ran ahead of the
        admittance chasing it (measured in process, ticks every 10 ms through the contact
        phase: a force stop at 41.4 N, peak 50 N, in 1 of 2 starts).
        The executor's 40 N limit stops the goal, and such stalls tripped it on the node graph.
        In process the inputs are never old, so this never acts there.
    approach_surface_z : float or None
        Hole search: the TCP height (base frame, m) at which the approach expects the first
        contact, when it is known (the plate lies flat at a calibrated height; the camera's
        error is horizontal), or None (unknown: the whole approach runs at ``approach_speed``).
        Known, the approach is a guarded move: at ``approach_speed`` through free space and at
        ``approach_contact_speed`` once the commanded TCP is within ``approach_slow_distance``
        of that height, so the peg lands slowly however fast the free-space part is. Why: the
        stiff servo turns landing speed into force, and whatever makes the command lead the arm
        at the moment of contact (a late or stalled input stream) adds to it in proportion to
        the speed. Measured in process from 30 mm at 8 mm/s, largest |F| within 0.3 s of the
        first contact: without a settle 24.7 N, landing at 5 mm/s 16.3 N, at 3 mm/s 13.7 N; with
        the node's settings (settle and probe), 12 starts, 17.8 N mean against 16.1 N landing at
        5 mm/s.
    approach_slow_distance : float
        Height (m) above ``approach_surface_z`` from which the approach slows.
    approach_contact_speed : float
        Speed cap (m/s) of the approach's last ``approach_slow_distance`` (the lower of it and
        ``approach_speed`` applies).
    wrench_filter : float
        Weight in (0, 1] of the newest FT sample in a first-order filter (1 = no filter).
        Default 0.5, a 2 ms smoothing (the teaching stand-in's): on the cell the contact
        force alternates between the two physics steps of a tick, and without it the tilt
        search bounces off the plate into the force limit (measured: 45-60 N trips with 1.0,
        none with 0.5); more smoothing would add lag inside the contact loop.
    gains : AdmittanceGains
        Default: the freedrive gains with tilt damping 1.5 N m s/rad (0.6 lets a tilting peg
        chatter on its edge: press-force std 2.2 N against 1.4 N).
    phase_coupling : float
        alpha_e of the DMP's phase stopping (0 = off), fed with the measured DMP state.
    insertion_lateral_damping : float
        Peg insertion: damping (N s/m) of the force-controlled x and y axes (the slide over
        the rim runs at the DMP's lateral force over this).
    insertion_overrun_steps : int
        Peg insertion: samples the executor may run past the horizon T, once the peg is in the
        hole (see ``surface_height``), holding the DMP's goal, for a stop condition (the
        bottom) to end it (0 = stop at T). They count as execution time steps.
    insertion_overrun_stall_steps : int
        Peg insertion: end the overrun early when the peg got less than
        :data:`OVERRUN_PROGRESS_M` deeper over this many overrun samples (0 = never: the whole
        ``insertion_overrun_steps``). Why: a peg that wedged slightly on the way down creeps
        to the bottom at about 1 mm/s (measured, in process with a 3 ms sensor delay as on the
        node graph: -11 to -19.5 mm in 6.8 s), which a fixed budget short enough for a peg stuck
        on the rim cuts off; with this the budget can be long while a stuck peg still stops.
    insertion_max_speed : float
        Peg insertion: TCP speed cap (m/s) on the rim, as a person slides a tilted peg slowly
        (the teaching stand-in's 2.5 mm/s): the corner meets the far wall without an impact.
    insertion_max_angular_speed : float
        Peg insertion: angular speed cap (rad/s). The yaw is nearly free (the walls align it),
        so a contact spike would otherwise spin it at the admittance's 0.6 rad/s cap and jam
        the peg (measured: 4.5 N m about the peg's axis at 11 mm depth); 0.1 as the teacher.
    deep_insertion_depth : float
    deep_stiffness_xy : float
    deep_push_force : float
        In the hole the peg is pushed down with at least this force (N): a demonstration ends
        when the peg reaches the bottom and the person lets go, so the DMP's last samples (its
        goal) push with almost nothing, and a peg the walls hold by friction stops halfway.
    deep_max_speed : float
        Speed cap (m/s) in the hole: with 0.1 mm per side a peg that slides in freely under
        the push force (14 mm/s at 11 N) wedges on the first wall it meets (measured: 3.3 N m
        trips); the teaching stand-in's hand slows to 8 mm/s there for the same reason.
    deep_rotational_stiffness : ndarray, shape (3,)
        Peg insertion with ``surface_height`` given: once the TCP is ``deep_insertion_depth``
        (m) below the surface the peg is in the hole; the DMP's lateral force is dropped, x and
        y are held with ``deep_stiffness_xy`` (N/m) where the peg went in, and the rotational
        stiffness becomes ``deep_rotational_stiffness`` (see :class:`SkillExecutor`).
    friction_compensation : float
        Peg insertion: friction feed-forward mu (0 = off). A demonstration that slides the peg
        over the rim records, as the force it exerts sideways, just the sliding friction
        mu |F_z|; tracking exactly that force leaves the admittance nothing to move the peg with
        (it sticks, or creeps in whatever direction the noise gives). The lateral reference is
        therefore lengthened by mu times the measured normal force, along its own direction:
        the classic friction compensation of force control. 0.2 on the cell (its friction);
        calibrate on a real cell by sliding the peg on the plate.
    rim_yaw_stiffness : float
        Peg insertion: yaw stiffness (N m/rad) toward the reference while the tilted peg slides
        over the rim (0 = use ``insertion_rotational_stiffness`` throughout). Rim friction
        twists a nearly free yaw the same way in every start (measured on the 30-degree
        rectangle skill: a further 2-3 degrees on top of the vision error, so the peg uprights
        5-6 degrees off and sits on the rim); held, the yaw stays at the vision error, which
        the rock (``rim_rock_deg``) brackets. Released once the slide stalls (the corner is at
        the far wall): the TCP's commanded lateral speed below ``rim_stall_speed`` (m/s) after
        the first 0.6 s, or the peg in the hole.
    rim_stall_speed : float
    rim_rock_deg : float
        Peg insertion: when the upright peg (within 1.5 degrees of vertical) is stuck on the rim
        (no 0.3 mm of progress for 0.3 s) and not yet in the hole, rock it about its axis through
        +- this many degrees at 0.5 Hz about the reference yaw, with rotational stiffness
        ``rim_rock_stiffness`` and half the DMP's push (rim friction would hold the yaw): the
        teaching hand's wiggle, which is how its demonstrations end when the vision's yaw error
        is not aligned away. The DMP's lateral force stays on (measured: dropping it and
        holding x and y, as the hand does, 49/60 against 56/60). Rocking earns the overrun
        (``insertion_overrun_steps``) as being in the hole does. 0 = off.
    rim_rock_stiffness : ndarray, shape (3,)
    rim_min_press : float
        Peg insertion with ``surface_height`` given, before the peg is in the hole: push down
        with at least this force (N), as a person keeps a peg pressed on the plate until it
        drops in. Why: the DMP's time course is the demonstrations' average, and their peg
        had dropped in when its push faded (the hand eases off as the peg goes in), so on a
        trial whose peg is not in yet the faded push lifts it off the plate (measured, the
        rectangle's 30-degree insertion on a pentagon: set-point -1 to +0.1 N for 1.5 s, the
        upright peg 0.03-0.17 mm from the axis and within 0.1 degree of the hole's yaw
        hovering 0.25 mm over the plate, then pushed 12 mm away). 0 = off.
    deep_upright_first_deg : float
        In the hole, while the peg is more than this many degrees off vertical, push with only
        ``deep_upright_press`` (N): a peg that dropped in early, still at the slide's 7-8 degree
        tilt, jams when pushed on at full force (measured: a 40 N force-limit stop at 1-3 mm
        depth). 0 = off.
    deep_upright_press : float
    upright_hold_speed : float
        Peg insertion: while the tilted peg still slides over the rim at this speed (m/s) or
        faster along the DMP's sideways push (of at least 0.5 N), the DMP does not advance
        into its upright (its tilt set-point shrinking): it holds its sample, so the peg keeps
        its tilt and push until the slide stops (the corner at the far wall, two-point
        contact) and only then uprights. Why: the DMP's time course is the demonstrations'
        average, so from a start farther than theirs the corner, sliding along the hole's side
        wall, was still 0.3-0.4 mm short of the hole's corner when the DMP turned the peg
        upright, and an upright peg that far off the axis stays on the rim ("peg at 0.0 mm").
        Measured (``skills run``, 20 trials each of seeds 5, 21, 33, 41, 57, one library): off
        89/100, 0.0002 m/s 94/100 (the five it gained all failed without it; it lost none),
        mean insertion 508 -> 560 samples. Held log rows repeat the DMP sample index
        (``ExecutionLog.dmp_index``), so the rewards of PoWER map onto the samples as before.
        0 = off.
    upright_hold_max_s : float
        The most seconds the DMP is held in all (a peg that slides on without ever meeting a
        wall must not hold it for ever); skills' time bounds add it to the horizon.
    corner_align_deg : float
        Peg insertion given a ``peg_outline``: when the bottom vertex the hole search left in
        the hole (the lowest, at least 0.1 mm below the plate) lies this many degrees or more,
        about the vertical, from the side the skill's tilt lowers, turn the skill's sideways
        push and its tilt about the vertical by that angle for the whole insertion (the yaw
        stays the reference's): the peg leans toward and pushes along the corner that is in the
        hole, as a person's insertion does (the corner slides into the hole's matching corner,
        whose two walls centre it; then upright). The measured DMP state is expressed in the
        turned frame. Why: a skill learned on one peg leans toward that peg's corner, and on
        another peg a different vertex is the one in the hole; the unturned push then drives
        that vertex along the hole's wall instead of into its corner. Measured on the
        rectangle's skills (the default library of ``reproduce all``, 100 staged trials, 20 per
        shape, the sliding search), the vertex's offset: rect 6-9.6 degrees, pentagon 12-25,
        hexagon 18-29, star 11-23, triangle 48-60 (from its edge-on starts) or 2-8; successes
        rect/pentagon/hexagon/triangle/star 19/19/19/12/17 unturned, 19/19/19/19/19 at 10
        degrees (the rect never turned), 19/19/18/19/19 at 15; turning the push alone, not the
        tilt, 19/19/19/16/15. 0 = off; acts only where a caller passes the outline.
    corner_align_ramp_s : float
        The corner alignment's turn is ramped in over this long (s) from the insertion's start
        (0: at once). Measured as above: 0 s 19/19/18/19/19, 0.5 and 1.0 s 19/19/19/19/19.
    sensor_in_flange : ndarray, shape (4, 4)
        FT sensor frame in the flange frame (identity: the FT300 frame as tool0_controller).
    safety : SafetyLimits
    joint_limits : JointLimits
        Ruckig limits.
    ik_guard : IKGuard
        IK guards; ``max_joint_jump`` is per tick here (a larger jump is a branch switch).
    """

    command_period: float = 0.002
    gains: AdmittanceGains = field(default_factory=lambda: AdmittanceGains(rotational_damping=np.array([1.5, 1.5, 0.3])))
    press_force: float = 10.0
    force_damping: float = 800.0
    search_stiffness_xy: float = 2000.0
    search_rotational_stiffness: np.ndarray = field(default_factory=lambda: np.array([20.0, 20.0, 2.0]))
    search_sweep_distance: float = 0.0
    search_sweep_speed: float = 0.004
    search_found_depth: float = 0.0003
    insertion_rotational_stiffness: np.ndarray = field(default_factory=lambda: np.array([8.0, 8.0, 2.0]))
    start_on_contact: bool = True
    contact_force: float = 3.0
    approach_speed: float = 0.005
    contact_settle: float = 0.0
    contact_probe_deg: float = 0.0
    contact_probe_period: float = 1.0
    contact_probe_ramp: float = 0.2
    approach_timeout: float = 5.0
    max_input_age: float = 0.006
    approach_surface_z: float | None = None
    approach_slow_distance: float = 0.004
    approach_contact_speed: float = 0.005
    wrench_filter: float = 0.5
    phase_coupling: float = 0.0
    insertion_lateral_damping: float = 800.0
    insertion_max_speed: float = 0.0025
    insertion_overrun_steps: int = 0
    insertion_overrun_stall_steps: int = 0
    insertion_max_angular_speed: float = 0.1
    deep_insertion_depth: float = 0.002
    deep_stiffness_xy: float = 800.0
    deep_max_speed: float = 0.006
    deep_push_force: float = 0.0
    deep_rotational_stiffness: np.ndarray = field(default_factory=lambda: np.array([1.5, 1.5, 0.05]))
    friction_compensation: float = 0.0
    rim_yaw_stiffness: float = 0.0
    rim_stall_speed: float = 0.002
    rim_rock_deg: float = 0.0
    rim_rock_stiffness: np.ndarray = field(default_factory=lambda: np.array([4.0, 4.0, 6.0]))
    rim_min_press: float = 0.0
    deep_upright_first_deg: float = 0.0
    deep_upright_press: float = 2.0
    upright_hold_speed: float = 0.0
    upright_hold_max_s: float = 3.0
    corner_align_deg: float = 0.0
    corner_align_ramp_s: float = 0.5
    sensor_in_flange: np.ndarray = field(default_factory=lambda: np.eye(4))
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    joint_limits: JointLimits = field(default_factory=lambda: UR3_LIMITS)
    ik_guard: IKGuard = field(default_factory=lambda: IKGuard(max_joint_jump=0.05))

    def time_limit(self, skill_type: str, n_steps: int, dt: float = 0.02, stop_s: float = 2.0) -> float:
        """Seconds a skill of ``n_steps`` DMP samples (period ``dt``) may take before a timeout
        stop: a hole search its approach, contact phase and horizon; an insertion its horizon,
        overrun (``insertion_overrun_steps``) and upright hold (``upright_hold_max_s``); both
        plus ``stop_s`` for the stop. The in-process runners and the node's stage watchdog
        use this one bound, so a skill is given the same time on both."""
        if skill_type not in SKILL_TYPES:
            raise ValueError(f"skill_type must be one of {SKILL_TYPES}, got {skill_type!r}")
        n_steps = int(n_steps)
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        if skill_type == "hole_search":
            return self.approach_timeout + self.contact_phase_s + n_steps * dt + self.sweep_s + stop_s
        return (n_steps + self.insertion_overrun_steps) * dt + self.upright_hold_max_s + stop_s

    @property
    def sweep_s(self) -> float:
        """Seconds the hole search's sideways slide may take at most (``search_sweep_distance``):
        out to one side and across to the other is 3 distances, and the peg trails its set-point
        (:data:`SWEEP_TIME_FACTOR`)."""
        return SWEEP_TIME_FACTOR * self.search_sweep_distance / self.search_sweep_speed

    @property
    def contact_phase_s(self) -> float:
        """Seconds a hole search holds the contact before its DMP starts: the flat settle and
        the contact probe (when there is one), counted from the first contact."""
        probe = probe_duration(self.contact_probe_period, self.contact_probe_ramp) if self.contact_probe_deg > 0 else 0.0
        return self.contact_settle + probe

    def __post_init__(self):
        for name, may_be_zero in (("command_period", False), ("press_force", True), ("force_damping", False),
                                  ("insertion_lateral_damping", False), ("insertion_max_speed", False),
                                  ("insertion_max_angular_speed", False),
                                  ("deep_insertion_depth", False),
                                  ("deep_stiffness_xy", True), ("deep_max_speed", False), ("deep_push_force", True),
                                  ("friction_compensation", True),
                                  ("search_stiffness_xy", True), ("contact_force", False),
                                  ("search_sweep_distance", True), ("search_sweep_speed", False),
                                  ("search_found_depth", False),
                                  ("approach_speed", False), ("approach_timeout", False),
                                  ("max_input_age", False), ("approach_slow_distance", True),
                                  ("approach_contact_speed", False),
                                  ("contact_settle", True), ("contact_probe_deg", True),
                                  ("contact_probe_period", False), ("contact_probe_ramp", True),
                                  ("rim_yaw_stiffness", True),
                                  ("rim_stall_speed", False), ("rim_rock_deg", True),
                                  ("rim_min_press", True),
                                  ("deep_upright_first_deg", True), ("deep_upright_press", True),
                                  ("upright_hold_speed", True), ("upright_hold_max_s", True),
                                  ("corner_align_deg", True), ("corner_align_ramp_s", True)):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not may_be_zero):
                raise ValueError(f"ExecutionConfig.{name} must be a finite number > 0"
                                 f"{' (or 0)' if may_be_zero else ''}, got {value!r}")
            object.__setattr__(self, name, value)
        if self.corner_align_deg > 180.0:
            raise ValueError(f"ExecutionConfig.corner_align_deg must be in [0, 180] (0 = off), "
                             f"got {self.corner_align_deg!r}")
        if self.approach_surface_z is not None:
            surface = float(self.approach_surface_z)
            if not math.isfinite(surface):
                raise ValueError(f"ExecutionConfig.approach_surface_z must be finite or None, got {surface!r}")
            object.__setattr__(self, "approach_surface_z", surface)
        object.__setattr__(self, "search_rotational_stiffness",
                           _triple(self.search_rotational_stiffness, "ExecutionConfig.search_rotational_stiffness"))
        object.__setattr__(self, "insertion_rotational_stiffness",
                           _triple(self.insertion_rotational_stiffness,
                                   "ExecutionConfig.insertion_rotational_stiffness"))
        object.__setattr__(self, "rim_rock_stiffness",
                           _triple(self.rim_rock_stiffness, "ExecutionConfig.rim_rock_stiffness"))
        object.__setattr__(self, "deep_rotational_stiffness",
                           _triple(self.deep_rotational_stiffness, "ExecutionConfig.deep_rotational_stiffness"))
        for name in ("insertion_overrun_steps", "insertion_overrun_stall_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"ExecutionConfig.{name} must be a non-negative int, got {value!r}")
            object.__setattr__(self, name, int(value))
        alpha = float(self.wrench_filter)
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"ExecutionConfig.wrench_filter must be in (0, 1], got {self.wrench_filter!r}")
        object.__setattr__(self, "wrench_filter", alpha)
        sensor = np.ascontiguousarray(self.sensor_in_flange, dtype=float)  # as the compiled tick takes it
        if sensor.shape != (4, 4) or not np.all(np.isfinite(sensor)):
            raise ValueError(f"ExecutionConfig.sensor_in_flange must be a finite (4, 4) transform, got {sensor.shape}")
        object.__setattr__(self, "sensor_in_flange", sensor)


@dataclass(frozen=True)
class ExecutionLog:
    """The 50 Hz log of one execution: row k is DMP sample k (t_k = k dt after the DMP start).

    Attributes
    ----------
    skill_type : str
    time : ndarray, shape (n,)
        Tick time of the sample (the observation's t, s).
    q : ndarray, shape (n, 6)
        Measured joints (rad).
    wrench : ndarray, shape (n, 6)
        FT reading (sensor frame, N and N m): the mean of the command ticks' readings since the
        previous row (a 20 ms boxcar at 500 Hz), as the classifier node resamples the sensor
        stream (:class:`peghole_classifier.resampler.Resampler`) and demonstrations are loaded
        (:func:`peghole_learner.skills.resample_trace`). Not every tenth reading: a point sample
        carries the full sensor noise, so HMMs trained on the robot's own executions saw a
        noisier reaction than the node scores live (measured on 8 first contacts recorded from
        the node graph: scored as point samples, each skill's log-likelihood of the 50-sample
        window 60-220 nats below the same stream's bin means). The DMP's first row averages the
        ticks since the approach's last row (the DMP starts on the contact's tick, off the grid).
    tcp_quaternion : ndarray, shape (n, 4)
        TCP orientation (w, x, y, z), world.
    dmp_setpoint : ndarray, shape (n, n_dims)
        The DMP's X(t_k).
    dmp_measured : ndarray, shape (n, n_dims)
        The measured counterpart (:func:`measured_dmp_state`).
    dmp_index : ndarray of int, shape (n,)
        The DMP sample each row executed (the insertion's overrun rows past T repeat the last
        index; otherwise 0, 1, ..., n-1). PoWER maps rows to basis activations with it.
    approach_time : ndarray, shape (m,)
        Hole search with ``start_on_contact``: tick times of the 50 Hz samples before the DMP
        started (approach and contact settle).
    approach_wrench : ndarray, shape (m, 6)
        Their FT readings (bin means, as ``wrench``): the reaction the classifier sees before the
        skill moves.
    """

    skill_type: str
    time: np.ndarray
    q: np.ndarray
    wrench: np.ndarray
    tcp_position: np.ndarray
    tcp_quaternion: np.ndarray
    dmp_setpoint: np.ndarray
    dmp_measured: np.ndarray
    dmp_index: np.ndarray | None = None
    approach_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    approach_wrench: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))

    def __post_init__(self):
        if self.dmp_index is None:
            object.__setattr__(self, "dmp_index", np.arange(self.time.shape[0]))

    @property
    def n_samples(self) -> int:
        return int(self.time.shape[0])

    @property
    def rl_state(self) -> np.ndarray:
        """The paper's RL state (Table 1).

        Returns
        -------
        state : ndarray, shape (n, 9) for hole search, (n, 7) for insertion
            (fx, fy, fz, mx, my, mz, rx, ry, rz) with F, M the FT reading (sensor frame) and R
            the measured rotation relative to the reference; or (fx, ..., mz, p_z) with p_z the
            TCP height (world, m).
        """
        if self.skill_type == "hole_search":
            return np.hstack([self.wrench, self.dmp_measured])
        return np.hstack([self.wrench, self.tcp_position[:, 2:3]])

    def as_arrays(self) -> dict:
        """Plain dict of the arrays (for npz files), with ``rl_state``."""
        return {
            "time": self.time, "q": self.q, "wrench": self.wrench, "tcp_position": self.tcp_position,
            "tcp_quaternion": self.tcp_quaternion, "dmp_setpoint": self.dmp_setpoint,
            "dmp_measured": self.dmp_measured, "dmp_index": self.dmp_index, "rl_state": self.rl_state,
            "approach_time": self.approach_time, "approach_wrench": self.approach_wrench,
        }


@dataclass(frozen=True)
class ExecutionResult:
    """Outcome of one skill execution.

    Attributes
    ----------
    skill_type : str
    status : str
        "completed", "stop_requested", "safety", "no_contact", "timeout" or "physics_error".
    reason : str
        Human-readable detail (the safety violation, ...).
    n_steps : int
        50 Hz DMP samples executed (the paper's execution time steps; 0 if the DMP never
        started).
    duration : float
        Seconds from the DMP start to its last sample.
    stop_time : float or None
        Tick time at which the stop began (None if it never did).
    rest_time : float or None
        Tick time at which the arm came to rest.
    ticks : int
        Command ticks processed.
    log : ExecutionLog
    rollout : Rollout or None
        The DMP samples (phase, basis activations, exploration) for PoWER; None if the DMP
        never started.
    """

    skill_type: str
    status: str
    reason: str
    n_steps: int
    duration: float
    stop_time: float | None
    rest_time: float | None
    ticks: int
    log: ExecutionLog
    rollout: Rollout | None

    @property
    def success(self) -> bool:
        """True when the skill ran to its end or was stopped on request (not a fault)."""
        return self.status in (STATUS_COMPLETED, STATUS_STOP_REQUESTED)


def measured_dmp_state(skill_type: str, rotation, wrench, sensor_rotation, reference_rotation,
                       turn=None) -> np.ndarray:
    """The DMP state of a measured configuration (for logs, phase coupling and DMP fitting).

    Parameters
    ----------
    skill_type : {"hole_search", "peg_insertion"}
    rotation : ndarray, shape (3, 3)
        TCP orientation (world).
    wrench : ndarray, shape (6,)
        FT reading (sensor frame).
    sensor_rotation : ndarray, shape (3, 3)
        Sensor orientation (world).
    reference_rotation : ndarray, shape (3, 3)
        The skill's reference orientation (world; usually the TCP orientation at the skill start).
    turn : ndarray, shape (3, 3), optional
        Insertion: a rotation about world z by which the skill's push and tilt are turned
        (``ExecutionConfig.corner_align_deg``); the state is then the one in the turned frame:
        the force in ``turn @ force_frame``, the rotation with its tilt turned back.

    Returns
    -------
    state : ndarray, shape (3,) or (6,)
        Hole search: rotation vector of R_ref^T R (tool frame). Insertion: the force the peg
        exerts on the environment (R_sensor @ F_reading, in :func:`force_frame`: world turned
        by the reference's yaw) followed by that rotation.
    """
    if skill_type not in SKILL_TYPES:
        raise ValueError(f"skill_type must be one of {SKILL_TYPES}, got {skill_type!r}")
    if turn is None or skill_type == "hole_search":
        relative = rotvec_from_rotation_matrix(reference_rotation.T @ rotation)
        if skill_type == "hole_search":
            return relative
        frame = force_frame(reference_rotation)
    else:
        # The inverse of the executor's turned command turn R_ref R(x) R_ref^T turn^T R_ref.
        turned = turn @ reference_rotation
        relative = rotvec_from_rotation_matrix(turned.T @ rotation @ reference_rotation.T @ turned)
        frame = turn @ force_frame(reference_rotation)
    force = frame.T @ (sensor_rotation @ np.asarray(wrench, dtype=float)[:3])
    return np.concatenate([force, relative])


def peg_outline_array(outline, name: str = "peg_outline") -> np.ndarray:
    """``outline`` as a float (N, 2) array, N >= 3, finite; else ValueError naming ``name``."""
    array = np.asarray(outline, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] < 3 or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be a finite (N, 2) array with N >= 3, got shape {array.shape}")
    return array


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def force_frame(reference_rotation) -> np.ndarray:
    """The frame of the insertion force state: world z, x and y turned by the reference's yaw.

    The peg starts aligned with the hole as vision sees it, so this is the estimated hole frame
    (to the 2-3 degree vision error): a skill learned with the hole at one yaw pushes the same
    way relative to a hole at another (the cell places holes within +-15 degrees), while
    "pressing down" stays fz < 0.

    Parameters
    ----------
    reference_rotation : ndarray, shape (3, 3)

    Returns
    -------
    R : ndarray, shape (3, 3)
        Rotation about world z; force_world = R @ force_state.
    """
    R = np.asarray(reference_rotation, dtype=float)
    return _rot_z(math.atan2(R[1, 0], R[0, 0]))


class SkillExecutor:
    """Executes one skill, one command tick at a time (see the module docstring).

    Parameters
    ----------
    skill_type : {"hole_search", "peg_insertion"}
    dmp : DMP
        Fitted, with ``n_dims`` 3 (hole search) or 6 (insertion).
    tcp : ndarray, shape (4, 4)
        TCP (peg tip) in the flange frame.
    n_steps : int, optional
        Horizon T (50 Hz samples); default the DMP's. The DMP's tau follows (time scaling).
    goal : array-like, shape (n_dims,), optional
        Target X^g; default the DMP's.
    start : array-like, shape (n_dims,), optional
        X0; default: the measured rotation relative to the reference (zero with the default
        reference) and, for insertion, the DMP's fitted start force.
    exploration : array-like, shape (n_dims, n_weights) or (T, n_dims, n_weights), optional
        PoWER's eps on the weights (passed to :class:`DMPRunner`).
    rotation_reference : ndarray, shape (3, 3), optional
        Reference orientation (world) of the rotation state; default the TCP orientation when
        the DMP starts.
    config : ExecutionConfig, optional
    initial_command : array-like, shape (6,), optional
        The joint setpoint in force before the skill (default: the first measured joints).
    surface_height : float, optional
        Peg insertion: TCP height (world z, m) where the hole search met the plate. Once the
        TCP is ``deep_insertion_depth`` below it the peg is in the hole and the tilt stiffness
        drops to ``deep_rotational_stiffness`` (the hole's walls then align the peg, and a
        stiff tilt would wedge it). Above that depth an upright peg that makes no progress is
        stuck on the rim, which ``ExecutionConfig.rim_rock_deg`` acts on; without
        ``surface_height`` neither applies.
    peg_outline : array-like, shape (N, 2), optional
        Hole search: the peg's bottom outline (m) in the TCP frame (the peg's CAD), N >= 3. With
        it the executor can tell whether the tilt has a corner in the hole (the lowest vertex
        below the plate where the probe met it) and, with
        ``ExecutionConfig.search_sweep_distance``, slides the peg sideways when it has not.
        Peg insertion (with ``surface_height``): which vertex is in the hole, toward which
        ``ExecutionConfig.corner_align_deg`` turns the skill's push and tilt.

    Attributes
    ----------
    state : str
        "init", "approach", "running", "stopping" or "done".
    done : bool
    ticks : int
    planned_steps : int
        The DMP horizon in samples (``n_steps``, or the DMP's own length).
    sweep_samples : int
        Hole search: 50 Hz samples of the sideways slide (0: none; see ``search_sweep_distance``).
    sweep_found : bool or None
        Hole search with a ``peg_outline``: whether a corner was in the hole when the search
        ended (None: not judged, no outline or it did not end on its own).
    corner_offset_deg : float or None
        Peg insertion with a ``peg_outline``: the angle (deg, about world z, counter-clockwise)
        from the side the skill's tilt lowered at its start to the vertex in the hole (None: no
        vertex 0.1 mm in, or the peg upright).
    corner_turned : bool
        Whether the insertion turned its push and tilt by ``corner_offset_deg`` (see
        ``ExecutionConfig.corner_align_deg``).
    """

    #: The admittance step, its pose and the IK in one compiled call
    #: (:func:`~peghole_dmp.command_kernels.admittance_to_joints`); False takes the Python classes
    #: (CartesianAdmittance.update, pose_matrix, inverse_kinematics) instead, which give the same
    #: setpoints: for comparison (tests/unit/test_command_kernels.py).
    compiled_command = True

    def __init__(
        self,
        skill_type: str,
        dmp: DMP,
        tcp,
        *,
        n_steps: int | None = None,
        goal=None,
        start=None,
        exploration=None,
        rotation_reference=None,
        config: ExecutionConfig | None = None,
        initial_command=None,
        surface_height=None,
        peg_outline=None,
    ):
        if skill_type not in SKILL_TYPES:
            raise ValueError(f"skill_type must be one of {SKILL_TYPES}, got {skill_type!r}")
        if not isinstance(dmp, DMP) or not dmp.is_fitted:
            raise ValueError("dmp must be a fitted peghole_dmp.DMP")
        if dmp.n_dims != SKILL_DIMS[skill_type]:
            raise ValueError(
                f"a {skill_type} DMP has n_dims = {SKILL_DIMS[skill_type]}, got n_dims = {dmp.n_dims}"
            )
        tcp = np.asarray(tcp, dtype=float)
        if tcp.shape != (4, 4) or not np.all(np.isfinite(tcp)):
            raise ValueError(f"tcp must be a finite (4, 4) transform, got shape {tcp.shape}")
        self.skill_type = skill_type
        self.dmp = dmp
        self.tcp = np.array(tcp, order="C")  # an own copy, frozen: the IK's inverse of it is computed once
        self.tcp.setflags(write=False)
        self.config = config or ExecutionConfig()
        cfg = self.config
        ratio = dmp.dt / cfg.command_period
        self._ticks_per_sample = int(round(ratio))
        if self._ticks_per_sample < 1 or abs(ratio - self._ticks_per_sample) > 1e-9:
            raise ValueError(
                f"the DMP period {dmp.dt} s must be a whole multiple of the command period {cfg.command_period} s"
            )
        self._runner_args = dict(n_steps=n_steps, goal=goal, exploration=exploration,
                                 phase_coupling=cfg.phase_coupling)
        self._start_override = None if start is None else np.asarray(start, dtype=float)
        if self._start_override is not None and self._start_override.shape != (dmp.n_dims,):
            raise ValueError(f"start must have shape (n_dims,) = ({dmp.n_dims},), got {self._start_override.shape}")
        # Validate the runner arguments now (shapes of goal and exploration), not mid-skill.
        self.planned_steps = DMPRunner(dmp, n_steps, goal=goal, exploration=exploration).n_steps
        if rotation_reference is not None:
            rotation_reference = np.asarray(rotation_reference, dtype=float)
            if rotation_reference.shape != (3, 3) or not np.all(np.isfinite(rotation_reference)):
                raise ValueError(f"rotation_reference must be a finite (3, 3) matrix, got {rotation_reference.shape}")
        self._rotation_reference = rotation_reference
        self._initial_command = None if initial_command is None else np.asarray(initial_command, dtype=float)
        if surface_height is not None and not math.isfinite(float(surface_height)):
            raise ValueError(f"surface_height must be finite, got {surface_height!r}")
        self._surface_height = None if surface_height is None else float(surface_height)
        self._peg_outline = None
        if peg_outline is not None:
            outline = peg_outline_array(peg_outline)
            self._peg_outline = np.column_stack([outline, np.zeros(len(outline))])
        self.sweep_samples = 0
        self.sweep_found: bool | None = None
        self._sweep_leg: int | None = None  # +1 out to one side, -1 across to the other (None: not started)
        self._sweep_offset = 0.0  # the set-point's offset (m) from where the slide began, along its axis
        self._sweep_origin = np.zeros(2)
        self._sweep_axis = np.zeros(2)
        self._sweep_max_samples = int(math.ceil(cfg.sweep_s / dmp.dt))
        self.corner_offset_deg: float | None = None
        self._corner_turn: np.ndarray | None = None  # world-z rotation of the push and tilt (corner_align_deg)

        self.safety = SafetyMonitor(cfg.safety)
        self.admittance: CartesianAdmittance | None = None
        self.smoother: JointSmoother | None = None
        self.runner: DMPRunner | None = None
        self.state = _INIT
        self.ticks = 0
        self._status = ""
        self._reason = ""
        self._stop_request: str | None = None
        self._stop_time: float | None = None
        self._rest_time: float | None = None
        self._approach_start = 0.0
        self._paused_s = 0.0  # seconds of blind and late ticks (see ExecutionConfig.max_input_age)
        self._last_tick_t: float | None = None
        self.blind_ticks = 0
        self.late_ticks = 0  # ticks later than 1.5 command periods (see max_input_age)
        self._blind = False  # the last tick stood still
        self._target_hold_left: int | None = None  # see hold_at_target
        self.target_hold_rows = 0
        self._contact_clock = 0.0  # skill clock (t - _paused_s) at the first contact
        self._log: dict[str, list] = {k: [] for k in ("time", "q", "wrench", "tcp_position", "tcp_rotation",
                                                          "dmp_setpoint", "dmp_measured", "dmp_index")}
        self._filtered_wrench: np.ndarray | None = None
        self._approach_log: tuple[list, list] = ([], [])
        self._approach_ticks = 0
        # The wrench of the ticks since the last 50 Hz sample, summed: what a sample logs is their
        # mean (see ExecutionLog.wrench).
        self._wrench_bin = np.zeros(6)
        self._wrench_bin_ticks = 0
        self._contact_time: float | None = None
        self._probe_start: float | None = None
        self._probe_reference: np.ndarray | None = None
        self._upright_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._orientation_hold = OrientationHold()
        self._previous_command: np.ndarray | None = None
        self._ik_reference: np.ndarray | None = None
        self.tick_seconds = 0.0  # wall time spent in tick() (for the per-tick cost)

        n = dmp.n_dims
        self._sensor_at_flange = bool(np.array_equal(cfg.sensor_in_flange, np.eye(4)))
        # What the compiled tick (command_kernels) takes, prepared once.
        self._tcp_inverse = inverse_transform_cached(self.tcp)
        self._ik_guard_array = _kernels.ik_guard_array(cfg.ik_guard)
        if skill_type == "hole_search":
            self._stiffness = np.array([cfg.search_stiffness_xy, cfg.search_stiffness_xy, 0.0])
            self._rotational_stiffness = cfg.search_rotational_stiffness
            self._press = np.array([0.0, 0.0, -cfg.press_force])
            self._damping = cfg.gains.damping.copy()
            self._damping[2] = cfg.force_damping
        else:
            self._stiffness = np.zeros(3)
            self._damping = np.array([cfg.insertion_lateral_damping, cfg.insertion_lateral_damping, cfg.force_damping])
            self._rotational_stiffness = cfg.insertion_rotational_stiffness
            self._press = None
        self._hermite = np.zeros((4, n))

    # ------------------------------------------------------------------ public API
    @property
    def done(self) -> bool:
        return self.state == _DONE

    @property
    def contact_time(self) -> float | None:
        """Tick time of the first contact of a hole search's approach (None before it)."""
        return self._contact_time

    @property
    def stopping(self) -> bool:
        return self.state in (_STOPPING, _DONE)

    @property
    def running(self) -> bool:
        """True while the DMP is being executed."""
        return self.state == _RUNNING

    @property
    def command_period(self) -> float:
        return self.config.command_period

    @property
    def n_steps_done(self) -> int:
        """DMP samples executed so far."""
        return len(self._log["time"])

    def request_stop(self, reason: str = "stop requested", status: str = STATUS_STOP_REQUESTED) -> None:
        """Ask for an early stop (iPoWER's stop signal, a cancel): the next tick starts
        braking through ruckig. Ignored once a stop is under way."""
        if self._stop_request is None and not self.stopping:
            self._stop_request = (status, reason)

    def hold_at_target(self, n_samples: int) -> None:
        """Hold the DMP's current set-point for ``n_samples`` more 50 Hz samples, then complete.

        Each held sample is logged (the same ``dmp_index``, the sample being executed), so a
        learner can reward what the sensor reads while the robot holds the target after an
        early stop instead of assuming it (``self_learning.target_hold: measured``). The rows
        it adds are counted in :attr:`target_hold_rows`. Call while :attr:`running`; a second
        call, or one during a stop, is ignored.
        """
        n = int(n_samples)
        if n < 0:
            raise ValueError(f"n_samples must be >= 0, got {n_samples!r}")
        if not self.running:
            raise RuntimeError(f"hold_at_target needs a running DMP (state {self.state!r})")
        if self._target_hold_left is None and self._stop_request is None:
            self._target_hold_left = n

    @property
    def holding_target(self) -> bool:
        """True once :meth:`hold_at_target` has taken effect."""
        return self._target_hold_left is not None

    def abort(self, status: str, reason: str) -> None:
        """End immediately without further commands (the plant failed, e.g. a physics error)."""
        if self.state != _DONE:
            self._status, self._reason = status, reason
            self.state = _DONE

    def tick(self, t: float, q, wrench, q_stamp: float | None = None, wrench_stamp: float | None = None):
        """Process one observation and return the command for this tick.

        Parameters
        ----------
        t : float
            Time of the tick (s, any monotonic clock; the cell's time in process).
        q : ndarray, shape (6,)
            Measured joint positions (rad).
        wrench : ndarray, shape (6,)
            FT reading (sensor frame, payload-compensated, tared).
        q_stamp, wrench_stamp : float, optional
            Measurement times, for the stale-input watchdog; default ``t``.

        Returns
        -------
        position : ndarray, shape (6,)
            Joint setpoint (rad). Do not modify (it may be the executor's own array).
        velocity : ndarray, shape (6,)
            Setpoint velocity (rad/s), the servo's feed-forward.

        Raises
        ------
        ValueError
            Only if the very first observation is unusable (non-finite joints) and no
            ``initial_command`` was given: there is then no setpoint that is safe to send.
            Any later bad input stops the arm through ruckig instead.
        """
        started = _time.perf_counter()
        try:
            return self._tick(t, q, wrench, q_stamp, wrench_stamp)
        finally:
            self.ticks += 1
            self.tick_seconds += _time.perf_counter() - started

    def result(self) -> ExecutionResult:
        """The outcome (call when :attr:`done`; before that it reports the state so far)."""
        log = self._log
        n = len(log["time"])
        n_dims = self.dmp.n_dims
        rotations = np.array(log["tcp_rotation"]) if n else np.zeros((0, 3, 3))
        execution_log = ExecutionLog(
            skill_type=self.skill_type,
            time=np.array(log["time"], dtype=float),
            q=np.array(log["q"]).reshape(n, 6),
            wrench=np.array(log["wrench"]).reshape(n, 6),
            tcp_position=np.array(log["tcp_position"]).reshape(n, 3),
            tcp_quaternion=quaternion_from_matrix(rotations) if n else np.zeros((0, 4)),
            dmp_setpoint=np.array(log["dmp_setpoint"]).reshape(n, n_dims),
            dmp_measured=np.array(log["dmp_measured"]).reshape(n, n_dims),
            dmp_index=np.array(log["dmp_index"], dtype=int).reshape(n),
            approach_time=np.array(self._approach_log[0], dtype=float),
            approach_wrench=np.array(self._approach_log[1], dtype=float).reshape(-1, 6),
        )
        rollout = None
        if self.runner is not None:
            rollout = self.runner.result(stopped_early=not self.runner.done)
            executed = len(set(log["dmp_index"]))
            if rollout.n_steps > executed:
                # The runner is one sample ahead (the target of the interpolation in progress):
                # keep the samples actually executed (log rows map to them by dmp_index).
                rollout = replace(rollout, **{name: getattr(rollout, name)[:executed] for name in (
                    "times", "positions", "velocities", "accelerations", "phase", "activations",
                    "features", "exploration")})
        status = self._status or ("" if self.done else self.state)
        duration = (n - 1) * self.dmp.dt if n else 0.0
        return ExecutionResult(self.skill_type, status, self._reason, n, duration, self._stop_time,
                               self._rest_time, self.ticks, execution_log, rollout)

    # ------------------------------------------------------------------ internals
    def _begin(self, t: float, q: np.ndarray) -> None:
        """First tick: initialise the admittance, the smoother and (maybe) the DMP."""
        command = q if self._initial_command is None else self._initial_command
        # The admittance starts at the commanded pose, not the measured one: in contact the
        # stiff servo lags its setpoint by the contact force over its stiffness, and starting
        # at the measured pose would lift the peg off by that lag (a skill that follows another
        # bounced on the plate, 20 N spikes, until this).
        T = flange_transform(command) @ self.tcp
        self.admittance = CartesianAdmittance(T[:3, 3], T[:3, :3], self.config.gains)
        self.smoother = JointSmoother(command, self.config.joint_limits, self.config.command_period)
        self._previous_command = self.smoother.position.copy()
        self._ik_reference = np.array(command, dtype=float)
        self._hold_position = T[:3, 3].copy()
        self._hold_rotation = T[:3, :3].copy()
        if self.skill_type == "hole_search" and self.config.start_on_contact:
            self.state = _APPROACH
            self._approach_start = t
        else:
            self._start_dmp(T)

    def _start_dmp(self, T_tcp: np.ndarray) -> None:
        """Start the DMP at the current (commanded) pose."""
        adm = self.admittance
        if self.state == _APPROACH and self._probe_start is None:
            self._release_flat_hold(T_tcp)
        # Hold the position and orientation the DMP starts from (the commanded pose, which
        # the stiff servo tracks to within its small error).
        self._hold_position = adm.position.copy()
        self._hold_rotation = adm.rotation.copy()
        if self._upright_pose is None:
            self._upright_pose = (T_tcp[:3, :3].copy(), T_tcp[:3, 3].copy())
        if self._rotation_reference is not None:
            self._reference = self._rotation_reference
        elif self._probe_reference is not None:
            # The upright pose before the probe: what the contact moment still bends after it
            # (a fraction of a degree) is where the DMP starts, not a new "upright".
            self._reference = self._probe_reference
        else:
            self._reference = self._hold_rotation
        self._force_frame = force_frame(self._reference)
        if self.skill_type == "peg_insertion":
            self._align_to_corner(T_tcp)
        if self._start_override is not None:
            start = self._start_override
        else:
            relative = rotvec_from_rotation_matrix(self._reference.T @ adm.rotation)
            if self.skill_type == "hole_search":
                start = relative
            else:
                start = np.concatenate([self.dmp.start_[:3], relative])
        args = self._runner_args
        self.runner = DMPRunner(self.dmp, args["n_steps"], start=start, goal=args["goal"],
                                exploration=args["exploration"], phase_coupling=args["phase_coupling"])
        self._sample_position = self.runner.position.copy()
        self._sample_velocity = self.runner.velocity.copy()
        self._run_tick = 0
        self._overrun_steps = 0
        self._overrun_best_z = np.inf  # the lowest TCP height of the overrun's last progress
        self._overrun_progress_step = 0
        self._deep = False
        self._deep_upright = None
        self._best_depth = -np.inf
        self._stuck_since = None
        self._rock_start = None
        self._rocked = False
        self._upright_hold_left = int(round(self.config.upright_hold_max_s / self.dmp.dt))
        self._peak_tilt = 0.0
        self._rim_yaw_held = self.skill_type == "peg_insertion" and self.config.rim_yaw_stiffness > 0.0
        if self._rim_yaw_held:
            self._rotational_stiffness = self.config.insertion_rotational_stiffness.copy()
            self._rotational_stiffness[2] = self.config.rim_yaw_stiffness
        self.state = _RUNNING

    def _align_to_corner(self, T_tcp: np.ndarray) -> None:
        """At the insertion's start: measure ``corner_offset_deg`` and, past
        ``ExecutionConfig.corner_align_deg``, turn the force frame (and, in the tick, the tilt)
        toward the vertex in the hole."""
        if self._peg_outline is None or self._surface_height is None:
            return
        R = T_tcp[:3, :3]
        heights = self._vertex_heights(T_tcp)
        lowest = int(np.argmin(heights))
        # The bottom leans away from its lowered side: the horizontal part of the TCP's z axis
        # (pointing down the peg) points away from it (as in _sweep_step).
        lowered = -R[:2, 2]
        if self._surface_height - heights[lowest] < CORNER_ALIGN_MIN_DEPTH_M or \
                math.hypot(lowered[0], lowered[1]) < math.sin(CORNER_ALIGN_MIN_LEAN_RAD):
            return
        vertex = R[:2] @ self._peg_outline[lowest]
        offset = math.atan2(vertex[1], vertex[0]) - math.atan2(lowered[1], lowered[0])
        offset = (offset + math.pi) % (2.0 * math.pi) - math.pi
        self.corner_offset_deg = math.degrees(offset)
        self._corner_offset_rad = offset  # exact (the degrees are for reading)
        threshold = self.config.corner_align_deg
        if threshold > 0.0 and abs(self.corner_offset_deg) >= threshold:
            self._turn_toward_corner(0)

    def _turn_toward_corner(self, run_tick: int) -> None:
        """The corner alignment's turn ``run_tick`` ticks into the insertion: ramped in over
        ``ExecutionConfig.corner_align_ramp_s``."""
        ramp = self.config.corner_align_ramp_s
        fraction = 1.0 if ramp <= 0.0 else min(1.0, run_tick * self.config.command_period / ramp)
        self._corner_turn = _rot_z(fraction * self._corner_offset_rad)
        self._force_frame = self._corner_turn @ force_frame(self._reference)

    @property
    def corner_turned(self) -> bool:
        return self._corner_turn is not None

    def _release_flat_hold(self, T_tcp: np.ndarray) -> None:
        """End the settle's flat hold with the command continuous: its correction becomes part
        of the admittance's pose (what the probe or the DMP then starts from)."""
        if self.config.contact_settle > 0.0:
            adm = self.admittance
            adm.reset(adm.position, self._orientation_hold.update(adm.rotation, T_tcp[:3, :3]),
                      adm.velocity, adm.angular_velocity)

    def _probe_tilt(self, t: float, T_tcp: np.ndarray) -> np.ndarray | None:
        """The contact probe's tilt (rotation vector (3,) in the held pose's frame) at ``t``, or
        None when there is no probe or it has ended."""
        cfg = self.config
        if cfg.contact_probe_deg <= 0.0:
            return None
        t = t - self._paused_s  # the skill's clock (see ExecutionConfig.max_input_age)
        if self._probe_start is None:
            self._release_flat_hold(T_tcp)
            self._probe_start = t
            self._probe_reference = self.admittance.rotation.copy()
            self._upright_pose = (T_tcp[:3, :3].copy(), T_tcp[:3, 3].copy())
        tilt, done = probe_tilt(t - self._probe_start, math.radians(cfg.contact_probe_deg),
                                cfg.contact_probe_period, cfg.contact_probe_ramp)
        return None if done else tilt

    @property
    def paused_s(self) -> float:
        """Seconds the skill clock has fallen behind wall time: ticks that stood still for lack of
        fresh inputs and the lateness of late ticks (``ExecutionConfig.max_input_age``)."""
        return self._paused_s

    @property
    def upright_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Measured TCP rotation (3, 3) and position (3,) of the hole search's upright peg on the
        plate: when the flat settle ended (before the contact probe), else at the DMP's first
        sample; None before. The insertion's vertical reference and surface height."""
        return self._upright_pose

    @property
    def contact_probe_s(self) -> float:
        """Seconds the contact probe lasts (0 without one): settle + this after the first contact,
        the hole search's DMP starts."""
        return self.config.contact_phase_s - self.config.contact_settle

    def _begin_stop(self, t: float, status: str, reason: str) -> None:
        if self.stopping:
            return
        if self._blind and self.smoother is not None:
            # Standing still for lack of inputs: ruckig still has the motion from before the
            # pause, and braking from it would move the arm on, blind. The stop is the hold.
            self.smoother.reset(self._previous_command)
        self._status, self._reason = status, reason
        self._stop_time = t
        self.state = _STOPPING

    def _ik_stop(self, t: float, error: IKError):
        """Stop for an IK failure (latched in the safety monitor) and return the first stop command."""
        self.safety.trip(f"IK: {error}", t)
        self._begin_stop(t, STATUS_SAFETY, f"IK: {error}")
        return self._stop_command(t)

    def _stop_command(self, t: float):
        position, velocity = self.smoother.stop_step()
        if self.smoother.at_rest:
            self.state = _DONE
            self._rest_time = t
        self._previous_command = position
        return position, velocity

    def _sample_wrench(self) -> np.ndarray:
        """The mean wrench (6,) of the ticks since the previous 50 Hz sample; starts a new bin."""
        mean = self._wrench_bin / max(self._wrench_bin_ticks, 1)
        self._wrench_bin.fill(0.0)
        self._wrench_bin_ticks = 0
        return mean

    def _advance_dmp(self, t, q, wrench, T_flange, T_tcp, sensor_rotation) -> bool:
        """At a 50 Hz sample tick: log sample k (``wrench``: the bin's mean) and step the DMP.
        False when it has ended."""
        runner = self.runner
        if self._target_hold_left is not None and self._target_hold_left <= 0:
            return False  # the target hold is over (see hold_at_target)
        measured = measured_dmp_state(self.skill_type, T_tcp[:3, :3], wrench, sensor_rotation, self._reference,
                                      turn=self._corner_turn)
        log = self._log
        log["time"].append(float(t))
        log["q"].append(q.copy())
        log["wrench"].append(wrench)
        log["tcp_position"].append(T_tcp[:3, 3].copy())
        log["tcp_rotation"].append(T_tcp[:3, :3].copy())
        log["dmp_setpoint"].append(runner.position.copy())
        log["dmp_measured"].append(measured)
        log["dmp_index"].append(runner.step_index)
        if self._target_hold_left is not None:
            self._target_hold_left -= 1
            self.target_hold_rows += 1
            self._hold_setpoint()
            return True
        cfg = self.config
        if runner.done:
            if self.skill_type == "hole_search":
                return self._sweep_step(T_tcp)
            if self.skill_type == "peg_insertion" and (self._deep or self._rocked) and \
                    self._overrun_steps < cfg.insertion_overrun_steps:
                # Past T the transformation system settles on the goal (a constant set-point):
                # keep pushing with the goal force (or rocking on the rim) until the caller's
                # stop condition (the bottom of the hole) or the overrun budget ends it.
                z = float(T_tcp[2, 3])
                if z < self._overrun_best_z - OVERRUN_PROGRESS_M:
                    self._overrun_best_z, self._overrun_progress_step = z, self._overrun_steps
                elif cfg.insertion_overrun_stall_steps and \
                        self._overrun_steps - self._overrun_progress_step >= cfg.insertion_overrun_stall_steps:
                    return False  # stalled: no millimetre of progress in the stall window
                self._overrun_steps += 1
                self._hold_setpoint()
                return True
            return False
        if self._holds_upright():
            self._upright_hold_left -= 1
            self._hold_setpoint()
            return True
        x0, v0 = runner.position.copy(), runner.velocity.copy()
        runner.step(measured if runner.phase_coupling > 0.0 else None)
        x1, v1 = runner.position, runner.velocity
        # Cubic Hermite on s in [0, 1] over one DMP period h: p(s) = c0 + c1 s + c2 s^2 + c3 s^3.
        h = self.dmp.dt
        m0, m1 = h * v0, h * v1
        delta = x1 - x0
        c = self._hermite
        c[0] = x0
        c[1] = m0
        c[2] = 3.0 * delta - 2.0 * m0 - m1
        c[3] = -2.0 * delta + m0 + m1
        return True

    @property
    def peg_outline(self) -> np.ndarray | None:
        """The peg's bottom outline (N, 2) the executor was given (m, TCP frame), or None."""
        return None if self._peg_outline is None else self._peg_outline[:, :2].copy()

    def corner_depth(self, T_tcp: np.ndarray) -> float | None:
        """How far the peg's lowest bottom vertex is below the plate where the search met it (m,
        < 0 above), from the TCP pose ``T_tcp`` (4, 4) and the ``peg_outline``; None without an
        outline or before the contact."""
        if self._peg_outline is None or self._upright_pose is None:
            return None
        return float(self._upright_pose[1][2] - self._vertex_heights(T_tcp).min())

    def _vertex_heights(self, T_tcp: np.ndarray) -> np.ndarray:
        """World heights (m) of the ``peg_outline``'s vertices at the TCP pose ``T_tcp`` (4, 4)."""
        return self._peg_outline @ T_tcp[2, :3] + T_tcp[2, 3]

    def _sweep_step(self, T_tcp: np.ndarray) -> bool:
        """Past the hole search's horizon: one sample of the sideways slide (see
        ``ExecutionConfig.search_sweep_distance``), True while it goes on, False when the search
        ends (a corner is in the hole, the slide is over, or there is none to make)."""
        cfg = self.config
        depth = self.corner_depth(T_tcp)
        if depth is None:
            return False
        if depth >= cfg.search_found_depth:
            self.sweep_found = True
            return False
        distance = cfg.search_sweep_distance
        if self._sweep_leg is None:
            # The tilt's direction: the peg's axis leans away from the lowered side, so the
            # horizontal part of the TCP's z axis points away from the hole.
            lean = T_tcp[:2, 2]
            size = math.hypot(lean[0], lean[1])
            if distance <= 0.0 or size < 1e-4:  # no slide asked for, or an upright peg: no side is lowered
                self.sweep_found = False
                return False
            self._sweep_axis = np.array([-lean[1], lean[0]]) / size  # across the tilt
            self._sweep_origin = self._hold_position[:2].copy()
            self._sweep_offset, self._sweep_leg = 0.0, 1
        # Where the peg is, not where its set-point is: the plate's friction holds it a few
        # millimetres behind the set-point (the xy stiffness), so each leg runs until the peg
        # itself is ``distance`` to that side.
        reached = float((T_tcp[:2, 3] - self._sweep_origin) @ self._sweep_axis) * self._sweep_leg
        if reached >= distance:
            if self._sweep_leg < 0:
                self.sweep_found = False
                return False
            self._sweep_leg = -1  # across to the other side
        if self.sweep_samples >= self._sweep_max_samples:
            self.sweep_found = False
            return False
        step = cfg.search_sweep_speed * self.dmp.dt
        bound = distance + SWEEP_LEAD_M
        self._sweep_offset = float(np.clip(self._sweep_offset + self._sweep_leg * step, -bound, bound))
        self._hold_position[:2] = self._sweep_origin + self._sweep_offset * self._sweep_axis
        self.sweep_samples += 1
        self._hold_setpoint()
        return True

    def _hold_setpoint(self) -> None:
        """This sample period's interpolation: the DMP's current set-point, constant."""
        self._hermite[:] = 0.0
        self._hermite[0] = self.runner.position

    def _holds_upright(self) -> bool:
        """True when the insertion's DMP should hold this sample (see
        ``ExecutionConfig.upright_hold_speed``): the tilted peg still slides over the rim while
        the DMP's tilt set-point is shrinking toward upright."""
        cfg = self.config
        if self.skill_type != "peg_insertion" or cfg.upright_hold_speed <= 0.0:
            return False
        tilt = self.runner.position[3:5]
        size = float(np.linalg.norm(tilt))
        self._peak_tilt = max(self._peak_tilt, size)
        if self._upright_hold_left <= 0 or self._deep or self._rocked:
            return False
        # Sliding = moving along the DMP's sideways push (the upright's own turn about the
        # corner also moves the TCP sideways, and must not count).
        push = (self._force_frame @ self.runner.position[:3])[:2]
        size_push = math.hypot(push[0], push[1])
        if size_push < UPRIGHT_HOLD_MIN_PUSH_N or \
                float(self.admittance.velocity[:2] @ push) / size_push < cfg.upright_hold_speed:
            return False
        # Past the tilt's peak (its plateau wiggles a little: hold only once the tilt is
        # clearly coming down) and still shrinking.
        return bool(UPRIGHT_HOLD_MIN_TILT_RAD < size < UPRIGHT_HOLD_PEAK_FRACTION * self._peak_tilt
                    and float(tilt @ self.runner.velocity[3:5]) < 0.0)

    def _rim_rock(self, t: float, T_tcp: np.ndarray) -> np.ndarray | None:
        """The rocking reference rotation while an upright peg is stuck on the rim, else None.

        Stuck: the TCP has not gone 0.3 mm deeper for 0.3 s. The rock turns the peg about its
        axis through +-``rim_rock_deg`` at 0.5 Hz about the reference yaw (the vision
        estimate), which brackets the 2-3 degree vision error: the peg drops in when its yaw
        passes the hole's (see ``ExecutionConfig.rim_rock_deg``).
        """
        t = t - self._paused_s  # the skill's clock: a stream pause is not time stuck (max_input_age)
        depth = self._surface_height - T_tcp[2, 3]
        if depth > self._best_depth + 0.0003:
            self._best_depth, self._stuck_since = depth, t
        upright = -T_tcp[2, 2] > math.cos(math.radians(1.5))
        if not (upright and t - self._stuck_since > 0.3):
            self._rock_start = None
            return None
        if self._rock_start is None:
            self._rock_start = t
            self._rocked = True
        wiggle = math.radians(self.config.rim_rock_deg) * math.sin(math.pi * (t - self._rock_start))
        return _rot_z(wiggle) @ self._reference

    def _tick(self, t, q, wrench, q_stamp, wrench_stamp):
        if self.state == _DONE:
            return self.smoother.hold() if self.smoother is not None else (np.asarray(q, dtype=float), np.zeros(6))
        q = np.asarray(q, dtype=float)
        wrench = np.asarray(wrench, dtype=float)
        q_stamp = t if q_stamp is None else q_stamp
        wrench_stamp = t if wrench_stamp is None else wrench_stamp
        ok, reason = self.safety.check_inputs(t, q, wrench, q_stamp, wrench_stamp)
        if self.state == _INIT:
            if not ok:
                # Never started, nothing moved: hold the setpoint in force (the initial command,
                # else the measured joints). With neither finite there is nothing safe to send.
                self.abort(STATUS_SAFETY, reason)
                if self._initial_command is not None:
                    hold = self._initial_command
                elif q.shape == (6,) and np.all(np.isfinite(q)):
                    hold = q
                else:
                    raise ValueError(f"{reason}, and no finite joint state or initial_command to hold")
                self.smoother = JointSmoother(hold, self.config.joint_limits, self.config.command_period)
                return self.smoother.hold()
            self._begin(t, q)
        if not ok:
            self._begin_stop(t, STATUS_SAFETY, reason)
        elif self._stop_request is not None and not self.stopping:
            self._begin_stop(t, *self._stop_request)
        if self.state == _STOPPING:
            return self._stop_command(t)

        cfg = self.config
        if t - min(q_stamp, wrench_stamp) > cfg.max_input_age:
            # Blind (see ExecutionConfig.max_input_age): stand still, the skill's clock stopped.
            if self._last_tick_t is not None:
                self._paused_s += t - self._last_tick_t
            self._last_tick_t = t
            self.blind_ticks += 1
            self._blind = True
            # The last setpoint again, ruckig's state untouched: on resume the setpoints go on
            # from it as if no time had passed. (Braking ruckig to rest here instead, while the
            # admittance kept its velocity, made ruckig lag the resumed targets: a probe's turn
            # about the peg tip, lagged in joint space, lifted the tip 0.2 mm off the plate,
            # and the press then landed at 11 mm/s: 55 N, measured.)
            return self._previous_command.copy(), np.zeros(6)
        if self._last_tick_t is not None:
            late = t - self._last_tick_t - cfg.command_period
            if late > 0.5 * cfg.command_period:  # a late tick (see max_input_age)
                self._paused_s += late
                self.late_ticks += 1
        self._last_tick_t = t
        self._blind = False
        # Forward kinematics, the workspace check, the wrench's bin and filter and the contact
        # wrench at the TCP: one compiled call (command_kernels.executor_sense).
        T_flange, T_tcp, sensor = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
        contact_force, contact_moment = np.empty(3), np.empty(3)
        if cfg.wrench_filter >= 1.0:
            filter_mode, filtered = _kernels.FILTER_NONE, _NOT_FILTERED
        elif self._filtered_wrench is None:
            filter_mode, filtered = _kernels.FILTER_START, np.empty(6)
        else:
            filter_mode, filtered = _kernels.FILTER_UPDATE, self._filtered_wrench
        safety = self.safety
        if not _kernels.executor_sense(
                np.ascontiguousarray(q), np.ascontiguousarray(wrench), self.tcp, cfg.sensor_in_flange,
                self._sensor_at_flange, DH_D, DH_A, DH_ALPHA, safety.box_lo_array, safety.box_hi_array,
                cfg.wrench_filter, filter_mode, filtered, self._wrench_bin, T_flange, T_tcp, sensor, contact_force,
                contact_moment):
            ok, reason = safety.check_workspace(t, T_tcp[:3, 3], "measured TCP")
            if ok:  # the kernel's box test and the monitor's are the same expression
                ok, reason = safety.trip(f"measured TCP {T_tcp[:3, 3].tolist()} outside the workspace", t)
            self._begin_stop(t, STATUS_SAFETY, reason)
            return self._stop_command(t)
        if filter_mode == _kernels.FILTER_START:
            self._filtered_wrench = filtered
        self._wrench_bin_ticks += 1
        sensor_rotation = sensor[:3, :3]
        adm = self.admittance
        max_speed = None
        max_angular_speed = None
        rocking = False
        if self.state == _APPROACH:
            if self._approach_ticks % self._ticks_per_sample == 0:
                self._approach_log[0].append(float(t))
                self._approach_log[1].append(self._sample_wrench())
            self._approach_ticks += 1
            # The plate pushes back up (world +z) with the force the peg presses with.
            if self._contact_time is None and contact_force[2] >= cfg.contact_force:
                self._contact_time = t
                self._contact_clock = t - self._paused_s
            tilt = None
            if self._contact_time is not None and t - self._paused_s - self._contact_clock >= cfg.contact_settle:
                tilt = self._probe_tilt(t, T_tcp)
                if tilt is None:
                    self._start_dmp(T_tcp)  # -> _RUNNING, handled below
            if tilt is not None:
                # The contact probe (see ExecutionConfig.contact_probe_deg): the search's dynamics.
                reference_rotation = self._probe_reference @ rotation_matrix_from_rotvec(tilt)
                exerted = self._press
            elif self.state == _APPROACH:
                if self._contact_time is None and t - self._approach_start > cfg.approach_timeout:
                    self._begin_stop(t, STATUS_NO_CONTACT,
                                     f"no contact within {cfg.approach_timeout:.1f} s of approach")
                    return self._stop_command(t)
                max_speed = cfg.approach_speed
                if cfg.approach_surface_z is not None and \
                        adm.position[2] < cfg.approach_surface_z + cfg.approach_slow_distance:
                    max_speed = min(max_speed, cfg.approach_contact_speed)  # the landing (see approach_surface_z)
                reference_rotation = self._hold_rotation
                exerted = self._press
                if cfg.contact_settle > 0.0:
                    # Held flat (see ExecutionConfig.contact_settle): no yielding to the contact
                    # moment here, the measured orientation in the loop after the admittance.
                    contact_moment = np.zeros(3)
        if self.state == _RUNNING:
            phase_tick = self._run_tick % self._ticks_per_sample
            if phase_tick == 0 and not self._advance_dmp(t, q, self._sample_wrench(), T_flange, T_tcp,
                                                         sensor_rotation):
                self._begin_stop(t, STATUS_COMPLETED, f"held the target for {self.target_hold_rows} samples"
                                 if self.holding_target else f"DMP horizon of {self.runner.n_steps} samples reached")
                return self._stop_command(t)
            self._run_tick += 1
            s = phase_tick / self._ticks_per_sample
            c = self._hermite
            x = c[0] + s * (c[1] + s * (c[2] + s * c[3]))
            if self.skill_type == "hole_search":
                reference_rotation = self._reference @ rotation_matrix_from_rotvec(x)
                exerted = self._press
            else:
                reference_rotation = self._reference @ rotation_matrix_from_rotvec(x[3:])
                if self._corner_turn is not None:
                    # The tilt turned about the vertical, the yaw kept (see corner_align_deg).
                    if self._run_tick * cfg.command_period <= cfg.corner_align_ramp_s:
                        self._turn_toward_corner(self._run_tick)
                    turn = self._corner_turn
                    reference_rotation = turn @ reference_rotation @ self._reference.T @ turn.T @ self._reference
                exerted = self._force_frame @ x[:3]
                if not self._deep and self._surface_height is not None and \
                        T_tcp[2, 3] < self._surface_height - cfg.deep_insertion_depth:
                    # In the hole: the walls guide the peg. Soft tilt, no more sideways push
                    # (it would only wedge the peg), x and y held gently where the peg went in.
                    self._deep = True
                    self._rotational_stiffness = cfg.deep_rotational_stiffness
                    self._hold_position = adm.position.copy()
                    self._stiffness = np.array([cfg.deep_stiffness_xy, cfg.deep_stiffness_xy, 0.0])
                if self._rim_yaw_held and (self._deep or (
                        self._run_tick > 0.6 / cfg.command_period
                        and math.hypot(adm.velocity[0], adm.velocity[1]) < cfg.rim_stall_speed)):
                    # The slide has stopped: the corner is against the hole's far wall. From
                    # here the walls, not the vision estimate, set the yaw (see rim_yaw_stiffness).
                    self._rim_yaw_held = False
                    if not self._deep:
                        self._rotational_stiffness = cfg.insertion_rotational_stiffness
                lateral = float(math.hypot(exerted[0], exerted[1]))
                max_speed = cfg.insertion_max_speed
                max_angular_speed = cfg.insertion_max_angular_speed
                if self._deep:
                    exerted = np.array([0.0, 0.0, min(exerted[2], -cfg.deep_push_force)])
                    if cfg.deep_upright_first_deg > 0.0 and \
                            -T_tcp[2, 2] < math.cos(math.radians(cfg.deep_upright_first_deg)):
                        # Dropped in still tilted: upright before pushing on (see deep_upright_first_deg).
                        exerted[2] = -cfg.deep_upright_press
                    max_speed = cfg.deep_max_speed
                    # Upright about the yaw the walls have given the peg: a DMP rotation a
                    # degree off vertical tilts the peg enough to jam it in a 0.1 mm gap
                    # (measured: 1.6 degrees jams at 6 mm depth).
                    if self._deep_upright is None:
                        R = adm.rotation
                        turn = math.atan2(R[1, 0], R[0, 0]) - math.atan2(self._reference[1, 0], self._reference[0, 0])
                        self._deep_upright = _rot_z(turn) @ self._reference
                    reference_rotation = self._deep_upright
                elif cfg.friction_compensation > 0.0 and lateral > 1e-3:
                    exerted = exerted.copy()
                    exerted[:2] *= 1.0 + cfg.friction_compensation * max(contact_force[2], 0.0) / lateral
                on_rim = not self._deep and self._surface_height is not None
                if on_rim and cfg.rim_min_press > 0.0 and exerted[2] > -cfg.rim_min_press:
                    exerted = np.array([exerted[0], exerted[1], -cfg.rim_min_press])  # see rim_min_press
                if on_rim and cfg.rim_rock_deg > 0.0:
                    rock = self._rim_rock(t, T_tcp)
                    if rock is not None:
                        reference_rotation, rocking = rock, True
                        # Half the push: rim friction would otherwise hold the yaw.
                        exerted = np.array([exerted[0], exerted[1], 0.5 * exerted[2]])

        rotational_stiffness = cfg.rim_rock_stiffness if rocking else self._rotational_stiffness
        held_flat = self.state == _APPROACH and cfg.contact_settle > 0.0 and self._probe_start is None
        if held_flat or not self.compiled_command:
            adm.update(cfg.command_period, self._hold_position, reference_rotation, contact_force, contact_moment,
                       exerted, None, stiffness=self._stiffness, rotational_stiffness=rotational_stiffness,
                       damping=self._damping, max_speed=max_speed, max_angular_speed=max_angular_speed)
            pose = adm.pose_matrix()
            if held_flat:
                # After the admittance, so the loop sees only the servo (the admittance's own
                # rotational dynamics, 0.1 s, made it oscillate).
                pose[:3, :3] = self._orientation_hold.update(adm.rotation, T_tcp[:3, :3])
            try:
                q_target = inverse_kinematics(pose, self._ik_reference, self.tcp, guard=cfg.ik_guard)
            except IKError as error:
                return self._ik_stop(t, error)
        else:
            # The admittance step, its pose and the IK: one compiled call, the same arithmetic
            # as CartesianAdmittance.update, pose_matrix and inverse_kinematics.
            g = adm.gains
            position, velocity, rotation, omega = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty(3)
            pose, q_target, info = np.empty((4, 4)), np.empty(6), np.empty(3)
            status = _kernels.admittance_to_joints(
                cfg.command_period, g.mass, g.inertia, adm.position, adm.velocity, adm.rotation,
                adm.angular_velocity, _vec3(self._hold_position), _kernels.ZERO3, _mat3(reference_rotation),
                contact_force, _kernels.ZERO3 if exerted is None else _vec3(exerted), _vec3(self._stiffness),
                _vec3(self._damping), _vec3(contact_moment), _kernels.ZERO3, _vec3(rotational_stiffness),
                g.rotational_damping,
                float(g.max_speed if max_speed is None else max_speed),
                float(g.max_angular_speed if max_angular_speed is None else max_angular_speed),
                position, velocity, rotation, omega, self._tcp_inverse, self._ik_reference, _kernels.ARM_KINEMATICS,
                self._ik_guard_array, pose, q_target, np.empty(6), info)
            adm.position, adm.velocity, adm.rotation, adm.angular_velocity = position, velocity, rotation, omega
            if status != _kernels.IK_OK:
                return self._ik_stop(t, ik_failure(status, pose, q_target, info, cfg.ik_guard))
        self._ik_reference = q_target
        smoother = self.smoother
        saved = smoother.snapshot()
        position, velocity = smoother.update(q_target)
        ok, reason = self.safety.check_command(t, position, self._previous_command, q, adm.position)
        if not ok:
            # Brake from the state before this (rejected) setpoint.
            smoother.restore(saved)
            self._begin_stop(t, STATUS_SAFETY, reason)
            return self._stop_command(t)
        self._previous_command = position
        return position, velocity


#: The filter state handed to command_kernels.executor_sense when there is no filter (neither
#: read nor written; writable only because the kernel's argument type is).
_NOT_FILTERED = np.zeros(6)


def run_skill_in_process(
    cell,
    executor: SkillExecutor,
    max_time: float,
    *,
    stop_condition: Callable[[object, SkillExecutor], bool] | None = None,
    on_tick: Callable[[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None] | None = None,
    velocity_feed_forward: bool = False,
) -> ExecutionResult:
    """Run a skill against the simulated cell in this process, faster than real time.

    Each tick reads the joints and the FT reading at the cell's time, calls
    :meth:`SkillExecutor.tick`, sends the setpoint and advances the physics by one command
    period. Deterministic for a seeded cell.

    The setpoint goes to the servo as a position only, as on the node graph: the UR's
    forward_position_controller takes positions, and the sim bridge (its stand-in) gives the
    servo no velocity. With ruckig's velocity fed forward (``velocity_feed_forward=True``) the
    arm follows the admittance differently in contact: measured, the contact probe's reaction
    in process was then a quarter-turn out of phase with the same probe on the graph, and
    HMMs trained on in-process self-reproductions named a neighbouring direction there (4 of 7
    'auto' goals wrong); without it the traces agree and the skills succeed as often (17/20
    both ways, `skills run` seed 5).

    Parameters
    ----------
    cell : peghole_sim_bridge.cell.Cell
        Anything with ``time``, ``dt``, ``joint_positions()``, ``wrench()``,
        ``command_joint_positions(q, qd)`` and ``step(n)``.
    executor : SkillExecutor
        A fresh executor (state "init").
    max_time : float
        Seconds of simulated time after which a stop is requested (status "timeout").
    stop_condition : callable(cell, executor) -> bool, optional
        Checked every tick while the DMP runs; True requests the early stop (status
        "stop_requested"), e.g. the peg reached the hole's bottom.
    on_tick : callable(t, q, wrench, q_command, qd_command), optional
        Observer called every tick (tests, benchmarks).
    velocity_feed_forward : bool
        Also give the servo the setpoint's velocity (not what the real robot's position
        interface or the bridge does; see above).

    Returns
    -------
    result : ExecutionResult
        A physics failure (a RuntimeError from ``cell.step``, e.g. PhysicsError) ends the run
        with status "physics_error".
    """
    if executor.state != _INIT:
        raise ValueError(f"the executor must be fresh (state 'init'), got state {executor.state!r}")
    max_time = float(max_time)
    if not math.isfinite(max_time) or max_time <= 0.0:
        raise ValueError(f"max_time must be a positive number of seconds, got {max_time!r}")
    steps = int(round(executor.command_period / cell.dt))
    if steps < 1 or abs(steps * cell.dt - executor.command_period) > 1e-9:
        raise ValueError(f"the command period {executor.command_period} s is not a multiple of the "
                         f"physics step {cell.dt} s")
    t_start = cell.time
    # The stop after a timeout is bounded by the stopping time; allow that much beyond max_time.
    hard_limit = max_time + 2.0
    while not executor.done:
        t = cell.time
        elapsed = t - t_start
        if elapsed > max_time:
            executor.request_stop(f"max_time {max_time:.2f} s reached", STATUS_TIMEOUT)
            if elapsed > hard_limit:
                executor.abort(STATUS_TIMEOUT, f"did not come to rest within {hard_limit:.1f} s")
                break
        elif stop_condition is not None and executor.running and stop_condition(cell, executor):
            executor.request_stop("stop condition met")
        q = cell.joint_positions()
        wrench = cell.wrench()
        q_command, qd_command = executor.tick(t, q, wrench)
        cell.command_joint_positions(q_command, qd_command if velocity_feed_forward else None)
        if on_tick is not None:
            on_tick(t, q, wrench, q_command, qd_command)
        try:
            cell.step(steps)
        except RuntimeError as error:
            executor.abort(STATUS_PHYSICS, str(error))
            break
    return executor.result()
