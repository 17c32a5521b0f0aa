"""Harness for topic-based integration tests: real node processes, isolated and always torn down.

What it guarantees (and the fixtures in tests/conftest.py build on):

- every ROS process (the ones started here and the test's own client node) runs with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (discovery on loopback only) and on a
  ``ROS_DOMAIN_ID`` leased for the test alone: :func:`lease_domain_id` takes an exclusive lock
  file under /tmp, so parallel pytest runs (of anyone on this machine) never share a domain;
- node processes are the real console scripts in ``.venv/bin`` with their parameter files, each
  under ``timeout -k`` and in a process group of its own (:class:`NodeProcess`);
- readiness is waited for by matching (publisher/subscriber counts, ``wait_for_service``) with
  timeouts of at least 5 s, never by fixed sleeps;
- teardown goes by PID: SIGINT, then SIGTERM, then SIGKILL (to the group), each with a timeout;
  it asserts no process of the group is left, then removes Fast DDS shared-memory files of
  processes that are gone and checks that none of those created during the test is a zombie.

The test-side :class:`RosTestClient` owns an rclpy context of its own (on the leased domain),
spins a SingleThreadedExecutor in a thread (ros2.md: the other executors broke) and offers
publish / collect / wait / call helpers.
"""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any, Callable

from peghole_sim_bridge.ros_processes import (  # noqa: F401  (re-exported for tests)
    CONFIG_DIR,
    DOMAIN_RANGE,
    REPO_ROOT,
    VENV_BIN,
    DomainLease,
    NodeProcess,
    clean_fastdds_shm,
    fastdds_shm_files,
    lease_domain_id,
    ros_environment,
    start_node,
    zombie_shm_files,
)

#: Minimum timeout for anything that waits on discovery (ros2.md: up to 2.7 s measured).
MIN_DISCOVERY_TIMEOUT_S = 5.0

# Everything this process does with ROS stays on loopback, whoever imports the harness first.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)


# ---------------------------------------------------------------------------- machine stalls
class StallWatch:
    """Notices the whole machine stalling while a scenario runs.

    A thread of this process sleeps ``poll_s`` at a time and keeps the longest wake-up delay
    (``worst_s``). CI machines stall now and then for about a third of a second (measured: the
    sim bridge "fell 334.6 ms behind real time", the executor stopped on a 334.9 ms old joint
    state): the real-time premise of a scenario on the simulated cell did not hold then, and
    a safety stop for stale input is the right answer, not a failure of what is tested.
    """

    def __init__(self, poll_s: float = 0.005):
        self.poll_s = poll_s
        self.worst_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall-watch", daemon=True)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.poll_s):
            now = time.monotonic()
            self.worst_s = max(self.worst_s, now - last - self.poll_s)
            last = now

    def __enter__(self) -> "StallWatch":
        self._thread.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self._stop.set()
        self._thread.join(1.0)


def run_unless_stalled(scenario: Callable[[int], Any], *, attempts: int = 3, stall_s: float = 0.1,
                       counters: Callable[[], dict] | None = None) -> Any:
    """Run ``scenario(attempt)``; run it again (up to ``attempts`` times) only if it failed
    while the machine stalled.

    A stall is evidence, not a guess: a wake-up of :class:`StallWatch` later than ``stall_s``
    (the nodes' stale-input limit is 0.1 s), or a change of a value ``counters()`` returns both
    before and after the attempt (the sim bridge's ``skipped_steps``: physics that fell behind
    real time; the skill executor's ``stream_stalls``: its command thread woke more than 0.1 s
    late while its process hardly ran); counters that cannot be read are no evidence. A failure
    with no stall is raised at once, as is the last attempt's whatever happened (with the
    earlier failures as notes).
    """
    earlier: list[str] = []
    for attempt in range(1, attempts + 1):
        before = _read_counters(counters)
        with StallWatch() as watch:
            try:
                return scenario(attempt)
            except AssertionError as exc:
                after = _read_counters(counters)
                changed = {k: (before[k], v) for k, v in after.items() if k in before and before[k] != v}
                for note in earlier:
                    exc.add_note(note)
                if attempt == attempts or (watch.worst_s <= stall_s and not changed):
                    raise
                first_line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                earlier.append(f"attempt {attempt} failed while the machine stalled (longest wake-up delay "
                               f"{watch.worst_s * 1e3:.0f} ms, counters changed {changed}): {first_line}")
                print(earlier[-1] + "; run again", flush=True)
    raise AssertionError("unreachable")  # pragma: no cover


