"""``nesytamp eval-perception``: accuracy of the served models on fresh oracle-labelled data,
under nominal sensing and under each disturbance of the twin.

Each scenario generates its own data with ``pretraining.datagen`` (a separate seed stream from
pretraining, so nothing here was trained on) under a twin disturbance preset, from task indices
at which the disturbance is in force:

- ``nominal``   preset ``coarse`` (the pretraining condition), tasks 0..;
- ``lighting``  preset ``lighting`` (intensity/direction/colour jitter and sudden regime
  switches), tasks 200.. (regimes have switched several times by then);
- ``camera``    preset ``camera`` (3 mm / 2° extrinsic displacement from task 60), tasks 100..;
- ``tool_wear`` preset ``tool_wear`` (TCP drift 0.01 mm per task, up to 2.5 mm), tasks 150..
  (1.5-2.5 mm of drift).

Figures: pose models — lateral error of the estimate (median, p95, mm; vision on approach-height
frames) and the *aim error*: how far the true socket would land from the screw axis if Insert
were run at the estimate (at yaw θ minus Insert's lead: the tool wear, an offset of the real
socket from the nominal TCP, turns with the tool; force touches with the real socket and so
compensates it, vision sees the head from the housing and does not);
classifiers — accuracy and expected calibration error (10 bins of confidence max(p0, p1)).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from nesytamp.domain.predicates import neural_predicates
from nesytamp.execution.probes import InsertConfig
from nesytamp.perception.registry import LoadedModel, ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS, TaskType
from nesytamp.perception.store import SensorStore
from nesytamp.pretraining.config import PretrainConfig
from nesytamp.pretraining.jobs import model_rows
from nesytamp.pretraining.pretrain import generate_data

INSERT_LEAD_RAD = InsertConfig().lead_rad


@dataclass(frozen=True)
class Scenario:
    name: str
    preset: str
    task_offset: int
    doc: str


SCENARIOS: tuple[Scenario, ...] = (
    Scenario("nominal", "coarse", 0, "nominal sensing (pretraining condition)"),
    Scenario("lighting", "lighting", 200, "lighting jitter and regime switches"),
    Scenario("camera", "camera", 100, "camera displaced 3 mm / 2°"),
    Scenario("tool_wear", "tool_wear", 150, "TCP drift 1.5-2.5 mm"),
)


@dataclass(frozen=True)
class EvalConfig:
    """Samples per scenario (vision frames, force probes, Inserts, unscrew tasks) and workers.
    Unscrew records are sensed identically under every disturbance here (no lighting or camera
    enters them), so they are generated for the nominal scenario only."""

    # Sizes set by the binomial error of the accuracy they measure: at 98 %, 600 frames give a
    # standard error of 0.57 points (97.8 % and 98.5 % are then the same result), 1,800 give
    # 0.33; 300 Inserts (~315 socketed records) 0.8 points, where 30 moved it by 3 per error.
    n_vision: int = 1800
    n_probe: int = 60
    n_insert: int = 300
    n_unscrew: int = 15
    workers: int = 2


def _ece(p1: np.ndarray, y: np.ndarray, bins: int = 10) -> float:
    conf = np.maximum(p1, 1 - p1)
    correct = (p1 >= 0.5) == (y >= 0.5)
    idx = np.minimum(((conf - 0.5) / (0.5 / bins)).astype(int), bins - 1)
    return float(
        sum(
            abs(correct[idx == b].mean() - conf[idx == b].mean()) * (idx == b).mean()
            for b in range(bins)
            if (idx == b).any()
        )
    )


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def score_model(
    model: LoadedModel, rows: Sequence[Mapping[str, Any]], store: SensorStore
) -> dict[str, float]:
    """The scenario figures of one model on its labelled rows (see the module docstring)."""
    spec = model.spec
    if not rows:
        return {"n": 0.0}
    out: dict[str, float] = {"n": float(len(rows))}
    if spec.task is TaskType.CLASSIFIER:
        p1, y = [], []
        for r in rows:
            st = store.get(r["ref"])
            p1.append(float(model.proba(spec.featurise(st.arrays, st.meta))[1]))
            y.append(r["labels"][spec.name][0])
        p, t = np.array(p1), np.array(y)
        out |= {
            "accuracy": float(((p >= 0.5) == (t >= 0.5)).mean()),
            "ece": _ece(p, t),
            "positive_rate": float(t.mean()),
        }
        return out
    err, aim, errz = [], [], []
    for r in rows:
        st = store.get(r["ref"])
        est = np.array(spec.decode(model.forward(spec.featurise(st.arrays, st.meta)), st.meta))
        true = np.array(r["labels"][spec.name])
        err.append(float(np.hypot(*(est[:2] - true[:2]))))
        errz.append(abs(est[2] - true[2]))
        wear = np.array(
            [r["truth"].get("wear_tool_x_m", 0.0), r["truth"].get("wear_tool_y_m", 0.0)]
        )
        # Insert turns the tool to θ minus its lead before lowering: the wear turns with it.
        tip = est[:2] + _rot(est[3] - INSERT_LEAD_RAD) @ wear
        aim.append(float(np.hypot(*(tip - true[:2]))))
    e, a = np.array(err) * 1e3, np.array(aim) * 1e3
    out |= {
        "err_xy_mm_median": float(np.median(e)),
        "err_xy_mm_p95": float(np.percentile(e, 95)),
        "err_z_mm_median": float(np.median(errz) * 1e3),
        "aim_err_mm_median": float(np.median(a)),
        "aim_err_mm_p95": float(np.percentile(a, 95)),
    }
    return out


def evaluate_perception(
    registry: ModelRegistry,
    work: Path,
    cfg: EvalConfig,
    seed: int,
    scenarios: Sequence[Scenario] = SCENARIOS,
    progress: Callable[[str, int], None] | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """scenario -> model -> figures, for the models ``registry`` serves."""
    models = {n: registry.current(n) for n in sorted(MODEL_SPECS)}
    results: dict[str, dict[str, dict[str, float]]] = {}
    for k, sc in enumerate(scenarios):
        pcfg = replace(
            PretrainConfig(),
            n_vision=cfg.n_vision,
            n_probe=cfg.n_probe,
            n_insert=cfg.n_insert,
            n_unscrew=cfg.n_unscrew if sc.name == "nominal" else 0,
            n_vision_mount=0,  # evaluation frames are taken at the scenario's own mounting
            disturbance=sc.preset,
            workers=cfg.workers,
            test_every=2,
        )
        data_dir = work / sc.name
        if data_dir.exists():
            for p in sorted(data_dir.iterdir()):
                p.unlink()
        t0 = time.perf_counter()
        rows, _ = generate_data(data_dir, pcfg, seed, 100 + k, progress, sc.task_offset)
        # Evaluation data: every row counts (the generator's split is meaningless here).
        rows = [{**r, "split": "test"} for r in rows]
        with SensorStore(data_dir / "sensors.sqlite") as store:
            results[sc.name] = {
                name: score_model(m, model_rows(name, rows, "test"), store)
                for name, m in models.items()
            }
        results[sc.name]["_meta"] = {"seconds": time.perf_counter() - t0}
    results["_versions"] = {n: {"version": m.version} for n, m in models.items()}  # type: ignore[dict-item]
    return results


OVERVIEW = """\
Six models, one per neural predicate or pose estimator (`nesytamp.perception.specs`), each also
the name of its continual-learning buffer. Which predicates are neural, their modality and
meaning come from their definitions (`nesytamp.domain.predicates`), checked at start-up.

