r"""In-process episodes on the MuJoCo cell for iPoWER/gPoWER: the :data:`RolloutFn` of the
self-learning library (:mod:`peghole_learner.self_learning`), and a process pool to run them.

One episode (``CellRollout(context)(request)``), all randomness from ``request.seed``:

1. **Start.** ``random_start`` toward the context's direction (default the learned skill's):
   the peg 5-10 mm from the true hole (azimuth +-8 deg), above where vision puts it, with the
   vision error, cell seeded from the request. ``stage_attempts`` derived starts are tried in
   turn when the fixed stage before the learned skill fails (below), so the learned skill is
   always judged from a contact it can act on (as a person or fixture would reset a real cell).
2. **Insertion rollout** (the learned skill is a ``peg_insertion``): the library's fixed hole
   search of the partner (default the same direction tag) runs first, as in
   :func:`peghole_learner.skills.run_skill_pair`; then the insertion with the request's
   weights + exploration, length T and target X^g. The stop signal is the executor's stop
   condition "peg at full depth" (hole depth - 0.5 mm): with ``request.stop_at_target`` it
   fires as soon as the peg is at depth (iPoWER's T~ < T); without it (gPoWER, fixed-T PoWER) it
   fires only once the DMP's horizon T is over (the executor keeps pushing past T when the peg
   is in the hole, ``insertion_overrun_steps``). ``reached_target`` = the peg at full depth
   with no safety stop.
3. **Hole-search rollout** (the learned skill is a ``hole_search``): the search with the
   request's parameters, stopped (with ``stop_at_target``) when the DMP set-point is within
   ``request.stop_tolerance`` of X^g on every axis; with ``request.hold_until`` (iPoWER's
   measured hold) it holds that set-point until so many samples have run instead
   (:meth:`~peghole_dmp.execution.SkillExecutor.hold_at_target`): the held rows are rewarded on
   the target's sample, reported as ``held_samples`` and not counted in ``steps``. The measured tilt cannot be the test: in
   contact the peg's corner lags the commanded tilt by ~0.015 rad, far above the paper's 0.001.
   Then the partner insertion from the library verifies that the hole was found (the paper's
   step (ii), "verification at the hole"): ``reached_target`` = the insertion took the peg
   ``verify_depth_mm`` (5 mm) into the hole, on its axis; it stops there. With
   ``verification="corner"`` the search's own end verifies it instead (the peg's lowest corner
   inside the hole, ``info["corner_depth_mm"]``), and no insertion runs. With
   ``verification="staged"`` both, in turn: a search that left the peg's lowest corner on the
   plate did not find the hole and fails without an insertion (``insertion_status`` "skipped");
   any other is verified by the insertion as with "insertion".
   A rollout that fails verification keeps its rewards multiplied by ``verification_penalty``
   (the paper sets them to zero; a tiny positive factor keeps PoWER's importance weights
   defined and gPoWER's argmax meaningful when every rollout of an iteration fails). The
   paper's step (i), rollouts at a blocked (hole-free) location, is not staged: this cell has
   one hole per plate, and the verification run is made from the same start anyway.

Rewards per 50 Hz log row from the log's ``rl_state`` (Table 1) with the eq. 8 / eq. 9 rewards
(:mod:`peghole_learner.rewards`, weights from config/learning.yaml), references chosen here:

- hole search (eq. 8): F^g, M^g = the mean FT reading over the last 0.1 s of the skill's
  self-reproduction runs (``LIB/training/<skill>/reactions.npz``: the reaction of a found hole,
  the press force included), 0 if the library has none; R^s = 0 (the rotation is measured from
  the orientation at the start of the search, so R(0) = 0).
- insertion (eq. 9): F^g = M^g = 0 (the paper; F_z is not weighted), P^g = the hole bottom:
  the TCP height where the search met the plate minus the hole depth.

Rows map to DMP samples through ``log.dmp_index``; the reward of sample k is the mean over the
rows that executed it (the insertion's overrun rows all belong to the last sample, so the
outcome never has more than T samples: Algorithm 2 line 7, T~ = T_k when the target is reached
at or after T_k). ``activations`` are the DMP rollout's; ``states`` (gPoWER's new target is one
of them) the hole search's set-point X(t_k) and the insertion's measured DMP state (the force
the peg exerts and its rotation; see :func:`skill_outcome`). ``info`` carries the diagnostics the reports use:
``steps`` (50 Hz execution rows of the learned skill, overrun included, the paper's "execution
time steps"), ``dmp_samples``, ``success`` (the whole pair inserted; a hole search verified by its corner: the
hole found), ``status``, ``reason``,
``return_rows`` (mean reward per execution row after the start), ``return_samples`` (the
same per DMP sample: the learner's return with ``q_normalisation: mean``) and, for a hole search,
``max_setpoint_lag`` (rad: the largest |commanded - measured| tilt of its samples).

A context is a small frozen dataclass (paths and names, no arrays), so the callable pickles in
a few hundred bytes; each worker process builds one :class:`~peghole_sim_bridge.cell.Cell` and
loads each library once, lazily, and reuses them. :class:`RolloutPool` maps requests over N
worker processes; results do not depend on N (every episode is a pure function of the context
and the request).
"""
from __future__ import annotations

