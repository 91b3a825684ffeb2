"""Running the reliability families and rendering their table (terminal and Markdown)."""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from typing import Any

from tests.reliability.common import FamilyResult

COLUMNS = (
    "case family",
    "cases tried",
    "faults injected",
    "untyped exceptions",
    "unsafe outcomes",
    "samples lost",
    "bad promotions",
    "time (s)",
)

# What each family checks, for the Markdown page (its module docstring has the details), keyed
# by the start of the family's name.
CHECKS = {
    "PDDL domain text": "mutated `disassembly.pddl` (token deletions, duplicates, swaps, unknown "
    "predicates, unbalanced and deeply nested parentheses, random bytes) → `Domain` or "
    "`DomainError`; a domain that loads is consistent",
    "domain metadata JSON": "mutated `disassembly.json` (missing / extra / retyped fields, "
    "truncation, nesting) → `DomainError`",
    "state/goal literals": "random `--state`/`--goal` text and arbitrary collections → "
    "`DomainError`",
    "scenario config": "`DisturbanceConfig` fields of any type and range → "
    "`DisturbanceConfigError`; accepted configs give finite schedules and finite model values "
    "on the twin",
    "checkpoint files": "damaged weights (random bytes, truncation, bit flips, mutated "
    "safetensors headers, pickles, crafted pickles, wrong shapes / dtypes, NaN / Inf), damaged "
    "cards, layouts and pointer files → `CheckpointError`; no crafted pickle runs code",
    "sensor arrays → records": "record fields (NaN / Inf, huge, wrong shape / dtype, "
    "non-arrays) → `ValueError`; accepted records are finite",
    "sensor arrays → featurisers": "damaged stored records → `FeatureError`; accepted inputs are "
    "finite float32 of the model's shape",
    "values": "`PredicateValue`, `PoseEstimate`, `Sample` from arbitrary input, and NaN / Inf "
    "model outputs decoded into poses → `ValueError`",
    "motion targets": "invalid motion commands (NaN, non-numbers, out-of-range speeds / "
    "thresholds / torques, targets outside the workspace) → `ValueError` or status WORKSPACE, "
    "and `data.ctrl`, torque range, joint state and clock unchanged",
    "SIGKILL during buffer appends": "a child appending samples killed at random; acknowledged "
    "ids all present, `PRAGMA integrity_check` ok, every row readable",
    "SIGKILL during checkpoint saves": "a child saving checkpoints killed at random; "
    "acknowledged versions present and exact, no half-written checkpoint loads",
    "SIGKILL during model updates": "a child running the real continual updater (fine-tune, "
    "gate, register, promote, lineage, appends) killed at random or as the update thread enters "
    "a phase; nothing acknowledged lost, the served model complete, promoted by the gate and no "
    "older than the last acknowledged promotion, consumed samples have lineage",
    "bad candidates": "deliberately bad candidates (scrambled labels, NaN / Inf outputs, "
    "corrupted weights, constant outputs) and honest ones through the updater's gate with the "
    "real held-out evaluator; crafted pickle / torch.save files given to `promote`",
    "hot-swap": "promotions while 3 inference threads and another process load and run the "
    "served model; outputs must match the served version bit for bit",
    "simulator faults": "NaN / blown-up joint velocities (MuJoCo's silent auto-reset), a MuJoCo "
    "warning, an F/T dropout, injected at a random physics step of a move, a guarded descent or "
    "a spindle turn → FAULT within one control step, a reason given, the backend refusing "
    "motion until reset",
    "force cap": "motions into screw heads and the cover at seeded random spots, speeds and "
    "thresholds; the contact force on the tool from MuJoCo's contact solution at every physics "
    "step must stay below the cap; a command the backend refuses (`ValueError` naming the "
    "limit) counts as safe only if nothing moved",
    "faults through the forward flow": "one task each through the real forward flow "
    "(pretrained perception) with a fault struck at a seeded random moment: seized screw "
    "(breakaway above the tool's torque limit), socket cam-out, F/T dropout, camera frame "
    "dropout, sudden contact → the task recorded as faulted, never a success, the message "
    "naming the cause; seized / cammed-out screws still in, the spindle stopped at its torque "
    "limit",
    "Ray faults": "short closed-loop runs through `run_batch` on a local Ray of 2 workers "
    "(max_retries 2); the workers running them SIGKILLed at seeded random points (set-up, "
    "mid-task, between tasks; one run in ten at every attempt); every run must end done (its "
    "attempt = kills + 1, its records equal to an unkilled re-run) or failed (retries spent), "
    "reported once, each task recorded once; the Ray processes' listening TCP sockets on "
    "loopback only, no dashboard web UI",
    "long run": "one closed-loop run (scenario `all`, the improved mode, learning on, "
    "background updates at 75 samples, real pretrained models) on one process; RSS sampled "
    "through the run, the gap between task ends timed (a stall: above 60 s), acknowledged "
    "sample ids checked against `buffer.sqlite` at the end; memory is stable when RSS grows "
    "at most 25 MB per 1,000 tasks after the warm-up (the first 10 %); the sensor store, under "
    "the default retention policy, is bounded when `sensors.sqlite` grows at most 25 MB per "
    "1,000 tasks once the policy's window has filled",
}


