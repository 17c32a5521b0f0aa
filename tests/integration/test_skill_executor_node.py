"""The skill-execution node over real topics: sim bridge + classifier + skill executor processes.

One graph serves the module (a skill library learned in process from teaching demonstrations,
with HMMs, so the classifier can name the hole-search skill for "auto"). Every test resets the
episode first. What is asserted: goals are rejected when they should be; pair and auto goals
run to a result with the arm moved and at rest and the command stream silent afterwards (how
often the skills insert the peg is a figure of the skills, measured by ``peghole skills run
--runner graph``, not asserted here); cancel stops the arm; a force limit violation starts the stop within one
command period of the offending sample; a dead classifier or frozen sensor streams stop the arm.

Both the bridge and the skill executor run under SCHED_FIFO (realtime_priority 10, as
``peghole demos record`` runs the bridge), as on a real-time robot PC: this 2-core machine is
shared with other work, and the latency figures are about the node, not about the scheduler.
"""
from __future__ import annotations

import json
import math
import os
import signal
import threading
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from action_msgs.msg import GoalStatus  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from peghole_interfaces.action import ExecuteSkill  # noqa: E402
from peghole_interfaces.msg import Classification  # noqa: E402
from peghole_interfaces.srv import ResetEpisode  # noqa: E402
from peghole_learner.graph_rollout import in_executor  # noqa: E402

import rosharness  # noqa: E402
from teaching_library import DIRECTIONS_DEG, learn_teaching_library  # noqa: E402

START_RADIUS_M = 0.0075
COMMAND_PERIOD_S = 0.002


