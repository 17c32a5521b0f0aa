"""The skill-execution node: ExecuteSkill goals -> 500 Hz ruckig-smoothed joint setpoints.

Run it as ``skill_executor --ros-args --params-file config/skill_executor.yaml -p library:=LIB``
(``ros2 run peghole_dmp skill_executor ...`` on a full ROS 2 install). Thin: the goal logic is
:class:`peghole_dmp.skill_sequence.SkillSequence`, the real-time loop
:class:`peghole_dmp.command_stream.CommandStream`, the skills
:class:`peghole_dmp.execution.SkillExecutor`.

Interfaces:

- action server ``/peghole/execute_skill`` (peghole_interfaces/action/ExecuteSkill): goal
  skill_id = a skill of the library, ``"pair:<tag>"`` (hole_search_<tag> then
  peg_insertion_<tag>) or ``"auto"`` (approach, the classifier's hole-search skill at first
  contact, then the insertion of its tag); ``length`` (50 Hz samples, single skills only;
  0 = the skill's); the self-learning fields (``learned_skill_id``, weights, exploration,
  target, length, stop signals: :class:`~peghole_dmp.skill_sequence.LearningOverride`) run one
  stage with a learner's policy and return that stage's trace in the result. Rejected: unknown
  ids, learning arrays of the wrong size, a target override (not supported yet), a goal while
  another runs. Feedback at ``feedback_rate_hz`` (step, phase, wrench, reward_so_far = 0);
  result (success, steps = 50 Hz DMP samples executed, reason = "done" or "<code>: <detail>",
  codes in :class:`~peghole_dmp.skill_sequence.SequenceResult`);
- subscribes ``/joint_states`` (reordered by joint name), the wrench topic, and
  ``/peghole/classification``;
- publishes ``/forward_position_controller/commands`` (6 positions, joint order of
  ``joint_names``) only while a goal runs: between goals nothing, so the UR driver / sim
  bridge holds position when the stream stops;
- ``/peghole/skill_executor/stop`` (std_msgs/String, JSON): one message per stop the goal's
  executors began (the end of a stage, a cancel, a safety stop) with the reason, the stamp of
  the wrench sample seen on that tick, when the first stopping setpoint was published, the
  latency between them, and ``recent``: the flight recorder's figures of the last 0.5 s of
  ticks (:meth:`peghole_dmp.flight_recorder.FlightRecorder.summary`: tick gaps, blind ticks,
  input ages, the force before the stop); a safety stop also writes the last 2 s of ticks to
  an npz file (``record``) when ``stop_record_dir`` is set;
- ``/diagnostics``: command rate, jitter (lateness of the 500 Hz wake-ups), tick time,
  overruns, goals, input ages, the last result and stop latency;
- parameters: config/skill_executor.yaml; all but the topics, rates, library and priority
  (:data:`~peghole_dmp.executor_params.STARTUP_ONLY`) may be set at run time and apply from
  the next goal (e.g. a lower force limit, a shorter classification timeout).

Stops: a cancel is forwarded to the executor on the next tick (a ruckig stop); a wrench sample
over the force or moment limit wakes the command thread at once, so the stop's first setpoint
follows the sample's arrival within a fraction of a period; no joint state or wrench for longer
than its timeout (receive times) stops the arm on the tick that notices (every tick checks).

Threads: the command thread (absolute deadlines; with ``realtime_priority`` > 0 every thread
runs SCHED_FIFO), a SingleThreadedExecutor spinning in its own thread (callbacks, action
server), and the main thread waiting for SIGINT/SIGTERM (ordered shutdown, as the sim bridge:
no rclpy signal handlers). The GIL switch interval is lowered to 0.5 ms so that the command
thread gets the interpreter within that long of its wake-up.
"""
from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.exceptions import InvalidHandle
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from peghole_dmp.command_stream import CommandStream, apply_realtime_priority
from peghole_dmp.direct_intake import NeverExecuted
from peghole_dmp.flight_recorder import FlightRecorder
from peghole_dmp.executor_params import EXECUTION_PREFIX, PARAMETERS, STARTUP_ONLY, settings_from_parameters
from peghole_dmp.skill_library import LibraryReadError, index_stamp, load_skill_library
from peghole_dmp.skill_sequence import Classification as ClassificationData
from peghole_dmp.skill_sequence import NORMAL_END_CODES, GoalError, LearningOverride, SkillSequence, plan_goal
from peghole_interfaces.action import ExecuteSkill
from peghole_interfaces.msg import Classification

