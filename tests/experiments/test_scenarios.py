from __future__ import annotations

from pathlib import Path

import pytest

from nesytamp.errors import UnknownNameError
from nesytamp.experiments.closed_loop import RunConfig
from nesytamp.experiments.scenarios import (
    ScenarioError,
    load_scenario,
    packaged_scenarios,
    scenario_names,
)
from nesytamp.sim.disturbances import PRESETS, DisturbanceConfig, DisturbanceConfigError


def test_every_preset_resolves_by_name_to_its_config():
    for name, cfg in PRESETS.items():
        s = load_scenario(name)
        assert s.name == name and s.disturbance == cfg and dict(s.run) == {}
        assert s.source == f"preset:{name}"
        assert s.run_disturbance is None  # RunConfig builds a preset from its name


def test_packaged_scenarios_load_and_do_not_shadow_presets():
    files = packaged_scenarios()
    assert {"camera_early", "smoke", "worn_tool_fast", "harsh_lighting"} <= set(files)
    assert not set(files) & set(PRESETS)
    for name in files:
        s = load_scenario(name)
        assert s.name == name and s.description
        assert s.run_disturbance == s.disturbance
    assert scenario_names()[: len(PRESETS)] == sorted(PRESETS)


def test_a_file_overrides_its_base_preset_and_carries_run_options(tmp_path: Path):
    f = tmp_path / "mine.toml"
    f.write_text(
        'description = "d"\nbase = "camera"\n'
        "[disturbance]\ncamera_shift_mm = 5\nlight_switch_intensity = [0.5, 2]\n"
        '[run]\nmax_tasks = 7\nmode = "improved"\nlearning = false\n'
    )
    s = load_scenario(str(f))
    assert s.name == "mine" and s.source == str(f)
    assert s.disturbance.camera_shift_mm == 5.0 and isinstance(s.disturbance.camera_shift_mm, float)
    assert s.disturbance.light_switch_intensity == (0.5, 2.0)
    assert s.disturbance.camera_onset_task == PRESETS["camera"].camera_onset_task  # from base
    assert dict(s.run) == {"max_tasks": 7, "mode": "improved", "learning": False}


def test_a_file_fixes_the_events_switch_tasks_and_directions(tmp_path: Path):
    f = tmp_path / "events.toml"
    f.write_text(
        'base = "lighting"\n[disturbance]\nlight_switch_prob = 0.0\n'
        "light_switch_tasks = [10, 40]\nlight_schedule_seed = 3\n"
        "camera_shift_direction = [1, 0, 0]\ncamera_rotation_axis = [0, 1, 0]\n"
        "tool_wear_direction = [0, 1]\n"
    )
    d = load_scenario(str(f)).disturbance
    assert d.light_switch_tasks == (10, 40) and d.light_schedule_seed == 3
    assert d.camera_shift_direction == (1.0, 0.0, 0.0) and d.camera_rotation_axis == (0.0, 1.0, 0.0)
    assert d.tool_wear_direction == (0.0, 1.0)


@pytest.mark.parametrize(
    ("text", "key", "problem"),
    [
        ("colour = 1", "colour", "unknown key"),
        ("[disturbance]\ncamera_shft_mm = 3", "disturbance.camera_shft_mm", "unknown key"),
        ('[disturbance]\ncamera_shift_mm = "3"', "disturbance.camera_shift_mm", "must be a number"),
        ("[disturbance]\nhex_angles_per_task = 1", "disturbance.hex_angles_per_task", "boolean"),
        ("[disturbance]\ncamera_onset_task = 2.5", "disturbance.camera_onset_task", "integer"),
        ("[disturbance]\nlight_switch_intensity = [1]", "disturbance.light_switch_intensity",
         "array of 2"),
        ("[disturbance]\nlight_switch_prob = 1.5", "disturbance.light_switch_prob", "out of range"),
        ("[disturbance]\ncoarse_sigma_mm = -1", "disturbance.coarse_sigma_mm", "out of range"),
        ("[disturbance]\ntool_wear_mm_per_task = 0.1", "disturbance.tool_wear_mm_per_task",
         "out of range"),
        ("[disturbance]\nlight_switch_tasks = [3.5]", "disturbance.light_switch_tasks",
         "array of integers"),
        ("[disturbance]\nlight_switch_tasks = [9, 4]", "disturbance.light_switch_tasks",
         "out of range"),
        ("[disturbance]\ncamera_rotation_axis = [0, 0, 0]", "disturbance.camera_rotation_axis",
         "out of range"),
        ("[disturbance]\ntool_wear_direction = [1, 0, 0]", "disturbance.tool_wear_direction",
         "array of 2"),
        ("[run]\nmax_tasks = 0", "run.max_tasks", "invalid"),
        ('[run]\nmode = "fancy"', "run.mode", "unknown learning mode"),
        ('[run]\nsensing = "sonar"', "run.sensing", "unknown sensing variant"),
        ("[run]\nlearning = 1", "run.learning", "boolean"),
        ('[run]\nscenario = "x"', "run.scenario", "set by the scenario file"),
        ("[run]\nspeed = 3", "run.speed", "unknown key"),
        ('base = "bogus"', "base", "unknown preset"),
        ("name = 3", "name", "must be a string"),
        ("disturbance = 3", "disturbance", "must be a table"),
        ("[disturbance\n", None, "invalid TOML"),
    ],
)  # fmt: skip
def test_a_bad_file_names_file_key_and_problem(tmp_path: Path, text, key, problem):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(f))
    err = info.value
    assert isinstance(err, DisturbanceConfigError)  # the disturbance config's own error type
    assert err.file == str(f) and err.key == key and problem in str(err)
    assert str(err).startswith(f"{f}: ")


def test_unknown_name_and_missing_file_are_scenario_errors(tmp_path: Path):
    with pytest.raises(UnknownNameError, match=r"unknown scenario 'nope'.*known:.*camera_early"):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(str(tmp_path / "absent.toml"))


def test_file_scenario_runs_with_its_resolved_disturbance():
    s = load_scenario("camera_early")
    cfg = RunConfig(scenario=s.name, disturbance=s.disturbance)
    assert cfg.disturbance_config() == s.disturbance != DisturbanceConfig()
    assert cfg.disturbance_config().camera_onset_task == 20