# ---------------------------------------------------------------------------- the graph
class Graph:
    def __init__(self, graph, library):
        self.graph = graph
        self.library = library
        rt = {"realtime_priority": 10}
        self.bridge = graph.start("sim_bridge", "sim_bridge", "sim_bridge.yaml",
                                  parameters={"camera_enabled": False, **rt})
        self.classifier = self.start_classifier()
        self.executor = self.start_executor()
        c = graph.client
        self.client = c
        self.tcp = c.collect(PoseStamped, "/tcp_pose_broadcaster/pose", depth=50, keep=3000)
        self.stops = c.collect(String, "/peghole/skill_executor/stop", depth=20, keep=200)
        self.diagnostics = c.collect(DiagnosticArray, "/diagnostics", depth=20, keep=200)
        self.classifications = c.collect(Classification, "/peghole/classification", depth=50, keep=500)
        self.reset_client = c.client(ResetEpisode, "/peghole/reset_episode", timeout=20.0)
        self.params_client = c.client(SetParameters, "/skill_executor/set_parameters", timeout=20.0)
        self.action = ActionClient(c.node, ExecuteSkill, "/peghole/execute_skill")
        assert self.action.wait_for_server(timeout_sec=20.0), "no /peghole/execute_skill action server"
        c.wait_for_publishers(self.tcp, timeout=10.0)
        c.wait_for_publishers("/forward_position_controller/commands", timeout=10.0)
        c.wait_for_publishers(self.stops, timeout=10.0)
        c.wait_for_publishers(self.classifications, timeout=15.0)
        self.tcp.wait_for(timeout=10.0, what="first TCP pose")

    def start_executor(self):
        return self.graph.start("skill_executor", "skill_executor", "skill_executor.yaml",
                                parameters={"library": str(self.library), "diagnostics_rate_hz": 4.0,
                                            "realtime_priority": 10,
                                            "stop_record_dir": str(self.graph.log_dir / "stops")})

    def start_classifier(self):
        return self.graph.start("classifier", "classifier", "classifier.yaml",
                                parameters={"library": str(self.library)})

    # ------------------------------------------------------------------ helpers
    def reset(self, direction_deg: float, seed: int = 11) -> None:
        request = ResetEpisode.Request(shape="rect", seed=seed, use_start_offset=True,
                                       start_azimuth=math.radians(direction_deg), start_radius=START_RADIUS_M)
        response = self.client.call(self.reset_client, request, timeout=10.0)
        assert response.success, response.message
        # Rejections are counted per test (one test's bad command must not fail every later one).
        self.rejected_before = int(self.status("sim_bridge")["commands_rejected"])
        done = time.time_ns()  # the reset completed before its response: later stamps are of the new episode
        self.tcp.wait_for(lambda m: _stamp_ns(m) > done, timeout=5.0, what="TCP pose after the reset")

    def set_parameters(self, **values) -> None:
        request = SetParameters.Request()
        for name, value in values.items():
            request.parameters.append(Parameter(name=name, value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))))
        response = self.client.call(self.params_client, request, timeout=10.0)
        assert all(r.successful for r in response.results), [r.reason for r in response.results]

    def send(self, skill_id: str, timeout: float = 10.0):
        """Send a goal; returns (goal handle, feedback list)."""
        feedback: list = []
        done = threading.Event()
        # Sent from the executor's thread: rclpy#1123 (a goal response can be lost otherwise).
        future = in_executor(self.client.executor, lambda: self.action.send_goal_async(
            ExecuteSkill.Goal(skill_id=skill_id), feedback_callback=lambda m: feedback.append(m.feedback)))
        future.add_done_callback(lambda _f: done.set())
        assert done.wait(timeout), f"no answer to goal {skill_id!r}"
        return future.result(), feedback

    def result(self, handle, timeout: float = 60.0, request=None):
        """Wait for the goal's result (``request``: a (future, event) from :meth:`request_result`)."""
        future, done = request or self.request_result(handle)
        assert done.wait(timeout), "no result"
        return future.result(), time.time_ns()

    def request_result(self, handle):
        done = threading.Event()
        future = in_executor(self.client.executor, handle.get_result_async)
        future.add_done_callback(lambda _f: done.set())
        return future, done

    def cancel(self, handle, timeout: float = 10.0):
        done = threading.Event()
        future = in_executor(self.client.executor, handle.cancel_goal_async)
        future.add_done_callback(lambda _f: done.set())
        assert done.wait(timeout), "no answer to the cancel"
        return future.result()

    def tcp_positions(self, since_ns: int) -> np.ndarray:
        msgs = [m for m in self.tcp.snapshot() if _stamp_ns(m) > since_ns]
        return np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in msgs])

    def wait_for_classification_after(self, since_ns: int, timeout: float = 5.0) -> None:
        self.classifications.wait_for(lambda m: _stamp_ns(m) > since_ns, timeout=timeout,
                                      what="a classification stamped after the goal")

    def stop_events(self, since_ns: int) -> list[dict]:
        out = []
        for msg in self.stops.snapshot():
            info = json.loads(msg.data)
            if info["first_stop_setpoint_wall"] * 1e9 > since_ns:
                out.append(info)
        return out

    def status(self, node: str, newer_than_ns: int | None = None, timeout: float = 5.0) -> dict:
        """Diagnostics values of "skill_executor" or "sim_bridge", stamped after ``newer_than_ns``."""
        after = time.time_ns() if newer_than_ns is None else newer_than_ns
        found = {}

        def match(msg):
            if _stamp_ns(msg) <= after:
                return False
            for s in msg.status:
                if s.name.startswith(node):
                    found.update({kv.key: kv.value for kv in s.values})
                    return True
            return False

        self.diagnostics.wait_for(match, timeout=timeout, what=f"{node} diagnostics")
        return found

    def assert_stream_silent(self) -> dict:
        """After a goal: the node publishes no more setpoints, the bridge receives none and holds
        (its watchdog took over), and every setpoint the node published reached the bridge.
        Returns the node's diagnostics, with "dropped" added."""
        time.sleep(0.25)  # > the bridge's 0.1 s command watchdog
        node1, bridge1 = self.status("skill_executor"), self.status("sim_bridge")
        time.sleep(0.3)
        node2, bridge2 = self.status("skill_executor"), self.status("sim_bridge")
        assert node1["state"] == node2["state"] == "idle"
        assert node2["setpoints"] == node1["setpoints"], "setpoints published after the goal ended"
        assert bridge2["commands_accepted"] == bridge1["commands_accepted"], "the bridge still gets commands"
        assert bridge2["mode"] == "hold", bridge2["mode"]
        assert int(bridge2["commands_rejected"]) == getattr(self, "rejected_before", 0), "the bridge rejected commands"
        node2["dropped"] = int(node2["setpoints"]) - int(bridge2["commands_accepted"])
        return node2

    def assert_at_rest_and_silent(self, result_ns: int) -> dict:
        """... and the TCP no longer moves."""
        status = self.assert_stream_silent()
        self.tcp.wait_for(lambda m: _stamp_ns(m) > result_ns + 600_000_000, timeout=10.0,
                          what="TCP poses 0.6 s after the goal ended")  # waited for: a loaded client lags
        positions = self.tcp_positions(result_ns + 300_000_000)
        assert len(positions) >= 20
        assert np.ptp(positions, axis=0).max() < 2e-4, "the TCP still moves after the goal ended"
        return status


    def aborted_by(self, code: str, wrapped, since_ns: int) -> list[dict]:
        """Assert the goal was aborted for ``code``; its stop events of that reason since ``since_ns``."""
        assert wrapped.status == GoalStatus.STATUS_ABORTED, wrapped.status
        assert wrapped.result.reason.startswith(code), wrapped.result.reason
        return [e for e in self.stop_events(since_ns) if e["reason"] == code]

    def stall_counters(self) -> dict:
        """Evidence of a stalled machine: the bridge's physics steps skipped behind real time, and
        the executor's command-thread wake-ups later than the stale-input limit while its process
        hardly ran (``stream_stalls``; measured on CI: a force-limit sample stamped 499 ms before
        it was taken, 0.6 ms before the stop, with the bridge and the test process on time).
        ``stream_busy_stalls`` (the process ran, its own work held the thread) is the node's
        fault and no evidence. A node that does not answer gives no reading (no evidence)."""
        found = {}
        for node, key, name in (("sim_bridge", "skipped_steps", "bridge_skipped_steps"),
                                ("skill_executor", "stream_stalls", "executor_stalls")):
            try:
                found[name] = self.status(node, timeout=5.0)[key]
            except (AssertionError, TimeoutError, KeyError):
                pass
        return found

    def unless_stalled(self, scenario, attempts: int = 3):
        """``scenario(attempt)``, run again only when it failed while the machine stalled."""
        return rosharness.run_unless_stalled(scenario, attempts=attempts, counters=self.stall_counters)


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.fixture(scope="module")
def graph(ros_graph_module, tmp_path_factory):
    library, _ = learn_teaching_library(tmp_path_factory.mktemp("library") / "lib")
    return Graph(ros_graph_module, library)


