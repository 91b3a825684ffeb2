"""Shared set-up of the twin's tests."""

from __future__ import annotations

import os

# Offscreen rendering works on this host through EGL; MuJoCo picks its GL backend when it is
# first imported, so this must happen before any test module imports mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")
