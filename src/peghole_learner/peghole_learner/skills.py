"""From demonstrations to the initial motor skills, and running them (paper Sections 2.1, 3.2).

``learn_initial_skills``: cluster the demonstrations by their reaction in the tilted contact
(k-means into four directions), fit one "hole search" DMP (rotation) and one "peg insertion"
DMP (force + rotation) per cluster to the time-aligned average of its demonstrations, then
*self-reproduce*: the robot executes each cluster's skills on its own, and the DMPs are
refitted to what the robot itself did and felt, which removes the unintended forces of the
human's hand (Section 3.2). The robot's own reactions are kept for the HMMs (next issue).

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
from peghole_learner.imitation import cluster_initial_reactions, fit_skill_dmp
from peghole_learner.library import MotorSkill, SkillLibrary

SKILL_OF_PHASE = {"press": "hole_search", "tilt": "hole_search", "slide": "hole_search",
                  "two_point": "peg_insertion", "align": "peg_insertion", "upright": "peg_insertion",
                  "push": "peg_insertion"}
RATE_HZ = 50.0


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
    """The DMP state trajectory of one skill segment (Table 1), as the executor measures it.

    Returns
    -------
    ndarray, shape (T, 3) for hole search (rotation), (T, 6) for insertion (force, rotation)
    """
    seg = demo.segment(skill)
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


def execution_config() -> ExecutionConfig:
    """Executor settings of the skills: nearly free yaw in insertion (the hole's walls align the
    peg under the 2-3 degree vision error; a stiff yaw jams it)."""
    cfg = ExecutionConfig()
    gains = replace(cfg.gains, rotational_damping=np.array([1.5, 1.5, 0.3]))
    return replace(cfg, gains=gains, insertion_rotational_stiffness=np.array([8.0, 8.0, 0.05]))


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


def run_skill_pair(cell, search: MotorSkill, insertion: MotorSkill, config: ExecutionConfig | None = None,
                   max_time: float = 12.0) -> SkillRun:
    """Execute hole search then peg insertion from the cell's current state (in process)."""
    config = config or execution_config()
    tcp = cell.tcp_transform
    hs = SkillExecutor("hole_search", search.dmp, tcp, n_steps=search.length, goal=search.target, config=config)
    r1 = run_skill_in_process(cell, hs, max_time)
    if not r1.success:
        return SkillRun(False, f"hole search: {r1.status} {r1.reason}", r1.n_steps, r1.n_steps, 0,
                        _max_force(r1), cell.max_penetration_m * 1e3, {"hole_search": r1})
    depth_goal = cell.spec.depth - 0.0005

    def reached_bottom(c, _executor) -> bool:
        return c.insertion_depth_m() >= depth_goal

    from peghole_dmp.rotations import matrix_from_quaternion

    vertical = matrix_from_quaternion(np.asarray(r1.log.tcp_quaternion)[0])
    pi = SkillExecutor("peg_insertion", insertion.dmp, tcp, n_steps=insertion.length, goal=insertion.target,
                       config=config, initial_command=cell.last_command, rotation_reference=vertical)
    r2 = run_skill_in_process(cell, pi, max_time, stop_condition=reached_bottom)
    ok = r2.success and cell.peg_in_hole()
    reason = "" if ok else (f"insertion: {r2.status} {r2.reason}" if not r2.success else
                            f"peg at {cell.insertion_depth_m() * 1e3:.1f} mm of {cell.spec.depth * 1e3:.0f}")
    return SkillRun(ok, reason, r1.n_steps + r2.n_steps, r1.n_steps, r2.n_steps,
                    max(_max_force(r1), _max_force(r2)), cell.max_penetration_m * 1e3,
                    {"hole_search": r1, "peg_insertion": r2})


def _max_force(result) -> float:
    w = result.log.wrench if result.log is not None and len(result.log.wrench) else np.zeros((1, 6))
    return float(np.linalg.norm(np.asarray(w)[:, :3], axis=1).max())


