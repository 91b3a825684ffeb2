"""``make reliability`` = ``python -m tests.reliability``: every reliability family at full size.

Prints the table (case family | cases tried | faults injected | untyped exceptions | unsafe
outcomes | samples lost | bad promotions) and writes it, with each family's notes, to
``docs/reliability.md``. ``--fast`` runs the small subsets of ``make test`` instead; ``--only WORD``
runs the families whose key contains WORD (pddl, metadata, literals, config, checkpoint, records,
featurisers, values, motion, kill-buffer, kill-checkpoint, kill-update, gate, hotswap,
sim-faults, force-cap-..., flow-faults). Either writes nothing unless ``--write``; with
``--only``, ``--write`` splices the families it ran into the existing page (their rows and
entries replaced or added, the others kept, a line saying what was re-run).
Exit status 1 if any family counted a problem, except the families that measure a known open
problem (marked ``[open]`` in the table, with what is open).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.reliability", description=__doc__)
    parser.add_argument("--fast", action="store_true", help="the make-test subsets")
    parser.add_argument("--write", action="store_true", help="write docs/ even with --fast")
    parser.add_argument("--only", action="append", default=[], help="families matching WORD")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
