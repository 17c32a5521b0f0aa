"""Parameters of the skill-execution node and the settings they make (no rclpy import).

config/skill_executor.yaml documents the same names with the same defaults (a unit test holds
them together). The execution settings default to the skills' own
(``peghole_learner.skills.execution_config``: nearly free yaw in insertion), except the
approach: the sim bridge's episodes start the peg 30 mm above the plate, which at the
executor's default 5 mm/s takes 6 s, longer than its 5 s approach timeout; 8 mm/s with an 8 s
timeout reaches the plate in about 3.7 s with first-contact forces of 18-30 N (measured in
process, rect, four directions), below the 40 N force limit.
"""
from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np

from peghole_dmp.admittance import AdmittanceGains
from peghole_dmp.execution import ExecutionConfig, peg_outline_array
from peghole_dmp.kinematics import IKGuard
from peghole_dmp.safety import SafetyLimits
from peghole_dmp.skill_sequence import SequenceSettings

__all__ = ["EXECUTION_PREFIX", "JOINT_NAMES", "PARAMETERS", "STARTUP_ONLY", "execution_overrides",
           "parse_outline_mm", "settings_from_parameters"]

#: Parameters named ``execution.<field>`` set any other scalar or vector field of
#: :class:`~peghole_dmp.execution.ExecutionConfig` (the settings the skills evolve with: friction
#: compensation, insertion speeds, ...), so that config/skill_executor.yaml can follow
#: ``peghole_learner.skills.execution_config`` without a change of this module.
EXECUTION_PREFIX = "execution."

#: The UR driver's joint order (the command's order too).
JOINT_NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
               "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]

#: name -> (default, description).
PARAMETERS: dict[str, tuple[object, str]] = {
    "library": ("", "skill library directory (library.json); reloaded at a goal when its index changed"),
    "joint_names": (list(JOINT_NAMES), "joint order of the commands; /joint_states is reordered by name"),
    "joint_states_topic": ("/joint_states", "sensor_msgs/JointState input"),
    "wrench_topic": ("/force_torque_sensor_broadcaster/wrench", "geometry_msgs/WrenchStamped input (FT reading)"),
    "command_topic": ("/forward_position_controller/commands", "std_msgs/Float64MultiArray joint setpoints output"),
    "classification_topic": ("/peghole/classification", "peghole_interfaces/Classification input (goal 'auto')"),
    "command_rate_hz": (500.0, "setpoint rate (Hz); the DMP period 0.02 s must be a whole multiple of its period"),
    "realtime_priority": (0, "0: normal scheduling; 1-99: SCHED_FIFO priority of the node's threads"),
    "feedback_rate_hz": (10.0, "action feedback rate (Hz)"),
    "diagnostics_rate_hz": (1.0, "/diagnostics rate (Hz)"),
    "stop_record_dir": ("", "write the last 2 s of command ticks before each safety stop there (npz; '' = off)"),
    "tcp_xyz_m": ([0.0, 0.0, 0.2175], "TCP (peg tip) in the flange frame (m); the cell's: fingers 0.1675 + peg 0.05"),
    "peg_outline_mm": ("", "the peg's bottom outline in the TCP frame, 'x,y; x,y; ...' (mm, >= 3 vertices); with "
                           "it a goal that learns nothing slides a search whose tilt found no hole sideways "
                           "(execution.search_sweep_distance) and turns its insertion toward the vertex in the hole "
                           "(execution.corner_align_deg); '' = none (the paper's tilt search)"),
    "wrench_timeout_s": (0.1, "stop when no wrench arrived for this long (s)"),
    "joint_state_timeout_s": (0.1, "stop when no joint state arrived for this long (s)"),
    "dwell_s": (1.8, "'auto': contact time before a classification counts (s): the settle and the whole probe"),
    "classification_timeout_s": (3.0, "'auto': stop when no usable classification came this long after the dwell (s)"),
    "max_stage_time_s": (25.0, "stop a hole search or an insertion running longer than this (s)"),
    "use_insertion_goal": (True, "stop the insertion (success) when the TCP reaches insertion_goal_z_m"),
    "insertion_goal_z_m": (-0.0195, "TCP height (base frame) of full insertion: plate top 0, hole 20 mm, 0.5 mm slack"),
    "press_force_n": (10.0, "hole search: force pressing the peg on the plate (N)"),
    "force_damping": (800.0, "damping on the force-controlled axes (N s/m)"),
    "search_stiffness_xy": (2000.0, "hole search: stiffness holding x, y (N/m)"),
    "search_rotational_stiffness": ([20.0, 20.0, 2.0], "hole search: rotational stiffness (N m/rad)"),
    "insertion_rotational_stiffness": ([8.0, 8.0, 0.05], "insertion: rotational stiffness (N m/rad), yaw nearly free"),
    "rotational_damping": ([1.5, 1.5, 0.3], "admittance rotational damping (N m s/rad)"),
    "contact_force_n": (3.0, "push-back that counts as contact (N)"),
    "approach_speed_m_s": (0.008, "speed cap while approaching the plate (m/s)"),
    "max_input_age_s": (0.006, "stand still while the newest joint state or wrench is older than this (s); "
                                "above the slowest stream's period (125 Hz FT300: 0.012)"),
    "approach_surface_z_m": (0.0, "TCP height (base frame) of the first contact: the plate top (m)"),
    "approach_slow_distance_m": (0.004, "land at approach_contact_speed_m_s from this height above it (m; 0 = off)"),
    "approach_contact_speed_m_s": (0.005, "speed cap of the landing (m/s): the skills' own approach speed"),
    "approach_timeout_s": (8.0, "give up (no_contact) after this long without contact (s)"),
    "wrench_filter": (0.5, "weight of the newest FT sample in the executor's filter, (0, 1]"),
    "phase_coupling": (0.0, "DMP phase stopping alpha_e (0 = off)"),
    "max_force_n": (40.0, "safety: limit on |F| of the FT reading (N)"),
    "max_moment_nm": (6.0, "safety: limit on |M| of the FT reading (N m); 6 = 27 N sideways at the peg tip"),
    "workspace_min_m": ([0.10, -0.25, -0.04], "safety: workspace box of the TCP, lower corner (base frame, m)"),
    "workspace_max_m": ([0.50, 0.25, 0.30], "safety: workspace box, upper corner (m)"),
    "joint_margin_rad": (0.05, "safety: margin inside the joint limits (rad)"),
    "max_following_error_rad": (0.05, "safety: largest |setpoint - measured| of any joint (rad)"),
    "ik_max_joint_jump_rad": (0.05, "largest IK change of a joint per tick (a larger one is a branch switch)"),
}