# ---------------------------------------------------------------------------- tests
# Every scenario runs under ``graph.unless_stalled``: it is run again (at most three times in all)
# only when it failed while the machine stalled (rosharness.run_unless_stalled says how that is
# known); any other failure fails the test at once.
def test_unknown_skills_and_a_second_goal_are_rejected_and_cancel_stops_the_arm(graph):
    handle, _ = graph.send("no_such_skill")
    assert not handle.accepted
    handle, _ = graph.send("pair:d999")
    assert not handle.accepted
    graph.unless_stalled(lambda _attempt: _cancel_stops_the_arm(graph))


def _cancel_stops_the_arm(graph):
    graph.reset(30)
    joint_states = graph.client.collect(JointState, "/joint_states", depth=500, keep=5000)
    graph.client.wait_for_publishers(joint_states, timeout=10.0)
    try:
        t0 = time.time_ns()
        handle, feedback = graph.send("pair:d030")
        assert handle.accepted
        second, _ = graph.send("auto")
        assert not second.accepted, "a second goal was accepted while one runs"
        # Cancel while the peg is moving down to the plate.
        joint_states.wait_for(lambda m: _stamp_ns(m) > t0 and np.abs(m.velocity).max() > 1e-3, timeout=10.0,
                              what="the arm moving")
        time.sleep(0.5)
        t_cancel = time.time_ns()
        response = graph.cancel(handle)
        assert len(response.goals_canceling) == 1
        wrapped, t_result = graph.result(handle)
        assert wrapped.status == GoalStatus.STATUS_CANCELED
        assert wrapped.result.reason.startswith("canceled") and not wrapped.result.success, wrapped.result.reason
        stop = [e for e in graph.stop_events(t0) if e["reason"] == "canceled"]
        assert stop, "no stop event for the cancel"
        # The ruckig stop: joint velocities reach ~0 within a short time of the cancel ... (judged on
        # the bridge's stamps up to 0.7 s after it, waited for: a loaded client delivers them late).
        joint_states.wait_for(lambda m: _stamp_ns(m) > t_cancel + 700_000_000, timeout=10.0,
                              what="joint states 0.7 s after the cancel")
        states = [m for m in joint_states.snapshot() if _stamp_ns(m) > t_cancel]
        at_rest = [_stamp_ns(m) for m in states if np.abs(m.velocity).max() < 1e-3]
        assert at_rest, (f"the joints never came to rest: {len(states)} joint states after the cancel, smallest "
                         f"max |velocity| {min((np.abs(m.velocity).max() for m in states), default=None)}")
        assert (at_rest[0] - t_cancel) * 1e-9 < 0.5
        later = [m for m in states if _stamp_ns(m) > at_rest[0] + 100_000_000]
        assert later and max(np.abs(m.velocity).max() for m in later) < 2e-3
        # ... and no command is published after the stop completed.
        graph.assert_at_rest_and_silent(t_result)
        assert feedback and {f.phase for f in feedback} <= {"approach", "search", "insert", "stopping"}
    finally:
        graph.client.stop_collecting(joint_states)


