"""The README's Python example runs as printed."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.M | re.S)


@pytest.mark.slow
def test_the_readme_python_example_runs(tmp_path: Path):
    (example,) = _python_blocks(README.read_text())
    r = subprocess.run(
        [sys.executable, "-c", example],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "'tasks': 2" in r.stdout, r.stdout
    assert (tmp_path / "runs" / "example" / "tasks.jsonl").read_text().count("\n") == 2


def test_the_readme_stays_short_and_opens_with_the_two_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 150, "README.md: at most about 150 lines"
    first_block = re.search(r"```bash\n(.*?)```", text, flags=re.S)
    assert first_block is not None
    run, test = first_block.group(1).splitlines()[:2]
    assert run.startswith("make run") and test.startswith("make test")