def _cell(v: Any) -> str:
    return "—" if v is None else str(v)


def row(r: FamilyResult) -> list[str]:
    return [
        r.family + (" [open]" if r.open_issue else ""),
        str(r.cases),
        str(r.faults),
        str(r.untyped),
        str(r.unsafe),
        _cell(r.samples_lost),
        _cell(r.bad_promotions),
        f"{r.seconds:.1f}",
    ]


def render_table(results: list[FamilyResult]) -> str:
    rows = [list(COLUMNS), *(row(r) for r in results)]
    widths = [max(len(x[i]) for x in rows) for i in range(len(COLUMNS))]
    lines = []
    for k, cells in enumerate(rows):
        padded = [
            c.ljust(w) if i == 0 else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        lines.append(" | ".join(padded))
        if k == 0:
            lines.append("-+-".join("-" * w for w in widths))
    return "\n".join(lines)


def render_markdown(results: list[FamilyResult], header: str, partial: bool = False) -> str:
    out = [
        "# Reliability",
        "",
        "Written by `make reliability` (`python -m tests.reliability`): every figure below was "
        "counted by that run, on this machine: " + header + ".",
        "" if not partial else "\n*Partial run: only some families.*",
        "A case is *untyped* when its entry point raised an exception outside its documented "
        "errors; *unsafe* when it was accepted but wrong (a NaN output, a command that reached the "
        "actuators, a damaged checkpoint that loaded, a mixed model served, an acknowledged item "
        "lost). `make test` runs the same families on small subsets "
        "(`tests/reliability/test_*.py`).",
        "",
        "| " + " | ".join(COLUMNS) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(COLUMNS) - 1)) + "|",
    ]
    out += ["| " + " | ".join(row(r)) + " |" for r in results]
    out += ["", "## What each family does and what it measured", ""]
    for r in results:
        out += _section(r)
    return "\n".join(out) + "\n"


def _section(r: FamilyResult) -> list[str]:
    """The lines of ``r``'s entry under "What each family does and what it measured"."""
    check = next((v for k, v in CHECKS.items() if r.family.startswith(k)), "")
    out = [f"- **{r.family}** — {check}."]
    if r.open_issue:
        out.append(f"  **{r.open_issue}.**")
    detail = r.notes or ([f"outcomes: {_outcomes(r)}"] if r.outcomes else [])
    out += [f"  {n}" for n in detail]
    out += [f"  - problem: `{e[:300]}`" for e in r.examples]
    return out


def splice_markdown(page: str, results: list[FamilyResult], note: str) -> str:
    """``page`` (a page ``render_markdown`` wrote) with the rows and entries of ``results``
    replaced, or added after the others, and ``note`` (which run they come from) after the
    first paragraph. Families are matched by name (an ``[open]`` mark aside)."""
    lines = page.rstrip("\n").split("\n")
    rows = [i for i, line in enumerate(lines) if line.startswith("| ") and i > 0]
    rows = [i for i in rows if not lines[i].startswith("| case family")]
    heading = lines.index("## What each family does and what it measured")

    def name_of_row(line: str) -> str:
        return line[2:].split(" | ")[0].removesuffix(" [open]")

    for r in results:
        new_row = "| " + " | ".join(row(r)) + " |"
        at = next((i for i in rows if name_of_row(lines[i]) == r.family), None)
        if at is None:
            at = rows[-1] + 1
            lines.insert(at, new_row)
            heading += 1
            rows = [*rows, at]
        else:
            lines[at] = new_row
        start = next(
            (i for i in range(heading, len(lines)) if lines[i].startswith(f"- **{r.family}** ")),
            None,
        )
        if start is None:
            lines += _section(r)
            continue
        # The entry ends at the next family's entry or at the next section (a page may carry
        # hand-written sections after the entries: they stay).
        end = start + 1
        while end < len(lines) and not lines[end].startswith(("- **", "## ")):
            end += 1
        while end > start + 1 and lines[end - 1] == "":
            end -= 1  # keep the blank line before that section
        lines[start:end] = _section(r)
    # The previous re-run line goes, with the blank line after it.
    lines = [
        ln
        for i, ln in enumerate(lines)
        if not ln.startswith("*Re-run: ")
        and not (ln == "" and i > 0 and lines[i - 1].startswith("*Re-run: "))
    ]
    first = lines.index("", 2)  # the blank line after the first paragraph
    lines.insert(first + 1, f"*Re-run: {note}.*")
    lines.insert(first + 2, "")
    return "\n".join(lines) + "\n"


