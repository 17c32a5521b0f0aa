"""From demonstrations to the initial motor skills, and running them (paper Sections 2.1, 3.2).

``learn_initial_skills``: cluster the demonstrations by their reaction in the tilted contact
(k-means into four directions), fit one "hole search" DMP (rotation) and one "peg insertion"
DMP (force + rotation) per cluster to the time-aligned average of its demonstrations, then
*self-reproduce*: the robot executes each cluster's skills on its own, and the HMMs are trained
on what the robot itself felt (Section 3.2), with the demonstrations' reactions by default (see
``learn_initial_skills``). The DMPs stay fitted to the demonstrations: the robot's own runs
include the executor's in-hole regime (see ``execution_config``), which is not the skill's
motion.

The clustering feature is the wrench averaged over the last 0.1 s of the hole-search segment
(peg tilted, leading corner dropped into the hole), not the first vertical touch: measured on
this cell, a vertical peg pressed on the rim gives the same reaction from all four directions,
while the tilted contact separates them by 1-3 N and 0.2-0.7 N m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from peghole_dmp.execution import ExecutionConfig, SkillExecutor, measured_dmp_state, run_skill_in_process
from peghole_dmp.kinematics import flange_transform
from peghole_learner.imitation import N_WEIGHTS, SMOOTHING_HZ, cluster_initial_reactions, fit_skill_dmp
from peghole_learner.library import MotorSkill, SkillLibrary

SKILL_OF_PHASE = {"press": "hole_search", "probe": "hole_search", "tilt": "hole_search", "slide": "hole_search",
                  "two_point": "peg_insertion", "align": "peg_insertion", "upright": "peg_insertion",
                  "push": "peg_insertion"}
#: Hole-search phases in which the hand holds the peg at the contact (the press, the probe's
#: wobble). The robot's executor does these itself before the DMP starts (``contact_settle``,
#: ``contact_probe_deg``), so the DMP learns the motion after them; the HMMs learn the whole
#: reaction, contact phases included (the classifier names the direction from them).
CONTACT_PHASES = ("press", "probe")
RATE_HZ = 50.0
#: Wrench components the clustering uses: all but fz. How hard the peg is pressed down is the
#: demonstrator's choice (8.5-11.5 N here, a person's variability), not the geometry; once
#: standardised it is as heavy as any other axis and carries no direction (measured purity
#: 0.87-0.90 with it, 1.0 without, on two sets of 15-16 demonstrations).
CLUSTER_AXES = (0, 1, 3, 4, 5)


@dataclass
class Demonstration:
    """One demonstration at 50 Hz (the paper's rate), whatever it was recorded at.

    Attributes
    ----------
    t : ndarray, shape (N,)
    q : ndarray, shape (N, 6)
        Joint positions.
    wrench : ndarray, shape (N, 6)
        FT reading (sensor frame).
    phase : ndarray of str, shape (N,)
        Teacher phase of each sample (segments the two skills).
    direction_deg : float or None
        The staged direction (used only to name clusters and to report purity).
    """

    t: np.ndarray
    q: np.ndarray
    wrench: np.ndarray
    phase: np.ndarray
    direction_deg: float | None = None
    shape: str = "rect"
    seed: int = 0
    success: bool = True
    meta: dict = field(default_factory=dict)

    @property
    def retried(self) -> bool:
        """True when the demonstrator started over (an approach after contact phases): the
        retry starts wherever the failed attempt left the peg, often nearly centred, so its
        motion is not a demonstration from the staged direction. Learning leaves these out, as
        a person reviewing the recordings would."""
        seen_contact = False
        for p in self.phase:
            if p in SKILL_OF_PHASE:
                seen_contact = True
            elif p == "approach" and seen_contact:
                return True
        return False

    def motion_segment(self, skill: str) -> slice:
        """The samples of the skill's motion: its :meth:`segment` without the leading contact
        phases (:data:`CONTACT_PHASES`, hole search only), what the DMP is fitted to."""
        seg = self.segment(skill)
        start = seg.start
        if skill == "hole_search":
            while start < seg.stop and self.phase[start] in CONTACT_PHASES:
                start += 1
        if seg.stop - start < 3:
            raise ValueError(f"demonstration seed {self.seed}: no {skill} motion after its contact phases")
        return slice(start, seg.stop)

    def segment(self, skill: str) -> slice:
        """The samples of the skill's last contiguous run of phases (after a retry, the earlier
        runs are the failed attempts)."""
        mask = np.array([SKILL_OF_PHASE.get(p) == skill for p in self.phase])
        idx = np.flatnonzero(mask)
        if len(idx) < 3:
            raise ValueError(f"demonstration seed {self.seed}: no {skill} segment")
        end = int(idx[-1]) + 1
        start = end - 1
        while start > 0 and mask[start - 1]:
            start -= 1
        return slice(start, end)


def resample_trace(t: np.ndarray, q: np.ndarray, wrench: np.ndarray, phase: np.ndarray,
                   rate_hz: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Resample a recorded trace to ``rate_hz``: joints interpolated, the wrench averaged over
    each 20 ms bin (an anti-alias filter for the sensor noise), phases sampled."""
    t = np.asarray(t, dtype=float)
    grid = np.arange(t[0], t[-1] + 1e-9, 1.0 / rate_hz)
    q50 = np.stack([np.interp(grid, t, q[:, j]) for j in range(q.shape[1])], axis=1)
    bins = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, len(grid) - 1)
    counts = np.bincount(bins, minlength=len(grid)).astype(float)
    w50 = np.stack([np.bincount(bins, wrench[:, j], minlength=len(grid)) for j in range(6)], axis=1)
    w50 = w50 / np.maximum(counts, 1)[:, None]
    idx = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    return grid, q50, w50, np.asarray(phase)[idx]


