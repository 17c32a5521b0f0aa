"""The simulated peg-in-hole cell: physics, UR-like servo, FT300-like sensor, vision, camera.

One object used by the bridge node, the teaching stand-in, the benchmarks and the in-process
runner. See docs/cell_api.md for the contract. Everything random comes from the episode seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import yaml
from scipy.spatial import ConvexHull

from peghole_dmp.kinematics import (
    JOINT_LOWER,
    JOINT_NAMES,
    JOINT_UPPER,
    IKError,
)
from peghole_sim_bridge.ft_sensor import FTSensorModel, FTNoise
from peghole_sim_bridge.physics_kernels import NONFINITE_VELOCITY, physics_health
from peghole_sim_bridge.sensor_kernels import (COMMAND_LIMITS, COMMAND_NONFINITE, COMMAND_OK,
                                                payload_compensated_wrench, servo_setpoint)
from peghole_sim_bridge.model import SERVO_KP, ContactSettings, build_mjcf, tcp_offset
from peghole_sim_bridge.shapes import (DEFAULT_SHAPES_YAML, ShapeCatalogue, ShapeSpec, lowest_vertex_depth,
                                       signed_distance)
from peghole_sim_bridge.transforms import Pose, quat_from_rot, rotz
from peghole_sim_bridge.vision import VisionError, estimate_hole_pose

DEFAULT_CELL_YAML = Path(__file__).resolve().parents[3] / "config" / "cell.yaml"


class PhysicsError(RuntimeError):
    """The simulation became untrustworthy: a MuJoCo warning, instability, or penetration."""


class CommandRejected(ValueError):
    """A joint command that must not reach the physics (shape, NaN, limits)."""


@dataclass(frozen=True)
class CellConfig:
    """Settings of the simulated cell (config/cell.yaml)."""

    shapes_yaml: str = str(DEFAULT_SHAPES_YAML)
    hole_nominal_xy: tuple[float, float] = (0.30, 0.0)
    hole_placement_xy_range: float = 0.02  # true hole sampled uniformly +- this around nominal
    hole_yaw_range_deg: float = 15.0
    vision: VisionError = field(default_factory=VisionError)
    noise: FTNoise = field(default_factory=FTNoise)
    contact: ContactSettings = field(default_factory=ContactSettings)
    max_penetration_m: float = 0.1e-3  # the per-side gap: more would be a physics lie
    start_height_m: float = 0.03  # peg tip above the plate at reset
    camera_width: int = 320
    camera_height: int = 240
    servo_damping_ratio: float = 1.0
    # The FT reading averages the sensor over this many physics steps (1 ms each): 2 = one
    # 500 Hz output period. Why: the servo takes a new setpoint every 2 ms, and in contact the
    # force alternates between the two physics steps of that period; a point reading then
    # depends on which step it falls on. The bridge's publishing step and the command's
    # arrival have no fixed phase, so the same contact read differently on the node graph and
    # in process (measured on the robot's probe, 8 starts: force std over the decision window
    # fx/fy/fz 0.9/0.75/1.4 N read on the command's step, 0.5/0.5/0.8 N one step later, as on
    # the graph; HMMs trained on the one named the other's direction 4 of 8 times). A real
    # FT300 filters internally as well. 1 = the raw step (the reading the gains were first tuned
    # on: read on the command's step it shows less contact moment than the two steps' mean, so
    # the hole search's and the teacher's rotational stiffness went from 12 to 20 N m/rad with 2).
    ft_average_steps: int = 2

    def __post_init__(self):
        if isinstance(self.ft_average_steps, bool) or self.ft_average_steps not in (1, 2):
            raise ValueError(f"ft_average_steps must be 1 or 2, got {self.ft_average_steps!r}")

    @classmethod
    def from_yaml(cls, path: str | Path = DEFAULT_CELL_YAML) -> "CellConfig":
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"cell config not found: {path}")
        doc = yaml.safe_load(path.read_text()) or {}
        kw = {}
        for key, value in doc.items():
            if key == "vision":
                kw[key] = VisionError(**value)
            elif key == "noise":
                kw[key] = FTNoise(**value)
            elif key == "contact":
                kw[key] = ContactSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
            elif key in cls.__dataclass_fields__:
                kw[key] = tuple(value) if isinstance(value, list) else value
            else:
                raise ValueError(f"{path}: unknown cell setting {key!r}")
        if "shapes_yaml" in kw and not Path(kw["shapes_yaml"]).is_absolute():
            kw["shapes_yaml"] = str((path.parent / kw["shapes_yaml"]).resolve())
        return cls(**kw)


@dataclass(frozen=True)
class ResetInfo:
    shape: str
    seed: int
    hole_pose: Pose
    hole_pose_estimate: Pose
    q_start: np.ndarray


class Cell:
    """MuJoCo UR3 cell with an FT300 stand-in, gripper + peg, wrist camera and a hole plate."""

    JOINT_NAMES = JOINT_NAMES

    def __init__(self, config: CellConfig | None = None, shape: str = "rect", seed: int = 0):
        self.config = config or CellConfig()
        self.catalogue = ShapeCatalogue.from_yaml(self.config.shapes_yaml)
        self._models: dict[str, mujoco.MjModel] = {}
        self._servo_kv_over_kp: dict[str, np.ndarray] = {}  # per model: the episode's must not follow the last compiled
        self._renderer = None
        self._hull_vertices: dict[str, np.ndarray] = {}  # per shape: the peg outline's convex hull
        self.reset(shape=shape, seed=seed)

    # ----------------------------------------------------------------- model and reset
    def _model_for(self, shape: str) -> mujoco.MjModel:
        if shape not in self._models:
            spec = self.catalogue[shape]
            m = mujoco.MjModel.from_xml_string(
                build_mjcf(spec, self.config.contact, (self.config.camera_width, self.config.camera_height))
            )
            self._servo_kv_over_kp[shape] = self._tune_servo(m)
            self._models[shape] = m
        return self._models[shape]

    def _tune_servo(self, m: mujoco.MjModel) -> np.ndarray:
        """Set each servo's damping for the requested damping ratio at a typical pose; returns
        kv / kp of the model (the velocity feed-forward gain)."""
        d = mujoco.MjData(m)
        d.qpos[:] = [0.0, -1.3, 1.6, -1.87, -1.57, 0.0]
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        kv = 2 * self.config.servo_damping_ratio * np.sqrt(SERVO_KP * np.diag(M))
        m.actuator_biasprm[:, 2] = -kv
        return kv / SERVO_KP

    @property
    def spec(self) -> ShapeSpec:
        return self.catalogue[self.shape]

    def reset(self, shape: str | None = None, seed: int = 0, hole_xy_yaw: tuple[float, float, float] | None = None,
              start_offset_xy: tuple[float, float] = (0.0, 0.0), start_height_m: float | None = None) -> ResetInfo:
        """Start a new episode.

        Parameters
        ----------
        shape : str, optional
            Shape name (default: keep the current one).
        seed : int
            Seeds the hole placement (when ``hole_xy_yaw`` is None), the vision error and the
            sensor noise.
        hole_xy_yaw : (x, y, yaw), optional
            True hole pose in the base frame; sampled from the seed when None.
        start_offset_xy : (dx, dy)
            Start the peg above the *estimated* hole plus this offset (base frame, m).
        start_height_m : float, optional
            Peg tip height above the plate at the start (default ``config.start_height_m``).
        """
        shape = shape or getattr(self, "shape", "rect")
        self.catalogue[shape]  # validates the name
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.shape = shape
        self.seed = int(seed)
        rng = np.random.default_rng([self.seed, 0x9E7])
        self.model = self._model_for(shape)
        self._kv_over_kp = self._servo_kv_over_kp[shape]
        self.data = mujoco.MjData(self.model)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        cfg = self.config
        # Always draw the placement, even when it is given: the draws that follow (vision error)
        # must not depend on whether the hole pose was passed in.
        sampled_xy = np.asarray(cfg.hole_nominal_xy) + rng.uniform(-1, 1, 2) * cfg.hole_placement_xy_range
        sampled_yaw = np.radians(rng.uniform(-1, 1) * cfg.hole_yaw_range_deg)
        if hole_xy_yaw is None:
            xy, yaw = sampled_xy, sampled_yaw
        else:
            x, y, yaw = map(float, hole_xy_yaw)
            if not np.all(np.isfinite([x, y, yaw])):
                raise ValueError(f"hole_xy_yaw must be finite, got {hole_xy_yaw}")
            if np.hypot(x, y) > 0.45 or np.hypot(x, y) < 0.15:
                raise ValueError(f"hole at ({x:.3f}, {y:.3f}) is outside the UR3's comfortable reach (0.15-0.45 m)")
            xy = np.array([x, y])
        self.hole_pose = Pose(np.array([xy[0], xy[1], 0.0]), quat_from_rot(rotz(yaw)))
        self.hole_yaw = float(yaw)
        self.data.mocap_pos[0] = self.hole_pose.pos
        self.data.mocap_quat[0] = self.hole_pose.quat
        est_pos, est_yaw = estimate_hole_pose(self.hole_pose.pos, yaw, cfg.vision, rng)
        self.hole_pose_estimate = Pose(est_pos, quat_from_rot(rotz(est_yaw)))
        self.hole_yaw_estimate = float(est_yaw)
        m = self.model
        self._sid_ft = m.site("ft_sensor").id
        self._sid_tcp = m.site("tcp").id
        self._bid_tool = m.body("tool0").id
        self._adr_force = int(m.sensor_adr[m.sensor("ft_force").id])
        self._adr_torque = int(m.sensor_adr[m.sensor("ft_torque").id])
        self._payload_mass = float(m.body_subtreemass[self._bid_tool])
        self._adr_contact = int(m.sensor_adr[m.sensor("peg_contact").id])
        # Cached views into MjData: attribute access costs microseconds per call from Python.
        self._sensordata = self.data.sensordata
        self._ft_previous = np.zeros(6)  # the FT sensor's raw values of the previous physics step
        self._ft_average = self.config.ft_average_steps == 2
        self._warning_counts = self.data.warning.number
        self._qvel = self.data.qvel
        self._ctrl = self.data.ctrl  # the six position actuators' setpoints (the model has no others)
        self._ft_xmat = self.data.site_xmat[self._sid_ft]
        self._ft_xpos = self.data.site_xpos[self._sid_ft]
        self._tcp_xpos = self.data.site_xpos[self._sid_tcp]
        # The hole's centre on the plate top (floats): insertion_depth_m runs on every tick of a rollout's stop test.
        self._hole_x, self._hole_y, self._hole_z = (float(v) for v in self.hole_pose.pos)
        self._tool_com = self.data.subtree_com[self._bid_tool]
        self._gravity = self.model.opt.gravity
        self._tcp = np.eye(4)
        self._tcp[2, 3] = tcp_offset(self.spec)
        # Start above the estimate, peg vertical, yaw from the estimate.
        height = cfg.start_height_m if start_height_m is None else float(start_height_m)
        if not (0.0 < height <= 0.2):
            raise ValueError(f"start_height_m must be in (0, 0.2] m, got {start_height_m!r}")
        target = self.peg_down_pose(est_pos + np.array([*start_offset_xy, height]), est_yaw)
        try:
            q0 = start_configuration(target, self._tcp)
        except IKError as exc:
            raise ValueError(f"start pose unreachable: {exc}") from exc
        self.data.qpos[:6] = q0
        self.data.ctrl[:] = q0
        self._last_command = q0.copy()
        mujoco.mj_forward(self.model, self.data)
        self._ft_previous[:3] = self.data.sensordata[self._adr_force:self._adr_force + 3]
        self._ft_previous[3:] = self.data.sensordata[self._adr_torque:self._adr_torque + 3]
        self._ft = FTSensorModel(cfg.noise, np.random.default_rng([self.seed, 0xF7]))
        self._sensor_cache_step = -1
        self._sensor_cache = np.zeros(6)
        self.max_penetration_m = 0.0
        self.step_count = 0
        self._warnings0 = int(np.sum(self.data.warning.number))
        self.zero_ft_sensor()
        return ResetInfo(shape, self.seed, self.hole_pose, self.hole_pose_estimate, q0.copy())

    def reset_offset_from_hole(self, shape: str, seed: int, azimuth_hole_frame: float, radius_m: float,
                               start_height_m: float | None = None) -> ResetInfo:
        """Reset, then start the peg ``radius_m`` from the *true* hole centre toward an azimuth.

        The hole placement and the vision error come from the seed as in :meth:`reset`; the peg
        keeps the estimated yaw (the 2-3 degree error stays). This is how experiments stage
        "the peg is 5-10 mm off toward direction d" (the paper's four directions).
        """
        info = self.reset(shape=shape, seed=seed)
        az = self.hole_yaw + float(azimuth_hole_frame)
        start = self.hole_pose.pos[:2] + float(radius_m) * np.array([np.cos(az), np.sin(az)])
        offset = start - self.hole_pose_estimate.pos[:2]
        return self.reset(shape=shape, seed=seed, hole_xy_yaw=(*info.hole_pose.pos[:2], self.hole_yaw),
                          start_offset_xy=tuple(offset), start_height_m=start_height_m)

    def peg_down_pose(self, tip_pos: np.ndarray, yaw: float) -> np.ndarray:
        """TCP transform (4, 4) with the peg pointing down, rotated by ``yaw`` about world z."""
        T = np.eye(4)
        T[:3, :3] = rotz(yaw) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = tip_pos
        return T

    # ----------------------------------------------------------------- time and commands
    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def tcp_transform(self) -> np.ndarray:
        """TCP in the flange frame, shape (4, 4)."""
        return self._tcp.copy()

    def command_joint_positions(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Set the servo setpoint (held until the next command).

        Parameters
        ----------
        q : array_like, shape (6,)
            Joint position setpoint (rad), within the joint limits.
        qd : array_like, shape (6,), optional
            Setpoint velocity for the servo's velocity feed-forward (rad/s).
        """
        q = np.ascontiguousarray(q, dtype=float)
        if q.shape != (6,):
            raise CommandRejected(f"joint command must have shape (6,), got {q.shape}")
        with_ff = qd is not None
        qd = np.ascontiguousarray(qd, dtype=float) if with_ff else q
        if qd.shape != (6,):
            raise CommandRejected(f"joint velocity feed-forward must be finite with shape (6,), got {qd.shape}")
        # A position actuator computes kp (ctrl - q) - kv qdot; shifting ctrl by (kv/kp) qd_ref
        # turns that into kp (q_ref - q) + kv (qd_ref - qdot): the servo's velocity feed-forward.
        # Checked and written in one compiled call; a rejected command leaves ctrl untouched.
        status = servo_setpoint(q, qd, with_ff, JOINT_LOWER, JOINT_UPPER, self._kv_over_kp, self._ctrl)
        if status == COMMAND_NONFINITE:
            raise CommandRejected(f"joint command has non-finite values: {q}")
        if status == COMMAND_LIMITS:
            raise CommandRejected(f"joint command outside the joint limits: {np.round(q, 3)}")
        if status != COMMAND_OK:
            raise CommandRejected(f"joint velocity feed-forward has non-finite values: {qd}")
        self._last_command = q.copy()

    @property
    def last_command(self) -> np.ndarray:
        return self._last_command.copy()

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``dt``.

        Raises
        ------
        PhysicsError
            On any MuJoCo warning (including instability resets), or when the peg penetrates
            the plate deeper than ``config.max_penetration_m``.
        """
        m, d = self.model, self.data
        limit = self.config.max_penetration_m
        worst = self.max_penetration_m
        sd, adr, step = self._sensordata, self._adr_contact, mujoco.mj_step
        # The previous step's raw FT values, kept only when the reading averages them.
        prev = self._ft_previous if self._ft_average else None
        fa, ta = self._adr_force, self._adr_torque
        last = n - 1
        for i in range(n):
            if prev is not None and i == last:  # only the last step's predecessor is averaged in
                prev[:3] = sd[fa:fa + 3]
                prev[3:] = sd[ta:ta + 3]
            step(m, d)
            # sensordata[adr] = number of peg contacts, [adr + 1] = the smallest distance.
            if sd[adr] > 0.0 and -sd[adr + 1] > worst:
                worst = -float(sd[adr + 1])
        self.step_count += n
        self.max_penetration_m = worst
        health = physics_health(self._warning_counts, self._qvel)
        warnings = int(self._warning_counts.sum()) if health == NONFINITE_VELOCITY else health
        if warnings != self._warnings0:
            names = [mujoco.mjtWarning(i).name for i in range(len(d.warning.number)) if d.warning.number[i]]
            raise PhysicsError(f"MuJoCo warning at t={d.time:.3f}s: {', '.join(names)}")
        if worst > limit:
            raise PhysicsError(f"peg penetrates the plate by {worst * 1e3:.3f} mm (> {limit * 1e3:.3f} mm) at t={d.time:.3f}s")
        if health == NONFINITE_VELOCITY:
            raise PhysicsError(f"non-finite joint velocities at t={d.time:.3f}s")

    # ----------------------------------------------------------------- state
    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[:6].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[:6].copy()

    def joint_efforts(self) -> np.ndarray:
        return self.data.actuator_force[:6].copy()

    def _site_pose(self, sid: int) -> Pose:
        d = self.data
        return Pose(d.site_xpos[sid].copy(), quat_from_rot(d.site_xmat[sid].reshape(3, 3)))

    def tcp_pose(self) -> Pose:
        return self._site_pose(self._sid_tcp)

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self._sid_tcp].copy()

    def flange_pose(self) -> Pose:
        return self._site_pose(self._sid_ft)

    def true_wrench(self) -> np.ndarray:
        """Noise-free wrench at the sensor (force the flange exerts on the tool), shape (6,).

        The tool is gravity-compensated in the model, as a UR with its payload set reports a
        payload-compensated wrench; pressing the peg down onto a surface reads +Fz. Averaged
        over the last ``config.ft_average_steps`` physics steps (see :class:`CellConfig`).
        """
        # MuJoCo's force sensor includes the weight the flange carries; remove it with the
        # known payload (mass and centre of mass of the tool subtree), as the UR controller
        # does with the payload set on the pendant (compiled: :mod:`.sensor_kernels`).
        out = np.empty(6)
        payload_compensated_wrench(self._sensordata, self._adr_force, self._adr_torque, self._ft_previous,
                                   self._ft_average, self._ft_xmat, self._tool_com, self._ft_xpos,
                                   self._payload_mass, self._gravity, out)
        return out

    def wrench(self) -> np.ndarray:
        """The FT300 reading: true wrench + noise + drifting bias - tare, shape (6,).

        One noise sample per physics step: calling twice in the same step returns the same value.
        """
        if self._sensor_cache_step != self.step_count:
            true = np.empty(6)  # = self.true_wrench(), computed in the same compiled call as the reading
            self._sensor_cache = self._ft.sample_sensor(
                self.data.time, self._sensordata, self._adr_force, self._adr_torque, self._ft_previous,
                self._ft_average, self._ft_xmat, self._tool_com, self._ft_xpos, self._payload_mass, self._gravity, true)
            self._true_cache = true
            self._sensor_cache_step = self.step_count
        return self._sensor_cache.copy()

    def true_wrench_cached(self) -> np.ndarray:
        """The noise-free wrench of the latest :meth:`wrench` sample (no recomputation)."""
        if self._sensor_cache_step != self.step_count:
            self.wrench()
        return self._true_cache

    def zero_ft_sensor(self) -> None:
        """Tare: the current reading (with its bias) becomes zero, as zeroing a real FT300."""
        self._ft.tare(self.true_wrench(), self.time)
        self._sensor_cache_step = -1

    def contact_wrench_world(self) -> np.ndarray:
        """Force and moment (about the TCP) the plate exerts on the peg, world frame, shape (6,)."""
        m, d = self.model, self.data
        total = np.zeros(6)
        tcp = d.site("tcp").xpos
        c6 = np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            mujoco.mj_contactForce(m, d, i, c6)
            frame = con.frame.reshape(3, 3)
            f_world = frame.T @ c6[:3]
            # contact force acts on geom2 from geom1; the peg is geom1 or geom2
            sign = 1.0 if m.geom_bodyid[con.geom2] == m.body("tool0").id else -1.0
            f = sign * f_world
            total[:3] += f
            total[3:] += np.cross(con.pos - tcp, f)
        return total

    def insertion_depth_m(self) -> float:
        """How far the peg tip is below the plate's top surface, inside the hole (m).

        Zero when the tip is not within 1 mm of the hole axis (it cannot be below the surface
        anywhere else on the plate).
        """
        tip = self._tcp_xpos
        if math.hypot(float(tip[0]) - self._hole_x, float(tip[1]) - self._hole_y) > 1e-3:
            return 0.0
        return max(0.0, self._hole_z - float(tip[2]))

    def lowest_corner_depth_m(self) -> float:
        """How far the peg's lowest bottom vertex is below the plate's top surface (m, < 0 above).

        The plate is solid outside the hole and holds its surface to the 0.1 mm penetration
        limit, so a vertex more than that below the surface is a corner inside the hole: the
        tilted peg of a hole search that found it.
        """
        outline = self.spec.peg_outline
        outline3 = np.column_stack([outline, np.zeros(len(outline))])
        d = self.data
        return lowest_vertex_depth(outline3, d.site_xmat[self._sid_tcp].reshape(3, 3), d.site_xpos[self._sid_tcp],
                                   float(self.hole_pose.pos[2]))

    def hull_vertex_over_hole_m(self) -> float:
        """How far the peg's bottom reaches over the hole opening, in the plate's plane (m, < 0: not at all).

        The largest distance by which a vertex of the convex hull of the peg's bottom outline
        lies inside the hole's outline, both projected on the plate (the true hole pose; the hole
        is the peg's outline in its inserted pose, :meth:`peg_down_pose` at the hole's yaw). A
        flat peg face tilted on the plate goes lowest at a hull vertex, so a search that only
        tilts the peg (the hole search: position held) can dip a corner into the hole only from
        a horizontal pose where this is positive.
        """
        outline = self.spec.peg_outline
        hull = self._hull_vertices.get(self.spec.name)
        if hull is None:
            hull = self._hull_vertices[self.spec.name] = ConvexHull(outline).vertices
        outline3 = np.column_stack([outline, np.zeros(len(outline))])
        hole = (outline3 @ self.peg_down_pose(np.zeros(3), self.hole_yaw)[:3, :3].T)[:, :2] + self.hole_pose.pos[:2]
        d = self.data
        peg = (outline3[hull] @ d.site_xmat[self._sid_tcp].reshape(3, 3).T + d.site_xpos[self._sid_tcp])[:, :2]
        return float(signed_distance(hole, peg).max())

    def peg_in_hole(self, tolerance_m: float = 1e-3) -> bool:
        """Success criterion: the tip is within ``tolerance_m`` of the hole bottom, on the axis."""
        return self.insertion_depth_m() >= self.spec.depth - tolerance_m

    # ----------------------------------------------------------------- camera
    def render_camera(self) -> np.ndarray:
        """Wrist camera image, shape (H, W, 3) uint8 (offscreen: MUJOCO_GL=egl or osmesa)."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.config.camera_height, self.config.camera_width)
        self._renderer.update_scene(self.data, camera="wrist_camera")
        return self._renderer.render().copy()

    def camera_info(self) -> dict:
        w, h = self.config.camera_width, self.config.camera_height
        fovy = np.radians(self.model.cam_fovy[self.model.camera("wrist_camera").id])
        f = 0.5 * h / np.tan(fovy / 2)
        return {"width": w, "height": h, "fx": f, "fy": f, "cx": (w - 1) / 2, "cy": (h - 1) / 2, "frame_id": "wrist_camera"}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