def learn_initial_skills(demos: list[Demonstration], out_dir, seed: int = 0, n_weights: int = 30,
                         self_reproductions: int = 4, cell=None, progress=None) -> dict:
    """Cluster, fit, self-reproduce and write the library. Returns the report (JSON-ready)."""
    from peghole_sim_bridge.cell import Cell

    usable = [d for d in demos if d.success]
    if len(usable) < 4:
        raise ValueError(f"need at least 4 successful demonstrations, got {len(usable)} of {len(demos)}")
    cell = cell or Cell()
    cell.reset(shape=usable[0].shape, seed=seed)
    tcp = cell.tcp_transform
    reactions = np.array([tilted_contact_reaction(d) for d in usable])
    truth = np.array([d.direction_deg for d in usable]) if all(d.direction_deg is not None for d in usable) else None
    clustering = cluster_initial_reactions(reactions, n_clusters=4, seed=seed, true_directions=truth)
    library = SkillLibrary(out_dir)
    report = {"demonstrations": len(demos), "used": len(usable), "cluster_purity": clustering.purity,
              "clustering_feature": "wrench over the last 0.1 s of the hole search (tilted contact)",
              "skills": {}}
    for k in range(4):
        members = [d for d, label in zip(usable, clustering.labels_) if label == k]
        direction = clustering.cluster_direction_.get(k)
        tag = f"d{int(direction):03d}" if direction is not None else f"c{k}"
        for skill_type in ("hole_search", "peg_insertion"):
            trajectories = [dmp_states(d, tcp, skill_type) for d in members]
            dmp, average, err = fit_skill_dmp(trajectories, n_weights=n_weights)
            skill = MotorSkill(f"{skill_type}_{tag}", skill_type, dmp, dmp.goal_, dmp.n_steps_,
                               direction_deg=direction,
                               meta={"cluster": k, "demonstrations": [d.seed for d in members],
                                     "fit_to": "demonstrations", "reproduction_error": err})
            library.put(skill, f"fitted to {len(members)} demonstrations of cluster {k}")
            report["skills"][skill.skill_id] = {"direction_deg": direction, "demonstrations": len(members),
                                                "length": skill.length,
                                                "dmp_reproduction_rmse_percent_of_range":
                                                    [round(100 * v, 4) for v in err["relative_rmse"]],
                                                "dmp_reproduction_max_percent": round(100 * err["max_relative_rmse"], 4)}
        # Self-reproduction: the robot executes the cluster's skills itself.
        if self_reproductions and direction is not None:
            runs = []
            for r in range(self_reproductions):
                cell.reset_offset_from_hole(members[0].shape, seed * 1000 + 100 * k + r,
                                            math.radians(direction), 0.0075, start_height_m=0.004)
                runs.append(run_skill_pair(cell, library[f"hole_search_{tag}"], library[f"peg_insertion_{tag}"]))
                if progress:
                    progress()
            ok = [x for x in runs if x.success]
            report["skills"][f"hole_search_{tag}"]["self_reproduction_successes"] = f"{len(ok)}/{len(runs)}"
            if ok:
                for skill_type in ("hole_search", "peg_insertion"):
                    own = [np.asarray(x.logs[skill_type].log.dmp_measured) for x in ok]
                    dmp, average, err = fit_skill_dmp(own, n_weights=n_weights)
                    old = library[f"{skill_type}_{tag}"]
                    reactions_own = [np.asarray(x.logs[skill_type].log.wrench) for x in ok]
                    library.put(replace(old, dmp=dmp, target=dmp.goal_, length=dmp.n_steps_,
                                        meta={**old.meta, "fit_to": "self-reproduction", "self_reproductions": len(ok),
                                              "reproduction_error": err}), "refitted to the robot's own executions")
                    _save_reactions(out_dir, f"{skill_type}_{tag}", reactions_own)
    library.save()
    report["library"] = str(library.root)
    report["library_version"] = library.version
    return report


def _save_reactions(out_dir, skill_id: str, reactions: list[np.ndarray]) -> None:
    """The robot's own reactions during self-reproduction (HMM training data), npz, no pickle."""
    from pathlib import Path

    d = Path(out_dir) / "training" / skill_id
    d.mkdir(parents=True, exist_ok=True)
    arrays = {f"run{i}": np.asarray(r, dtype=float) for i, r in enumerate(reactions)}
    tmp = d / "reactions.tmp.npz"
    np.savez(tmp, **arrays)
    tmp.replace(d / "reactions.npz")