def _read_counters(counters: Callable[[], dict] | None) -> dict:
    if counters is None:
        return {}
    try:
        return dict(counters())
    except Exception:  # noqa: BLE001 - a node that does not answer: no reading, no evidence
        return {}


# ---------------------------------------------------------------------------- test client
class Collector:
    """Messages of one subscription, with their receive times, and waiting on them."""

    def __init__(self, keep: int = 20000):
        self.keep = keep
        self._cond = threading.Condition()
        self.messages: list[Any] = []
        self.receive_ns: list[int] = []
        self.total = 0
        self._trimmed = 0  # messages dropped from the front (absolute index of messages[0])

    def _on_message(self, msg: Any) -> None:
        now = time.time_ns()
        with self._cond:
            self.messages.append(msg)
            self.receive_ns.append(now)
            self.total += 1
            if len(self.messages) > self.keep:
                excess = len(self.messages) - self.keep
                del self.messages[:excess]
                del self.receive_ns[:excess]
                self._trimmed += excess
            self._cond.notify_all()

    def clear(self) -> None:
        with self._cond:
            self._trimmed += len(self.messages)
            self.messages.clear()
            self.receive_ns.clear()

    def snapshot(self) -> list[Any]:
        with self._cond:
            return list(self.messages)

    def latest(self) -> Any | None:
        with self._cond:
            return self.messages[-1] if self.messages else None

    def wait_for(self, predicate: Callable[[Any], bool] = lambda m: True, timeout: float = 10.0,
                 what: str = "a matching message") -> Any:
        """Return the first message (kept or arriving) that satisfies ``predicate``.

        Raises
        ------
        TimeoutError
            Naming ``what`` and how many messages were seen.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            checked = self._trimmed  # absolute index of the next message to check
            while True:
                checked = max(checked, self._trimmed)  # trimmed ones are gone
                while checked < self._trimmed + len(self.messages):
                    msg = self.messages[checked - self._trimmed]
                    checked += 1
                    if predicate(msg):
                        return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"no {what} within {timeout:g} s ({self.total} messages received)")
                self._cond.wait(remaining)

    def wait_count(self, n: int, timeout: float = 10.0) -> list[Any]:
        """Wait until at least ``n`` messages are kept; return them."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while len(self.messages) < n:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"only {len(self.messages)} of {n} messages within {timeout:g} s")
                self._cond.wait(remaining)
            return list(self.messages)


def _wait_until(condition: Callable[[], bool], timeout: float, what: str, poll_s: float = 0.02) -> None:
    deadline = time.monotonic() + max(timeout, MIN_DISCOVERY_TIMEOUT_S)
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not within {max(timeout, MIN_DISCOVERY_TIMEOUT_S):g} s")
        time.sleep(poll_s)  # polling a graph count; discovery itself is not sped up by waiting less


