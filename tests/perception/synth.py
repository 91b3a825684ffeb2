"""Small synthetic sensor records with physically plausible magnitudes, for perception tests.

They exercise shapes, validation and the learning machinery without the twin; what they do not
do is look like the twin's data (the twin-based tests and ``nesytamp pretrain`` cover that).
"""

from __future__ import annotations

import math

import numpy as np

from nesytamp.execution.backend import RGBDFrame, TcpPose
from nesytamp.execution.records import (
    PUSH_DIRECTIONS,
    TOUCH_SIDE,
    TOUCH_TOP,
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


def force_probe(rng: np.random.Generator, passes: int = 3) -> ForceProbe:
    """A top touch and ``passes`` side pairs around a centre a few mm off the head."""
    screw = np.array([0.3, 0.0, 0.02])
    center = (*(screw + np.append(rng.normal(0, 0.002, 2), 0.0005)), float(rng.uniform(-0.5, 0.5)))
    yaw = center[3] + math.pi / 6
    kinds, starts, dirs, stops = [TOUCH_TOP], [], [], []
    c = np.array(center[:3])
    starts.append([c[0], c[1], c[2] + 0.003, yaw])
    dirs.append([0.0, 0.0, -1.0])
    stops.append([c[0], c[1], screw[2] - 2e-4, yaw])
    for p in range(passes):
        a = np.array([1.0, 0.0]) if p % 2 == 0 else np.array([0.0, 1.0])
        for side in (1.0, -1.0):
            s0 = c[:2] + side * 0.018 * a
            kinds.append(TOUCH_SIDE)
            starts.append([s0[0], s0[1], screw[2] - 0.002, yaw])
            dirs.append([-side * a[0], -side * a[1], 0.0])
            stop = s0.copy()
            along = float((screw[:2] + side * 0.0125 * a - s0) @ a)  # the head's flank
            stop += along * a + rng.normal(0, 2e-5, 2)
            stops.append([stop[0], stop[1], screw[2] - 0.002, yaw])
    k = len(kinds)
    forces = rng.normal(0, 1, (k, 3)) + np.array([0.0, 0.0, 4.0])
    wrench = np.column_stack([forces, rng.normal(0, 0.05, (k, 3))])
    window = np.repeat(wrench[:, None, :], 4, axis=1) * np.linspace(0.2, 1, 4)[None, :, None]
    return ForceProbe(
        center, np.array(kinds, np.int8), np.array(starts), np.array(dirs), np.array(stops),
        wrench, np.ones(k, bool), window, 4.0,
    )  # fmt: skip


def insert_record(rng: np.random.Generator, engaged: bool | None = None) -> InsertRecord:
    engaged = bool(rng.integers(0, 2)) if engaged is None else engaged
    target = (0.3, 0.0, 0.02, 0.1)
    t = 40
    depth = 0.004 if engaged else 0.0
    z = np.linspace(target[2] + 0.002, target[2] - depth, t)
    tcp_log = np.column_stack([np.full(t, 0.3), np.zeros(t), z, np.linspace(0.1, 0.8, t)])
    wrench_log = rng.normal(0, 0.3, (t, 6))
    wrench_log[-5:, 2] += 15.0
    wrench_log[:, 5] += 0.3 if engaged else 0.02
    resistance = rng.uniform(15, 25, 4) if engaged else rng.uniform(0, 3, 4)
    push_wrench = np.zeros((4, 6))
    push_wrench[:, :2] = -resistance[:, None] * PUSH_DIRECTIONS
    push_wrench[:, 2] = 10.0
    origin = (0.3, 0.0, target[2] - depth, 0.8)
    travel = 0.0 if engaged else 0.001
    reached = np.array([[origin[0] + ux * travel, origin[1] + uy * travel, origin[2], 0.0]
                        for ux, uy in PUSH_DIRECTIONS])  # fmt: skip
    push = PushTest(
        origin, 0.001, push_wrench, np.abs(resistance) + 1, reached,
        ("contact",) * 4 if engaged else ("reached",) * 4,
    )  # fmt: skip
    turned = not engaged
    return InsertRecord(
        target, tcp_log[0], tcp_log[-1], tcp_log[-1], "contact" if turned else "reached",
        math.pi / 3 if turned else 0.0, 0.3 if turned else 0.0, "reached" if turned else "",
        wrench_log, tcp_log, np.zeros(t, np.int8), 1.2, push,
    )  # fmt: skip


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