import math
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from peghole_learner.self_learning import RolloutOutcome, RolloutRequest, load_learning_config

__all__ = [
    "RolloutContext",
    "VERIFICATIONS",
    "CellRollout",
    "run_rollout",
    "RolloutPool",
    "reference_reaction",
    "reward_for",
    "skill_outcome",
    "empty_outcome",
    "partner_skill",
    "DIRECTION_TAGS",
]

#: Skill id suffix of each direction (``hole_search_d030`` ...).
DIRECTION_TAGS = {30.0: "d030", 120.0: "d120", 210.0: "d210", 300.0: "d300"}

#: Wrench rows of the self-reproductions averaged for the hole-search references (0.1 s at 50 Hz).
REFERENCE_WINDOW = 5


#: How a hole-search rollout is verified (:attr:`RolloutContext.verification`).
VERIFICATIONS = ("insertion", "corner", "staged")


@dataclass(frozen=True)
class RolloutContext:
    """What an episode needs besides the request (picklable: paths and names only).

    Attributes
    ----------
    library : str
        Skill-library directory (read only).
    skill_id : str
        The skill being learned: its type decides the episode, its DMP gives the basis functions
        (the request's weights replace the DMP's weights).
    shape : str
        Peg and hole shape of the cell.
    direction_deg : float or None
        Start direction (hole frame); default the skill's ``direction_deg``.
    partner_id : str or None
        The fixed skill of the other type (the hole search before an insertion, the verifying
        insertion after a search); default the one with the same direction tag.
    learning_yaml : str or None
        Reward weights (config/learning.yaml by default).
    max_time : float
        Simulated seconds per skill before a timeout stop, at least: a skill always gets its
        horizon, the insertion's overrun and the approach (:func:`skill_time_limit`), so a long
        insertion is never cut short by this bound.
    offset_mm : (float, float)
        Start offset range from the hole (the paper's 5-10 mm vision error).
    verification_penalty : float
        Factor on the rewards of a hole search that fails verification.
    stage_attempts : int
        Starts tried (derived from the seed) until the fixed hole search before an insertion
        rollout succeeds.
    reward_overrides : tuple of (str, value)
        Replace reward settings of the learned skill's type (e.g. (("gamma", 30.0),)).
    verify_depth_mm : float
        A hole search is verified once the partner insertion has the peg tip this deep in the
        hole, on its axis (at most the hole depth - 0.5 mm; 0 = to full depth). 5 mm is 4x what
        a tilted peg's corner dips over the rim, so the hole was found; running on to the
        bottom would cost ~3x the simulated time of the search and says nothing more about it.
    verification : {"insertion", "corner", "staged"}
        How a hole search is verified. "insertion": the partner insertion, to ``verify_depth_mm``
        (above). "corner": the search itself, at its end: the peg's lowest corner at least
        ``verify_corner_depth_mm`` below the plate's surface, i.e. inside the hole (the plate
        holds its surface to the penetration limit, ``CellConfig.max_penetration_m``, everywhere
        else): the paper's "which of the rollouts actually found the hole", without the 5-19 s
        of simulated insertion after it (a search rollout 2.05 -> 0.48 s of wall time, measured
        on the rectangle library's four searches). It credits the search only, not an
        insertion that finds the hole by itself after a search that did not.
        "staged": the paper's two questions in turn, did the search find the hole, and does the
        insertion go in from where it left the peg. A search whose lowest corner ended no deeper
        than the plate lets any point sink (``CellConfig.max_penetration_m``) left the whole peg
        on the plate: it fails at once, and the insertion that would follow it (the dearest
        part of a failed rollout: its whole horizon, 15-20 s simulated) is not run. Any other
        search is verified by the insertion, as with "insertion". The two differ only where an
        insertion finds the hole by itself after a search that left the peg on the plate (1 of
        62 such learning rollouts on the triangle and star, measured).
    verify_corner_depth_mm : float
        The corner's depth for ``verification="corner"`` (0.3 mm: 3x the cell's 0.1 mm
        penetration limit, which it must exceed; half the shallowest corner of a found hole
        measured on the five shapes, 0.58 mm).
    sweep_search : bool
        Hole search: give the executor the peg's outline, so that a search whose tilt found no
        hole slides the tilted peg sideways until a corner drops in
        (``ExecutionConfig.search_sweep_distance``); for an insertion, the fixed search that
        stages it. Off for learning a search: the paper's search learns a tilt with the
        position held, and its rollouts at the blocked location would all slide. On for the
        task's executions (``reproduce fig10_11``'s trials) and for an insertion learned for
        them (its starts are then those the trials' insertions start from).
    """

    library: str
    skill_id: str
    shape: str = "rect"
    direction_deg: float | None = None
    partner_id: str | None = None
    learning_yaml: str | None = None
    max_time: float = 12.0
    offset_mm: tuple = (5.0, 10.0)
    verification_penalty: float = 1e-3
    stage_attempts: int = 3
    reward_overrides: tuple = ()
    verify_depth_mm: float = 5.0
    verification: str = "insertion"
    verify_corner_depth_mm: float = 0.3
    sweep_search: bool = False

    def __post_init__(self):
        object.__setattr__(self, "library", str(self.library))
        if not 0.0 < float(self.verification_penalty) <= 1.0:
            raise ValueError(f"verification_penalty must be in (0, 1], got {self.verification_penalty!r}")
        if int(self.stage_attempts) < 1:
            raise ValueError(f"stage_attempts must be >= 1, got {self.stage_attempts!r}")
        if not (math.isfinite(float(self.verify_depth_mm)) and float(self.verify_depth_mm) >= 0.0):
            raise ValueError(f"verify_depth_mm must be a finite depth >= 0, got {self.verify_depth_mm!r}")
        if self.verification not in VERIFICATIONS:
            raise ValueError(f"verification must be one of {VERIFICATIONS}, got {self.verification!r}")
        if not (math.isfinite(float(self.verify_corner_depth_mm)) and float(self.verify_corner_depth_mm) > 0.0):
            raise ValueError(f"verify_corner_depth_mm must be a finite depth > 0, got {self.verify_corner_depth_mm!r}")


