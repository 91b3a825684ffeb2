"""The planning domain as the rest of the loop sees it: predicates, primitives, goal, metadata.

The PDDL file (``disassembly.pddl``, the paper's Tables I-III) is parsed by unified-planning's
``PDDLReader``; this module turns the parsed problem into small frozen values the forward flow can
use without unified-planning (``ActionSchema.applicable`` / ``apply``), and joins the neural
predicates' definitions (``nesytamp.domain.predicates``: which are neural, which modality
computes each) and the metadata file (where the others come from, the goal, which effects are
verified after which primitive), checking them against each other.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from nesytamp.domain import metadata as _metadata
from nesytamp.domain import pddl_text
from nesytamp.domain.action import ActionSchema
from nesytamp.domain.errors import DomainError
from nesytamp.values import Modality, SymbolicState

PACKAGE_DIR = Path(__file__).resolve().parent
DEFAULT_PDDL = PACKAGE_DIR / "disassembly.pddl"
DEFAULT_METADATA = PACKAGE_DIR / "disassembly.json"


@dataclass(frozen=True)
class PredicateInfo:
    """What the metadata says about one predicate.

    ``neural``: its value is computed by a learned classifier from sensor data (and carries a
    confidence); otherwise it comes from ``source`` (``task`` data, ``kinematics`` of the robot,
    or the flow's own ``memory``) and its ``modality`` is ``SYMBOLIC``. ``doc`` says when it is
    true.
    """

    name: str
    neural: bool
    modality: Modality
    doc: str
    source: str


@dataclass(frozen=True, eq=False)
class Domain:
    """The loaded, validated domain. Compared by identity (it holds a mutable UP problem).

    ``up_problem`` is unified-planning's parse of the PDDL file with no goal and every fluent at
    its default (false): treat it as read-only and ``clone()`` it before setting values.
    ``up_action_names`` maps unified-planning's (lowercased) action names to the file's
    spelling; ``up_fluent_names`` maps each predicate (file spelling) to its UP fluent name.
    ``digest`` is the sha256 of the PDDL text, the metadata text and which predicates are
    neural (by which modality): equal digests mean the same
    domain, so it keys plan caches and records provenance.
    """

    path: Path
    metadata_path: Path
    name: str
    predicates: tuple[str, ...]
    info: Mapping[str, PredicateInfo] = field(repr=False)
    actions: Mapping[str, ActionSchema] = field(repr=False)
    goal: Mapping[str, bool]
    verified_effects: Mapping[str, tuple[str, ...]]
    digest: str
    up_problem: Any = field(repr=False)
    up_action_names: Mapping[str, str] = field(repr=False)
    up_fluent_names: Mapping[str, str] = field(repr=False)

    def neural(self) -> tuple[str, ...]:
        """The neural predicates, in file order."""
        return tuple(p for p in self.predicates if self.info[p].neural)

    def is_neural(self, name: str) -> bool:
        self._check_names([name], "predicate")
        return self.info[name].neural

    def action(self, name: str) -> ActionSchema:
        """The schema of primitive ``name`` (file spelling); DomainError listing the known ones."""
        try:
            return self.actions[name]
        except KeyError:
            raise DomainError(
                f"{self.path.name}: unknown action {name!r}; known: {list(self.actions)}"
            ) from None

    def verified_expectations(self, action: str) -> dict[str, bool]:
        """The effects checked after ``action`` with the value the action should have left
        (after Insert: ``{"socketed": True}``); empty when nothing is verified after it."""
        effects = self.action(action).effects
        return {atom: effects[atom] for atom in self.verified_effects.get(action, ())}

    def state(self, true_atoms: Iterable[str] | Mapping[str, bool]) -> SymbolicState:
        """A complete state under the closed-world assumption: the atoms given as true (a set of
        names, or a mapping name -> bool; numpy bools accepted) are true, every other predicate
        is false. An unknown name or a non-boolean value is a DomainError listing the known
        predicates."""
        return SymbolicState(self.truth(true_atoms))

    def truth(self, true_atoms: Iterable[str] | Mapping[str, bool]) -> dict[str, bool]:
        """Like ``state`` but a plain dict in file order (the cheap path the planner uses)."""
        if isinstance(true_atoms, Mapping):
            true = {name for name, value in self.literals(true_atoms).items() if value}
        else:
            if isinstance(true_atoms, str):
                raise DomainError(f"give a collection of atom names, not the string {true_atoms!r}")
            try:
                true = set(true_atoms)
            except TypeError as exc:  # not iterable, or an unhashable item
                raise DomainError(
                    f"{self.path.name}: true atoms must be a collection of names: {exc}"
                ) from None
            self._check_names(true, "predicate")
        return {p: p in true for p in self.predicates}

    def literals(self, assignment: Mapping[str, bool]) -> dict[str, bool]:
        """``assignment`` as a plain dict after checking every name is a predicate and every
        value a bool (a partial assignment, e.g. a goal); DomainError otherwise."""
        out = dict(assignment.items())
        self._check_names(out, "predicate")
        for name, value in out.items():
            # numpy's bool is accepted too: classifier outputs often arrive as one.
            if not isinstance(value, bool | np.bool_):
                raise DomainError(
                    f"{self.path.name}: value of {name!r} must be a bool, got {value!r}"
                )
            out[name] = bool(value)
        return out

    def _check_names(self, names: Iterable[str], what: str) -> None:
        # Sorted by repr: a caller's non-string "names" (None, 3, b"x") must be reported as
        # unknown, not make the sort itself fail.
        unknown = sorted((n for n in names if n not in self.info), key=repr)
        if unknown:
            raise DomainError(
                f"{self.path.name}: unknown {what} {', '.join(map(repr, unknown))}; "
                f"known: {list(self.predicates)}"
            )


def load_domain(
    pddl_path: Path | str | None = None, metadata_path: Path | str | None = None
) -> Domain:
    """Parse and validate a domain.

    With no arguments: the packaged ``disassembly.pddl`` and ``disassembly.json``. With only
    ``pddl_path``: its sibling ``<stem>.json`` is the metadata (a DomainError if missing).
    Malformed PDDL raises DomainError naming the file and the cause (the reader's own message, and
    a plain diagnosis when one is visible); metadata that disagrees with the PDDL raises
    DomainError naming the metadata file and field.
    """
    pddl = Path(pddl_path) if pddl_path is not None else DEFAULT_PDDL
    if metadata_path is not None:
        meta = Path(metadata_path)
    elif pddl_path is None:
        meta = DEFAULT_METADATA
    else:
        meta = pddl.with_suffix(".json")
        if not meta.exists():
            raise DomainError(
                f"{pddl.name}: no metadata file {meta.name} beside it; pass metadata_path"
            )
    pddl_src = _read(pddl)
    meta_src = _read(meta)
    problem = _parse_pddl(pddl, pddl_src)

    action_spelling = pddl_text.action_spellings(pddl_src)
    pred_spelling = pddl_text.predicate_spellings(pddl_src)
    fluent_names: dict[str, str] = {}
    for fluent in problem.fluents:
        if not fluent.type.is_bool_type() or fluent.arity != 0:
            raise DomainError(
                f"{pddl.name}: predicate {fluent.name!r} must be a boolean with no parameters "
                "(this loader handles propositional STRIPS domains only)"
            )
        fluent_names[pred_spelling.get(fluent.name, fluent.name)] = fluent.name
    to_file = {up_name: spelt for spelt, up_name in fluent_names.items()}
    actions: dict[str, ActionSchema] = {}
    up_action_names: dict[str, str] = {}
    for action in problem.actions:
        spelt = action_spelling.get(action.name, action.name)
        actions[spelt] = _schema(pddl.name, spelt, action, to_file)
        up_action_names[action.name] = spelt

    predicates = tuple(fluent_names)
    parsed = _metadata.validate(meta.name, meta_src, pddl.name, predicates, actions)
    info = {
        name: PredicateInfo(
            name=name,
            neural=entry.neural,
            modality=Modality(entry.modality),
            doc=entry.doc,
            source=entry.source,
        )
        for name, entry in parsed.predicates.items()
    }
    # Which predicates are neural, and by which modality, is part of the domain too.
    neural = ";".join(f"{p}:{info[p].modality.value}" for p in predicates if info[p].neural)
    digest = hashlib.sha256(
        pddl_src.encode() + b"\0" + meta_src.encode() + b"\0" + neural.encode(),
    ).hexdigest()
    return Domain(
        path=pddl,
        metadata_path=meta,
        name=problem.name,
        predicates=predicates,
        info=MappingProxyType({p: info[p] for p in predicates}),
        actions=MappingProxyType(actions),
        goal=MappingProxyType(dict(parsed.goal)),
        verified_effects=MappingProxyType(dict(parsed.verified_effects)),
        digest=digest,
        up_problem=problem,
        up_action_names=MappingProxyType(up_action_names),
        up_fluent_names=MappingProxyType(fluent_names),
    )


def _read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DomainError(f"{path}: cannot read: {exc}") from exc


def _parse_pddl(path: Path, text: str) -> Any:
    from unified_planning.io import PDDLReader

    try:
        problem = PDDLReader().parse_problem_string(text)
    except Exception as exc:  # the reader raises pyparsing, SyntaxError and UP exceptions alike
        cause = pddl_text.diagnose(text)
        reader = f"{type(exc).__name__}: {exc}"
        msg = f"{cause} [reader: {reader}]" if cause else reader
        raise DomainError(f"{path.name}: {msg}") from exc
    unknown = [r for r in pddl_text.requirements(text) if r not in pddl_text.PDDL_REQUIREMENTS]
    if unknown:
        raise DomainError(f"{path.name}: unknown requirement {', '.join(unknown)}")
    if not problem.actions:
        raise DomainError(f"{path.name}: the domain defines no action")
    return problem


def _schema(file: str, name: str, action: Any, to_file: Mapping[str, str]) -> ActionSchema:
    """An ActionSchema from a UP InstantaneousAction, or DomainError if it is not a
    parameter-free action with a conjunction of literals as precondition and unconditional
    boolean effects."""

    def atom(node: Any) -> str:
        if not node.is_fluent_exp() or node.args:
            raise DomainError(f"{file}: action {name}: {node} is not a propositional atom")
        return to_file[node.fluent().name]

    if getattr(action, "parameters", ()):
        raise DomainError(
            f"{file}: action {name}: parameters are not supported (propositional only)"
        )
    pre_true: set[str] = set()
    pre_false: set[str] = set()
    stack = list(action.preconditions)
    while stack:
        node = stack.pop()
        if node.is_and():
            stack.extend(node.args)
        elif node.is_not():
            pre_false.add(atom(node.arg(0)))
        elif node.is_bool_constant() and node.bool_constant_value():
            continue
        else:
            pre_true.add(atom(node))
    if pre_true & pre_false:
        raise DomainError(
            f"{file}: action {name}: requires {sorted(pre_true & pre_false)} both true and false"
        )
    add: set[str] = set()
    delete: set[str] = set()
    for eff in action.effects:
        if eff.is_conditional() or not eff.is_assignment() or not eff.value.is_bool_constant():
            raise DomainError(f"{file}: action {name}: effect {eff} is not a plain add/delete")
        (add if eff.value.bool_constant_value() else delete).add(atom(eff.fluent))
    return ActionSchema(
        name, frozenset(pre_true), frozenset(pre_false), frozenset(add), frozenset(delete)
    )
