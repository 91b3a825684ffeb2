"""MuJoCo digital twin of the screw-disassembly cell (arm, tool, battery pack, disturbances)."""

import os

# Offscreen rendering needs the GL platform chosen before mujoco is first imported: EGL works
# headless (Mesa in software here). An explicit MUJOCO_GL in the environment wins.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