# ============================================================================ per-process state
_CELL = None
_LIBRARIES: dict = {}
_REWARDS: dict = {}


def _cell():
    """The one Cell of this process (created on first use, then reused)."""
    global _CELL
    if _CELL is None:
        from peghole_sim_bridge.cell import Cell

        _CELL = Cell()
    return _CELL


def _library(path: str):
    """The library at ``path``, loaded once per process and again whenever its index changed
    (every save replaces library.json atomically: a new inode and mtime). Without the reload a
    worker that ran rollouts before a new skill was committed looked the new skill up in the
    stale copy (found when a demo generalised twice in one process)."""
    root = Path(path).resolve()
    index = (root / "library.json").stat()
    key = (str(root), index.st_ino, index.st_mtime_ns, index.st_size)
    if key not in _LIBRARIES:
        from peghole_learner.library import SkillLibrary

        for stale in [k for k in _LIBRARIES if k[0] == key[0]]:
            del _LIBRARIES[stale]
        _LIBRARIES[key] = SkillLibrary.load(root)
    return _LIBRARIES[key]


def reference_reaction(library_root, skill_id: str) -> np.ndarray | None:
    """Mean FT reading (6,) over the last 0.1 s of a skill's self-reproduction runs, or None."""
    path = Path(library_root) / "training" / skill_id / "reactions.npz"
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as npz:
        ends = [npz[k][-REFERENCE_WINDOW:].mean(axis=0) for k in npz.files if len(npz[k])]
    return np.mean(ends, axis=0) if ends else None