def dmp_states(demo: Demonstration, tcp: np.ndarray, skill: str) -> np.ndarray:
    """The DMP state trajectory of one skill's motion (Table 1, :meth:`Demonstration.motion_segment`),
    as the executor measures it.

    Returns
    -------
    ndarray, shape (T, 3) for hole search (rotation), (T, 6) for insertion (force, rotation)
    """
    seg = demo.motion_segment(skill)
    q, w = demo.q[seg], demo.wrench[seg]
    flanges = [flange_transform(qi) for qi in q]
    # Both skills measure rotation from the vertical peg at the start of the hole search, so
    # the insertion ends upright whatever tilt the search reached.
    R_ref = (flange_transform(demo.q[demo.segment("hole_search").start]) @ tcp)[:3, :3]
    return np.array([measured_dmp_state(skill, (F @ tcp)[:3, :3], wi, F[:3, :3], R_ref)
                     for F, wi in zip(flanges, w)])


def tilted_contact_reaction(demo: Demonstration, window_s: float = 0.1) -> np.ndarray:
    """The clustering feature (6,): the wrench over the last ``window_s`` of the hole search."""
    seg = demo.segment("hole_search")
    n = max(1, int(round(window_s * RATE_HZ)))
    return demo.wrench[seg][-n:].mean(axis=0)


#: Free-air samples (50 Hz) before the first contact that start each hole-search reaction the
#: HMMs learn: the classifier's sliding window at the first contact still holds the approach,
#: and a model that never saw free air explains it by whichever state is least unlike it.
PRE_CONTACT_SAMPLES = 10


def first_contact_index(wrench: np.ndarray, contact_force: float = 3.0) -> int:
    """Index of the first FT reading (rows of (n, 6)) pressing with ``contact_force`` (N) or
    more (+Fz: the plate pushes back); n when none does."""
    touching = np.flatnonzero(np.asarray(wrench)[:, 2] >= contact_force)
    return int(touching[0]) if len(touching) else len(wrench)


def search_reaction_of_run(log, contact_force: float = 3.0, pre: int = PRE_CONTACT_SAMPLES) -> np.ndarray:
    """The hole-search reaction (n, 6) of one robot execution: the last ``pre`` samples of the
    approach before the first contact, the contact settle (the peg pressed flat) and the search."""
    approach = np.asarray(log.approach_wrench, dtype=float).reshape(-1, 6)
    first = first_contact_index(approach, contact_force)
    return np.vstack([approach[max(0, first - pre):], np.asarray(log.wrench, dtype=float)])


def search_reaction_of_demo(demo: Demonstration, pre: int = PRE_CONTACT_SAMPLES) -> np.ndarray:
    """The hole-search reaction (n, 6) of a demonstration, with ``pre`` samples before contact:
    the press, the probe and the search (the robot's :func:`search_reaction_of_run` has the same
    parts: contact settle, probe, DMP)."""
    seg = demo.segment("hole_search")
    return demo.wrench[max(0, seg.start - pre):seg.stop]