ACTION_NAME = "/peghole/execute_skill"
STOP_TOPIC = "/peghole/skill_executor/stop"
#: Queue depth of the 500 Hz inputs (ros2.md: a depth of 10 loses messages).
HIGH_RATE_DEPTH = 100
#: CPython's GIL hand-over interval while this node runs (default 5 ms).
SWITCH_INTERVAL_S = 0.0005
#: How long a new goal waits for joint states and a wrench received after it before its first
#: setpoint (s). Why longer than the stale-input timeouts: an episode reset pauses the bridge's
#: streams (measured: the wrench 335 ms old at the first goal after bring-up, which aborted it
#: with 0 steps), and before the first setpoint nothing moves. Once running, the timeouts apply.
START_INPUT_WAIT_S = 1.0


def _stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class _Run:
    """One accepted goal while it executes."""

    def __init__(self, goal_handle, skill_id: str, sequence: SkillSequence):
        self.goal_handle = goal_handle
        self.skill_id = skill_id
        self.sequence = sequence
        limits = sequence.settings.config.safety
        self.max_force_sq = limits.max_force ** 2
        self.max_moment_sq = limits.max_moment ** 2
        self.future = Future()
        self.start_mono = time.monotonic()
        self.done = False
        self.started_wall = time.time()
        self.urgent_sent = False
        self.stops: list[dict] = []  # stop events with their publish times (command thread appends)
        self.stops_reported = 0
        self.recorder = FlightRecorder(1000)  # the last 2 s of ticks, for a stop's post-mortem
        self.blind_seen = 0


class _ResultReportingActionServer(ActionServer):
    """rclpy's ActionServer that counts the results it has sent to clients that asked for them.

    rclpy sends a goal's result from a task that it queues only after the execute callback has
    returned. A node shutting down right after its last goal ended could stop its executor before
    that task ran, and the client would never learn how the goal ended (seen under load, in CI).
    The shutdown waits on :meth:`wait_results_sent` instead. ``_send_result_response`` is rclpy's
    own (private) hook; it is only extended here.
    """

    def __init__(self, *args, **kwargs):
        self._results_sent = 0
        self._results_cond = threading.Condition()
        super().__init__(*args, **kwargs)

    @property
    def results_sent(self) -> int:
        with self._results_cond:
            return self._results_sent

    def _send_result_response(self, request_header, future):
        try:
            super()._send_result_response(request_header, future)
        finally:
            with self._results_cond:
                self._results_sent += 1
                self._results_cond.notify_all()

    def wait_results_sent(self, more_than: int, timeout: float) -> bool:
        """Wait until more than ``more_than`` results were sent; False after ``timeout`` s."""
        with self._results_cond:
            return self._results_cond.wait_for(lambda: self._results_sent > more_than, timeout)


def _unused(_msg) -> None:  # pragma: no cover - the executor never runs these subscriptions
    pass