def reward_for(context: RolloutContext, skill_type: str):
    """The eq. 8 / eq. 9 reward of the context (cached per process)."""
    key = (context.library, context.skill_id, context.learning_yaml, context.reward_overrides, skill_type)
    if key not in _REWARDS:
        from peghole_learner.rewards import HoleSearchReward, InsertionReward

        doc = load_learning_config(context.learning_yaml)
        section = dict(doc["rewards"][skill_type])
        section.update(dict(context.reward_overrides))
        if skill_type == "hole_search":
            ref = reference_reaction(context.library, context.skill_id)
            ref = np.zeros(6) if ref is None else ref
            _REWARDS[key] = HoleSearchReward.from_config(section, force_target=ref[:3], moment_target=ref[3:],
                                                         rotation_start=0.0)
        else:
            _REWARDS[key] = InsertionReward.from_config(section)  # F^g = M^g = 0; P^g per episode
    return _REWARDS[key]


# ============================================================================ one episode
def partner_skill(library, skill):
    """The fixed skill of the other type for ``skill``: same direction tag, else the nearest
    direction."""
    other = "peg_insertion" if skill.skill_type == "hole_search" else "hole_search"
    tag = skill.skill_id.split("_")[-1]
    candidate = f"{other}_{tag}"
    if candidate in library.skills:
        return library[candidate]
    if skill.direction_deg is not None:  # nearest direction of the other type
        pool = [s for s in library.of_type(other) if s.direction_deg is not None]
        if pool:
            return min(pool, key=lambda s: abs((s.direction_deg - skill.direction_deg + 180.0) % 360.0 - 180.0))
    raise ValueError(f"no {other} skill to pair with {skill.skill_id} in {library.root}")


def _partner_policy(partner, given) -> tuple:
    """(DMP, target, length) the fixed partner runs: the library skill's, or ``given``
    (:attr:`RolloutRequest.partner`, (weights, target, length)) on the partner's DMP, validated
    against it so that a pair from another skill fails here by name, not in the executor."""
    if given is None:
        return partner.dmp, partner.target, int(partner.length)
    if len(given) != 3:
        raise ValueError(f"RolloutRequest.partner must be (weights, target, length), got {len(given)} items")
    weights, target, length = np.asarray(given[0], dtype=float), np.asarray(given[1], dtype=float), int(given[2])
    if weights.shape != partner.dmp.weights_.shape:
        raise ValueError(f"partner weights of shape {weights.shape} do not fit {partner.skill_id}'s DMP "
                         f"{partner.dmp.weights_.shape}")
    if target.shape != np.shape(partner.target):
        raise ValueError(f"partner target of shape {target.shape} does not fit {partner.skill_id}'s "
                         f"{np.shape(partner.target)}")
    if not (np.all(np.isfinite(weights)) and np.all(np.isfinite(target))):
        raise ValueError(f"partner parameters for {partner.skill_id} are not finite")
    if length < 2:
        raise ValueError(f"partner length must be at least 2 samples, got {length}")
    return partner.dmp.with_weights(weights), target, length


def _per_sample(values: np.ndarray, index: np.ndarray, n_samples: int) -> np.ndarray:
    """Mean of per-row values over the rows of each DMP sample 0 .. n_samples-1 (a sample
    without rows, which the executor never produces, takes the previous sample's value)."""
    index = np.clip(np.asarray(index, dtype=int), 0, n_samples - 1)
    sums = np.bincount(index, weights=values, minlength=n_samples)[:n_samples]
    counts = np.bincount(index, minlength=n_samples)[:n_samples]
    out = np.divide(sums, counts, out=np.zeros(n_samples), where=counts > 0)
    for k in range(1, n_samples):
        if counts[k] == 0:
            out[k] = out[k - 1]
    if counts[0] == 0 and n_samples > 1:
        out[0] = out[np.flatnonzero(counts)[0]] if counts.any() else 0.0
    return out


def empty_outcome(dmp, request: RolloutRequest, floor: float, info: dict) -> RolloutOutcome:
    """Two samples at the start with the floor reward: the skill never ran (no contact...)."""
    info.setdefault("return_rows", floor)
    info.setdefault("return_samples", floor)
    phase = np.array([1.0, 1.0])
    start = np.asarray(request.target, dtype=float) * 0.0
    return RolloutOutcome(rewards=np.full(2, floor), activations=dmp.basis_activations(phase),
                          states=np.stack([start, start]), reached_target=False, reactions=None, info=info)


