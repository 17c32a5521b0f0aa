"""Demonstrations: recording them on the node graph, and loading them back at 50 Hz.

Recording (``peghole demos record``): the sim bridge (the UR driver's stand-in) and the demo
recorder node run as processes on a leased ROS domain (loopback only); this process runs the
teaching stand-in over the bridge's topics and publishes the DemoMarker events (start, every
phase, end) that make the recorder write one rosbag2 per demonstration,
``DIR/<shape>_d<direction>_<k>/``, and keeps ``DIR/index.json``. A real cell is recorded the
same way: only the marker source changes (a pedal or GUI instead of this driver).

Loading (:func:`load_demonstration`, :func:`load_demonstrations`): whatever the recording
rate, the streams come back on one 50 Hz grid (the paper's rate) in the state spaces of the
paper's Table 1:

========================  =====================================  ================================
                          hole search (tilt search)              peg insertion (two-point contact)
========================  =====================================  ================================
HMM features              fx fy fz mx my mz                      fx fy fz mx my mz
DMP states                rx ry rz                               fx fy fz rx ry rz
reward states (eq. 8/9)   fx fy fz mx my mz rx ry rz             fx fy fz mx my mz pz
========================  =====================================  ================================

Forces and moments are the F/T sensor's, in its frame, as recorded (N, N m). Rotations are
rotation vectors of the TCP orientation relative to the orientation at the skill's start,
expressed in that start (tool) frame (:func:`peghole_dmp.rotations.quaternions_to_rotvecs`,
continuous: no Euler or +-pi wraps), so R^s = 0 as the paper sets it. ``pz`` is the TCP height
(base z, m) relative to where the demonstration's insertion ended, so P^g = 0 as the paper
sets it. (Table 1 prints the insertion DMP state as {fx..mz}; the paper's text and the
brief define it as force and rotation, {fx, fy, fz, rx, ry, rz}, which is used here.)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from peghole_learner.recorder import BagError, DemoBag, Marker, read_demo_bag, topic_rates

#: The paper's rate for trajectories, classification and DMP steps (Hz).
DEMO_RATE_HZ = 50.0
#: The paper's four directions of the peg relative to the hole (deg).
DIRECTIONS_DEG = (30, 120, 210, 300)
SKILLS = ("hole_search", "peg_insertion")
HMM_FEATURES = ("fx", "fy", "fz", "mx", "my", "mz")
DMP_STATES = {"hole_search": ("rx", "ry", "rz"), "peg_insertion": ("fx", "fy", "fz", "rx", "ry", "rz")}
REWARD_STATES = {"hole_search": HMM_FEATURES + ("rx", "ry", "rz"), "peg_insertion": HMM_FEATURES + ("pz",)}
#: Window after the first contact over which the initial reaction is averaged (s).
CONTACT_WINDOW_S = 0.1
INDEX_NAME = "index.json"


# ---------------------------------------------------------------------------- resampling
def resample_boxcar(t_src, values, t_grid, width_s: float) -> np.ndarray:
    """Resample a stream onto a grid by averaging it over a window around each grid time.

    The stream is taken as piecewise linear between its samples and averaged exactly over
    ``[t - width_s / 2, t + width_s / 2]`` (narrowed symmetrically near the stream's ends). With ``width_s``
    equal to the grid period this is the anti-aliasing a plain pick-every-tenth-sample at 500
    Hz lacks (the boxcar nulls multiples of the grid rate), it is exact for linear signals, and
    it works for any source rate, above or below the grid's.

    Parameters
    ----------
    t_src : array-like, shape (n,)
        Sample times (s), non-decreasing; repeated times keep the last sample.
    values : array-like, shape (n,) or (n, d)
    t_grid : array-like, shape (m,)
        Grid times (s), inside ``[t_src[0], t_src[-1]]``.
    width_s : float
        Averaging window (s), > 0.

    Returns
    -------
    resampled : ndarray, shape (m,) or (m, d)

    Raises
    ------
    ValueError
        Fewer than two distinct sample times, decreasing times, grid times outside the stream,
        a non-positive width or non-finite values.
    """
    t = np.asarray(t_src, dtype=float)
    x = np.asarray(values, dtype=float)
    grid = np.asarray(t_grid, dtype=float)
    squeeze = x.ndim == 1
    x = x[:, None] if squeeze else x
    if t.ndim != 1 or x.shape[0] != t.shape[0]:
        raise ValueError(f"t_src (shape {t.shape}) and values (shape {np.shape(values)}) must have the same length")
    if not (math.isfinite(width_s) and width_s > 0):
        raise ValueError(f"width_s must be a positive duration (s), got {width_s!r}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(grid))):
        raise ValueError("times and values must be finite")
    if np.any(np.diff(t) < 0):
        raise ValueError("t_src must be non-decreasing")
    keep = np.append(np.diff(t) > 0, True)  # last of each run of equal times
    t, x = t[keep], x[keep]
    if len(t) < 2:
        raise ValueError(f"need at least two distinct sample times, got {len(t)}")
    if grid.size and (grid.min() < t[0] - 1e-9 or grid.max() > t[-1] + 1e-9):
        raise ValueError(f"grid [{grid.min():.6f}, {grid.max():.6f}] s lies outside the stream "
                         f"[{t[0]:.6f}, {t[-1]:.6f}] s")
    dt = np.diff(t)[:, None]
    cumulative = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(0.5 * (x[1:] + x[:-1]) * dt, axis=0)])

    def integral(tq: np.ndarray) -> np.ndarray:
        """Exact integral of the piecewise-linear stream from t[0] to tq (each tq in span)."""
        i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
        h = (tq - t[i])[:, None]
        slope = (x[i + 1] - x[i]) / (t[i + 1] - t[i])[:, None]
        return cumulative[i] + x[i] * h + 0.5 * slope * h * h

    # Near the stream's ends the window shrinks symmetrically (a one-sided window would shift
    # a sloped signal); at the very end it degenerates to linear interpolation.
    grid = np.clip(grid, t[0], t[-1])
    half = np.minimum(0.5 * width_s, np.minimum(grid - t[0], t[-1] - grid))
    averaged = (integral(grid + half) - integral(grid - half)) / np.maximum(2.0 * half, 1e-300)[:, None]
    at_edge = half < 1e-9
    if np.any(at_edge):
        interpolated = np.column_stack([np.interp(grid[at_edge], t, x[:, j]) for j in range(x.shape[1])])
        averaged[at_edge] = interpolated
    return averaged[:, 0] if squeeze else averaged


# ---------------------------------------------------------------------------- demonstrations
@dataclass(frozen=True)
class PhaseSpan:
    """One phase of a demonstration, from its marker to the next (s from the grid start)."""

    phase: str
    skill: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class SkillSegment:
    """One skill's part of a demonstration, on the 50 Hz grid (Table 1 state spaces).

    Attributes
    ----------
    t : ndarray, shape (m,)
        Seconds from the demonstration's grid start.
    hmm_features : ndarray, shape (m, 6)
        fx, fy, fz (N), mx, my, mz (N m), sensor frame.
    dmp_states : ndarray, shape (m, 3) for hole search, (m, 6) for peg insertion
        Named by :attr:`dmp_state_names`.
    reward_states : ndarray, shape (m, 9) for hole search, (m, 7) for peg insertion
        Named by :attr:`reward_state_names`.
    rotation : ndarray, shape (m, 3)
        rx, ry, rz (rad): TCP rotation relative to ``start_quaternion``, in that frame.
    start_quaternion : ndarray, shape (4,)
        TCP orientation (w, x, y, z), base frame, at the segment's first sample.
    tcp_position : ndarray, shape (m, 3)
        Base frame (m).
    goal_z : float
        TCP height (m) at the segment's last sample (``pz`` is measured from it).
    """

    skill: str
    start_index: int
    stop_index: int
    t: np.ndarray
    hmm_features: np.ndarray
    dmp_states: np.ndarray
    reward_states: np.ndarray
    rotation: np.ndarray
    start_quaternion: np.ndarray
    tcp_position: np.ndarray
    goal_z: float
    phases: tuple[str, ...]

    @property
    def dmp_state_names(self) -> tuple[str, ...]:
        return DMP_STATES[self.skill]

    @property
    def reward_state_names(self) -> tuple[str, ...]:
        return REWARD_STATES[self.skill]

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0


@dataclass(frozen=True)
class Demonstration:
    """A recorded demonstration on the 50 Hz grid.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Seconds from ``start_stamp_s`` (the first instant all streams cover), step 1/rate.
    start_stamp_s : float
        Wall-clock time (s since the epoch, sensor clock) of ``t = 0``.
    wrench : ndarray, shape (n, 6)
        fx, fy, fz, mx, my, mz, sensor frame, as recorded.
    joint_positions : ndarray, shape (n, 6)
        UR joint order (rad).
    tcp_position : ndarray, shape (n, 3)
    tcp_quaternion : ndarray, shape (n, 4)
        (w, x, y, z), base frame, sign-continuous.
    segments : dict of str to SkillSegment
        "hole_search" and/or "peg_insertion" (a demonstration that went straight into the hole
        has no hole search; a failed one may lack the insertion).
    initial_contact_reaction : ndarray, shape (6,) or None
        The wrench averaged over the first :data:`CONTACT_WINDOW_S` of the hole search (at the
        recorded rate): the paper's "reaction at the initial position" (Fig. 7). None without
        hole search.
    tilted_contact_reaction : ndarray, shape (6,) or None
        The wrench averaged over the last :data:`CONTACT_WINDOW_S` of the hole search (peg
        tilted, leading corner in the hole). On this cell a vertical peg pressed on the rim
        reacts alike from all four directions, the tilted contact separates them (the skills
        pipeline clusters on it).
    direction_deg : float
        The direction label the demonstration was recorded for (NaN when unknown).
    direction_staged : bool
        Whether that direction was actually staged (False: requested only; see
        ``start_azimuth_deg`` in index.json for the measured one).
    raw_wrench_t, raw_wrench : ndarray, shapes (n_raw,), (n_raw, 6)
        The wrench at its recorded rate, times relative to ``start_stamp_s``.
    """

    demo_id: str
    path: Path
    shape: str
    direction_deg: float
    direction_staged: bool
    seed: int
    success: bool
    reason: str
    rate_hz: float
    start_stamp_s: float
    t: np.ndarray
    wrench: np.ndarray
    joint_positions: np.ndarray
    tcp_position: np.ndarray
    tcp_quaternion: np.ndarray
    phase_spans: tuple[PhaseSpan, ...]
    segments: dict[str, SkillSegment]
    initial_contact_reaction: np.ndarray | None
    tilted_contact_reaction: np.ndarray | None
    raw_wrench_t: np.ndarray
    raw_wrench: np.ndarray
    recorded_rates_hz: dict[str, float] = field(default_factory=dict)

    def skill(self, name: str) -> SkillSegment:
        """The segment of skill ``name``.

        Raises
        ------
        KeyError
            Naming the skills this demonstration has.
        """
        if name not in self.segments:
            raise KeyError(f"demonstration {self.demo_id} has no {name!r} segment (has {sorted(self.segments)})")
        return self.segments[name]


def _phase_spans(markers: list[Marker], t0: float, t_end: float) -> tuple[PhaseSpan, ...]:
    """Phase spans from the phase markers; each lasts until the next marker of any event."""
    events = [m for m in markers if m.event in ("phase", "end")]
    spans = []
    for k, marker in enumerate(events):
        if marker.event != "phase":
            continue
        end = events[k + 1].stamp_s if k + 1 < len(events) else t_end + t0
        spans.append(PhaseSpan(marker.phase, marker.skill, marker.stamp_s - t0, end - t0))
    return tuple(spans)


def _skill_windows(spans: tuple[PhaseSpan, ...]) -> dict[str, tuple[float, float, tuple[str, ...]]]:
    """(start, end, phases) of each skill's last contiguous run of spans.

    The last run is the attempt that counted: after a retry (the teacher lifts and searches
    again) the earlier runs are the failed attempts."""
    windows: dict[str, tuple[float, float, tuple[str, ...]]] = {}
    k = 0
    while k < len(spans):
        skill = spans[k].skill
        j = k
        while j + 1 < len(spans) and spans[j + 1].skill == skill:
            j += 1
        if skill in SKILLS:
            windows[skill] = (spans[k].start_s, spans[j].end_s, tuple(s.phase for s in spans[k:j + 1]))
        k = j + 1
    return windows


def _segment(skill: str, idx: np.ndarray, t: np.ndarray, wrench: np.ndarray, position: np.ndarray,
             quaternion: np.ndarray, phases: tuple[str, ...]) -> SkillSegment:
    from peghole_dmp.rotations import quaternions_to_rotvecs

    w = wrench[idx]
    rotation = quaternions_to_rotvecs(quaternion[idx], reference=quaternion[idx[0]], frame="body")
    goal_z = float(position[idx[-1], 2])
    if skill == "hole_search":
        dmp = rotation
        reward = np.hstack([w, rotation])
    else:
        dmp = np.hstack([w[:, :3], rotation])
        reward = np.hstack([w, (position[idx, 2] - goal_z)[:, None]])
    return SkillSegment(skill, int(idx[0]), int(idx[-1]) + 1, t[idx], w, dmp, reward, rotation,
                        quaternion[idx[0]].copy(), position[idx], goal_z, phases)


def demonstration_from_bag(bag: DemoBag, rate_hz: float = DEMO_RATE_HZ,
                           contact_window_s: float = CONTACT_WINDOW_S) -> Demonstration:
    """Build a :class:`Demonstration` from a bag's arrays (see :func:`load_demonstration`)."""
    from peghole_dmp.rotations import make_quaternions_continuous, normalize_quaternions

    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive rate, got {rate_hz!r}")
    path = bag.path
    starts = [m for m in bag.markers if m.event == "start"]
    if not starts:
        raise BagError(f"bag {path} has no start marker: not a demonstration recorded by demo_recorder")
    start = starts[0]
    ends = [m for m in bag.markers if m.event == "end"]
    for name, stream_t in (("wrench", bag.wrench_t), ("joint states", bag.joint_t), ("tcp pose", bag.tcp_t)):
        if len(stream_t) < 2:
            raise BagError(f"bag {path}: only {len(stream_t)} {name} message(s)")
    t0 = max(bag.wrench_t[0], bag.joint_t[0], bag.tcp_t[0])
    t1 = min(bag.wrench_t[-1], bag.joint_t[-1], bag.tcp_t[-1])
    if t1 - t0 < 2.0 / rate_hz:
        raise BagError(f"bag {path}: the streams overlap for {max(0.0, t1 - t0):.3f} s only")
    n = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    grid = t0 + np.arange(n) / rate_hz
    period = 1.0 / rate_hz
    wrench = resample_boxcar(bag.wrench_t, bag.wrench, grid, period)
    joints = resample_boxcar(bag.joint_t, bag.joint_positions, grid, period)
    position = resample_boxcar(bag.tcp_t, bag.tcp_position, grid, period)
    # Averaging quaternion components is accurate for the small rotation within one window,
    # once q and -q are made consistent; renormalised afterwards.
    quaternion = normalize_quaternions(resample_boxcar(bag.tcp_t, make_quaternions_continuous(bag.tcp_quaternion),
                                                       grid, period))
    t = grid - t0
    spans = _phase_spans(bag.markers, t0, t1 - t0)
    segments = {}
    for skill, (s0, s1, phases) in _skill_windows(spans).items():
        idx = np.flatnonzero((t >= s0 - 1e-9) & (t < s1 - 1e-9))
        if len(idx) >= 2:  # a skill needs at least two samples to have a motion
            segments[skill] = _segment(skill, idx, t, wrench, position, quaternion, phases)
    contact = tilted = None
    if "hole_search" in segments:
        search = segments["hole_search"]
        c0, c1 = t0 + search.t[0], t0 + search.t[-1]
        first = (bag.wrench_t >= c0) & (bag.wrench_t < c0 + contact_window_s)
        last = (bag.wrench_t > c1 - contact_window_s) & (bag.wrench_t <= c1)
        contact = bag.wrench[first].mean(axis=0) if first.any() else search.hmm_features[0]
        tilted = bag.wrench[last].mean(axis=0) if last.any() else search.hmm_features[-1]
    end = ends[-1] if ends else None
    rates = {topic: round(s.header_rate_hz if not math.isnan(s.header_rate_hz) else s.rate_hz, 2)
             for topic, s in bag.report.topics.items() if s.expected_rate_hz}
    return Demonstration(
        demo_id=start.demo_id or path.name, path=path, shape=start.shape, direction_deg=float(start.direction_deg),
        direction_staged=bool(start.direction_staged), seed=int(start.seed),
        success=bool(end.success) if end else False,
        reason=(end.reason if end else bag.report.custom_data.get("reason", "no end marker")),
        rate_hz=float(rate_hz), start_stamp_s=bag.t_ref_ns * 1e-9 + float(t0), t=t, wrench=wrench, joint_positions=joints,
        tcp_position=position, tcp_quaternion=quaternion, phase_spans=spans, segments=segments,
        initial_contact_reaction=contact, tilted_contact_reaction=tilted, raw_wrench_t=bag.wrench_t - t0, raw_wrench=bag.wrench,
        recorded_rates_hz=rates)


def load_demonstration(path: str | Path, rate_hz: float = DEMO_RATE_HZ,
                       contact_window_s: float = CONTACT_WINDOW_S) -> Demonstration:
    """Load one demonstration bag, resampled to ``rate_hz`` (the paper's 50 Hz by default).

    Parameters
    ----------
    path : path
        The bag directory (with metadata.yaml and the .mcap).
    rate_hz : float
        Grid rate (Hz), whatever the recording rate.
    contact_window_s : float
        Window (s) after the hole search's start for :attr:`Demonstration.initial_contact_reaction`.

    Raises
    ------
    BagError
        (a ValueError) missing, incomplete or corrupt bag, a topic missing, no start marker.
    """
    return demonstration_from_bag(read_demo_bag(path), rate_hz, contact_window_s)


def read_index(root: str | Path) -> dict:
    """The ``index.json`` of a demonstrations directory.

    Raises
    ------
    FileNotFoundError
        When the directory has no index.json.
    ValueError
        When it is not a demonstrations index.
    """
    root = Path(root)
    path = root / INDEX_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: not a demonstrations directory (see `peghole demos record`)")
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(index, dict) or not isinstance(index.get("demos"), list):
        raise ValueError(f"{path} has no 'demos' list")
    return index


def load_demonstrations(root: str | Path, rate_hz: float = DEMO_RATE_HZ, successful_only: bool = False,
                        contact_window_s: float = CONTACT_WINDOW_S) -> list[Demonstration]:
    """Load every demonstration listed in ``root/index.json``, in recording order.

    Raises
    ------
    FileNotFoundError, ValueError
        No or a malformed index; a listed bag missing or corrupt (BagError names it).
    """
    root = Path(root)
    demos = []
    for entry in read_index(root)["demos"]:
        if successful_only and not entry.get("success", False):
            continue
        try:
            rel = entry["path"]
        except (KeyError, TypeError):
            raise ValueError(f"{root / INDEX_NAME}: entry without 'path': {entry!r}") from None
        demos.append(load_demonstration(root / rel, rate_hz, contact_window_s))
    return demos


# ---------------------------------------------------------------------------- recording driver
def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def _wait_for(condition, timeout_s: float, what: str, processes=()) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        for proc in processes:
            if not proc.alive():
                raise RuntimeError(f"{proc.name} died while waiting for {what}; its log:\n{proc.log_text()[-3000:]}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not within {timeout_s:g} s")
        time.sleep(0.01)


def _missing_messages(stats) -> int | None:
    """Messages missing from a periodic topic: header-stamp span times the expected rate, less
    what the bag holds (the bridge stamps exactly one period apart, so gaps are losses)."""
    if not stats.expected_rate_hz or math.isnan(stats.header_rate_hz) or stats.count < 2:
        return None
    span_s = (stats.count - 1) / stats.header_rate_hz
    return int(round(span_s * stats.expected_rate_hz)) + 1 - stats.count


_INDEX_TOPIC_KEYS = ("type", "count", "rate_hz", "header_rate_hz", "period_rate_hz", "gap_s", "stream_rate_hz")


def _topic_entry(stats) -> dict:
    """A topic's figures in the demos index: the bag report's, and the messages missing."""
    figures = stats.as_dict()
    return {**{k: figures[k] for k in _INDEX_TOPIC_KEYS}, "missing": _missing_messages(stats)}


def _index_entry(demo_id: str, index: int, direction: float, seed: int, episode, bag: DemoBag,
                 demo: Demonstration, bridge_skipped_steps: int | None) -> dict:
    return {
        "demo_id": demo_id, "index": index, "path": demo_id, "shape": episode.shape, "direction_deg": direction,
        "direction_staged": episode.direction_staged, "start_azimuth_deg": round(episode.start_azimuth_deg, 2),
        "seed": seed, "success": bool(episode.success), "reason": episode.reason,
        "duration_s": round(episode.duration_s, 3), "max_force_n": round(episode.max_force_n, 2),
        "insertion_depth_mm": episode.insertion_depth_mm, "max_penetration_mm": episode.max_penetration_mm,
        "phases": [{"phase": s.phase, "skill": s.skill, "start_s": round(s.start_s, 4), "end_s": round(s.end_s, 4)}
                   for s in demo.phase_spans],
        "segments": {k: {"start_s": round(float(v.t[0]), 4), "end_s": round(float(v.t[-1]), 4), "samples_50hz": len(v.t)}
                     for k, v in demo.segments.items()},
        "topics": {topic: _topic_entry(s) for topic, s in bag.report.topics.items()},
        # Physics steps (1 kHz) the bridge skipped to stay in real time during the demo
        # (from /diagnostics, +-0.5 s): each costs half a 500 Hz message the recorder never saw.
        "bridge_skipped_steps": bridge_skipped_steps,
        "bag_duration_s": round(bag.report.duration_s, 3),
        "rate_problems": bag.report.rate_problems(),
    }


def record_demonstrations(shape: str, per_direction: int, seed: int, out: str | Path,
                          directions=DIRECTIONS_DEG, domain_id: int | None = None, quiet: bool = False,
                          episode_timeout_s: float = 35.0, realtime_priority: int = 10) -> dict:
    """Record ``per_direction`` teaching demonstrations per direction on the node graph.

    Starts the sim bridge and the demo recorder as processes on a leased ROS domain (loopback
    only), runs the teaching stand-in in real time, one bag per demonstration, and verifies each
    bag by reading it back (every message deserialised, rates measured, loader run).

    With ``realtime_priority`` > 0 the bridge, the recorder and this process (the teaching
    hand's 500 Hz loop) run under SCHED_FIFO, as the UR driver does on a real-time robot PC:
    on a loaded 2-core machine the 500 Hz streams otherwise lose messages and the hand lags
    (measured). 0 runs everything with normal scheduling.

    Returns
    -------
    summary : dict
        Counts per direction, successes, failures with reasons, durations, recording rates.
    """
    from peghole_sim_bridge.shapes import ShapeCatalogue

    if per_direction < 1:
        raise ValueError(f"--per-direction must be at least 1, got {per_direction}")
    if seed < 0:
        raise ValueError(f"--seed must be non-negative, got {seed}")
    if not 0 <= int(realtime_priority) <= 99:
        raise ValueError(f"--realtime-priority must be within 0-99, got {realtime_priority}")
    directions = [float(d) for d in directions]
    if not directions or any(not math.isfinite(d) for d in directions):
        raise ValueError(f"directions must be finite angles (deg), got {directions!r}")
    ShapeCatalogue.from_yaml()[shape]  # validates the name before starting anything
    out = Path(out).resolve()
    if (out / INDEX_NAME).exists():
        raise ValueError(f"{out} already holds demonstrations ({INDEX_NAME}); choose another --out")
    plan = [(d, k) for d in directions for k in range(per_direction)]
    demo_ids = [f"{shape}_d{d:g}_{k}" for d, k in plan]
    clashes = [i for i in demo_ids if (out / i).exists()]
    if clashes:
        raise ValueError(f"{out} already has bag directories {clashes[:3]}...; choose another --out")
    out.mkdir(parents=True, exist_ok=True)

    # Loopback only, on a domain of our own, before rclpy is imported anywhere.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from peghole_sim_bridge.ros_processes import clean_fastdds_shm, lease_domain_id, start_node

    lease = lease_domain_id(f"{domain_id}-{domain_id}" if domain_id is not None
                            else os.environ.get("PEGHOLE_DEMOS_DOMAINS", "60-99"))
    os.environ["ROS_DOMAIN_ID"] = str(lease.domain_id)
    logs = out / "logs"
    t_start = time.monotonic()
    processes = []
    entries: list[dict] = []
    reports = []
    index = {"shape": shape, "per_direction": per_direction, "seed": seed, "directions_deg": directions,
             "rate_hz_loader": DEMO_RATE_HZ, "demos": entries}
    # The nodes' hard lifetime (their guard should this process die): every episode at its
    # timeout plus the bag's close and read-back (48 demonstrations take 15-16 min in real time,
    # more than start_node's default 15 min, which cut the 47th).
    lifetime = len(plan) * (episode_timeout_s + 30.0) + 300.0
    try:
        # The camera is not recorded: not rendering it leaves the CPU to the 1 kHz physics.
        processes.append(start_node("sim_bridge", "sim_bridge", lease.domain_id, logs, params_file="sim_bridge.yaml",
                                    parameters={"camera_enabled": False, "realtime_priority": int(realtime_priority)},
                                    max_lifetime_s=lifetime))
        processes.append(start_node("demo_recorder", "demo_recorder", lease.domain_id, logs,
                                    params_file="recorder.yaml",
                                    parameters={"output_dir": str(out), "realtime_priority": int(realtime_priority)},
                                    max_lifetime_s=lifetime))
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from peghole_interfaces.msg import DemoMarker
        from peghole_learner.recorder import JOINT_STATES_TOPIC, MARKER_TOPIC, TCP_POSE_TOPIC, WRENCH_TOPIC
        from peghole_sim_bridge.ros_processes import apply_realtime_priority
        from peghole_sim_bridge.teacher_client import SpinningNode, TeacherClient

        staged = True  # the reset service stages each start offset toward its direction
        with SpinningNode(TeacherClient) as client:
            markers = client.create_publisher(DemoMarker, MARKER_TOPIC,
                                              QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
            bridge_status: dict = {}

            def on_diagnostics(msg) -> None:
                for status in msg.status:
                    if status.name.startswith("sim_bridge"):
                        bridge_status.update({kv.key: kv.value for kv in status.values})
                        bridge_status["stamp_ns"] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

            client.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)

            def skipped_steps() -> int | None:
                value = bridge_status.get("skipped_steps")
                return None if value is None else int(value)

            client.wait_ready(timeout=30.0)
            # The bridge's skipped-step count before the first demonstration (else it has none).
            try:
                _wait_for(lambda: "skipped_steps" in bridge_status, 10.0, "the bridge's diagnostics", processes)
            except TimeoutError:
                pass  # recorded as unknown (null) per demonstration
            scheduling = "normal"
            if realtime_priority:
                # After the executor thread started: every thread of this process is switched.
                why_not = apply_realtime_priority(int(realtime_priority))
                scheduling = why_not or f"SCHED_FIFO {int(realtime_priority)} (bridge, recorder, teaching hand)"
            index["scheduling"] = scheduling
            # The recorder is ready when it subscribes to everything (graph view; >= 2 where
            # the teacher subscribes too).
            _wait_for(lambda: markers.get_subscription_count() >= 1
                      and client.count_subscribers(JOINT_STATES_TOPIC) >= 2
                      and client.count_subscribers(WRENCH_TOPIC) >= 2
                      and client.count_subscribers(TCP_POSE_TOPIC) >= 1, 30.0, "the demo recorder's subscriptions",
                      processes)

            def publish(event: str, demo_id: str, demo_index: int, direction: float, demo_seed: int,
                        stamp_ns: int | None = None, **fields) -> None:
                msg = DemoMarker(event=event, demo_index=demo_index, demo_id=demo_id, shape=shape,
                                 direction_deg=direction, direction_staged=staged, seed=demo_seed, **fields)
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns or time.time_ns(), 1_000_000_000)
                markers.publish(msg)

            from tqdm import tqdm

            bar = tqdm(total=len(plan), desc=f"demos {shape}", file=sys.stderr, disable=quiet, dynamic_ncols=True)
            for demo_index, ((direction, _k), demo_id) in enumerate(zip(plan, demo_ids)):
                demo_seed = seed + demo_index
                bag_dir = out / demo_id
                skipped_before = skipped_steps()
                publish("start", demo_id, demo_index, direction, demo_seed)
                _wait_for(lambda: (bag_dir / f"{demo_id}.mcap").exists(), 10.0,
                          f"the recorder to open {bag_dir}", processes)

                def on_phase(phase: str, skill: str, stamp_ns: int, _id=demo_id, _i=demo_index, _d=direction,
                             _s=demo_seed) -> None:
                    # Stamped when the teacher entered the phase (its control loop), not when sent.
                    publish("phase", _id, _i, _d, _s, stamp_ns=stamp_ns, phase=phase, skill=skill)

                episode = client.run_episode(shape, demo_seed, timeout_s=episode_timeout_s, direction_deg=direction,
                                             on_phase=on_phase)
                publish("end", demo_id, demo_index, direction, demo_seed, success=bool(episode.success),
                        reason=episode.reason)
                _wait_for(lambda: (bag_dir / "metadata.yaml").exists(), 15.0, f"the recorder to close {bag_dir}",
                          processes)
                bag = read_demo_bag(bag_dir)
                demo = demonstration_from_bag(bag)
                reports.append(bag.report)
                # The bridge's count of a time after the demonstration ended (its diagnostics come at 2 Hz).
                end_ns = time.time_ns()
                try:
                    _wait_for(lambda: bridge_status.get("stamp_ns", 0) > end_ns, 3.0, "the bridge's diagnostics")
                except TimeoutError:
                    pass  # the count stays the last one known: possibly short of the demo's last second
                skipped_after = skipped_steps()
                skipped = (None if skipped_before is None or skipped_after is None
                           else skipped_after - skipped_before)
                entries.append(_index_entry(demo_id, demo_index, direction, demo_seed, episode, bag, demo, skipped))
                _write_json_atomic(out / INDEX_NAME, index)  # a crash keeps what was recorded
                bar.set_postfix_str(f"{demo_id} {'ok' if episode.success else 'FAILED'}")
                bar.update(1)
                for proc in processes:
                    if not proc.alive():
                        raise RuntimeError(f"{proc.name} died; its log:\n{proc.log_text()[-3000:]}")
            bar.close()
    finally:
        exit_codes = {}
        for proc in reversed(processes):
            try:
                exit_codes[proc.name] = proc.stop()
            except AssertionError as exc:
                exit_codes[proc.name] = f"{exc}"
        lease.release()
        clean_fastdds_shm()
    index["recorder_exit_codes"] = exit_codes
    _write_json_atomic(out / INDEX_NAME, index)
    return _summary(index, reports, out, time.monotonic() - t_start, lease.domain_id)


