"""``nesytamp.conformance`` on the real twin: the twin passes every check (dry run and with
motion), each deliberately broken backend fails exactly its own check with the reason named,
the checker's motions stay inside the declared workspace, the options refuse unsafe runs."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from nesytamp.conformance import (
    CHECKS,
    BackendLoadError,
    CheckOptions,
    ConformanceOptionError,
    Verdict,
    Workspace,
    load_factory,
    parse_fixture,
    run_checks,
)
from nesytamp.execution.backend import BackendCapabilities, MotionResult
from nesytamp.sim import conformance as twin_conformance
from nesytamp.sim.backend import WorkspaceLimits
from nesytamp.sim.pack import PackLayout
from nesytamp.sim.twin import Twin
from tests.conformance.broken import BROKEN, Wrapper

WORKSPACE = Workspace.parse(twin_conformance.WORKSPACE)
FIXTURE = parse_fixture(twin_conformance.FIXTURE)
MOTION = CheckOptions(allow_motion=True, workspace=WORKSPACE, fixture=FIXTURE)
NAMES = {c.name for c in CHECKS}


def test_the_twin_passes_every_check_with_motion():
    report = run_checks(twin_conformance.twin_backend, MOTION)
    assert [r.verdict for r in report.results] == [Verdict.PASSED] * len(CHECKS), [
        r.line() for r in report.results
    ]
    assert report.ok and report.summary() == f"{len(CHECKS)} passed, 0 failed, 0 skipped"


def test_the_twin_passes_the_dry_run_and_nothing_moves():
    moved = []

    class Recorder(Wrapper):
        def move_tcp(self, *a, **k):
            moved.append("move_tcp")
            return self.inner.move_tcp(*a, **k)

        def guarded_move(self, *a, **k):
            moved.append("guarded_move")
            return self.inner.guarded_move(*a, **k)

        def rotate_spindle(self, *a, **k):
            moved.append("rotate_spindle")
            return self.inner.rotate_spindle(*a, **k)

    report = run_checks(lambda: Recorder(twin_conformance.twin_backend()))  # the default: dry
    assert report.ok, [r.line() for r in report.results]
    motion = {c.name for c in CHECKS if c.motion}
    assert report.named(Verdict.SKIPPED) == motion
    assert report.named(Verdict.PASSED) == NAMES - motion
    assert moved == []


@pytest.mark.parametrize("broken", list(BROKEN), ids=lambda cls: cls.__name__)
def test_a_broken_backend_fails_exactly_its_own_check(broken):
    expected, phrase = BROKEN[broken]
    report = run_checks(lambda: broken(twin_conformance.twin_backend()), MOTION)
    assert report.failed == {expected}, [r.line() for r in report.results]
    (result,) = [r for r in report.results if r.name == expected]
    assert phrase in result.reason, result.reason
    assert not report.ok


def test_the_checker_moves_only_inside_the_workspace():
    targets, logs = [], []

    class Recorder(Wrapper):
        def _record(self, method, target, *a, **k):
            out = getattr(self.inner, method)(target, *a, **k)
            if isinstance(out, MotionResult) and len(out.tcp_log):
                targets.append(target)
                logs.append(out.tcp_log)
            return out

        def move_tcp(self, target, *a, **k):
            return self._record("move_tcp", target, *a, **k)

        def guarded_move(self, target, *a, **k):
            return self._record("guarded_move", target, *a, **k)

    report = run_checks(lambda: Recorder(twin_conformance.twin_backend()), MOTION)
    assert report.ok, [r.line() for r in report.results]
    assert len(targets) >= 8  # every check that moves did
    assert all(WORKSPACE.contains(t) for t in targets)
    xyz = np.concatenate(logs)[:, :3]
    lo = np.array([WORKSPACE.x[0], WORKSPACE.y[0], WORKSPACE.z[0]])
    hi = np.array([WORKSPACE.x[1], WORKSPACE.y[1], WORKSPACE.z[1]])
    assert ((xyz >= lo - 1e-4) & (xyz <= hi + 1e-4)).all()


def test_without_a_fixture_the_contact_check_is_skipped_never_passed():
    report = run_checks(
        twin_conformance.twin_backend, CheckOptions(allow_motion=True, workspace=WORKSPACE)
    )
    (contact,) = [r for r in report.results if r.name == "guarded_contact"]
    assert contact.verdict is Verdict.SKIPPED and "--fixture" in contact.reason
    assert report.named(Verdict.PASSED) == NAMES - {"guarded_contact"}


def test_a_tcp_outside_the_workspace_skips_the_motion_checks():
    low = Workspace.parse("0.4,0.7,-0.2,0.2,0.07,0.2")
    away = CheckOptions(allow_motion=True, workspace=low, fixture=FIXTURE)
    report = run_checks(twin_conformance.twin_backend, away)  # home is at z = 0.28
    motion = {c.name for c in CHECKS if c.motion} | {"determinism"}
    assert report.named(Verdict.SKIPPED) == motion
    assert all("outside --workspace" in r.reason for r in report.results if r.name in motion)


def test_the_task_loops_view_declares_no_fault_injection_and_the_check_skips():
    twin = Twin.create(seed=0)
    try:
        view = twin.task_backend
        assert view.capabilities == BackendCapabilities(deterministic=True)
        assert twin.backend.capabilities.sensor_faults == {"camera", "force_torque"}
        report = run_checks(lambda: view)
        (faults,) = [r for r in report.results if r.name == "sensor_faults"]
        assert faults.verdict is Verdict.SKIPPED
    finally:
        twin.close()


def test_the_twins_check_values_lie_inside_its_own_workspace():
    own = WorkspaceLimits.around(PackLayout())
    for axis in ("x", "y", "z"):
        lo, hi = getattr(WORKSPACE, axis)
        olo, ohi = getattr(own, axis)
        assert olo <= lo < hi <= ohi, axis
    lay = PackLayout()
    x, y, z = FIXTURE
    assert z == lay.cover_top_z
    nearest = min(math.dist((x, y), lay.nominal_pose(s)[:2]) for s in lay.screw_ids)
    assert nearest > 0.05


def test_capabilities_refuse_unknown_sensors_and_non_bools():
    with pytest.raises(ValueError, match="unknown sensors \\['lidar'\\]"):
        BackendCapabilities(sensor_faults=frozenset({"lidar"}))
    with pytest.raises(ValueError, match="deterministic must be a bool"):
        BackendCapabilities(deterministic=1)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"allow_motion": True}, "--allow-motion needs --workspace"),
        (
            {"workspace": WORKSPACE, "fixture": (0.55, 0.0, 0.06)},
            "10 mm below the fixture",
        ),
        ({"workspace": WORKSPACE, "fixture": (0.55, 0.0, 0.39)}, "20 mm above the fixture"),
        ({"speed_m_s": 0.5}, "at most 0.1 m/s"),
        ({"speed_m_s": -0.01}, "speed_m_s must be > 0"),
    ],
)
def test_options_refuse_an_unsafe_run(kwargs, message):
    with pytest.raises(ConformanceOptionError, match=message):
        CheckOptions(**kwargs)


@pytest.mark.parametrize(
    ("text", "message"),
    [("0.4,0.7,-0.2,0.2,0.065", "6 finite numbers"), ("0.7,0.4,0,1,0,1", "min < max")],
)
def test_workspace_parsing_names_the_problem(text, message):
    with pytest.raises(ConformanceOptionError, match=message):
        Workspace.parse(text)
    with pytest.raises(ConformanceOptionError, match="--fixture takes 3"):
        parse_fixture("0.5,nan,0.1")


@pytest.mark.parametrize(
    ("spec", "args", "message"),
    [
        ("nesytamp.sim.conformance", (), "not MODULE:CALLABLE"),
        ("no_such_module_xyz:f", (), "cannot import module 'no_such_module_xyz'"),
        ("nesytamp.sim.conformance:nothing", (), "has no attribute 'nothing'"),
        ("nesytamp.sim.conformance:WORKSPACE", (), "is a str, not a callable"),
        ("nesytamp.sim.conformance:twin_backend", ("seed",), "not KEY=VALUE"),
        ("nesytamp.sim.conformance:twin_backend", ("seed=1", "seed=2"), "given twice"),
    ],
)
def test_a_factory_that_cannot_be_loaded_is_named(spec, args, message):
    with pytest.raises(BackendLoadError, match=message):
        load_factory(spec, args)


def test_a_factory_that_gives_no_backend_is_named():
    with pytest.raises(BackendLoadError, match="returned a object, not a RobotBackend"):
        run_checks(load_factory("tests.conformance.broken:not_a_backend"))
    with pytest.raises(BackendLoadError, match="raised ValueError"):
        run_checks(load_factory("nesytamp.sim.conformance:twin_backend", ["seed=minus one"]))
    with pytest.raises(BackendLoadError, match="raised TypeError"):
        run_checks(load_factory("nesytamp.sim.conformance:twin_backend", ["colour=red"]))


def test_backend_args_reach_the_factory_as_strings():
    report = run_checks(load_factory("nesytamp.sim.conformance:twin_backend", ["seed=3"]))
    assert report.ok


def test_docs_give_every_check_and_the_twins_command():
    text = (Path(__file__).resolve().parents[2] / "docs" / "backends.md").read_text()
    flat = " ".join(text.replace("\\\n", " ").split())
    assert twin_conformance.COMMAND.replace("nesytamp", ".venv/bin/nesytamp", 1) in flat
    assert [c.name for c in CHECKS] == re.findall(r"^\| `(\w+)` \|", text, flags=re.M)
