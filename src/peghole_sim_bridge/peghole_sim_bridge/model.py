"""MJCF of the peg-in-hole cell: a UR3 from its DH table, an FT300-like sensor, a gripper holding
the peg rigidly, a wrist camera, and a hole plate built from convex pieces.

No UR3 model ships with any PyPI package, so the arm is built from the DH parameters: nested
bodies whose frames are the DH frames i-1, each with a hinge about its local z axis, and child
offsets A_i(theta=0). Forward kinematics of the model then equals the DH forward kinematics.
Only the peg and the plate collide (contact groups); the solver settings are the ones that hold
a 0.2 mm clearance (see shared/design/simulation.md): 1 ms, implicitfast, elliptic cones,
solref 0.004, a tight solimp, zero margin (multi-CCD off: see ContactSettings.multiccd).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from peghole_dmp.kinematics import DH_A, DH_ALPHA, DH_D, JOINT_NAMES, JOINT_TORQUE_MAX, LINK_MASSES
from peghole_sim_bridge.shapes import ShapeSpec, axis_aligned_rectangle, hole_pieces, peg_pieces, plate_radius

#: Tool stack along the flange z axis (m): FT300 body, gripper, fingers; the peg below.
FT_THICKNESS = 0.0375
GRIPPER_LENGTH = 0.090
FINGER_LENGTH = 0.040
FINGER_TIP = FT_THICKNESS + GRIPPER_LENGTH + FINGER_LENGTH
PEG_TOP = FINGER_TIP - 0.020  # the fingers grip the top 20 mm of the peg
TOOL_MASSES = {"ft300": 0.30, "gripper": 0.90, "fingers": 0.10, "peg": 0.05}
#: Reflected rotor inertia of the harmonic drives (kg m^2): dominates the joint inertia.
ARMATURE = np.array([0.25, 0.25, 0.12, 0.05, 0.05, 0.05])
#: Servo stiffness (N m/rad); damping is set for critical damping from the model's inertia.
SERVO_KP = np.array([15000.0, 15000.0, 8000.0, 3000.0, 3000.0, 3000.0])


@dataclass(frozen=True)
class ContactSettings:
    """Contact parameters between peg and plate."""

    friction: float = 0.2
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.0005, 0.5, 2.0)
    condim: int = 4
    #: MuJoCo's multi-point convex collision for the meshes (the non-rectangular pegs and holes).
    #: Off: with it, a peg corner resting on the seam between two hole pieces made a contact
    #: 0.2-1.0 mm deep out of nothing (a 140 N spike, the peg 3 N on the plate the step before),
    #: which failed 5 of 40 pentagon and hexagon insertions; without it none, and each mesh pair
    #: still gives its own point (the hole is several pieces, the star peg several fans).
    multiccd: bool = False


def tcp_offset(spec: ShapeSpec) -> float:
    """Distance from the flange to the peg tip along the flange z axis (m)."""
    return FINGER_TIP + spec.peg_length


def _rot_to_quat(R: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(9))
    return q


def _fmt(v) -> str:
    return " ".join(f"{x:.10g}" for x in np.ravel(v))


def _prism_vertices(poly2d: np.ndarray, z0: float, z1: float) -> np.ndarray:
    bottom = np.column_stack([poly2d, np.full(len(poly2d), z0)])
    top = np.column_stack([poly2d, np.full(len(poly2d), z1)])
    return np.vstack([bottom, top])


def _link_geoms(i: int) -> str:
    """Visual capsule from the body origin (frame i-1) to the next joint origin (frame i)."""
    # In frame i-1 at theta=0 the next origin is at (a_i, 0, d_i) after Rz(0): Tz(d) then Tx(a).
    p = np.array([DH_A[i], 0.0, DH_D[i]])
    if np.linalg.norm(p) < 1e-9:
        return ""
    return f'<geom class="visual" type="capsule" fromto="0 0 0 {_fmt(p)}" size="0.03"/>'


def _link_inertial(i: int) -> str:
    p = 0.5 * np.array([DH_A[i], 0.0, DH_D[i]])
    m = LINK_MASSES[i]
    length = max(np.linalg.norm(2 * p), 0.05)
    r = 0.04
    ixx = m * (3 * r**2 + length**2) / 12
    izz = m * r**2 / 2
    return f'<inertial pos="{_fmt(p)}" mass="{m}" diaginertia="{ixx:.6g} {ixx:.6g} {izz:.6g}"/>'


def build_mjcf(spec: ShapeSpec, contact: ContactSettings = ContactSettings(), camera_size=(320, 240)) -> str:
    """MJCF text of the whole cell for one shape.

    The hole plate is a mocap body (moved by ``Cell.reset``), its top surface at the body
    origin, z up; the peg tip site ``tcp`` is on the tool z axis.
    """
    assets, peg_geoms, hole_geoms = [], [], []
    peg_bottom = FINGER_TIP + spec.peg_length
    r_out = spec.peg_radius + spec.plate_margin
    r_plate = plate_radius(spec) if axis_aligned_rectangle(spec.hole_outline) is None else r_out
    peg_box = axis_aligned_rectangle(spec.peg_outline)
    hole_box = axis_aligned_rectangle(spec.hole_outline)
    if peg_box is not None:
        hx, hy = peg_box
        peg_geoms.append(f'<geom name="peg0" class="peg" type="box" size="{hx} {hy} {(peg_bottom - PEG_TOP) / 2}" pos="0 0 {(peg_bottom + PEG_TOP) / 2}"/>')
    else:
        for k, piece in enumerate(peg_pieces(spec)):
            verts = _prism_vertices(piece, PEG_TOP, peg_bottom)
            assets.append(f'<mesh name="peg{k}" vertex="{_fmt(verts)}"/>')
            peg_geoms.append(f'<geom name="peg{k}" class="peg" type="mesh" mesh="peg{k}"/>')
    if hole_box is not None:
        # Four boxes around an axis-aligned rectangular hole: two full-width, two between.
        hx, hy = hole_box
        hz = spec.depth / 2
        wall = r_out - hx
        for k, (cx, cy, sx, sy) in enumerate([
            (0.0, hy + (r_out - hy) / 2, r_out, (r_out - hy) / 2),
            (0.0, -hy - (r_out - hy) / 2, r_out, (r_out - hy) / 2),
            (hx + wall / 2, 0.0, wall / 2, hy),
            (-hx - wall / 2, 0.0, wall / 2, hy),
        ]):
            hole_geoms.append(f'<geom name="hole{k}" class="plate" type="box" size="{sx} {sy} {hz}" pos="{cx} {cy} {-hz}"/>')
    else:
        for k, piece in enumerate(hole_pieces(spec)):
            verts = _prism_vertices(piece, -spec.depth, 0.0)
            assets.append(f'<mesh name="hole{k}" vertex="{_fmt(verts)}"/>')
            hole_geoms.append(f'<geom name="hole{k}" class="plate" type="mesh" mesh="hole{k}"/>')
    slab = spec.plate_thickness_below
    hole_geoms.append(
        f'<geom name="hole_bottom" class="plate" type="box" size="{r_plate} {r_plate} {slab / 2}" pos="0 0 {-spec.depth - slab / 2}"/>'
    )

    # Arm: nested DH bodies.
    arm_open, arm_close = [], []
    for i in range(6):
        if i == 0:
            pos, quat = np.zeros(3), np.array([1.0, 0, 0, 0])
        else:
            from peghole_dmp.kinematics import dh_transform

            A = dh_transform(0.0, DH_D[i - 1], DH_A[i - 1], DH_ALPHA[i - 1])
            pos, quat = A[:3, 3], _rot_to_quat(A[:3, :3])
        arm_open.append(
            f'<body name="link{i + 1}" pos="{_fmt(pos)}" quat="{_fmt(quat)}" gravcomp="1">'
            f"{_link_inertial(i)}"
            f'<joint name="{JOINT_NAMES[i]}" axis="0 0 1" range="{-2 * np.pi} {2 * np.pi}" armature="{ARMATURE[i]}" damping="0.5" frictionloss="0.05"/>'
            f"{_link_geoms(i)}"
        )
        arm_close.append("</body>")
    from peghole_dmp.kinematics import dh_transform

    A6 = dh_transform(0.0, DH_D[5], DH_A[5], DH_ALPHA[5])
    tcp_z = tcp_offset(spec)
    # The wrist camera sits on the gripper's side and looks at the plate just below the peg tip
    # (MuJoCo cameras look along their -z axis).
    cam_pos = np.array([0.08, 0.0, FT_THICKNESS + 0.065])  # beside the gripper, clear of its body
    look = np.array([0.0, 0.0, tcp_z + 0.02]) - cam_pos
    cam_z = -look / np.linalg.norm(look)
    cam_x = np.array([0.0, -1.0, 0.0])
    cam_y = np.cross(cam_z, cam_x)
    gw = 0.085 / 2
    tool = f"""
