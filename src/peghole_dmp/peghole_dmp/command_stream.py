"""A fixed-rate command thread that keeps its deadlines, measures its jitter, and can tick early.

:class:`CommandStream` calls ``tick(now_ns)`` at absolute deadlines ``t0 + k * period`` (no drift:
a late tick does not shift the later ones) from a dedicated thread while a run is active, and
only polls ``on_idle`` (every ``idle_period_s``) between runs: nothing is published then.

Waiting for a deadline goes through ``wait(timeout_s)``: by default a wait on an event with the
time left to the absolute deadline (CPython waits with ``sem_clockwait`` on CLOCK_MONOTONIC),
which :meth:`CommandStream.wake` cuts short; the skill-execution node passes a wait on its input
subscriptions instead (it takes the sensor messages on this thread and asks for an immediate
tick when a wrench sample breaks a safety limit). A wait that returns True runs an urgent tick
at once, so that a stop can start within a fraction of a command period of the sample's arrival
instead of at the next deadline; the schedule then re-phases to ``urgent + period``, so that
setpoints never come closer than a period. A wait returning False before the deadline just
waits again.

Measured per scheduled tick: the lateness of the wake-up against its deadline (the jitter), and
the time spent in ``tick``. A wake-up later than a whole period is an overrun: the missed
deadlines are skipped (counted), not caught up with a burst of setpoints. A wake-up later than
``stall_s`` (the inputs' stale limit; default :data:`STALL_S`) is also counted as a stall, of
one of two kinds, told apart by the process's CPU time since the previous tick started:
``stalls`` when the process hardly ran (under :data:`STARVED_CPU_FRACTION` of the gap: the
machine did not give it a core), ``busy_stalls`` when it ran and something in it (another
thread holding the interpreter, a long callback, a garbage collection) kept this thread waiting.
The first is the machine's, the second the node's own. No rclpy import.
"""
from __future__ import annotations

import os
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable

import numpy as np

#: A wake-up later than this (s) is a stall of the thread, not jitter: the nodes' stale-input limit.
STALL_S = 0.1
#: A stall during which the process used less CPU time than this fraction of the gap was starved.
STARVED_CPU_FRACTION = 0.25

__all__ = ["CommandStream", "RollingStats", "apply_realtime_priority"]


class RollingStats:
    """The last ``size`` samples of a quantity, with percentiles (thread-safe enough: one writer)."""

    def __init__(self, size: int = 5000):
        self._values: deque = deque(maxlen=int(size))
        self.count = 0
        self.max = 0.0

    def add(self, value: float) -> None:
        self._values.append(value)
        self.count += 1
        if value > self.max:
            self.max = value

    def clear(self) -> None:
        self._values.clear()
        self.count = 0
        self.max = 0.0

    def percentile(self, q: float) -> float:
        values = list(self._values)
        return float(np.percentile(values, q)) if values else 0.0

    def __len__(self) -> int:
        return len(self._values)