| model | modality | input record (store kind) | features | network | output |
|---|---|---|---|---|---|
| vision_pose | vision | wrist RGB-D frame + TCP pose (`rgbd`) | 5×64×64 crop: RGB/255, depth \
relief (m − median)/1 cm, median depth/10 cm | 4-stage strided CNN | screw relative to the TCP: \
dx, dy, dz mm (tool frame), cos 6Δθ, sin 6Δθ |
| above_screw | vision | `rgbd` | same crop | the same CNN over the crop + 2 coordinate \
channels, regressing the socket tip's offset from the screw axis (u, v mm, tool frame) and \
height above the head (h mm); class = soft min of k(5 − r), k(h − 8), k(60 − h) (learnt k, \
thresholds) | [p0, p1] |
| target_aim | vision | `rgbd` | same crop | as above_screw; class = k(τ − r), τ from the 1 mm \
capture tolerance | [p0, p1] |
| force_pose | force | `ForceProbe`: top touch + 3 pairs of side touches (`force_probe`) | \
8×18 touch table (start, direction, stop relative to the probe reference: centre x, y, top \
touch's stop height) | MLP | head top minus the reference, mm (θ kept from the centre) |
| socketed | force | `InsertRecord`: touch, find-angle turn, seat, lateral push test \
(`insert`) | 76 (push reactions, depths, turn stall, resampled F/T trace) | MLP | [p0, p1] |
| disassembled | force | `UnscrewRecord`: per-step angle, torque, axial travel (`unscrew`) | \
40 (totals, tail torque/travel, resampled traces) | MLP | [p0, p1] |

The two vision classifiers are pretrained on the oracle geometry of each frame as well as its
class (`perception.training`): cross-entropy alone on 2,400 frames learnt target_aim to 89-92 %
held out; regressing the 1-mm boundary's geometry first reaches ~98-99 %. Fine-tuning on
relabelled predicates has no geometry and trains the same network by cross-entropy.

The classifiers also train on 1,500 frames taken with the camera off its mounting (up to
3 mm / 1.5°, `vision_mount` in `pretraining.datagen`): whether the socket, which is in view, is
over the screw does not depend on where the camera sits. The invariance they learn holds on
average, not at target_aim's 1 mm boundary: one fixed knock of 0.5 mm / 0.25° (scenario
`all`'s direction) fails about 40 % of the tasks after it with frozen models, most of them
because target_aim rejects a socket that force has aligned (docs/experiments.md, "Calibration
of iteration 0"); that is what continual learning has to repair. The pose estimator sees the
nominal mounting only: its output (the screw relative to the TCP) rests on the camera's
extrinsics, so a displaced camera biases it, as it would a calibrated hand-eye pose.

Inputs are stored (SQLite WAL, `.npy` blobs, content-addressed refs: `perception.store`) before
any model reads them, so learning can relabel exactly what was seen; checkpoints are safetensors
and a JSON card in an immutable version directory, swapped in atomically by the registry
(`perception.checkpoint`, `perception.registry`). `nesytamp pretrain` generates oracle-labelled
data on the twin under nominal sensing and trains all six (`pretraining.pretrain`: on-disk
format in its docstring; label meanings in `pretraining.datagen`)."""


def wilson_interval(accuracy: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (95 % by default) of a proportion ``accuracy`` seen in ``n``
    trials: how well an accuracy on ``n`` held-out samples pins the model's true accuracy."""
    if n <= 0:
        raise ValueError(f"wilson_interval: n must be > 0, got {n}")
    if not 0.0 <= accuracy <= 1.0:
        raise ValueError(f"wilson_interval: accuracy must be in [0, 1], got {accuracy}")
    z2 = z * z
    centre = (accuracy + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(accuracy * (1 - accuracy) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _fmt(v: float | None, digits: int = 2) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def markdown_report(results: Mapping[str, Any], figure: str | None, seed: int) -> str:
    """docs/perception.md: what was measured, by ``nesytamp eval-perception``."""
    names = [s.name for s in SCENARIOS if s.name in results]
    versions = results.get("_versions", {})
    lines = [
        "# Perception",
        "",
        *OVERVIEW.splitlines(),
        "",
        "## Accuracy",
        "",
        "Written by `nesytamp eval-perception` (seed "
        f"{seed}): the served models on fresh oracle-labelled twin data per scenario "
        "(see `nesytamp.pretraining.evaluate` for how each scenario is generated). Versions: "
        + ", ".join(f"{n} {v['version']}" for n, v in sorted(versions.items()))
        + ".",
        "",
        "### Pose estimators",
        "",
        "Lateral error of the estimated screw position, and aim error (how far from the screw "
        "axis the real socket comes down if Insert runs at the estimate: adds the tool wear, "
        "which force probing compensates and vision cannot see), in mm. Targets on nominal "
        "data: vision median ≤ 1 mm; under disturbances vision degrades, force stays ≤ 1.5 mm.",
        "",
        "| scenario | model | n | error median | error p95 | aim median | aim p95 | z median |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for sc in names:
        for m in ("vision_pose", "force_pose"):
            r = results[sc][m]
            lines.append(
                f"| {sc} | {m} | {int(r['n'])} | {_fmt(r.get('err_xy_mm_median'))} | "
                f"{_fmt(r.get('err_xy_mm_p95'))} | {_fmt(r.get('aim_err_mm_median'))} | "
                f"{_fmt(r.get('aim_err_mm_p95'))} | {_fmt(r.get('err_z_mm_median'))} |"
            )
    lines += [
        "",
        "### Neural predicate classifiers",
        "",
        "Accuracy (target on nominal data ≥ 98 %) with its 95 % Wilson interval (how far the "
        "true accuracy can be from the one measured on n samples), and expected calibration "
        "error (ECE, 10 bins).",
        "",
        "| scenario | model | n | positives | accuracy | 95 % interval | ECE |",
        "|---|---|---|---|---|---|---|",
    ]
    for sc in names:
        for m in neural_predicates():
            r = results[sc][m]
            if not r.get("n"):
                continue
            lo, hi = wilson_interval(r["accuracy"], int(r["n"]))
            lines.append(
                f"| {sc} | {m} | {int(r['n'])} | {_fmt(100 * r['positive_rate'], 0)} % | "
                f"{_fmt(100 * r['accuracy'], 1)} % | {_fmt(100 * lo, 1)}-{_fmt(100 * hi, 1)} % | "
                f"{_fmt(r['ece'], 3)} |"
            )
    if figure:
        lines += ["", f"![pose error per scenario]({figure})", ""]
    return "\n".join(lines) + "\n"


def plot(results: Mapping[str, Any], path: Path) -> None:
    """Bar chart: aim error median (and p95 whisker) of vision vs force per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s.name for s in SCENARIOS if s.name in results]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(6.5, 3.2), dpi=120)
    for j, (m, colour) in enumerate((("vision_pose", "#3b7dd8"), ("force_pose", "#d8823b"))):
        med = [results[n][m].get("aim_err_mm_median", np.nan) for n in names]
        p95 = [results[n][m].get("aim_err_mm_p95", np.nan) for n in names]
        ax.bar(x + (j - 0.5) * 0.38, med, 0.36, color=colour, label=m.replace("_pose", ""))
        ax.errorbar(x + (j - 0.5) * 0.38, med, yerr=[np.zeros(len(med)), np.subtract(p95, med)],
                    fmt="none", ecolor="black", capsize=3, lw=0.8)  # fmt: skip
    ax.axhline(1.0, color="grey", ls="--", lw=0.8)
    ax.set_xticks(x, names)
    ax.set_ylabel("aim error (mm): median, p95")
    ax.set_title("Where the socket lands when sent to the estimate")
    ax.legend(frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def write_results(results: Mapping[str, Any], path: Path) -> None:
    from nesytamp.perception.checkpoint import jsonable

    path.write_text(json.dumps(jsonable(results), indent=2, sort_keys=True))
