"""Sleeping screws (``Scene.step`` turns MuJoCo's sleeping on while it steps) and the drawn-only
floor and table: cost savings that must leave the mechanics and everything outside the
stepping as they were."""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np
import pytest

import nesytamp.sim.scene as scene_module
from nesytamp.sim.backend import WorkspaceLimits
from nesytamp.sim.scripted import scripted_removal
from nesytamp.sim.twin import Twin

_SLEEP = int(mujoco.mjtEnableBit.mjENBL_SLEEP)


@pytest.fixture(scope="module")
def twin() -> Twin:
    t = Twin.create(seed=3)
    yield t
    t.close()


def _asleep(twin: Twin) -> list[str]:
    """Ids of the screws whose tree is asleep now."""
    m, d = twin.scene.model, twin.scene.data
    out = []
    for sid in twin.layout.screw_ids:
        tree = m.body_treeid[m.body(f"screw_{sid}").id]
        if d.tree_asleep[tree] >= 0:
            out.append(sid)
    return out


def test_idle_screws_sleep_the_arm_never_and_the_flag_is_off_outside_step(twin):
    twin.new_task(0, "s0")
    assert _asleep(twin) == []  # a reset wakes everything
    ctl = twin.backend.controller
    assert ctl.hold(0.05) is None
    assert _asleep(twin) == list(twin.layout.screw_ids)
    m, d = twin.scene.model, twin.scene.data
    arm_tree = m.body_treeid[m.body(scene_module.JOINT_BODY_ROOT).id]
    assert d.tree_asleep[arm_tree] < 0
    assert m.tree_sleep_policy[arm_tree] == mujoco.mjtSleepPolicy.mjSLEEP_NEVER
    assert not m.opt.enableflags & _SLEEP
    # A held arm stays servoed: a move after a long hold still goes where it is sent.
    assert ctl.hold(1.0) is None
    x, y, z, yaw = ctl.reference_tcp()
    stop, _ = ctl.move_linear((x + 0.02, y - 0.01, z, yaw), 0.1)
    assert stop.value == "reached"
    assert math.dist(ctl.measured_tcp()[:3], (x + 0.02, y - 0.01, z)) < 1e-4


def test_sleeping_screws_follow_a_moved_pack(twin):
    twin.new_task(1, "s1")
    ctl = twin.backend.controller
    assert ctl.hold(0.05) is None
    assert "s5" in _asleep(twin)
    m, d = twin.scene.model, twin.scene.data
    pack, screw = m.body("pack").id, m.body("screw_s5").id
    before = d.xpos[screw].copy()
    saved = m.body_pos[pack].copy()
    try:
        m.body_pos[pack] += (0.004, -0.003, 0.0)  # what the coarse-pose disturbance does
        mujoco.mj_forward(m, d)
        assert d.xpos[screw] - before == pytest.approx([0.004, -0.003, 0.0], abs=1e-12)
        assert _asleep(twin) == []
    finally:
        m.body_pos[pack] = saved
        mujoco.mj_forward(m, d)


def test_sleeping_leaves_a_removal_as_it_was(monkeypatch):
    """The same scripted removal with and without sleeping: same outcome and robot time; the
    breakaway and unscrew torque peaks, the turned angle, the thread travel and the freed
    screw's lift agree to within the spread of the same removal on the other screws. Sleeping
    changes the arithmetic (fewer rows in the solver), and the rattling of a loose screw in the
    turning socket amplifies rounding-level differences to tens of micrometres, as any change
    of summation order would; how far depends on the CPU's floating-point paths too (on an
    AVX2-only EPYC the breakaway peaks differed by 0.02 N·m and the travels by 26 µm, against
    4.81-4.84 N·m and 3.99-4.03 mm over screws s2, s3, s6)."""

    def removal(sleep_bit: int) -> tuple:
        monkeypatch.setattr(scene_module, "_SLEEP", sleep_bit)
        t = Twin.create(seed=4)
        try:
            t.new_task(2, "s2")
            rep = scripted_removal(t.backend, t.oracle.screw_pose("s2"))
            awake_while_turning = int(t.scene.data.ntree_awake)
            b, u = rep.result("breakaway"), rep.result("unscrew")
            return (
                rep.ok and t.oracle.is_removed("s2"),
                round(rep.sim_seconds, 6),
                b.max_torque_nm,
                u.max_torque_nm,
                u.angle_rad,
                u.axial_travel_m,
                t.oracle.unscrew_travel("s2"),
                awake_while_turning,
            )
        finally:
            t.close()

    slept, plain = removal(_SLEEP), removal(0)
    assert slept[0] and plain[0]
    assert slept[1] == pytest.approx(plain[1], abs=0.01)  # s: a settle check may end a tick apart
    assert slept[2] == pytest.approx(plain[2], abs=0.05)  # breakaway peak, N·m (~1 %)
    assert slept[3] == pytest.approx(plain[3], abs=0.1)  # unscrew peak (1.39-1.46 over screws)
    assert slept[4] == pytest.approx(plain[4], abs=1e-3)  # rad turned
    assert slept[5] == pytest.approx(plain[5], abs=5e-5)  # thread travel while turning, m
    assert slept[6] == pytest.approx(plain[6], abs=1e-3)  # final lift of the freed screw, m
    assert plain[7] == 9 and slept[7] == 2  # sleeping did happen: only arm and worked screw


def test_no_part_of_the_arm_comes_near_the_table_inside_the_workspace(twin):
    """The table has no collision geometry; this is why it needs none: at every corner of the
    workspace box, at any yaw, every collision geom of the arm and tool (bounding sphere)
    stays above the table top (z = 0) by 2 cm."""
    m, d = twin.scene.model, twin.scene.data
    kin = twin.backend.controller.kin
    ws = WorkspaceLimits.around(twin.layout)
    arm_tree = m.body_treeid[m.body(scene_module.JOINT_BODY_ROOT).id]
    geoms = [
        g
        for g in range(m.ngeom)
        if m.body_treeid[m.geom_bodyid[g]] == arm_tree
        and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]
    lowest = math.inf
    try:
        for x, y, z, yaw in itertools.product(ws.x, ws.y, ws.z, (-3.1, -1.5, 0.0, 1.5, 3.1)):
            q = kin.solve(np.array([x, y, z]), yaw, twin.home_q)
            assert q is not None
            d.qpos[twin.scene.index.arm_qpos] = q
            mujoco.mj_forward(m, d)
            lowest = min(lowest, min(d.geom_xpos[g][2] - m.geom_rbound[g] for g in geoms))
    finally:
        twin.reset()
    assert lowest > 0.02
    for name in ("floor", "table"):
        g = m.geom(name).id
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