class CommandStream:
    """Runs ``tick`` every ``period_s`` while active (see the module docstring).

    Parameters
    ----------
    period_s : float
        Command period (s).
    tick : callable(now_ns: int) -> bool
        Called on the stream's thread with the monotonic time of the tick; returns False when
        the run is over (the stream goes idle after this tick).
    on_error : callable(str), optional
        Called with the traceback when ``tick`` raises (the stream then goes idle).
    window : int
        Samples kept for the jitter and tick-time percentiles.
    stall_s : float
        A scheduled wake-up later than this (s) is a stall (see the module docstring).
    """

    def __init__(self, period_s: float, tick: Callable[[int], bool], on_error: Callable[[str], None] | None = None,
                 window: int = 5000, name: str = "command-stream", wait: Callable[[float], bool] | None = None,
                 on_idle: Callable[[], None] | None = None, idle_period_s: float = 0.05,
                 stall_s: float = STALL_S):
        if not period_s > 0.0:
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        if not stall_s > period_s:
            raise ValueError(f"stall_s must be longer than the period {period_s!r}, got {stall_s!r}")
        self.stall_ns = int(round(stall_s * 1e9))
        self.period_ns = int(round(period_s * 1e9))
        self._tick = tick
        self._on_error = on_error
        self._on_idle = on_idle
        self._idle_period_s = float(idle_period_s)
        self._cond = threading.Condition()
        self._urgent = threading.Event()
        self._wait = wait if wait is not None else self._urgent.wait
        self._active = False
        self._shutdown = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.jitter_us = RollingStats(window)  # lateness of scheduled wake-ups (us)
        self.tick_us = RollingStats(window)  # time spent in tick (us)
        self._tick_times: deque = deque(maxlen=1001)  # monotonic ns of the last ticks (rate)
        self.ticks = 0
        self.urgent_ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.stalls = 0
        self.busy_stalls = 0
        self.runs = 0

    # ------------------------------------------------------------------ control
    def start(self) -> None:
        self._thread.start()

    @property
    def thread(self) -> threading.Thread:
        return self._thread

    @property
    def active(self) -> bool:
        return self._active

    def activate(self) -> None:
        """Start streaming: the first tick runs at once, then every period."""
        with self._cond:
            self._urgent.clear()
            self._active = True
            self.runs += 1
            self._cond.notify_all()

    def wake(self) -> None:
        """Run a tick now (from any thread), e.g. on an input that breaks a safety limit."""
        if self._active:
            self._urgent.set()

    def shutdown(self, timeout: float = 2.0) -> bool:
        """Stop the thread (after its current tick); True when it ended within ``timeout``."""
        with self._cond:
            self._shutdown = True
            self._active = False
            self._cond.notify_all()
        self._urgent.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def stats(self) -> dict:
        """Rate over the last (up to) 1000 ticks, jitter and tick time percentiles, counters."""
        times = list(self._tick_times)
        rate = 0.0
        if len(times) >= 2 and times[-1] > times[0]:
            rate = (len(times) - 1) / ((times[-1] - times[0]) * 1e-9)
        j, k = self.jitter_us, self.tick_us
        return {
            "active": self._active, "ticks": self.ticks, "urgent_ticks": self.urgent_ticks,
            "overruns": self.overruns, "skipped_deadlines": self.skipped, "stalls": self.stalls,
            "busy_stalls": self.busy_stalls, "runs": self.runs,
            "rate_hz": round(rate, 2),
            "jitter_ms_p50": round(j.percentile(50) * 1e-3, 4), "jitter_ms_p99": round(j.percentile(99) * 1e-3, 4),
            "jitter_ms_max": round(j.max * 1e-3, 4),
            "tick_ms_p50": round(k.percentile(50) * 1e-3, 4), "tick_ms_p99": round(k.percentile(99) * 1e-3, 4),
            "tick_ms_max": round(k.max * 1e-3, 4),
        }

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        try:
            self._loop()
        except Exception:  # noqa: BLE001 - the thread must not die silently
            self._active = False
            if self._on_error is not None:
                self._on_error(traceback.format_exc())

    def _loop(self) -> None:
        period = self.period_ns
        stall_ns = self.stall_ns
        clock = time.monotonic_ns
        cpu_clock = time.process_time_ns  # the whole process: every thread's CPU time
        while True:
            with self._cond:
                while not self._active and not self._shutdown:
                    self._cond.wait(self._idle_period_s if self._on_idle is not None else None)
                    if self._on_idle is not None and not self._active and not self._shutdown:
                        self._cond.release()
                        try:
                            self._on_idle()
                        finally:
                            self._cond.acquire()
                if self._shutdown:
                    return
                generation = self.runs
            deadline = clock()  # the first tick of a run: at once
            last_start, last_cpu = deadline, cpu_clock()  # the previous tick's start: on time then
            self._tick_times.clear()
            while self._active and not self._shutdown:
                now = clock()
                urgent = False
                remaining = deadline - now
                if remaining > 0:
                    urgent = bool(self._wait(remaining * 1e-9))
                    now = clock()
                    if not urgent and now < deadline:
                        continue  # woken by an input before the deadline: wait again
                elif self._urgent.is_set():
                    urgent = True
                if self._shutdown:
                    return
                if urgent:
                    self._urgent.clear()
                    if now < deadline:
                        self.urgent_ticks += 1
                    else:
                        urgent = False  # the deadline came anyway: an ordinary tick
                if not urgent:
                    late = now - deadline
                    self.jitter_us.add(late * 1e-3)
                    if late >= period:
                        missed = late // period
                        self.overruns += 1
                        self.skipped += int(missed)
                        if late > stall_ns:
                            if cpu_clock() - last_cpu < STARVED_CPU_FRACTION * (now - last_start):
                                self.stalls += 1  # the process hardly ran: no core for it
                            else:
                                self.busy_stalls += 1  # it ran: its own work held this thread
                        deadline += missed * period
                last_start, last_cpu = now, cpu_clock()
                try:
                    keep = self._tick(now)
                except Exception:  # noqa: BLE001 - report, stop streaming; the owner decides
                    keep = False
                    if self._on_error is not None:
                        self._on_error(traceback.format_exc())
                done = clock()
                self.ticks += 1
                self.tick_us.add((done - now) * 1e-3)
                self._tick_times.append(now)
                deadline = (now if urgent else deadline) + period
                if not keep:
                    with self._cond:
                        if self.runs == generation:  # not re-activated meanwhile
                            self._active = False
                        else:
                            generation = self.runs
                            deadline = clock()


def apply_realtime_priority(priority: int, name_prefix: str = "") -> str:
    """Put every thread of this process (whose name starts with ``name_prefix``) under
    SCHED_FIFO at ``priority`` (1-99).

    As on a real robot PC running the UR driver, this keeps control and publishing deadlines
    under competing load. Children revert to normal scheduling (SCHED_RESET_ON_FORK); threads
    created later inherit the policy from their creator. Needs CAP_SYS_NICE; the kernel's RT
    throttling (sched_rt_runtime_us) still leaves the rest of the machine 5 % of every second.

    Returns
    -------
    str
        "" on success, else why it could not be applied (normal scheduling stays).
    """
    if not 1 <= int(priority) <= 99:
        raise ValueError(f"realtime priority must be within 1-99, got {priority!r}")
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    param = os.sched_param(int(priority))
    try:
        for tid in os.listdir("/proc/self/task"):
            try:
                if name_prefix and not thread_name(int(tid)).startswith(name_prefix):
                    continue
                os.sched_setscheduler(int(tid), policy, param)
            except (ProcessLookupError, FileNotFoundError):
                pass  # the thread ended meanwhile
    except (PermissionError, OSError) as exc:
        return f"SCHED_FIFO not permitted ({exc}); running with normal scheduling"
    return ""


def thread_name(tid: int) -> str:
    """The kernel's name of a thread of this process (e.g. Fast DDS's ``dds.shm.7000``)."""
    with open(f"/proc/self/task/{tid}/comm") as f:
        return f.read().strip()
