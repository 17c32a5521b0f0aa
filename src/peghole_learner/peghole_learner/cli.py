"""The ``peghole`` command line: one entry point for every job on the cell.

Each subcommand is a thin wrapper: it parses arguments, calls a library function that returns
plain data, and prints either a human-readable summary or, with ``--json``, one JSON object on
stdout (progress bars go to stderr so ``--json`` output stays machine-readable).
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Callable

from peghole_learner import commands


def _add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _demos_handler(name: str) -> Callable[[argparse.Namespace], dict]:
    """A handler of peghole_learner.demos, imported when run (rosbags loads only then)."""
    def run(args: argparse.Namespace) -> dict:
        from peghole_learner import demos

        return getattr(demos, name)(args)
    return run


def _add_demos(sub) -> None:
    """``peghole demos record|info|show`` (handlers in peghole_learner.demos)."""
    group = sub.add_parser("demos", help="demonstrations: record them as rosbag2 on the node graph, verify, load")
    dsub = group.add_subparsers(dest="action", metavar="ACTION", required=True)
    rec = dsub.add_parser(
        "record",
        help="record teaching demonstrations from the four directions (bridge + recorder nodes)",
        description="Start the sim bridge and the demo recorder as ROS processes (loopback only, a domain of "
        "their own), run the teaching stand-in in real time N times per direction, one rosbag2 (MCAP) per "
        "demonstration in OUT/<shape>_d<direction>_<k>/ plus OUT/index.json; every bag is read back and checked.",
    )
    rec.add_argument("--shape", default="rect", help="peg shape (config/shapes.yaml); the paper taught on rect")
    rec.add_argument("--per-direction", type=int, default=12, help="demonstrations per direction (default 12)")
    rec.add_argument("--seed", type=int, default=3, help="seed of the first demonstration; demo i uses seed+i")
    rec.add_argument("--out", required=True, help="output directory (must not hold demonstrations yet)")
    rec.add_argument("--directions", default="30,120,210,300", help="directions in degrees, comma separated")
    rec.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one of 60-99)")
    rec.add_argument("--realtime-priority", type=int, default=10,
                     help="SCHED_FIFO priority of the bridge, recorder and teaching hand (0: normal scheduling)")
    rec.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_json(rec)
    rec.set_defaults(func=_demos_handler("cmd_record"))
    info = dsub.add_parser("info", help="read every bag of a demonstrations directory back and check the rates")
    info.add_argument("dir", help="a directory written by `peghole demos record`")
    _add_json(info)
    info.set_defaults(func=_demos_handler("cmd_info"))
    show = dsub.add_parser("show", help="load demonstrations at 50 Hz and describe the arrays (Table 1 states)")
    show.add_argument("path", help="one bag directory, or a demonstrations directory (all of it)")
    _add_json(show)
    show.set_defaults(func=_demos_handler("cmd_show"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="peghole",
        description=(
            "peghole: robots that learn peg-in-hole assembly from demonstrations and then "
            "improve and generalise the skills by themselves (HMM + DMP motor skills, PoWER). "
            "Start with `peghole demo`, or `peghole sim teach --shape rect --trials 5`."
        ),
        epilog="Every subcommand has its own --help. ROS processes always run on loopback only.",
    )
    sub = parser.add_subparsers(dest="group", metavar="COMMAND", required=True)

    # peghole sim ...
    sim = sub.add_parser("sim", help="the simulated cell (MuJoCo UR3 + FT300 + camera)")
    simsub = sim.add_subparsers(dest="action", metavar="ACTION", required=True)
    teach = simsub.add_parser(
        "teach",
        help="run the scripted teacher (kinesthetic-teaching stand-in) and report successes",
        description="Run the scripted 'human hand' through tilt search and two-point-contact "
        "insertion on the simulated cell, in process and faster than real time.",
    )
    teach.add_argument("--shape", default="rect", help="rect, triangle, pentagon, hexagon or star (config/shapes.yaml)")
    teach.add_argument("--trials", type=int, default=20, help="number of episodes (default 20)")
    teach.add_argument("--seed", type=int, default=7, help="seed of the first episode; episode i uses seed+i")
    teach.add_argument("--no-vision-error", action="store_true", help="give the teacher the true hole pose")
    teach.add_argument("--config", default=None, help="cell config YAML (default: config/cell.yaml)")
    _add_json(teach)
    teach.set_defaults(func=commands.sim_teach)

    # peghole bench ...
    bench = sub.add_parser("bench", help="benchmarks that print figures (JSON)")
    benchsub = bench.add_subparsers(dest="action", metavar="WHAT", required=True)
    bsim = benchsub.add_parser("sim", help="real-time factor of physics + controller per shape, one core")
    bsim.add_argument("--shapes", default="rect,triangle,pentagon,hexagon,star")
    bsim.add_argument("--episodes", type=int, default=2, help="contact-rich episodes per shape")
    bsim.add_argument("--seed", type=int, default=0)
    _add_json(bsim)
    bsim.set_defaults(func=commands.bench_sim)
    bbridge = benchsub.add_parser("bridge", help="bridge node rates and command-to-state latency")
    bbridge.add_argument("--duration", type=float, default=10.0, help="seconds to measure")
    bbridge.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one)")
    _add_json(bbridge)
    bbridge.set_defaults(func=commands.bench_bridge)

    bclf = benchsub.add_parser("classifier", help="online HMM/TM scorer cost vs rescoring with hmmlearn")
    bclf.add_argument("--window", type=int, default=50, help="sliding window W (samples at 50 Hz)")
    bclf.add_argument("--samples", type=int, default=2000, help="samples streamed through the scorer")
    bclf.add_argument("--seed", type=int, default=0)
    bclf.add_argument("--library", default=None,
                      help="a skill library (peghole skills learn) instead of the synthetic 8-skill one")
    _add_json(bclf)
    bclf.set_defaults(func=commands.bench_classifier)

    bgraph = benchsub.add_parser(
        "graph", help="the live graph (bridge + classifier + execution node): latencies, rates, jitter, CPU, RSS",
        description="Start the sim profile of the node graph with LIBRARY, send execute-skill goals for DURATION "
        "seconds and measure wrench-to-classification latency, classification and setpoint rates, setpoint jitter, "
        "dropped messages, and CPU %% and RSS per node (loopback only, a leased ROS_DOMAIN_ID).")
    bgraph.add_argument("--library", required=True, help="skill library (peghole skills learn)")
    bgraph.add_argument("--duration", type=float, default=30.0)
    bgraph.add_argument("--skill", default="auto", help='goal skill id, "pair:<tag>" or "auto"')
    bgraph.add_argument("--realtime-priority", type=int, default=10, help="SCHED_FIFO priority (0: normal)")
    bgraph.add_argument("--domain-id", type=int, default=None)
    _add_json(bgraph)
    bgraph.set_defaults(func=commands.bench_graph)

    # peghole demos ...
    _add_demos(sub)

    # peghole skills ...
    from peghole_learner import skills_cli

    skills_cli.add_parser(sub)

    # peghole classify eval
    from peghole_learner import classify_eval

    classify_eval.add_parser(sub)

    # peghole reproduce ... and peghole bench rollouts (self-learning, paper Section 3.3)
    from peghole_learner import reproduce

    reproduce.add_parser(sub)

    # peghole learn (iPoWER / gPoWER of one skill, in process or on the node graph)
    from peghole_learner import learn_cli

    learn_cli.add_parser(sub)

    # peghole graph up
    graph = sub.add_parser("graph", help="the live ROS 2 node graph")
    graphsub = graph.add_subparsers(dest="action", metavar="ACTION", required=True)
    up = graphsub.add_parser(
        "up", help="start the nodes with their parameter files, show their logs, stop them on Ctrl-C",
        description="Start the node graph (profile sim: sim bridge + classifier; real: classifier against "
        "ur_robot_driver's topics), print every node's log with its name, and stop all of them cleanly on "
        "Ctrl-C or when one dies.")
    up.add_argument("--profile", choices=["sim", "real"], default="sim")
    up.add_argument("--library", default=None, help="skill or HMM library for the classifier node")
    up.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: run until Ctrl-C)")
    up.add_argument("--realtime-priority", type=int, default=0, metavar="P",
                    help="SCHED_FIFO priority 1-99 for every node's threads, as on a real-time robot PC "
                    "(needs CAP_SYS_NICE; default 0: normal scheduling)")
    up.add_argument("--log-dir", default="runs/graph", metavar="DIR",
                    help="the nodes' logs go to DIR/<date-time>/ (default: runs/graph)")
    _add_json(up)
    up.set_defaults(func=commands.graph_up)

    # peghole demo
    demo = sub.add_parser("demo", help="the guided tour on the simulated cell (what `make demo` runs)")
    demo.add_argument("--trials", type=int, default=2, help="teaching episodes per shape (real time, ~15 s each)")
    demo.add_argument("--seed", type=int, default=1)
    demo.add_argument("--out", default="runs/demo", help="run directory for the report")
    demo.add_argument("--skills", type=int, default=10, metavar="N",
                      help="then learn the robot's skills from N demonstrations per direction and run them "
                      "in process and on the node graph (0: teaching only)")
    demo.add_argument("--no-self-learning", dest="self_learning", action="store_false",
                      help="skip the last part (improve a rectangle skill, generalise to the star peg)")
    demo.set_defaults(func=commands.demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], dict] = args.func
    try:
        result = func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"peghole: error: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, TimeoutError) as exc:  # a node died, a service never appeared, ...
        print(f"peghole: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("peghole: interrupted", file=sys.stderr)
        return 130
    if getattr(args, "json", False) and result is not None:
        json.dump(result, sys.stdout, indent=None, sort_keys=False)
        sys.stdout.write("\n")
    return 0 if (result or {}).get("ok", True) else 1


if __name__ == "__main__":
    sys.exit(main())
