"""``peghole skills learn|run``: the initial motor skills from demonstrations, and running them.

``learn`` reads the rosbag2 demonstrations of ``peghole demos record`` (or teaches new ones in
process with ``--teach N``, faster than real time, no ROS), clusters, fits, self-reproduces and
writes the skill library. ``run`` executes a library's skills on the simulated cell from random
5-10 mm starts with the vision error, choosing the skill of the true direction (the classifier
chooses on the node graph, see ``peghole classify eval``).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from peghole_learner.imitation import DIRECTIONS_DEG, N_WEIGHTS


def _progress(total: int, desc: str, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=quiet, leave=False, dynamic_ncols=True)


def demonstrations_from_bags(root: str | Path) -> list:
    """The recorded demonstrations of ``root`` as :class:`peghole_learner.skills.Demonstration`."""
    from peghole_learner.demos import load_demonstrations
    from peghole_learner.skills import Demonstration

    out = []
    for rec in load_demonstrations(root):
        phase = np.full(len(rec.t), "", dtype=object)
        for span in rec.phase_spans:
            phase[(rec.t >= span.start_s - 1e-9) & (rec.t < span.end_s - 1e-9)] = span.phase
        direction = None if not math.isfinite(rec.direction_deg) else float(rec.direction_deg)
        out.append(Demonstration(rec.t, rec.joint_positions, rec.wrench, phase.astype(str), direction,
                                 rec.shape, int(rec.seed), bool(rec.success), meta={"demo_id": rec.demo_id}))
    if not out:
        raise ValueError(f"no demonstrations in {root}")
    return out


def teach_demonstrations(shape: str, per_direction: int, seed: int, quiet: bool = False) -> list:
    """Demonstrations from the teaching stand-in, in process (50 Hz, staged from the four
    directions, 5-10 mm offsets, vision error): the same teacher ``demos record`` drives."""
    from peghole_learner.skills import Demonstration, resample_trace
    from peghole_sim_bridge.cell import Cell
    from peghole_sim_bridge.teaching import run_teaching_episode

    if per_direction < 1:
        raise ValueError(f"--teach must be at least 1, got {per_direction}")
    cell = Cell()
    out = []
    bar = _progress(4 * per_direction, "teach", quiet)
    for d in DIRECTIONS_DEG:
        for k in range(per_direction):
            s = seed * 1000 + int(d) + k
            r = run_teaching_episode(cell, shape, s, record=True, direction_deg=d)
            t, q, w, ph = resample_trace(r.trace["t"], r.trace["q"], r.trace["wrench"], r.trace["phase"])
            out.append(Demonstration(t, q, w, ph, d, shape, s, r.success))
            bar.update()
    bar.close()
    return out


def learn(args: argparse.Namespace) -> dict:
    from peghole_learner.skills import learn_initial_skills

    out = Path(args.out)
    if (out / "library.json").exists() and not args.force:
        raise ValueError(f"{out} already holds a library (use --force to replace it)")
    if args.demos is None and args.teach is None:
        raise ValueError("give --demos DIR (recorded bags) or --teach N (teach N per direction in process)")
    for flag, value in (("--weights", args.weights), ("--insertion-weights", args.insertion_weights)):
        if value < 2:
            raise ValueError(f"{flag} must be at least 2 basis functions, got {value}")
    started = time.perf_counter()
    demos = demonstrations_from_bags(args.demos) if args.demos else teach_demonstrations(
        args.shape, args.teach, args.seed, args.quiet)
    bar = _progress(4 * args.self_reproductions, "self-reproduction", args.quiet)
    weights = {"hole_search": args.weights, "peg_insertion": args.insertion_weights}
    report = learn_initial_skills(demos, out, seed=args.seed, n_weights=weights,
                                  self_reproductions=args.self_reproductions, progress=bar.update,
                                  hmm_training=args.hmm_training)
    bar.close()
    report["source"] = str(args.demos) if args.demos else f"taught in process: {args.teach} per direction, seed {args.seed}"
    report["seed"] = args.seed
    report["wall_time_s"] = round(time.perf_counter() - started, 1)
    (out / "learn_report.json").write_text(json.dumps(report, indent=1))
    if not args.json:
        print(f"library {out}: {len(report['skills'])} skills from {report['used']} of {report['demonstrations']} "
              f"demonstrations (left out: {report['left_out']}), cluster purity {report['cluster_purity']:.3f}")
        for sid, e in report["skills"].items():
            print(f"  {sid:22s} length {e['length']:4d}  DMP error {e['dmp_reproduction_max_percent']:.2f} % of range  "
                  f"self-reproduction {e['self_reproduction_successes']}  HMM {e['hmm_states']} states")
    return report


def pair_for_direction(library, direction_deg: float):
    """The (hole search, insertion) skills whose direction is nearest ``direction_deg``."""
    searches = [s for s in library.of_type("hole_search") if s.direction_deg is not None]
    if not searches:
        raise ValueError("the library has no hole-search skill with a direction")

    def gap(s):
        return abs((s.direction_deg - direction_deg + 180.0) % 360.0 - 180.0)

    search = min(searches, key=gap)
    tag = search.skill_id.split("_")[-1]
    return search, library[f"peg_insertion_{tag}"]


def run_trials(library, shape: str, trials: int, seed: int, quiet: bool = False, cell=None,
               slide: bool = False) -> dict:
    """Execute the library's skills ``trials`` times in process (direction i % 4). With ``slide``
    the skills are given the peg's outline (the cell's, as a real cell's CAD), so a search
    whose tilt found no hole slides the tilted peg sideways (``search_sweep_distance``) and the
    insertion turns toward the vertex in the hole (``corner_align_deg``)."""
    from peghole_learner.skills import execution_config_dict, random_start, run_skill_pair
    from peghole_sim_bridge.cell import Cell

    if trials < 1:
        raise ValueError(f"--trials must be at least 1, got {trials}")
    cell = cell or Cell()
    rows = []
    wall = sim = 0.0
    bar = _progress(trials, f"run {shape}", quiet)
    for i in range(trials):
        direction = DIRECTIONS_DEG[i % 4]
        rng = np.random.default_rng([seed, i])
        start = random_start(cell, shape, direction, rng, seed=seed * 1000 + i)
        search, insertion = pair_for_direction(library, direction)
        t0, s0 = time.perf_counter(), cell.time
        run = run_skill_pair(cell, search, insertion, peg_outline=cell.spec.peg_outline if slide else None)
        wall += time.perf_counter() - t0
        sim += cell.time - s0
        rows.append({"trial": i, "direction_deg": direction, **{k: round(v, 2) for k, v in start.items() if k != "seed"},
                     "skills": [search.skill_id, insertion.skill_id], "success": run.success, "reason": run.reason,
                     "steps": run.steps, "search_steps": run.search_steps, "insertion_steps": run.insertion_steps,
                     "max_force_n": round(run.max_force_n, 1), "max_penetration_mm": round(run.max_penetration_mm, 4),
                     "search_slid_samples": run.search_slid_samples, "search_slide_found": run.search_slide_found,
                     "corner_offset_deg": None if run.corner_offset_deg is None else round(run.corner_offset_deg, 1),
                     "corner_turned": run.corner_turned})
        bar.update()
    bar.close()
    ok = [r for r in rows if r["success"]]
    per_direction = {f"{int(d)}": f"{sum(r['success'] for r in rows if r['direction_deg'] == d)}/"
                                  f"{sum(r['direction_deg'] == d for r in rows)}" for d in DIRECTIONS_DEG}
    return {
        "shape": shape, "trials": trials, "seed": seed, "runner": "inprocess", "slide": bool(slide),
        "successes": len(ok), "per_direction": per_direction,
        "slid_searches": sum(r["search_slid_samples"] > 0 for r in rows),
        "turned_insertions": sum(r["corner_turned"] for r in rows),
        "mean_steps": round(float(np.mean([r["steps"] for r in ok])), 1) if ok else None,
        "mean_search_steps": round(float(np.mean([r["search_steps"] for r in ok])), 1) if ok else None,
        "mean_insertion_steps": round(float(np.mean([r["insertion_steps"] for r in ok])), 1) if ok else None,
        "max_force_n": max(r["max_force_n"] for r in rows),
        "max_penetration_mm": max(r["max_penetration_mm"] for r in rows),
        "realtime_factor": round(sim / wall, 2) if wall > 0 else None,
        "steps_definition": "execution time steps at 50 Hz (DMP samples, held and overrun samples included), "
                            "hole search + insertion, successful trials",
        "success_criterion": "peg tip within 0.5 mm of the hole's full depth, no safety stop",
        "failures": [r for r in rows if not r["success"]],
        "rows": rows,
        "execution_config": execution_config_dict(),
    }


def run(args: argparse.Namespace) -> dict:
    from peghole_learner.library import SkillLibrary

    library = SkillLibrary.load(args.library)
    if args.runner == "graph":
        from peghole_learner.graph_runner import run_trials_on_graph

        result = run_trials_on_graph(args.library, args.shape, args.trials, args.seed, quiet=args.quiet,
                                     auto=args.auto, slide=args.slide)
    else:
        if args.auto:
            raise ValueError("--auto needs --runner graph (the classifier node chooses the skill)")
        result = run_trials(library, args.shape, args.trials, args.seed, quiet=args.quiet, slide=args.slide)
    result["library"] = str(args.library)
    if not args.json:
        slid = ""
        if result.get("slide"):
            slid = f", {result['slid_searches']} searches slid"
            if "turned_insertions" in result:  # the graph runner does not report the turn
                slid += f", {result['turned_insertions']} insertions turned to the corner"
        print(f"{result['shape']}: {result['successes']}/{result['trials']} inserted ({result['runner']}{slid}), "
              f"per direction {result['per_direction']}, mean steps {result['mean_steps']}, "
              f"max force {result['max_force_n']} N")
        for f in result["failures"]:
            print(f"  trial {f['trial']} ({f['direction_deg']:.0f} deg, {f.get('offset_mm', '?')} mm): {f['reason']}")
    return result


def add_parser(sub) -> None:
    group = sub.add_parser("skills", help="motor skills: learn the initial library from demonstrations, run it")
    ssub = group.add_subparsers(dest="action", metavar="ACTION", required=True)
    lp = ssub.add_parser(
        "learn", help="cluster demonstrations, fit DMPs, self-reproduce, train HMMs, write the library",
        description="Imitation learning (paper Sections 2.1, 3.2): k-means of the tilted-contact reaction into "
        "the four directions, one hole-search and one insertion DMP per cluster fitted to the time-aligned "
        "average, self-reproduction by the robot from random 5-10 mm starts, HMMs (BIC) trained on the robot's "
        "own reactions. Writes LIB/library.json (+ skills/, training/, learn_report.json).")
    lp.add_argument("--demos", default=None, help="directory written by `peghole demos record`")
    lp.add_argument("--teach", type=int, default=None, metavar="N",
                    help="instead of --demos: teach N demonstrations per direction in process (no ROS)")
    lp.add_argument("--shape", default="rect", help="shape for --teach (default rect, as the paper)")
    lp.add_argument("--out", required=True, help="library directory to write")
    lp.add_argument("--seed", type=int, default=0, help="seed of k-means, self-reproduction starts, HMM restarts")
    lp.add_argument("--weights", type=int, default=N_WEIGHTS["hole_search"],
                    help="DMP basis functions per dimension of the hole searches (default %(default)s)")
    lp.add_argument("--insertion-weights", type=int, default=N_WEIGHTS["peg_insertion"],
                    help="DMP basis functions per dimension of the insertions (default %(default)s: their force "
                    "profiles need more than a tilt for 1 %% reproduction error)")
    lp.add_argument("--self-reproductions", type=int, default=5, help="robot executions per cluster")
    lp.add_argument("--hmm-training", choices=["both", "self", "demonstrations"], default="both",
                    help="HMM data: the robot's own successful runs and the demonstrations (default), "
                    "the robot's only (the paper), or the demonstrations only")
    lp.add_argument("--force", action="store_true", help="replace an existing library at --out")
    lp.add_argument("--quiet", action="store_true")
    lp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    lp.set_defaults(func=learn)
    rp = ssub.add_parser(
        "run", help="execute the library's skills from random 5-10 mm starts with the vision error",
        description="Trial i starts toward direction (30, 120, 210, 300)[i %% 4] +-8 deg, 5-10 mm from the hole, "
        "above where vision puts it, and runs the hole search + insertion of that direction.")
    rp.add_argument("--library", required=True)
    rp.add_argument("--shape", default="rect")
    rp.add_argument("--trials", type=int, default=20)
    rp.add_argument("--seed", type=int, default=11)
    rp.add_argument("--runner", choices=["inprocess", "graph"], default="inprocess",
                    help="inprocess: MuJoCo directly, faster than real time; graph: bridge + execution nodes, real time")
    rp.add_argument("--auto", action="store_true",
                    help="graph runner: goal 'auto' with the classifier node, which names the hole search at "
                    "first contact (each trial records the skill it chose)")
    rp.add_argument("--slide", action="store_true",
                    help="give the skills the peg's outline (the shape's): a search whose tilt found no hole "
                    "slides the tilted peg sideways, up to execution.search_sweep_distance to each side, until a "
                    "corner drops in, and the insertion turns its push and tilt toward the vertex in the hole "
                    "when it is execution.corner_align_deg or more off the skill's lean (default: the paper's "
                    "tilt search, position held, no turn)")
    rp.add_argument("--quiet", action="store_true")
    rp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    rp.set_defaults(func=run)
