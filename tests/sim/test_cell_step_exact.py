"""``Scene.step(n)`` is the plain physics, bit for bit: n × (``mj_step`` with MuJoCo's sleeping on
+ the pack hook) with every stage on, even though it skips the sensor stage of all but the last
step (nothing in the dynamics reads sensors). Checked on the cell with the socket pressed onto a
head and spinning, so contacts, the thread coupling and the F/T sensor are all at work (and the
other seven screws asleep)."""

from __future__ import annotations

import mujoco
import numpy as np

from nesytamp.sim.kinematics import ArmKinematics
from nesytamp.sim.scene import Scene
from nesytamp.sim.ur10e import TOOL_DOWN_SEED


def _pressing(scene: Scene) -> None:
    """Arm at rest with the socket tip 1 mm above screw s2's head, its servos aimed 3 mm into
    the head and the spindle servo turning: the next steps bring contact and torque."""
    cfg = scene.config
    kin = ArmKinematics(cfg.base_pos, cfg.base_yaw, scene.nominal_tcp_offset)
    x, y, z, _ = scene.layout.nominal_pose("s2")
    above = kin.solve(np.array([x, y, z + 0.001]), 0.1, np.array(TOOL_DOWN_SEED))
    into = kin.solve(np.array([x, y, z - 0.003]), 0.1, above)
    assert above is not None and into is not None
    scene.reset(above)
    ix = scene.index
    scene.data.ctrl[ix.arm_act] = into
    scene.data.ctrl[ix.spindle_act] = 3.0
    mujoco.mj_forward(scene.model, scene.data)


def _snapshot(scene: Scene) -> bytes:
    d = scene.data
    parts = (d.qpos, d.qvel, d.qacc_warmstart, d.sensordata, d.eq_active, d.actuator_force)
    return b"".join(np.ascontiguousarray(a).tobytes() for a in parts) + np.float64(d.time).tobytes()


def test_scene_step_is_plain_stepping_bit_for_bit():
    fast, plain = Scene(), Scene()
    _pressing(fast)
    _pressing(plain)
    m, d, hook = plain.model, plain.data, plain.mechanics.after_step
    sleep = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
    touched = 0
    for _ in range(300):
        fast.step(2)
        m.opt.enableflags |= sleep
        for _ in range(2):
            mujoco.mj_step(m, d)
            hook(m, d)
        m.opt.enableflags &= ~sleep
        assert _snapshot(fast) == _snapshot(plain)
        touched += fast.data.ncon > 0
    assert touched > 100  # most of it in contact with the head
    assert np.abs(fast.data.sensordata).max() > 1.0  # and the F/T sensor loaded
    assert fast.data.ntree_awake == 2  # the arm and the pressed screw; the others asleep
    assert fast.model.opt.disableflags == plain.model.opt.disableflags  # flags restored
    assert fast.model.opt.enableflags == plain.model.opt.enableflags == 0  # sleeping off again
