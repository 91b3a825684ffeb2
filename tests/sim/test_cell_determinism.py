"""Same seed, same commands → bit-identical joint trajectories, wrenches and images."""

from __future__ import annotations

import math

import numpy as np

from nesytamp.execution.backend import TcpPose
from nesytamp.sim.disturbances import preset
from nesytamp.sim.twin import Twin


def _episode(seed: int) -> dict[str, np.ndarray]:
    twin = Twin.create(seed=seed, disturbance=preset("all"))
    try:
        b = twin.backend
        task = twin.new_task(3, "s2")
        x, y, z, _ = task.coarse_pose  # the drawing's pose: the pack sits off it
        out: dict[str, list] = {"q": [], "wrench": [], "tcp": []}
        moves = (
            lambda: b.move_tcp(TcpPose(x, y, z + 0.03, 0.0), 0.2),
            lambda: b.guarded_move(TcpPose(x, y, z - 0.004, 0.0), 15.0, 0.005, 0.5),
            lambda: b.rotate_spindle(math.pi, 3.0, 8.0),
            lambda: b.move_tcp(TcpPose(x, y, z + 0.03, 0.0), 0.1),
        )
        for move in moves:
            res = move()
            out["q"].append(b.joint_positions())
            out["wrench"].append(res.wrench_log)
            out["tcp"].append(res.tcp_log)
        frame = b.capture_rgbd()
        return {
            "q": np.array(out["q"]),
            "wrench": np.concatenate(out["wrench"]),
            "tcp": np.concatenate(out["tcp"]),
            "rgb": frame.rgb,
            "depth": frame.depth,
            "qpos": twin.scene.data.qpos.copy(),
            "time": np.array([b.time_s()]),
        }
    finally:
        twin.close()


def test_same_seed_same_everything_other_seed_other_noise():
    a, b, c = _episode(21), _episode(21), _episode(22)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    # Another seed: other sensor noise and another disturbance draw.
    assert not np.array_equal(a["wrench"], c["wrench"])
    assert not np.array_equal(a["rgb"], c["rgb"])
