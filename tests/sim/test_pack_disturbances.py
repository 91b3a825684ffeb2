"""Disturbances: validated configs, deterministic schedules, exact edits and exact restores."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from nesytamp.sim.disturbances import (
    PRESETS,
    DisturbanceConfig,
    DisturbanceConfigError,
    DisturbanceSchedule,
    DisturbanceState,
    LightState,
    apply_disturbance,
    preset,
)
from nesytamp.sim.pack import PackLayout
from nesytamp.sim.testing import SocketRig


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (dict(camera_shift_mm=-1.0), "camera_shift_mm"),
        (dict(camera_rotation_deg=float("nan")), "camera_rotation_deg"),
        (dict(light_switch_prob=1.5), "light_switch_prob"),
        (dict(light_switch_off_prob=-0.1), "light_switch_off_prob"),
        (dict(light_intensity_jitter=1.0), "light_intensity_jitter"),
        (dict(light_colour_jitter=float("inf")), "light_colour_jitter"),
        (dict(light_switch_intensity=(0.0, 1.0)), "light_switch_intensity"),
        (dict(light_switch_intensity=(1.5, 1.0)), "light_switch_intensity"),
        (dict(light_direction_jitter_deg=120.0), "light_direction_jitter_deg"),
        (dict(camera_onset_task=-3), "camera_onset_task"),
        (dict(camera_onset_task=2.5), "camera_onset_task"),
        (dict(tool_wear_mm_per_task=0.01), "tool_wear"),
        (dict(tool_wear_max_mm=-2.0), "tool_wear_max_mm"),
        (dict(coarse_sigma_mm="3"), "coarse_sigma_mm"),
        (dict(coarse_sigma_deg=45.0), "coarse_sigma_deg"),
        (dict(hex_angles_per_task=1), "hex_angles_per_task"),
        (dict(camera_shift_direction=(0.0, 1.0)), "camera_shift_direction"),
        (dict(camera_shift_direction=(0.0, float("nan"), 1.0)), "camera_shift_direction"),
        (dict(camera_shift_direction=(0.0, True, 1.0)), "camera_shift_direction"),
        (dict(camera_shift_direction=(0.0, 0.0, 0.0)), "camera_shift_direction"),
        (dict(camera_rotation_axis=(0.0, 0.0, 0.0)), "camera_rotation_axis"),
        (dict(tool_wear_direction=(1.0, 0.0, 0.0)), "tool_wear_direction"),
        (dict(light_switch_tasks=(5, 3)), "light_switch_tasks"),
        (dict(light_switch_tasks=(0, 3)), "light_switch_tasks"),
        (dict(light_switch_tasks=(3,), light_switch_prob=0.1), "light_switch_tasks"),
        (dict(light_schedule_seed=-1), "light_schedule_seed"),
        (dict(coarse_sigma_z_mm=8.0), "coarse_sigma_z_mm"),
        (dict(coarse_sigma_tilt_deg=-0.5), "coarse_sigma_tilt_deg"),
    ],
)
def test_config_validation_names_the_field(kwargs, field):
    with pytest.raises(DisturbanceConfigError, match=field):
        DisturbanceConfig(**kwargs)


def test_presets():
    assert set(PRESETS) >= {"nominal", "lighting", "camera", "tool_wear", "all"}
    assert preset("nominal") == DisturbanceConfig()
    with pytest.raises(KeyError, match="tool_wear"):
        preset("fog")
    cam, wear = preset("camera"), preset("tool_wear")
    assert 2.0 <= cam.camera_shift_mm <= 5.0 and 1.0 <= cam.camera_rotation_deg <= 3.0
    assert 1.5 <= wear.tool_wear_max_mm <= 3.0
    # "all" (the calibrated default) has every disturbance on, each milder than its own preset.
    allc = preset("all")
    assert 0.0 < allc.camera_shift_mm < cam.camera_shift_mm
    assert 0.0 < allc.camera_rotation_deg < cam.camera_rotation_deg
    assert 0.0 < allc.tool_wear_max_mm < wear.tool_wear_max_mm
    # Stationary once set in: lighting jitters per task but never switches regime.
    assert allc.light_switch_prob == 0.0 and allc.light_intensity_jitter > 0.0
    assert 2.0 <= allc.coarse_sigma_mm <= 4.0


def _states(config, seed, n=40):
    sch = DisturbanceSchedule(config, seed)
    return [sch.at(i) for i in range(n)]


def test_schedule_is_deterministic_and_order_free():
    cfg = preset("all")
    a = _states(cfg, 11)
    b = _states(cfg, 11)
    assert a == b
    sch = DisturbanceSchedule(cfg, 11)
    assert [sch.at(i) for i in reversed(range(40))][::-1] == a
    c = _states(cfg, 12)
    assert a != c
    assert all(x.pack_offset != y.pack_offset for x, y in zip(a, c, strict=True))


def test_nominal_schedule_is_nominal():
    for s in _states(preset("nominal"), 3, 20):
        assert s.camera_shift == (0.0, 0.0, 0.0) and s.camera_rotation == (0.0, 0.0, 0.0)
        assert s.tool_offset == (0.0, 0.0, 0.0) and s.pack_offset == (0.0, 0.0, 0.0)
        assert s.hex_angles is None and s.lighting_regime == 0
        assert s.lights == DisturbanceState.nominal().lights


def test_camera_displacement_appears_at_onset_and_persists():
    cfg = DisturbanceConfig(camera_shift_mm=3.0, camera_rotation_deg=2.0, camera_onset_task=10)
    sch = DisturbanceSchedule(cfg, 5)
    assert sch.at(9).camera_shift == (0.0, 0.0, 0.0)
    on = [sch.at(i) for i in (10, 11, 200)]
    assert on[0].camera_shift == on[1].camera_shift == on[2].camera_shift
    assert np.linalg.norm(on[0].camera_shift) == pytest.approx(0.003)
    assert np.linalg.norm(on[0].camera_rotation) == pytest.approx(math.radians(2.0))


def test_camera_shift_and_rotation_go_the_given_ways():
    cfg = DisturbanceConfig(
        camera_shift_mm=3.0,
        camera_rotation_deg=2.0,
        camera_shift_direction=(0.0, 0.0, -2.0),
        camera_rotation_axis=(0.0, 3.0, 0.0),
    )
    given = DisturbanceSchedule(cfg, 5).at(0)
    assert given.camera_shift == pytest.approx((0.0, 0.0, -0.003))  # normalised, then scaled
    assert given.camera_rotation == pytest.approx((0.0, math.radians(2.0), 0.0))


def test_a_scenario_is_a_fixed_event_and_the_seed_only_noise():
    """Same scenario, other seeds: the same knock, wear and lighting schedule; other per-task
    noise (coarse pose with its height and tilt, hex angles, lighting jitter)."""
    cfg = dataclasses.replace(preset("all"), light_switch_prob=0.05)
    a, b = DisturbanceSchedule(cfg, 3), DisturbanceSchedule(cfg, 4)
    for i in (0, 14, 15, 60, 250):
        sa, sb = a.at(i), b.at(i)
        assert sa.camera_shift == sb.camera_shift and sa.camera_rotation == sb.camera_rotation
        assert sa.tool_offset == sb.tool_offset
        assert sa.lighting_regime == sb.lighting_regime
        assert sa.pack_offset != sb.pack_offset and sa.hex_angles != sb.hex_angles
        assert sa.pack_lift != sb.pack_lift and sa.pack_tilt != sb.pack_tilt
        assert sa.lights != sb.lights  # the jitter about the same regime
    assert a.switch_tasks(200) == b.switch_tasks(200) != []
    # The knock of "all" is the documented default direction, whatever the seed.
    on = a.at(cfg.camera_onset_task)
    unit = np.array(cfg.camera_shift_direction) / np.linalg.norm(cfg.camera_shift_direction)
    assert np.array(on.camera_shift) == pytest.approx(unit * cfg.camera_shift_mm * 1e-3)
    # Another lighting schedule is another scenario: its own schedule seed.
    other = DisturbanceSchedule(dataclasses.replace(cfg, light_schedule_seed=1), 3)
    assert other.switch_tasks(200) != a.switch_tasks(200)


def test_listed_switch_tasks_are_the_switches():
    cfg = dataclasses.replace(preset("lighting"), light_switch_prob=0.0, light_switch_tasks=(7, 40))
    sch = DisturbanceSchedule(cfg, 0)
    assert [sch.at(i).lighting_regime for i in (0, 6, 7, 39, 40, 99)] == [0, 0, 7, 7, 40, 40]
    assert sch.switch_tasks(100) == [7, 40]


def test_the_coarse_pose_errs_in_height_and_tilt():
    sch = DisturbanceSchedule(preset("coarse"), 0)
    states = [sch.at(i) for i in range(400)]
    z = np.array([s.pack_lift for s in states])
    tilt = np.array([s.pack_tilt for s in states])
    assert 0.0008 < float(z.std()) < 0.0012  # σ ≈ 1 mm
    assert np.abs(z).max() <= 3 * 0.001 + 1e-12  # clipped at 3σ
    assert math.radians(0.4) < float(tilt.std()) < math.radians(0.6)  # σ ≈ 0.5° per axis


def test_a_tilted_lifted_pack_moves_its_heads_and_keeps_the_screws_upright(rig):
    m, d = rig.model, rig.data
    mujoco.mj_forward(m, d)
    before = {s: np.array(rig.oracle.screw_pose(s)) for s in rig.layout.screw_ids}
    tilt = math.radians(1.5)
    state = dataclasses.replace(DisturbanceState.nominal(), pack_lift=0.002, pack_tilt=(tilt, 0.0))
    apply_disturbance(m, state)
    mujoco.mj_forward(m, d)
    lay = rig.layout
    for sid in lay.screw_ids:
        x, _, z, _ = rig.oracle.screw_pose(sid)
        # A turn about world x through the cover's top centre: a head's height changes by
        # y·sin(tilt) (y from the pack's centre), and the whole pack rises by the lift.
        dy = before[sid][1] - lay.centre_y
        assert z - before[sid][2] == pytest.approx(0.002 + dy * math.sin(tilt), abs=2e-5)
        assert x == pytest.approx(before[sid][0], abs=1e-6)
        b = m.body(f"screw_{sid}").id
        axis = d.xmat[b].reshape(3, 3)[:, 2]
        assert axis == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)  # the screw stays upright
    apply_disturbance(m, DisturbanceState.nominal())
    mujoco.mj_forward(m, d)
    for sid in lay.screw_ids:
        assert np.array(rig.oracle.screw_pose(sid)) == pytest.approx(before[sid], abs=1e-12)


def test_tool_wear_grows_then_saturates():
    cfg = DisturbanceConfig(tool_wear_mm_per_task=0.01, tool_wear_max_mm=2.5)
    sch = DisturbanceSchedule(cfg, 5)
    wear = [sch.at(i).tool_wear_m for i in (0, 50, 100, 250, 400)]
    assert wear == pytest.approx([0.0, 0.0005, 0.001, 0.0025, 0.0025])
    d1, d2 = np.array(sch.at(30).tool_offset), np.array(sch.at(300).tool_offset)
    assert np.cross(d1, d2) == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)  # one direction per run


def test_lighting_switches_suddenly_and_jitters_in_between():
    cfg = dataclasses.replace(preset("lighting"), light_switch_prob=0.1)
    states = _states(cfg, 2, 200)
    regimes = [s.lighting_regime for s in states]
    starts = sorted(set(regimes))
    assert regimes[0] == 0 and 8 <= len(starts) <= 35
    # Within a regime the intensity stays within the jitter of the regime's level.
    key = np.array([s.lights[0].intensity for s in states])
    for r in starts[1:4]:
        block = key[[i for i, x in enumerate(regimes) if x == r]]
        assert block.max() / block.min() <= (1.15 / 0.85) + 1e-9
    assert key.max() / key.min() > 1.5  # switches move it much further
    for s in states:
        for light in s.lights:
            bound = 10.0 + (25.0 if s.lighting_regime else 0.0)
            assert math.hypot(*light.tilt) <= math.radians(bound) + 1e-12


@pytest.fixture
def rig() -> SocketRig:
    return SocketRig(PackLayout())


def _quat_angle(q1, q2) -> float:
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def test_apply_changes_exactly_the_configured_amounts_and_nominal_restores(rig):
    m, d = rig.model, rig.data
    mujoco.mj_forward(m, d)
    key = m.light("key_light").id
    cam = m.camera("wrist_cam").id
    before = dict(
        diffuse=m.light_diffuse.copy(),
        ldir=m.light_dir.copy(),
        cam_pos=m.cam_pos[cam].copy(),
        cam_quat=m.cam_quat[cam].copy(),
        tip=rig.tip(),
        poses={s: np.array(rig.oracle.screw_pose(s)) for s in rig.layout.screw_ids},
        body_pos=m.body_pos.copy(),
        body_quat=m.body_quat.copy(),
        active=m.light_active.copy(),
    )
    state = DisturbanceState(
        task_index=5,
        lights=(
            LightState("key_light", intensity=0.5, tint=(1.0, 0.9, 0.8), tilt=(0.06, -0.08)),
            LightState("fill_light", active=False),
        ),
        camera_shift=(0.003, 0.0, -0.001),
        camera_rotation=(0.0, math.radians(2.0), 0.0),
        tool_offset=(0.0015, -0.002, 0.0),
        pack_offset=(0.002, -0.003, math.radians(1.0)),
        hex_angles=tuple(0.1 * k for k in range(8)),
    )
    apply_disturbance(m, state)
    mujoco.mj_forward(m, d)
    assert m.light_diffuse[key] == pytest.approx(before["diffuse"][key] * [0.5, 0.45, 0.4])
    angle = math.acos(float(np.dot(m.light_dir[key], before["ldir"][key])))
    assert angle == pytest.approx(0.1, abs=1e-9)
    assert m.light_active[m.light("fill_light").id] == 0
    assert m.cam_pos[cam] - before["cam_pos"] == pytest.approx([0.003, 0.0, -0.001])
    assert _quat_angle(m.cam_quat[cam], before["cam_quat"]) == pytest.approx(math.radians(2.0))
    # The live socket tip (the truth) moved by the tool wear; the commanded pose did not.
    assert rig.tip() - before["tip"] == pytest.approx([0.0015, -0.002, 0.0], abs=1e-12)
    # The pack moved rigidly: every screw by the offset plus the yaw about the pack origin.
    origin = before["body_pos"][m.body("pack").id][:2]
    c, s = math.cos(math.radians(1.0)), math.sin(math.radians(1.0))
    for k, sid in enumerate(rig.layout.screw_ids):
        x, y, z, th = rig.oracle.screw_pose(sid)
        rel = before["poses"][sid][:2] - origin
        turned = np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1]])
        expected = origin + turned + np.array([0.002, -0.003])
        assert (x, y) == pytest.approx(tuple(expected), abs=1e-12)
        assert z == pytest.approx(before["poses"][sid][2], abs=1e-12)
        assert math.remainder(th - 0.1 * k - math.radians(1.0), math.pi / 3) == pytest.approx(
            0.0, abs=1e-9
        )
    apply_disturbance(m, DisturbanceState.nominal())
    mujoco.mj_forward(m, d)
    assert np.array_equal(m.light_diffuse, before["diffuse"])
    assert np.allclose(m.light_dir, before["ldir"], atol=1e-15)
    assert np.array_equal(m.light_active, before["active"])
    assert np.array_equal(m.cam_pos[cam], before["cam_pos"])
    assert np.allclose(m.cam_quat[cam], before["cam_quat"], atol=1e-15)
    assert np.array_equal(m.body_pos, before["body_pos"])
    assert np.allclose(m.body_quat, before["body_quat"], atol=1e-15)
    assert rig.tip() == pytest.approx(before["tip"], abs=1e-15)


def test_scheduled_states_apply_without_breaking_the_physics(rig):
    sch = DisturbanceSchedule(preset("all"), 0)
    for i in (0, 80, 300):
        state = sch.at(i)
        apply_disturbance(rig.model, state)
        mujoco.mj_forward(rig.model, rig.data)
        x, y, _, _ = rig.oracle.screw_pose("s0")
        nx, ny, _, _ = rig.layout.nominal_pose("s0")
        # The coarse-pose error is physical: the screw sits off the drawing by millimetres.
        assert math.hypot(x - nx, y - ny) < 0.03
        assert rig.oracle.socket_offset("s0") is not None
        rig.step(300)
        assert rig.warnings() == {}
        off = np.array(rig.tip()) - np.array(rig.model.body("rig_base").pos)
        assert np.isfinite(off).all()
    errors = [math.hypot(*(np.array(sch.at(i).pack_offset[:2]))) for i in range(200)]
    assert 0.002 < float(np.sqrt(np.mean(np.square(errors)) / 2)) < 0.004  # σ ≈ 3 mm per axis


def test_lighting_changes_the_rendered_image(rig):
    x, y, z, _ = rig.oracle.screw_pose("s0")
    rig.place((x, y, z + 0.03), 0.0)
    r = mujoco.Renderer(rig.model, 48, 64)

    def mean_rgb() -> np.ndarray:
        r.update_scene(rig.data, camera="wrist_cam")
        return r.render().reshape(-1, 3).mean(axis=0)

    nominal = mean_rgb()
    dim = DisturbanceState(
        task_index=1,
        lights=(LightState("key_light", intensity=0.3), LightState("fill_light", intensity=0.3)),
    )
    apply_disturbance(rig.model, dim)
    darker = mean_rgb()
    warm = DisturbanceState(
        task_index=2,
        lights=(
            LightState("key_light", tint=(1.0, 0.8, 0.5)),
            LightState("fill_light", tint=(1.0, 0.8, 0.5)),
        ),
    )
    apply_disturbance(rig.model, warm)
    tinted = mean_rgb()
    apply_disturbance(rig.model, DisturbanceState.nominal())
    restored = mean_rgb()
    r.close()
    assert darker.mean() < 0.8 * nominal.mean()
    assert tinted[2] / tinted[0] < 0.9 * nominal[2] / nominal[0]  # bluer channel dropped
    assert np.array_equal(restored, nominal)