def skill_outcome(result, rewards_rows: np.ndarray, request: RolloutRequest, reached: bool,
                  factor: float, info: dict, measured_states: bool = False) -> RolloutOutcome:
    """The outcome of one executed skill: ``result`` has ``rollout`` (``n_steps``, ``activations``
    (n, n_weights), ``positions`` (n, n_dims)) and ``log`` (``dmp_index`` (rows,), ``wrench``
    (rows, 6), ``dmp_measured`` (rows, n_dims)), as an
    :class:`~peghole_dmp.execution.ExecutionResult` or the graph runner's trace; ``rewards_rows``
    (rows,) the eq. 8/9 reward per 50 Hz row; ``factor`` multiplies them.

    ``states`` (gPoWER's new target X(T~)) are the DMP's set-points, or with ``measured_states``
    the measured DMP state at each sample's last row: the insertion's, whose set-point the
    executor overrides on the rim (the press floor) and in the hole (there the DMP's force
    set-point is not executed at all, so at the best sample, the peg at the bottom, it can be
    anything: gPoWER runs of Figures 10/11 took a new target of +36 N, a pull, from it). The
    paper sets the new target to "the robot configuration" at T~. The hole search keeps its
    set-point, which the arm executes in position control (the measured tilt only trails it)."""
    rollout = result.rollout
    n = min(rollout.n_steps, request.length)
    rewards = _per_sample(rewards_rows, result.log.dmp_index, n) * factor
    # Mean reward per 50 Hz execution row after the start (overrun rows count one each): the
    # reports' expected return; the learner's own return is the same mean over DMP samples.
    info["return_rows"] = float(np.mean(rewards_rows[1:]) * factor) if len(rewards_rows) > 1 else float(
        rewards_rows[0] * factor)
    info["return_samples"] = float(np.mean(rewards[1:]))
    # Reactions per DMP sample (the HMM's input), the last row of each sample.
    index = np.clip(result.log.dmp_index, 0, n - 1)
    last_row = np.zeros(n, dtype=int)
    last_row[index] = np.arange(len(index))
    reactions = np.asarray(result.log.wrench)[last_row]
    states = np.asarray(result.log.dmp_measured)[last_row] if measured_states else np.asarray(rollout.positions[:n])
    return RolloutOutcome(rewards=rewards, activations=np.asarray(rollout.activations[:n]),
                          states=states, reached_target=bool(reached), reactions=reactions, info=info)


