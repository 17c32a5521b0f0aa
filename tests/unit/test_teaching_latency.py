"""The teaching stand-in tolerates the sensor latency of the node graph.

Over topics (``peghole demo``, ``peghole demos record``) the scripted hand feels the wrench a
few milliseconds late, 10 ms when the machine is loaded. With too little vertical damping the
peg then bounces on the plate and never drops in (measured: 5 of 10 episodes failed this way at
800 N s/m); these episodes run in process with the observations delayed by 5 control ticks.
"""
import pytest

from peghole_sim_bridge.cell import Cell
from peghole_sim_bridge.teaching import run_teaching_episode

SHAPES = ["rect", "triangle", "pentagon", "hexagon", "star"]


@pytest.fixture(scope="module")
def cell():
    return Cell()


@pytest.mark.parametrize("shape", SHAPES)
def test_the_hand_inserts_every_shape_with_the_wrench_10_ms_late(cell, shape):
    r = run_teaching_episode(cell, shape, seed=1, sensor_delay_ticks=5)
    assert r.success, r.reason
    assert r.max_penetration_mm <= 0.1 and r.max_force_n < 80.0, (r.max_penetration_mm, r.max_force_n)


def test_a_bad_delay_is_refused(cell):
    with pytest.raises(ValueError, match="sensor_delay_ticks"):
        run_teaching_episode(cell, "rect", seed=1, sensor_delay_ticks=-1)