def _summary(index: dict, reports, out: Path, wall_s: float, domain_id: int) -> dict:
    entries = index["demos"]
    per_direction = {}
    for d in index["directions_deg"]:
        mine = [e for e in entries if e["direction_deg"] == d]
        per_direction[f"{d:g}"] = {
            "demos": len(mine), "successes": sum(e["success"] for e in mine),
            "mean_duration_s": round(float(np.mean([e["duration_s"] for e in mine])), 2) if mine else None,
            "start_azimuth_deg": [e["start_azimuth_deg"] for e in mine],
        }
    staged = all(e["direction_staged"] for e in entries) if entries else False
    rate_problems = [f"{e['demo_id']}: {p}" for e in entries for p in e["rate_problems"]]
    missing: dict[str, int] = {}
    for e in entries:
        for topic, t in e["topics"].items():
            if t.get("missing") is not None:
                missing[topic] = missing.get(topic, 0) + t["missing"]
    summary = {
        "command": "peghole demos record",
        "shape": index["shape"], "demos_per_direction": index["per_direction"], "seed": index["seed"],
        "out": str(out), "index": str(out / INDEX_NAME), "ros_domain_id": domain_id,
        "demos": len(entries),
        "successes": sum(e["success"] for e in entries),
        "failures": [{"demo_id": e["demo_id"], "direction_deg": e["direction_deg"], "seed": e["seed"],
                      "reason": e["reason"]} for e in entries if not e["success"]],
        "per_direction": per_direction,
        "mean_duration_s": round(float(np.mean([e["duration_s"] for e in entries])), 2) if entries else None,
        "wall_time_s": round(wall_s, 1),
        "directions_staged": staged,
        "direction_note": ("each peg started 5-10 mm from the true hole toward its direction (+-8 deg), "
                           "staged by the reset service; start_azimuth_deg is where each peg really started"),
        "bags_verified": len(reports),
        "bag_format": {"version": sorted({r.version for r in reports}), "storage": sorted({r.storage for r in reports})},
        "recording_rates_hz": topic_rates(reports),
        "rate_problems": rate_problems,
        "missing_messages": missing,
        "bridge_skipped_steps": sum(e["bridge_skipped_steps"] or 0 for e in entries),
        "scheduling": index.get("scheduling", ""),
        "recorder_exit_codes": index.get("recorder_exit_codes", {}),
    }
    summary["ok"] = len(reports) == len(entries) and not rate_problems
    return summary