<body name="tool0" pos="{_fmt(A6[:3, 3])}" quat="{_fmt(_rot_to_quat(A6[:3, :3]))}" gravcomp="1">
  <site name="ft_sensor" pos="0 0 0" size="0.005" group="4"/>
  <geom class="visual" name="ft300" type="cylinder" size="0.0375 {FT_THICKNESS / 2}" pos="0 0 {FT_THICKNESS / 2}" mass="{TOOL_MASSES['ft300']}" rgba="0.2 0.2 0.2 1"/>
  <geom class="visual" name="gripper" type="box" size="{gw} 0.03 {GRIPPER_LENGTH / 2}" pos="0 0 {FT_THICKNESS + GRIPPER_LENGTH / 2}" mass="{TOOL_MASSES['gripper']}" rgba="0.15 0.15 0.15 1"/>
  <geom class="visual" name="finger_l" type="box" size="0.006 0.012 {FINGER_LENGTH / 2}" pos="{spec.peg_radius + 0.006} 0 {FT_THICKNESS + GRIPPER_LENGTH + FINGER_LENGTH / 2}" mass="{TOOL_MASSES['fingers'] / 2}" rgba="0.3 0.3 0.3 1"/>
  <geom class="visual" name="finger_r" type="box" size="0.006 0.012 {FINGER_LENGTH / 2}" pos="{-spec.peg_radius - 0.006} 0 {FT_THICKNESS + GRIPPER_LENGTH + FINGER_LENGTH / 2}" mass="{TOOL_MASSES['fingers'] / 2}" rgba="0.3 0.3 0.3 1"/>
  {''.join(peg_geoms)}
  <site name="tcp" pos="0 0 {tcp_z}" size="0.002" rgba="1 0 0 1" group="4"/>
  <camera name="wrist_camera" pos="{_fmt(cam_pos)}" xyaxes="{_fmt(cam_x)} {_fmt(cam_y)}" fovy="75"/>
