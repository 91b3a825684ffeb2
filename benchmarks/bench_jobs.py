"""The two commands a newcomer runs, on a fresh clone of this repository's HEAD: ``make run``
(install, the shipped pretrained models and the bounded experiment included) and then
``make test`` (the venv now exists, so without the install), each timed by the wall clock with
the peak RSS of its largest
process. Issue 6's budgets: ``make run`` ≤ 15 min with peak memory ≤ 2 GB, ``make test``
≤ 10 min.

Each command runs under a small Python parent that reports ``getrusage(RUSAGE_CHILDREN)``:
``ru_maxrss`` is the largest resident set of any process it waited for, directly or through
make. The host's load average is recorded at start and end: on a shared machine the wall
times scale with it. This section takes as long as the two commands (~20 min). Each command's
output goes to ``run.log`` / ``test.log`` in the clone; ``NESYTAMP_BENCH_JOBS_KEEP=DIR``
clones into ``DIR`` (which must not exist) and keeps it, with what ``make run`` printed and
wrote.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nesytamp
from nesytamp.perception.checkpoint import git_commit

ROOT = Path(__file__).resolve().parent.parent
BUDGETS_S = {"make run": 15 * 60, "make test": 10 * 60}
RSS_BUDGET_MB = 2048

_PARENT = (
    "import json, resource, subprocess, sys\n"
    "log = open(sys.argv[1], 'w')\n"
    "rc = subprocess.call(sys.argv[2:], stdout=log, stderr=subprocess.STDOUT)\n"
    "print(json.dumps({'rc': rc, 'maxrss_kb': resource.getrusage(resource.RUSAGE_CHILDREN)"
    ".ru_maxrss}))\n"
)


def _shipped_version() -> str:
    """Which code made the shipped pretrained models (their manifest's code version)."""
    manifest = ROOT / "src" / "nesytamp" / "perception" / "pretrained" / "manifest.json"
    version = json.loads(manifest.read_text()).get("code_version", "unknown code")
    return f"made by {version}"


def _timed(cmd: list[str], cwd: Path) -> dict[str, float]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHON"))}
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", _PARENT, str(cwd / (cmd[-1] + ".log")), *cmd],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    wall = time.perf_counter() - t0
    res = json.loads(out.stdout.strip().splitlines()[-1])
    if res["rc"] != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed in the fresh clone (exit {res['rc']})")
    return {
        "wall_s": wall,
        "rss_mb": res["maxrss_kb"] / 1024,
        "load0": load0,
        "load1": os.getloadavg()[0],
    }


def run() -> str:
    commit = git_commit(ROOT)
    version = f"nesytamp {nesytamp.__version__}" + (f"+git.{commit[:12]}" if commit else "")
    keep = os.environ.get("NESYTAMP_BENCH_JOBS_KEEP")
    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(keep) if keep else Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        rows = {name: _timed(name.split(), clone) for name in ("make run", "make test")}
    lines = [
        "## The main job and the test suite on a fresh clone",
        "",
        f"`make run` then `make test` in a fresh clone of HEAD (code {version}); `make run` "
        "includes creating the venv and installing everything, installing the shipped "
        f"pretrained models ({_shipped_version()}) and the bounded experiment; "
        "`make test` then finds the venv in place. Peak RSS: the largest single process. "
        "`python -m benchmarks.run jobs`.",
        "",
        "| command | wall (min) | budget (min) | peak RSS (MB) | load average (start / end) |",
        "|---|---:|---:|---:|---|",
    ]
    for name, r in rows.items():
        ok = r["wall_s"] <= BUDGETS_S[name] and (name != "make run" or r["rss_mb"] <= RSS_BUDGET_MB)
        lines.append(
            f"| `{name}` | {r['wall_s'] / 60:.1f} | {BUDGETS_S[name] / 60:.0f} "
            f"{'(within)' if ok else '(**not within**)'} | {r['rss_mb']:.0f} | "
            f"{r['load0']:.1f} / {r['load1']:.1f} |"
        )
    return "\n".join(lines) + "\n"