def execution_config() -> ExecutionConfig:
    """Executor settings of the skills (each measured on the cell, see ExecutionConfig):

    nearly free yaw in insertion (the hole's walls align the peg under the 2-3 degree vision
    error; a stiff yaw jams it); friction compensation 0.2 (the cell's friction) and a light
    lateral damping, so the force the demonstrations recorded while sliding (just friction)
    slides the robot's peg too; in the hole, a gentle upright, an 8 N push floor and the
    overrun that lets it reach the bottom after the DMP's horizon (up to 15 s while it gets a
    millimetre deeper every 5 s). A hole search first presses
    the peg flat for 0.4 s (``contact_settle``), then wobbles it once around a 1.5 degree cone in
    1 s (``contact_probe_deg``): the reaction the classifier names the direction from (pressed
    flat, the yaw error's sign moves the reaction as far as a change of direction; see
    ExecutionConfig.contact_probe_deg). The moment limit is 6 N m:
    the FT300 sits 0.22 m above the peg tip, so the default 3 N m stops the arm at 14 N of side
    force at the tip, far below the 40 N force limit (two-point contact presses the corner
    into the wall with that much); 6 N m is 27 N at the tip. On the rim the insertion holds
    the yaw until the slide stalls, rocks an upright peg that is stuck there about its axis,
    and a peg that dropped in still tilted is uprighted before it is pushed on
    (``rim_yaw_stiffness``, ``rim_rock_deg``, ``deep_upright_first_deg``; measured on
    `skills run` seeds 5, 11, 23 with one library: 41/60 -> 56/60; on seeds 5 and 23 without
    the held yaw 33/40, without the rock 32/40, without the upright 36/40, all three 37/40).
    The DMP's upright waits while the tilted peg still slides along its push
    (``upright_hold_speed`` 0.2 mm/s, at most 3 s: 89/100 -> 94/100, see ExecutionConfig).
    Until the peg is in the hole it is pressed on the plate with at least 4 N
    (``rim_min_press``, the low end of the insertion DMPs' 4-8 N while sliding): their push
    fades where their peg had dropped in, which lifted a peg not yet in off the plate. Measured
    (12-24, the rectangle library's pairs, noise-free trials of seeds 7000-7019 and 9100-9119
    on the rect, 7000-7019 on the others): rect 36/40 -> 39/40, pentagon 18/20 -> 19/20, star
    8/20 -> 12/20, hexagon and triangle unchanged (15/20, 11/20); 2 N on the others: pentagon 19,
    star 9, hexagon 15, triangle 11. A search given the peg's outline whose tilt found no hole
    slides the tilted peg up to 6 mm to each side (``search_sweep_distance``; only where a
    caller passes the outline: the task's executions, not the learning rollouts).
    """
    cfg = ExecutionConfig()
    gains = replace(cfg.gains, rotational_damping=np.array([1.5, 1.5, 0.3]))
    return replace(cfg, gains=gains, insertion_rotational_stiffness=np.array([8.0, 8.0, 0.05]),
                   friction_compensation=0.2, insertion_lateral_damping=300.0,
                   deep_rotational_stiffness=np.array([6.0, 6.0, 0.05]), deep_push_force=8.0,
                   insertion_overrun_steps=750, insertion_overrun_stall_steps=250,
                   contact_settle=0.4, contact_probe_deg=1.5, contact_probe_period=1.0, contact_probe_ramp=0.2,
                   rim_yaw_stiffness=2.0, rim_rock_deg=3.5, rim_min_press=4.0,
                   deep_upright_first_deg=2.0, upright_hold_speed=0.0002, search_sweep_distance=0.006,
                   corner_align_deg=10.0,
                   safety=replace(cfg.safety, max_moment=6.0))


def execution_config_dict(config: ExecutionConfig | None = None) -> dict:
    """``config`` (default :func:`execution_config`) as plain JSON values, nested settings
    included: what a run records of how it executed the skills."""
    import dataclasses
    import json

    # Every non-JSON leaf of the settings is a numpy array or scalar, and both have tolist().
    return json.loads(json.dumps(dataclasses.asdict(config or execution_config()), default=lambda v: v.tolist()))


