"""The domain metadata file (``disassembly.json``) and its validation against the PDDL.

The PDDL says what the predicates and primitives are; the metadata says what PDDL cannot: where
each non-neural predicate's value comes from, the task goal, and which effects are verified
after which primitive. A PDDL predicate defined in ``nesytamp.domain.predicates`` is neural (its
modality and meaning are there) and the metadata leaves it out. Every field is checked against
the parsed PDDL; a mismatch is a DomainError naming the file and field.

Format::

    {"domain_file": "disassembly.pddl",                     # optional; must name the PDDL file
     "goal": {"disassembled": true},                        # predicate -> required value
     "predicates": {                                        # the PDDL's non-neural predicates
        "pattern":  {"source": "memory", "doc": "True when ..."}},
     "verified_effects": {"Insert": ["socketed"]}}          # action -> effects checked after it
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from nesytamp.domain.action import ActionSchema
from nesytamp.domain.errors import DomainError
from nesytamp.domain.predicates import neural_predicates
from nesytamp.values import Modality

# Where a non-neural predicate's value comes from: the task data (the pack layout), the robot's
# own kinematics, or the forward flow's memory of what it did.
SOURCES = ("task", "kinematics", "memory")
_TOP_KEYS = {"domain_file", "goal", "predicates", "verified_effects"}
_ENTRY_KEYS = {"neural", "modality", "source", "doc"}


@dataclass(frozen=True)
class PredicateEntry:
    neural: bool
    modality: str  # "vision" / "force" for neural predicates, "symbolic" otherwise
    source: str  # the modality for neural predicates, one of SOURCES otherwise
    doc: str


@dataclass(frozen=True)
class Metadata:
    predicates: dict[str, PredicateEntry]
    goal: dict[str, bool]
    verified_effects: dict[str, tuple[str, ...]]


def validate(
    file: str,
    text: str,
    pddl_file: str,
    predicates: tuple[str, ...],
    actions: Mapping[str, ActionSchema],
) -> Metadata:
    """Parse the metadata ``text`` (from ``file``) and check it against the PDDL's
    ``predicates`` and ``actions`` (file spellings)."""

    def fail(field: str, cause: str) -> DomainError:
        return DomainError(f"{file}: {field}: {cause}")

    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DomainError(f"{file}: line {exc.lineno}: invalid JSON: {exc.msg}") from exc
    except RecursionError:  # the decoder recurses once per nesting level
        raise DomainError(f"{file}: invalid JSON: nested too deeply to read") from None
    if not isinstance(data, dict):
        raise fail("(top level)", "must be a JSON object")
    extra = sorted(set(data) - _TOP_KEYS)
    if extra:
        raise fail("(top level)", f"unknown field(s) {extra}; allowed: {sorted(_TOP_KEYS)}")
    missing = sorted({"goal", "predicates", "verified_effects"} - set(data))
    if missing:
        raise fail("(top level)", f"missing field(s) {missing}")
    if "domain_file" in data and data["domain_file"] != pddl_file:
        raise fail(
            "domain_file", f"says {data['domain_file']!r} but the PDDL file is {pddl_file!r}"
        )

    entries = _predicates(data["predicates"], predicates, fail)
    goal = _goal(data["goal"], predicates, fail)
    verified = _verified(data["verified_effects"], actions, fail)
    return Metadata(entries, goal, verified)


def _predicates(raw: Any, predicates: tuple[str, ...], fail: Any) -> dict[str, PredicateEntry]:
    if not isinstance(raw, dict):
        raise fail("predicates", "must be an object predicate -> description")
    defined = neural_predicates()
    missing = [p for p in predicates if p not in raw and p not in defined]
    if missing:
        raise fail(
            "predicates",
            f"PDDL predicate(s) {missing} are not described (nor defined as neural in "
            "nesytamp.domain.predicates)",
        )
    extra = sorted(set(raw) - set(predicates))
    if extra:
        raise fail("predicates", f"{extra} are not predicates of the PDDL file {list(predicates)}")
    out: dict[str, PredicateEntry] = {}
    for name in predicates:
        if name in defined:
            if name in raw:
                raise fail(
                    f"predicates.{name}",
                    "is a neural predicate, defined in nesytamp.domain.predicates: leave it out",
                )
            d = defined[name]
            out[name] = PredicateEntry(True, d.modality.value, d.modality.value, d.doc)
            continue
        entry = raw[name]
        where = f"predicates.{name}"
        if not isinstance(entry, dict):
            raise fail(where, "must be an object")
        unknown = sorted(set(entry) - _ENTRY_KEYS)
        if unknown:
            raise fail(where, f"unknown field(s) {unknown}; allowed: {sorted(_ENTRY_KEYS)}")
        if entry.get("neural", False) is not False:
            raise fail(
                f"{where}.neural",
                f"a neural predicate is defined in nesytamp.domain.predicates "
                f"(defined: {list(defined)}), got {entry.get('neural')!r}",
            )
        doc = entry.get("doc")
        if not isinstance(doc, str) or not doc.strip():
            raise fail(f"{where}.doc", "must be a non-empty string saying when it is true")
        modality = entry.get("modality")
        if modality not in (None, Modality.SYMBOLIC.value):
            raise fail(f"{where}.modality", f"a non-neural predicate is symbolic, got {modality!r}")
        source = entry.get("source")
        if source not in SOURCES:
            raise fail(f"{where}.source", f"must be one of {list(SOURCES)}, got {source!r}")
        out[name] = PredicateEntry(False, Modality.SYMBOLIC.value, source, doc)
    return out


def _goal(raw: Any, predicates: tuple[str, ...], fail: Any) -> dict[str, bool]:
    if not isinstance(raw, dict) or not raw:
        raise fail("goal", "must be a non-empty object predicate -> true/false")
    for name, value in raw.items():
        if name not in predicates:
            raise fail("goal", f"{name!r} is not a predicate; known: {list(predicates)}")
        if not isinstance(value, bool):
            raise fail(f"goal.{name}", f"must be true or false, got {value!r}")
    return dict(raw)


def _verified(
    raw: Any, actions: Mapping[str, ActionSchema], fail: Any
) -> dict[str, tuple[str, ...]]:
    if not isinstance(raw, dict):
        raise fail("verified_effects", "must be an object action -> [effect, ...]")
    out: dict[str, tuple[str, ...]] = {}
    for action, effects in raw.items():
        where = f"verified_effects.{action}"
        if action not in actions:
            raise fail("verified_effects", f"{action!r} is not an action; known: {list(actions)}")
        if not isinstance(effects, list) or not all(isinstance(e, str) for e in effects):
            raise fail(where, "must be a list of predicate names")
        own = actions[action].effects
        for eff in effects:
            if eff not in own:
                raise fail(
                    where, f"{eff!r} is not an effect of {action} (its effects: {list(own)})"
                )
        if len(set(effects)) != len(effects):
            raise fail(where, f"lists an effect twice: {effects}")
        out[action] = tuple(effects)
    return out
