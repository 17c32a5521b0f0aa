"""config/sim_bridge.yaml documents exactly the bridge node's parameters, with matching types."""
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
from peghole_sim_bridge.node import PARAMETERS  # noqa: E402

YAML = Path(__file__).resolve().parents[2] / "config" / "sim_bridge.yaml"


def test_yaml_sets_every_parameter_and_nothing_else():
    params = yaml.safe_load(YAML.read_text())["sim_bridge"]["ros__parameters"]
    assert set(params) == set(PARAMETERS)
    for name, value in params.items():
        default = PARAMETERS[name][0]
        assert type(value) is type(default), f"{name}: YAML {value!r} vs node default {default!r}"
        assert value == default, f"{name}: the YAML and the node's default disagree"


def test_every_parameter_is_commented_in_the_yaml():
    text = YAML.read_text()
    lines = text.splitlines()
    for name in PARAMETERS:
        index = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{name}:"))
        line = lines[index]
        assert "#" in line or lines[index - 1].strip().startswith("#"), f"{name} is not documented"