def run_rollout(context: RolloutContext, request: RolloutRequest, cell=None) -> RolloutOutcome:
    """One episode of ``context`` for ``request`` (see the module docstring)."""
    from peghole_dmp.execution import SkillExecutor, run_skill_in_process
    from peghole_learner.skills import execution_config

    cell = cell if cell is not None else _cell()
    library = _library(context.library)
    skill = library[context.skill_id]
    partner = library[context.partner_id] if context.partner_id else partner_skill(library, skill)
    direction = context.direction_deg if context.direction_deg is not None else skill.direction_deg
    if direction is None:
        raise ValueError(f"skill {skill.skill_id} has no direction; give RolloutContext.direction_deg")
    dmp = skill.dmp.with_weights(np.asarray(request.weights, dtype=float))
    reward = reward_for(context, skill.skill_type)
    floor = math.exp(-reward.max_exponent)
    config = execution_config()
    tcp = cell.tcp_transform
    length = int(request.length)
    target = np.asarray(request.target, dtype=float)
    tol = float(request.stop_tolerance)
    info = {"seed": int(request.seed), "skill": skill.skill_id, "partner": partner.skill_id,
            "shape": context.shape, "direction_deg": float(direction)}
    partner_dmp, partner_target, partner_length = _partner_policy(partner, request.partner)
    if request.partner is not None:
        info["partner"] += " (given parameters)"

    def depth_goal_reached(c, executor, early: bool) -> bool:
        if c.insertion_depth_m() < c.spec.depth - 0.0005:
            return False
        return early or executor.runner.done

    def new_start(attempt: int) -> None:
        seed = int(request.seed) if attempt == 0 else int(
            np.random.SeedSequence([int(request.seed), attempt]).generate_state(1, np.uint32)[0])
        start = episode_start(cell, context, direction, seed)
        info.update({"start_seed": seed, "azimuth_deg": round(start["azimuth_deg"], 3),
                     "offset_mm": round(start["offset_mm"], 3), "attempt": attempt})

    if skill.skill_type == "peg_insertion":
        for attempt in range(int(context.stage_attempts)):
            new_start(attempt)
            hs = SkillExecutor("hole_search", partner_dmp, tcp, n_steps=partner_length, goal=partner_target,
                               config=config, peg_outline=cell.spec.peg_outline if context.sweep_search else None)
            r1 = run_skill_in_process(cell, hs, skill_time_limit(partner_length, config, context.max_time))
            if r1.success:
                break
        if not r1.success:
            info.update(status="stage_failed", reason=f"fixed hole search: {r1.status} {r1.reason}",
                        success=False, steps=0, dmp_samples=0)
            return empty_outcome(dmp, request, floor, info)
        vertical, upright_position = hs.upright_pose
        surface = float(upright_position[2])
        pi = SkillExecutor("peg_insertion", dmp, tcp, n_steps=length, goal=target, config=config,
                           exploration=request.exploration, initial_command=cell.last_command,
                           rotation_reference=vertical, surface_height=surface,
                           peg_outline=cell.spec.peg_outline if context.sweep_search else None)
        early = bool(request.stop_at_target)
        r2 = run_skill_in_process(cell, pi, skill_time_limit(length, config, context.max_time),
                                  stop_condition=lambda c, e: depth_goal_reached(c, e, early))
        reached = bool(r2.success and cell.peg_in_hole())
        if context.sweep_search:
            info.update(search_sweep_samples=int(hs.sweep_samples), search_sweep_found=hs.sweep_found,
                        corner_offset_deg=pi.corner_offset_deg, corner_turned=pi.corner_turned)
        info.update(status=r2.status, reason=r2.reason, success=reached, steps=int(r2.n_steps),
                    search_steps=int(r1.n_steps), depth_mm=round(cell.insertion_depth_m() * 1e3, 3),
                    dmp_samples=int(r2.rollout.n_steps) if r2.rollout is not None else 0)
        if r2.rollout is None or r2.rollout.n_steps < 2 or r2.log.n_samples < 1:
            return empty_outcome(dmp, request, floor, info)
        rl = r2.log.rl_state
        reward = replace(reward, z_target=surface - cell.spec.depth)
        rows = reward(rl[:, :3], rl[:, 3:6], rl[:, 6])
        return skill_outcome(r2, rows, request, reached, 1.0, info, measured_states=True)

    # hole search + verification by the partner insertion (or by its own corner)
    corner_threshold = float(context.verify_corner_depth_mm) * 1e-3
    if context.verification == "corner" and corner_threshold <= cell.config.max_penetration_m:
        raise ValueError(f"verify_corner_depth_mm {context.verify_corner_depth_mm} is within the plate's allowed "
                         f"penetration ({cell.config.max_penetration_m * 1e3:g} mm): a corner on the plate would pass")
    new_start(0)
    early = bool(request.stop_at_target)

    hold_until = int(request.hold_until) if early else 0

    def setpoint_at_target(_c, executor) -> bool:
        if not early or executor.holding_target or float(np.max(np.abs(executor.runner.position - target))) > tol:
            return False
        # The stop signal. With a measured hold (LearnerConfig.target_hold) the search holds
        # the target to T_0 samples instead, its reaction logged on the target's sample.
        remaining = hold_until - (executor.runner.step_index + 1)
        if remaining > 0:
            executor.hold_at_target(remaining)
            return False
        return True

    hs = SkillExecutor("hole_search", dmp, tcp, n_steps=length, goal=target, config=config,
                       exploration=request.exploration,
                       peg_outline=cell.spec.peg_outline if context.sweep_search else None)
    r1 = run_skill_in_process(cell, hs, skill_time_limit(max(length, hold_until), config, context.max_time),
                              stop_condition=setpoint_at_target)
    corner_m = cell.lowest_corner_depth_m()  # where the search left the peg (judged below with "corner")
    info.update(status=r1.status, reason=r1.reason, steps=int(r1.n_steps) - hs.target_hold_rows,
                dmp_samples=int(r1.rollout.n_steps) if r1.rollout is not None else 0,
                held_samples=hs.target_hold_rows, corner_depth_mm=round(corner_m * 1e3, 3))
    if context.sweep_search:
        info.update(sweep_samples=int(hs.sweep_samples), sweep_found=hs.sweep_found)
    if r1.log is not None and r1.log.n_samples:
        # How far the measured tilt trailed the commanded one (rad): a fast tilt in contact lags.
        info["max_setpoint_lag"] = round(float(np.max(np.abs(r1.log.dmp_setpoint - r1.log.dmp_measured))), 5)
    if not r1.success or r1.rollout is None or r1.rollout.n_steps < 2:
        info.update(success=False, verified=False)
        if r1.rollout is None or r1.rollout.n_steps < 2:
            return empty_outcome(dmp, request, floor, info)
        rl = r1.log.rl_state
        rows = reward(rl[:, :3], rl[:, 3:6], rl[:, 6:9])
        return skill_outcome(r1, rows, request, False, context.verification_penalty, info)
    rl = r1.log.rl_state
    rows = reward(rl[:, :3], rl[:, 3:6], rl[:, 6:9])
    if context.verification == "corner":
        verified = corner_m >= corner_threshold
        info.update(success=verified, verified=verified)
        return skill_outcome(r1, rows, request, verified, 1.0 if verified else context.verification_penalty, info)
    if context.verification == "staged" and corner_m <= cell.config.max_penetration_m:
        # The whole peg on the plate: the search did not find the hole (see RolloutContext).
        info.update(success=False, verified=False, insertion_steps=0, insertion_status="skipped",
                    depth_mm=round(cell.insertion_depth_m() * 1e3, 3))
        return skill_outcome(r1, rows, request, False, context.verification_penalty, info)
    vertical, upright_position = hs.upright_pose
    pi = SkillExecutor("peg_insertion", partner_dmp, tcp, n_steps=partner_length, goal=partner_target,
                       config=config, initial_command=cell.last_command, rotation_reference=vertical,
                       surface_height=float(upright_position[2]),
                       peg_outline=cell.spec.peg_outline if context.sweep_search else None)
    full = cell.spec.depth - 0.0005
    verify_depth = min(full, float(context.verify_depth_mm) * 1e-3) if context.verify_depth_mm > 0 else full
    r2 = run_skill_in_process(cell, pi, skill_time_limit(partner_length, config, context.max_time),
                              stop_condition=lambda c, _e: c.insertion_depth_m() >= verify_depth)
    verified = bool(r2.success and cell.insertion_depth_m() >= verify_depth)
    info.update(success=verified, verified=verified, insertion_steps=int(r2.n_steps),
                insertion_status=r2.status, depth_mm=round(cell.insertion_depth_m() * 1e3, 3))
    if context.sweep_search:
        info.update(corner_offset_deg=pi.corner_offset_deg, corner_turned=pi.corner_turned)
    return skill_outcome(r1, rows, request, verified, 1.0 if verified else context.verification_penalty, info)


