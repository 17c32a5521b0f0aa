"""Demonstrations from the teaching stand-in, staged from the four directions, cluster by their
tilted-contact reaction without being told the directions (in process, no ROS)."""
from __future__ import annotations

import numpy as np
import pytest

from peghole_sim_bridge.cell import Cell
from peghole_sim_bridge.teaching import run_teaching_episode
from peghole_learner.imitation import DIRECTIONS_DEG, cluster_initial_reactions
from peghole_learner.skills import Demonstration, dmp_states, resample_trace, tilted_contact_reaction


@pytest.fixture(scope="module")
def demos():
    cell = Cell()
    out = []
    for d in DIRECTIONS_DEG:
        for k in range(2):
            seed = int(1000 + d + k)
            r = run_teaching_episode(cell, "rect", seed, record=True, direction_deg=d)
            t, q, w, ph = resample_trace(r.trace["t"], r.trace["q"], r.trace["wrench"], r.trace["phase"])
            out.append(Demonstration(t, q, w, ph, d, "rect", seed, r.success))
    return out, cell


def test_resampled_to_50_hz(demos):
    demo = demos[0][0]
    assert np.allclose(np.diff(demo.t), 0.02)
    assert demo.q.shape == (len(demo.t), 6) and demo.wrench.shape == (len(demo.t), 6)


def test_tilted_reactions_cluster_into_the_four_directions(demos):
    # As learn_initial_skills: a retried demonstration starts over from wherever the peg was left.
    ok = [d for d in demos[0] if d.success and not d.retried]
    assert len(ok) >= 6
    from peghole_learner.skills import CLUSTER_AXES

    X = np.array([tilted_contact_reaction(d)[list(CLUSTER_AXES)] for d in ok])
    c = cluster_initial_reactions(X, seed=0, true_directions=np.array([d.direction_deg for d in ok]))
    assert c.purity == 1.0


def test_dmp_states_start_vertical_and_end_tilted(demos):
    demo = next(d for d in demos[0] if d.success)
    search = dmp_states(demo, demos[1].tcp_transform, "hole_search")
    insertion = dmp_states(demo, demos[1].tcp_transform, "peg_insertion")
    assert search.shape[1] == 3 and insertion.shape[1] == 6
    # From the vertical peg at contact, the motion starts after the press and the probe: within
    # what the contact moment bends the compliant hand (measured about 1 degree).
    assert np.linalg.norm(search[0]) < np.radians(1.5)
    assert np.radians(5) < np.linalg.norm(search[-1]) < np.radians(15)  # the tilt search
    assert np.linalg.norm(insertion[-1, 3:5]) < np.radians(2)  # upright at the end
    # ... and turned about its axis by the walls: the 2-3 degree vision yaw error, corrected.
    assert abs(insertion[-1, 5]) < np.radians(3.5)
    assert insertion[:, 2].min() < -5.0  # pushing down (force the peg exerts, world frame)


def test_the_hand_presses_then_probes_then_tilts(demos):
    # The wobble after the press (as the robot's contact probe), about 1.4 s, then the tilt.
    for demo in demos[0]:
        if not demo.success or demo.retried:
            continue
        seg = demo.segment("hole_search")
        phases = [p for k, p in enumerate(demo.phase[seg]) if k == 0 or p != demo.phase[seg][k - 1]]
        assert phases[:3] == ["press", "probe", "tilt"], phases
        n_probe = int(np.sum(demo.phase[seg] == "probe"))
        assert 1.2 / 0.02 <= n_probe <= 1.6 / 0.02


def test_the_dmp_learns_the_motion_after_the_contact_phases():
    phase = np.array(["approach", "press", "press", "probe", "probe", "tilt", "tilt", "slide", "two_point",
                      "upright", "push"])
    demo = Demonstration(np.arange(11) * 0.02, np.zeros((11, 6)), np.zeros((11, 6)), phase)
    assert demo.segment("hole_search") == slice(1, 8)  # the reaction the HMMs learn: from contact
    assert demo.motion_segment("hole_search") == slice(5, 8)  # the DMP's: from the tilt
    assert demo.motion_segment("peg_insertion") == demo.segment("peg_insertion") == slice(8, 11)
    short = Demonstration(np.arange(5) * 0.02, np.zeros((5, 6)), np.zeros((5, 6)),
                          np.array(["press", "probe", "probe", "tilt", "push"]))
    with pytest.raises(ValueError, match="no hole_search motion"):
        short.motion_segment("hole_search")


def test_a_demonstration_with_a_retry_is_recognised():
    phase = np.array(["approach", "press", "tilt", "two_point", "push", "approach", "press", "tilt", "push"])
    demo = Demonstration(np.arange(9) * 0.02, np.zeros((9, 6)), np.zeros((9, 6)), phase)
    assert demo.retried
    clean = Demonstration(np.arange(5) * 0.02, np.zeros((5, 6)), np.zeros((5, 6)), phase[:5])
    assert not clean.retried


def test_the_clustering_feature_leaves_out_the_press_force():
    from peghole_learner.skills import CLUSTER_AXES

    assert 2 not in CLUSTER_AXES and len(CLUSTER_AXES) == 5
