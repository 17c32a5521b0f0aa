r"""One execute-skill goal as a per-tick state machine: approach, classification, search, insertion.

:class:`SkillSequence` chains :class:`~peghole_dmp.execution.SkillExecutor`\ s the way
``peghole_learner.skills.run_skill_pair`` does in process (the insertion starts from the last
command of the hole search, its rotation reference is the orientation at the hole-search
start), and adds what the live node needs: the classifier's choice at first contact, external
stops (cancel), stage time limits and the insertion-depth stop. Like the executor it is pure
(numpy, no rclpy, no clock of its own): the skill-execution node feeds it one observation per
command tick from its real-time thread; tests feed it from the simulated cell in process.

Goals (:func:`plan_goal`):

``<skill_id>``
    That skill alone (a hole search approaches first, as the executor does with
    ``start_on_contact``).
``"pair:<tag>"``
    ``hole_search_<tag>`` then ``peg_insertion_<tag>``.
``"auto"``
    Approach to first contact (a hole-search executor with a constant DMP: lower under force
    control, then press with the vertical peg, held flat for ``contact_settle`` and wobbled once,
    ``contact_probe_deg``, when the execution settings give them: the reaction that tells the
    hole's direction), wait ``dwell_s`` of contact (counted from the first contact), take the hole-search
    skill the classifier names in the newest classification whose stamp is at least
    ``dwell_s`` after the contact (only hole-search ids that have an insertion partner count:
    the best of them by log-likelihood), stop the approach (at rest within a few ticks: the
    arm barely moves while pressing), then run that skill (without a second probe) and the insertion of its tag. No
    such classification within ``classification_timeout_s`` after the dwell, or a classifier
    whose newest classification is older than ``classification_timeout_s`` while the arm is
    still approaching: the arm stops (reason "no_classification"; in the second case before it
    touches the part).

A :class:`LearningOverride` (a self-learning rollout, ``peghole_learner``'s graph runner) replaces
the weights (plus exploration), target X^g and length T of one stage of a single-skill or pair
goal, and adds the learner's stop signals: a hole search stopped once its DMP set-point is
within ``stop_tolerance`` of X^g on every axis (iPoWER's T~ < T); an insertion stopped at full
depth only once its horizon is over unless ``stop_at_target``; and ``stop_depth`` (verification of
a hole search: the insertion succeeds once the TCP is that far below the surface height where the
search met the plate). The executed stage's trace (:attr:`SequenceResult.stages`) is what the
learner rewards.

Every stop goes through the executor's ruckig stop: a cancel (:meth:`SkillSequence.request_stop`)
is forwarded on the next tick; safety violations (force and moment limits, stale wrench or joint
state, IK, workspace, following error) start the stop on the tick that sees them.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from peghole_dmp.dmp import DMP
from peghole_dmp.execution import (
    STATUS_COMPLETED,
    STATUS_NO_CONTACT,
    STATUS_STOP_REQUESTED,
    STATUS_TIMEOUT,
    ExecutionConfig,
    ExecutionResult,
    SkillExecutor,
    peg_outline_array,
)
from peghole_dmp.kinematics import flange_transform
from peghole_dmp.skill_library import SkillLibraryView

__all__ = [
    "GOAL_AUTO",
    "PAIR_PREFIX",
    "GoalError",
    "GoalPlan",
    "LearningOverride",
    "Classification",
    "SequenceSettings",
    "StopEvent",
    "SequenceResult",
    "SkillSequence",
    "plan_goal",
    "reason_code",
    "NORMAL_END_CODES",
]

GOAL_AUTO = "auto"
PAIR_PREFIX = "pair:"

#: Phases reported in the action feedback.
PHASE_APPROACH, PHASE_SEARCH, PHASE_SLIDE, PHASE_INSERT, PHASE_STOPPING, PHASE_DONE = (
    "approach", "search", "slide", "insert", "stopping", "done")

#: Stage kinds.
STAGE_AUTO_APPROACH, STAGE_HOLE_SEARCH, STAGE_INSERTION = "auto_approach", "hole_search", "peg_insertion"


class GoalError(ValueError):
    """A goal that cannot be executed with this library (unknown id, missing partner, ...)."""


@dataclass(frozen=True)
class LearningOverride:
    """One stage of a goal run with a learner's policy instead of the library's.

    Attributes
    ----------
    skill_id : str
        The stage's skill (the single skill of the goal or one of the pair's).
    weights : ndarray, shape (n_dims, n_weights) or None
        Omega replacing the DMP's weights; None keeps them.
    exploration : ndarray, shape (n_dims, n_weights) or (length, n_dims, n_weights), or None
        eps added to the weights (per rollout or per step, as ``DMP.rollout`` takes it).
    target : ndarray, shape (n_dims,) or None
        X^g; None keeps the skill's.
    length : int or None
        T (50 Hz samples, >= 2); None keeps the skill's.
    stop_at_target : bool
        Hole search: stop once max|X(t) - X^g| <= ``stop_tolerance``. Insertion: stop at full
        depth (``SequenceSettings.insertion_goal_z``) at once, not only after the horizon T.
    stop_tolerance : float
        State units of the DMP (rad for hole search); > 0.
    stop_depth : float
        > 0: the insertion stage ends the goal with success once the TCP is ``stop_depth`` (m)
        below the height where the hole search met the plate (the hole was found); 0: off.
    """

    skill_id: str
    weights: np.ndarray | None = None
    exploration: np.ndarray | None = None
    target: np.ndarray | None = None
    length: int | None = None
    stop_at_target: bool = False
    stop_tolerance: float = 1e-3
    stop_depth: float = 0.0

    def validated(self, skill) -> "LearningOverride":
        """Check the arrays against ``skill`` (a SkillEntry); raises :class:`GoalError` naming
        the bad field and shape."""
        shape = np.shape(skill.dmp.weights_)
        n_dims = shape[0]
        out = {}
        for name, expected in (("weights", [shape]), ("target", [(n_dims,)])):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=float)
                if value.shape not in expected or not np.all(np.isfinite(value)):
                    raise GoalError(f"learning override of {self.skill_id}: {name} must be finite with shape "
                                    f"{expected[0]}, got {value.shape}")
            out[name] = value
        length = None if self.length in (None, 0) else int(self.length)
        if length is not None and length < 2:
            raise GoalError(f"learning override of {self.skill_id}: length must be >= 2 samples, got {length}")
        eps = self.exploration
        if eps is not None:
            eps = np.asarray(eps, dtype=float)
            per_step = ((length or skill.length),) + tuple(shape)
            if eps.shape not in (tuple(shape), per_step) or not np.all(np.isfinite(eps)):
                raise GoalError(f"learning override of {self.skill_id}: exploration must be finite with shape "
                                f"{tuple(shape)} or {per_step}, got {eps.shape}")
        tol, depth = float(self.stop_tolerance), float(self.stop_depth)
        if not (math.isfinite(tol) and tol > 0.0):
            raise GoalError(f"learning override of {self.skill_id}: stop_tolerance must be > 0, got {tol!r}")
        if not (math.isfinite(depth) and 0.0 <= depth <= 0.1):
            raise GoalError(f"learning override of {self.skill_id}: stop_depth must be in [0, 0.1] m, got {depth!r}")
        return replace(self, weights=out["weights"], target=out["target"], exploration=eps, length=length,
                       stop_tolerance=tol, stop_depth=depth)


@dataclass(frozen=True)
class GoalPlan:
    """What one goal runs.

    Attributes
    ----------
    mode : {"skill", "pair", "auto"}
    skill_ids : tuple of str
        "skill": the one skill; "pair": (hole search, insertion); "auto": the hole-search ids
        the classifier may choose from (those with an insertion partner).
    length : int or None
        Override of T (50 Hz samples) for a single skill; None keeps the skill's.
    learning : LearningOverride or None
        A learner's policy for one stage (validated against the library).
    """

    mode: str
    skill_ids: tuple
    length: int | None = None
    learning: LearningOverride | None = None


def plan_goal(skill_id: str, library: SkillLibraryView, length: int = 0,
              learning: LearningOverride | None = None) -> GoalPlan:
    """Check a goal against the library and say what it runs; raises :class:`GoalError`."""
    plan = _plan(skill_id, library, length)
    if learning is None:
        return plan
    if plan.mode == "auto" or learning.skill_id not in plan.skill_ids:
        raise GoalError(f"learning override of {learning.skill_id!r}: not a skill of goal {skill_id!r} "
                        f"(runs {', '.join(plan.skill_ids) if plan.mode != 'auto' else 'the classifier choice'})")
    return replace(plan, learning=learning.validated(library[learning.skill_id]))


def _plan(skill_id: str, library: SkillLibraryView, length: int) -> GoalPlan:
    skill_id = (skill_id or "").strip()
    length = int(length)
    if length < 0 or length == 1:
        raise GoalError(f"length must be 0 (the skill's own) or >= 2 samples, got {length}")
    if skill_id == GOAL_AUTO:
        ids = tuple(s for s in library.ids_of_type("hole_search") if library.partner(s) is not None)
        if not ids:
            raise GoalError(f"'auto' needs hole_search skills with a peg_insertion partner; library "
                            f"{library.root} has {', '.join(sorted(library.skills)) or 'no skills'}")
        return GoalPlan("auto", ids)
    if skill_id.startswith(PAIR_PREFIX):
        tag = skill_id[len(PAIR_PREFIX):]
        search, insertion = f"hole_search_{tag}", f"peg_insertion_{tag}"
        missing = [s for s, kind in ((search, "hole_search"), (insertion, "peg_insertion"))
                   if s not in library or library[s].skill_type != kind]
        if not tag or missing:
            raise GoalError(f"unknown skill pair {skill_id!r}: no {', '.join(missing) or 'tag'} in {library.root}")
        return GoalPlan("pair", (search, insertion))
    if skill_id not in library:
        known = ", ".join(sorted(library.skills)) or "none"
        raise GoalError(f"unknown skill id {skill_id!r} (known: {known}; or 'auto', 'pair:<tag>')")
    return GoalPlan("skill", (skill_id,), length or None)


@dataclass(frozen=True)
class Classification:
    """One classifier decision (peghole_interfaces/Classification), on the sensor clock."""

    stamp: float
    best_skill_id: str
    skill_ids: tuple = ()
    log_likelihoods: tuple = ()


@dataclass(frozen=True)
class SequenceSettings:
    """Settings of :class:`SkillSequence`.

    Attributes
    ----------
    config : ExecutionConfig
        The executors' settings (safety limits, gains, approach, ruckig limits).
    tcp : ndarray, shape (4, 4)
        TCP (peg tip) in the flange frame.
    dwell_s : float
        "auto": contact time before a classification counts (the classifier's window must
        see the contact).
    classification_timeout_s : float
        "auto": give up this long after the dwell without a usable classification.
    max_stage_time_s : float
        A hole search or insertion running longer is stopped (reason "timeout"); never less
        than the skill's own bound (:meth:`ExecutionConfig.time_limit`), the in-process one.
    insertion_goal_z : float or None
        TCP height (base frame, m) at which the peg counts as fully inserted: the insertion
        stops there (the early stop) and the goal succeeds. None: the insertion runs its DMP
        to the end and success means it completed.
    peg_outline : ndarray, shape (N, 2), or None
        The peg's bottom outline (m, TCP frame). Given, the hole search of a goal that learns
        nothing gets it, so that a search whose tilt found no hole slides the peg sideways
        (``ExecutionConfig.search_sweep_distance``), and its insertion turns its push and tilt
        toward the vertex in the hole (``ExecutionConfig.corner_align_deg``); a learning goal's
        skills never get it, as the in-process learning rollouts do not.
    """

    config: ExecutionConfig = field(default_factory=ExecutionConfig)
    tcp: np.ndarray = field(default_factory=lambda: np.eye(4))
    dwell_s: float = 0.3
    classification_timeout_s: float = 3.0
    max_stage_time_s: float = 25.0
    insertion_goal_z: float | None = None
    peg_outline: np.ndarray | None = None

    def __post_init__(self):
        if self.peg_outline is not None:
            object.__setattr__(self, "peg_outline", peg_outline_array(self.peg_outline, "SequenceSettings.peg_outline"))
        tcp = np.asarray(self.tcp, dtype=float)
        if tcp.shape != (4, 4) or not np.all(np.isfinite(tcp)):
            raise ValueError(f"tcp must be a finite (4, 4) transform, got shape {tcp.shape}")
        object.__setattr__(self, "tcp", tcp)
        for name in ("dwell_s", "classification_timeout_s", "max_stage_time_s"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0.0 or (value == 0.0 and name != "dwell_s"):
                raise ValueError(f"SequenceSettings.{name} must be a finite number > 0, got {value!r}")
            object.__setattr__(self, name, value)
        if self.insertion_goal_z is not None:
            z = float(self.insertion_goal_z)
            object.__setattr__(self, "insertion_goal_z", z if math.isfinite(z) else None)


@dataclass(frozen=True)
class StopEvent:
    """The start of the stop that ended (or interrupted) a stage.

    Attributes
    ----------
    code : str
        Reason code (see :func:`reason_code`): "canceled", "force_limit", "stale_wrench", ...
    detail : str
    stage : str
    t : float
        Tick time at which the first stopping setpoint was computed.
    sensor_stamp : float or None
        Sensor-clock stamp of the wrench sample seen on that tick (for a force-limit stop:
        the sample that exceeded the limit).
    wrench : ndarray, shape (6,)
        That wrench.
    tick : int
        Index (ticks of the sequence) of that tick.
    """

    code: str
    detail: str
    stage: str
    t: float
    sensor_stamp: float | None
    wrench: np.ndarray
    tick: int


@dataclass(frozen=True)
class SequenceResult:
    """Outcome of one goal.

    Attributes
    ----------
    success : bool
    steps : int
        50 Hz DMP samples of the hole search and insertion executed (the paper's time steps;
        the "auto" approach is not counted).
    reason : str
        "done" on success, else a code: "canceled", "force_limit", "moment_limit",
        "stale_wrench", "stale_joint_states", "no_contact", "no_classification", "timeout",
        "not_inserted", "ik_failure", "workspace_limit", "following_error", "safety", ...
    detail : str
        Human-readable detail.
    chosen_skill : str or None
        "auto": the hole-search skill taken from the classifier.
    stages : list of (str, ExecutionResult)
    stop : StopEvent or None
        The stop that ended the goal (None when it ended without a stop, e.g. never started).
    final_tcp_z : float or None
        Measured TCP height at the end (base frame, m).
    ticks : int
    published : int
        Ticks that returned a setpoint.
    surface_height : float or None
        TCP height (base frame, m) of the upright peg on the plate, where the hole search met
        it (before the contact probe, else at the search's first DMP sample; with "auto", the
        approach's).
    upright_rotation : ndarray, shape (3, 3), or None
        Measured TCP rotation there: the insertion's vertical reference.
    """

    success: bool
    steps: int
    reason: str
    detail: str
    chosen_skill: str | None
    stages: list
    stop: StopEvent | None
    final_tcp_z: float | None
    ticks: int
    published: int
    surface_height: float | None = None
    upright_rotation: np.ndarray | None = None


_REASON_CODES = (
    ("stale wrench", "stale_wrench"),
    ("stale joint state", "stale_joint_states"),
    ("force limit", "force_limit"),
    ("moment limit", "moment_limit"),
    ("non-finite", "invalid_input"),
    ("time ran backwards", "invalid_input"),
    ("ik:", "ik_failure"),
    ("workspace", "workspace_limit"),
    ("following error", "following_error"),
    ("joint step", "joint_step_limit"),
    ("limits minus margin", "joint_limit"),
)


#: Stop codes of a goal that ended as planned or as asked (a cancel), not by a safety stop: the
#: skill's horizon, the classifier's choice, the search's target, the insertion's depth.
NORMAL_END_CODES = frozenset({"completed", "classified", "at_target", "inserted", "canceled"})


def reason_code(detail: str) -> str:
    """Short code of a safety reason text of :class:`~peghole_dmp.safety.SafetyMonitor`."""
    text = (detail or "").lower()
    for needle, code in _REASON_CODES:
        if needle in text:
            return code
    return "safety"


def constant_dmp(n_dims: int, n_steps: int, dt: float = 0.02) -> DMP:
    """A fitted DMP that stays at zero for ``n_steps`` samples (the "auto" approach and dwell)."""
    return DMP(n_dims, n_weights=2, dt=dt).fit(np.zeros((int(n_steps), n_dims)))


class SkillSequence:
    """Runs one goal tick by tick (see the module docstring).

    Parameters
    ----------
    plan : GoalPlan
    library : SkillLibraryView
    settings : SequenceSettings
    latest_classification : callable() -> Classification or None, optional
        The newest classifier decision ("auto" only); called every tick while waiting for it.
    """

    def __init__(self, plan: GoalPlan, library: SkillLibraryView, settings: SequenceSettings,
                 latest_classification: Callable[[], Classification | None] | None = None):
        if plan.mode == "auto" and latest_classification is None:
            raise ValueError("an 'auto' goal needs latest_classification")
        self.plan = plan
        self.library = library
        self.settings = settings
        self._latest_classification = latest_classification
        if plan.mode == "auto":
            self._queue = [STAGE_AUTO_APPROACH]
        else:
            self._queue = [library[s].skill_type for s in plan.skill_ids]
        self._stage_skills: dict[str, str] = {}
        if plan.mode == "pair":
            self._stage_skills = {STAGE_HOLE_SEARCH: plan.skill_ids[0], STAGE_INSERTION: plan.skill_ids[1]}
        elif plan.mode == "skill":
            self._stage_skills = {library[plan.skill_ids[0]].skill_type: plan.skill_ids[0]}
        self.stage: str | None = None
        self.executor: SkillExecutor | None = None
        self.chosen_skill: str | None = None
        self.stages: list[tuple[str, ExecutionResult]] = []
        self.stop_event: StopEvent | None = None
        self.ticks = 0
        self.published = 0
        self.done = False
        self._external: tuple[str, str] | None = None  # (code, detail) of request_stop
        self._own_stop: tuple[str, str] | None = None  # a stop this class requested
        self._end: tuple[bool, str, str] | None = None
        self._last_command: np.ndarray | None = None
        self._rotation_reference: np.ndarray | None = None
        self._surface_height: float | None = None
        self._stage_start = 0.0
        self._contact: tuple[float, float] | None = None  # (t, sensor stamp) of the first contact
        self._goal_reached = False
        self._was_running = False
        self._was_stopping = False
        self._final_tcp_z: float | None = None
        self._steps_before = 0
        self._blind_before = 0

    # ------------------------------------------------------------------ state
    @property
    def phase(self) -> str:
        """Feedback phase: "approach", "search", "slide" (the search's sideways slide, see
        ``SequenceSettings.peg_outline``), "insert", "stopping" (or "done")."""
        if self.done:
            return PHASE_DONE
        ex = self.executor
        if ex is None:
            return PHASE_APPROACH if self.stage is None else PHASE_STOPPING
        if ex.stopping:
            return PHASE_STOPPING
        if self.stage == STAGE_AUTO_APPROACH:
            return PHASE_APPROACH
        if self.stage == STAGE_HOLE_SEARCH:
            if not ex.running:
                return PHASE_APPROACH
            return PHASE_SLIDE if ex.sweep_samples > 0 else PHASE_SEARCH
        return PHASE_INSERT

    @property
    def steps(self) -> int:
        """50 Hz DMP samples of the skills so far."""
        current = 0
        if self.executor is not None and self.stage != STAGE_AUTO_APPROACH:
            current = self.executor.n_steps_done
        return self._steps_before + current

    @property
    def blind_ticks(self) -> int:
        """Ticks so far on which the skills stood still for lack of fresh inputs
        (``ExecutionConfig.max_input_age``)."""
        return self._blind_before + (self.executor.blind_ticks if self.executor is not None else 0)

    def request_stop(self, code: str = "canceled", detail: str = "stop requested") -> None:
        """Stop the goal (a cancel): the next tick starts the ruckig stop. Safe from any thread
        (one reference assignment); the first request wins."""
        if self._external is None:
            self._external = (code, detail)

    # ------------------------------------------------------------------ the tick
    def tick(self, t: float, q, wrench, q_stamp: float | None = None, wrench_stamp: float | None = None,
             sensor_stamp: float | None = None):
        """One command tick.

        Parameters
        ----------
        t : float
            Tick time (s, monotonic; the same clock as ``q_stamp`` and ``wrench_stamp``).
        q, wrench : ndarray, shape (6,)
            Latest joint positions and FT reading (sensor frame).
        q_stamp, wrench_stamp : float, optional
            When they were received/measured (the executors' stale-input watchdog).
        sensor_stamp : float, optional
            The wrench's own stamp (the sensor clock the classifier's stamps use); default t.

        Returns
        -------
        (position, velocity) or None
            The setpoint to send, or None: the goal is over (send nothing more).
        """
        if self.done:
            return None
        q = np.asarray(q, dtype=float)
        sensor_stamp = t if sensor_stamp is None else float(sensor_stamp)
        if self.executor is None:
            if self.ticks == 0:
                why = self._unusable_first_input(t, q, wrench, q_stamp, wrench_stamp)
                if why is not None:
                    # Nothing moved yet and nothing is safe to hold: send nothing at all.
                    self._finish(False, *why)
                    return None
            if self._external is not None:
                self._finish(False, *self._external)
                return None
            self._start_stage(t)
        self.ticks += 1
        ex = self.executor
        if self._external is not None and not ex.stopping:
            ex.request_stop(self._external[1], STATUS_STOP_REQUESTED)
        elif not ex.stopping:
            self._supervise(t, q, sensor_stamp)
        command = ex.tick(t, q, wrench, q_stamp, wrench_stamp)
        if self.stage == STAGE_AUTO_APPROACH and self._contact is None and ex.contact_time is not None:
            # The contact, not the DMP start: with a contact settle the DMP starts later.
            self._contact = (t, sensor_stamp)
        if ex.running and not self._was_running:
            self._on_dmp_start(t, q, sensor_stamp)
        if ex.stopping and not self._was_stopping:
            self._on_stop_start(t, sensor_stamp, wrench, was_running=self._was_running)
        self._was_running = ex.running
        self._was_stopping = ex.stopping
        position, velocity = command
        self._last_command = np.array(position, dtype=float)
        self.published += 1
        if ex.done:
            self._on_stage_done(q)
        return position, velocity

    # ------------------------------------------------------------------ internals
    def _unusable_first_input(self, t, q, wrench, q_stamp, wrench_stamp):
        limits = self.settings.config.safety
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            return "invalid_input", "no finite joint state"
        w = np.asarray(wrench, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            return "invalid_input", "no finite wrench"
        if q_stamp is not None and t - q_stamp > limits.joint_state_timeout:
            return "stale_joint_states", f"joint state {1e3 * (t - q_stamp):.0f} ms old at the start"
        if wrench_stamp is not None and t - wrench_stamp > limits.wrench_timeout:
            return "stale_wrench", f"wrench {1e3 * (t - wrench_stamp):.0f} ms old at the start"
        return None

    def _start_stage(self, t: float) -> None:
        stage = self._queue.pop(0)
        s = self.settings
        cfg = s.config
        kwargs = dict(initial_command=self._last_command)
        if stage == STAGE_AUTO_APPROACH:
            n = int(math.ceil((s.dwell_s + s.classification_timeout_s + 1.0) / 0.02)) + 1
            # Hold the vertical peg pressing on the plate while the classifier looks at the contact.
            self.executor = SkillExecutor("hole_search", constant_dmp(3, n), s.tcp, n_steps=n,
                                          config=replace(cfg, start_on_contact=True), **kwargs)
        else:
            skill = self.library[self._stage_skills[stage]]
            n_steps = self.plan.length if self.plan.mode == "skill" else None
            n_steps = n_steps or skill.length
            dmp, goal = skill.dmp, skill.target
            learn = self._learning(stage)
            if learn is not None:
                dmp = dmp if learn.weights is None else dmp.with_weights(learn.weights)
                goal = skill.target if learn.target is None else learn.target
                n_steps = learn.length or n_steps
                kwargs["exploration"] = learn.exploration
            if stage == STAGE_INSERTION and self._rotation_reference is not None:
                kwargs["rotation_reference"] = self._rotation_reference
                kwargs["surface_height"] = self._surface_height
            if s.peg_outline is not None and self.plan.learning is None:
                # The search may slide, the insertion turn to the corner (SequenceSettings.peg_outline).
                kwargs["peg_outline"] = s.peg_outline
            if stage == STAGE_HOLE_SEARCH and self.plan.mode == "auto":
                # The approach has just settled on and probed this contact: the search goes on
                # from there, as a pair goal's search does after its probe, about the upright
                # pose the approach measured before its probe. (Started from its own first
                # command instead, the peg bent 0.6-0.75 degrees by the contact moment of the
                # dwell counted as upright, and the insertion then held the peg that far off
                # vertical: in process, the node's settings, seed 21, 24 starts: auto 19/24,
                # pair 22/24 from the same starts.)
                cfg = replace(cfg, contact_probe_deg=0.0, contact_settle=0.0)
                if self._rotation_reference is not None:
                    kwargs["rotation_reference"] = self._rotation_reference
            self.executor = SkillExecutor(stage, dmp, s.tcp, n_steps=n_steps, goal=goal, config=cfg, **kwargs)
        self.stage = stage
        self._stage_start = t
        self._own_stop = None
        self._was_running = False
        self._was_stopping = False

    def _supervise(self, t: float, q: np.ndarray, sensor_stamp: float) -> None:
        """Sequence-level stop conditions, checked before the executor's tick."""
        s = self.settings
        ex = self.executor
        limit = s.max_stage_time_s
        if self.stage == STAGE_AUTO_APPROACH:
            limit = max(limit, s.config.approach_timeout + s.dwell_s + s.classification_timeout_s + 1.0)
        else:
            # Never shorter than the skill may take in process (its overrun and upright hold).
            limit = max(limit, ex.config.time_limit(self.stage, ex.planned_steps, ex.dmp.dt))
        if t - self._stage_start > limit:
            self._own_stop = ("timeout", f"{self.stage} ran longer than {limit:.1f} s")
            ex.request_stop(self._own_stop[1], STATUS_TIMEOUT)
            return
        if self.stage == STAGE_AUTO_APPROACH and self._contact is None:
            # A classifier that was publishing and went silent (crashed, hung): stop before
            # touching the part rather than press on it waiting for a decision that will not come.
            c = self._latest_classification()
            if c is not None and t - self._stage_start > s.classification_timeout_s:
                age = sensor_stamp - c.stamp
                if not age <= s.classification_timeout_s:
                    self._own_stop = ("no_classification",
                                      f"the classifier is silent (newest classification {age:.1f} s old) "
                                      f"while approaching: stopped before contact")
                    ex.request_stop(self._own_stop[1], STATUS_STOP_REQUESTED)
        elif self.stage == STAGE_AUTO_APPROACH:
            t_contact, stamp_contact = self._contact
            # The dwell is contact time of the skill's clock: a stream pause held the probe.
            chosen = self._pick_classification(stamp_contact + s.dwell_s + ex.paused_s)
            if chosen is not None:
                self.chosen_skill = chosen
                partner = self.library.partner(chosen)
                self._stage_skills = {STAGE_HOLE_SEARCH: chosen, STAGE_INSERTION: partner}
                self._queue = [STAGE_HOLE_SEARCH, STAGE_INSERTION]
                self._own_stop = ("classified", f"classifier chose {chosen}")
                ex.request_stop(self._own_stop[1], STATUS_STOP_REQUESTED)
            elif t > t_contact + s.dwell_s + s.classification_timeout_s:
                self._own_stop = ("no_classification",
                                  f"no usable classification within {s.classification_timeout_s:.1f} s "
                                  f"after {s.dwell_s:.2f} s of contact")
                ex.request_stop(self._own_stop[1], STATUS_STOP_REQUESTED)
        elif self.stage == STAGE_HOLE_SEARCH and ex.running and ex.runner is not None:
            learn = self._learning(STAGE_HOLE_SEARCH)
            if learn is not None and learn.stop_at_target:
                goal = learn.target if learn.target is not None else self.library[self._stage_skills[self.stage]].target
                error = float(np.max(np.abs(ex.runner.position - goal)))
                if error <= learn.stop_tolerance:
                    self._own_stop = ("at_target", f"hole search set-point within {error:.2g} of the target")
                    ex.request_stop(self._own_stop[1], STATUS_STOP_REQUESTED)
        elif self.stage == STAGE_INSERTION and ex.running:
            goal_z = self._insertion_goal_z()
            if goal_z is None:
                return
            learn = self._learning(STAGE_INSERTION)
            if learn is not None and not learn.stop_at_target and not (ex.runner is not None and ex.runner.done):
                return  # fixed-T rollout (gPoWER, PoWER): the depth counts once the horizon is over
            z = float((flange_transform(q) @ s.tcp)[2, 3])
            if z <= goal_z:
                self._goal_reached = True
                self._own_stop = ("inserted", f"TCP at z = {1e3 * z:.1f} mm (goal {1e3 * goal_z:.1f} mm)")
                ex.request_stop(self._own_stop[1], STATUS_STOP_REQUESTED)

    def _learning(self, stage: str) -> LearningOverride | None:
        """The plan's learning override if it is for this stage's skill."""
        learn = self.plan.learning
        if learn is not None and self._stage_skills.get(stage) == learn.skill_id:
            return learn
        return None

    def _insertion_goal_z(self) -> float | None:
        """TCP height that ends the insertion with success: the settings' full depth, or the
        learner's verification depth below the surface when that is reached first."""
        goal = self.settings.insertion_goal_z
        learn = self.plan.learning
        if learn is not None and learn.stop_depth > 0.0 and self._surface_height is not None:
            verify = self._surface_height - learn.stop_depth
            goal = verify if goal is None else max(goal, verify)
        return goal

    def _pick_classification(self, min_stamp: float) -> str | None:
        c = self._latest_classification()
        if c is None or not (c.stamp >= min_stamp):
            return None
        allowed = self.plan.skill_ids
        if c.skill_ids and len(c.skill_ids) == len(c.log_likelihoods):
            best, best_ll = None, -math.inf
            for skill_id, ll in zip(c.skill_ids, c.log_likelihoods):
                if skill_id in allowed and math.isfinite(ll) and ll > best_ll:
                    best, best_ll = skill_id, ll
            if best is not None:
                return best
        return c.best_skill_id if c.best_skill_id in allowed else None

    def _on_dmp_start(self, t: float, q: np.ndarray, sensor_stamp: float) -> None:
        first_search = self.stage == STAGE_HOLE_SEARCH and self._rotation_reference is None
        if self.stage == STAGE_AUTO_APPROACH or first_search:
            # As run_skill_pair: the insertion's rotation reference is the measured orientation of
            # the upright peg on the plate (before the contact probe, else at the first sample of
            # the hole search; with "auto", the approach's, which probed) ...
            rotation, position = self.executor.upright_pose
            self._rotation_reference = rotation.copy()
            # ... and the plate's height where the search met it (the insertion's in-hole regime).
            self._surface_height = float(position[2])

    def _on_stop_start(self, t: float, sensor_stamp: float, wrench, was_running: bool) -> None:
        ex = self.executor
        if ex.safety.tripped:
            code, detail = reason_code(ex.safety.reason), ex.safety.reason
        elif self._external is not None:
            code, detail = self._external
        elif self._own_stop is not None:
            code, detail = self._own_stop
        elif was_running:  # the executor's own end while the DMP ran: its horizon
            code, detail = "completed", f"{self.stage}: DMP horizon reached"
        else:  # ... while approaching the plate
            code, detail = "no_contact", f"{self.stage}: no contact within the approach timeout"
        self.stop_event = StopEvent(code, detail, self.stage, float(t), sensor_stamp,
                                    np.array(wrench, dtype=float), self.ticks)

    def _on_stage_done(self, q: np.ndarray) -> None:
        ex = self.executor
        result = ex.result()
        self.stages.append((self.stage, result))
        self._blind_before += ex.blind_ticks
        if self.stage != STAGE_AUTO_APPROACH:
            self._steps_before += result.n_steps
        elif self._rotation_reference is None and ex.upright_pose is not None:
            # The dwell ended before the approach's constant DMP started (in its probe's last
            # ticks, or a stream pause held the probe): its upright pose, measured before the
            # probe, is the reference all the same (see _on_dmp_start).
            rotation, position = ex.upright_pose
            self._rotation_reference = rotation.copy()
            self._surface_height = float(position[2])
        self._final_tcp_z = float((flange_transform(q) @ self.settings.tcp)[2, 3])
        self.executor = None
        if ex.safety.tripped:
            self._finish(False, reason_code(ex.safety.reason), ex.safety.reason)
        elif self._external is not None:
            self._finish(False, *self._external)
        elif self._own_stop is not None and self._own_stop[0] in ("timeout", "no_classification"):
            self._finish(False, *self._own_stop)
        elif result.status == STATUS_NO_CONTACT:
            self._finish(False, "no_contact", result.reason)
        elif result.status not in (STATUS_COMPLETED, STATUS_STOP_REQUESTED):
            self._finish(False, result.status, result.reason)
        elif self.stage == STAGE_AUTO_APPROACH and self.chosen_skill is None:
            self._finish(False, "no_classification", "the approach ended before a classification")
        elif self._queue:
            return  # the next stage starts on the next tick, from this stage's last command
        elif self.stage == STAGE_INSERTION and self._insertion_goal_z() is not None:
            if self._goal_reached:
                self._finish(True, "done", self._own_stop[1])
            else:
                self._finish(False, "not_inserted",
                             f"insertion ended with the TCP at z = {1e3 * self._final_tcp_z:.1f} mm, goal "
                             f"{1e3 * self._insertion_goal_z():.1f} mm")
        else:
            self._finish(True, "done", result.reason)

    def _finish(self, success: bool, code: str, detail: str) -> None:
        self._end = (success, code, detail)
        self.executor = None
        self.done = True

    def result(self) -> SequenceResult:
        """The outcome (final once :attr:`done`)."""
        success, code, detail = self._end if self._end is not None else (False, self.phase, "")
        return SequenceResult(success, self.steps, code, detail, self.chosen_skill, list(self.stages),
                              self.stop_event, self._final_tcp_z, self.ticks, self.published,
                              self._surface_height,
                              None if self._rotation_reference is None else self._rotation_reference.copy())
