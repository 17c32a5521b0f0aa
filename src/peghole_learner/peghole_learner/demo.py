"""``peghole demo`` (what ``make demo`` runs): the whole story on the simulated cell.

It starts the sim bridge node (the stand-in for the UR driver, FT300 and camera), runs the
teaching stand-in over the bridge's topics for every shape, learns the robot's own skills from
demonstrations (imitation learning), runs them in process and on the node graph, then lets the
robot improve a skill and meet the star peg (Algorithm 1, :mod:`peghole_learner.demo_learning`).
It prints what happens and writes a run directory a new user can open: ``report.md``,
``summary.json``, a force plot per shape and a wrist-camera picture of each hole at first contact.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

SHAPES = ("rect", "triangle", "pentagon", "hexagon", "star")
PHASE_COLOURS = {"approach": "#999999", "press": "#1f77b4", "probe": "#bcbd22", "tilt": "#2ca02c", "slide": "#17becf",
                 "two_point": "#ff7f0e", "align": "#9467bd", "upright": "#d62728", "push": "#8c564b",
                 "done": "#000000", "failed": "#e377c2"}


def _plot(episodes, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(episodes), 1, figsize=(9, 2.0 * len(episodes)), sharex=True, squeeze=False)
    for ax, ep in zip(axes[:, 0], episodes):
        t, fz, phase = ep.trace["t"], ep.trace["fz"], ep.trace["phase"]
        for ph, colour in PHASE_COLOURS.items():
            mask = phase == ph
            if mask.any():
                ax.plot(t[mask], fz[mask], ".", ms=1.5, color=colour, label=ph)
        ax.set_ylabel(f"{ep.shape}\nFz (N)")
        ax.set_title(f"{ep.shape}: {'inserted' if ep.success else 'FAILED: ' + ep.reason} "
                     f"({ep.duration_s:.1f} s, max |F| {ep.max_force_n:.0f} N)", fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=5, fontsize=7, markerscale=6, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("Teaching stand-in on the node graph: wrench Fz read from /force_torque_sensor_broadcaster/wrench")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _normal_scheduling() -> None:
    """Back to SCHED_OTHER for every thread (the learning that follows is CPU-bound)."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def run_demo(args: argparse.Namespace) -> dict:
    # Loopback only, on a domain id of our own, before rclpy is imported anywhere.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from peghole_sim_bridge.ros_processes import clean_fastdds_shm, lease_domain_id, start_node

    lease = lease_domain_id(os.environ.get("PEGHOLE_DEMO_DOMAINS", "57-59"))
    os.environ["ROS_DOMAIN_ID"] = str(lease.domain_id)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("peghole demo: the simulated UR3 cell on the live ROS 2 node graph")
    print(f"  ROS_DOMAIN_ID={lease.domain_id}, discovery on loopback only; run directory {out}/")
    print("  starting the sim bridge (UR3 + FT300 + wrist camera on the UR driver's topics) ...")
    # SCHED_FIFO 10 for the bridge and the teaching hand (this process) while they run in real
    # time, as `peghole demos record` does: other load on the machine would otherwise make the
    # hand late (measured: a push timeout and a 97 N spike under two busy workers).
    bridge = start_node("sim_bridge", "sim_bridge", lease.domain_id, out / "logs", params_file="sim_bridge.yaml",
                        parameters={"realtime_priority": 10},
                        max_lifetime_s=len(SHAPES) * args.trials * 60.0 + 300.0)
    from peghole_sim_bridge.ros_processes import apply_realtime_priority

    why_not = apply_realtime_priority(10)
    if why_not:
        print(f"  ({why_not})")
    episodes = []
    try:
        from peghole_sim_bridge.teacher_client import SUCCESS_CRITERION, SpinningNode, TeacherClient

        with SpinningNode(TeacherClient) as client:
            client.wait_ready(timeout=30.0)
            print("  bridge is up: /joint_states and the wrench at 500 Hz, commands streamed at 500 Hz\n")
            print("  The scripted 'hand' guides the compliant arm as a person would in freedrive: tilt search")
            print("  (hole search), then two-point contact insertion, for each peg shape (0.2 mm clearance,")
            print("  vision error 5-10 mm / 2-3 deg).\n")
            print(f"  {'shape':9s} {'trial':>5s} {'result':9s} {'time':>6s} {'max |F|':>8s} {'penetr.':>9s} {'depth':>8s}")
            for shape in SHAPES:
                for trial in range(args.trials):
                    if not bridge.alive():
                        raise RuntimeError(f"the sim bridge died; its log:\n{bridge.log_text()[-2000:]}")
                    seed = args.seed + trial
                    ep = client.run_episode(shape, seed)
                    episodes.append(ep)
                    print(f"  {shape:9s} {trial + 1:>5d} {'inserted' if ep.success else 'FAILED':9s} {ep.duration_s:5.1f}s "
                          f"{ep.max_force_n:7.1f}N {ep.max_penetration_mm:7.3f}mm {ep.insertion_depth_mm:6.1f}mm"
                          + ("" if ep.success else f"  ({ep.reason})"))
                    sys.stdout.flush()
    finally:
        code = bridge.stop()
        lease.release()
        clean_fastdds_shm()
        _normal_scheduling()
    firsts = [next(e for e in episodes if e.shape == s) for s in SHAPES if any(e.shape == s for e in episodes)]
    _plot(firsts, out / "forces.png")
    import matplotlib.pyplot as plt

    for ep in firsts:
        if ep.camera_at_contact is not None:
            plt.imsave(out / f"camera_{ep.shape}.png", ep.camera_at_contact)
    per_shape = {}
    for s in SHAPES:
        eps = [e for e in episodes if e.shape == s]
        per_shape[s] = {"trials": len(eps), "successes": sum(e.success for e in eps),
                        "max_penetration_mm": max(e.max_penetration_mm for e in eps),
                        "max_force_n": round(max(e.max_force_n for e in eps), 1),
                        "mean_duration_s": round(float(np.mean([e.duration_s for e in eps])), 2),
                        "failures": [{"seed": e.seed, "reason": e.reason} for e in eps if not e.success]}
    summary = {"command": "peghole demo", "seed": args.seed, "trials_per_shape": args.trials,
               "runner": "node graph (sim_bridge process + teacher client over topics), real time",
               "success_criterion": SUCCESS_CRITERION, "per_shape": per_shape, "bridge_exit_code": code,
               "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    lines = ["# peghole demo: the teaching stand-in on the node graph", "",
             "| shape | inserted | max penetration (mm) | max force (N) | mean time (s) |", "|---|---|---|---|---|"]
    for s, r in per_shape.items():
        lines.append(f"| {s} | {r['successes']}/{r['trials']} | {r['max_penetration_mm']:.3f} | {r['max_force_n']:.0f} | {r['mean_duration_s']:.1f} |")
    lines += ["", f"Success means: {SUCCESS_CRITERION}.", "", "![forces](forces.png)", ""]
    lines += [f"![{e.shape}](camera_{e.shape}.png)" for e in firsts if e.camera_at_contact is not None]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    total = sum(r["successes"] for r in per_shape.values())
    print(f"\n  {total}/{len(episodes)} insertions by the teaching stand-in.")
    if args.skills:
        summary["skills"] = _skills_part(args, out, lines)
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        (out / "report.md").write_text("\n".join(lines) + "\n")
    print(f"\n  Report: {out / 'report.md'} (plot: {out / 'forces.png'})")
    return summary


