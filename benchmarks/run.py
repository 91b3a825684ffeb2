"""`make bench`: run every benchmark section and write docs/benchmarks.md.

Each ``benchmarks/bench_*.py`` module exposes ``run() -> str``, returning one Markdown section
with the figures it measured on this machine. Sections are written in module-name order, each
stamped under its title with when it ran and on which code and libraries: a partial run
(``python -m benchmarks.run NAME``) replaces only its own sections, so the sections of one file
can come from different runs.
"""

from __future__ import annotations

import importlib
import platform
import sys
import time
from pathlib import Path

import mujoco
import torch

from nesytamp.perception.checkpoint import code_version

ROOT = Path(__file__).resolve().parent.parent


def stamped(section: str) -> str:
    """``section`` with a line under its title: the time it ends, the code and libraries."""
    title, _, body = section.rstrip().partition("\n")
    stamp = (
        f"*Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; code {code_version()}; "
        f"MuJoCo {mujoco.__version__}, torch {torch.__version__}.*"
    )
    return f"{title}\n\n{stamp}\n{body}\n"


def main(only: list[str] | None = None) -> None:
    names = sorted(p.stem for p in (ROOT / "benchmarks").glob("bench_*.py"))
    if only:
        names = [n for n in names if any(o in n for o in only)]
    sections = []
    for name in names:
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", flush=True)
        module = importlib.import_module(f"benchmarks.{name}")
        sections.append(stamped(module.run()))
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", flush=True)
    out = ROOT / "docs" / "benchmarks.md"
    header = (
        "# Benchmarks\n\n"
        "Written by `make bench` (`python -m benchmarks.run`) on this machine: "
        f"{platform.processor() or platform.machine()}, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads); full run on "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. A partial run (`python -m "
        "benchmarks.run NAME`) re-measures only its own sections; each section says under its "
        "title when it was measured and on which code and libraries (one without that line is "
        "from a run that did not stamp its sections).\n\n"
    )
    if only and out.exists():
        # Partial run: replace only the sections that were re-measured.
        existing = out.read_text()
        for section in sections:
            title = section.splitlines()[0]
            start = existing.find(title)
            if start >= 0:
                end = existing.find("\n## ", start + len(title))
                end = len(existing) if end < 0 else end + 1
                # Keep the blank line that separates it from the next section.
                gap = "\n" if end < len(existing) else ""
                existing = existing[:start] + section + gap + existing[end:]
            else:
                existing += "\n" + section
        out.write_text(existing)
    else:
        out.write_text(header + "\n".join(sections))
    print(f"[bench] wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:] or None)
