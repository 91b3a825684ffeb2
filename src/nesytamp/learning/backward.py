"""The backward learning flow: a finished task's ``Trace`` → corrected training ``Sample``s.

The flow runs after every task. What it may use is what the robot itself sensed and did (the
trace); the twin's oracles are never read here. Which corrections are drawn is decided by a
*rule set*, chosen by name, so improved rule sets slot in beside the paper's and are compared in
the same run:

- ``"paper"`` — exactly the rules of He et al. (``nesytamp.learning.rules.paper``);
- ``"geometric"``, ``"probabilistic"``, ``"improved"`` — the project's
  (``nesytamp.learning.rules``; docs/learning_rules.md).

Extension point: a rule set is any object with a ``name`` and ``process(trace) -> Corrections``
(the ``RuleSet`` protocol), built by a factory ``(domain, **options) -> RuleSet`` registered
under its name with ``register_rule_set``. ``process`` is called for *every* finished trace, so
a rule set that learns from all tasks (e.g. per-primitive success rates) sees the failed ones
too; it alone decides which traces yield samples. Each rule reports a ``RuleDecision`` — what it
decided and why — so reports can count labels per rule and labels a rule withheld.
"""

from __future__ import annotations

import enum
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

from nesytamp.domain import Domain
from nesytamp.errors import UnknownNameError
from nesytamp.learning.samples import Sample, check_label, model_kinds
from nesytamp.trace import Trace


class Verdict(enum.StrEnum):
    """What one rule decided for one trace."""

    LABELLED = "labelled"  # it produced samples
    WITHHELD = "withheld"  # it could have labelled but chose not to (e.g. too uncertain)
    NOT_APPLICABLE = "not_applicable"  # its conditions did not hold (task failed, n = 0, ...)


@dataclass(frozen=True)
class RuleDecision:
    """One rule's decision on one trace: the verdict, why, the step it looked at (if any), how
    many samples it produced, and rule-specific ``details`` (e.g. the confidences compared)."""

    rule: str
    verdict: Verdict
    reason: str
    step_index: int | None = None
    n_samples: int = 0
    details: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.verdict is Verdict.LABELLED) != (self.n_samples > 0):
            raise ValueError(
                f"rule {self.rule}: verdict {self.verdict} with {self.n_samples} samples"
            )


@dataclass(frozen=True)
class Corrections:
    """The backward flow's result for one trace: the samples and every rule's decision."""

    task_id: str
    rule_set: str
    samples: tuple[Sample, ...]
    decisions: tuple[RuleDecision, ...]

    def by_model(self) -> dict[str, list[Sample]]:
        out: dict[str, list[Sample]] = {}
        for s in self.samples:
            out.setdefault(s.model, []).append(s)
        return out

    def count(self, verdict: Verdict, rule: str | None = None) -> int:
        """How many decisions (of ``rule``, or of all rules) had ``verdict``."""
        return sum(
            1 for d in self.decisions if d.verdict is verdict and (rule is None or d.rule == rule)
        )


class RuleSet(Protocol):
    """A named set of correction rules. ``process`` sees every finished trace."""

    name: str

    def process(self, trace: Trace) -> Corrections: ...


class RuleSetOptions(Protocol):
    """A rule set's typed configuration, registered beside its factory: ``OPTIONS`` names the
    keyword options ``BackwardFlow`` accepts for it, ``from_options`` parses them (a TypeError
    or ValueError naming what is wrong)."""

    OPTIONS: ClassVar[tuple[str, ...]]

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> Any: ...


@dataclass(frozen=True)
class NoOptions:
    """The configuration of a rule set that takes no options."""

    OPTIONS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> NoOptions:
        return cls()


RuleSetFactory = Callable[[Domain, Any], RuleSet]
"""``factory(domain, config) -> RuleSet``, ``config`` an instance of its registered options."""


