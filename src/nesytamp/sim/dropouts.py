"""Sensor dropouts on the twin: its F/T sensor and wrist camera, made to deliver nothing.

``faults.FaultInjector`` strikes them during a task (``FT_DROPOUT``, ``CAMERA_DROPOUT``);
``MujocoBackend.inject_sensor_fault`` strikes them at once, for a conformance check.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class DroppingForceTorque:
    """The twin's F/T sensor, except that from ``drop()`` on every reading is NaN."""

    def __init__(self, real: Any) -> None:
        self._real = real
        self.dropped = False

    def drop(self) -> None:
        self.dropped = True

    def read(self) -> np.ndarray:
        return np.full(6, np.nan) if self.dropped else self._real.read()

    def update_read(self, dt: float) -> np.ndarray:
        # The filter runs on; no sample is read, so the noise stream is not drawn from.
        if self.dropped:
            self._real.update(dt)
            return np.full(6, np.nan)
        return self._real.update_read(dt)

    def raw_force_n(self) -> float:
        return math.nan if self.dropped else self._real.raw_force_n()

    def last_raw_force_n(self) -> float:
        return math.nan if self.dropped else self._real.last_raw_force_n()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


class DroppingCamera:
    """The wrist camera's renderer, except that from its ``frame``-th frame on it delivers
    nothing (``rgbd`` returns ``(None, None)``, what a driver's timed-out wait gives)."""

    def __init__(self, real: Any, frame: int, on_drop: Any = None) -> None:
        self._real = real
        self._left = frame
        self._on_drop = on_drop
        self.dropped = False

    def rgbd(self, data: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        if self._left <= 0:
            self.dropped = True
            if self._on_drop is not None:
                self._on_drop()
            return None, None
        self._left -= 1
        return self._real.rgbd(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)
