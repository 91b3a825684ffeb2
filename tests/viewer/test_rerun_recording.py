"""A task written as a Rerun recording (`nesytamp task --rerun`, `nesytamp report --rerun`),
read back with Rerun's own tools (`rerun rrd verify`, the SDK's chunk reader) and compared,
entity by entity and value by value, with the run's trace, telemetry, stored frames and truth.

Rerun runs with a temporary HOME whose analytics are disabled; nothing spawns a viewer."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from nesytamp.cli import app
from nesytamp.perception.store import RecordDroppedError, SensorStore
from nesytamp.viewer.rerun_log import write_task_recording
from nesytamp.viewer.rrd import read_recording, rerun_cli, verify_recording
from nesytamp.viewer.task_view import ViewError, load_task_view

TASK = 1  # camera_up task 1: vision's estimate is off, force cross-validates, one replan


@pytest.fixture(scope="module")
def rerun_home(tmp_path_factory: pytest.TempPathFactory) -> Path:
    home = tmp_path_factory.mktemp("home")
    mp = pytest.MonkeyPatch()
    mp.setenv("HOME", str(home))
    subprocess.run([rerun_cli(), "analytics", "disable"], check=True, capture_output=True)
    yield home
    mp.undo()


@pytest.fixture(scope="module")
def worked(pretrained: Path, rerun_home: Path, tmp_path_factory: pytest.TempPathFactory):
    """`nesytamp task --rerun` on the worked case's scenario: (run dir, recording path)."""
    base = tmp_path_factory.mktemp("task")
    rrd = base / "task.rrd"
    args = ["task", "--index", str(TASK), "--pretrained", str(pretrained)]
    r = CliRunner().invoke(app, [*args, "--out", str(base / "run"), "--rerun", str(rrd)])
    assert r.exit_code == 0, r.output
    assert "rerun recording:" in r.output
    return base / "run", rrd


def test_analytics_are_off(rerun_home: Path) -> None:
    config = json.loads((rerun_home / ".config" / "rerun" / "analytics.json").read_text())
    assert config["analytics_enabled"] is False


def test_recording_verifies(worked) -> None:
    _, rrd = worked
    assert "verified without error" in verify_recording(rrd)


def test_entities_and_archetypes(worked) -> None:
    run, rrd = worked
    data = read_recording(rrd)
    view = load_task_view(run, TASK)
    perceived = {v.name for s in view.trace.steps for v in s.preconditions.values() if v.input_ref}
    expected = {
        "camera/rgb": "Image",
        "camera/depth": "DepthImage",
        "telemetry/wrench": "Scalars",
        "telemetry/tcp": "Scalars",
        "world/tcp": "Transform3D",
        "world/estimates/vision": "Points3D",
        "world/estimates/force": "Points3D",
        "grading/oracle_pose": "Points3D",
        "events": "TextLog",
        "events/replans": "Scalars",
        **{f"predicates/{n}/p_true": "Scalars" for n in perceived},
        **{f"grading/predicates/{n}": "Scalars" for n in perceived},
    }
    for entity, archetype in expected.items():
        assert entity in data, f"{entity} missing; recording has {sorted(data)}"
        assert archetype in data[entity].archetypes, (entity, data[entity].archetypes)
    names = data["telemetry/wrench"].static["SeriesLines:names"]
    assert names == ["Fx", "Fy", "Fz", "Tx", "Ty", "Tz"]


def test_telemetry_values(worked) -> None:
    run, rrd = worked
    data = read_recording(rrd)
    tel = load_task_view(run, TASK).telemetry
    assert tel.t.shape[0] > 200  # a task is many seconds of robot time at 50 Hz
    wrench = data["telemetry/wrench"]
    assert wrench.rows == tel.t.shape[0]
    np.testing.assert_allclose(wrench.times, tel.t, atol=1e-6)
    np.testing.assert_array_equal(np.array(wrench.columns["Scalars:scalars"]), tel.wrench)
    tcp = data["world/tcp"]
    translation = np.array([row[0] for row in tcp.columns["Transform3D:translation"]])
    np.testing.assert_allclose(translation, tel.tcp[:, :3], atol=1e-7)  # Rerun keeps float32
    yaw = np.array([row[0]["angle"] for row in tcp.columns["Transform3D:rotation_axis_angle"]])
    np.testing.assert_allclose(yaw, tel.tcp[:, 3], atol=1e-6)
    # 50 Hz while the robot moves: most sample gaps are 20 ms
    gaps = np.diff(tel.t)
    assert np.median(gaps) == pytest.approx(0.02, abs=0.002)


def test_frames_are_the_stored_captures(worked) -> None:
    run, rrd = worked
    data = read_recording(rrd)
    view = load_task_view(run, TASK)
    assert len(view.frames) >= 2
    rgb, depth = data["camera/rgb"], data["camera/depth"]
    assert rgb.rows == depth.rows == len(view.frames)
    for k, f in enumerate(view.frames):
        assert rgb.times[k] == pytest.approx(view.since_start(f.capture.frame.stamp_s), abs=1e-6)
        img = np.asarray(f.capture.frame.rgb)
        assert bytes(rgb.columns["Image:buffer"][k][0]) == img.tobytes()
        fmt = depth.columns["DepthImage:format"][k][0]
        assert (fmt["height"], fmt["width"]) == img.shape[:2]
        got = np.frombuffer(bytes(depth.columns["DepthImage:buffer"][k][0]), dtype=np.float32)
        np.testing.assert_array_equal(got.reshape(img.shape[:2]), f.capture.frame.depth)