# ---------------------------------------------------------------------------- CLI handlers
def _print_record(summary: dict) -> None:
    print(f"{summary['demos']} demonstrations of {summary['shape']} in {summary['out']} "
          f"({summary['successes']} inserted, mean {summary['mean_duration_s']} s, wall {summary['wall_time_s']} s)")
    for d, r in summary["per_direction"].items():
        print(f"  direction {d:>5s} deg: {r['successes']}/{r['demos']} inserted")
    for f in summary["failures"]:
        print(f"  FAILED {f['demo_id']} (seed {f['seed']}): {f['reason']}")
    for topic, r in summary["recording_rates_hz"].items():
        if r.get("expected_rate_hz"):
            print(f"  {topic}: {r.get('header_rate_hz_mean', r.get('rate_hz_mean'))} Hz (expected {r['expected_rate_hz']:g})")
    print(f"  {summary['direction_note']}")


def cmd_record(args: argparse.Namespace) -> dict:
    """``peghole demos record``."""
    directions = [float(x) for x in str(args.directions).split(",") if x.strip()]
    summary = record_demonstrations(args.shape, args.per_direction, args.seed, args.out, directions=directions,
                                    domain_id=args.domain_id, quiet=args.quiet,
                                    realtime_priority=args.realtime_priority)
    if not args.json:
        _print_record(summary)
    return summary


