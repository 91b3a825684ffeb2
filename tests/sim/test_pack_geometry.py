"""Screw and socket geometry: the figures the twin's engagement rests on, checked independently."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nesytamp.cad import M6, M8, ScrewSpec, socket_for, wrap_hex_angle
from nesytamp.sim.geometry import add_hex_head, add_socket


def _hexagon(apothem: float, angle: float) -> np.ndarray:
    """Vertices (6, 2) of a hexagon whose flat normals lie at angle + k·60°."""
    r = apothem / math.cos(math.pi / 6)
    a = angle + math.pi / 6 + np.arange(6) * math.pi / 3
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def _inside_hexagon(points: np.ndarray, apothem: float, angle: float = 0.0) -> np.ndarray:
    normals = np.array(
        [[math.cos(angle + k * math.pi / 3), math.sin(angle + k * math.pi / 3)] for k in range(6)]
    )
    return np.all(points @ normals.T <= apothem + 1e-12, axis=-1)


@pytest.mark.parametrize("screw", [M6, M8])
def test_angular_window_matches_a_polygon_containment_search(screw):
    sock = socket_for(screw)
    head_apothem = 0.5 * screw.across_flats

    def fits(delta: float) -> bool:
        return bool(np.all(_inside_hexagon(_hexagon(head_apothem, delta), sock.bore_apothem)))

    lo, hi = 0.0, math.pi / 6
    assert fits(lo) and not fits(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    assert sock.angular_window == pytest.approx(lo, abs=1e-9)
    assert math.radians(2.0) < sock.angular_window < math.radians(4.0)


@pytest.mark.parametrize("screw", [M6, M8])
def test_lateral_tolerances_follow_from_the_dimensions(screw):
    sock = socket_for(screw)
    assert sock.fit_tolerance == pytest.approx(sock.clearance)
    assert sock.capture_tolerance == pytest.approx(sock.clearance + sock.chamfer_width)
    assert sock.mouth_apothem - 0.5 * screw.across_flats == pytest.approx(sock.capture_tolerance)
    # A head shifted along a flat normal by just under the fit tolerance fits the bore,
    # just over does not.
    head = _hexagon(0.5 * screw.across_flats, 0.0)
    shift = np.array([sock.fit_tolerance, 0.0])
    assert np.all(_inside_hexagon(head + 0.999 * shift, sock.bore_apothem))
    assert not np.all(_inside_hexagon(head + 1.001 * shift, sock.bore_apothem))
    # The mouth admits the head at any angle (so a misaligned head can be turned into place).
    for angle in np.linspace(0, math.pi / 3, 13):
        head = _hexagon(0.5 * screw.across_flats, angle)
        assert np.all(_inside_hexagon(head, sock.mouth_apothem))
    assert sock.bore_depth >= screw.head_height + sock.chamfer_height
    assert sock.engage_depth < screw.head_height  # reachable while the socket rests on the cover


def test_m6_socket_figures():
    sock = socket_for(M6)
    assert sock.capture_tolerance == pytest.approx(0.001)
    assert sock.inner_across_flats == pytest.approx(0.0103)
    assert math.degrees(sock.angular_window) == pytest.approx(3.126, abs=1e-3)


def _socket_model(screw: ScrewSpec) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="socket")
    add_socket(body, socket_for(screw))
    return spec.compile()


def _inside_any_box(model: mujoco.MjModel, data: mujoco.MjData, p: np.ndarray) -> np.ndarray:
    inside = np.zeros(len(p), dtype=bool)
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
            continue
        local = (p - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)
        inside |= np.all(np.abs(local) <= model.geom_size[g], axis=1)
    return inside


@pytest.mark.parametrize("screw", [M6, M8])
def test_socket_opening_is_free_and_its_walls_are_closed(screw):
    sock = socket_for(screw)
    model = _socket_model(screw)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    tip = data.site("socket_tip").xpos
    assert tip == pytest.approx([0, 0, -sock.length])
    rng = np.random.default_rng(0)
    n = 20000
    # Points inside the ideal opening: the straight bore and the chamfer frustum.
    h = rng.uniform(0.0, sock.bore_depth, n)  # height above the mouth
    apothem = np.where(
        h < sock.chamfer_height,
        sock.mouth_apothem - sock.chamfer_width * h / sock.chamfer_height,
        sock.bore_apothem,
    )
    xy = rng.uniform(-1, 1, (n, 2)) * sock.mouth_apothem * 1.2
    keep = np.array(
        [_inside_hexagon(xy[i : i + 1], apothem[i] - 1e-6)[0] for i in range(n)], dtype=bool
    )
    pts = np.column_stack([xy[keep], tip[2] + h[keep]])
    assert len(pts) > 5000
    assert not np.any(_inside_any_box(model, data, pts))
    # Points in the wall, 0.3 mm behind the bore's flats, are inside some geom: no gaps.
    k = 5000
    ang = rng.uniform(0, 2 * math.pi, k)
    hh = rng.uniform(sock.chamfer_height + 1e-4, sock.bore_depth - 1e-4, k)
    a = sock.bore_apothem + 0.0003
    rel = ((ang + math.pi / 6) % (math.pi / 3)) - math.pi / 6  # polar angle from a flat normal
    r = a / np.cos(rel)
    wall = np.column_stack([r * np.cos(ang), r * np.sin(ang), tip[2] + hh])
    assert np.all(_inside_any_box(model, data, wall))
    # ... and 0.2 mm behind the chamfer's faces too (the lead-in is solid).
    hc = rng.uniform(5e-5, sock.chamfer_height - 5e-5, k)
    a = sock.mouth_apothem - sock.chamfer_width * hc / sock.chamfer_height + 0.0002
    r = a / np.cos(rel)
    lead = np.column_stack([r * np.cos(ang), r * np.sin(ang), tip[2] + hc])
    assert np.all(_inside_any_box(model, data, lead))


def test_hex_head_boxes_are_the_hexagon():
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="screw")
    add_hex_head(body, M6, "head")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.007, 0.007, (20000, 2))
    p = np.column_stack([xy, np.full(len(xy), -0.5 * M6.head_height)])
    in_boxes = _inside_any_box(model, data, p)
    in_hex = _inside_hexagon(xy, 0.5 * M6.across_flats)
    assert np.array_equal(in_boxes, in_hex)
    assert model.body_mass[1] == pytest.approx(M6.mass_kg)


def test_screwspec_validation_names_the_field():
    with pytest.raises(ValueError, match="pitch"):
        ScrewSpec("bad", 0.01, 0.004, -0.001, 0.006, 4.5, 0.4, 0.006, 0.006)
    with pytest.raises(ValueError, match="breakaway"):
        ScrewSpec("bad", 0.01, 0.004, 0.001, 0.006, 0.3, 0.4, 0.006, 0.006)
    with pytest.raises(ValueError, match="shank"):
        ScrewSpec("bad", 0.01, 0.004, 0.001, 0.006, 4.5, 0.4, 0.012, 0.006)
    with pytest.raises(ValueError, match="thread_length"):
        ScrewSpec("bad", 0.01, 0.004, 0.001, float("nan"), 4.5, 0.4, 0.006, 0.006)


def test_screw_figures():
    assert (M6.across_flats, M6.pitch, M8.across_flats, M8.pitch) == (0.010, 0.001, 0.013, 0.00125)
    assert M6.turns_to_release == pytest.approx(6.0)
    assert M6.lift_per_rad * 2 * math.pi == pytest.approx(M6.pitch)


@pytest.mark.parametrize("angle", [-3.0, -0.6, -0.5235987755982988, 0.0, 0.4, 0.5235987, 7.0])
def test_wrap_hex_angle(angle):
    w = wrap_hex_angle(angle)
    assert -math.pi / 6 <= w < math.pi / 6
    k = (angle - w) / (math.pi / 3)
    assert k == pytest.approx(round(k), abs=1e-9)