@dataclass
class SkillRun:
    success: bool
    reason: str
    steps: int
    search_steps: int
    insertion_steps: int
    max_force_n: float
    max_penetration_mm: float
    logs: dict
    search_slid_samples: int = 0
    search_slide_found: bool | None = None
    corner_offset_deg: float | None = None
    corner_turned: bool = False


def run_skill_pair(cell, search: MotorSkill, insertion: MotorSkill, config: ExecutionConfig | None = None,
                   max_time: float | None = None, peg_outline=None) -> SkillRun:
    """Execute hole search then peg insertion from the cell's current state (in process).

    ``max_time`` (s of simulated time per skill) defaults to what the skill may need
    (:meth:`~peghole_dmp.execution.ExecutionConfig.time_limit`). ``peg_outline`` (N, 2), the
    peg's bottom outline in the TCP frame, lets the hole search slide the tilted peg sideways
    when its tilt found no hole (``ExecutionConfig.search_sweep_distance``) and the insertion
    turn its push and tilt toward the vertex in the hole (``ExecutionConfig.corner_align_deg``);
    None (default): the paper's tilt search, as the imitation's self-reproduction runs it.
    """
    config = config or execution_config()
    search_time = max_time or config.time_limit("hole_search", search.length, search.dmp.dt)
    insertion_time = max_time or config.time_limit("peg_insertion", insertion.length, insertion.dmp.dt)
    tcp = cell.tcp_transform
    hs = SkillExecutor("hole_search", search.dmp, tcp, n_steps=search.length, goal=search.target, config=config,
                       peg_outline=peg_outline)
    r1 = run_skill_in_process(cell, hs, search_time)
    slide = {"search_slid_samples": hs.sweep_samples, "search_slide_found": hs.sweep_found}
    if not r1.success:
        return SkillRun(False, f"hole search: {r1.status} {r1.reason}", r1.n_steps, r1.n_steps, 0,
                        _max_force(r1), cell.max_penetration_m * 1e3, {"hole_search": r1}, **slide)
    depth_goal = cell.spec.depth - 0.0005

    def reached_bottom(c, _executor) -> bool:
        return c.insertion_depth_m() >= depth_goal

    vertical, surface = hs.upright_pose
    pi = SkillExecutor("peg_insertion", insertion.dmp, tcp, n_steps=insertion.length, goal=insertion.target,
                       config=config, initial_command=cell.last_command, rotation_reference=vertical,
                       surface_height=float(surface[2]), peg_outline=peg_outline)
    r2 = run_skill_in_process(cell, pi, insertion_time, stop_condition=reached_bottom)
    slide.update(corner_offset_deg=pi.corner_offset_deg, corner_turned=pi.corner_turned)
    ok = r2.success and cell.peg_in_hole()
    reason = "" if ok else (f"insertion: {r2.status} {r2.reason}" if not r2.success else
                            f"peg at {cell.insertion_depth_m() * 1e3:.1f} mm of {cell.spec.depth * 1e3:.0f}")
    return SkillRun(ok, reason, r1.n_steps + r2.n_steps, r1.n_steps, r2.n_steps,
                    max(_max_force(r1), _max_force(r2)), cell.max_penetration_m * 1e3,
                    {"hole_search": r1, "peg_insertion": r2}, **slide)


def _max_force(result) -> float:
    w = result.log.wrench if result.log is not None and len(result.log.wrench) else np.zeros((1, 6))
    return float(np.linalg.norm(np.asarray(w)[:, :3], axis=1).max())


#: Initial insertion skills replay the demonstrations' average 1.5 times slower: the robot's
#: slide over the rim is force-driven and speed-capped, and a start farther from the hole than
#: the average demonstration needs the extra time to reach two-point contact before the DMP
#: turns the peg upright (measured on 16 random 5-10 mm starts, 6 demonstrations per direction:
#: 9 successes at 1.0, 12 at 1.5). iPoWER then shortens T (the paper's Table 2 starts from 75
#: steps).
INSERTION_SLOWDOWN = 1.5