class _Inputs:
    """Takes /joint_states and the wrench on the command thread, straight from their rcl queues.

    The executor's per-message overhead in Python is about 0.3 ms (30 % of a core at 1000
    messages/s, measured); taking the messages directly costs about a fifth of that, and lets the
    command thread wait on the wrench subscription itself: a sample over the force or moment
    limit is seen as it arrives and asks for an urgent tick. Each sample's age comes from the
    middleware's receive timestamp, so messages that waited in the queue (between goals) are not
    mistaken for fresh ones.
    """

    def __init__(self, node: "SkillExecutorNode"):
        self.node = node
        self.js_sub = node.sub_joint_states
        self.w_sub = node.sub_wrench
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
        self._index: tuple | None = None  # (names tuple, index list)

    def _age_to_monotonic(self, info: dict, mono_now: float, wall_now_ns: int) -> float:
        received = info.get("received_timestamp") or 0
        if received <= 0:
            return mono_now
        return mono_now - max(0.0, (wall_now_ns - received) * 1e-9)

    def wait(self, timeout_s: float) -> bool:
        """Block until a wrench arrives or ``timeout_s`` passes; take the inputs; True: tick now."""
        ws = self._wait_set
        try:
            with self.w_sub.handle:
                ws.clear_entities()
                ws.add_subscription(self.w_sub.handle)
                ws.wait(max(0, int(timeout_s * 1e9)))
        except InvalidHandle:
            return False
        return self.drain()

    def drain(self) -> bool:
        """Take every queued joint state and wrench (stopping at a wrench over a limit, which
        becomes the latest); True when that wrench needs an urgent tick."""
        node = self.node
        urgent = False
        try:
            mono_now, wall_now = time.monotonic(), time.time_ns()
            with self.js_sub.handle:
                while True:
                    taken = self.js_sub.handle.take_message(JointState, False)
                    if taken is None:
                        break
                    msg, info = taken
                    names = tuple(msg.name)
                    cached = self._index
                    if cached is None or cached[0] != names:
                        try:
                            cached = (names, [names.index(n) for n in node.joint_names])
                        except ValueError:
                            node._counters["joint_states_ignored"] += 1
                            continue
                        self._index = cached
                    position = msg.position
                    if len(position) != len(names):
                        node._counters["joint_states_ignored"] += 1
                        continue
                    node._js = (self._age_to_monotonic(info, mono_now, wall_now),
                                np.array([position[i] for i in cached[1]], dtype=float))
                    node._counters["joint_states"] += 1
            with self.w_sub.handle:
                while True:
                    taken = self.w_sub.handle.take_message(WrenchStamped, False)
                    if taken is None:
                        break
                    msg, info = taken
                    f, m = msg.wrench.force, msg.wrench.torque
                    w = np.array((f.x, f.y, f.z, m.x, m.y, m.z), dtype=float)
                    recv = self._age_to_monotonic(info, mono_now, wall_now)
                    recv_wall = (info.get("received_timestamp") or wall_now) * 1e-9
                    node._ws = (recv, recv_wall, _stamp_s(msg.header.stamp), w)
                    node._counters["wrenches"] += 1
                    run = node._run
                    if run is not None and not run.urgent_sent:
                        force_sq = f.x * f.x + f.y * f.y + f.z * f.z
                        moment_sq = m.x * m.x + m.y * m.y + m.z * m.z
                        if not (force_sq <= run.max_force_sq and moment_sq <= run.max_moment_sq):  # NaN too
                            run.urgent_sent = True
                            urgent = True
                            break  # this sample is the one the stop must see
        except InvalidHandle:  # shutting down
            return False
        return urgent


