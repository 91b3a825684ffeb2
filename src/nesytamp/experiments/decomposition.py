"""The improved mode's gain taken apart: paper mode, the improved mode and the four
decomposition ablations on the same seeds and tasks, side by side.

    nesytamp decompose runs/reproduce --out docs/results/decomposition \
        --previous docs/results/decomposition/figures.json

Per configuration, the mean over the seeds every configuration has finished (a 95 %
percentile-bootstrap interval) of SUS and n̄ over all of a run's tasks, over iteration 0 and
over the last 40 tasks, and the promoted updates per seed; then the differences in n̄ between
configurations that differ by one mechanism, each as a share of the gain from paper mode to
the improved mode. The differences are measured, not assumed to add up: the mechanisms
interact (the improved learning on the paper's primitives is not the improved learning on the
improved primitives). n̄ follows ``nesytamp.experiments.metrics``: a failed task counts n_th.

Then the vision veto before Insert, graded (``veto_figures``): per task, how often each
configuration checked ``target_aim`` before Insert, refused Insert on it, refused although the
tool was aimed, let Insert go although it was not (by the run's truth log: grading only), and
how often force then found the socket off (the cross-validation mismatch after Insert). This
is where the transition priors' cost shows.

The figures each run gave are written beside the table (``figures.json``, ``figures_json``) and
can be read back (``--previous``, ``load_figures``): a batch directory is not kept in git, so
later seeds are added to the figures of earlier ones without their runs. An entry may hold fewer
figures than a run gives (n̄ alone, say); each part of the table then says which seeds it
could use.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from nesytamp.errors import NesytampError
from nesytamp.experiments.summary import bootstrap_interval

CONFIGURATIONS: tuple[tuple[str, str], ...] = (
    ("paper", "the paper's primitives and learning"),
    ("improved_primitives_frozen", "improved primitives, no learning"),
    ("improved_primitives_priors_frozen", "improved primitives + transition priors, frozen"),
    ("improved_primitives", "improved primitives, the paper's learning"),
    ("improved_learning", "the paper's primitives, the improved learning (priors included)"),
    ("improved", "improved primitives and learning: the improved mode"),
)
# (what changes, from, to): configurations that differ by one mechanism.
STEPS: tuple[tuple[str, str, str], ...] = (
    ("the improved primitives, under the paper's learning", "paper", "improved_primitives"),
    ("the improved learning, on the paper's primitives", "paper", "improved_learning"),
    ("the improved learning, on the improved primitives", "improved_primitives", "improved"),
    ("the improved primitives, under the improved learning", "improved_learning", "improved"),
    ("the paper's learning, on the improved primitives", "improved_primitives_frozen",
     "improved_primitives"),
    ("the transition priors, frozen models", "improved_primitives_frozen",
     "improved_primitives_priors_frozen"),
)  # fmt: skip
LAST = 40


class DecompositionError(NesytampError, ValueError):
    """No seed that every configuration finished, or an unreadable run."""


@dataclass(frozen=True)
class SeedFigures:
    tasks: int
    sus: float
    nbar: float
    sus0: float
    nbar0: float
    last_nbar: float
    promoted: int


def seed_figures(run: Path, n_th: int) -> SeedFigures:
    """A finished run's figures (its ``tasks.jsonl`` and ``updates.json``)."""
    tasks = [json.loads(x) for x in (run / "tasks.jsonl").read_text().splitlines() if x.strip()]
    if not tasks:
        raise DecompositionError(f"{run}: no tasks")
    ok = [t["status"] == "success" for t in tasks]
    n = [t["replans"] if good else n_th for t, good in zip(tasks, ok, strict=True)]
    first = [i for i, t in enumerate(tasks) if t["iteration"] == 0]
    updates = run / "updates.json"
    events = json.loads(updates.read_text()) if updates.exists() else []
    return SeedFigures(
        tasks=len(tasks),
        sus=sum(ok) / len(ok),
        nbar=sum(n) / len(n),
        sus0=sum(ok[i] for i in first) / len(first),
        nbar0=sum(n[i] for i in first) / len(first),
        last_nbar=sum(n[-LAST:]) / len(n[-LAST:]),
        promoted=sum(1 for e in events if e.get("status") == "promoted"),
    )


