"""Featurisers: raw sensor records (as stored: ``arrays`` + ``meta``) -> model input tensors,
and the pose targets of the pose estimators (world-frame labels <-> model outputs).

Every featuriser reads the exact ``(arrays, meta)`` pair that ``Record.to_arrays()`` produces
and the sensor store keeps, so inference on a live record and training on a stored one go
through one code path. Normalisations are fixed constants (documented per function), never
statistics of a data set, so a checkpoint needs nothing besides its weights and card.

Pose targets (what a pose model regresses):
- ``vision_pose``: the screw pose relative to the TCP at capture, in the TCP's yaw-rotated
  frame: ``d = R(-yaw_tcp) (p_screw - p_tcp)`` in millimetres, and the hex angle difference
  ``Δθ = θ_screw - yaw_tcp`` as ``(cos 6Δθ, sin 6Δθ)`` (6Δθ makes the target continuous over
  the head's 60° symmetry): 5 numbers ``[dx, dy, dz (mm), cos 6Δθ, sin 6Δθ]``.
- ``force_pose``: the screw's head-top position relative to the probe's reference (the centre's
  x, y; the top touch's stop height: ``ForceProbe.reference``), world axes, mm: ``[dx, dy, dz]``.
  The touches locate the head's axis and top; they say little about its hex angle, and Insert
  finds the angle by spinning, so the force estimate keeps the centre's θ.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from nesytamp.errors import NesytampError
from nesytamp.execution.records import PUSH_DIRECTIONS, STORED_WINDOW, sensor_to_world


class FeatureError(NesytampError, ValueError):
    """A stored record cannot be featurised (missing field, wrong shape, non-finite value)."""


def _get(arrays: Mapping[str, np.ndarray], key: str, kind: str) -> np.ndarray:
    try:
        arr = np.asarray(arrays[key])
    except KeyError:
        raise FeatureError(f"{kind} record has no array {key!r}; has {sorted(arrays)}") from None
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise FeatureError(f"{kind} record: array {key!r} contains NaN or Inf")
    return arr


def _meta(meta: Mapping[str, Any], key: str, kind: str) -> Any:
    try:
        return meta[key]
    except KeyError:
        raise FeatureError(f"{kind} record has no meta field {key!r}; has {sorted(meta)}") from None


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


# ---------------------------------------------------------------------------------------------
# vision


@dataclass(frozen=True)
class VisionFeatureConfig:
    """The RGB-D crop a vision model sees.

    A square window of side ``crop_frac`` x the frame's shorter side, centred at
    ``center_frac`` (fractions of width, height; (0.5, 0.5) = image centre, or where the screw
    under the socket appears for an offset camera), resampled (area-weighted bilinear) to
    ``size`` x ``size``.
    """

    size: int = 64
    # Half the frame: the twin's 128-px wrist camera looks at the tool axis below the socket,
    # so the head appears just above the image centre (the socket fills the bottom); a 64-px
    # window at full resolution (~1.2 px per mm at approach height) keeps the resolution
    # sub-mm poses need, with room for ~10 mm of coarse-pose error.
    crop_frac: float = 0.5
    center_frac: tuple[float, float] = (0.5, 0.45)

    def __post_init__(self) -> None:
        if self.size < 8:
            raise ValueError(f"VisionFeatureConfig.size: must be >= 8, got {self.size}")
        if not 0.05 <= self.crop_frac <= 1.0:
            raise ValueError(
                f"VisionFeatureConfig.crop_frac: must be in [0.05, 1], got {self.crop_frac}"
            )
        if not all(0.0 <= c <= 1.0 for c in self.center_frac):
            raise ValueError(
                f"VisionFeatureConfig.center_frac: fractions in [0, 1], got {self.center_frac}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


VISION_CHANNELS = 5
DEPTH_SCALE_M = 0.01  # relief channel unit: 1 = 1 cm
DEPTH_CLIP = 5.0  # relief clipped to +-5 cm: farther structure carries no screw information
MEDIAN_SCALE_M = 0.1  # absolute-height channel unit: 1 = 10 cm


def crop_box(h: int, w: int, cfg: VisionFeatureConfig) -> tuple[int, int, int]:
    """``(top, left, side)``: the square, in pixels of an ``h`` x ``w`` frame, that a vision
    model with ``cfg`` reads (``VisionFeatureConfig``), clamped into the frame."""
    side = max(2, round(cfg.crop_frac * min(h, w)))
    cy = round(cfg.center_frac[1] * h - side / 2)
    cx = round(cfg.center_frac[0] * w - side / 2)
    return min(max(cy, 0), h - side), min(max(cx, 0), w - side), side


def stored_window(meta: Mapping[str, Any], shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """``(top, left, frame height, frame width)`` of an rgbd record's pixels within the frame
    it was cut from: a store that keeps only the vision window (``perception.store``) says so
    in the meta under ``STORED_WINDOW``; a whole frame is its own window at (0, 0)."""
    window = meta.get(STORED_WINDOW)
    if window is None:
        return 0, 0, int(shape[0]), int(shape[1])
    try:
        top, left, h, w = (int(v) for v in window)
    except (TypeError, ValueError):
        raise FeatureError(f"rgbd record: bad {STORED_WINDOW} {window!r}") from None
    if top < 0 or left < 0 or top + shape[0] > h or left + shape[1] > w:
        raise FeatureError(
            f"rgbd record: {STORED_WINDOW} {window!r} does not hold pixels of shape {shape[:2]}"
        )
    return top, left, h, w


def vision_window(h: int, w: int) -> tuple[int, int, int]:
    """``crop_box`` of the vision models' featurisation (every vision model reads the default
    ``VisionFeatureConfig``: ``perception.specs``): the only pixels of a frame they read."""
    return crop_box(h, w, VisionFeatureConfig())


def rgbd_features(
    arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], cfg: VisionFeatureConfig
) -> np.ndarray:
    """``(5, S, S)`` float32 from an ``rgbd`` record (``rgb`` (H, W, 3) uint8, ``depth`` (H, W)
    metres, 0 = no return).

    Channels: 0-2 RGB / 255; 3 the relief ``(depth - median) / 1 cm`` clipped to ±5 (median over
    the crop's valid pixels: mostly the cover, so the head shows as a negative bump; pixels with
    no return get 0); 4 a constant plane ``median / 10 cm``, the camera's height above the cover,
    which the relief alone has lost (it sets the scale of everything and the dz target).
    """
    rgb = _get(arrays, "rgb", "rgbd")
    depth = _get(arrays, "depth", "rgbd").astype(np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or depth.shape != rgb.shape[:2]:
        raise FeatureError(f"rgbd record: rgb {rgb.shape} / depth {depth.shape} do not match")
    w_top, w_left, h, w = stored_window(meta, depth.shape)
    top, left, side = crop_box(h, w, cfg)
    top, left = top - w_top, left - w_left  # into the stored pixels
    if top < 0 or left < 0 or top + side > depth.shape[0] or left + side > depth.shape[1]:
        raise FeatureError(
            f"rgbd record: the crop ({side} px at row {top + w_top}, column {left + w_left} of "
            f"the {h} x {w} frame) is not inside the stored window {depth.shape} at row "
            f"{w_top}, column {w_left}"
        )
    rgb = rgb[top : top + side, left : left + side]
    depth = depth[top : top + side, left : left + side]
    valid = depth > 0
    median = float(np.median(depth[valid])) if valid.any() else 0.0
    relief = np.where(valid, np.clip((depth - median) / DEPTH_SCALE_M, -DEPTH_CLIP, DEPTH_CLIP), 0)
    stack = np.concatenate(
        [
            rgb.astype(np.float32).transpose(2, 0, 1) / 255.0,
            relief[None].astype(np.float32),
            np.full((1, side, side), median / MEDIAN_SCALE_M, np.float32),
        ]
    )
    if side != cfg.size:
        t = torch.from_numpy(stack)[None]
        t = F.interpolate(t, size=(cfg.size, cfg.size), mode="bilinear", antialias=True)
        stack = t[0].numpy()
    return np.ascontiguousarray(stack, dtype=np.float32)


def tcp_of(meta: Mapping[str, Any], kind: str = "rgbd") -> tuple[float, float, float, float]:
    tcp = [float(v) for v in _meta(meta, "tcp", kind)]
    if len(tcp) != 4 or not all(math.isfinite(v) for v in tcp):
        raise FeatureError(f"{kind} record: meta 'tcp' must be 4 finite numbers, got {tcp}")
    return tcp[0], tcp[1], tcp[2], tcp[3]


def vision_pose_target(label: tuple[float, ...], meta: Mapping[str, Any]) -> np.ndarray:
    """World screw pose ``label`` [x, y, z, θ] -> the vision_pose target (see module doc)."""
    x, y, z, yaw = tcp_of(meta)
    d = np.asarray(label[:3], dtype=float) - (x, y, z)
    dxy = _rot(-yaw) @ d[:2]
    dth = 6.0 * (float(label[3]) - yaw)
    return np.array(
        [dxy[0] * 1e3, dxy[1] * 1e3, d[2] * 1e3, math.cos(dth), math.sin(dth)], np.float32
    )


def vision_pose_decode(out: np.ndarray, meta: Mapping[str, Any]) -> tuple[float, ...]:
    """vision_pose output (5,) -> world pose [x, y, z, θ]; θ lies within ±30° of the TCP yaw
    (the head looks the same every 60°)."""
    x, y, z, yaw = tcp_of(meta)
    out = np.asarray(out, dtype=float)
    dxy = _rot(yaw) @ (out[:2] * 1e-3)
    theta = yaw + math.atan2(out[4], out[3]) / 6.0
    return (x + dxy[0], y + dxy[1], z + out[2] * 1e-3, theta)


def tip_geometry_target(truth: Mapping[str, Any], meta: Mapping[str, Any]) -> np.ndarray:
    """The geometry the vision classifiers regress on the way to their class (pretraining
    only: it comes from the twin's oracle truth of a frame, ``pretraining.datagen``'s
    ``_tip_truth``): ``[u, v, h]``, the socket tip relative to the screw axis in the TCP's
    yaw-rotated frame (u, v = R(-yaw_tcp) (tip - axis), mm) and the tip's height above the head
    top (mm). The camera is fixed to the tool, so this is what a frame shows the same way at
    any yaw."""
    _, _, _, yaw = tcp_of(meta)
    try:
        dxy = np.array([float(truth["tip_dx_m"]), float(truth["tip_dy_m"])])
        h = float(truth["tip_height_m"])
    except KeyError as exc:
        raise FeatureError(f"rgbd truth has no {exc.args[0]!r}; has {sorted(truth)}") from None
    uv = _rot(-yaw) @ dxy
    out = np.array([uv[0] * 1e3, uv[1] * 1e3, h * 1e3], np.float32)
    if not np.isfinite(out).all():
        raise FeatureError(f"rgbd truth: tip geometry is not finite: {out}")
    return out


# ---------------------------------------------------------------------------------------------
# force probe

PROBE_MAX_TOUCHES = 8
PROBE_TOUCH_FEATURES = 18
PROBE_FEATURES = PROBE_MAX_TOUCHES * PROBE_TOUCH_FEATURES
_FORCE_N = 10.0  # force unit: 10 N
_TORQUE_NM = 0.1  # torque unit: 0.1 N·m


def probe_features(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> np.ndarray:
    """``(144,)`` float32 from a ``force_probe`` record: 8 rows of 18, flattened, one row per
    touch in the probing program's order (rows beyond the record's touches are zero, mask 0;
    more than 8 touches is an error).

    Row = [touch kind (0 top, 1 side); start - reference (mm, x y z); direction (unit, x y z);
    stop - reference (mm, x y z); contacted (0/1); Fx, Fy, Fz / 10 N and Tx, Ty, Tz / 0.1 N·m
    rotated into world axes; mask = 1]. Positions are relative to the probe's reference
    (``ForceProbe.reference``: the centre's x, y, the top touch's stop height), so the target
    (screw minus reference) is translation-free and its z a small residual; the order matters
    because a side touch is only meaningful with its opposite partner (their stops bracket
    the head).
    """
    kind = "force_probe"
    kinds = _get(arrays, "touch_kind", kind).astype(float)
    start = _get(arrays, "start", kind).astype(float)
    direction = _get(arrays, "direction", kind).astype(float)
    tcp = _get(arrays, "contact_tcp", kind).astype(float)
    wrench = _get(arrays, "contact_wrench", kind).astype(float)
    contacted = _get(arrays, "contacted", kind).astype(float)
    ref = np.asarray(_meta(meta, "reference", kind), dtype=float)
    k = kinds.shape[0]
    if not 1 <= k <= PROBE_MAX_TOUCHES:
        raise FeatureError(f"force_probe record: {k} touches; supported 1..{PROBE_MAX_TOUCHES}")
    shapes = (start.shape, direction.shape, tcp.shape, wrench.shape, contacted.shape)
    if shapes != ((k, 4), (k, 3), (k, 4), (k, 6), (k,)):
        raise FeatureError(f"force_probe record: per-touch arrays disagree: {shapes}")
    w = sensor_to_world(wrench, tcp[:, 3])
    rows = np.concatenate(
        [
            kinds[:, None],
            (start[:, :3] - ref[:3]) * 1e3,
            direction,
            (tcp[:, :3] - ref[:3]) * 1e3,
            contacted[:, None],
            w[:, :3] / _FORCE_N,
            w[:, 3:] / _TORQUE_NM,
            np.ones((k, 1)),
        ],
        axis=1,
    )
    out = np.zeros((PROBE_MAX_TOUCHES, PROBE_TOUCH_FEATURES), np.float32)
    out[:k] = rows
    return out.reshape(-1)


def force_pose_target(label: tuple[float, ...], meta: Mapping[str, Any]) -> np.ndarray:
    """World screw pose ``label`` -> force_pose target: head top minus the probe's reference
    (``ForceProbe.reference``), mm."""
    ref = np.asarray(_meta(meta, "reference", "force_probe"), dtype=float)
    return ((np.asarray(label[:3], dtype=float) - ref[:3]) * 1e3).astype(np.float32)


def force_pose_decode(out: np.ndarray, meta: Mapping[str, Any]) -> tuple[float, ...]:
    """force_pose output (3,) mm -> world pose [x, y, z, θ]: the probe's reference plus the
    output, with the centre's θ."""
    c = [float(v) for v in _meta(meta, "reference", "force_probe")]
    out = np.asarray(out, dtype=float) * 1e-3
    return (c[0] + out[0], c[1] + out[1], c[2] + out[2], c[3])