#: The usual working configuration: elbow up, wrist down, base turned toward +x (with UR's DH
#: convention the arm reaches along -x of the base at q1 = 0, so +x needs q1 near pi).
Q_HOME = np.array([np.pi, -1.6, 1.9, -1.9, -np.pi / 2, 0.0])


def start_configuration(T_target: np.ndarray, tcp: np.ndarray) -> np.ndarray:
    """The start joints for a TCP pose: always the same IK branch (elbow up, wrist down).

    The closest-solution search alone can land on the wrist-flipped branch for some yaws
    (q5 = +pi/2, the elbow nearly stretched), which later runs into a singularity; so the
    branch is chosen explicitly among the eight analytic solutions, then wrist 3 is unwrapped
    toward the home value.
    """
    from ur_analytic_ik import ur3 as _ur3

    sols = _ur3.inverse_kinematics_with_tcp(np.ascontiguousarray(T_target), np.ascontiguousarray(tcp))
    best, best_cost = None, np.inf
    for q in sols:
        q = np.asarray(q, dtype=float)
        if not np.all(np.isfinite(q)) or np.sin(q[4]) > -0.5 or q[2] < 0.2:  # wrist down, elbow up
            continue
        d = (q - Q_HOME + np.pi) % (2 * np.pi) - np.pi
        cost = float(np.sum(d[:5] ** 2))
        if cost < best_cost:
            best, best_cost = Q_HOME + d, cost
    if best is None:
        raise IKError("no elbow-up, wrist-down solution for the start pose")
    return best