def _outcomes(r: FamilyResult) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(r.outcomes.items()))


def families(seed: int) -> list[tuple[str, Callable[[Any], FamilyResult]]]:
    """(name, fn(twin) -> result) for every family, in table order."""
    from tests.reliability import (
        crash,
        flow_faults,
        fuzz_checkpoint,
        fuzz_config,
        fuzz_domain,
        fuzz_motion,
        fuzz_sensors,
        gate,
        hotswap,
        long_run,
        ray_faults,
        sim_faults,
    )
    from tests.reliability.common import FLOW_CASES, SIM_CASES

    return [
        ("pddl", lambda twin: fuzz_domain.fuzz_pddl(seed=seed)),
        ("metadata", lambda twin: fuzz_domain.fuzz_metadata(seed=seed)),
        ("literals", lambda twin: fuzz_domain.fuzz_literals(seed=seed)),
        (
            "config",
            lambda twin: fuzz_config.fuzz_disturbance_config(seed=seed, model=twin.scene.model),
        ),
        ("checkpoint", lambda twin: fuzz_checkpoint.fuzz_checkpoints(seed=seed)),
        ("records", lambda twin: fuzz_sensors.fuzz_records(seed=seed)),
        ("featurisers", lambda twin: fuzz_sensors.fuzz_featurisers(seed=seed)),
        ("values", lambda twin: fuzz_sensors.fuzz_values(seed=seed)),
        ("motion", lambda twin: fuzz_motion.fuzz_motion_targets(twin, seed=seed)),
        ("kill-buffer", lambda twin: crash.crash_buffer(seed=seed)),
        ("kill-retention", lambda twin: crash.crash_retention(seed=seed)),
        ("kill-checkpoint", lambda twin: crash.crash_checkpoints(seed=seed)),
        ("kill-update", lambda twin: crash.crash_updates(seed=seed)),
        ("gate", lambda twin: gate.gate_family(seed=seed)),
        ("hotswap", lambda twin: hotswap.hotswap_family(seed=seed)),
        ("sim-faults", lambda twin: sim_faults.sim_fault_family(SIM_CASES, seed, twin)),
        (
            "force-cap-primitives",
            lambda twin: sim_faults.force_cap_family(
                True, SIM_CASES, seed, twin, sim_faults.PRIMITIVE_ENVELOPE
            ),
        ),
        (
            "force-cap-backend",
            lambda twin: sim_faults.force_cap_family(True, SIM_CASES, seed, twin),
        ),
        (
            "force-cap-unguarded",
            lambda twin: sim_faults.force_cap_family(False, SIM_CASES, seed, twin),
        ),
        ("flow-faults", lambda twin: flow_faults.flow_fault_family(FLOW_CASES, seed)),
        ("ray-faults", lambda twin: ray_faults.ray_fault_family(ray_faults.RUNS, seed)),
        ("long-run", long_run.family(seed)),
    ]


def _open(result: FamilyResult, why: str) -> FamilyResult:
    """Mark a family that measures a known open problem (only while it still finds one)."""
    if not result.clean:
        result.open_issue = why
    return result


def run_families(
    seed: int, only: list[str], progress: Callable[[str], None] = print
) -> list[FamilyResult]:
    """Run the selected families (all when ``only`` is empty); a family that crashes is
    reported as a row with one untyped exception, and the others still run."""
    from nesytamp.sim.twin import Twin

    twin = Twin.create(seed=seed)
    results = []
    try:
        for name, fn in families(seed):
            if only and not any(o in name for o in only):
                continue
            progress(f"[reliability] {name} ...")
            t0 = time.perf_counter()
            try:
                r = fn(twin)
            except Exception as exc:
                r = FamilyResult(f"{name} (the family itself crashed)")
                r.problem("untyped", "".join(traceback.format_exception(exc))[-600:])
            r.seconds = time.perf_counter() - t0
            progress(f"[reliability] {name}: {r.summary()[:300]}")
            results.append(r)
    finally:
        twin.close()
    return results