#: Parameters read once at start; every other one may be set at run time (applies from the next goal).
STARTUP_ONLY = frozenset({"library", "joint_names", "joint_states_topic", "wrench_topic", "command_topic",
                          "classification_topic", "command_rate_hz", "realtime_priority", "feedback_rate_hz",
                          "diagnostics_rate_hz", "stop_record_dir"})


#: ExecutionConfig fields that have parameters of their own above (or are not plain values).
_NOT_OVERRIDABLE = frozenset({"command_period", "gains", "press_force", "force_damping", "search_stiffness_xy",
                              "search_rotational_stiffness", "insertion_rotational_stiffness", "start_on_contact",
                              "contact_force", "approach_speed", "approach_timeout", "wrench_filter",
                              "approach_surface_z", "approach_slow_distance", "approach_contact_speed",
                              "max_input_age",
                              "phase_coupling", "sensor_in_flange", "safety", "joint_limits", "ik_guard"})


def execution_overrides(p: dict) -> dict:
    """The ``execution.<field>`` entries of ``p`` as ExecutionConfig field values.

    Raises
    ------
    ValueError
        For a name that is not an overridable ExecutionConfig field, or a value of the wrong kind.
    """
    defaults = ExecutionConfig()
    known = {f.name for f in fields(ExecutionConfig)} - _NOT_OVERRIDABLE
    out = {}
    for key, value in p.items():
        if not key.startswith(EXECUTION_PREFIX):
            continue
        name = key[len(EXECUTION_PREFIX):]
        if name not in known:
            raise ValueError(f"parameter {key}: ExecutionConfig has no settable field {name!r} "
                             f"(settable: {', '.join(sorted(known))})")
        default = getattr(defaults, name)
        if isinstance(default, np.ndarray):
            out[name] = _vec(value, default.size, key).reshape(default.shape)
        elif isinstance(default, bool):
            out[name] = bool(value)
        elif isinstance(default, int):
            if isinstance(value, bool) or int(value) != value:
                raise ValueError(f"parameter {key} must be an integer, got {value!r}")
            out[name] = int(value)
        else:
            out[name] = float(value)
    return out


def _vec(values, n: int, name: str) -> np.ndarray:
    array = np.asarray(list(values), dtype=float)
    if array.shape != (n,) or not np.all(np.isfinite(array)):
        raise ValueError(f"parameter {name} must be {n} finite numbers, got {values!r}")
    return array


