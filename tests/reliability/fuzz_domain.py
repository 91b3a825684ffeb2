"""Fuzzing the domain's inputs: PDDL text, its metadata JSON, state/goal literals.

Entry points and their documented errors:

- ``load_domain(pddl, metadata)`` on a mutated copy of ``disassembly.pddl`` → a ``Domain`` or
  ``DomainError``. A domain that loads must be consistent (every atom an action mentions is a
  predicate, every predicate is described).
- ``metadata.validate(...)`` (what ``load_domain`` runs on the JSON file) on a mutated
  ``disassembly.json`` → ``Metadata`` or ``DomainError``.
- ``parse_literals(text)`` then ``Domain.state`` / ``Domain.literals`` on the result, and
  ``Domain.state`` / ``Domain.literals`` on arbitrary collections and mappings →
  ``DomainError`` (or a state whose every atom is a predicate of the domain).

The project has no PDDL *problem* reader: problems are built from a ``SymbolicState`` by the
planner, so the state/goal literal family is the problem-side input.
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

from nesytamp.domain import DomainError, load_domain
from nesytamp.domain import metadata as domain_metadata
from nesytamp.domain.literals import parse_literals
from nesytamp.domain.model import DEFAULT_METADATA, DEFAULT_PDDL
from tests.reliability.common import FUZZ_CASES, FamilyResult, call_typed, fuzz, short_repr

PDDL_TEXT = DEFAULT_PDDL.read_text(encoding="utf-8")
META_TEXT = DEFAULT_METADATA.read_text(encoding="utf-8")
TOKENS = re.findall(r"\(|\)|;[^\n]*|[^\s()]+|\s+", PDDL_TEXT)
PREDICATES = (
    "have_coarse_pose",
    "pattern",
    "near_screw",
    "above_screw",
    "disassembled",
    "target_aim",
    "socketed",
)
# Tokens a plausible mistake or a hostile file would bring in.
POOL = (
    "(",
    ")",
    "((((",
    "))))",
    ":action",
    ":parameters",
    ":precondition",
    ":effect",
    ":predicates",
    ":requirements",
    ":strips",
    ":typing",
    ":fluents",
    ":typo-requirement",
    "define",
    "domain",
    "and",
    "or",
    "not",
    "forall",
    "exists",
    "when",
    "imply",
    "?x",
    "- object",
    "(ghost_predicate)",
    "(near_screw ?x)",
    "(increase (total-cost) 1)",
    "(= (cost) 1)",
    ";",
    '"',
    "\x00",
    "é",
    "∧",
    *PREDICATES,
)


# ---------------------------------------------------------------------------------------------
# PDDL domain text


PDDL_OPS = ("delete", "duplicate", "swap", "replace", "insert", "ghost", "nest", "truncate")


@st.composite
def pddl_mutations(draw: st.DrawFn, first: str) -> bytes:
    """The packaged PDDL with 1-4 token-level mutations (the first one ``first``), as bytes
    (some not UTF-8)."""
    tokens = list(TOKENS)
    for k in range(draw(st.integers(1, 4))):
        op = first if k == 0 else draw(st.sampled_from(PDDL_OPS))
        i = draw(st.integers(0, len(tokens) - 1)) if tokens else 0
        if not tokens:
            tokens = [draw(st.text(max_size=20))]
        elif op == "delete":
            del tokens[i]
        elif op == "duplicate":
            tokens.insert(i, tokens[i])
        elif op == "swap":
            j = draw(st.integers(0, len(tokens) - 1))
            tokens[i], tokens[j] = tokens[j], tokens[i]
        elif op == "replace":
            tokens[i] = draw(st.sampled_from(POOL) | st.text(max_size=12))
        elif op == "insert":
            tokens.insert(i, " " + draw(st.sampled_from(POOL) | st.text(max_size=30)) + " ")
        elif op == "ghost":  # an undeclared predicate where a declared one was used
            uses = [k for k, t in enumerate(tokens) if t in PREDICATES]
            k = draw(st.sampled_from(uses)) if uses else i
            tokens[k] = draw(st.sampled_from(["ghost", "Near_Screw", "socketed2", "x-y", "_"]))
        elif op == "nest":  # deep nesting: parsers recurse
            depth = draw(st.integers(10, 3000))
            tokens.insert(i, "(" * depth + "p" + ")" * draw(st.integers(0, depth)))
        else:
            tokens = tokens[:i]
    data = "".join(tokens).encode("utf-8")
    if draw(st.booleans()) and draw(st.booleans()):  # a quarter: byte-level damage on top
        pos = draw(st.integers(0, len(data)))
        data = data[:pos] + draw(st.binary(min_size=1, max_size=16)) + data[pos:]
    return data


# Each op leads the mutations of its share of the cases; random bytes get a share too.
PDDL_CASES = [*(pddl_mutations(op) for op in PDDL_OPS), st.binary(max_size=2048)]


def fuzz_pddl(n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    """PDDL domain text: mutated files through ``load_domain``."""
    result = FamilyResult("PDDL domain text (load_domain)", samples_lost=None)
    with tempfile.TemporaryDirectory(prefix="nesytamp-fuzz-pddl-") as tmp:
        pddl = Path(tmp) / "disassembly.pddl"
        meta = Path(tmp) / "disassembly.json"
        meta.write_text(META_TEXT, encoding="utf-8")

        def check(data: bytes) -> None:
            mutated = data != PDDL_TEXT.encode("utf-8")
            result.faults += mutated
            pddl.write_bytes(data)
            ok, dom = call_typed(result, lambda: load_domain(pddl, meta), (DomainError,), data)
            if not ok:
                return
            result.count("loaded" if mutated else "loaded:original")
            why = _inconsistent(dom)
            if why:
                result.problem(
                    "unsafe", f"loaded an inconsistent domain: {why} [case: {short_repr(data)}]"
                )

        fuzz(result, PDDL_CASES, check, n, seed)
    return result


def _inconsistent(dom: Any) -> str | None:
    preds = set(dom.predicates)
    if set(dom.info) != preds:
        return f"metadata describes {sorted(dom.info)} but predicates are {sorted(preds)}"
    for name, a in dom.actions.items():
        atoms = a.pre_true | a.pre_false | a.add | a.delete
        if not atoms <= preds:
            return f"action {name} mentions {sorted(atoms - preds)}"
    if not set(dom.goal) <= preds:
        return f"goal {dict(dom.goal)} names non-predicates"
    return None


# ---------------------------------------------------------------------------------------------
# metadata JSON

_json_scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.sampled_from([*PREDICATES, "vision", "force", "symbolic", "task", "memory", "Insert"])
)
JSON_VALUES = st.recursive(
    _json_scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4)
    ),
    max_leaves=12,
)


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys / indices) into a JSON value, the root included."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for k, v in enumerate(obj):
            out += _paths(v, (*prefix, k))
    return out


def _set(obj: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    obj[path[0]] = _set(obj[path[0]], path[1:], value)
    return obj


def _delete(obj: Any, path: tuple) -> Any:
    parent = obj
    for k in path[:-1]:
        parent = parent[k]
    del parent[path[-1]]
    return obj


META_DAMAGE = ("none", "truncate", "insert", "nest")


@st.composite
def metadata_mutations(draw: st.DrawFn, damage: str) -> str:
    """The packaged metadata JSON with 1-3 structural mutations, then ``damage`` to its text."""
    data = json.loads(META_TEXT)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["set", "delete", "add", "rename", "flip"]))
        node: Any = data
        for k in path:
            node = node[k]
        if op == "set" or (op in ("delete", "rename") and not path):
            data = _set(data, path, draw(JSON_VALUES))
        elif op == "delete":
            data = _delete(data, path)
        elif op == "add" and isinstance(node, dict):
            node[draw(st.text(max_size=12) | st.sampled_from(PREDICATES))] = draw(JSON_VALUES)
        elif op == "rename" and isinstance(path[-1], str):
            parent: Any = data
            for k in path[:-1]:
                parent = parent[k]
            parent[draw(st.text(max_size=12) | st.sampled_from(PREDICATES))] = parent.pop(path[-1])
        elif op == "flip" and isinstance(node, bool):
            data = _set(data, path, not node)
        else:
            data = _set(data, path, draw(JSON_VALUES))
    text = json.dumps(data)  # NaN / Infinity tokens stay in: Python's json reads them
    if damage == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    elif damage == "insert":
        pos = draw(st.integers(0, len(text)))
        text = text[:pos] + draw(st.text(min_size=1, max_size=8)) + text[pos:]
    elif damage == "nest":
        depth = draw(st.integers(100, 100_000))
        text = '{"goal": ' + "[" * depth + "]" * draw(st.integers(0, depth)) + "}"
    return text


def fuzz_metadata(n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    """Metadata JSON: mutated ``disassembly.json`` through ``metadata.validate``."""
    result = FamilyResult("domain metadata JSON (metadata.validate)")
    dom = load_domain()

    def check(text: str) -> None:
        result.faults += 1
        ok, meta = call_typed(
            result,
            lambda: domain_metadata.validate(
                "disassembly.json", text, "disassembly.pddl", dom.predicates, dom.actions
            ),
            (DomainError,),
            text,
        )
        if ok:
            result.count("accepted")
            if set(meta.predicates) != set(dom.predicates) or not set(meta.goal) <= set(
                dom.predicates
            ):
                result.problem("unsafe", f"accepted inconsistent metadata {short_repr(text)}")

    return fuzz(result, [metadata_mutations(d) for d in META_DAMAGE], check, n, seed)


# ---------------------------------------------------------------------------------------------
# state / goal literals

_literal_chars = st.sampled_from([*"!¬~&∧, \t\n-_()", "not ", "NOT "]) | st.characters()
_names = st.sampled_from(PREDICATES) | st.text(max_size=10)
LITERAL_TEXT = st.one_of(
    st.text(max_size=40),
    st.lists(_literal_chars | _names, max_size=12).map("".join),
    st.lists(
        st.tuples(st.sampled_from(["", "!", "not ", "¬", "~", "!!", "not not "]), _names),
        max_size=8,
    ).map(lambda lits: ",".join(neg + name for neg, name in lits)),
)


_odd_names = st.one_of(
    st.sampled_from(PREDICATES),
    st.text(max_size=10),
    st.integers(),
    st.none(),
    st.floats(allow_nan=True),
    st.tuples(st.integers()),
    st.lists(st.integers(), max_size=2),  # unhashable
    st.binary(max_size=4),
)
_odd_values = st.one_of(
    st.booleans(),
    st.sampled_from([np.bool_(True), np.bool_(False)]),
    st.integers(-2, 2),
    st.none(),
    st.floats(allow_nan=True),
    st.text(max_size=4),
    st.sampled_from([np.int64(1), np.float32(1.0), np.array(True), np.array([True])]),
)
COLLECTIONS = st.one_of(
    st.lists(_odd_names, max_size=6),
    st.sets(st.sampled_from(PREDICATES) | st.text(max_size=6), max_size=6),
    st.frozensets(st.integers() | st.sampled_from(PREDICATES), max_size=4),
    st.dictionaries(st.sampled_from(PREDICATES) | st.text(max_size=6), _odd_values, max_size=6),
    st.dictionaries(
        st.integers() | st.none() | st.sampled_from(PREDICATES), st.booleans(), max_size=4
    ),
    st.text(max_size=10),  # a string where a collection is wanted
)


LITERAL_CASES = [
    st.tuples(st.just("text"), LITERAL_TEXT),
    st.tuples(st.just("collection"), COLLECTIONS),
]


def fuzz_literals(n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    """State/goal literals: ``parse_literals`` + ``Domain.state`` / ``Domain.literals``."""
    result = FamilyResult("state/goal literals (parse_literals, Domain.state)")
    dom = load_domain()
    preds = set(dom.predicates)

    def check(case: tuple[str, Any]) -> None:
        kind, value = case
        if kind == "text":
            ok, parsed = call_typed(result, lambda: parse_literals(value), (DomainError,), case)
            if not ok:
                result.faults += 1
                return
        else:
            parsed = value
        states = []
        for fn in (dom.state, dom.truth):
            ok, out = call_typed(result, lambda fn=fn: fn(parsed), (DomainError,), case)
            if ok:
                states.append(out)
        if isinstance(parsed, dict):
            ok, out = call_typed(result, lambda: dom.literals(parsed), (DomainError,), case)
            if ok and not set(out) <= preds:
                result.problem("unsafe", f"literals kept non-predicates {short_repr(out)}")
        result.faults += not _valid_state_input(parsed, preds)
        for s in states:
            if set(s) != preds or not all(isinstance(v, bool) for v in dict(s).values()):
                result.problem("unsafe", f"state {short_repr(s)} from {short_repr(case)}")
        result.count("accepted" if states else "refused")

    return fuzz(result, LITERAL_CASES, check, n, seed)


def _valid_state_input(obj: Any, preds: set[str]) -> bool:
    """Whether ``obj`` is a well-formed argument of ``Domain.state``."""
    if isinstance(obj, str):
        return False
    if isinstance(obj, dict):
        return all(
            isinstance(k, str) and k in preds and isinstance(v, bool | np.bool_)
            for k, v in obj.items()
        )
    return all(isinstance(k, str) and k in preds for k in obj)
