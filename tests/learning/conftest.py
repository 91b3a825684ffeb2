"""Shared set-up of the learning tests."""

from __future__ import annotations

import os

# Some tests render wrist frames on the twin; MuJoCo picks its GL backend when first imported,
# so this must happen before any test module imports mujoco (EGL works headless here).
os.environ.setdefault("MUJOCO_GL", "egl")
