"""StreamSettle: the first-goal gate of the graph clients (fake clock, no ROS)."""
import pytest

from peghole_learner.stream_settle import StreamSettle


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _feed(settle, clock, until, period=0.002):
    while clock.t < until - 1e-12:
        clock.t += period
        settle.arrived()


def test_a_gap_restarts_the_count_and_is_recorded():
    clock = FakeClock()
    settle = StreamSettle(max_gap_s=0.05, clock=clock)
    assert settle.flowing_for() == 0.0  # nothing arrived yet
    _feed(settle, clock, 1.0)
    assert settle.flowing_for() == pytest.approx(1.0 - 0.002)
    clock.t += 0.3  # the bridge's publisher blocked for 300 ms
    assert settle.flowing_for() == 0.0  # silent for longer than the gap: not flowing
    settle.arrived()
    assert settle.flowing_for() == 0.0 and settle.gaps == 1 and settle.longest_gap_s == pytest.approx(0.3)
    _feed(settle, clock, clock.t + 0.5)
    assert settle.flowing_for() == pytest.approx(0.5)


def test_wait_needs_the_condition_then_a_gap_free_window():
    clock = FakeClock()
    settle = StreamSettle(clock=clock)
    state = {"ready": False}
    events = {0.5: lambda: state.update(ready=True), 1.0: "stall"}

    def sleep(dt):
        # 500 Hz messages while "sleeping", the classifier appearing at 0.5 s, a 200 ms stall at 1.0 s.
        end = clock.t + dt
        while clock.t < end - 1e-12:
            for at, what in list(events.items()):
                if clock.t >= at:
                    del events[at]
                    if what == "stall":
                        clock.t += 0.2
                    else:
                        what()
            clock.t += 0.002
            settle.arrived()

    assert settle.wait(2.0, 20.0, ready=lambda: state["ready"], sleep=sleep)
    # Settled only 2 s after the stall ended (1.2 s), not 2 s after the condition (0.5 s).
    assert 3.2 <= clock.t <= 3.3 and settle.gaps == 1


def test_wait_gives_up_at_the_timeout_and_bad_settings_are_refused():
    clock = FakeClock()
    settle = StreamSettle(clock=clock)

    def sleep(dt):  # a stream that never arrives
        clock.t += dt

    assert not settle.wait(1.0, 5.0, sleep=sleep)
    assert 5.0 <= clock.t < 5.1
    with pytest.raises(ValueError, match="max_gap_s"):
        StreamSettle(max_gap_s=0.0)
    with pytest.raises(ValueError, match="window_s"):
        settle.wait(-1.0, 1.0)
