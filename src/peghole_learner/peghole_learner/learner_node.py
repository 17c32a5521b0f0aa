"""The learner node: iPoWER / gPoWER episodes through the node graph, in real time.

Run it as ``learner --ros-args --params-file config/learner.yaml -p library:=LIB -p
skill_id:=hole_search_d030 -p out_dir:=RUN`` (``ros2 run peghole_learner learner ...`` on a full
ROS 2 install) next to the skill-execution node (same library) and the sim bridge, or on a real
cell next to the UR driver with a person or fixture behind the reset service. It is thin: the
run is :func:`peghole_learner.learning_run.learn_skill` with the episodes of
:class:`peghole_learner.graph_rollout.GraphRollout` (reset service + ExecuteSkill goals with the
learner's policy); it exits when the run is done (0) or failed (1).

With ``process: auto`` the node makes Algorithm 1's choice itself (:mod:`peghole_learner.reaction_probe`):
one probe episode (an "auto" goal: the classifier names the hole search at first contact), the
classifier node's decision on the search reaction (familiar: improve that skill; unfamiliar:
generalise from it), written to RUN/probe.json and recorded in run.json; a resume reuses it.

Interfaces:

- subscribes to ``/peghole/classification`` (process auto; peghole_interfaces/msg/Classification);
- client of ``/peghole/reset_episode`` (peghole_interfaces/srv/ResetEpisode) and of the
  ``/peghole/execute_skill`` action;
- publishes ``/peghole/episode`` (peghole_interfaces/msg/EpisodeStatus) at every phase change of
  an episode (reset, approach, search, insert, stopping) and once at its end (done / failed,
  with steps, return, success, reason, insertion depth), and ``/peghole/learner/progress``
  (std_msgs/String, JSON) after every iteration: iteration, T, returns, convergence;
- writes RUN/checkpoint/ after every iteration and RUN/run.json at the end, and the learned
  skill into the library as a new version (the execution and classifier nodes reload it).

Stop with SIGINT/SIGTERM: the goal in progress is cancelled (the arm stops through ruckig), the
last checkpoint stays, and the same command resumes the run (same seed, same result).
"""
from __future__ import annotations

import json
import math
import signal
import threading
import traceback
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from peghole_interfaces.msg import EpisodeStatus

EPISODE_TOPIC = "/peghole/episode"
PROGRESS_TOPIC = "/peghole/learner/progress"

#: Parameters: name -> (default, description). config/learner.yaml documents the same.
PARAMETERS: dict[str, tuple[object, str]] = {
    "library": ("", "skill-library directory (the skill_executor's): read, then a new version written"),
    "skill_id": ("", "the skill to improve, or to generalise from ('' with process auto)"),
    "process": ("improve", "improve (iPoWER), generalise (gPoWER) or auto (Algorithm 1: a probe episode, "
                           "the classifier's decision on its search reaction)"),
    "shape": ("rect", "peg/hole shape the bridge resets to (config/shapes.yaml)"),
    "direction_deg": (-1.0, "start direction in the hole frame (deg); negative: the skill's"),
    "seed": (0, "seed of the run (exploration, starts, vision error)"),
    "out_dir": ("", "run directory: checkpoint/ and run.json"),
    "iterations": (0, "maximum iterations (0: config/learning.yaml's max_iterations)"),
    "rollouts_per_iteration": (0, "K exploration rollouts per iteration (0: the config's)"),
    "evaluate_every": (0, "noise-free evaluation every n iterations (0: the config's)"),
    "length_update": ("", "iPoWER's T update: iteration, pool or guarded ('' : the config's)"),
    "learning_yaml": ("", "reward and learner settings ('' : config/learning.yaml)"),
    "retrain_hmm": (True, "retrain the skill's HMM from the learned policy's reactions"),
    "verify_depth_mm": (5.0, "hole-search verification: insertion depth below the surface (mm)"),
    "goal_timeout_s": (120.0, "longest wait for one execute_skill result (s)"),
    "probe_attempts": (2, "process auto: probe episodes tried before giving up (a stopped probe is rerun)"),
    "server_timeout_s": (60.0, "wait this long for the reset service and the action server (s)"),
    "classification_topic": ("/peghole/classification", "process auto: the classifier node's decisions"),
}