def test_force_limit_stops_within_one_command_period(graph):
    def scenario(_attempt):
        graph.reset(120)
        graph.set_parameters(max_force_n=5.0)  # first contact presses with 3-10 N: the limit trips
        try:
            t0 = time.time_ns()
            handle, _ = graph.send("pair:d120")
            assert handle.accepted
            wrapped, t_result = graph.result(handle, timeout=30.0)
        finally:
            graph.set_parameters(max_force_n=40.0)
        events = graph.aborted_by("force_limit", wrapped, t0)
        assert len(events) == 1
        event = events[0]
        assert event["force_n"] > 5.0
        # The flight recorder's figures of the ticks before the stop, and its file of them.
        recent = event["recent"]
        assert recent["ticks"] > 100 and recent["state"] in ("approach", "contact"), recent
        assert recent["force_n_before_ms"]["2"] is not None and recent["max_force_n"] >= event["force_n"] - 1e-2
        record = np.load(event["record"])
        assert record["t"].shape[0] > 100 and float(record["force"].max()) >= event["force_n"] - 1e-2
        assert json.loads(str(record["event"]))["reason"] == "force_limit"
        # From the offending sample (its stamp: when the sensor measured it) to the publication of the
        # first stopping setpoint, and from its arrival at the node.
        print(f"force-limit stop latency: {event['latency_from_stamp_ms']:.3f} ms from the sample's stamp, "
              f"{event['latency_from_receive_ms']:.3f} ms from its arrival (command period 2 ms)")
        # The node's own reaction: within one command period of the sample's arrival.
        assert event["latency_from_receive_ms"] < COMMAND_PERIOD_S * 1e3
        # Sensor to stop includes the middleware's delivery, which a loaded 2-core machine delays
        # (measured 0.6-0.8 ms when quiet, 20 ms with two busy workers beside the test): bounded by
        # the stale-input timeout, past which the node would stop for staleness anyway.
        assert event["latency_from_stamp_ms"] < 50.0
        graph.assert_at_rest_and_silent(t_result)

    graph.unless_stalled(scenario)


