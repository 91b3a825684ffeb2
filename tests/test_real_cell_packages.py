"""The parts meant for a real cell (perception, learning, execution, conformance) never import
MuJoCo or the twin: the bridge from the twin to perception is ``nesytamp.pretraining``, and the
experiment harness (``nesytamp.experiments``) sits above them all."""

from __future__ import annotations

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import nesytamp

PACKAGES = ("perception", "learning", "execution", "conformance")
FORBIDDEN = ("mujoco", "nesytamp.sim", "nesytamp.pretraining", "nesytamp.experiments")
ROOT = Path(nesytamp.__file__).parent


def _modules() -> list[str]:
    out = []
    for pkg in PACKAGES:
        out.append(f"nesytamp.{pkg}")
        path = [str(ROOT / pkg)]
        out += [m.name for m in pkgutil.walk_packages(path, f"nesytamp.{pkg}.")]
    return out


def _imports(tree: ast.AST) -> list[tuple[int, str]]:
    """Every module an import statement names, anywhere in the file (functions, TYPE_CHECKING
    blocks and all)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            found += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return found


def _forbidden(name: str) -> bool:
    return any(name == f or name.startswith(f + ".") for f in FORBIDDEN)


def test_no_file_of_the_real_cell_packages_names_the_twin_in_an_import():
    files = [f for pkg in PACKAGES for f in sorted((ROOT / pkg).rglob("*.py"))]
    assert len(files) > 30
    bad = [
        f"{f.relative_to(ROOT)}:{line}: {name}"
        for f in files
        for line, name in _imports(ast.parse(f.read_text()))
        if _forbidden(name)
    ]
    assert not bad, "imports of the twin or the harness:\n" + "\n".join(bad)


def test_the_scan_sees_an_import_inside_a_function():
    tree = ast.parse("def f():\n    from nesytamp.sim.twin import Twin\n    import mujoco\n")
    assert [n for _, n in _imports(tree) if _forbidden(n)] == [
        "nesytamp.sim.twin",
        "nesytamp.sim.twin.Twin",
        "mujoco",
    ]


def test_importing_every_module_of_them_loads_neither_mujoco_nor_the_twin():
    modules = _modules()
    assert len(modules) > 30
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m)\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] == 'mujoco' or "
        f"m.startswith({FORBIDDEN[1:]!r})))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]", r.stdout