# ---------------------------------------------------------------------------------------------
# insert (socketed)

INSERT_TRACE_POINTS = 16
INSERT_FEATURES = 16 + 12 + 3 * INSERT_TRACE_POINTS


def _resample(series: np.ndarray, n: int) -> np.ndarray:
    """Linear resampling of a 1-D series onto ``n`` evenly spaced points of its own index
    (a single sample is repeated; an empty series gives zeros)."""
    series = np.asarray(series, dtype=float)
    if series.size == 0:
        return np.zeros(n)
    if series.size == 1:
        return np.full(n, series[0])
    return np.interp(np.linspace(0, series.size - 1, n), np.arange(series.size), series)


def insert_features(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> np.ndarray:
    """``(76,)`` float32 from an ``insert`` record (which must hold its push test).

    [push (16): resistance against each of +x, -x, +y, -y / 10 N; peak force / 10 N; distance
    travelled along the push / commanded; vertical force Fz / 10 N] + [insert (12): descent stop
    z, final z (each minus target z, mm); final minus descent stop z (mm); descent ended on
    contact (0/1); turned (0/1); turn angle / 60°; turn peak torque (N·m); turn stalled (0/1);
    peak Fz / 10 N; peak |Tz| / 0.1 N·m; total spin / 2π; log length / 100] + [trace (48): Fz /
    10 N, lateral |F| / 10 N, Tz / 0.1 N·m over the logs, each resampled to 16 points].
    """
    kind = "insert"
    if meta.get("push") is None:
        raise FeatureError("insert record has no push test: the socketed classifier needs one")
    pw = _get(arrays, "push_wrench", kind).astype(float)
    pmax = _get(arrays, "push_max_force_n", kind).astype(float)
    reached = _get(arrays, "push_reached", kind).astype(float)
    origin = np.asarray(meta["push"]["origin"], dtype=float)
    dist = float(meta["push"]["distance_m"])
    world = sensor_to_world(pw, reached[:, 3])
    resistance = -np.einsum("ij,ij->i", world[:, :2], PUSH_DIRECTIONS)
    travelled = np.einsum("ij,ij->i", reached[:, :2] - origin[:2], PUSH_DIRECTIONS) / dist
    target = np.asarray(_meta(meta, "target", kind), dtype=float)
    descent = _get(arrays, "descent_tcp", kind).astype(float)
    final = _get(arrays, "final_tcp", kind).astype(float)
    wl = _get(arrays, "wrench_log", kind).astype(float).reshape(-1, 6)
    tl = _get(arrays, "tcp_log", kind).astype(float).reshape(-1, 4)
    ww = sensor_to_world(wl, tl[:, 3]) if len(wl) else np.zeros((0, 6))
    fz, tz = ww[:, 2], ww[:, 5]
    lateral = np.hypot(ww[:, 0], ww[:, 1])
    turn_status = _meta(meta, "turn_status", kind)
    summary = [
        (descent[2] - target[2]) * 1e3,
        (final[2] - target[2]) * 1e3,
        (final[2] - descent[2]) * 1e3,
        1.0 if _meta(meta, "descent_status", kind) == "contact" else 0.0,
        1.0 if turn_status else 0.0,
        float(_meta(meta, "turn_angle_rad", kind)) / (math.pi / 3),
        float(_meta(meta, "turn_max_torque_nm", kind)),
        1.0 if turn_status == "torque_limit" else 0.0,
        (fz.max() if fz.size else 0.0) / _FORCE_N,
        (np.abs(tz).max() if tz.size else 0.0) / _TORQUE_NM,
        float(_meta(meta, "spin_rad", kind)) / (2 * math.pi),
        len(wl) / 100.0,
    ]
    out = np.concatenate(
        [
            resistance / _FORCE_N,
            pmax / _FORCE_N,
            travelled,
            world[:, 2] / _FORCE_N,
            summary,
            _resample(fz, INSERT_TRACE_POINTS) / _FORCE_N,
            _resample(lateral, INSERT_TRACE_POINTS) / _FORCE_N,
            _resample(tz, INSERT_TRACE_POINTS) / _TORQUE_NM,
        ]
    ).astype(np.float32)
    if not np.isfinite(out).all():
        raise FeatureError("insert record: features are not finite")
    return out


# ---------------------------------------------------------------------------------------------
# unscrew (disassembled)

UNSCREW_TRACE_POINTS = 16
UNSCREW_FEATURES = 10 + 2 * UNSCREW_TRACE_POINTS
_TRAVEL_MM = 10.0  # travel unit: 10 mm (a screw's thread length is of that order)


def unscrew_features(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> np.ndarray:
    """``(42,)`` float32 from an ``unscrew`` record.

    [total angle / (10 turns); final travel / 10 mm; travel per turn (mm/turn, 0 if < 1 turn
    yet); peak torque (N·m); mean torque of the last quarter of the steps (N·m); travel over the
    last quarter / 10 mm; ended on the torque limit (0/1); steps / 100; peak travel / 10 mm;
    last-quarter torque over the median torque (10)] + [torque (N·m) and travel / 10 mm, each
    resampled to 16 points over the steps (32)]. The peak travel and the torque ratio are there
    because a screw freed from its thread may sink back as the socket keeps pressing (the final
    travel drops) while it spins free (the torque falls to the free-spin friction).
    """
    kind = "unscrew"
    angle = _get(arrays, "angle", kind).astype(float)
    torque = _get(arrays, "torque", kind).astype(float)
    travel = _get(arrays, "travel", kind).astype(float)
    statuses = list(_meta(meta, "statuses", kind))
    n = angle.size
    if n < 1 or torque.shape != (n,) or travel.shape != (n,) or len(statuses) != n:
        raise FeatureError(f"unscrew record: step arrays disagree or are empty (n={n})")
    turns = angle[-1] / (2 * math.pi)
    q = max(1, n // 4)
    tail_travel = travel[-1] - (travel[-q - 1] if n > q else 0.0)
    summary = [
        turns / 10.0,
        travel[-1] * 1e3 / _TRAVEL_MM,
        travel[-1] * 1e3 / turns if turns >= 1.0 else 0.0,
        torque.max(),
        torque[-q:].mean(),
        tail_travel * 1e3 / _TRAVEL_MM,
        1.0 if statuses[-1] == "torque_limit" else 0.0,
        n / 100.0,
        travel.max() * 1e3 / _TRAVEL_MM,
        torque[-q:].mean() / (float(np.median(torque)) + 0.05),
    ]
    out = np.concatenate(
        [
            summary,
            _resample(torque, UNSCREW_TRACE_POINTS),
            _resample(travel * 1e3 / _TRAVEL_MM, UNSCREW_TRACE_POINTS),
        ]
    ).astype(np.float32)
    if not np.isfinite(out).all():
        raise FeatureError("unscrew record: features are not finite")
    return out


def class_target(label: tuple[float, ...], meta: Mapping[str, Any]) -> np.ndarray:
    """Classifier label ``(0.0,)`` / ``(1.0,)`` -> class index (int64 scalar array)."""
    if len(label) != 1 or label[0] not in (0.0, 1.0):
        raise FeatureError(f"classifier label must be (0.0,) or (1.0,), got {label}")
    return np.array(int(label[0]), dtype=np.int64)
