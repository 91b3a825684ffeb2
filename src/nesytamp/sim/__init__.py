"""MuJoCo digital twin of the screw-disassembly cell (arm, tool, battery pack, disturbances)."""

import os

# Offscreen rendering needs the GL platform chosen before mujoco is first imported (MuJoCo reads
# MUJOCO_GL once, at its import): EGL works headless (Mesa in software here). This package is
# where the twin is built and every module of it imports mujoco, so its import is the one place
# that can choose in time; the parts meant for a real cell never import it. An explicit
# MUJOCO_GL in the environment wins.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

# The twin's entry points, imported on first use (so that importing a small part such as
# ``nesytamp.sim.geometry`` does not build renderers or controllers).
_LAZY = {
    "Twin": "nesytamp.sim.twin",
    "TwinConfig": "nesytamp.sim.twin",
    "MujocoBackend": "nesytamp.sim.backend",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'nesytamp.sim' has no attribute {name!r}")
