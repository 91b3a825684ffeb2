"""Label precision of the correction rules, graded after the fact against recorded truth.

The backward flow labels from what the robot sensed; whether those labels were right can only
be told by the twin's oracles. The EXPERIMENT harness records that truth separately, at capture
time, in a ``TruthLog`` keyed by the stored input's ref: the true value of each neural predicate
a classifier was asked about, and the true screw pose when a pose estimator ran. Nothing in the
task loop, the backward flow or the updater reads a ``TruthLog``: the oracles grade, they never
label.

Correctness criteria:

- a predicate label (0/1) is correct iff it equals the predicate's true value on that input;
- a pose label [x, y, z, θ] (world frame) is correct iff its position lies within
  ``pose_tol_m`` (default 1 mm, Euclidean in x, y, z) of the true screw pose at capture time,
  and, when ``theta_tol_rad`` is given, its hex angle lies within that of the true one modulo
  60° (a hex head looks the same every 60°). θ is not graded by default: Insert turns the
  socket while lowering, so only the position decides whether an aligned tool engages.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from nesytamp.atomic import write_text_atomic
from nesytamp.errors import NesytampError
from nesytamp.learning.buffer import StoredSample
from nesytamp.learning.samples import POSE_MODELS, Sample

HEX_PERIOD_RAD = math.pi / 3.0


class MissingTruthError(NesytampError, KeyError):
    """A sample's input has no recorded truth for what the sample labels."""

    def __str__(self) -> str:
        return str(self.args[0])


class Precision(NamedTuple):
    """``correct`` of ``total`` labels were right."""

    correct: int
    total: int

    @property
    def value(self) -> float:
        """correct / total (NaN when nothing was graded)."""
        return self.correct / self.total if self.total else math.nan


@dataclass
class TruthLog:
    """Oracle truth per stored input, written by the experiment harness at capture time.

    ``predicates[(input_ref, name)]`` is the true value of predicate ``name`` when ``input_ref``
    was captured; ``poses[input_ref]`` the true screw pose [x, y, z, θ] (world frame) then.
    """

    predicates: dict[tuple[str, str], bool] = field(default_factory=dict)
    poses: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)

    def record_predicate(self, input_ref: str, name: str, value: bool) -> None:
        self.predicates[(input_ref, name)] = bool(value)

    def record_pose(self, input_ref: str, pose: Iterable[float]) -> None:
        p = tuple(float(v) for v in pose)
        if len(p) != 4 or not all(math.isfinite(v) for v in p):
            raise ValueError(f"true pose of {input_ref!r} must be 4 finite numbers, got {p}")
        self.poses[input_ref] = p  # type: ignore[assignment]

    def save(self, path: str | Path) -> None:
        """Write as JSON, atomically (temp file + rename)."""
        path = Path(path)
        doc = {
            "predicates": [[ref, name, v] for (ref, name), v in sorted(self.predicates.items())],
            "poses": {ref: list(p) for ref, p in sorted(self.poses.items())},
        }
        write_text_atomic(path, json.dumps(doc, allow_nan=False))

    @classmethod
    def load(cls, path: str | Path) -> TruthLog:
        doc = json.loads(Path(path).read_text())
        log = cls()
        for ref, name, v in doc["predicates"]:
            log.record_predicate(ref, name, v)
        for ref, p in doc["poses"].items():
            log.record_pose(ref, p)
        return log


def hex_angle_error(a: float, b: float) -> float:
    """|a - b| folded into [0, 30°]: the angular distance between two hex orientations (rad)."""
    d = math.fmod(abs(a - b), HEX_PERIOD_RAD)
    return min(d, HEX_PERIOD_RAD - d)


def is_correct(
    sample: Sample, truth: TruthLog, pose_tol_m: float = 1e-3, theta_tol_rad: float | None = None
) -> bool:
    """Whether ``sample``'s label agrees with the recorded truth (criteria: module docstring).
    ``MissingTruthError`` when the truth of what it labels was not recorded."""
    if sample.model in POSE_MODELS.values():
        true_pose = truth.poses.get(sample.input_ref)
        if true_pose is None:
            raise MissingTruthError(f"no true pose recorded for input {sample.input_ref!r}")
        dist = math.dist(sample.label[:3], true_pose[:3])
        ok = dist <= pose_tol_m
        if theta_tol_rad is not None:
            ok = ok and hex_angle_error(sample.label[3], true_pose[3]) <= theta_tol_rad
        return ok
    key = (sample.input_ref, sample.model)
    if key not in truth.predicates:
        raise MissingTruthError(
            f"no true value of {sample.model!r} recorded for input {sample.input_ref!r}"
        )
    return (sample.label[0] >= 0.5) == truth.predicates[key]


def precision(
    samples: Iterable[Sample | StoredSample],
    truth: TruthLog,
    pose_tol_m: float = 1e-3,
    theta_tol_rad: float | None = None,
    skip_missing: bool = False,
) -> dict[str, Precision]:
    """Label precision per ``source_rule``: rule → (correct, total).

    A sample whose truth was not recorded is a ``MissingTruthError`` unless ``skip_missing``,
    in which case it is left out of ``total`` (an experiment should record truth for every
    capture, so skipping hides a harness gap: it is off by default).
    """
    counts: dict[str, list[int]] = {}
    for item in samples:
        s = item.sample if isinstance(item, StoredSample) else item
        try:
            ok = is_correct(s, truth, pose_tol_m, theta_tol_rad)
        except MissingTruthError:
            if skip_missing:
                continue
            raise
        c = counts.setdefault(s.source_rule, [0, 0])
        c[0] += int(ok)
        c[1] += 1
    return {rule: Precision(c, t) for rule, (c, t) in sorted(counts.items())}
