"""A small skill library taught in process, for the integration tests that need one with HMMs.

Two teaching demonstrations per direction (seed 1000 + direction + k) -> a DMP and an HMM per
skill, as ``peghole skills learn`` fits them (about 12 s). The demonstrations are returned too,
with the teaching stand-in's raw 500 Hz traces, so a test can record one of them as a bag.
"""
from __future__ import annotations

DIRECTIONS_DEG = (30, 120, 210, 300)


def learn_teaching_library(root, directions=DIRECTIONS_DEG, per_direction: int = 2):
    """Teach, fit and save the library at ``root``; returns (root, {direction: [episode results]})."""
    from peghole_classifier.hmm_model import fit_skill_hmm
    from peghole_learner.imitation import fit_skill_dmp
    from peghole_learner.library import MotorSkill, SkillLibrary
    from peghole_learner.skills import Demonstration, dmp_states, resample_trace
    from peghole_sim_bridge.cell import Cell
    from peghole_sim_bridge.teaching import run_teaching_episode

    cell = Cell()
    library = SkillLibrary(root)
    episodes = {}
    for d in directions:
        demos, runs = [], []
        for k in range(per_direction):
            seed = 1000 + d + k
            r = run_teaching_episode(cell, "rect", seed, record=True, direction_deg=d)
            runs.append(r)
            t, q, w, ph = resample_trace(r.trace["t"], r.trace["q"], r.trace["wrench"], r.trace["phase"])
            demos.append(Demonstration(t, q, w, ph, float(d), "rect", seed, r.success))
        episodes[d] = runs
        ok = [x for x in demos if x.success] or demos
        tag = f"d{d:03d}"
        for skill_type in ("hole_search", "peg_insertion"):
            dmp, _, _ = fit_skill_dmp([dmp_states(x, cell.tcp_transform, skill_type) for x in ok])
            hmm = fit_skill_hmm([x.wrench[x.segment(skill_type)] for x in ok], f"{skill_type}_{tag}")
            library.put(MotorSkill(f"{skill_type}_{tag}", skill_type, dmp, dmp.goal_, dmp.n_steps_, hmm=hmm,
                                   direction_deg=float(d)), "test fixture")
    library.save()
    return root, episodes