class LearnerNode(Node):
    def __init__(self):
        super().__init__("learner")
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
        self.params = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.pub_episode = self.create_publisher(EpisodeStatus, EPISODE_TOPIC, 50)
        self.pub_progress = self.create_publisher(String, PROGRESS_TOPIC, 10)
        self.run_id = ""
        self.skill_id = ""
        self.decision = ""

    def direction(self) -> float | None:
        direction = float(self.params["direction_deg"])
        return None if (math.isnan(direction) or direction < 0.0) else direction

    def spec(self, skill_id: str | None = None, process: str | None = None):
        from peghole_learner.learning_run import LearningSpec

        p = self.params
        skill_id = skill_id or p["skill_id"]
        process = process or p["process"]
        if not p["library"] or not skill_id or not p["out_dir"]:
            raise ValueError("parameters library, skill_id (or process auto) and out_dir must be set")
        return LearningSpec(library=p["library"], skill_id=skill_id, process=process, shape=p["shape"],
                            seed=int(p["seed"]), out=p["out_dir"], iterations=int(p["iterations"]),
                            rollouts_per_iteration=int(p["rollouts_per_iteration"]),
                            evaluate_every=int(p["evaluate_every"]), length_update=p["length_update"],
                            direction_deg=self.direction(),
                            learning_yaml=p["learning_yaml"] or None, retrain_hmm=bool(p["retrain_hmm"]),
                            verify_depth_mm=float(p["verify_depth_mm"]))

    def decide(self, client) -> dict:
        """Algorithm 1 from the live classifier (process auto): a probe episode, its decision.
        Written to out_dir/probe.json; a resumed run takes the decision from there."""
        from peghole_dmp.skill_library import load_skill_library

        from peghole_learner.learning_run import write_json
        from peghole_learner.reaction_probe import ReactionProbe, probe_start, run_probe

        p = self.params
        if not p["library"] or not p["out_dir"]:
            raise ValueError("parameters library and out_dir must be set")
        path = Path(p["out_dir"]) / "probe.json"
        if path.exists():
            decision = json.loads(path.read_text())
            self.get_logger().info(f"decision of the earlier probe ({path}): {decision['process']} "
                                   f"{decision['skill_id']}")
            return decision
        # The hole searches an "auto" goal can run (the skill executor's rule: an insertion partner).
        view = load_skill_library(p["library"])
        candidates = {s for s in view.ids_of_type("hole_search") if view.partner(s) is not None}
        directions = {s: view[s].direction_deg for s in candidates}
        seed, azimuth, radius = probe_start(int(p["seed"]), self.direction())
        self.skill_id, self.decision = "auto", "probe"
        self.publish_episode({"phase": "reset", "seed": seed})
        probe = ReactionProbe(self, client, p["classification_topic"])
        probe.wait_for_classifications(float(p["server_timeout_s"]))

        def retry(k: int, reason: str) -> None:
            self.get_logger().warning(f"probe episode {k} of {p['probe_attempts']} stopped before its search "
                                      f"({reason}); running it again from the same start")

        # The same start every time (the reset restores it).
        decision = run_probe(lambda: probe.run(p["shape"], seed, azimuth, radius, candidates,
                                               float(p["goal_timeout_s"]), directions),
                             int(p["probe_attempts"]), retry)
        decision.update(probe_seed=seed, probe_azimuth_deg=round(azimuth, 3), probe_offset_mm=round(radius, 3),
                        shape=p["shape"])
        self.publish_episode({"phase": "done" if decision["probe_success"] else "failed", "seed": seed,
                              "steps": decision["probe_steps"], "success": decision["probe_success"],
                              "reason": decision["probe_reason"]})
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, decision)
        self.get_logger().info(
            f"Algorithm 1: the {p['shape']} search reaction is {'familiar' if decision['familiar'] else 'unfamiliar'} "
            f"(best {decision['skill_id']}, log-likelihood {decision['log_likelihood']:.1f} vs TM "
            f"{decision['tm_log_likelihood']:.1f}): {decision['process']} {decision['skill_id']}")
        return decision

    def publish_episode(self, event: dict) -> None:
        msg = EpisodeStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.episode = int(event.get("episode", 0))
        msg.run_id = self.run_id
        msg.skill_id = self.skill_id
        msg.decision = self.decision
        msg.shape = self.params["shape"]
        msg.seed = int(event.get("seed", 0)) & 0xFFFFFFFF
        msg.phase = str(event.get("phase", ""))
        msg.steps = int(event.get("steps", 0))
        msg.reward = float(event.get("reward", 0.0))
        msg.success = bool(event.get("success", False))
        msg.reason = str(event.get("reason", ""))
        msg.max_penetration_m = float("nan")  # the bridge reports it; a real cell cannot
        msg.insertion_depth_m = float(event.get("depth_m", float("nan")))
        self.pub_episode.publish(msg)

    def publish_progress(self, metrics) -> None:
        self.pub_progress.publish(String(data=json.dumps({"run_id": self.run_id, **metrics.to_dict()})))