class RosTestClient:
    """A test-side node on its own rclpy context, spinning in a thread.

    Parameters
    ----------
    domain_id : int
        The leased ROS_DOMAIN_ID.
    name : str
        Node name.
    """

    def __init__(self, domain_id: int, name: str = "test_client"):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(domain_id))
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{name}-executor", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass
        except Exception:
            if self.context.ok():
                raise

    def publisher(self, msg_type: type, topic: str, depth: int = 100, qos: Any = None):
        return self.node.create_publisher(msg_type, topic, qos if qos is not None else depth)

    def stop_collecting(self, collector: Collector, timeout: float = 5.0) -> None:
        """Destroy ``collector``'s subscription, on the spinning thread.

        Destroyed from another thread, it races the executor building its wait set: rclpy raised
        InvalidHandle ("destruction was requested") in the spin thread, which died, and every
        later service call of the test module timed out (a fresh-clone run: 12 node tests failed).
        """
        done = threading.Event()

        def destroy() -> None:
            try:
                self.node.destroy_subscription(collector.subscription)
            finally:
                done.set()

        self.executor.create_task(destroy)
        if not done.wait(timeout):
            raise TimeoutError(f"the client's executor did not destroy a subscription within {timeout:g} s")

    def collect(self, msg_type: type, topic: str, depth: int = 200, keep: int = 20000, qos: Any = None) -> Collector:
        """Subscribe to ``topic`` and keep what arrives (the last ``keep`` messages)."""
        collector = Collector(keep)
        collector.subscription = self.node.create_subscription(
            msg_type, topic, collector._on_message, qos if qos is not None else depth)
        return collector

    def wait_for_subscribers(self, publisher, count: int = 1, timeout: float = 10.0) -> None:
        """Wait until ``publisher`` has matched ``count`` subscriptions."""
        _wait_until(lambda: publisher.get_subscription_count() >= count, timeout,
                    f"{count} subscriber(s) on {publisher.topic_name}")

    def wait_for_publishers(self, collector_or_topic, count: int = 1, timeout: float = 10.0) -> None:
        """Wait until a subscription (a Collector) or a topic name has ``count`` publishers."""
        if isinstance(collector_or_topic, Collector):
            sub = collector_or_topic.subscription
            _wait_until(lambda: sub.get_publisher_count() >= count, timeout, f"{count} publisher(s) on {sub.topic_name}")
        else:
            topic = str(collector_or_topic)
            _wait_until(lambda: self.node.count_publishers(topic) >= count, timeout, f"{count} publisher(s) on {topic}")

    def client(self, srv_type: type, name: str, timeout: float = 10.0):
        """A service client, returned once the service is available."""
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=max(timeout, MIN_DISCOVERY_TIMEOUT_S)):
            raise TimeoutError(f"service {name} not available within {max(timeout, MIN_DISCOVERY_TIMEOUT_S):g} s")
        return client

    def call(self, client, request: Any, timeout: float = 10.0) -> Any:
        """Call a service and return the response (the executor thread delivers it)."""
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            client.remove_pending_request(future)
            raise TimeoutError(f"service {client.srv_name} did not answer within {timeout:g} s")
        return future.result()

    def close(self) -> None:
        """Stop spinning, join the thread, destroy the node and the context (in that order)."""
        self._rclpy.try_shutdown(context=self.context)
        self._thread.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


# ---------------------------------------------------------------------------- a whole graph
class RosGraph:
    """Node processes and a test client on one leased domain, torn down together.

    Use as a context manager (the conftest fixtures do). Teardown stops every process
    (asserting no orphans), closes the client, releases the domain, cleans Fast DDS
    shared memory of dead processes and asserts that none of the files created meanwhile is a
    zombie.

    Parameters
    ----------
    log_dir : pathlib.Path
        Where process logs go.
    """

    def __init__(self, log_dir: Path):
        self.log_dir = Path(log_dir)
        self.lease = lease_domain_id()
        self.domain_id = self.lease.domain_id
        self.processes: list[NodeProcess] = []
        self._shm_before = fastdds_shm_files()
        self._client: RosTestClient | None = None
        self.exit_codes: dict[str, int] = {}

    @property
    def client(self) -> RosTestClient:
        if self._client is None:
            self._client = RosTestClient(self.domain_id, name=f"test_client_{os.getpid()}")
        return self._client

    def start(self, name: str, executable: str, params_file: str | Path | None = None, **kwargs) -> NodeProcess:
        proc = start_node(name, executable, self.domain_id, self.log_dir, params_file, **kwargs)
        self.processes.append(proc)
        return proc

    def logs(self) -> str:
        return "\n".join(f"----- {p.name} ({p.log_path}) -----\n{p.log_text()[-4000:]}" for p in self.processes)

    def close(self) -> None:
        errors = []
        for proc in reversed(self.processes):
            try:
                self.exit_codes[proc.name] = proc.stop()
            except AssertionError as exc:
                errors.append(str(exc))
        if self._client is not None:
            self._client.close()
            self._client = None
        self.lease.release()
        clean_fastdds_shm()
        zombies = zombie_shm_files(fastdds_shm_files() - self._shm_before)
        if zombies:
            errors.append(f"Fast DDS shared memory left by dead processes: {zombies}")
        assert not errors, "; ".join(errors)

    def __enter__(self) -> "RosGraph":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
