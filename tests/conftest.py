"""Shared pytest fixtures. Each block below belongs to one part of the project; add yours as a
clearly marked block of its own."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

# ============================================================================================
# ROS topic-test harness (owner: the bridge node work, tests/rosharness.py)
# --------------------------------------------------------------------------------------------
# Fixtures:
#   ros_graph         function-scoped RosGraph: node processes + a test client on a domain id
#                     leased for this test alone; always torn down (no orphans, no zombie shm).
#   ros_graph_module  the same, shared by the tests of one module (start a node once per file).
#   make_ros_graph    factory for other scopes: `with make_ros_graph(path) as graph: ...`.
# Importing rosharness forces ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST for this process too.
# ============================================================================================
sys.path.insert(0, str(Path(__file__).resolve().parent))
import rosharness  # noqa: E402


def _graph_with_logs_on_failure(graph: "rosharness.RosGraph", request: pytest.FixtureRequest):
    yield graph
    failed = getattr(request.node, "_ros_test_failed", False)
    try:
        graph.close()
    finally:
        if failed:
            print(graph.logs(), file=sys.stderr)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Remember failures so that ROS fixtures can print their node logs on teardown."""
    outcome = yield
    report = outcome.get_result()
    if report.failed:
        item._ros_test_failed = True
        module = getattr(item, "module", None)
        if module is not None:
            module._ros_test_failed = True


@pytest.fixture
def make_ros_graph():
    """Factory: ``make_ros_graph(log_dir)`` returns a RosGraph to use as a context manager."""
    return rosharness.RosGraph


@pytest.fixture
def ros_graph(tmp_path: Path, request: pytest.FixtureRequest):
    """A RosGraph for one test (its processes' logs are printed if the test fails)."""
    yield from _graph_with_logs_on_failure(rosharness.RosGraph(tmp_path / "ros"), request)


@pytest.fixture(scope="module")
def ros_graph_module(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest):
    """A RosGraph shared by the tests of one module."""
    graph = rosharness.RosGraph(tmp_path_factory.mktemp("ros"))

    class _ModuleFlag:  # failures are recorded on the module object by the hook above
        node = request.module

    yield from _graph_with_logs_on_failure(graph, _ModuleFlag)
# ======================================= end of the ROS topic-test harness block =========


# ============================================================================================
# A small rectangle skill library (owner: the self-learning and node-graph tests)
# --------------------------------------------------------------------------------------------
#   tiny_rect_library   session-scoped: 2 demonstrations per direction taught in process
#                       (seed 6), the 8 initial skills learned from them without
#                       self-reproduction (seed 0). Read-only: a test that writes a library
#                       version copies it first (shutil.copytree).
# ============================================================================================
@pytest.fixture(scope="session")
def tiny_rect_library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from peghole_learner.skills import learn_initial_skills
    from peghole_learner.skills_cli import teach_demonstrations

    demos = teach_demonstrations("rect", 2, seed=6, quiet=True)
    out = tmp_path_factory.mktemp("tiny_rect_library")
    learn_initial_skills(demos, out, seed=0, self_reproductions=0)  # HMMs from the demonstrations
    return out
# ================================== end of the small rectangle skill library block ==========
