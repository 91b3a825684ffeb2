"""The telemetry wrapper on the twin: it passes every call through unchanged (same results,
same physics, same noise as the bare backend), keeps 50 Hz samples of what the motions logged,
and round-trips through the sensor store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nesytamp.execution.backend import MotionStatus, RobotBackend, TcpPose
from nesytamp.execution.telemetry import TelemetryBackend, TelemetryRecord
from nesytamp.perception.store import SensorStore


def _twin():
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.twin import Twin

    return Twin.create(seed=5, disturbance=preset("nominal"))


def _program(backend: RobotBackend, task) -> list:
    """A fixed command sequence: free moves to above the task's screw (its coarse pose), a
    guarded descent onto it, a spindle turn, a wrench reading and a frame."""
    x, y, z, _ = task.coarse_pose
    above = TcpPose(x, y, z + 0.03)
    out = [backend.move_tcp(above.offset(dz=0.05), speed_m_s=0.2)]
    out.append(backend.move_tcp(above, speed_m_s=0.05))
    out.append(backend.guarded_move(above.offset(dz=-0.05), force_threshold_n=5.0, speed_m_s=0.02))
    out.append(backend.rotate_spindle(0.5, speed_rad_s=2.0, torque_limit_nm=2.0))
    out.append(backend.read_wrench())
    out.append(backend.capture_rgbd().rgb)
    out.append(backend.time_s())
    return out


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    if hasattr(a, "wrench_log"):
        return (
            a.status == b.status
            and np.array_equal(a.wrench_log, b.wrench_log)
            and np.array_equal(a.tcp_log, b.tcp_log)
            and a.duration_s == b.duration_s
        )
    return a == b


def test_wrapping_changes_nothing_the_robot_does() -> None:
    bare, wrapped = _twin(), _twin()
    try:
        task = bare.new_task(0)
        assert wrapped.new_task(0) == task
        telemetry = TelemetryBackend(wrapped.task_backend)
        a, b = _program(bare.task_backend, task), _program(telemetry, task)
        assert all(_same(x, y) for x, y in zip(a, b, strict=True))
        assert isinstance(telemetry, RobotBackend)
    finally:
        bare.close()
        wrapped.close()


def test_samples_at_50_hz_calls_and_steps(tmp_path: Path) -> None:
    twin = _twin()
    try:
        task = twin.new_task(0)
        telemetry = TelemetryBackend(twin.task_backend)
        telemetry.begin()
        telemetry.mark_step_start()
        results = _program(telemetry, task)
        telemetry.mark_step_end()
        rec = telemetry.record()
    finally:
        twin.close()
    span = results[-1] - rec.start_s
    assert rec.t[-1] <= span + 1e-6 and np.all(np.diff(rec.t) >= 0)
    moving = sum(r.duration_s for r in results[:4])
    # about 50 samples per second of motion, plus the one wrench reading
    assert rec.t.shape[0] == pytest.approx(50 * moving + 1, rel=0.05)
    names = [n.split(":")[0] for n in rec.call_names]
    assert names == [
        "move_tcp", "move_tcp", "guarded_move", "rotate_spindle", "read_wrench", "capture_rgbd"
    ]  # fmt: skip
    assert rec.call_names[2] == f"guarded_move:{MotionStatus.CONTACT}"
    assert rec.steps.shape == (1, 2) and rec.steps[0, 0] == 0.0
    assert rec.steps[0, 1] == pytest.approx(span, abs=1e-5)
    # the guarded descent pressed on the head: its samples show the contact force
    g0, g1 = rec.calls[2]
    during = (rec.t > g0) & (rec.t <= g1 + 1e-6)
    assert during.any() and np.abs(rec.wrench[during, 2]).max() > 1.0
    # the wrench reading is kept as read, to its step (0.01 N, 0.1 mN·m)
    np.testing.assert_allclose(rec.wrench[-1], results[4], rtol=0, atol=5e-3 + 1e-9)
    np.testing.assert_allclose(rec.wrench[-1, 3:], results[4][3:], rtol=0, atol=5e-5 + 1e-9)
    with SensorStore(tmp_path / "s.sqlite") as store:
        ref = store.put_record(rec, task_id="task00000")
        got = store.get(ref)
    back = TelemetryRecord.from_arrays(got.arrays, got.meta)
    assert back.call_names == rec.call_names and back.start_s == rec.start_s
    for name in ("t", "tcp", "wrench", "calls", "steps"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))


def test_begin_starts_a_new_record_and_bad_use_is_refused() -> None:
    twin = _twin()
    try:
        twin.new_task(0)
        telemetry = TelemetryBackend(twin.task_backend)
        telemetry.move_tcp(telemetry.tcp_pose().offset(dz=-0.01))
        assert telemetry.record().t.shape[0] > 0
        telemetry.begin()
        assert telemetry.record().t.shape[0] == 0
        with pytest.raises(RuntimeError, match="no step started"):
            telemetry.mark_step_end()
        with pytest.raises(ValueError):  # the wrapped backend's refusal, unchanged
            telemetry.move_tcp(TcpPose(float("nan"), 0.0, 0.3))
        assert telemetry.record().call_names == ()  # a refused call is not kept
    finally:
        twin.close()
    with pytest.raises(ValueError, match="rate_hz"):
        TelemetryBackend(twin.task_backend, rate_hz=0)
    with pytest.raises(ValueError, match="NaN"):
        TelemetryRecord(0.0, [float("nan")], [[0, 0, 0, 0]], np.zeros((1, 6)), [], (), [])
    with pytest.raises(ValueError, match="rows for"):
        TelemetryRecord(0.0, [0.0, 1.0], [[0, 0, 0, 0]], np.zeros((1, 6)), [], (), [])


def test_the_wrapped_twin_still_honours_the_backend_contract() -> None:
    """The telemetry wrapper is a RobotBackend like the one it wraps: `nesytamp check-backend`'s
    checks pass on it (capabilities and fault injection reach the twin through it)."""
    from nesytamp.conformance.checks import CHECKS, run_checks
    from nesytamp.conformance.options import CheckOptions, Workspace, parse_fixture
    from nesytamp.conformance.result import Verdict
    from nesytamp.sim import conformance as twin_conformance

    options = CheckOptions(
        allow_motion=True,
        workspace=Workspace.parse(twin_conformance.WORKSPACE),
        fixture=parse_fixture(twin_conformance.FIXTURE),
    )
    report = run_checks(lambda: TelemetryBackend(twin_conformance.twin_backend()), options)
    verdicts = {r.name: (r.verdict, r.reason) for r in report.results}
    assert all(v is Verdict.PASSED for v, _ in verdicts.values()), verdicts
    assert len(verdicts) == len(CHECKS)


def test_a_record_stored_with_first_differences_of_everything_stays_readable() -> None:
    # Telemetry stored before ``DIFFERENCES`` took first differences of every column and said
    # nothing about it in its meta.
    from nesytamp.execution import telemetry as tm

    t = np.arange(200) * 0.02
    tcp = np.stack([0.5 + 0.1 * np.sin(t), 0.1 * t, 0.3 - 0.01 * t, 0.2 + 0 * t], axis=1)
    rec = TelemetryRecord(
        3.5, t, tcp, np.random.default_rng(0).normal(0, 0.2, (200, 6)), [[0, 4]], ("m:ok",), []
    )
    arrays, meta = rec.to_arrays()
    assert meta["differences"]["tcp"] == 2
    old = {f"{k}_steps": tm._pack(getattr(rec, k), tm.QUANTA[k], 1) for k in tm.DIFFERENCES}
    old_meta = {k: v for k, v in meta.items() if k != "differences"}
    for back in (
        TelemetryRecord.from_arrays(arrays, meta),
        TelemetryRecord.from_arrays(old, old_meta),
    ):
        for name in ("t", "tcp", "wrench", "calls", "steps"):
            np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
    with pytest.raises(ValueError, match="integer range"):
        TelemetryRecord(0.0, [0.0], [[1e12, 0, 0, 0]], np.zeros((1, 6)), [], (), [])
