"""``make reliability`` = ``python -m tests.reliability``: every reliability family at full size.

Prints the table (case family | cases tried | faults injected | untyped exceptions | unsafe
outcomes | samples lost | bad promotions) and writes it, with each family's notes, to
``docs/reliability.md``. ``--fast`` runs the small subsets of ``make test`` instead; ``--only WORD``
runs the families whose key contains WORD (pddl, metadata, literals, config, checkpoint, records,
featurisers, values, motion, kill-buffer, kill-checkpoint, kill-update, gate, hotswap,
sim-faults, force-cap-..., flow-faults, ray-faults, long-run). Either writes nothing unless
``--write``; with ``--only``, ``--write`` splices the families it ran into the existing page
(their rows and entries replaced or added, the others kept, a line saying what was re-run).
``--json PATH`` also saves the rows (every count, note and figure) as JSON, and
``--splice-json PATH`` runs nothing and splices rows saved so into the page (a long run made
elsewhere, e.g. from a snapshot of the code). ``--long-run-tasks N`` sizes the long run: at full
size (2,000 tasks) it alone takes hours on two cores.
Exit status 1 if any family counted a problem, except the families that measure a known open
problem (marked ``[open]`` in the table, with what is open).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import asdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.reliability", description=__doc__)
    parser.add_argument("--fast", action="store_true", help="the make-test subsets")
    parser.add_argument("--write", action="store_true", help="write docs/ even with --fast")
    parser.add_argument("--only", action="append", default=[], help="families matching WORD")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="also save the rows as JSON here")
    parser.add_argument("--splice-json", type=Path, help="splice saved rows; run nothing")
    parser.add_argument("--long-run-tasks", type=int, help="tasks of the long run")
    parser.add_argument("--long-run-mode", help="learning mode of the long run (improved)")
    args = parser.parse_args(argv)
    if args.splice_json is not None:
        return _splice_saved(args.splice_json)
    if args.long_run_tasks is not None:
        os.environ["NESYTAMP_LONG_RUN_TASKS"] = str(args.long_run_tasks)
    if args.long_run_mode is not None:
        os.environ["NESYTAMP_LONG_RUN_MODE"] = args.long_run_mode
    # Sizes are read when tests.reliability.common is first imported: choose them first.
    os.environ["NESYTAMP_RELIABILITY"] = "fast" if args.fast else "full"
    os.environ.setdefault("MUJOCO_GL", "egl")

    from tests.reliability.report import render_markdown, render_table, run_families

    t0 = time.perf_counter()
    results = run_families(args.seed, args.only, progress=lambda s: print(s, flush=True))
    wall = time.perf_counter() - t0
    print()
    print(render_table(results))
    for r in results:
        for line in r.examples:
            print(f"  {r.family}: {line}")
    print(f"\n{len(results)} families in {wall:.0f} s")
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "seed": args.seed,
                    "fast": args.fast,
                    "wall_s": wall,
                    "results": [asdict(r) for r in results],
                },
                indent=1,
            )
        )
        print(f"wrote {args.json}")
    if (not args.fast and not args.only) or args.write:  # a partial run keeps the page as is
        out = ROOT / "docs" / "reliability.md"
        header = (
            f"{platform.processor() or platform.machine()}, {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}, "
            f"run on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"seed {args.seed}, {'fast subset' if args.fast else 'full run'}, "
            f"{wall:.0f} s in all"
        )
        if args.only and out.exists():
            from tests.reliability.report import splice_markdown

            note = (
                f"{', '.join(r.family for r in results)} on "
                f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, seed {args.seed}, "
                f"{'fast subset' if args.fast else 'full size'} (`--only ... --write`)"
            )
            out.write_text(splice_markdown(out.read_text(), results, note))
        else:
            out.write_text(render_markdown(results, header, partial=bool(args.only)))
        print(f"wrote {out}")
    for r in results:
        if r.open_issue:
            print(f"OPEN: {r.family}: {r.open_issue}")
    return 0 if all(r.clean or r.open_issue for r in results) else 1


def _splice_saved(path: Path) -> int:
    """Splice the rows ``--json`` saved at ``path`` into docs/reliability.md."""
    from tests.reliability.common import FamilyResult
    from tests.reliability.report import splice_markdown

    saved = json.loads(path.read_text())
    results = [FamilyResult(**r) for r in saved["results"]]
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(path.stat().st_mtime))
    note = (
        f"{', '.join(r.family for r in results)} on {when}, seed {saved['seed']}, "
        f"{'fast subset' if saved['fast'] else 'full size'} (`--json`, then `--splice-json`)"
    )
    out = ROOT / "docs" / "reliability.md"
    out.write_text(splice_markdown(out.read_text(), results, note))
    print(f"spliced {len(results)} rows from {path} into {out}")
    return 0 if all(r.clean or r.open_issue for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