def episode_start(cell, context: RolloutContext, direction_deg: float, seed: int) -> dict:
    """Reset ``cell`` to the start an episode of ``context`` with this (start) seed begins from."""
    from peghole_learner.skills import random_start

    return random_start(cell, context.shape, direction_deg, np.random.default_rng(seed),
                        offset_mm=tuple(context.offset_mm), seed=seed)


def tilt_reach_mm(context: RolloutContext, direction_deg: float, seeds, cell=None) -> list[float]:
    """For the starts of ``seeds`` (as :func:`run_rollout` stages them), how far the peg's bottom
    reaches over the hole (:meth:`~peghole_sim_bridge.cell.Cell.hull_vertex_over_hole_m`, mm):
    where it is <= 0 no tilt puts a corner into the hole, so a hole search (position held)
    cannot find it; only an insertion that slides the peg after it can. No physics is stepped."""
    cell = cell if cell is not None else _cell()
    out = []
    for seed in seeds:
        episode_start(cell, context, direction_deg, int(seed))
        out.append(round(cell.hull_vertex_over_hole_m() * 1e3, 3))
    return out


def skill_time_limit(n_steps: int, config, floor_s: float, dt: float = 0.02) -> float:
    """Simulated seconds a skill of ``n_steps`` DMP samples may run before a timeout stop,
    whichever type it is: the insertion's bound of
    :meth:`~peghole_dmp.execution.ExecutionConfig.time_limit` (horizon, overrun, upright hold,
    2 s for the stop) plus the hole search's approach and contact phase, and never less than
    ``floor_s``.

    An insertion of the initial library is 650-690 samples (13-14 s at 50 Hz); a fixed 12 s
    bound cut every rollout that ran its horizon (the fixed-length PoWER of Figure 8, gPoWER)
    as a "timeout", so none of them could count as a success."""
    horizon = config.time_limit("peg_insertion", n_steps, dt)
    return max(float(floor_s), horizon + float(config.approach_timeout) + config.contact_phase_s)


