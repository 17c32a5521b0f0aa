"""The classifier node over real topics: 500 Hz wrench in, 50 Hz classification out, reload."""
from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from std_srvs.srv import Trigger

from peghole_classifier.library_io import save_hmm_library
from peghole_classifier.synthetic import random_skill_hmm, sample_skill_hmm
from peghole_interfaces.msg import Classification


def test_classifier_node_names_the_streamed_skill_at_50_hz_and_reloads(ros_graph, tmp_path):
    rng = np.random.default_rng(3)
    models = [random_skill_hmm(rng, f"skill_{k}", n_states=3) for k in range(3)]
    library = tmp_path / "hmm"
    save_hmm_library(models, library)
    ros_graph.start("classifier", "classifier", "classifier.yaml",
                    parameters={"library": str(library), "window": 25, "reload_poll_s": 0.2})
    c = ros_graph.client
    out = c.collect(Classification, "/peghole/classification", depth=100, keep=2000)
    wrench = c.publisher(WrenchStamped, "/force_torque_sensor_broadcaster/wrench", depth=500)
    reload = c.client(Trigger, "/peghole/classifier/reload", timeout=15.0)
    c.wait_for_subscribers(wrench)
    c.wait_for_publishers(out)

    values = sample_skill_hmm(models[2], 150, np.random.default_rng(4), start_state=0)  # 3 s at 50 Hz
    t_start = time.time()
    msg = WrenchStamped()
    msg.header.frame_id = "tool0_controller"
    for k, v in enumerate(values):
        for j in range(10):  # 500 Hz input, each 20 ms bin holds one 50 Hz sample
            stamp = t_start + (10 * k + j) * 0.002
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int((stamp % 1) * 1e9)
            f, m = v[:3], v[3:]
            msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = map(float, f)
            msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = map(float, m)
            wrench.publish(msg)
            time.sleep(0.0015)
    out.wait_count(140, timeout=10.0)
    got = out.snapshot()
    assert 140 <= len(got) <= 151  # one classification per 20 ms of input
    full = [m for m in got if m.window_length == 25]
    assert full and np.mean([m.best_skill_id == "skill_2" for m in full]) > 0.9
    assert list(got[-1].skill_ids) == ["skill_0", "skill_1", "skill_2"]
    assert got[-1].header.frame_id == "tool0_controller"

    save_hmm_library(models + [random_skill_hmm(np.random.default_rng(8), "skill_new", n_states=3)], library)
    response = c.call(reload, Trigger.Request(), timeout=10.0)
    assert response.success and "skill_new" in response.message