@pytest.mark.parametrize("mode", ["pair", "auto"])
@pytest.mark.parametrize("direction", DIRECTIONS_DEG)
def test_pair_and_auto_goals_run_to_a_result_and_leave_the_arm_at_rest(graph, direction, mode):
    tag = f"d{direction:03d}"

    def scenario(_attempt):
        graph.reset(direction, seed=20 + direction)
        start = graph.tcp_positions(time.time_ns() - 300_000_000)[-1]
        assert start[2] > 0.02  # the episode starts 30 mm above the plate
        t0 = time.time_ns()
        handle, feedback = graph.send(f"pair:{tag}" if mode == "pair" else "auto")
        assert handle.accepted
        wrapped, t_result = graph.result(handle, timeout=45.0)
        result = wrapped.result
        assert wrapped.status in (GoalStatus.STATUS_SUCCEEDED, GoalStatus.STATUS_ABORTED)
        # The arm moved: down to the plate at least (the approach), and more.
        positions = graph.tcp_positions(t0)
        assert start[2] - positions[:, 2].min() > 0.02, "the peg did not reach the plate"
        assert result.steps > 0 and feedback, f"{result.reason}; stop events: {graph.stop_events(t0)}"
        status = graph.assert_at_rest_and_silent(t_result)
        print(f"{mode} {tag}: {result.reason}, {result.steps} steps; stream {status['stream_rate_hz']} Hz, "
              f"jitter p99 {status['stream_jitter_ms_p99']} ms, max {status['stream_jitter_ms_max']} ms, "
              f"overruns {status['stream_overruns']}, dropped {status['dropped']}; {status['last_result']}")
        # The stream runs at the command rate, not some other rate: a sanity bound, not the figure
        # (`peghole bench graph` measures rate and jitter; this shared 2-core VM sees stalls of the
        # whole machine of up to ~0.1 s, measured 468.6 Hz over the last 1000 ticks once).
        assert float(status["stream_rate_hz"]) == pytest.approx(500.0, rel=0.2)
        if mode == "auto":  # the result names the hole search the classifier chose
            assert result.chosen_skill.startswith("hole_search_"), result.chosen_skill
            assert f"classifier chose {result.chosen_skill}" in status["last_result"]
        else:
            assert result.chosen_skill == ""
        assert result.reason and (result.success == (result.reason == "done")), result.reason

    graph.unless_stalled(scenario)


def test_killing_the_classifier_during_auto_leaves_the_arm_at_rest(graph):
    def scenario(_attempt):
        if not graph.classifier.alive():  # killed by a stalled attempt
            graph.classifier = graph.start_classifier()
            graph.wait_for_classification_after(time.time_ns(), timeout=20.0)
        graph.reset(210)
        # The classifier dies while the arm approaches the plate (30 mm at 8 mm/s: ~3.7 s): the
        # executor sees its stream go silent and stops before touching the part.
        graph.set_parameters(classification_timeout_s=1.0)
        try:
            t0 = time.time_ns()
            handle, _ = graph.send("auto")
            assert handle.accepted
            # Wait for a classification of this goal's time, so the kill is what silences the stream.
            graph.wait_for_classification_after(t0)
            os.killpg(graph.classifier.pid, signal.SIGKILL)  # a crash: no clean shutdown
            wrapped, t_result = graph.result(handle, timeout=30.0)
        finally:
            graph.set_parameters(classification_timeout_s=3.0)
        events = graph.aborted_by("no_classification", wrapped, t0)
        assert events and "before contact" in events[-1]["detail"], graph.stop_events(t0)
        graph.assert_at_rest_and_silent(t_result)
        # Stopped in the air: the TCP stayed above the plate (the episode starts 30 mm above it).
        assert graph.tcp_positions(t0)[:, 2].min() > 0.002

    graph.unless_stalled(scenario)
    graph.classifier = graph.start_classifier()  # for later tests


