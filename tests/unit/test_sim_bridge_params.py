"""config/sim_bridge.yaml and config/learner.yaml document exactly their node's parameters, with
matching types and defaults."""
import importlib
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")

CONFIG = Path(__file__).resolve().parents[2] / "config"
NODES = [("sim_bridge", "peghole_sim_bridge.node"), ("learner", "peghole_learner.learner_node")]


def _parameters(module):
    return importlib.import_module(module).PARAMETERS


@pytest.mark.parametrize("node, module", NODES)
def test_yaml_sets_every_parameter_and_nothing_else(node, module):
    parameters = _parameters(module)
    params = yaml.safe_load((CONFIG / f"{node}.yaml").read_text())[node]["ros__parameters"]
    assert set(params) == set(parameters)
    for name, value in params.items():
        default = parameters[name][0]
        assert type(value) is type(default), f"{name}: YAML {value!r} vs node default {default!r}"
        assert value == default, f"{name}: the YAML and the node's default disagree"


@pytest.mark.parametrize("node, module", NODES)
def test_every_parameter_is_commented_in_the_yaml(node, module):
    lines = (CONFIG / f"{node}.yaml").read_text().splitlines()
    for name in _parameters(module):
        index = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{name}:"))
        line = lines[index]
        assert "#" in line or lines[index - 1].strip().startswith("#"), f"{name} is not documented"