def _spin(executor, stop: threading.Event) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    finally:
        stop.set()


def main(args: list[str] | None = None) -> int:
    """Entry point of the ``learner`` console script: run, then exit (0 done, 1 failed)."""
    from peghole_learner.graph_rollout import EpisodeClient, GraphRollout
    from peghole_learner.learning_run import learn_skill

    stop = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor()
    node = None
    client = None
    spin_thread = None
    outcome = {"code": 1}

    def on_signal(*_):
        stop.set()
        if client is not None:
            threading.Thread(target=client.cancel, daemon=True).start()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)

    def work():
        try:
            classification = None
            if node.params["process"] != "auto":
                spec = node.spec()  # bad parameters fail before waiting for the servers
            client.wait_ready(float(node.params["server_timeout_s"]))
            if node.params["process"] == "auto":
                classification = node.decide(client)
                spec = node.spec(classification["skill_id"], classification["process"])
            node.run_id = f"{spec.skill_id}-{spec.process}-seed{spec.seed}"
            node.skill_id, node.decision = spec.skill_id, spec.process
            rollout = GraphRollout(client, spec.context(), on_episode=node.publish_episode,
                                   goal_timeout_s=float(node.params["goal_timeout_s"]), stop_requested=stop.is_set)

            def on_iteration(metrics):
                node.publish_progress(metrics)
                node.get_logger().info(f"iteration {metrics.iteration}: T {metrics.length}, rollout return "
                                       f"{metrics.rollout_return_mean:.3f}, reached {metrics.rollout_reached}")

            record = learn_skill(spec, rollout, on_iteration=on_iteration, runner="graph",
                                 classification=classification)
            node.get_logger().info(f"done: {record['skill'] or record['refusal']} after {record['iterations']} iterations, T "
                                   f"{record['initial_length']} -> {record['final_length']}, library version "
                                   f"{record['library_version']}")
            outcome["code"] = 0
        except KeyboardInterrupt:
            node.get_logger().warning("stopped; the checkpoint stays (run the same command to resume)")
            outcome["code"] = 130
        except Exception as exc:  # noqa: BLE001 - report and exit non-zero
            node.get_logger().error(f"learning run failed: {exc}\n{traceback.format_exc()}")
        finally:
            stop.set()

    try:
        node = LearnerNode()
        client = EpisodeClient(node, executor)
        executor.add_node(node)
        spin_thread = threading.Thread(target=_spin, args=(executor, stop), name="executor", daemon=True)
        spin_thread.start()
        worker = threading.Thread(target=work, name="learner", daemon=True)
        worker.start()
        while not stop.wait(0.2):
            pass
        worker.join(10.0)
    except Exception as exc:  # bad parameters: say why, exit non-zero
        print(f"learner: {exc}", flush=True)
    finally:
        executor.shutdown(timeout_sec=2.0)
        if spin_thread is not None:
            spin_thread.join(5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return outcome["code"]
