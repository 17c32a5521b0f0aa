"""Subcommand implementations of the ``peghole`` command line.

Each returns a plain dict (printed as JSON with ``--json``) and prints a short human summary
otherwise. Long work shows a progress bar on stderr.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys

import numpy as np

SHAPES = ("rect", "triangle", "pentagon", "hexagon", "star")


def _progress(iterable, total: int, desc: str, quiet: bool):
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, file=sys.stderr, disable=quiet, leave=False, dynamic_ncols=True)


def _cell(config_path: str | None, vision_error: bool = True):
    from dataclasses import replace

    from peghole_sim_bridge.cell import DEFAULT_CELL_YAML, Cell, CellConfig

    cfg = CellConfig.from_yaml(config_path or DEFAULT_CELL_YAML)
    if not vision_error:
        cfg = replace(cfg, vision=replace(cfg.vision, enabled=False))
    return Cell(cfg), cfg


def teach_trials(shape: str, trials: int, seed: int, config: str | None = None, vision_error: bool = True,
                 quiet: bool = False) -> dict:
    """Run the scripted teacher ``trials`` times in process; return the figures."""
    from peghole_sim_bridge.teaching import SUCCESS_CRITERION, run_teaching_episode

    if trials < 1:
        raise ValueError(f"--trials must be at least 1, got {trials}")
    if seed < 0:
        raise ValueError(f"--seed must be non-negative, got {seed}")
    cell, cfg = _cell(config, vision_error)
    cell.catalogue[shape]  # validates the name before any work
    results = []
    for i in _progress(range(trials), trials, f"teach {shape}", quiet):
        results.append(run_teaching_episode(cell, shape, seed + i))
    sim = sum(r.sim_time_s for r in results)
    wall = sum(r.wall_time_s for r in results)
    ok = [r for r in results if r.success]
    return {
        "shape": shape,
        "trials": trials,
        "successes": len(ok),
        "success_rate": len(ok) / trials,
        "max_penetration_mm": round(max(r.max_penetration_mm for r in results), 4),
        "max_force_n": round(max(r.max_force_n for r in results), 1),
        "mean_duration_s": round(float(np.mean([r.sim_time_s for r in results])), 2),
        "realtime_factor": round(sim / wall, 2) if wall > 0 else None,
        "vision_error": vision_error,
        "seed": seed,
        "seeds": [seed, seed + trials - 1],
        "success_criterion": SUCCESS_CRITERION,
        "failures": [{"seed": r.seed, "reason": r.reason} for r in results if not r.success],
        "config": {"vision": cfg.vision.__dict__, "max_penetration_m": cfg.max_penetration_m},
    }


def sim_teach(args: argparse.Namespace) -> dict:
    out = teach_trials(args.shape, args.trials, args.seed, args.config, not args.no_vision_error, quiet=args.json)
    if not args.json:
        print(f"{out['shape']}: {out['successes']}/{out['trials']} inserted "
              f"(max penetration {out['max_penetration_mm']:.3f} mm, max force {out['max_force_n']:.0f} N, "
              f"{out['realtime_factor']}x real time)")
        for f in out["failures"]:
            print(f"  seed {f['seed']}: {f['reason']}")
        print(f"success means: {out['success_criterion']}")
    return out


def bench_sim(args: argparse.Namespace) -> dict:
    """Real-time factor of physics + teacher controller during contact-rich episodes."""
    from threadpoolctl import threadpool_limits

    from peghole_sim_bridge.teaching import run_teaching_episode

    shapes = [s.strip() for s in args.shapes.split(",") if s.strip()]
    cell, _ = _cell(None)
    per_shape = {}
    with threadpool_limits(1):
        for shape in shapes:
            cell.catalogue[shape]
            rs = [run_teaching_episode(cell, shape, args.seed + i) for i in
                  _progress(range(args.episodes), args.episodes, f"bench {shape}", args.json)]
            sim = sum(r.sim_time_s for r in rs)
            wall = sum(r.wall_time_s for r in rs)
            phys = sum(r.physics_wall_s for r in rs)
            steps = sim / cell.dt
            per_shape[shape] = {
                "realtime_factor": round(sim / wall, 2),
                "physics_only_realtime_factor": round(sim / phys, 2),
                "physics_us_per_step": round(phys / steps * 1e6, 2),
                "controller_us_per_command": round((wall - phys) / (steps / 2) * 1e6, 2),
                "simulated_s": round(sim, 2),
                "episodes": len(rs),
                "successes": sum(r.success for r in rs),
            }
            if not args.json:
                p = per_shape[shape]
                print(f"{shape:9s} {p['realtime_factor']:6.1f}x real time (physics alone {p['physics_only_realtime_factor']:.1f}x, "
                      f"{p['physics_us_per_step']:.1f} us/step; controller {p['controller_us_per_command']:.0f} us/command)")
    return {
        "benchmark": "sim",
        "definition": "simulated seconds / wall seconds of whole teaching episodes (tilt search and "
                      "insertion, contact most of the time), physics at 1 kHz + the teacher's admittance "
                      "controller and IK at 500 Hz, one thread",
        "per_shape": per_shape,
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "python": platform.python_version()},
    }


def bench_graph(args: argparse.Namespace) -> dict:
    from peghole_learner.bench_graph import bench_graph as run

    result = run(args.library, duration=args.duration, skill_id=args.skill,
                 realtime_priority=args.realtime_priority, domain_id=args.domain_id)
    if not args.json:
        for key, value in result.items():
            print(f"{key}: {value}")
    return result


def bench_bridge(args: argparse.Namespace) -> dict:
    from peghole_sim_bridge.bench_bridge import bench_bridge as run

    out = run(duration=args.duration, domain_id=args.domain_id)
    if not args.json:
        for k, v in out.items():
            print(f"{k}: {v}")
    return out


def bench_classifier(args: argparse.Namespace) -> dict:
    from peghole_classifier.bench import bench_classifier as run

    if args.window < 2 or args.samples < args.window:
        raise ValueError(f"need --window >= 2 and --samples >= --window, got {args.window} and {args.samples}")
    out = run(window=args.window, n_samples=args.samples, seed=args.seed, library=args.library)
    if args.library:
        # The timing stream is synthetic: its labels mean nothing to a learned library's skills
        # (`peghole classify eval` measures classification on real reactions).
        for key in ("familiar_rate", "unfamiliar_rate", "direction_accuracy", "n_familiar_windows",
                    "n_unfamiliar_windows"):
            out.pop(key, None)
        out["note"] = "timing and exactness on a synthetic wrench stream; classification: peghole classify eval"
    if not args.json:
        print(f"online scorer: {out['per_sample_us']:.1f} us/sample for {out['n_models']} skills + TM at W={out['window']} "
              f"(hmmlearn rescoring {out['baseline_per_sample_us']:.0f} us: {out['speedup']:.0f}x); "
              f"max relative log-likelihood error {out['max_rel_loglik_error']:.1e}")
    return out


def graph_up(args: argparse.Namespace) -> dict:
    from peghole_learner.bringup import graph_up as run

    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    return run(args.profile, args.library, args.duration, out=sys.stderr if args.json else sys.stdout,
               realtime_priority=args.realtime_priority, log_root=args.log_dir)


def demo(args: argparse.Namespace) -> dict:
    from peghole_learner.demo import run_demo

    return run_demo(args)