@dataclass(frozen=True)
class RuleSetEntry:
    """A registered rule set: its factory and its typed configuration (``RuleSetOptions``)."""

    factory: RuleSetFactory
    config: type[RuleSetOptions]

    @property
    def options(self) -> frozenset[str]:
        """The option names it accepts."""
        return frozenset(self.config.OPTIONS)


RULE_SETS: dict[str, RuleSetEntry] = {}
"""Registered rule sets by name (``BUILTIN_RULE_MODULES``' and whatever ``register_rule_set``
adds)."""

BUILTIN_RULE_MODULES = (
    "nesytamp.learning.rules.paper",
    "nesytamp.learning.rules.geometric",
    "nesytamp.learning.rules.probabilistic",
    "nesytamp.learning.rules.improved",
)
"""The project's rule sets, registered when first needed: they import this module, so it
cannot import them while it loads."""


def load_builtin_rule_sets() -> None:
    """Import ``BUILTIN_RULE_MODULES`` so their rule sets are in ``RULE_SETS``."""
    for module in BUILTIN_RULE_MODULES:
        importlib.import_module(module)


def register_rule_set(
    name: str, config: type[RuleSetOptions] = NoOptions
) -> Callable[[RuleSetFactory], RuleSetFactory]:
    """Decorator registering a rule-set factory under ``name`` with its typed configuration
    ``config`` (a duplicate name is an error)."""

    def deco(factory: RuleSetFactory) -> RuleSetFactory:
        if name in RULE_SETS:
            raise ValueError(f"rule set {name!r} is already registered")
        RULE_SETS[name] = RuleSetEntry(factory, config)
        return factory

    return deco


def rule_set_entry(name: str) -> RuleSetEntry:
    """The registered rule set ``name`` (the built-in ones loaded first if needed);
    UnknownNameError listing the registered names."""
    if name not in RULE_SETS:
        load_builtin_rule_sets()
    if name not in RULE_SETS:
        raise UnknownNameError("rule set", name, sorted(RULE_SETS))
    return RULE_SETS[name]


class BackwardFlow:
    """Runs the chosen rule set on finished traces and checks what it returns.

    ``rules`` names a registered rule set; ``options`` go to its factory. Every sample is
    checked against the models the domain defines (a pose model or a neural predicate's
    classifier, with a label of the right kind) and must carry the trace's task id.
    """

    def __init__(self, domain: Domain, rules: str = "paper", **options: Any) -> None:
        entry = rule_set_entry(rules)
        unknown = sorted(set(options) - entry.options)
        if unknown:
            raise TypeError(
                f"rule set {rules!r}: unknown options {unknown}; it takes {sorted(entry.options)}"
            )
        self.domain = domain
        self.models = model_kinds(domain.neural())
        self.rule_set: RuleSet = entry.factory(domain, entry.config.from_options(options))

    @property
    def name(self) -> str:
        return self.rule_set.name

    def process(self, trace: Trace) -> Corrections:
        result = self.rule_set.process(trace)
        if result.task_id != trace.task_id:
            raise ValueError(
                f"rule set {self.name}: result for {result.task_id!r}, not {trace.task_id!r}"
            )
        for s in result.samples:
            kind = self.models.get(s.model)
            if kind is None:
                raise ValueError(
                    f"rule set {self.name}: sample for unknown model {s.model!r}; "
                    f"known: {sorted(self.models)}"
                )
            problem = check_label(kind, s.label)
            if problem is not None:
                raise ValueError(f"rule set {self.name}: sample for {s.model}: {problem}")
            if s.task_id != trace.task_id:
                raise ValueError(f"rule set {self.name}: sample of task {s.task_id!r} in trace")
        return result


__all__ = [
    "BUILTIN_RULE_MODULES",
    "RULE_SETS",
    "BackwardFlow",
    "Corrections",
    "NoOptions",
    "RuleDecision",
    "RuleSet",
    "RuleSetEntry",
    "RuleSetOptions",
    "Verdict",
    "register_rule_set",
    "rule_set_entry",
]
