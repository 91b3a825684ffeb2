"""Small synthetic sensor records with physically plausible magnitudes, for perception tests.

They exercise shapes, validation and the learning machinery without the twin; what they do not
do is look like the twin's data (the twin-based tests and ``nesytamp pretrain`` cover that).
"""

from __future__ import annotations

import math

import numpy as np

from nesytamp.execution.backend import RGBDFrame, TcpPose
from nesytamp.execution.probes import (
    PUSH_DIRECTIONS,
    ForceProbe,
    InsertRecord,
    PushTest,
    UnscrewRecord,
    VisionCapture,
)


def vision_capture(rng: np.random.Generator, size: int = 128) -> VisionCapture:
    """A grey cover 10 cm below the camera with a darker raised disc (the head) near the
    centre, noise on top."""
    yy, xx = np.mgrid[0:size, 0:size]
    cx, cy = size / 2 + rng.normal(0, 4), size / 2 + rng.normal(0, 4)
    head = (xx - cx) ** 2 + (yy - cy) ** 2 < (size / 12) ** 2
    rgb = np.full((size, size, 3), 150, np.float64) + rng.normal(0, 8, (size, size, 3))
    rgb[head] = 60
    depth = np.full((size, size), 0.10) + rng.normal(0, 2e-4, (size, size))
    depth[head] -= 0.005
    depth[0, :3] = 0.0  # a few pixels with no return
    frame = RGBDFrame(
        rgb.clip(0, 255).astype(np.uint8), depth.astype(np.float32), 110.0, 110.0,
        (size - 1) / 2, (size - 1) / 2, float(rng.uniform(0, 100)),
    )  # fmt: skip
    tcp = TcpPose(*rng.uniform([0.2, -0.1, 0.03], [0.4, 0.1, 0.05]), float(rng.uniform(-1, 1)))
    return VisionCapture(frame, tcp)


def force_probe(rng: np.random.Generator, k: int = 6) -> ForceProbe:
    center = (0.3, 0.0, 0.02, float(rng.uniform(-0.5, 0.5)))
    offsets = rng.uniform(-0.002, 0.002, (k, 2))
    yaw = center[3] + math.pi / 6
    tcp = np.column_stack(
        [
            center[0] + offsets[:, 0],
            center[1] + offsets[:, 1],
            center[2] + rng.normal(0, 3e-4, k),
            np.full(k, yaw),
        ]
    )
    fz = rng.uniform(5.0, 6.0, k)
    lever = rng.normal(0, 0.004, (k, 2))
    wrench = np.column_stack(
        [
            rng.normal(0, 0.2, (k, 2)),
            fz,
            lever[:, 1] * fz,
            -lever[:, 0] * fz,
            rng.normal(0, 1e-3, k),
        ]
    )
    window = np.repeat(wrench[:, None, :], 4, axis=1) * np.linspace(0.2, 1, 4)[None, :, None]
    return ForceProbe(center, offsets, tcp, wrench, np.ones(k, bool), window, 5.0)


def insert_record(rng: np.random.Generator, engaged: bool | None = None) -> InsertRecord:
    engaged = bool(rng.integers(0, 2)) if engaged is None else engaged
    target = (0.3, 0.0, 0.02, 0.1)
    t = 40
    depth = 0.005 if engaged else 0.0
    z = np.linspace(target[2] + 0.003, target[2] - depth, t)
    tcp_log = np.column_stack([np.full(t, 0.3), np.zeros(t), z, np.linspace(0.1, 0.8, t)])
    wrench_log = rng.normal(0, 0.3, (t, 6))
    wrench_log[-5:, 2] += 12.0
    wrench_log[:, 5] += 0.3 if engaged else 0.02
    resistance = rng.uniform(15, 25, 4) if engaged else rng.uniform(0, 3, 4)
    push_wrench = np.zeros((4, 6))
    push_wrench[:, :2] = -resistance[:, None] * PUSH_DIRECTIONS
    push_wrench[:, 2] = 10.0
    origin = (0.3, 0.0, target[2] - depth, 0.8)
    travel = 0.0002 if engaged else 0.001
    reached = np.array([[origin[0] + ux * travel, origin[1] + uy * travel, origin[2], 0.0]
                        for ux, uy in PUSH_DIRECTIONS])  # fmt: skip
    push = PushTest(
        origin, 0.001, push_wrench, np.abs(resistance) + 1, reached,
        ("force_limit",) * 4 if engaged else ("reached",) * 4,
    )  # fmt: skip
    return InsertRecord(
        target, tcp_log[0], tcp_log[-1], wrench_log, tcp_log, np.zeros(t, np.int8), 1.2, push
    )


def unscrew_record(rng: np.random.Generator, free: bool | None = None) -> UnscrewRecord:
    free = bool(rng.integers(0, 2)) if free is None else free
    n = 24
    angle = np.arange(1, n + 1) * math.pi / 2
    pitch = 0.001
    turns = angle / (2 * math.pi)
    release = 5.0 if free else 99.0
    travel = np.minimum(turns, release) * pitch
    torque = np.where(turns < release, 1.0, 0.05) + rng.normal(0, 0.02, n)
    torque[0] = 3.0
    return UnscrewRecord(angle, np.abs(torque), travel, ("reached",) * n)


RECORDS = {
    "rgbd": vision_capture,
    "force_probe": force_probe,
    "insert": insert_record,
    "unscrew": unscrew_record,
}
