"""The paper's disturbances (§IV-B), parameterised, seeded and scheduled over tasks.

Five kinds, each switched off by zero magnitudes (``DisturbanceConfig()`` is the undisturbed
twin):

- **lighting**: per task, each of the lights ``key_light`` and ``fill_light`` gets a small random
  intensity scale, direction tilt and colour tint about the current lighting *regime*; with
  the switch tasks ``light_switch_tasks`` (or, if none are listed, at tasks drawn with
  probability ``light_switch_prob`` each) the regime switches suddenly (a lamp turned on, off,
  or moved): new intensity scales, directions and tints, and possibly the fill light off. Regime
  0 (before the first switch) is the nominal lighting.
- **camera displacement**: from task ``camera_onset_task`` on, the wrist camera ``wrist_cam`` sits
  ``camera_shift_mm`` off its nominal mounting along ``camera_shift_direction`` (in the mount's
  frame) and is turned by ``camera_rotation_deg`` about ``camera_rotation_axis`` (in the
  camera's frame), and stays so: the paper's layout change. The framework still believes the
  nominal extrinsics.
- **tool wear**: the socket's axis drifts laterally from the nominal TCP, by
  ``min(tool_wear_mm_per_task · task_index, tool_wear_max_mm)`` along ``tool_wear_direction``
  (in the tool frame). The controller keeps the nominal TCP offset, so it does not know.
- **coarse-pose noise**: the pack sits off its drawing by a per-task offset (``coarse_sigma_mm``
  in x and y, ``coarse_sigma_deg`` of yaw about the pack's origin, ``coarse_sigma_z_mm`` in
  height and ``coarse_sigma_tilt_deg`` of tilt about each horizontal axis through the centre of
  the cover's top; normal, clipped at 3σ), and optionally every screw head is re-drawn at a
  uniform random hex angle (a freshly fastened pack). This is done physically, by moving the
  pack's bodies: the task's coarse pose is the layout's nominal pose unchanged
  (``PackLayout.nominal_pose``), and the truth (``PackOracle``) differs from it by what the pack
  really does. Images, contacts and oracles all agree.
- **F/T noise increase**: from task ``ft_noise_onset_task`` on, the wrist F/T sensor's noise
  standard deviations are ``1 + ft_noise_gain`` times their nominal values (a damaged cable, a
  drive's interference) and stay so. The twin applies it to its sensor at ``new_task``
  (``DisturbanceState.ft_noise_scale``); it is not part of the compiled model.

A scenario is a fixed physical event, a seed only noise. What happens to the cell (where the
camera goes and when, how the tool wears, when the lighting switches and to what) is given by
the config alone: the same for every seed. The seed draws only per-task noise: the coarse pose,
the hex angles and the lighting jitter here, sensor and contact noise in the twin.
``DisturbanceSchedule(config, seed).at(i)`` is a pure function of (config, seed, i): every draw
comes from a generator seeded by (seed, kind, i), or, for the lighting regimes and the drawn
switch tasks, by (``light_schedule_seed``, kind, i), so states can be computed in any order.
``apply_disturbance(model, state)`` writes a state into a compiled
model; the first call on a model records its nominal values, and every later call starts from
them, so applying ``DisturbanceState.nominal()`` restores the model exactly. Apply it between
tasks, not during contact: moving the pack or the tool teleports them.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field, fields

import mujoco
import numpy as np

from nesytamp.errors import NesytampError, UnknownNameError

LIGHT_NAMES = ("key_light", "fill_light")
CAMERA_NAME = "wrist_cam"
SOCKET_BODY = "socket"
SPINDLE_JOINT = "spindle"
PACK_BODY = "pack"
COVER_GEOM = "pack_cover"
CLIP_SIGMA = 3.0  # coarse-pose offsets are clipped at this many standard deviations


# Direction fields and their dimension.
_DIRECTIONS = {"camera_shift_direction": 3, "camera_rotation_axis": 3, "tool_wear_direction": 2}


class DisturbanceConfigError(NesytampError, ValueError):
    """A ``DisturbanceConfig`` field is out of range; the message names the field."""


@dataclass(frozen=True)
class DisturbanceConfig:
    """Magnitudes and rates of the disturbances. All zero (the default) = the nominal twin."""

    # --- lighting: per-task jitter about the current regime (relative / degrees) -------------
    light_intensity_jitter: float = 0.0  # scale drawn in [1 - j, 1 + j]; j < 1
    light_direction_jitter_deg: float = 0.0  # each light's direction tilted by up to this
    light_colour_jitter: float = 0.0  # per-channel tint in [1 - c, 1 + c]; c < 1
    # --- lighting: sudden switches to a new regime --------------------------------------------
    # Switch tasks, if any are listed (then ``light_switch_prob`` must be 0); else each task
    # switches with ``light_switch_prob``, drawn from ``light_schedule_seed``, not the run's seed.
    light_switch_tasks: tuple[int, ...] = ()
    light_switch_prob: float = 0.0  # probability per task that the lighting switches
    light_schedule_seed: int = 0  # draws the switch tasks (if not listed) and every regime
    light_switch_intensity: tuple[float, float] = (0.4, 1.6)  # regime scale range (log-uniform)
    light_switch_direction_deg: float = 25.0  # regime tilt of each light, up to this
    light_switch_colour: float = 0.25  # regime tint per channel, up to this
    light_switch_off_prob: float = 0.2  # chance that a regime has the fill light off
    # --- camera displacement (extrinsic offset that appears and persists) --------------------
    camera_shift_mm: float = 0.0
    camera_rotation_deg: float = 0.0
    camera_onset_task: int = 0
    # Direction of the shift in the frame of ``wrist_cam_mount`` (the tool frame: z up the tool
    # axis, x from the tool axis towards the camera), and the rotation's axis in the camera's
    # own frame (normalised on use). The defaults are the directions of the calibrated knock of
    # ``all`` (docs/experiments.md, "Calibration of iteration 0"): a shift mostly sideways and
    # down the tool axis (towards the screw: of five directions tried, the two with a downward
    # part were the ones that disturb the vision classifiers), a turn mostly about the camera's
    # x axis, which moves the image of the head across the frame.
    camera_shift_direction: tuple[float, float, float] = (-0.104, 0.657, -0.746)
    camera_rotation_axis: tuple[float, float, float] = (0.916, -0.229, 0.328)
    # --- tool wear (TCP drift growing with the task index) ------------------------------------
    tool_wear_mm_per_task: float = 0.0
    tool_wear_max_mm: float = 0.0
    tool_wear_direction: tuple[float, float] = (-0.306, -0.952)  # in the tool frame (x, y)
    # --- coarse-pose noise (the pack sits off its drawing, per task) -------------------------
    coarse_sigma_mm: float = 0.0
    coarse_sigma_deg: float = 0.0
    coarse_sigma_z_mm: float = 0.0  # pack height offset, σ
    coarse_sigma_tilt_deg: float = 0.0  # pack tilt about each horizontal axis, σ
    hex_angles_per_task: bool = False
    # --- F/T noise increase (appears and persists) -------------------------------------------
    ft_noise_gain: float = 0.0  # noise standard deviations times (1 + gain)
    ft_noise_onset_task: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "hex_angles_per_task":
                if not isinstance(v, bool):
                    raise DisturbanceConfigError(f"{f.name} must be a bool, got {v!r}")
                continue
            if f.name in ("camera_onset_task", "ft_noise_onset_task", "light_schedule_seed"):
                if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                    raise DisturbanceConfigError(f"{f.name} must be an int >= 0, got {v!r}")
                continue
            if f.name == "light_switch_tasks":
                if not (
                    isinstance(v, tuple)
                    and all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v)
                    and list(v) == sorted(set(v))
                ):
                    raise DisturbanceConfigError(
                        f"{f.name} must be increasing task indices >= 1 (task 0 has the nominal "
                        f"lighting), got {v!r}"
                    )
                continue
            if f.name in _DIRECTIONS:
                n = _DIRECTIONS[f.name]
                if not (
                    isinstance(v, tuple)
                    and len(v) == n
                    and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
                    and all(math.isfinite(x) for x in v)
                    and any(x != 0.0 for x in v)
                ):
                    raise DisturbanceConfigError(
                        f"{f.name} must be {n} finite numbers, not all zero (a direction), "
                        f"got {v!r}"
                    )
                continue
            # Only light_switch_intensity is a pair; a tuple anywhere else is not a number.
            pair = f.name == "light_switch_intensity"
            if pair and not (isinstance(v, tuple) and len(v) == 2):
                raise DisturbanceConfigError(f"{f.name} must be a (lo, hi) pair, got {v!r}")
            values = v if pair else (v,)
            for x in values:
                if isinstance(x, bool) or not isinstance(x, int | float):
                    raise DisturbanceConfigError(f"{f.name} must be a number, got {v!r}")
                if not math.isfinite(x):
                    raise DisturbanceConfigError(f"{f.name} must be finite, got {v!r}")
                if x < 0.0:
                    raise DisturbanceConfigError(f"{f.name} must be >= 0, got {v!r}")
        for name in ("light_switch_prob", "light_switch_off_prob"):
            if getattr(self, name) > 1.0:
                raise DisturbanceConfigError(f"{name} is a probability in [0, 1]")
        if self.light_switch_tasks and self.light_switch_prob > 0.0:
            raise DisturbanceConfigError(
                "light_switch_tasks and light_switch_prob both set: list the switch tasks or "
                "give their probability, not both"
            )
        for name in ("light_intensity_jitter", "light_colour_jitter", "light_switch_colour"):
            if getattr(self, name) >= 1.0:
                raise DisturbanceConfigError(f"{name} must be < 1 (a light cannot go negative)")
        lo, hi = self.light_switch_intensity
        if not (0.0 < lo <= hi):
            raise DisturbanceConfigError(
                f"light_switch_intensity must be (lo, hi) with 0 < lo <= hi, got {(lo, hi)}"
            )
        for name in ("light_direction_jitter_deg", "light_switch_direction_deg"):
            if getattr(self, name) > 90.0:
                raise DisturbanceConfigError(f"{name} above 90° would point a light upwards")
        if self.camera_rotation_deg > 30.0 or self.camera_shift_mm > 100.0:
            raise DisturbanceConfigError(
                "camera displacement beyond 100 mm / 30° is no small offset"
            )
        if (self.tool_wear_mm_per_task > 0.0) != (self.tool_wear_max_mm > 0.0):
            raise DisturbanceConfigError(
                "tool_wear_mm_per_task and tool_wear_max_mm must both be zero or both positive"
            )
        if self.tool_wear_max_mm > 20.0 or self.coarse_sigma_mm > 20.0:
            raise DisturbanceConfigError("tool wear / coarse noise beyond 20 mm misses the pack")
        if self.coarse_sigma_deg > 10.0:
            raise DisturbanceConfigError("coarse_sigma_deg beyond 10° is not a coarse-pose error")
        if self.coarse_sigma_z_mm > 5.0 or self.coarse_sigma_tilt_deg > 2.0:
            raise DisturbanceConfigError(
                "coarse_sigma_z_mm beyond 5 mm / coarse_sigma_tilt_deg beyond 2° (clipped at 3σ: "
                "6° of tilt) is not a pack seated on its fixture"
            )
        if self.ft_noise_gain > 10.0:
            raise DisturbanceConfigError(
                "ft_noise_gain beyond 10 (11x the nominal noise) hides the 4 N touch threshold"
            )


PRESETS: dict[str, DisturbanceConfig] = {}
# Coarse-pose noise is the condition the framework exists for (the paper's coarse pose comes
# from an imprecise global view), so every preset but "nominal" has it; "coarse" has only it.
# A global RGB-D camera ~1 m above the cell registers the pack's CAD model to its point cloud:
# laterally it is limited by its pixel footprint (~1-2 mm at 1 m) and the registration of a
# nearly symmetric box, so 3 mm σ in x, y and 1° of yaw; in height by its depth noise, which
# the fit averages over the cover (~1 mm at 1 m for structured light) while the pack's seat on
# its fixture adds the rest, so 1 mm σ in z; and the cover's plane, fitted over its 0.18 m by
# 0.34 m, gives its tilt within a few tenths of a degree, to which a pallet's warp adds, so
# 0.5° σ about each horizontal axis (at 3σ, 1.5°, an outer head 0.12 m from the centre sits
# 3 mm higher or lower than the centre's).
_COARSE = dict(
    coarse_sigma_mm=3.0,
    coarse_sigma_deg=1.0,
    coarse_sigma_z_mm=1.0,
    coarse_sigma_tilt_deg=0.5,
    hex_angles_per_task=True,
)
_LIGHTING = dict(
    light_intensity_jitter=0.15,
    light_direction_jitter_deg=10.0,
    light_colour_jitter=0.08,
    light_switch_prob=0.05,
)
_CAMERA = dict(camera_shift_mm=3.0, camera_rotation_deg=2.0, camera_onset_task=60)
# 0.01 mm per task reaches 2.5 mm after 250 tasks, past the socket's 1 mm capture tolerance
# early on (task 100), so uncorrected vision poses start to fail.
_TOOL_WEAR = dict(tool_wear_mm_per_task=0.01, tool_wear_max_mm=2.5)
PRESETS["nominal"] = DisturbanceConfig()
PRESETS["coarse"] = DisturbanceConfig(**_COARSE)
PRESETS["lighting"] = DisturbanceConfig(**_COARSE, **_LIGHTING)
PRESETS["camera"] = DisturbanceConfig(**_COARSE, **_CAMERA)
PRESETS["tool_wear"] = DisturbanceConfig(**_COARSE, **_TOOL_WEAR)
# The default scenario of `nesytamp experiment`, calibrated over the development seeds 0-9
# (docs/experiments.md, "Calibration of iteration 0") so that iteration 0 on the shipped models
# lands near the paper's: every disturbance at once, each stationary once it has set in, so
# that what changes across iterations is the models, not the conditions. The camera is knocked
# 0.75 mm / 0.375° at task 50. Frozen, the share of tasks after a knock in this direction that
# succeed falls from 99 % unknocked to 98 % at 0.2 mm, ~80 % at 0.25 mm and ~63 % at 0.35 mm,
# then flattens (~60 % at 0.5 mm, ~49 % at 1.25 mm): the vision classifiers, pretrained on
# mountings up to 3 mm / 1.5°, are mounting-invariant on average but not at target_aim's 1 mm
# boundary, so a fixed knock of a few tenths of a millimetre already biases their judgement of
# a force-aligned socket, the same way for every task. That edge is a cliff (0.8 and 1.2 times
# 0.25 mm give 98 % and ~74 %); on the plateau scaling moves little, and 0.75 mm keeps both
# scales on it. The onset sets the level of iteration 0's 100 calibration tasks, since tasks
# before the knock succeed ~99 % of the time and those after it ~55 %: with the knock at task 40
# the mean over seeds 0-9 was 72.9 % (×1.2: 63.5 %), below the band's 75 % (65 %); at task 50,
# half the tasks precede it. Lighting jitters per task without
# regime switches (switches made each iteration face lighting its predecessor never saw); the
# tool wear grows to 0.5 mm by task 50 and stays there (a drift without bound outran the
# paper's learner, which needs 75 samples per update and gets none from failed tasks).
_ALL = dict(
    _LIGHTING,
    light_switch_prob=0.0,
    camera_shift_mm=0.75,
    camera_rotation_deg=0.375,
    camera_onset_task=50,
    tool_wear_mm_per_task=0.01,
    tool_wear_max_mm=0.5,
)
PRESETS["all"] = DisturbanceConfig(**_COARSE, **_ALL)
# Both modalities disturbed at once (issue 7): vision by lighting and the camera displacement,
# force by 3x the nominal F/T noise (0.6 N per axis: a touch then stops a little early or late,
# and now and then on noise alone), switched on with the camera displacement.
_FT_NOISE = dict(ft_noise_gain=2.0, ft_noise_onset_task=_CAMERA["camera_onset_task"])
PRESETS["both"] = DisturbanceConfig(**_COARSE, **_LIGHTING, **_CAMERA, **_FT_NOISE)


def preset(name: str) -> DisturbanceConfig:
    """A named disturbance scenario; raises KeyError listing the names."""
    try:
        return PRESETS[name]
    except KeyError:
        raise UnknownNameError("disturbance preset", name, sorted(PRESETS)) from None


@dataclass(frozen=True)
class LightState:
    """One light relative to its nominal settings: diffuse and specular are scaled by
    ``intensity`` and the diffuse tinted per channel by ``tint``; ``active`` = switched on.

    ``tilt`` (rad) turns the light's direction away from its nominal one: a vector in the plane
    perpendicular to the nominal direction, in the basis (u, d × u) where u is the horizontal
    unit vector d × z (d the nominal direction); its norm is the angle between the nominal and
    the disturbed direction."""

    name: str
    intensity: float = 1.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    tilt: tuple[float, float] = (0.0, 0.0)
    active: bool = True


@dataclass(frozen=True)
class DisturbanceState:
    """What the disturbances do at one task. Offsets are relative to the model's nominal values.

    camera_shift: translation (m) of ``wrist_cam`` in its parent body's frame; camera_rotation:
    rotation vector (rad) applied in the camera's own frame. tool_offset: translation (m) of the
    spindle/socket in its parent's (tool housing) frame. pack_offset: (dx, dy, dyaw) of the pack
    body (m, m, rad; yaw about the pack origin); pack_lift: its height offset (m); pack_tilt:
    a rotation vector (rad, about world x and y) turning the pack about the centre of its
    cover's top, after the yaw. hex_angles: per screw body (in the model's order
    of ``screw_*`` bodies under ``pack``) the hex angle to set, or None to keep the built ones.
    ft_noise_scale: factor on the F/T sensor's nominal noise standard deviations (not part of
    the model: the twin applies it to its sensor, see ``Twin.new_task``).
    """

    task_index: int
    lights: tuple[LightState, ...] = field(default_factory=tuple)
    lighting_regime: int = 0
    camera_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tool_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pack_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pack_lift: float = 0.0
    pack_tilt: tuple[float, float] = (0.0, 0.0)
    hex_angles: tuple[float, ...] | None = None
    ft_noise_scale: float = 1.0

    @classmethod
    def nominal(cls, task_index: int = 0) -> DisturbanceState:
        """No disturbance: applying it restores the model's nominal values."""
        return cls(task_index=task_index, lights=tuple(LightState(n) for n in LIGHT_NAMES))

    @property
    def tool_wear_m(self) -> float:
        """Lateral TCP drift (m)."""
        return math.hypot(self.tool_offset[0], self.tool_offset[1])