def _skills_part(args: argparse.Namespace, out: Path, lines: list) -> dict:
    """Imitation learning in process, then the robot's own skills in process and on the graph."""
    from peghole_learner.graph_runner import run_trials_on_graph
    from peghole_learner.library import SkillLibrary
    from peghole_learner.skills import learn_initial_skills
    from peghole_learner.skills_cli import run_trials, teach_demonstrations

    print(f"\n  Imitation learning: {args.skills} demonstrations per direction (30/120/210/300 deg) taught in")
    print("  process, k-means of the tilted-contact reaction, DMPs fitted to each cluster's average,")
    print("  self-reproduction by the robot, HMMs chosen by BIC ...")
    demos = teach_demonstrations("rect", args.skills, args.seed, quiet=True)
    lib_dir = out / "library"
    # 5 reproductions per cluster (the HMMs' robot data): with 4 demonstrations and 3 reproductions
    # per direction the graph's 'auto' goals named the direction 1 time in 4 (measured), with 12
    # and 5 (the library of `skills learn`) 8 in 8.
    report = learn_initial_skills(demos, lib_dir, seed=args.seed, self_reproductions=5)
    print(f"  cluster purity {report['cluster_purity']:.2f} ({report['used']} of {report['demonstrations']} "
          f"demonstrations used)")
    print(f"  {'skill':22s} {'length':>6s} {'DMP err %':>9s} {'self-repr.':>10s} {'HMM states':>10s}")
    for sid, e in report["skills"].items():
        print(f"  {sid:22s} {e['length']:6d} {e['dmp_reproduction_max_percent']:9.2f} "
              f"{e['self_reproduction_successes']:>10s} {e['hmm_states']:10d}")
    library = SkillLibrary.load(lib_dir)
    inproc = run_trials(library, "rect", 8, seed=args.seed + 10, quiet=True)
    print(f"\n  The robot's own skills in process (random 5-10 mm starts, vision error): "
          f"{inproc['successes']}/{inproc['trials']} inserted, per direction {inproc['per_direction']}, "
          f"mean {inproc['mean_steps']} steps at 50 Hz")
    print("  ... and on the node graph (sim bridge + classifier + skill-execution node, real time): goal 'auto',")
    print("  the classifier names the hole search from the reaction at first contact (press, one wobble):")
    graph = run_trials_on_graph(lib_dir, "rect", 4, seed=args.seed + 20, quiet=False, auto=True)
    print(f"  {graph['successes']}/{graph['trials']} inserted on the graph, per direction {graph['per_direction']}; "
          f"the classifier named the direction {graph['chosen_correct']}")
    lines += ["", "## The robot's own skills (imitation learning)", "",
              f"Cluster purity {report['cluster_purity']:.2f}; library in `library/`.", "",
              "| skill | length (50 Hz) | DMP error (% of range) | self-reproduction | HMM states |",
              "|---|---|---|---|---|"]
    for sid, e in report["skills"].items():
        lines.append(f"| {sid} | {e['length']} | {e['dmp_reproduction_max_percent']:.2f} | "
                     f"{e['self_reproduction_successes']} | {e['hmm_states']} |")
    lines += ["", f"In process: {inproc['successes']}/{inproc['trials']} inserted ({inproc['per_direction']}); "
              f"on the node graph with goal 'auto': {graph['successes']}/{graph['trials']} ({graph['per_direction']}), "
              f"the classifier named the direction {graph['chosen_correct']} at first contact.", ""]
    result = {"learn": {k: v for k, v in report.items() if k != "skills"}, "inprocess": inproc, "graph": graph}
    if getattr(args, "self_learning", True):
        from peghole_learner.demo_learning import self_learning_part

        result["self_learning"] = self_learning_part(lib_dir, args.seed, lines)
    return result
