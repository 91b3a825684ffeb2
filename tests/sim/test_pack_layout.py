"""The pack layout and its MuJoCo build: names, placement, idle stability."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nesytamp.cad import M8
from nesytamp.sim.oracles import PackOracle
from nesytamp.sim.pack import PackLayout, build_pack, screw_placement
from nesytamp.sim.testing import SocketRig


def test_default_layout():
    lay = PackLayout()
    assert lay.screw_ids == tuple(f"s{k}" for k in range(8))
    poses = np.array([lay.nominal_pose(s) for s in lay.screw_ids])
    assert poses[:, 0].mean() == pytest.approx(0.55)
    assert poses[:, 1].mean() == pytest.approx(0.0)
    assert np.all(poses[:, 2] == pytest.approx(lay.cover_top_z + lay.screw.head_height))
    assert np.all(poses[:, 3] == 0.0)
    sx, sy = lay.cover_size
    assert np.all(np.abs(poses[:, 0] - lay.centre_x) < sx / 2 - lay.screw.across_flats)
    assert np.all(np.abs(poses[:, 1] - lay.centre_y) < sy / 2 - lay.screw.across_flats)
    d = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
    assert d[~np.eye(8, dtype=bool)].min() == pytest.approx(0.08)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(rows=1, cols=4), ">= 8 screws"),
        (dict(spacing_x=-0.08), "spacing_x"),
        (dict(spacing_y=0.02), "no room"),
        (dict(cover_top_z=float("nan")), "cover_top_z"),
        (dict(placement_jitter=-1e-3), "placement_jitter"),
        (dict(placement_jitter=0.02), "out of proportion"),
        (dict(cover_margin=0.005), "cover_margin"),
    ],
)
def test_layout_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PackLayout(**kwargs)


def test_unknown_screw_id_names_the_valid_ones():
    with pytest.raises(KeyError, match="s7"):
        PackLayout().nominal_pose("s8")


def test_placement_is_seeded():
    a = screw_placement(PackLayout(pack_seed=1))
    b = screw_placement(PackLayout(pack_seed=1))
    c = screw_placement(PackLayout(pack_seed=2))
    assert a == b
    assert a != c
    angles = [p.hex_angle for p in a.values()]
    assert all(-math.pi / 6 <= x < math.pi / 6 for x in angles)
    assert np.std(angles) > 0.05


def _compiled(layout: PackLayout) -> tuple[mujoco.MjModel, mujoco.MjData]:
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    build_pack(spec, layout)
    spec.worldbody.add_site(name="socket_tip", pos=[0.55, 0.0, 0.3])  # a tool far away
    model = spec.compile()
    return model, mujoco.MjData(model)


@pytest.mark.parametrize("layout", [PackLayout(), PackLayout(rows=3, cols=4, screw=M8)])
def test_build_pack_names_and_true_poses(layout):
    model, data = _compiled(layout)
    mujoco.mj_forward(model, data)
    assert model.body("pack").id > 0
    model.geom("pack_cover")
    placement = screw_placement(layout)
    oracle = PackOracle(model, data, layout)
    for sid in layout.screw_ids:
        model.joint(f"screw_{sid}_rot")
        model.joint(f"screw_{sid}_lift")
        eq = model.equality(f"screw_{sid}_thread")
        assert eq.data[1] == pytest.approx(layout.screw.pitch / (2 * math.pi))
        for i in range(3):
            assert model.geom(f"screw_{sid}_head{i}").bodyid[0] == model.body(f"screw_{sid}").id
        x, y, z, th = oracle.screw_pose(sid)
        nx, ny, nz, _ = layout.nominal_pose(sid)
        p = placement[sid]
        assert (x, y, z) == pytest.approx((nx + p.dx, ny + p.dy, nz), abs=1e-9)
        assert th == pytest.approx(p.hex_angle, abs=1e-9)
        assert oracle.unscrew_travel(sid) == 0.0
        assert not oracle.is_removed(sid)


def test_build_pack_twice_is_an_error():
    spec = mujoco.MjSpec()
    build_pack(spec, PackLayout())
    with pytest.raises(ValueError, match="already"):
        build_pack(spec, PackLayout())


def test_pack_idles_without_warnings_and_screws_stay_seated():
    rig = SocketRig(PackLayout())
    rig.step(5000)
    assert rig.warnings() == {}
    assert rig.data.ncon == 0  # seated heads are excluded from colliding with their cover
    for sid in rig.layout.screw_ids:
        assert abs(rig.data.joint(f"screw_{sid}_rot").qpos[0]) < 1e-6
        assert abs(rig.oracle.unscrew_travel(sid)) < 1e-6
        assert rig.mechanics.phase(sid) == "seated"
    assert np.all(np.isfinite(rig.data.qpos))


def test_head_visible_against_cover_in_rgb_and_depth():
    """Rendered from above, the head differs from the cover in colour and in depth."""
    rig = SocketRig(PackLayout())
    x, y, z, _ = rig.oracle.screw_pose("s5")
    rig.place((x + 0.05, y, z + 0.05), 0.0)  # socket out of the way
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [x, y, z]
    cam.distance, cam.elevation, cam.azimuth = 0.08, -90.0, 90.0
    r = mujoco.Renderer(rig.model, 64, 64)
    r.update_scene(rig.data, camera=cam)
    rgb = r.render().astype(float)
    r.enable_depth_rendering()
    r.update_scene(rig.data, camera=cam)
    depth = r.render()
    r.close()
    centre = rgb[28:36, 28:36].mean()
    cover = rgb[:6, :6].mean()
    assert centre > cover + 60  # metallic head on dark grey cover
    assert depth[:6, :6].mean() - depth[30:34, 30:34].mean() == pytest.approx(
        rig.layout.screw.head_height, abs=5e-4
    )
