"""Wait for a freshly started node graph to settle before the first goal (no rclpy here).

Why: in the first seconds after the nodes start, the sim bridge's 500 Hz publisher sometimes
blocks inside ``publish()`` (measured with a timer around each publish call in 15 single-goal
graph runs: 6 blocked, for 26, 46, 225, 231, 333 and 338 ms, once per run and only early, while
the participants that start last, the classifier's and the client's, are being discovered; the
bridge alone never did, in 4 runs with resets). The bridge's physics loop, which publishes,
freezes with it. A goal running at that moment is
stopped by the skill executor's 100 ms stale-input check, correctly (it cannot tell a frozen
simulation from a dead driver): `make demo` lost its first graph goal that way ("stale joint
state: 101.0 ms old", 0 steps). So a client waits until the stream it watches (the wrench, which
the bridge publishes from the same loop) has flowed without a gap for a while, after every node
it needs is up, and only then sends its first goal. It waits for what it observes, with a
timeout; it never sleeps a fixed time.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

__all__ = ["SETTLE_TIMEOUT_S", "SETTLE_WINDOW_S", "StreamSettle"]

#: The graph clients' gate: the stream must flow this long without a gap after every node
#: they need is up, and they go on (saying so) after the timeout.
SETTLE_WINDOW_S = 2.0
SETTLE_TIMEOUT_S = 20.0


class StreamSettle:
    """Tracks how long a topic has flowed without a gap.

    Parameters
    ----------
    max_gap_s : float
        A gap between two messages longer than this restarts the count (the 500 Hz streams
        arrive every 2 ms; 50 ms is far above scheduling noise and far below the 100 ms
        stale-input limit).
    clock : callable, optional
        Monotonic time in seconds (``time.monotonic``); injectable for tests.
    """

    def __init__(self, max_gap_s: float = 0.05, clock: Callable[[], float] = time.monotonic):
        if not (math.isfinite(max_gap_s) and max_gap_s > 0.0):
            raise ValueError(f"max_gap_s must be a finite number > 0, got {max_gap_s!r}")
        self.max_gap_s = float(max_gap_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._last: float | None = None
        self._since: float | None = None
        self.gaps = 0  # gaps seen so far (longer than max_gap_s)
        self.longest_gap_s = 0.0

    def arrived(self) -> None:
        """Call on every message (from the spinning thread)."""
        now = self._clock()
        with self._lock:
            if self._last is not None:
                gap = now - self._last
                if gap > self.max_gap_s:
                    self.gaps += 1
                    self.longest_gap_s = max(self.longest_gap_s, gap)
                    self._since = now
            else:
                self._since = now
            self._last = now

    def flowing_for(self) -> float:
        """Seconds the stream has flowed without a gap, up to now (0 when it is not flowing)."""
        now = self._clock()
        with self._lock:
            if self._last is None or now - self._last > self.max_gap_s:
                return 0.0
            return now - self._since

    def wait(self, window_s: float, timeout_s: float, ready: Callable[[], bool] = lambda: True,
             poll_s: float = 0.02, sleep: Callable[[float], None] = time.sleep) -> bool:
        """Block until ``ready()`` holds and the stream has flowed gap-free for ``window_s``
        since it did; False when ``timeout_s`` passed first (the caller goes on and says so)."""
        if not (window_s >= 0.0 and timeout_s >= 0.0):
            raise ValueError(f"window_s and timeout_s must be >= 0, got {window_s!r}, {timeout_s!r}")
        start = self._clock()
        ready_at = None
        while True:
            now = self._clock()
            if ready_at is None and ready():
                ready_at = now
            if ready_at is not None and self.flowing_for() >= window_s and now - ready_at >= window_s:
                return True
            if now - start >= timeout_s:
                return False
            sleep(poll_s)