def test_frozen_sensor_streams_stop_the_command_stream(graph):
    def scenario(_attempt):
        graph.reset(300)
        t0 = time.time_ns()
        handle, _ = graph.send("pair:d300")
        assert handle.accepted
        time.sleep(1.0)  # lowering the peg
        t_freeze = time.time_ns()
        os.killpg(graph.bridge.pid, signal.SIGSTOP)  # the driver hangs: no joint state, no wrench
        try:
            wrapped, t_result = graph.result(handle, timeout=10.0)
            time.sleep(0.3)
            node1 = graph.status("skill_executor")
            time.sleep(0.3)
            node2 = graph.status("skill_executor")
            assert node1["state"] == "idle" and node2["setpoints"] == node1["setpoints"], "the stream did not stop"
        finally:
            os.killpg(graph.bridge.pid, signal.SIGCONT)
        reason = wrapped.result.reason
        assert wrapped.status == GoalStatus.STATUS_ABORTED
        assert reason.startswith(("stale_joint_states", "stale_wrench")), reason
        # Detected within the 100 ms timeout (+ a tick) of the last sample the node received, the
        # goal over soon after (a blind ruckig stop). Timed from that arrival (the middleware's
        # receive time), not from this process's SIGSTOP: samples already sent still arrive after
        # it, later on a loaded machine (CI measured 20 ms deliveries).
        event = [e for e in graph.stop_events(t0) if e["reason"].startswith("stale")][0]
        print(f"{event['reason']} stop: {event['latency_from_receive_ms']:.1f} ms after the last sample's arrival, "
              f"{(event['first_stop_setpoint_wall'] * 1e9 - t_freeze) * 1e-6:.1f} ms after the SIGSTOP")
        assert event["first_stop_setpoint_wall"] * 1e9 > t_freeze  # the freeze's stop, not an earlier one
        assert event["latency_from_receive_ms"] < (0.1 + 0.02) * 1e3, event
        assert (t_result - t_freeze) * 1e-9 < 1.5
        # The bridge runs again and holds the arm still (its watchdog: the stream stopped).
        resumed = time.time_ns()
        graph.tcp.wait_for(lambda m: _stamp_ns(m) > resumed + 500_000_000, timeout=5.0,
                           what="TCP poses 0.5 s after SIGCONT")  # waited for: a loaded client lags
        positions = graph.tcp_positions(resumed + 100_000_000)
        assert len(positions) >= 10 and np.ptp(positions, axis=0).max() < 5e-4

    # The freeze itself makes the bridge skip steps: only this process's own wake-ups tell a stall.
    rosharness.run_unless_stalled(scenario)


def test_sigint_during_a_goal_stops_the_arm_then_the_node_exits_cleanly(graph):
    def scenario(_attempt):
        if not graph.executor.alive():  # a stalled attempt ended it
            graph.executor = graph.start_executor()
            assert graph.action.wait_for_server(timeout_sec=20.0), "no /peghole/execute_skill action server"
        graph.reset(30)
        handle, _ = graph.send("pair:d030")
        assert handle.accepted
        pending = graph.request_result(handle)
        time.sleep(1.0)
        code = graph.executor.stop()  # SIGINT: the node stops the arm through ruckig, then exits
        wrapped, t_result = graph.result(handle, timeout=5.0, request=pending)
        assert code == 0
        assert wrapped.status == GoalStatus.STATUS_ABORTED and wrapped.result.reason.startswith("shutdown"), \
            wrapped.result.reason
        graph.tcp.wait_for(lambda m: _stamp_ns(m) > t_result + 400_000_000, timeout=5.0,
                           what="TCP poses 0.4 s after the result")  # waited for: a loaded client lags
        positions = graph.tcp_positions(t_result + 300_000_000)
        assert len(positions) >= 5 and np.ptp(positions, axis=0).max() < 2e-4

    graph.unless_stalled(scenario)
