"""Takes a high-rate subscription's messages on a thread of its own, straight from the rcl queue.

Why not an rclpy executor callback: at 500 messages/s the executor's per-message dispatch in
Python (it rebuilds its wait set, wraps the callback in a task) cost the classifier node 37 % of
a core on the sim graph while scoring the samples costs under 1 % (17 us per raw sample).
Measured with ``peghole bench graph`` (2 cores, SCHED_FIFO 10): taking the wrench this way
brought the classifier to 11-15 %, doing the same for the sim bridge's 500 Hz joint commands
brought the bridge from about 100 % to 67-86 %, and with both cores no longer saturated the
wrench-to-classification p99 fell from 45.6 ms to 3.7-6.4 ms (1.5-1.7 ms once the bench client
also receives at the nodes' priority).

Used by the classifier node (the wrench), the sim bridge (the joint position commands), the
bench client, and, through :class:`NeverExecuted`, by the skill-execution node, whose command
thread takes its inputs itself. The subscription belongs to a callback group that no executor
ever runs, so nothing else takes its messages; the rest of the node (timers, services) stays on
the ordinary executor. Here, not in the classifier package, because peghole_dmp imports nothing
heavy at package level and the sim bridge already depends on it.
"""
from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile


class NeverExecuted(CallbackGroup):
    """A callback group executors never run: its entities are taken by their owner directly."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def _unused(_msg) -> None:  # pragma: no cover - no executor runs this subscription
    pass


class DirectIntake:
    """Calls ``on_message(msg, info)`` for every message of ``topic`` on its own thread.

    Parameters
    ----------
    node : rclpy.node.Node
        Owner of the subscription.
    msg_type : type
        ROS message class.
    topic : str
    qos : QoSProfile
        The queue depth must cover the longest pause of this thread at the topic's rate.
    on_message : callable(msg, dict)
        Called in arrival order with the message (its serialized bytes with ``raw``) and the
        middleware's message info (``received_timestamp``, ``source_timestamp``: ns, wall clock;
        ``publication_sequence_number``, ...). An exception in it is passed to ``on_error`` and
        the thread goes on with the next message: one bad message must not stop the intake.
    on_error : callable(str), optional
        Receives the traceback of a failing ``on_message``.
    poll_s : float
        Longest wait before the thread checks whether it should stop (s).
    raw : bool
        Hand over the serialized message instead of deserializing it (cheaper when only the
        info is needed).
    """

    def __init__(self, node: Node, msg_type: type, topic: str, qos: QoSProfile,
                 on_message: Callable[[Any, dict], None], on_error: Callable[[str], None] | None = None,
                 poll_s: float = 0.1, name: str = "intake", raw: bool = False):
        if not poll_s > 0.0:
            raise ValueError(f"poll_s must be positive, got {poll_s!r}")
        self.msg_type = msg_type
        self.name = name
        self.raw = bool(raw)
        self._node = node
        self.subscription = node.create_subscription(msg_type, topic, _unused, qos, callback_group=NeverExecuted())
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
        self._on_message = on_message
        self._on_error = on_error
        self._poll_ns = int(poll_s * 1e9)
        self._stop = threading.Event()
        self.taken = 0
        self.errors = 0  # messages whose handler raised, and failed waits or takes
        self.failure = ""  # why the thread ended, if not by stop()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    @property
    def alive(self) -> bool:
        """The thread runs (for diagnostics: a dead intake means no input, not a silent sensor)."""
        return self._thread.is_alive()

    @property
    def failed(self) -> bool:
        """Started, then ended other than by :meth:`stop` (see ``failure``)."""
        return self._thread.ident is not None and not self._thread.is_alive() and not self._stop.is_set()

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop the thread (within ``poll_s``); True when it ended within ``timeout``."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def close(self, timeout: float = 2.0) -> bool:
        """:meth:`stop`, then destroy the subscription; True when the thread ended."""
        stopped = self.stop(timeout)
        if stopped:
            self._node.destroy_subscription(self.subscription)
        return stopped

    def _report(self, text: str) -> None:
        self.errors += 1
        if self._on_error is not None:
            try:
                self._on_error(text)
            except Exception:  # noqa: BLE001 - a failing reporter must not end the intake
                pass

    def _run(self) -> None:
        handle = self.subscription.handle
        while not self._stop.is_set():
            try:
                with handle:
                    self._wait_set.clear_entities()
                    self._wait_set.add_subscription(handle)
                    self._wait_set.wait(self._poll_ns)
                self._drain()
            except InvalidHandle:  # the node is being destroyed
                return
            except Exception:  # noqa: BLE001 - e.g. the context shut down under a wait
                if not self._node.context.ok():
                    self.failure = "the ROS context shut down"
                    return
                self._report(traceback.format_exc())
                self._stop.wait(self._poll_ns * 1e-9)  # no busy loop on a persistent error

    def _drain(self) -> int:
        """Take and hand over every queued message (this thread only: order); returns how many."""
        n = 0
        handle = self.subscription.handle
        while not self._stop.is_set():
            with handle:
                taken = handle.take_message(self.msg_type, self.raw)
            if taken is None:
                break
            msg, info = taken
            n += 1
            self.taken += 1
            try:
                self._on_message(msg, info)
            except Exception:  # noqa: BLE001 - reported; the next message is taken
                self._report(traceback.format_exc())
        return n