</body>"""
    peg_mass = TOOL_MASSES["peg"]
    n_pieces = len(peg_geoms)
    # Spread the peg mass over its pieces (geoms would otherwise get density-based mass).
    tool = tool.replace('class="peg" type=', f'class="peg" mass="{peg_mass / n_pieces:.6g}" type=')
    actuators = "".join(
        f'<position name="servo_{n}" joint="{n}" kp="{SERVO_KP[i]}" kv="1" forcerange="{-JOINT_TORQUE_MAX[i]} {JOINT_TORQUE_MAX[i]}"/>'
        for i, n in enumerate(JOINT_NAMES)
    )
    w, h = camera_size
    cs = contact
    return f"""<mujoco model="peghole_cell_{spec.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="1" noslip_iterations="0">
    <flag multiccd="{'enable' if cs.multiccd else 'disable'}"/>
  </option>
  <visual><global offwidth="{w}" offheight="{h}"/><quality shadowsize="1024"/></visual>
  <default>
    <geom contype="0" conaffinity="0" margin="0" gap="0"/>
    <default class="visual"><geom contype="0" conaffinity="0" rgba="0.55 0.6 0.7 1" density="0"/></default>
    <default class="peg"><geom contype="1" conaffinity="2" condim="{cs.condim}" friction="{cs.friction} 0.005 0.0001" solref="{_fmt(cs.solref)}" solimp="{_fmt(cs.solimp)}" rgba="0.85 0.2 0.15 1"/></default>
    <default class="plate"><geom contype="2" conaffinity="1" condim="{cs.condim}" friction="{cs.friction} 0.005 0.0001" solref="{_fmt(cs.solref)}" solimp="{_fmt(cs.solimp)}" rgba="0.75 0.75 0.72 1"/></default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.28 0.30 0.32" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    {''.join(assets)}
  </asset>
  <worldbody>
    <light name="top" pos="0.3 0 1.2" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light name="side" pos="-0.5 0.5 1.0" dir="0.5 -0.5 -1" diffuse="0.4 0.4 0.4"/>
    <geom name="table" type="plane" size="1 1 0.01" pos="0 0 -0.03" material="grid" contype="2" conaffinity="1"/>
    <geom class="visual" name="base_visual" type="cylinder" size="0.06 0.02" pos="0 0 0.02" rgba="0.4 0.45 0.55 1"/>
    <body name="hole" mocap="true" pos="0.3 0 0">
      {''.join(hole_geoms)}
      <site name="hole_frame" size="0.003" rgba="0 1 0 1" group="4"/>
    </body>
    {''.join(arm_open)}
    {tool}
    {''.join(arm_close)}
  </worldbody>
  <actuator>{actuators}</actuator>
  <sensor>
    <force name="ft_force" site="ft_sensor"/>
    <torque name="ft_torque" site="ft_sensor"/>
    <!-- Deepest peg contact, computed in C each step: the honest-physics check reads it. -->
    <contact name="peg_contact" subtree1="tool0" data="found dist" reduce="mindist" num="1"/>
  </sensor>
</mujoco>
"""