# Stream ids keep the kinds' random draws independent of each other (3 and 4 drew the camera
# and wear directions per seed, which are now the scenario's).
_LIGHT_JITTER, _LIGHT_SWITCH, _LIGHT_REGIME = 0, 1, 2
_COARSE_S, _HEX_S, _COARSE_Z_S = 5, 6, 7


def _rng(seed: int, stream: int, index: int | None = None) -> np.random.Generator:
    key = [seed, 0xD157, stream] if index is None else [seed, 0xD157, stream, index]
    return np.random.default_rng(np.random.SeedSequence(key))


def random_unit(rng: np.random.Generator, dim: int) -> np.ndarray:
    """A direction uniform on the unit sphere in ``dim`` dimensions (one normal draw per axis)."""
    v = rng.normal(size=dim)
    return v / np.linalg.norm(v)


def _unit(v: tuple[float, ...]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


def _tilt(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A tilt vector (see ``LightState.tilt``) of random direction and norm up to max_deg."""
    if max_deg <= 0.0:
        return np.zeros(2)
    angle = math.radians(max_deg) * rng.uniform()
    return random_unit(rng, 2) * angle


def _tint(rng: np.random.Generator, c: float) -> np.ndarray:
    return 1.0 + c * rng.uniform(-1.0, 1.0, size=3) if c > 0.0 else np.ones(3)


class DisturbanceSchedule:
    """The disturbance state of every task of one run, from ``config`` and ``seed``."""

    def __init__(self, config: DisturbanceConfig, seed: int) -> None:
        if not isinstance(config, DisturbanceConfig):
            raise TypeError(f"config must be a DisturbanceConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        self.config = config
        self.seed = int(seed)
        c = config
        # The scenario's events: the config's alone, the same for every seed.
        shift_dir = _unit(c.camera_shift_direction)
        rot_axis = _unit(c.camera_rotation_axis)
        self._camera_shift = tuple(float(v) for v in shift_dir * c.camera_shift_mm * 1e-3)
        self._camera_rot = tuple(float(v) for v in rot_axis * math.radians(c.camera_rotation_deg))
        wear_dir = _unit(c.tool_wear_direction)
        self._wear_dir = (float(wear_dir[0]), float(wear_dir[1]))

    def _regime_start(self, index: int) -> int:
        """The task index at which the regime in force at ``index`` began (0 = nominal)."""
        c = self.config
        if c.light_switch_tasks:
            return max((t for t in c.light_switch_tasks if t <= index), default=0)
        if c.light_switch_prob <= 0.0:
            return 0
        for j in range(index, 0, -1):
            if _rng(c.light_schedule_seed, _LIGHT_SWITCH, j).uniform() < c.light_switch_prob:
                return j
        return 0

    def switch_tasks(self, until: int) -> list[int]:
        """The tasks before ``until`` at which the lighting regime switches."""
        return sorted({self._regime_start(i) for i in range(until)} - {0})

    def _lights(self, index: int) -> tuple[tuple[LightState, ...], int]:
        c = self.config
        start = self._regime_start(index)
        base = {n: (1.0, np.ones(3), np.zeros(2), True) for n in LIGHT_NAMES}
        if start > 0:
            rng = _rng(c.light_schedule_seed, _LIGHT_REGIME, start)
            lo, hi = c.light_switch_intensity
            fill_off = rng.uniform() < c.light_switch_off_prob
            for n in LIGHT_NAMES:
                scale = math.exp(rng.uniform(math.log(lo), math.log(hi)))
                tint = _tint(rng, c.light_switch_colour)
                tilt = _tilt(rng, c.light_switch_direction_deg)
                base[n] = (scale, tint, tilt, not (fill_off and n == "fill_light"))
        rng = _rng(self.seed, _LIGHT_JITTER, index)
        out = []
        for n in LIGHT_NAMES:
            scale, tint, tilt, active = base[n]
            j = c.light_intensity_jitter
            scale *= 1.0 + j * rng.uniform(-1.0, 1.0) if j > 0.0 else 1.0
            tint = tint * _tint(rng, c.light_colour_jitter)
            # The jitter adds to the regime's tilt (small angles compose as vectors).
            tilt = tilt + _tilt(rng, c.light_direction_jitter_deg)
            out.append(
                LightState(
                    name=n,
                    intensity=float(scale),
                    tint=tuple(float(v) for v in tint),
                    tilt=(float(tilt[0]), float(tilt[1])),
                    active=bool(active),
                )
            )
        return tuple(out), start

    def at(self, task_index: int) -> DisturbanceState:
        """The disturbances in force during task ``task_index`` (0-based)."""
        if isinstance(task_index, bool) or not isinstance(task_index, int | np.integer):
            raise TypeError(f"task_index must be an int, got {task_index!r}")
        i = int(task_index)
        if i < 0:
            raise ValueError(f"task_index must be >= 0, got {i}")
        c = self.config
        lights, regime = self._lights(i)
        on = i >= c.camera_onset_task
        cam_shift = self._camera_shift if on else (0.0, 0.0, 0.0)
        cam_rot = self._camera_rot if on else (0.0, 0.0, 0.0)
        wear = min(c.tool_wear_mm_per_task * i, c.tool_wear_max_mm) * 1e-3
        tool = (wear * self._wear_dir[0], wear * self._wear_dir[1], 0.0)
        rng = _rng(self.seed, _COARSE_S, i)
        dxy = np.clip(rng.normal(size=2), -CLIP_SIGMA, CLIP_SIGMA) * c.coarse_sigma_mm * 1e-3
        dyaw = float(np.clip(rng.normal(), -CLIP_SIGMA, CLIP_SIGMA)) * math.radians(
            c.coarse_sigma_deg
        )
        # Height and tilt from a stream of their own, so that x, y and yaw stay what they were.
        zrng = _rng(self.seed, _COARSE_Z_S, i)
        dz = float(np.clip(zrng.normal(), -CLIP_SIGMA, CLIP_SIGMA)) * c.coarse_sigma_z_mm * 1e-3
        tilt = np.clip(zrng.normal(size=2), -CLIP_SIGMA, CLIP_SIGMA) * math.radians(
            c.coarse_sigma_tilt_deg
        )
        hex_angles = None
        if c.hex_angles_per_task:
            hrng = _rng(self.seed, _HEX_S, i)
            hex_angles = tuple(float(a) for a in hrng.uniform(-math.pi / 6, math.pi / 6, 64))
        return DisturbanceState(
            task_index=i,
            lights=lights,
            lighting_regime=regime,
            camera_shift=cam_shift,
            camera_rotation=cam_rot,
            tool_offset=tool,
            pack_offset=(float(dxy[0]), float(dxy[1]), dyaw),
            pack_lift=dz,
            pack_tilt=(float(tilt[0]), float(tilt[1])),
            hex_angles=hex_angles,
            ft_noise_scale=1.0 + c.ft_noise_gain if i >= c.ft_noise_onset_task else 1.0,
        )


def _quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    angle = float(np.linalg.norm(v))
    if angle == 0.0:
        q[0] = 1.0
        return q
    mujoco.mju_axisAngle2Quat(q, v / angle, angle)
    return q


def _tilted(direction: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """``direction`` turned by the tilt vector (see ``LightState.tilt``)."""
    angle = float(np.linalg.norm(tilt))
    d = direction / np.linalg.norm(direction)
    if angle == 0.0:
        return direction.copy()
    u = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(u) < 1e-9:  # a light pointing straight down or up
        u = np.array([1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    towards = (tilt[0] * u + tilt[1] * w) / angle
    return math.cos(angle) * d + math.sin(angle) * towards


def _yaw_quat(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0)])


@dataclass
class _Nominal:
    lights: dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray, int]]
    camera: tuple[int, np.ndarray, np.ndarray]
    tool: tuple[int, np.ndarray]
    pack: tuple[int, np.ndarray, np.ndarray]
    cover_top: float  # height of the cover's top in the pack frame (m): the tilt's pivot
    screws: list[tuple[int, np.ndarray]]


_NOMINAL: weakref.WeakKeyDictionary[mujoco.MjModel, _Nominal] = weakref.WeakKeyDictionary()


def _tool_body(model: mujoco.MjModel) -> int:
    """The body a tool-wear offset moves: the one carrying the spindle hinge if the socket hangs
    from it (so the drift is fixed in the tool frame and does not spin with the socket), else
    the socket body itself."""
    sock = model.body(SOCKET_BODY).id
    try:
        spindle_body = int(model.jnt_bodyid[model.joint(SPINDLE_JOINT).id])
    except KeyError:
        return sock
    b = sock
    while b > 0:
        if b == spindle_body:
            return b
        b = int(model.body_parentid[b])
    return sock


def _capture(model: mujoco.MjModel) -> _Nominal:
    try:
        lights = {}
        for n in LIGHT_NAMES:
            lid = model.light(n).id
            lights[n] = (
                lid,
                model.light_diffuse[lid].copy(),
                model.light_specular[lid].copy(),
                model.light_dir[lid].copy(),
                int(model.light_active[lid]),
            )
        cam = model.camera(CAMERA_NAME).id
        tool = _tool_body(model)
        pack = model.body(PACK_BODY).id
        cover = model.geom(COVER_GEOM).id
    except KeyError as err:
        raise KeyError(
            f"apply_disturbance needs lights {LIGHT_NAMES}, camera {CAMERA_NAME!r}, bodies "
            f"{SOCKET_BODY!r} and {PACK_BODY!r}, geom {COVER_GEOM!r}: {err}"
        ) from None
    screws = [
        (b, model.body_quat[b].copy())
        for b in range(model.nbody)
        if model.body_parentid[b] == pack and model.body(b).name.startswith("screw_")
    ]
    return _Nominal(
        lights=lights,
        camera=(cam, model.cam_pos[cam].copy(), model.cam_quat[cam].copy()),
        tool=(tool, model.body_pos[tool].copy()),
        pack=(pack, model.body_pos[pack].copy(), model.body_quat[pack].copy()),
        cover_top=float(model.geom_pos[cover][2] + model.geom_size[cover][2]),
        screws=screws,
    )


def nominal_values(model: mujoco.MjModel) -> _Nominal:
    """The model's nominal values as recorded by the first ``apply_disturbance`` (recording
    them now if none was applied yet)."""
    nom = _NOMINAL.get(model)
    if nom is None:
        nom = _capture(model)
        _NOMINAL[model] = nom
    return nom


def apply_disturbance(model: mujoco.MjModel, state: DisturbanceState) -> None:
    """Write ``state`` into the compiled ``model`` (in place), relative to its nominal values.

    The first call on a model records the nominal values, so call it first on an undisturbed
    model. Call ``mj_forward`` afterwards for positions to follow. Pack mechanics and oracles
    are unaffected: they read the live state.
    """
    nom = nominal_values(model)
    by_name = {ls.name: ls for ls in state.lights}
    for n, (lid, diffuse, specular, direction, active) in nom.lights.items():
        ls = by_name.get(n, LightState(n))
        model.light_diffuse[lid] = diffuse * ls.intensity * np.asarray(ls.tint)
        model.light_specular[lid] = specular * ls.intensity
        model.light_dir[lid] = _tilted(direction, np.asarray(ls.tilt, dtype=float))
        model.light_active[lid] = active if ls.active else 0
    cam, cam_pos, cam_quat = nom.camera
    model.cam_pos[cam] = cam_pos + np.asarray(state.camera_shift)
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, cam_quat, _quat_from_rotvec(np.asarray(state.camera_rotation)))
    model.cam_quat[cam] = q
    tool, tool_pos = nom.tool
    model.body_pos[tool] = tool_pos + np.asarray(state.tool_offset)
    pack, pack_pos, pack_quat = nom.pack
    dx, dy, dyaw = state.pack_offset
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, _yaw_quat(dyaw), pack_quat)
    # The tilt turns the pack about the centre of its cover's top (pivot), after the yaw.
    tilt = _quat_from_rotvec(np.array([state.pack_tilt[0], state.pack_tilt[1], 0.0]))
    pivot = np.zeros(3)
    mujoco.mju_rotVecQuat(pivot, np.array([0.0, 0.0, nom.cover_top]), q)
    turned = np.zeros(3)
    mujoco.mju_rotVecQuat(turned, -pivot, tilt)
    qt = np.zeros(4)
    mujoco.mju_mulQuat(qt, tilt, q)
    model.body_pos[pack] = pack_pos + np.array([dx, dy, state.pack_lift]) + pivot + turned
    model.body_quat[pack] = qt
    if state.hex_angles is not None and len(state.hex_angles) < len(nom.screws):
        raise ValueError(
            f"state has {len(state.hex_angles)} hex angles for {len(nom.screws)} screws"
        )
    # The screws stay upright: each is turned back by the tilt, so its axis stays vertical while
    # its position follows the tilted cover. Why: the twin's screw rides a slide joint along its
    # axis even once it is out of its thread, and a tool lifting straight up jams a freed screw
    # on a rail tilted by as little as 0.25° (a real freed screw rides in the socket). What the
    # tilt does to a task, each head at its own height, is kept.
    untilt = np.zeros(4)
    if any(state.pack_tilt):
        upright, inverse = np.zeros(4), np.zeros(4)
        mujoco.mju_negQuat(inverse, qt)
        mujoco.mju_mulQuat(upright, inverse, q)  # (tilt · q)⁻¹ · q: pack frame -> upright frame
        untilt = upright
    for k, (b, quat) in enumerate(nom.screws):
        local = quat if state.hex_angles is None else _yaw_quat(state.hex_angles[k])
        if any(state.pack_tilt):
            turned_back = np.zeros(4)
            mujoco.mju_mulQuat(turned_back, untilt, local)
            local = turned_back
        model.body_quat[b] = local