@dataclass(frozen=True)
class VetoFigures:
    """Per task: ``checks`` of target_aim before Insert (perceived, not reused), ``refused``
    (judged false: Insert not run), ``refused_aimed`` (refused, the truth log says aimed),
    ``passed_unaimed`` (judged true, the truth log says not aimed), ``mismatches`` (Insert ran,
    force did not confirm socketed)."""

    checks: float
    refused: float
    refused_aimed: float
    passed_unaimed: float
    mismatches: float


def veto_figures(run: Path) -> VetoFigures | None:
    """A finished run's ``VetoFigures`` from its ``traces.jsonl`` and ``truth.json``; None
    when it has neither."""
    traces, truth_path = run / "traces.jsonl", run / "truth.json"
    if not (traces.exists() and truth_path.exists()):
        return None
    truth = {(r, n): v for r, n, v in json.loads(truth_path.read_text())["predicates"]}
    tasks = checks = refused = refused_aimed = passed_unaimed = mismatches = 0
    for line in traces.read_text().splitlines():
        if not line.strip():
            continue
        tasks += 1
        for step in json.loads(line)["steps"]:
            if step["primitive"] != "Insert":
                continue
            check = step["effect_check"]
            if check is not None and check["observed"] and not check["ok"]:
                mismatches += 1
            v = step["preconditions"].get("target_aim")
            if not v or not v.get("input_ref"):
                continue
            checks += 1
            aimed = truth.get((v["input_ref"], "target_aim"))
            if not v["value"]:
                refused += 1
                refused_aimed += aimed is True
            elif aimed is False:
                passed_unaimed += 1
    if tasks == 0:
        return None
    return VetoFigures(
        *(x / tasks for x in (checks, refused, refused_aimed, passed_unaimed, mismatches))
    )


_FIGURES = tuple(SeedFigures.__annotations__)
_VETO = tuple(VetoFigures.__annotations__)


@dataclass(frozen=True)
class RunFigures:
    """What the decomposition takes from one run (configuration, seed): ``figures``, a subset
    of ``SeedFigures``' fields by name (a run read from its directory has all of them; one
    carried over from an earlier ``figures.json`` may have fewer), ``veto`` (``VetoFigures``'
    fields, or None), and the ``code_version`` that made it (None: not recorded)."""

    figures: dict[str, float]
    veto: dict[str, float] | None
    code_version: str | None


def _read_runs(root: Path, scenario: str) -> dict[tuple[str, int], RunFigures]:
    """The finished runs under ``root/<scenario>/<configuration>/seed<k>``."""
    runs: dict[tuple[str, int], RunFigures] = {}
    for name, _ in CONFIGURATIONS:
        for d in sorted((root / scenario / name).glob("seed*")):
            if not (d / "complete.json").exists():
                continue
            config = json.loads((d / "config.json").read_text())
            veto = veto_figures(d)
            runs[(name, int(d.name.removeprefix("seed")))] = RunFigures(
                figures=asdict(seed_figures(d, config["config"]["n_th"])),
                veto=None if veto is None else asdict(veto),
                code_version=config.get("code_version"),
            )
    return runs