def verify_demonstrations(root: str | Path, tolerance: float = 0.05) -> dict:
    """Re-read every bag of ``root/index.json`` (all messages deserialised) and check rates."""
    root = Path(root)
    index = read_index(root)
    per_demo, reports, errors = [], [], []
    for entry in index["demos"]:
        try:
            bag = read_demo_bag(root / entry["path"])
            demo = demonstration_from_bag(bag)
        except (BagError, KeyError) as exc:
            errors.append(f"{entry.get('demo_id', entry)}: {exc}")
            continue
        reports.append(bag.report)
        per_demo.append({"demo_id": entry["demo_id"], "direction_deg": entry.get("direction_deg"),
                         "success": demo.success, "messages": bag.report.deserialised,
                         "rate_problems": bag.report.rate_problems(tolerance),
                         "segments": {k: len(v.t) for k, v in demo.segments.items()}})
    problems = [f"{d['demo_id']}: {p}" for d in per_demo for p in d["rate_problems"]]
    return {"command": "peghole demos info", "root": str(root), "demos": len(index["demos"]),
            "bags_verified": len(reports), "errors": errors, "rate_problems": problems,
            "recording_rates_hz": topic_rates(reports), "per_demo": per_demo,
            "ok": not errors and not problems}


def cmd_info(args: argparse.Namespace) -> dict:
    """``peghole demos info``."""
    result = verify_demonstrations(args.dir)
    if not args.json:
        print(f"{result['bags_verified']}/{result['demos']} bags read back in {result['root']}")
        for topic, r in result["recording_rates_hz"].items():
            print(f"  {topic}: {r['messages']} messages, {r.get('header_rate_hz_mean', r.get('rate_hz_mean'))} Hz")
        for line in result["errors"] + result["rate_problems"]:
            print(f"  PROBLEM {line}")
    return result


