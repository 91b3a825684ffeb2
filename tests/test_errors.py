"""One error base: every exception nesytamp defines derives from ``NesytampError``, and every
registry refuses an unknown name with ``UnknownNameError`` listing what exists."""

from __future__ import annotations

import importlib
import inspect
import os
import pkgutil

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

import nesytamp
from nesytamp.errors import NesytampError, UnknownNameError


def _modules() -> list[str]:
    return [m.name for m in pkgutil.walk_packages(nesytamp.__path__, "nesytamp.")]


def test_every_exception_the_package_defines_derives_from_the_base():
    defined = []
    for name in _modules():
        module = importlib.import_module(name)
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, BaseException) and obj.__module__ == name:
                defined.append(obj)
    assert len(defined) >= 30  # the scan sees the package's errors
    strays = sorted(
        f"{c.__module__}.{c.__qualname__}" for c in defined if not issubclass(c, NesytampError)
    )
    assert not strays, f"exceptions outside NesytampError: {strays}"


def _lookups():
    from nesytamp.domain import load_domain
    from nesytamp.experiments.ablations import ablation
    from nesytamp.experiments.modes import learning_mode
    from nesytamp.experiments.scenarios import load_scenario
    from nesytamp.experiments.sensing import sensing_variant
    from nesytamp.learning.backward import BackwardFlow
    from nesytamp.perception.specs import get_spec
    from nesytamp.perception.training import finetune_policy
    from nesytamp.planning.planner import UPPlanner
    from nesytamp.sim.disturbances import preset

    domain = load_domain()
    return {
        "ablation": lambda n: ablation(n),
        "scenario": lambda n: load_scenario(n),
        "sensing variant": lambda n: sensing_variant(n),
        "rule set": lambda n: BackwardFlow(domain, rules=n),
        "learning mode": lambda n: learning_mode(n),
        "perception model": lambda n: get_spec(n),
        "fine-tuning policy": lambda n: finetune_policy(n),
        "planning engine": lambda n: UPPlanner(domain, engine=n),
        "disturbance preset": lambda n: preset(n),
    }


@pytest.mark.parametrize("what", sorted(_lookups()))
def test_every_registry_refuses_an_unknown_name_with_one_error(what):
    with pytest.raises(UnknownNameError) as info:
        _lookups()[what]("no-such-name")
    err = info.value
    assert isinstance(err, KeyError) and isinstance(err, NesytampError)
    assert err.what == what and err.name == "no-such-name" and err.known
    assert str(err).startswith(f"unknown {what} 'no-such-name'; known: ")