def format_outline_mm(outline) -> str:
    """An (N, 2) outline in m as the ``peg_outline_mm`` parameter's text (``parse_outline_mm``'s
    inverse to 1 nm: the vertices are written in mm with 6 decimals)."""
    outline = peg_outline_array(outline)
    return "; ".join(f"{x * 1e3:.6f},{y * 1e3:.6f}" for x, y in outline)


def parse_outline_mm(text: str) -> np.ndarray | None:
    """The ``peg_outline_mm`` parameter, ``"x,y; x,y; ..."`` in mm, as an (N, 2) array in m (None
    for an empty string).

    Raises
    ------
    ValueError
        Naming the parameter, when it is not at least 3 finite x,y pairs.
    """
    text = str(text).strip()
    if not text:
        return None
    try:
        return peg_outline_array([[float(v) for v in vertex.split(",")] for vertex in text.split(";")
                                  if vertex.strip()]) * 1e-3
    except ValueError:  # a non-number, a ragged list or too few vertices
        raise ValueError(f"parameter peg_outline_mm must be at least 3 finite 'x,y' vertices separated by ';' (mm), "
                         f"got {text!r}") from None


def settings_from_parameters(p: dict) -> SequenceSettings:
    """The :class:`SequenceSettings` of a parameter mapping (missing names take the defaults).

    Raises
    ------
    ValueError
        Naming the parameter that is out of range.
    """
    p = {**{k: v for k, (v, _) in PARAMETERS.items()}, **p}
    rate = float(p["command_rate_hz"])
    if not math.isfinite(rate) or rate <= 0.0:
        raise ValueError(f"command_rate_hz must be positive, got {rate!r}")
    period = 1.0 / rate
    ratio = 0.02 / period
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"command_rate_hz {rate:g}: the DMP period 0.02 s must be a whole multiple of 1/rate")
    safety = SafetyLimits(
        max_force=float(p["max_force_n"]), max_moment=float(p["max_moment_nm"]),
        workspace_min=tuple(_vec(p["workspace_min_m"], 3, "workspace_min_m")),
        workspace_max=tuple(_vec(p["workspace_max_m"], 3, "workspace_max_m")),
        joint_margin=float(p["joint_margin_rad"]), max_following_error=float(p["max_following_error_rad"]),
        wrench_timeout=float(p["wrench_timeout_s"]), joint_state_timeout=float(p["joint_state_timeout_s"]),
        command_period=period)
    gains = AdmittanceGains(rotational_damping=_vec(p["rotational_damping"], 3, "rotational_damping"))
    config = ExecutionConfig(
        command_period=period, gains=gains, press_force=float(p["press_force_n"]),
        force_damping=float(p["force_damping"]), search_stiffness_xy=float(p["search_stiffness_xy"]),
        search_rotational_stiffness=_vec(p["search_rotational_stiffness"], 3, "search_rotational_stiffness"),
        insertion_rotational_stiffness=_vec(p["insertion_rotational_stiffness"], 3,
                                            "insertion_rotational_stiffness"),
        start_on_contact=True, contact_force=float(p["contact_force_n"]),
        approach_speed=float(p["approach_speed_m_s"]), approach_timeout=float(p["approach_timeout_s"]),
        approach_surface_z=float(p["approach_surface_z_m"]),
        approach_slow_distance=float(p["approach_slow_distance_m"]),
        approach_contact_speed=float(p["approach_contact_speed_m_s"]),
        max_input_age=float(p["max_input_age_s"]),
        wrench_filter=float(p["wrench_filter"]), phase_coupling=float(p["phase_coupling"]),
        safety=safety, ik_guard=IKGuard(max_joint_jump=float(p["ik_max_joint_jump_rad"])))
    overrides = execution_overrides(p)
    if overrides:
        config = replace(config, **overrides)
    tcp = np.eye(4)
    tcp[:3, 3] = _vec(p["tcp_xyz_m"], 3, "tcp_xyz_m")
    goal_z = float(p["insertion_goal_z_m"]) if bool(p["use_insertion_goal"]) else None
    return SequenceSettings(config=config, tcp=tcp, dwell_s=float(p["dwell_s"]),
                            classification_timeout_s=float(p["classification_timeout_s"]),
                            max_stage_time_s=float(p["max_stage_time_s"]), insertion_goal_z=goal_z,
                            peg_outline=parse_outline_mm(p["peg_outline_mm"]))
