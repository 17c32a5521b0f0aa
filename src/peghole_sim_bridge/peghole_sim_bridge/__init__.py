"""MuJoCo stand-in for a UR3 cell: UR3 arm, FT300 sensor, gripper, wrist camera, five peg/hole
shapes, a scripted teacher, and a bridge node on the UR driver's topics."""
import os as _os

# Offscreen rendering on a headless machine needs a GL backend chosen before MuJoCo is
# imported; EGL works here (OSMesa too: set MUJOCO_GL=osmesa).
if not _os.environ.get("DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl")