def test_predicates_estimates_and_grading(worked) -> None:
    run, rrd = worked
    data = read_recording(rrd)
    view = load_task_view(run, TASK)
    steps = view.telemetry.steps
    # every perceived value, once, at the time of its check, with its confidence
    seen: set[tuple[str, str]] = set()
    want: dict[str, list[tuple[float, float, float]]] = {}
    for k, s in enumerate(view.trace.steps):
        groups = [(steps[k, 0], s.preconditions)]
        if s.effect_check is not None:
            groups.append((steps[k, 1], s.effect_check.observed))
        for t, values in groups:
            for v in values.values():
                if v.input_ref and (v.input_ref, v.name) not in seen:
                    seen.add((v.input_ref, v.name))
                    truth = view.truth.predicates[(v.input_ref, v.name)]
                    want.setdefault(v.name, []).append((float(t), v.p_true, float(truth)))
    assert "socketed" in want and "target_aim" in want
    for name, rows in want.items():
        p = data[f"predicates/{name}/p_true"]
        np.testing.assert_allclose(p.times, [r[0] for r in rows], atol=1e-6)
        assert [c[0] for c in p.columns["Scalars:scalars"]] == pytest.approx([r[1] for r in rows])
        g = data[f"grading/predicates/{name}"]
        assert [c[0] for c in g.columns["Scalars:scalars"]] == [r[2] for r in rows]
    # pose estimates and the oracle's pose for the same inputs
    estimates = [e for s in view.trace.steps if s.outcome for e in s.outcome.all_estimates()]
    for modality in ("vision", "force"):
        ours = [e for e in estimates if str(e.modality) == modality]
        got = data[f"world/estimates/{modality}"].columns["Points3D:positions"]
        np.testing.assert_allclose([g[0] for g in got], [e.pose[:3] for e in ours], atol=1e-6)
    oracle = data["grading/oracle_pose"].columns["Points3D:positions"]
    truth = [view.truth.poses[e.input_ref][:3] for e in estimates]
    np.testing.assert_allclose([o[0] for o in oracle], truth, atol=1e-6)


def test_events_mark_plans_and_the_replan(worked) -> None:
    run, rrd = worked
    data = read_recording(rrd)
    trace = load_task_view(run, TASK).trace
    assert trace.replans == 1
    events = data["events"]
    texts = [c[0] for c in events.columns["TextLog:text"]]
    levels = [c[0] for c in events.columns["TextLog:level"]]
    assert texts[0] == "plan 0: " + " → ".join(trace.plans[0])
    assert "replan 1: " + " → ".join(trace.plans[1]) in texts
    assert texts[-1] == f"task success with n={trace.replans}"
    assert any("MISMATCH" in t or "NOT RUN" in t for t in texts)
    assert levels.count("WARN") >= 2  # the failed step and the replan
    assert len(texts) == 1 + 2 * len(trace.steps) + trace.replans + 1
    replans = [c[0] for c in data["events/replans"].columns["Scalars:scalars"]]
    assert replans == [0.0, 1.0]
    assert np.all(np.diff(events.times) >= 0)


def test_same_task_same_contents(worked, tmp_path: Path) -> None:
    run, rrd = worked
    again = write_task_recording(load_task_view(run, TASK), tmp_path / "again.rrd")
    a, b = read_recording(rrd), read_recording(again.path)
    assert sorted(a) == sorted(b)
    for entity in a:
        assert a[entity].columns == b[entity].columns, entity
        np.testing.assert_array_equal(a[entity].times, b[entity].times)


def test_report_links_recordings(worked) -> None:
    run, _ = worked
    r = CliRunner().invoke(
        app, ["report", str(run), "--no-episode", "--rerun-task", str(TASK), "--rerun-task", "7"]
    )
    assert r.exit_code == 0, r.output
    md = (run / "report.md").read_text()
    rel = f"report_assets/task{TASK:05d}.rrd"
    assert f"]({rel})" in md
    assert f'href="{rel}"' in (run / "report.html").read_text()
    assert "Task 7: no recording:" in md and "no task 7" in md
    verify_recording(run / rel)


def test_dropped_records_give_the_policy_error(worked, tmp_path: Path) -> None:
    import shutil

    run, _ = worked
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    with SensorStore(copy / "sensors.sqlite") as store:
        assert store.drop_task_records(TASK + 1, keep=(), policy="keep 0 tasks (test)") > 0
    with pytest.raises(RecordDroppedError, match=r"retention policy: keep 0 tasks \(test\)"):
        load_task_view(copy, TASK)


def test_unknown_task_and_a_run_without_telemetry(worked, tmp_path: Path) -> None:
    import shutil

    run, _ = worked
    with pytest.raises(ViewError, match="no task 99"):
        load_task_view(run, 99)
    copy = tmp_path / "old"
    shutil.copytree(run, copy)
    rows = [json.loads(x) for x in (copy / "tasks.jsonl").read_text().splitlines()]
    for row in rows:
        row.pop("telemetry")
    (copy / "tasks.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(ViewError, match="no telemetry record"):
        load_task_view(copy, TASK)