class SkillExecutorNode(Node):
    """Action server + command stream (see the module docstring)."""

    def __init__(self):
        # Overrides not in PARAMETERS are declared as given: the execution.<field> settings.
        super().__init__("skill_executor", automatically_declare_parameters_from_overrides=True)
        for name, (default, description) in PARAMETERS.items():
            if not self.has_parameter(name):
                self.declare_parameter(name, default, ParameterDescriptor(description=description))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        names = self.list_parameters([], 0).names
        builtin = {"use_sim_time", "start_type_description_service"}  # rclpy's own
        unknown = sorted(n for n in names if n not in PARAMETERS and n not in builtin
                         and not n.startswith((EXECUTION_PREFIX, "qos_overrides.")))
        if unknown:
            raise ValueError(f"unknown parameters {unknown}; see config/skill_executor.yaml")
        p.update({n: self.get_parameter(n).value for n in names if n.startswith(EXECUTION_PREFIX)})
        self.params = p
        self.settings = settings_from_parameters(p)
        self.joint_names = [str(n) for n in p["joint_names"]]
        if len(self.joint_names) != 6:
            raise ValueError(f"joint_names must name 6 joints, got {self.joint_names!r}")
        limits = self.settings.config.safety
        self.library = None
        self.library_error = ""
        if p["library"]:
            self.library = load_skill_library(p["library"])  # a bad library at start is fatal
        else:
            self.library_error = "no library parameter: every goal is rejected"
            self.get_logger().warning(self.library_error)

        # Latest inputs, each one tuple assigned at once (read by the command thread).
        self._js: tuple | None = None  # (receive monotonic s, q ndarray)
        self._ws: tuple | None = None  # (receive monotonic s, receive wall s, stamp s, wrench ndarray)
        self._classification: ClassificationData | None = None
        self._js_index: tuple | None = None  # (names tuple, index list)
        self._counters = {"joint_states": 0, "joint_states_ignored": 0, "wrenches": 0, "classifications": 0,
                          "goals_accepted": 0, "goals_rejected": 0, "succeeded": 0, "aborted": 0, "canceled": 0,
                          "setpoints": 0, "stream_errors": 0, "library_reloads": 0}
        self._busy = False
        self._accepted = None  # (plan, library) of the goal accepted and not yet executing
        self._run: _Run | None = None
        self._last_result = ""
        self._last_rejection = ""
        self._last_stop: dict | None = None

        high = QoSProfile(depth=HIGH_RATE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                          history=HistoryPolicy.KEEP_LAST)
        self.pub_command = self.create_publisher(Float64MultiArray, p["command_topic"], high)
        self.pub_stop = self.create_publisher(String, STOP_TOPIC, 10)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # The 500 Hz inputs are taken on the command thread (see _Inputs), not by the executor.
        direct = NeverExecuted()  # taken by _Inputs
        self.sub_joint_states = self.create_subscription(JointState, p["joint_states_topic"], _unused, high,
                                                         callback_group=direct)
        self.sub_wrench = self.create_subscription(WrenchStamped, p["wrench_topic"], _unused, high,
                                                   callback_group=direct)
        self.inputs = _Inputs(self)
        self.create_subscription(Classification, p["classification_topic"], self._on_classification, 50)
        self._events = self.create_guard_condition(self._on_run_event)
        # A command-thread wake-up later than the stale-input limit is a stall (see CommandStream).
        self.stream = CommandStream(self.settings.config.command_period, self._tick, self._on_stream_error,
                                    wait=self.inputs.wait, on_idle=self.inputs.drain,
                                    stall_s=max(min(limits.wrench_timeout, limits.joint_state_timeout),
                                                5.0 * self.settings.config.command_period))
        self.action_server = _ResultReportingActionServer(
            self, ExecuteSkill, ACTION_NAME, execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_timer(1.0 / float(p["feedback_rate_hz"]), self._publish_feedback)
        self.create_timer(1.0 / float(p["diagnostics_rate_hz"]), self._publish_diagnostics)
        n = len(self.library.skills) if self.library is not None else 0
        self.get_logger().info(
            f"skill executor ready: {n} skills from {p['library'] or '(none)'}, commands at "
            f"{p['command_rate_hz']:g} Hz on {p['command_topic']}, force limit {limits.max_force:g} N, "
            f"input timeouts {limits.wrench_timeout * 1e3:.0f}/{limits.joint_state_timeout * 1e3:.0f} ms, "
            + self._outline_summary())

    def _outline_summary(self) -> str:
        """The start-up line's account of what the peg's outline (peg_outline_mm) changes."""
        s = self.settings
        if s.peg_outline is None:
            return "hole search tilts only (no peg_outline_mm)"
        align = s.config.corner_align_deg
        turn = (f", insertion turns toward the vertex in the hole ({align:g} deg or more off)" if align > 0
                else ", insertion not turned (execution.corner_align_deg 0)")
        return f"hole search slides with a {len(s.peg_outline)}-vertex peg outline" + turn

    # ------------------------------------------------------------------ parameters at run time
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """Execution and safety settings may change at run time; they apply from the next goal."""
        changes = {p.name: p.value for p in parameters}
        fixed = sorted(set(changes) & STARTUP_ONLY)
        if fixed:
            return SetParametersResult(successful=False,
                                       reason=f"{', '.join(fixed)} apply at start only: restart the node")
        try:
            settings = settings_from_parameters({**self.params, **changes})
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.params.update(changes)
        self.settings = settings
        self.get_logger().info("parameters set (from the next goal on): "
                               + ", ".join(f"{k}={v}" for k, v in changes.items()))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs
    def _on_classification(self, msg: Classification) -> None:
        self._classification = ClassificationData(_stamp_s(msg.header.stamp), msg.best_skill_id,
                                                  tuple(msg.skill_ids), tuple(msg.log_likelihoods))
        self._counters["classifications"] += 1

    # ------------------------------------------------------------------ the command thread
    def _tick(self, now_ns: int) -> bool:
        run = self._run
        if run is None or run.done:
            return False
        seq = run.sequence
        self.inputs.drain()
        js, ws = self._js, self._ws
        t = now_ns * 1e-9
        if seq.ticks == 0 and not seq.done and (js is None or ws is None or js[0] < run.start_mono
                                                or ws[0] < run.start_mono):
            # The first setpoint comes from inputs received after the goal: a joint state from
            # before an episode reset would make it a jump. Wait for them (a tick or two at
            # 500 Hz, up to START_INPUT_WAIT_S: nothing is commanded yet, so waiting is safe);
            # after that the sequence's first tick reports them stale.
            limits = seq.settings.config.safety
            if t - run.start_mono <= max(limits.joint_state_timeout, limits.wrench_timeout, START_INPUT_WAIT_S):
                return True
        if js is None or ws is None:
            q, q_recv = np.full(6, np.nan), None
            w, w_recv, w_wall, w_stamp = np.full(6, np.nan), None, None, None
        else:
            q_recv, q = js
            w_recv, w_wall, w_stamp, w = ws
        stops_before = seq.stop_event
        state = self._executor_state(seq)  # before the tick: what the stop interrupted
        out = seq.tick(t, q, w, q_recv, w_recv, w_stamp)
        self._record(run, t, q, q_recv, w, w_recv, w_wall, w_stamp, out, state)
        if out is not None:
            msg = Float64MultiArray()
            msg.data = out[0].tolist()
            self.pub_command.publish(msg)
            self._counters["setpoints"] += 1
            event = seq.stop_event
            if event is not None and event is not stops_before and event.tick == seq.ticks:
                published = time.time()
                run.stops.append({"event": event, "published_wall": published, "wrench_receive_wall": w_wall,
                                  "tick_t": t})
                self._events.trigger()
        if seq.done:
            run.done = True
            self._events.trigger()
            return False
        return True

    @staticmethod
    def _executor_state(seq: SkillSequence) -> str:
        ex = seq.executor
        if ex is None:
            return "none"
        if ex.state == "approach" and ex.contact_time is not None:
            return "contact"
        return ex.state

    @staticmethod
    def _record(run: _Run, t, q, q_recv, w, w_recv, w_wall, w_stamp, out, state: str) -> None:
        seq = run.sequence
        blind = seq.blind_ticks
        delivery = None if w_wall is None or w_stamp is None else w_wall - w_stamp
        run.recorder.record(t, q, q_recv, w, w_recv, delivery, None if out is None else out[0],
                            blind > run.blind_seen, state)
        run.blind_seen = blind

    def _on_stream_error(self, text: str) -> None:
        self._counters["stream_errors"] += 1
        self.get_logger().error(f"command thread error, stream stopped (the arm holds):\n{text}")
        run = self._run
        if run is not None:
            run.sequence.request_stop("internal_error", text.strip().splitlines()[-1])
            run.done = True
            self._events.trigger()

    # ------------------------------------------------------------------ action server
    def _reload_library_if_changed(self) -> None:
        root = self.params["library"]
        if not root or (self.library is not None and index_stamp(root) == self.library.stamp):
            return
        try:
            self.library = load_skill_library(root)
            self.library_error = ""
            self._counters["library_reloads"] += 1
            self.get_logger().info(f"library reloaded: version {self.library.version}, {len(self.library.skills)} skills")
        except LibraryReadError as exc:
            self.library_error = str(exc)
            self.get_logger().error(f"library reload failed, keeping the previous version: {exc}")

    def _reject(self, why: str) -> GoalResponse:
        self._counters["goals_rejected"] += 1
        self._last_rejection = why
        self.get_logger().warning(f"goal rejected: {why}")
        return GoalResponse.REJECT

    def _on_goal(self, goal: ExecuteSkill.Goal) -> GoalResponse:
        if self._busy:
            return self._reject(f"{goal.skill_id!r}: another goal is running")
        if goal.use_target_override:
            return self._reject(f"{goal.skill_id!r}: target override is not supported yet")
        self._reload_library_if_changed()
        if self.library is None:
            return self._reject(f"{goal.skill_id!r}: no skill library ({self.library_error})")
        try:
            plan = plan_goal(goal.skill_id, self.library, int(goal.length), learning_override(goal, self.library))
        except GoalError as exc:
            return self._reject(str(exc))
        self._busy = True
        self._accepted = (plan, self.library)
        self._counters["goals_accepted"] += 1
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        run = self._run
        if run is not None and run.goal_handle is goal_handle:
            run.sequence.request_stop("canceled", "goal canceled by the client")
        return CancelResponse.ACCEPT

    async def _execute(self, goal_handle):
        goal = goal_handle.request
        result = ExecuteSkill.Result()
        run = None
        try:
            plan, library = self._accepted
            self._accepted = None
            sequence = SkillSequence(plan, library, self.settings, lambda: self._classification)
            run = _Run(goal_handle, goal.skill_id, sequence)
            if goal_handle.is_cancel_requested:
                sequence.request_stop("canceled", "goal canceled before it started")
            self._run = run
            self.get_logger().info(f"executing {goal.skill_id!r}: {plan.mode} {', '.join(plan.skill_ids)}")
            self.stream.activate()
            outcome = await run.future
        except Exception as exc:  # noqa: BLE001 - a bug here must still end the goal
            self.get_logger().error(f"goal {goal.skill_id!r} failed: {exc!r}")
            if run is not None:
                run.sequence.request_stop("internal_error", repr(exc))
            self._run = None
            self._busy = False
            result.reason = f"internal_error: {exc!r}"
            goal_handle.abort()
            self._counters["aborted"] += 1
            return result
        self._report_stops(run)
        self._run = None
        self._busy = False
        result.success = bool(outcome.success)
        result.steps = int(outcome.steps)
        fill_learning_trace(result, plan, outcome, library)
        result.reason = "done" if outcome.success else f"{outcome.reason}: {outcome.detail}"
        result.chosen_skill = outcome.chosen_skill or ""
        chosen = f" (classifier chose {outcome.chosen_skill})" if outcome.chosen_skill else ""
        self._last_result = f"{goal.skill_id}: {result.reason}{chosen}"
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
            self._counters["canceled"] += 1
        elif outcome.success:
            goal_handle.succeed()
            self._counters["succeeded"] += 1
        else:
            goal_handle.abort()
            self._counters["aborted"] += 1
        blind = run.sequence.blind_ticks
        blind = f"; stood still on {blind} ticks without fresh inputs" if blind else ""
        self.get_logger().info(f"goal {goal.skill_id!r} ended: {result.reason}, {result.steps} steps{chosen}{blind}")
        return result

    def stop_running_goal(self, reason: str, timeout: float = 3.0) -> bool:
        """Stop a goal in progress through ruckig and wait until the arm is at rest (shutdown).

        Returns True when no goal was running or it ended within ``timeout``. A client that asked
        for the goal's result is sent it before this returns (waited for at most 1 s more: a
        client that did not ask gets nothing, and the node must not hang for it).
        """
        run = self._run
        if run is None:
            return True
        sent_before = self.action_server.results_sent  # the goal has not ended: its result not sent
        run.sequence.request_stop("shutdown", reason)
        deadline = time.monotonic() + timeout
        while not run.done and time.monotonic() < deadline and self.stream.active:
            time.sleep(0.01)
        # Let the executor send the goal's result (the action server still spins).
        while self._run is run and time.monotonic() < deadline:
            time.sleep(0.01)
        if run.done and not self.action_server.wait_results_sent(sent_before, timeout=1.0):
            self.get_logger().info("no client asked for the stopped goal's result within 1 s")
        return run.done

    def _on_run_event(self) -> None:
        """Guard condition (executor thread): stops to report, the end of the run."""
        run = self._run
        if run is None:
            return
        self._report_stops(run)
        if run.done and not run.future.done():
            run.future.set_result(run.sequence.result())

    def _report_stops(self, run: _Run) -> None:
        while run.stops_reported < len(run.stops):
            entry = run.stops[run.stops_reported]
            run.stops_reported += 1
            event = entry["event"]
            stamp = event.sensor_stamp
            published = entry["published_wall"]
            received = entry["wrench_receive_wall"]
            info = {
                "goal": run.skill_id, "stage": event.stage, "reason": event.code, "detail": event.detail,
                "wrench_stamp": stamp, "wrench_receive_wall": received, "first_stop_setpoint_wall": published,
                "latency_from_stamp_ms": None if stamp is None else round((published - stamp) * 1e3, 3),
                "latency_from_receive_ms": None if received is None else round((published - received) * 1e3, 3),
                "force_n": round(float(np.linalg.norm(event.wrench[:3])), 3)
                if np.all(np.isfinite(event.wrench)) else None,
                "command_period_ms": self.settings.config.command_period * 1e3,
                "recent": run.recorder.summary(entry["tick_t"]),
            }
            if event.code not in NORMAL_END_CODES:
                info["record"] = self._write_stop_record(run, info)
            self._last_stop = info
            self.pub_stop.publish(String(data=json.dumps(info)))

    def _write_stop_record(self, run: _Run, info: dict) -> str | None:
        """The flight recorder's rows of a safety stop, as npz in ``stop_record_dir`` (its path),
        or None when that is off. A failure to write is logged, never raised: the stop stands."""
        directory = self.params["stop_record_dir"]
        if not directory:
            return None
        path = Path(directory) / (f"stop_{time.strftime('%Y%m%d-%H%M%S', time.gmtime(run.started_wall))}"
                                  f"_{run.stops_reported:02d}_{info['reason']}.npz")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, event=np.array(json.dumps(info)), **run.recorder.snapshot())
        except OSError as exc:
            self.get_logger().error(f"could not write the stop record {path}: {exc}")
            return None
        return str(path)

    def _publish_feedback(self) -> None:
        run = self._run
        if run is None or run.done:
            return
        feedback = ExecuteSkill.Feedback()
        feedback.step = int(run.sequence.steps)
        feedback.phase = run.sequence.phase
        ws = self._ws
        if ws is not None:
            w = ws[3]
            f, m = feedback.wrench.force, feedback.wrench.torque
            f.x, f.y, f.z, m.x, m.y, m.z = (float(v) for v in w)
        feedback.reward_so_far = 0.0
        try:
            run.goal_handle.publish_feedback(feedback)
        except Exception as exc:  # noqa: BLE001 - the goal ended meanwhile
            self.get_logger().debug(f"feedback not sent: {exc}")

    # ------------------------------------------------------------------ diagnostics
    def status(self) -> dict:
        now = time.monotonic()
        js, ws, c = self._js, self._ws, self._classification
        run = self._run
        status = {f"stream_{k}": v for k, v in self.stream.stats().items()}
        status.update(self._counters)
        status.update(
            state="running" if run is not None else "idle",
            goal=run.skill_id if run is not None else "",
            phase=run.sequence.phase if run is not None else "",
            joint_state_age_s=round(now - js[0], 4) if js else "never",
            wrench_age_s=round(now - ws[0], 4) if ws else "never",
            classification_age_s=round(time.time() - c.stamp, 3) if c else "never",
            library=self.params["library"], library_version=self.library.version if self.library else -1,
            skills=len(self.library.skills) if self.library else 0, library_error=self.library_error,
            last_result=self._last_result, last_rejection=self._last_rejection,
            last_stop_reason=self._last_stop["reason"] if self._last_stop else "",
            last_stop_latency_ms=self._last_stop["latency_from_stamp_ms"] if self._last_stop else "",
        )
        return status

    def _publish_diagnostics(self) -> None:
        status = self.status()
        entry = DiagnosticStatus(name="skill_executor: command stream", hardware_id="peghole_dmp")
        if status["stream_errors"] or status["library_error"] and self.library is None:
            entry.level = DiagnosticStatus.ERROR
            entry.message = "command thread error" if status["stream_errors"] else status["library_error"]
        elif status["stream_overruns"]:
            entry.level, entry.message = DiagnosticStatus.WARN, f"{status['stream_overruns']} overruns"
        else:
            entry.level = DiagnosticStatus.OK
            entry.message = f"executing {status['goal']}" if status["state"] == "running" else "idle"
        entry.values = [KeyValue(key=k, value=str(v)) for k, v in status.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [entry]
        self.pub_diag.publish(msg)


def learning_override(goal, library) -> LearningOverride | None:
    """The goal's self-learning fields as a LearningOverride (None without learned_skill_id);
    flat arrays are reshaped to the skill's DMP, wrong sizes raise GoalError."""
    skill_id = (goal.learned_skill_id or "").strip()
    if not skill_id:
        return None
    if skill_id not in library:
        raise GoalError(f"learned_skill_id {skill_id!r} is not in the library")
    shape = tuple(np.shape(library[skill_id].dmp.weights_))
    n = int(np.prod(shape))

    def flat(name, values, sizes):
        values = np.asarray(values, dtype=float)
        if values.size == 0:
            return None
        for size, target_shape in sizes:
            if values.size == size:
                return values.reshape(target_shape)
        raise GoalError(f"{name} of {skill_id}: {values.size} values, expected "
                        + " or ".join(str(size) for size, _ in sizes))

    length = int(goal.learned_length) or None
    per_step = (length or library[skill_id].length,) + shape
    return LearningOverride(
        skill_id=skill_id, weights=flat("weights", goal.weights, [(n, shape)]),
        exploration=flat("exploration", goal.exploration, [(n, shape), (int(np.prod(per_step)), per_step)]),
        target=flat("learned_target", goal.learned_target, [(shape[0], (shape[0],))]), length=length,
        stop_at_target=bool(goal.stop_at_target),
        stop_tolerance=float(goal.stop_tolerance) if goal.stop_tolerance > 0.0 else 1e-3,
        stop_depth=float(goal.stop_depth_m))


def fill_learning_trace(result, plan, outcome, library) -> None:
    """Copy the learned stage's trace (DMP set-points, phase, Table 1 state, wrench and measured
    DMP state per row) into an ExecuteSkill result; heights always (NaN when unknown)."""
    nan = float("nan")
    result.surface_height = nan if outcome.surface_height is None else float(outcome.surface_height)
    result.final_tcp_z = nan if outcome.final_tcp_z is None else float(outcome.final_tcp_z)
    if plan.learning is None:
        return
    learned_type = library[plan.learning.skill_id].skill_type  # stages are named by skill type
    stage_result = next((r for stage, r in outcome.stages if stage == learned_type), None)
    if stage_result is None:
        return
    result.learned_status = str(stage_result.status)
    rollout, log = stage_result.rollout, stage_result.log
    if rollout is not None:
        result.learned_dims = int(rollout.positions.shape[1])
        result.learned_n_weights = int(rollout.activations.shape[1])
        result.learned_positions = np.asarray(rollout.positions, dtype=float).ravel().tolist()
        result.learned_phase = np.asarray(rollout.phase, dtype=float).ravel().tolist()
    if log is not None and log.n_samples > 0:
        rl = np.asarray(log.rl_state, dtype=float)
        result.learned_rl_dims = int(rl.shape[1])
        result.learned_rl_state = rl.ravel().tolist()
        result.learned_dmp_index = np.asarray(log.dmp_index, dtype=np.int32).ravel().tolist()
        result.learned_wrench = np.asarray(log.wrench, dtype=float).ravel().tolist()
        result.learned_measured = np.asarray(log.dmp_measured, dtype=float).ravel().tolist()


def main(args: list[str] | None = None) -> int:
    """Entry point of the ``skill_executor`` console script.

    SIGINT/SIGTERM only set an event; the main thread then stops the command thread (a goal in
    progress ends there: nothing more is published and the driver holds), the executor and
    rclpy, in that order (as the sim bridge and the classifier).
    """
    stop = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    executor = SingleThreadedExecutor()
    node: SkillExecutorNode | None = None
    spin_thread: threading.Thread | None = None
    code = 0

    def spin():
        try:
            executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass
        finally:
            stop.set()

    try:
        node = SkillExecutorNode()
        executor.add_node(node)
        node.stream.start()
        spin_thread = threading.Thread(target=spin, name="executor", daemon=True)
        spin_thread.start()
        priority = int(node.params["realtime_priority"])
        if priority > 0:
            why_not = apply_realtime_priority(priority)
            if why_not:
                node.get_logger().warning(why_not)
            else:
                node.get_logger().info(f"threads run under SCHED_FIFO priority {priority}")
        while not stop.wait(0.2):
            pass
    except Exception as exc:  # bad parameters, a bad library: say why, exit non-zero
        print(f"skill_executor: {exc}", flush=True)
        code = 1
    finally:
        if node is not None:
            if node._run is not None:
                node.get_logger().warning(f"shutting down during goal {node._run.skill_id!r}: stopping the arm first")
                if not node.stop_running_goal("node shutting down"):
                    node.get_logger().error("the stop did not complete in time; the command stream ends anyway")
            node.stream.shutdown(2.0)
        executor.shutdown(timeout_sec=2.0)
        if spin_thread is not None:
            spin_thread.join(5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