def describe(demo: Demonstration) -> dict:
    """A JSON-able description of a loaded demonstration (shapes, segments, reaction)."""
    return {
        "demo_id": demo.demo_id, "path": str(demo.path), "shape": demo.shape, "direction_deg": demo.direction_deg,
        "direction_staged": demo.direction_staged, "seed": demo.seed, "success": demo.success, "reason": demo.reason,
        "rate_hz": demo.rate_hz, "samples": len(demo.t), "duration_s": round(float(demo.t[-1]), 3),
        "recorded_rates_hz": demo.recorded_rates_hz,
        "phases": [[s.phase, s.skill, round(s.start_s, 3), round(s.end_s, 3)] for s in demo.phase_spans],
        "segments": {k: {"samples": len(v.t), "start_s": round(float(v.t[0]), 3), "end_s": round(float(v.t[-1]), 3),
                         "phases": list(v.phases),
                         "hmm_features": list(v.hmm_features.shape), "dmp_states": list(v.dmp_states.shape),
                         "dmp_state_names": list(v.dmp_state_names), "reward_states": list(v.reward_states.shape),
                         "reward_state_names": list(v.reward_state_names),
                         "rotation_range_deg": np.round(np.degrees(np.ptp(v.rotation, axis=0)), 2).tolist()}
                     for k, v in demo.segments.items()},
        "initial_contact_reaction": None if demo.initial_contact_reaction is None
        else np.round(demo.initial_contact_reaction, 4).tolist(),
        "tilted_contact_reaction": None if demo.tilted_contact_reaction is None
        else np.round(demo.tilted_contact_reaction, 4).tolist(),
    }


def cmd_show(args: argparse.Namespace) -> dict:
    """``peghole demos show``: load one demonstration bag (or every one of a directory)."""
    path = Path(args.path)
    if (path / INDEX_NAME).is_file():
        result = {"demos": [describe(d) for d in load_demonstrations(path)]}
    else:
        result = describe(load_demonstration(path))
    if not args.json:
        for d in result.get("demos", [result]):
            segs = ", ".join(f"{k} {v['samples']} samples" for k, v in d["segments"].items())
            print(f"{d['demo_id']}: {d['samples']} samples at {d['rate_hz']:g} Hz, direction {d['direction_deg']:g} deg, "
                  f"{'inserted' if d['success'] else 'FAILED ' + d['reason']}; {segs}; "
                  f"contact reaction {d['initial_contact_reaction']}")
    return result
