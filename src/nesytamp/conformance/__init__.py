"""Conformance of a robot backend to ``nesytamp.execution.backend.RobotBackend``, in the manner
of Gymnasium's ``check_env``: ``nesytamp check-backend MODULE:FACTORY`` (docs/backends.md).

``checks.py`` holds the checks as data (``CHECKS``: name, contract clause, whether it moves,
the function) and ``run_checks``; ``sensing.py`` the checks that command no motion,
``motion.py`` those that do, ``determinism.py`` the determinism check; ``options.py`` the
safety options (dry run by default, workspace, fixture, speeds); ``factory.py`` loads the
factory; ``result.py`` the typed results. Nothing here imports MuJoCo or ``nesytamp.sim``.
"""

from __future__ import annotations

from nesytamp.conformance.checks import CHECKS, Check, run_checks
from nesytamp.conformance.factory import BackendLoadError, load_factory
from nesytamp.conformance.options import (
    CheckOptions,
    ConformanceOptionError,
    Workspace,
    parse_fixture,
)
from nesytamp.conformance.result import CheckResult, ConformanceReport, Verdict

__all__ = [
    "CHECKS",
    "BackendLoadError",
    "Check",
    "CheckOptions",
    "CheckResult",
    "ConformanceOptionError",
    "ConformanceReport",
    "Verdict",
    "Workspace",
    "load_factory",
    "parse_fixture",
    "run_checks",
]
