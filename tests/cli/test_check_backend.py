"""`nesytamp check-backend` through typer's CliRunner, on the real twin: exit codes, the dry
run by default, a missing fixture reported as skipped, bad arguments named with exit code 2."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from nesytamp.cli import app
from nesytamp.conformance import CHECKS
from nesytamp.sim.conformance import COMMAND, FACTORY, WORKSPACE

runner = CliRunner()
MOTION = ["--allow-motion", "--workspace", WORKSPACE]


def _verdicts(output: str) -> dict[str, str]:
    out = {}
    for line in output.splitlines():
        verdict, _, rest = line.partition(" ")
        name = rest.strip().partition(":")[0]
        if verdict in ("passed", "FAILED", "skipped") and name:
            out[name] = verdict
    return out


def test_the_documented_command_passes_every_check():
    args = COMMAND.split()[1:]  # without the program name
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert _verdicts(result.output) == {c.name: "passed" for c in CHECKS}
    assert f"{len(CHECKS)} passed, 0 failed, 0 skipped" in result.output


def test_the_default_is_a_dry_run_that_skips_every_motion_check():
    result = runner.invoke(app, ["check-backend", FACTORY])
    assert result.exit_code == 0, result.output
    verdicts = _verdicts(result.output)
    for check in CHECKS:
        assert verdicts[check.name] == ("skipped" if check.motion else "passed"), check.name
    assert "dry run: it moves the robot (--allow-motion)" in result.output


def test_without_a_fixture_the_contact_check_says_skipped():
    result = runner.invoke(app, ["check-backend", FACTORY, *MOTION])
    assert result.exit_code == 0, result.output
    assert _verdicts(result.output)["guarded_contact"] == "skipped"
    assert "no --fixture x,y,z declared" in result.output


def test_a_failed_check_exits_1_and_says_why():
    result = runner.invoke(
        app, ["check-backend", "tests.conformance.broken:millimetre_tcp", *MOTION]
    )
    assert result.exit_code == 1, result.output
    assert _verdicts(result.output)["frames_units"] == "FAILED"
    assert "millimetres instead of metres?" in result.output
    assert "1 failed" in result.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["no_such_module_xyz:make"], "cannot import module 'no_such_module_xyz'"),
        (["tests.conformance.broken:not_a_backend"], "not a RobotBackend (missing: capabilities"),
        ([FACTORY, "--backend-arg", "seed"], "--backend-arg 'seed' is not KEY=VALUE"),
        ([FACTORY, "--backend-arg", "colour=red"], "raised TypeError"),
        ([FACTORY, "--allow-motion"], "--allow-motion needs --workspace"),
        ([FACTORY, "--workspace", "1,2,3"], "--workspace takes 6 finite numbers"),
        ([FACTORY, *MOTION, "--fixture", "0.55,0,0.062"], "lies outside --workspace"),
        ([FACTORY, "--speed", "0.3"], "at most 0.1 m/s"),
    ],
)
def test_bad_arguments_exit_2_with_the_cause(args, message):
    result = runner.invoke(app, ["check-backend", *args])
    assert result.exit_code == 2, result.output
    assert message in result.output


def test_a_cells_own_module_in_the_working_directory_is_found(tmp_path, monkeypatch):
    (tmp_path / "my_cell_backend.py").write_text(
        "from nesytamp.sim.conformance import twin_backend\n\n\n"
        "def connect(seed='0'):\n    return twin_backend(seed)\n"
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.path", [p for p in __import__("sys").path if p not in ("", ".")])
    result = runner.invoke(
        app, ["check-backend", "my_cell_backend:connect", "--backend-arg", "seed=1"]
    )
    assert result.exit_code == 0, result.output
    assert "0 failed" in result.output
