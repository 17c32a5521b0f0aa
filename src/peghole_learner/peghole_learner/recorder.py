"""Demonstration bags: recording raw subscription bytes into rosbag2 and reading them back.

Pure library (rosbags + numpy, no rclpy): the recorder node
(:mod:`peghole_learner.recorder_node`) only forwards each subscription's raw CDR bytes and the
publishers' offered QoS to :class:`DemoRecorder`; tests drive the same class with synthetic
messages.

Why raw bytes: rclpy's ``serialize_message()`` appends trailing bytes to messages with empty
arrays (a JointState with ``effort=[]``), which rosbags rejects as a size mismatch when reading
(ros2.md). Subscribing with ``raw=True`` hands over exactly what the publisher sent, as
``ros2 bag record`` stores it.

Bags are rosbag2 version 9 (MCAP by default) with the full message definitions and their
RIHS01 type hashes (computed by rosbags from the ROS 2 Jazzy definitions, identical to
rosidl's), standard type names (``sensor_msgs/msg/JointState``) and the publishers' offered QoS
profiles, so ``ros2 bag info/play`` on a full ROS 2 install opens them. Per-demonstration facts
(shape, direction, seed, outcome) go into ``custom_data`` of metadata.yaml.

One bag per demonstration: a ``start`` marker on ``/peghole/demo_marker``
(peghole_interfaces/msg/DemoMarker) opens ``<output_dir>/<demo_id>/``, ``phase`` markers are
written as they come, and the ``end`` marker closes it. Between demonstrations nothing is
written, so the same recorder serves a whole session, in simulation or on a real cell while a
person guides the arm (a pedal or GUI publishes the markers).
"""
from __future__ import annotations

import json
import math
import os
import re
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

__all__ = [
    "JOINT_STATES_TOPIC", "WRENCH_TOPIC", "TCP_POSE_TOPIC", "MARKER_TOPIC", "MARKER_TYPE",
    "UR_JOINT_NAMES", "TopicSpec", "default_topics", "BagError", "demo_typestore",
    "marker_definition", "make_qos", "DemoRecorder", "TopicStats", "BagReport", "Marker",
    "DemoBag", "inspect_bag", "read_demo_bag", "serialize_marker", "topic_rates",
]

JOINT_STATES_TOPIC = "/joint_states"
WRENCH_TOPIC = "/force_torque_sensor_broadcaster/wrench"
TCP_POSE_TOPIC = "/tcp_pose_broadcaster/pose"
MARKER_TOPIC = "/peghole/demo_marker"
MARKER_TYPE = "peghole_interfaces/msg/DemoMarker"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
#: The UR driver's joint order (joint states are reordered to it when read).
UR_JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                  "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")

#: rosbag2 metadata version written (9: with type description hashes).
BAG_VERSION = 9
_STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
# A demo_id becomes a directory name: nothing that could climb out of the output directory.
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")
# rmw's "infinite" duration, as rclpy reports it for publishers without deadline/lifespan.
_INFINITE_NS = 0x7FFFFFFFFFFFFFFF


class BagError(ValueError):
    """A bag that is missing, incomplete, corrupt or lacks what a demonstration needs."""


# ---------------------------------------------------------------------------- topics and types
@dataclass(frozen=True)
class TopicSpec:
    """One recorded topic.

    Attributes
    ----------
    topic : str
        Topic name.
    msgtype : str
        ROS 2 type name, e.g. ``sensor_msgs/msg/JointState``.
    expected_rate_hz : float or None
        Publishing rate the topic should have (checked when bags are verified); None for
        event topics such as the marker.
    """

    topic: str
    msgtype: str
    expected_rate_hz: float | None = None


def default_topics(joint_states_rate_hz: float = 500.0, wrench_rate_hz: float = 500.0,
                   tcp_pose_rate_hz: float = 100.0, joint_states_topic: str = JOINT_STATES_TOPIC,
                   wrench_topic: str = WRENCH_TOPIC, tcp_pose_topic: str = TCP_POSE_TOPIC,
                   marker_topic: str = MARKER_TOPIC) -> tuple[TopicSpec, ...]:
    """The topics of a demonstration, at the UR driver's rates by default.

    Returns
    -------
    topics : tuple of TopicSpec
        Joint states, wrench, TCP pose and the marker (in that order).
    """
    for name, rate in (("joint_states_rate_hz", joint_states_rate_hz), ("wrench_rate_hz", wrench_rate_hz),
                       ("tcp_pose_rate_hz", tcp_pose_rate_hz)):
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"{name} must be a positive rate (Hz), got {rate!r}")
    return (TopicSpec(joint_states_topic, JOINT_STATE_TYPE, float(joint_states_rate_hz)),
            TopicSpec(wrench_topic, WRENCH_TYPE, float(wrench_rate_hz)),
            TopicSpec(tcp_pose_topic, POSE_TYPE, float(tcp_pose_rate_hz)),
            TopicSpec(marker_topic, MARKER_TYPE, None))