@dataclass(frozen=True)
class CellRollout:
    """The picklable :data:`~peghole_learner.self_learning.RolloutFn` of a context:
    ``CellRollout(context)(request) -> RolloutOutcome`` (one Cell per process, reused)."""

    context: RolloutContext

    def __call__(self, request: RolloutRequest) -> RolloutOutcome:
        return run_rollout(self.context, request)


# ============================================================================ process pool
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def _call(args):
    """In a worker: ``fn(item)`` and the seconds it took (the pool's busy time)."""
    fn, item = args
    started = time.perf_counter()
    result = fn(item)
    return result, time.perf_counter() - started


def _worker_init():
    os.environ.setdefault("MUJOCO_GL", "egl")
    # Ctrl-C is the parent's to handle (it stops the pool): a worker killed by it mid-task would
    # leave the parent waiting for a result that never comes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class PoolStopped(RuntimeError):
    """A map was waiting on (or asked of) a pool that :meth:`RolloutPool.stop` has stopped."""


class RolloutPool:
    """A map over worker processes: ``pool.map(fn, items) -> list`` in the order of ``items``.

    With ``workers <= 1`` it maps in this process (no pool). Workers start once (``spawn`` by
    default: no state of the parent is inherited) with one BLAS thread each, and keep their
    Cell and libraries between calls. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, workers: int = 1, start_method: str = "spawn"):
        self.workers = max(1, int(workers))
        self._pool = None
        #: Items mapped so far and the seconds the workers spent on them (``utilisation``).
        self.items_done = 0
        self.busy_s = 0.0
        self._started = time.perf_counter()
        self._stopped = threading.Event()
        self._count_lock = threading.Lock()
        if self.workers > 1:
            saved = {k: os.environ.get(k) for k in _THREAD_VARS}
            os.environ.update({k: "1" for k in _THREAD_VARS})
            try:
                ctx = multiprocessing.get_context(start_method)
                self._pool = ctx.Pool(self.workers, initializer=_worker_init)
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v

    def map(self, fn: Callable, items: Sequence) -> list:
        items = list(items)
        pool = self._pool
        if self._stopped.is_set() or (pool is None and self.workers > 1):
            raise PoolStopped("the rollout pool has been stopped or closed")
        if pool is None:
            timed = []
            for item in items:
                if self._stopped.is_set():  # stopped from another thread: end between items
                    raise PoolStopped("the rollout pool was stopped during this map")
                timed.append(_call((fn, item)))
        else:
            # chunksize 1: episodes differ in cost (failures stop early), so hand them out one by one.
            try:
                pending = pool.map_async(_call, [(fn, item) for item in items], chunksize=1)
            except ValueError as error:  # "Pool not running": stopped from another thread just now
                raise PoolStopped(f"the rollout pool has been stopped ({error})") from None
            while True:
                try:
                    timed = pending.get(timeout=0.5)
                    break
                except multiprocessing.TimeoutError:
                    # A stopped pool never answers: the threads waiting on it (reproduce's runs)
                    # must not wait forever.
                    if self._stopped.is_set():
                        raise PoolStopped("the rollout pool was stopped while this map waited") from None
        with self._count_lock:
            self.items_done += len(timed)
            self.busy_s += sum(seconds for _, seconds in timed)
        return [result for result, _ in timed]

    def utilisation(self) -> float:
        """The workers' busy fraction since the pool started (0-1)."""
        wall_s = time.perf_counter() - self._started
        return self.busy_s / (self.workers * wall_s) if wall_s > 0 else 0.0

    __call__ = map

    def close(self) -> None:
        """Let the workers finish what they have and end them (later maps raise :class:`PoolStopped`)."""
        with self._count_lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.close()
            pool.join()

    def terminate(self) -> None:
        """End the workers now; every waiting (in another thread) and later :meth:`map` raises
        :class:`PoolStopped`, since a terminated pool never answers (what Ctrl-C does to a run
        that maps from several threads). Also :meth:`stop`."""
        self._stopped.set()
        with self._count_lock:  # from several threads at once, after a failure
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.terminate()
            pool.join()

    stop = terminate

    def __enter__(self) -> "RolloutPool":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.terminate()
