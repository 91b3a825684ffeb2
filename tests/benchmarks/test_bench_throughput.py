"""bench_throughput's profile reading: samples filed under the area of their innermost package
frame, loop samples only; a version that cannot run is named."""

import sys
from pathlib import Path

import pytest
from benchmarks.bench_throughput import (
    OTHER,
    VERSIONS,
    ThroughputError,
    _physics_paragraph,
    area_of,
    format_section,
    physics,
    profile_areas,
    run_side_by_side,
)

LOOP = "<module> (<string>:11);ClosedLoopRun.run (/x/src/nesytamp/experiments/closed_loop.py:400)"


def test_area_of_takes_the_first_matching_prefix() -> None:
    assert area_of("sim/scene.py") == "physics (Scene.step, pack mechanics)"
    assert area_of("sim/twin.py") == "rest of the twin (backend, disturbances, oracles)"
    assert area_of("perception/array_codec.py") == "sensor store, encoding"
    assert area_of("perception/registry.py") == "learning: backward flow, buffer, registry"
    assert area_of("console.py") == OTHER


def test_profile_areas_files_a_sample_under_its_innermost_package_frame() -> None:
    raw = "\n".join(
        [
            # mj_step is C: the innermost package frame is Scene.step's.
            f"{LOOP};Scene.step (/x/src/nesytamp/sim/scene.py:300);mj_step (mujoco.py:1) 7",
            # torch below the perception model: perception's.
            f"{LOOP};RGBDNet.forward (/x/src/nesytamp/perception/models.py:50);"
            "forward (torch/nn/modules/conv.py:2) 3",
            f"{LOOP};CellController._tick (/x/src/nesytamp/sim/controller.py:240) 2",
            # A model's forward pass inside a fine-tune, in the update's own thread: the
            # update's, not inference.
            "_bootstrap (threading.py:995);"
            "ContinualUpdater._run (/x/src/nesytamp/learning/training/updater.py:80);"
            "finetune (/x/src/nesytamp/perception/training.py:120);"
            "RGBDNet.forward (/x/src/nesytamp/perception/models.py:50) 4",
            # Outside the loop (imports, the model install): not counted.
            "<module> (<string>:3);install_shipped (/x/src/nesytamp/perception/shipped.py:9) 50",
            "",
        ]
    )
    areas, total = profile_areas(raw)
    assert total == 16
    assert areas == {
        "physics (Scene.step, pack mechanics)": 7,
        "perception: features, inference": 3,
        "controller, IK, F/T model": 2,
        "model updates (fine-tune, register)": 4,
    }


def _run(wall: float, sim: float) -> dict:
    return {
        "mujoco": "4.2.0",
        "torch": "2.13.0+cpu",
        "tasks": 80,
        "wall_s": wall,
        "cpu_s": wall * 0.9,
        "sim_s": sim,
        "replans": 200,
        "success": 64,
    }


def test_format_section_gives_the_ratio_per_round_and_the_areas() -> None:
    result = {
        "baseline": [_run(160.0, 4000.0), _run(170.0, 4000.0)],
        "current": [_run(80.0, 4000.0), _run(85.0, 4000.0)],
        "load": [2.0, 2.1],
        "profile": {
            "baseline": {
                "areas": {"planning": 100},
                "samples": 100,
                "wall_s": 1.0,
                "sim_s": 10.0,
            },
            "current": {"areas": {"planning": 50}, "samples": 50, "wall_s": 1.0, "sim_s": 10.0},
        },
    }
    text = format_section(result, baseline="HEAD")
    assert "**2.00x** (rounds: 2.00x, 2.00x" in text
    assert "robot time per task +0.0 %" in text
    assert "| planning | 100.00 | 50.00 | -50.00 |" in text
    assert "| MuJoCo 4.2.0, torch 2.13.0+cpu | 80 |" in text


def test_a_version_that_cannot_run_is_named(tmp_path) -> None:
    missing = tmp_path / "no-such-checkout" / "src"  # nothing to import nesytamp from
    with pytest.raises(ThroughputError, match="no-such-checkout"):
        run_side_by_side({"baseline": missing, "current": missing}, tasks=1)


def test_the_physics_check_runs_each_version_and_finds_one_version_equal_to_itself() -> None:
    src = Path(__file__).resolve().parents[2] / "src"
    rows = physics({"baseline": src, "current": src}, {n: Path(sys.executable) for n in VERSIONS})
    assert [r["removed"] for r in rows["baseline"]] == [True] * len(rows["baseline"])

    def no_cpu(r: dict) -> dict:  # the one figure that differs between two runs
        return {k: v for k, v in r.items() if k != "cpu_s"}

    assert [no_cpu(r) for r in rows["baseline"]] == [no_cpu(r) for r in rows["current"]]
    text = _physics_paragraph(rows["baseline"], rows["current"])
    assert "the same outcome for every screw: yes" in text
    assert "median ratio 1.0000 (within 5%: yes)" in text
    assert "|ratio - 1| 0.0000 (within 10%: yes)" in text


def test_the_physics_paragraph_says_when_a_version_changed_the_physics() -> None:
    base = [{"removed": True, "peaks": {"touch": 10.0, "unscrew": 1.0, "approach": 2.0}}] * 4
    softer = [{"removed": True, "peaks": {"touch": 10.1, "unscrew": 0.8, "approach": 9.0}}] * 4
    text = _physics_paragraph(base, softer)
    assert "the same outcome for every screw: yes" in text
    assert "|ratio - 1| 0.2000 (within 10%: no)" in text  # approach is not a contact step
    stuck = [{"removed": False, "peaks": base[0]["peaks"]}, *base[1:]]
    assert "the same outcome for every screw: no" in _physics_paragraph(base, stuck)