def load_figures(path: Path, scenario: str) -> dict[tuple[str, int], RunFigures]:
    """The runs of ``scenario`` in a ``figures.json`` that ``figures_json`` wrote (or one
    written by hand in its format); DecompositionError naming the entry when one is malformed."""
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DecompositionError(f"{path}: not JSON: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("runs"), list):
        raise DecompositionError(f"{path}: not a figures file (no list of runs)")
    runs: dict[tuple[str, int], RunFigures] = {}
    known = {c for c, _ in CONFIGURATIONS}
    for i, e in enumerate(doc["runs"]):
        where = f"{path}: runs[{i}]"
        try:
            name, seed, figures = e["configuration"], int(e["seed"]), dict(e["figures"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DecompositionError(
                f"{where}: needs configuration, seed, figures ({exc})"
            ) from None
        if name not in known:
            raise DecompositionError(f"{where}: unknown configuration {name!r}")
        unknown = set(figures) - set(_FIGURES)
        if unknown:
            raise DecompositionError(f"{where}: unknown figures {sorted(unknown)}")
        veto = e.get("veto")
        if veto is not None and (not isinstance(veto, dict) or set(veto) != set(_VETO)):
            raise DecompositionError(f"{where}: veto needs exactly {list(_VETO)}")
        values = [*figures.values(), *(veto or {}).values()]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            raise DecompositionError(f"{where}: a figure that is not a number")
        if e.get("scenario", scenario) == scenario:
            runs[(name, seed)] = RunFigures(figures, veto, e.get("code_version"))
    return runs


def figures_json(
    runs: dict[tuple[str, int], RunFigures], scenario: str, others: list[dict] | None = None
) -> str:
    """``runs`` as the ``figures.json`` that ``load_figures`` reads back: the decomposition's
    inputs kept beside its table, so that later seeds can be added without the run
    directories. ``others``: entries of other scenarios (``other_scenarios``), kept as they
    are."""
    entries = [
        {"scenario": scenario, "configuration": name, "seed": seed, **asdict(r)}
        for (name, seed), r in sorted(runs.items(), key=lambda kv: (kv[0][1], kv[0][0]))
    ]
    return json.dumps({"runs": [*(others or []), *entries]}, indent=1) + "\n"


def other_scenarios(path: Path, scenario: str) -> list[dict]:
    """The entries of a ``figures.json`` (``load_figures`` has checked it) that belong to
    another scenario than ``scenario``: rewriting the file keeps them."""
    doc = json.loads(path.read_text())
    return [e for e in doc["runs"] if e.get("scenario", scenario) != scenario]


def _common_seeds(
    runs: dict[tuple[str, int], RunFigures], has: Callable[[RunFigures], bool]
) -> list[int]:
    """The seeds at which every configuration has a run for which ``has(run)`` holds."""
    per = [{s for (c, s), r in runs.items() if c == name and has(r)} for name, _ in CONFIGURATIONS]
    return sorted(set.intersection(*per))


def _veto_table(runs: dict[tuple[str, int], RunFigures]) -> list[str]:
    seeds = _common_seeds(runs, lambda r: r.veto is not None)
    if not seeds:
        return []
    rows = []
    for name, _ in CONFIGURATIONS:
        mean = {k: sum(runs[(name, s)].veto[k] for s in seeds) / len(seeds) for k in _VETO}  # type: ignore[index]
        rows.append(
            f"| `{name}` | {mean['checks']:.3f} | {mean['refused']:.3f} | "
            f"{mean['refused_aimed']:.3f} | {mean['passed_unaimed']:.3f} | "
            f"{mean['mismatches']:.3f} |"
        )
    return [
        "",
        f"The vision veto before Insert, per task (mean over seeds {_seed_list(seeds)}; aimed / "
        "not aimed by the run's truth log, grading only):",
        "",
        "| configuration | target_aim checks | Insert refused | refused, tool aimed | let go, "
        "tool not aimed | socketed mismatch after Insert |",
        "|---|---|---|---|---|---|",
        *rows,
    ]


def _seed_list(seeds: list[int]) -> str:
    return ", ".join(map(str, seeds))


def decompose(
    root: Path | None,
    scenario: str = "all",
    previous: dict[tuple[str, int], RunFigures] | None = None,
) -> tuple[str, dict[tuple[str, int], RunFigures]]:
    """The Markdown decomposition of the finished runs under
    ``root/<scenario>/<configuration>/seed<k>`` (a batch's layout; None: none) and of
    ``previous`` (``load_figures``; a run directory replaces an entry of the same configuration
    and seed), and the runs it used (for ``figures_json``).

    The table of every figure takes the seeds at which every configuration has all of them;
    the mechanisms' differences and the per-seed n̄, the seeds at which every configuration
    has n̄; the veto table, those with veto figures. Each names its seeds."""
    runs = dict(previous or {})
    if root is not None:
        runs.update(_read_runs(root, scenario))
    nbar_seeds = _common_seeds(runs, lambda r: "nbar" in r.figures)
    if not nbar_seeds:
        raise DecompositionError(
            f"{root / scenario if root is not None else 'the figures given'}: no seed has a "
            f"finished run of every configuration ({[c for c, _ in CONFIGURATIONS]})"
        )
    full = _common_seeds(runs, lambda r: set(r.figures) == set(_FIGURES))
    lines: list[str] = []
    if full:
        lines += _figures_table(runs, scenario, full)
    else:
        lines += [
            f"Scenario `{scenario}`: no seed has every figure of every configuration (only n̄ "
            "was kept for the seeds below), so the table of all figures is not drawn.",
        ]
    mean = {
        c: sum(runs[(c, s)].figures["nbar"] for s in nbar_seeds) / len(nbar_seeds)
        for c, _ in CONFIGURATIONS
    }
    gain = mean["paper"] - mean["improved"]
    lines += [
        "",
        f"n̄ over all tasks, paper mode → improved mode, mean over seeds "
        f"{_seed_list(nbar_seeds)}: {mean['paper']:.3f} → {mean['improved']:.3f} (gain "
        f"{gain:.3f}). What one mechanism changes (mean n̄ before − after, over the same seeds; "
        "positive: fewer replans):",
        "",
    ]
    for what, a, b in STEPS:
        d, lo, hi = bootstrap_interval(  # the mean difference: mean[a] - mean[b]
            [runs[(a, s)].figures["nbar"] - runs[(b, s)].figures["nbar"] for s in nbar_seeds]
        )
        share = f", {100 * d / gain:.0f} % of the gain" if gain else ""
        better = sum(
            runs[(a, s)].figures["nbar"] > runs[(b, s)].figures["nbar"] for s in nbar_seeds
        )
        lines.append(
            f"- {what} (`{a}` → `{b}`): {d:+.3f} [{lo:+.3f}, {hi:+.3f}]{share}; fewer replans "
            f"at {better} of {len(nbar_seeds)} seeds"
        )
    lines += [
        "",
        "n̄ over all tasks, per seed:",
        "",
        "| seed | " + " | ".join(f"`{c}`" for c, _ in CONFIGURATIONS) + " |",
        "|---|" + "---|" * len(CONFIGURATIONS),
    ]
    for s in nbar_seeds:
        row = " | ".join(f"{runs[(c, s)].figures['nbar']:.3f}" for c, _ in CONFIGURATIONS)
        lines.append(f"| {s} | {row} |")
    lines += _veto_table(runs)
    return "\n".join(lines) + "\n", runs


def _figures_table(
    runs: dict[tuple[str, int], RunFigures], scenario: str, seeds: list[int]
) -> list[str]:
    def cell(name: str, key: str, pct: bool = False) -> str:
        m, lo, hi = bootstrap_interval([runs[(name, s)].figures[key] for s in seeds])
        if pct:
            return f"{100 * m:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
        return f"{m:.3f} [{lo:.2f}, {hi:.2f}]"

    tasks = sorted({int(runs[(c, s)].figures["tasks"]) for c, _ in CONFIGURATIONS for s in seeds})
    lines = [
        f"Scenario `{scenario}`, seeds {_seed_list(seeds)} (every configuration finished, every "
        f"figure kept), {'/'.join(map(str, tasks))} tasks per run; mean over seeds [95 % "
        "percentile-bootstrap interval]; n̄ counts a failed task as n_th.",
        "",
        "| configuration | what it is | SUS, all tasks | n̄, all tasks | SUS, iteration 0 "
        "| n̄, iteration 0 | n̄, last 40 | promoted updates per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, what in CONFIGURATIONS:
        p = [int(runs[(name, s)].figures["promoted"]) for s in seeds]
        lines.append(
            f"| `{name}` | {what} | {cell(name, 'sus', True)} | {cell(name, 'nbar')} | "
            f"{cell(name, 'sus0', True)} | {cell(name, 'nbar0')} | {cell(name, 'last_nbar')} | "
            f"{sum(p) / len(p):.1f} ({min(p)}–{max(p)}) |"
        )
    return lines


__all__ = [
    "CONFIGURATIONS",
    "STEPS",
    "DecompositionError",
    "RunFigures",
    "VetoFigures",
    "decompose",
    "figures_json",
    "load_figures",
    "other_scenarios",
    "seed_figures",
    "veto_figures",
]