def random_start(cell, shape: str, direction_deg: float, rng: np.random.Generator,
                 offset_mm: tuple[float, float] = (5.0, 10.0), seed: int = 0) -> dict:
    """Reset ``cell`` with the peg 5-10 mm from the hole toward ``direction_deg`` (+-8 deg), the
    paper's vision error included (the robot starts above where vision puts the hole)."""
    azimuth = float(direction_deg + rng.uniform(-8.0, 8.0))
    radius = float(rng.uniform(*offset_mm)) * 1e-3
    cell.reset_offset_from_hole(shape, seed, math.radians(azimuth), radius, start_height_m=0.004)
    return {"azimuth_deg": azimuth, "offset_mm": radius * 1e3, "seed": seed}


def learn_initial_skills(demos: list[Demonstration], out_dir, seed: int = 0, n_weights: int | dict | None = None,
                         self_reproductions: int = 5, cell=None, progress=None, hmm_config=None,
                         insertion_slowdown: float = INSERTION_SLOWDOWN, hmm_training: str = "both") -> dict:
    """Cluster, fit, self-reproduce, train the HMMs and write the library (the 8 initial skills).

    Self-reproduction (Section 3.2): each cluster's skill pair is executed by the robot itself
    ``self_reproductions`` times from random 5-10 mm starts toward the cluster's direction,
    with the vision error. ``hmm_training`` chooses the HMMs' data: ``"self"`` the reactions of
    the successful runs only (the paper: the robot's own, without the human's hand forces),
    ``"both"`` (default) those and the cluster's demonstrations (the classifier must recognise a
    skill's reaction both when the robot performs it and in held-out demonstrations, and five
    runs per cluster are only a handful of sequences), or ``"demonstrations"``. The sequences
    are kept under ``training/`` with the library. The DMPs stay fitted to the demonstrations
    (the robot's runs include the executor's in-hole regime, which is not the skill's motion).

    ``n_weights`` is the DMPs' basis functions per dimension: one number for both skill types,
    or a mapping by skill type; default :data:`N_WEIGHTS`.

    Returns
    -------
    dict
        JSON-ready report: cluster purity, per skill its reproduction error, length and
        self-reproduction successes, the HMM's chosen states and BIC curve.
    """
    from peghole_classifier.hmm_model import TrainingConfig, fit_skill_hmm
    from peghole_sim_bridge.cell import Cell

    if hmm_training not in ("self", "both", "demonstrations"):
        raise ValueError(f"hmm_training must be 'self', 'both' or 'demonstrations', got {hmm_training!r}")

    weights_per_type = dict(N_WEIGHTS)
    if isinstance(n_weights, dict):
        unknown = set(n_weights) - set(weights_per_type)
        if unknown:
            raise ValueError(f"n_weights has unknown skill types {sorted(unknown)}; known: {sorted(weights_per_type)}")
        weights_per_type.update(n_weights)
    elif n_weights is not None:
        weights_per_type = {k: n_weights for k in weights_per_type}
    for k, v in weights_per_type.items():
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
            raise ValueError(f"n_weights[{k!r}] must be an integer >= 2, got {v!r}")
    usable = [d for d in demos if d.success and not d.retried]
    if len(usable) < 4:
        raise ValueError(f"need at least 4 successful demonstrations without a retry, got {len(usable)} of {len(demos)}")
    shape = usable[0].shape
    cell = cell or Cell()
    cell.reset(shape=shape, seed=seed)
    tcp = cell.tcp_transform
    reactions = np.array([tilted_contact_reaction(d)[list(CLUSTER_AXES)] for d in usable])
    truth = np.array([d.direction_deg for d in usable]) if all(d.direction_deg is not None for d in usable) else None
    clustering = cluster_initial_reactions(reactions, n_clusters=4, seed=seed, true_directions=truth)
    library = SkillLibrary(out_dir)
    report = {"demonstrations": len(demos), "used": len(usable),
              "left_out": {"failed": sum(not d.success for d in demos),
                           "retried": sum(d.success and d.retried for d in demos)},
              "cluster_purity": clustering.purity,
              "clustering_feature": "fx, fy, mx, my, mz over the last 0.1 s of the hole search (tilted contact)",
              "dmp_fit": f"trajectory least squares to the time-aligned average, low-passed at {SMOOTHING_HZ} Hz",
              "dmp_weights": {k: int(v) for k, v in weights_per_type.items()},
              "insertion_slowdown": insertion_slowdown, "skills": {}}
    hmm_config = hmm_config or TrainingConfig(seed=seed)
    config = execution_config()
    for k in range(4):
        members = [d for d, label in zip(usable, clustering.labels_) if label == k]
        direction = clustering.cluster_direction_.get(k)
        if direction is not None and list(clustering.cluster_direction_.values()).count(direction) > 1:
            direction = None  # two clusters share a majority: neither is that direction's skill
        tag = f"d{int(direction):03d}" if direction is not None else f"c{k}"
        fitted = {}
        for skill_type in ("hole_search", "peg_insertion"):
            trajectories = [dmp_states(d, tcp, skill_type) for d in members]
            dmp, _average, err = fit_skill_dmp(trajectories, n_weights=int(weights_per_type[skill_type]))
            length = dmp.n_steps_ if skill_type == "hole_search" else int(round(insertion_slowdown * dmp.n_steps_))
            fitted[skill_type] = MotorSkill(f"{skill_type}_{tag}", skill_type, dmp, dmp.goal_, length,
                                            direction_deg=direction,
                                            meta={"cluster": k, "demonstrations": [d.seed for d in members],
                                                  "fit_to": "demonstrations", "reproduction_error": err})
            report["skills"][f"{skill_type}_{tag}"] = {
                "direction_deg": direction, "demonstrations": len(members), "length": length,
                "dmp_reproduction_rmse_percent_of_range": [round(100 * v, 3) for v in err["relative_rmse"]],
                "dmp_reproduction_max_percent": round(100 * err["max_relative_rmse"], 3),
                "dmp_reproduction_max_percent_unsmoothed": round(100 * err["raw_max_relative_rmse"], 3)}
        # Self-reproduction: the robot executes the cluster's skills itself.
        runs = []
        rng = np.random.default_rng([seed, 7301, k])
        for r in range(self_reproductions if direction is not None else 0):
            random_start(cell, shape, direction, rng, seed=seed * 1000 + 100 * k + r)
            run = run_skill_pair(cell, fitted["hole_search"], fitted["peg_insertion"], config=config)
            runs.append(run)
            if progress:
                progress()
        ok = [x for x in runs if x.success]
        for skill_type in ("hole_search", "peg_insertion"):
            entry = report["skills"][f"{skill_type}_{tag}"]
            entry["self_reproduction_successes"] = f"{len(ok)}/{len(runs)}"
            if skill_type == "hole_search":
                own = [search_reaction_of_run(x.logs[skill_type].log, config.contact_force) for x in ok]
                shown = [search_reaction_of_demo(d) for d in members]
            else:
                own = [np.asarray(x.logs[skill_type].log.wrench) for x in ok]
                shown = [d.wrench[d.segment(skill_type)] for d in members]
            if hmm_training == "self" and own:
                sequences, source = own, "self-reproduction"
            elif hmm_training == "both" and own:
                sequences, source = own + shown, "self-reproduction + demonstrations"
            else:  # "demonstrations", or nothing of its own to learn from
                sequences, source = shown, "demonstrations"
            hmm = fit_skill_hmm(sequences, f"{skill_type}_{tag}", hmm_config)
            entry["hmm_states"] = int(hmm.startprob_.shape[0])
            entry["hmm_bic_curve"] = [{"n_states": c["n_states"], "bic": round(float(c["bic"]), 1)} for c in hmm.bic_curve_]
            entry["hmm_trained_on"] = f"{source} ({len(sequences)} sequences)"
            skill = fitted[skill_type]
            library.put(replace(skill, hmm=hmm, meta={**skill.meta, "hmm_trained_on": source,
                                                      "self_reproductions": f"{len(ok)}/{len(runs)}"}),
                        f"initial skill: DMP from {len(members)} demonstrations, HMM from {source}")
            _save_reactions(out_dir, f"{skill_type}_{tag}", sequences)
    library.save()
    report["library"] = str(library.root)
    report["library_version"] = library.version
    return report


def _save_reactions(out_dir, skill_id: str, reactions: list[np.ndarray]) -> None:
    """The reactions an HMM was trained on (npz, no pickle): the data behind the model."""
    from pathlib import Path

    d = Path(out_dir) / "training" / skill_id
    d.mkdir(parents=True, exist_ok=True)
    arrays = {f"run{i}": np.asarray(r, dtype=float) for i, r in enumerate(reactions)}
    tmp = d / "reactions.tmp.npz"
    np.savez(tmp, **arrays)
    tmp.replace(d / "reactions.npz")