def _marker_candidates() -> list[Path]:
    """Where DemoMarker.msg may be: installed prefixes first, then this source checkout."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    rel = Path("share") / "peghole_interfaces" / "msg" / "DemoMarker.msg"
    candidates = [Path(p) / rel for p in prefixes]
    candidates.append(Path(__file__).resolve().parents[2] / "peghole_interfaces" / "msg" / "DemoMarker.msg")
    return candidates


def marker_definition() -> str:
    """The text of peghole_interfaces/msg/DemoMarker.msg (installed, or from the source tree).

    Raises
    ------
    FileNotFoundError
        When no copy of the definition can be found.
    """
    for path in _marker_candidates():
        if path.is_file():
            return path.read_text()
    raise FileNotFoundError("peghole_interfaces/msg/DemoMarker.msg not found in "
                            + ", ".join(str(p) for p in _marker_candidates()) + " (run `make setup`)")


_TYPESTORE = None
_TYPESTORE_LOCK = threading.Lock()


def demo_typestore():
    """The ROS 2 Jazzy typestore of rosbags plus peghole_interfaces/msg/DemoMarker (cached)."""
    global _TYPESTORE
    with _TYPESTORE_LOCK:
        if _TYPESTORE is None:
            store = get_typestore(Stores.ROS2_JAZZY)
            store.register(get_types_from_msg(marker_definition(), MARKER_TYPE))
            _TYPESTORE = store
        return _TYPESTORE


def make_qos(history: int = 1, depth: int = 10, reliability: int = 1, durability: int = 2,
             deadline_ns: int = _INFINITE_NS, lifespan_ns: int = _INFINITE_NS, liveliness: int = 1,
             liveliness_lease_duration_ns: int = _INFINITE_NS,
             avoid_ros_namespace_conventions: bool = False) -> Qos:
    """A QoS profile for the bag's metadata from rmw enum values (as rclpy's policies carry).

    Defaults are a reliable, volatile, keep-last publisher with infinite durations. The enum
    values are rmw's (history 1 keep-last, 2 keep-all; reliability 1 reliable, 2 best effort;
    durability 1 transient local, 2 volatile; liveliness 1 automatic, 3 manual by topic).
    """
    def duration(ns: int) -> QosTime:
        ns = int(ns)
        if ns < 0:
            raise ValueError(f"QoS durations must be non-negative, got {ns} ns")
        return QosTime(*divmod(ns, 1_000_000_000))

    return Qos(QosHistory(int(history)), int(depth), QosReliability(int(reliability)),
               QosDurability(int(durability)), duration(deadline_ns), duration(lifespan_ns),
               QosLiveliness(int(liveliness)), duration(liveliness_lease_duration_ns),
               bool(avoid_ros_namespace_conventions))


def serialize_marker(event: str, demo_id: str, stamp_ns: int, demo_index: int = 0, skill: str = "",
                     phase: str = "", shape: str = "", direction_deg: float = float("nan"),
                     direction_staged: bool = False, seed: int = 0, success: bool = False,
                     reason: str = "") -> bytes:
    """CDR bytes of a DemoMarker (for tests and tools without rclpy)."""
    store = demo_typestore()
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="")
    msg = types[MARKER_TYPE](header=header, event=event, demo_index=int(demo_index), demo_id=demo_id, skill=skill,
                             phase=phase, shape=shape, direction_deg=float(direction_deg),
                             direction_staged=bool(direction_staged), seed=int(seed), success=bool(success),
                             reason=reason)
    return bytes(store.serialize_cdr(msg, MARKER_TYPE))


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


# ---------------------------------------------------------------------------- recording
@dataclass
class _OpenBag:
    demo_id: str
    path: Path
    writer: Writer
    connections: dict
    counts: dict[str, int]
    custom: dict[str, str]
    start_ns: int


class DemoRecorder:
    """Writes one rosbag2 per demonstration from raw CDR bytes, driven by the marker topic.

    Thread-safe: the node calls :meth:`handle_message` / :meth:`handle_marker` from its
    executor thread and :meth:`close` from the main thread at shutdown.

    Parameters
    ----------
    output_dir : path
        Directory receiving one bag directory per demonstration (created if missing).
    topics : sequence of TopicSpec
        Everything to record; must include ``marker_topic`` with type DemoMarker.
    marker_topic : str
        The marker topic (opens and closes bags).
    storage : {"mcap", "sqlite3"}
        rosbag2 storage plugin.
    qos_lookup : callable, optional
        ``qos_lookup(topic) -> list of Qos``: the offered QoS of the topic's publishers (the
        node asks the ROS graph); a reliable keep-last profile is stored when it returns none.
    log : callable, optional
        ``log(level, text)`` with level "info", "warn" or "error".
    """

    def __init__(self, output_dir: str | Path, topics: Sequence[TopicSpec], marker_topic: str = MARKER_TOPIC,
                 storage: str = "mcap", qos_lookup: Callable[[str], list[Qos]] | None = None,
                 log: Callable[[str, str], None] | None = None):
        if storage not in _STORAGES:
            raise ValueError(f"storage must be one of {sorted(_STORAGES)}, got {storage!r}")
        self.topics = {t.topic: t for t in topics}
        if len(self.topics) != len(topics):
            raise ValueError(f"topics must be distinct, got {[t.topic for t in topics]}")
        marker = self.topics.get(marker_topic)
        if marker is None or marker.msgtype != MARKER_TYPE:
            raise ValueError(f"topics must include the marker topic {marker_topic!r} of type {MARKER_TYPE}")
        self.marker_topic = marker_topic
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.storage = storage
        self.store = demo_typestore()
        for spec in topics:
            if spec.msgtype not in self.store.types:
                raise ValueError(f"unknown message type {spec.msgtype!r} for topic {spec.topic!r}")
        self._qos_lookup = qos_lookup
        self._log = log or (lambda level, text: None)
        self._lock = threading.Lock()
        self._bag: _OpenBag | None = None
        self.closed_bags: list[Path] = []
        #: Messages received while no bag was open (between demonstrations), per topic.
        self.dropped: dict[str, int] = {t: 0 for t in self.topics}

    @property
    def recording(self) -> str | None:
        """The demo_id being recorded, or None."""
        with self._lock:
            return None if self._bag is None else self._bag.demo_id

    def handle_message(self, topic: str, raw: bytes | memoryview, receive_ns: int) -> None:
        """Write a sensor message (raw CDR bytes) into the open bag; dropped when none is open."""
        with self._lock:
            if topic not in self.topics:
                raise ValueError(f"topic {topic!r} is not recorded (recorded: {sorted(self.topics)})")
            # Messages received before the start event but taken after its marker (a backlog in
            # the subscription queue) belong to no demonstration.
            if self._bag is None or receive_ns < self._bag.start_ns:
                self.dropped[topic] += 1
                return
            self._write(topic, raw, receive_ns)

    def handle_marker(self, raw: bytes | memoryview, receive_ns: int) -> str:
        """Act on a DemoMarker: open a bag on "start", record it, close the bag on "end".

        Returns
        -------
        description : str
            What happened (for the node's log).
        """
        try:
            marker = self.store.deserialize_cdr(bytes(raw), MARKER_TYPE)
        except Exception as exc:  # a malformed marker must not kill a recording session
            self._log("error", f"undecodable marker ignored: {exc}")
            return "undecodable marker ignored"
        with self._lock:
            if marker.event == "start":
                note = ""
                if self._bag is not None:
                    note = f" (closed {self._bag.demo_id} first: it had no end marker)"
                    self._close_locked(complete=False, reason=f"no end marker before the start of {marker.demo_id!r}")
                try:
                    self._open_locked(marker, receive_ns)
                except (ValueError, OSError) as exc:
                    self._log("error", f"cannot record demonstration {marker.demo_id!r}: {exc}")
                    return f"not recording {marker.demo_id!r}: {exc}"
                self._write(self.marker_topic, raw, receive_ns)
                return f"recording {marker.demo_id} into {self._bag.path}{note}"
            if self._bag is None:
                self.dropped[self.marker_topic] += 1
                return f"{marker.event} marker of {marker.demo_id!r} ignored: no bag open"
            if marker.demo_id != self._bag.demo_id:
                self._log("warn", f"{marker.event} marker for {marker.demo_id!r} while recording {self._bag.demo_id!r}")
            self._write(self.marker_topic, raw, receive_ns)
            if marker.event == "end":
                self._bag.custom.update(success=str(bool(marker.success)).lower(), reason=marker.reason)
                path = self._bag.path
                counts = dict(self._bag.counts)
                self._close_locked(complete=True, reason=marker.reason)
                return f"closed {path} ({counts})"
            return f"{marker.event} {marker.phase or ''} ({marker.skill or 'no skill'})"

    def close(self, reason: str = "recorder stopped before the end marker") -> Path | None:
        """Close the open bag, if any (marked incomplete); return its path."""
        with self._lock:
            if self._bag is None:
                return None
            path = self._bag.path
            self._close_locked(complete=False, reason=reason)
            return path

    # ------------------------------------------------------------------ internals (lock held)
    def _open_locked(self, marker, receive_ns: int) -> None:
        demo_id = marker.demo_id or f"demo_{int(marker.demo_index):04d}"
        if not _SAFE_NAME.match(demo_id):
            raise ValueError(f"demo_id {demo_id!r} is not a safe directory name (letters, digits, _ - . only)")
        path = self.output_dir / demo_id
        if path.exists():
            raise ValueError(f"{path} exists already (bags are never overwritten)")
        writer = Writer(path, version=BAG_VERSION, storage_plugin=_STORAGES[self.storage])
        writer.open()
        connections = {}
        for spec in self.topics.values():
            qos = []
            if self._qos_lookup is not None:
                try:
                    qos = list(self._qos_lookup(spec.topic))
                except Exception as exc:  # graph queries can fail at shutdown; the data matter more
                    self._log("warn", f"offered QoS of {spec.topic} unknown ({exc}); storing the default")
            connections[spec.topic] = writer.add_connection(
                spec.topic, spec.msgtype, typestore=self.store, offered_qos_profiles=qos or [make_qos(depth=10)])
        custom = {
            "recorder": "peghole_learner demo_recorder",
            "demo_id": demo_id,
            "demo_index": str(int(marker.demo_index)),
            "shape": marker.shape,
            "direction_deg": repr(float(marker.direction_deg)),
            "direction_staged": str(bool(marker.direction_staged)).lower(),
            "seed": str(int(marker.seed)),
            "expected_rates_hz": json.dumps({t.topic: t.expected_rate_hz for t in self.topics.values()
                                             if t.expected_rate_hz is not None}),
        }
        # The demonstration starts at the marker's stamp (or its arrival, when unstamped).
        start_ns = _stamp_ns(marker.header) or int(receive_ns)
        self._bag = _OpenBag(demo_id, path, writer, connections, {t: 0 for t in self.topics}, custom, start_ns)

    def _write(self, topic: str, raw: bytes | memoryview, receive_ns: int) -> None:
        bag = self._bag
        bag.writer.write(bag.connections[topic], int(receive_ns), bytes(raw))
        bag.counts[topic] += 1

    def _close_locked(self, complete: bool, reason: str) -> None:
        bag, self._bag = self._bag, None
        bag.custom["complete"] = str(bool(complete)).lower()
        if not complete:
            bag.custom.setdefault("success", "false")
            bag.custom["reason"] = reason
        for key, value in bag.custom.items():
            bag.writer.set_custom_data(key, str(value))
        bag.writer.close()
        self.closed_bags.append(bag.path)
        self._log("info" if complete else "warn",
                  f"bag {bag.path} closed ({'complete' if complete else 'INCOMPLETE: ' + reason}): {bag.counts}")


# ---------------------------------------------------------------------------- reading
@dataclass
class TopicStats:
    """What one topic of a bag holds.

    Attributes
    ----------
    rate_hz : float
        Messages per second over the topic's span of receive (bag) times,
        ``(count - 1) / (last - first)``; NaN with fewer than two messages.
    header_rate_hz : float
        The same over the header stamps (the publisher's clock); NaN without stamps. A gap in
        the stream (a publisher that stalled, messages lost) lowers it.
    period_rate_hz : float
        The stream's own rate: one over the median interval of the sorted header stamps, which
        a gap does not change; NaN without stamps.
    gap_s : float
        Time missing from the stream: the intervals longer than 3 median periods, each less one
        median period (0 for a stream without gaps; NaN without stamps).
    lag_growth_s : float
        How far the receiver had fallen behind by the end: the last message's receive-minus-stamp
        time less the smallest such difference of the topic (which removes the clocks' offset
        and the transport's latency). A backlog delivered in a burst at the start (the receiver
        busy opening its file) leaves it near 0; a receiver that cannot keep up makes it grow
        with the recording's length. NaN without stamps.

    Header stamps of zero (a publisher that does not stamp) are left out of the stamp figures.
    """

    topic: str
    msgtype: str
    count: int
    type_hash: str
    offered_qos: list
    rate_hz: float = float("nan")
    header_rate_hz: float = float("nan")
    expected_rate_hz: float | None = None
    period_rate_hz: float = float("nan")
    gap_s: float = float("nan")
    lag_growth_s: float = float("nan")

    @property
    def stream_rate_hz(self) -> float:
        """The rate to judge a periodic stream by: messages per second of stamp span outside the
        gaps, ``(count - 1) / (span - gap_s)``. A stall (a gap) leaves it at the stream's rate;
        messages lost here and there lower it (every 4th lost at 500 Hz: 375 Hz, where the
        period rate stays 500). The receive rate without stamps."""
        if math.isnan(self.header_rate_hz) or math.isnan(self.gap_s) or self.count < 2:
            return self.rate_hz
        span = (self.count - 1) / self.header_rate_hz
        return (self.count - 1) / (span - self.gap_s) if span > self.gap_s else float("nan")

    def as_dict(self) -> dict:
        return {"type": self.msgtype, "count": self.count,
                "rate_hz": _rounded(self.rate_hz, 2), "header_rate_hz": _rounded(self.header_rate_hz, 2),
                "period_rate_hz": _rounded(self.period_rate_hz, 2), "gap_s": _rounded(self.gap_s, 4),
                "lag_growth_s": _rounded(self.lag_growth_s, 4),
                "stream_rate_hz": _rounded(self.stream_rate_hz, 2),
                "expected_rate_hz": self.expected_rate_hz, "type_hash": self.type_hash}


def _rounded(value: float, digits: int) -> float | None:
    return None if math.isnan(value) else round(value, digits)


@dataclass
class BagReport:
    """Result of reading a whole bag back (every message deserialised)."""

    path: Path
    version: int
    storage: str
    duration_s: float
    topics: dict[str, TopicStats]
    custom_data: dict[str, str]
    deserialised: int
    errors: list[str] = field(default_factory=list)

    def rate_problems(self, tolerance: float = 0.05) -> list[str]:
        """Topics whose stream rate (:attr:`TopicStats.stream_rate_hz`) is off their expected
        rate by more than ``tolerance``. Gaps are not rate problems: see ``gap_s``."""
        problems = []
        for stats in self.topics.values():
            if stats.expected_rate_hz:
                rate = stats.stream_rate_hz
                if math.isnan(rate) or abs(rate / stats.expected_rate_hz - 1.0) > tolerance:
                    problems.append(f"{stats.topic}: {rate:.1f} Hz, expected {stats.expected_rate_hz:g} Hz")
        return problems

    def as_dict(self) -> dict:
        return {"path": str(self.path), "version": self.version, "storage": self.storage,
                "duration_s": round(self.duration_s, 3), "deserialised": self.deserialised,
                "topics": {t: s.as_dict() for t, s in self.topics.items()},
                "custom_data": self.custom_data, "errors": self.errors}


def _read_metadata(path: Path) -> dict:
    import yaml

    meta_path = path / "metadata.yaml"
    if not path.is_dir():
        raise BagError(f"bag {path} does not exist (or is not a directory)")
    if not meta_path.is_file():
        raise BagError(f"bag {path} is incomplete: no metadata.yaml (the recorder did not close it)")
    try:
        meta = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]
    except Exception as exc:
        raise BagError(f"bag {path}: unreadable metadata.yaml ({exc})") from None
    for rel in meta.get("relative_file_paths", []):
        if not (path / rel).is_file():
            raise BagError(f"bag {path}: storage file {rel} listed in metadata.yaml is missing")
    return meta


def _messages(path: Path) -> Iterator[tuple[object, int, object]]:
    """(connection, log time ns, deserialised message) of every message, in log-time order.

    Raises
    ------
    BagError
        When the bag cannot be opened or a message does not deserialise.
    """
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([path], default_typestore=demo_typestore())
        reader.open()
    except Exception as exc:
        raise BagError(f"bag {path} cannot be opened: {exc}") from None
    try:
        for connection, timestamp, raw in reader.messages():
            try:
                msg = reader.deserialize(raw, connection.msgtype)
            except Exception as exc:
                raise BagError(f"bag {path}: a {connection.msgtype} message on {connection.topic} at "
                               f"{timestamp} ns does not deserialise: {exc}") from None
            yield connection, timestamp, msg
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f"bag {path} is corrupt: {exc}") from None
    finally:
        reader.close()


def _rate(times_ns: Sequence[int]) -> float:
    if len(times_ns) < 2:
        return float("nan")
    span = (max(times_ns) - min(times_ns)) * 1e-9
    return (len(times_ns) - 1) / span if span > 0 else float("nan")


def _period_and_gaps(stamps_ns: Sequence[int]) -> tuple[float, float]:
    """(1 / median interval, seconds missing in intervals over 3 median periods) of header stamps."""
    if len(stamps_ns) < 3:
        return float("nan"), float("nan")
    dt = np.diff(np.sort(np.asarray(stamps_ns, dtype=np.int64))) * 1e-9
    period = float(np.median(dt))
    if period <= 0:
        return float("nan"), float("nan")
    long = dt[dt > 3 * period]
    return 1.0 / period, float(np.sum(long - period))


def _lag_growth(log_times_ns: Sequence[int], stamps_ns: Sequence[int]) -> float:
    """The last message's receive lag less the smallest one (see ``TopicStats.lag_growth_s``)."""
    pairs = [(log, stamp) for log, stamp in zip(log_times_ns, stamps_ns) if stamp > 0]
    if not pairs:
        return float("nan")
    lag = np.array([log - stamp for log, stamp in pairs], dtype=np.int64)
    return float(lag[-1] - lag.min()) * 1e-9


@dataclass(frozen=True)
class Marker:
    """A DemoMarker as read from a bag (times in seconds from the bag's ``t_ref_ns``)."""

    stamp_s: float
    receive_s: float
    event: str
    demo_index: int
    demo_id: str
    skill: str
    phase: str
    shape: str
    direction_deg: float
    direction_staged: bool
    seed: int
    success: bool
    reason: str


@dataclass
class DemoBag:
    """A demonstration bag's streams as arrays, at their recorded rates.

    Times are seconds from ``t_ref_ns`` (the start marker's stamp) on the sensor clock: header
    stamps, or receive times where a stream carries no stamps. (Relative, because float64
    seconds since the epoch resolve only about 0.2 microseconds.) Joint positions are in the UR driver's order (:data:`UR_JOINT_NAMES`) when the
    bag names those joints, else in the recorded order.

    Attributes
    ----------
    wrench_t : ndarray, shape (n_w,)
    wrench : ndarray, shape (n_w, 6)
        fx, fy, fz (N), mx, my, mz (N m) in the sensor frame, as recorded.
    joint_t : ndarray, shape (n_j,)
    joint_positions : ndarray, shape (n_j, n_joints)
    tcp_t : ndarray, shape (n_p,)
    tcp_position : ndarray, shape (n_p, 3)
        Base frame (m).
    tcp_quaternion : ndarray, shape (n_p, 4)
        (w, x, y, z), base frame.
    markers : list of Marker
    """

    path: Path
    report: BagReport
    t_ref_ns: int
    wrench_t: np.ndarray
    wrench: np.ndarray
    wrench_frame: str
    joint_t: np.ndarray
    joint_names: tuple[str, ...]
    joint_positions: np.ndarray
    tcp_t: np.ndarray
    tcp_position: np.ndarray
    tcp_quaternion: np.ndarray
    markers: list[Marker]


def _times(stamps_ns: list[int], log_ns: list[int], ref_ns: int) -> np.ndarray:
    """Header stamps in seconds from ``ref_ns``, or receive times when the stream is unstamped."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if len(stamps) and not np.any(stamps):
        stamps = np.asarray(log_ns, dtype=np.int64)
    return (stamps - np.int64(ref_ns)) * 1e-9


def _sorted(t: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    order = np.argsort(t, kind="stable")
    return (t[order], *(a[order] for a in arrays))


def _scan(path: Path, on_message: Callable[[object, int, object], None] | None = None) -> BagReport:
    """Read every message of a bag (deserialised), count and time it per topic.

    ``on_message(connection, log_ns, msg)`` sees each message, in log-time order.

    Raises
    ------
    BagError
        Missing, incomplete or corrupt bag, or message counts disagreeing with metadata.yaml.
    """
    meta = _read_metadata(path)
    custom = {str(k): str(v) for k, v in (meta.get("custom_data") or {}).items()}
    try:
        expected = json.loads(custom.get("expected_rates_hz", "{}"))
    except json.JSONDecodeError:
        expected = {}
    offered = {t["topic_metadata"]["name"]: t["topic_metadata"].get("offered_qos_profiles", [])
               for t in meta.get("topics_with_message_count", [])}
    log_times: dict[str, list[int]] = {}
    stamps: dict[str, list[int]] = {}
    types: dict[str, tuple[str, str]] = {}
    count = 0
    for connection, log_ns, msg in _messages(path):
        count += 1
        types[connection.topic] = (connection.msgtype, connection.digest or "")
        log_times.setdefault(connection.topic, []).append(log_ns)
        header = getattr(msg, "header", None)
        # Marker stamps are event times, not a publishing clock: no header rate for them.
        if header is not None and connection.msgtype != MARKER_TYPE:
            stamps.setdefault(connection.topic, []).append(_stamp_ns(header))
        else:
            stamps.setdefault(connection.topic, []).append(0)  # aligned with log_times, left out below
        if on_message is not None:
            on_message(connection, log_ns, msg)
    stats = {}
    for topic, (msgtype, digest) in types.items():
        stamped = [s for s in stamps.get(topic, []) if s > 0]
        period_rate, gap = _period_and_gaps(stamped) if stamped else (float("nan"), float("nan"))
        stats[topic] = TopicStats(topic, msgtype, len(log_times[topic]), digest, offered.get(topic, []),
                                  _rate(log_times[topic]), _rate(stamped) if stamped else float("nan"),
                                  expected.get(topic), period_rate, gap,
                                  _lag_growth(log_times[topic], stamps.get(topic, [])))
    errors = []
    for t in meta.get("topics_with_message_count", []):
        name, n = t["topic_metadata"]["name"], int(t["message_count"])
        have = stats[name].count if name in stats else 0
        if have != n:
            errors.append(f"{name}: metadata says {n} messages, the storage holds {have}")
    if errors:
        raise BagError(f"bag {path} is inconsistent: {'; '.join(errors)}")
    return BagReport(path, int(meta.get("version", 0)), str(meta.get("storage_identifier", "")),
                     int(meta.get("duration", {}).get("nanoseconds", 0)) * 1e-9, stats, custom, count, errors)


def inspect_bag(path: str | Path) -> BagReport:
    """Open a bag with rosbags' AnyReader, deserialise every message and report per topic.

    Unlike :func:`read_demo_bag` it accepts any topics (it does not build arrays).

    Raises
    ------
    BagError
        Missing, incomplete or corrupt bag, or message counts disagreeing with metadata.yaml.
    """
    return _scan(Path(path))


def read_demo_bag(path: str | Path, joint_states_topic: str = JOINT_STATES_TOPIC, wrench_topic: str = WRENCH_TOPIC,
                  tcp_pose_topic: str = TCP_POSE_TOPIC, marker_topic: str = MARKER_TOPIC) -> DemoBag:
    """Read a demonstration bag into arrays; every message is deserialised and counted.

    Raises
    ------
    BagError
        Missing, incomplete or corrupt bag, a topic of the wrong type, or a bag without one of
        the four topics.
    """
    path = Path(path)
    wanted = {joint_states_topic: JOINT_STATE_TYPE, wrench_topic: WRENCH_TYPE, tcp_pose_topic: POSE_TYPE,
              marker_topic: MARKER_TYPE}
    columns: dict[str, list] = {topic: [] for topic in wanted}
    stamps: dict[str, list[int]] = {topic: [] for topic in wanted}
    log_times: dict[str, list[int]] = {topic: [] for topic in wanted}
    state = {"joint_names": None, "wrench_frame": ""}

    def on_message(connection, log_ns: int, msg) -> None:
        topic = connection.topic
        if topic not in wanted:
            return
        if connection.msgtype != wanted[topic]:
            raise BagError(f"bag {path}: {topic} has type {connection.msgtype}, expected {wanted[topic]}")
        log_times[topic].append(log_ns)
        stamps[topic].append(_stamp_ns(msg.header))
        if topic == wrench_topic:
            f, m = msg.wrench.force, msg.wrench.torque
            columns[topic].append((f.x, f.y, f.z, m.x, m.y, m.z))
            state["wrench_frame"] = msg.header.frame_id
        elif topic == joint_states_topic:
            names = tuple(msg.name)
            if state["joint_names"] is None:
                state["joint_names"] = names
            first = state["joint_names"]
            if len(msg.position) != len(names):
                raise BagError(f"bag {path}: a joint state has {len(msg.position)} positions for {len(names)} names")
            if names == first:
                columns[topic].append(np.asarray(msg.position, dtype=float))
            else:  # a driver may reorder the joints: map by name
                try:
                    columns[topic].append(np.array([msg.position[names.index(n)] for n in first]))
                except ValueError:
                    raise BagError(f"bag {path}: a joint state names {names}, the first one {first}") from None
        elif topic == tcp_pose_topic:
            p, q = msg.pose.position, msg.pose.orientation
            columns[topic].append((p.x, p.y, p.z, q.w, q.x, q.y, q.z))
        else:
            columns[topic].append((_stamp_ns(msg.header), log_ns, msg))

    report = _scan(path, on_message)
    missing = [t for t in wanted if not log_times[t]]
    if missing:
        raise BagError(f"bag {path} has no messages on {missing} (topics: {sorted(report.topics)})")
    starts = [stamp for stamp, _, msg in columns[marker_topic] if msg.event == "start" and stamp]
    ref_ns = min(starts) if starts else min(min(v) for v in log_times.values())
    markers = sorted((Marker((stamp - ref_ns) * 1e-9, (log_ns - ref_ns) * 1e-9, msg.event, int(msg.demo_index),
                             msg.demo_id, msg.skill, msg.phase, msg.shape, float(msg.direction_deg),
                             bool(msg.direction_staged), int(msg.seed), bool(msg.success), msg.reason)
                      for stamp, log_ns, msg in columns[marker_topic]), key=lambda mk: mk.stamp_s)
    joint_names = state["joint_names"]
    jt, jp = _sorted(_times(stamps[joint_states_topic], log_times[joint_states_topic], ref_ns),
                     np.vstack(columns[joint_states_topic]))
    if set(UR_JOINT_NAMES) <= set(joint_names):
        jp = jp[:, [joint_names.index(n) for n in UR_JOINT_NAMES]]
        joint_names = UR_JOINT_NAMES
    wt, wv = _sorted(_times(stamps[wrench_topic], log_times[wrench_topic], ref_ns),
                     np.asarray(columns[wrench_topic], dtype=float))
    pt, pose = _sorted(_times(stamps[tcp_pose_topic], log_times[tcp_pose_topic], ref_ns),
                       np.asarray(columns[tcp_pose_topic], dtype=float))
    return DemoBag(path, report, int(ref_ns), wt, wv, state["wrench_frame"], jt, tuple(joint_names), jp, pt, pose[:, :3],
                   pose[:, 3:], markers)


def topic_rates(reports: Iterable[BagReport]) -> dict[str, dict]:
    """Per topic over many bags: mean, min and max measured rate (Hz), the mean stream (period)
    rate, the gaps (s, total and largest) and total messages."""
    per_topic: dict[str, list[TopicStats]] = {}
    for report in reports:
        for topic, stats in report.topics.items():
            per_topic.setdefault(topic, []).append(stats)
    out = {}
    for topic, all_stats in per_topic.items():
        rates = [s.rate_hz for s in all_stats if not math.isnan(s.rate_hz)]
        header_rates = [s.header_rate_hz for s in all_stats if not math.isnan(s.header_rate_hz)]
        period_rates = [s.period_rate_hz for s in all_stats if not math.isnan(s.period_rate_hz)]
        stream_rates = [s.stream_rate_hz for s in all_stats if not math.isnan(s.stream_rate_hz)]
        gaps = [s.gap_s for s in all_stats if not math.isnan(s.gap_s)]
        entry = {"type": all_stats[0].msgtype, "messages": int(sum(s.count for s in all_stats)),
                 "expected_rate_hz": all_stats[0].expected_rate_hz}
        if rates:
            entry.update(rate_hz_mean=round(float(np.mean(rates)), 2), rate_hz_min=round(float(np.min(rates)), 2),
                         rate_hz_max=round(float(np.max(rates)), 2))
        if header_rates:
            entry.update(header_rate_hz_mean=round(float(np.mean(header_rates)), 2))
        if period_rates:
            entry.update(period_rate_hz_mean=round(float(np.mean(period_rates)), 2),
                         stream_rate_hz_mean=round(float(np.mean(stream_rates)), 2) if stream_rates else None,
                         gap_s_total=round(float(np.sum(gaps)), 4), gap_s_max=round(float(np.max(gaps)), 4))
        out[topic] = entry
    return out
