"""Malformed PDDL and metadata give a DomainError naming the file and the cause or field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nesytamp.domain import DomainError, load_domain
from nesytamp.domain.model import DEFAULT_METADATA, DEFAULT_PDDL

PDDL = DEFAULT_PDDL.read_text()
META = json.loads(DEFAULT_METADATA.read_text())


def write(tmp_path: Path, pddl: str = PDDL, meta: dict | None = None) -> Path:
    path = tmp_path / "disassembly.pddl"
    path.write_text(pddl)
    (tmp_path / "disassembly.json").write_text(json.dumps(META if meta is None else meta))
    return path


def edited(old: str, new: str) -> str:
    assert old in PDDL
    return PDDL.replace(old, new, 1)


def test_the_copy_itself_loads(tmp_path):
    d = load_domain(write(tmp_path))
    assert list(d.actions) == ["Move", "Mate_vision", "Mate_force", "Insert", "Disassemble"]


@pytest.mark.parametrize(
    ("old", "new", "cause"),
    [
        (":effect (disassembled))", ":effect (disassembled)", "unbalanced parenthesis"),
        (":effect (disassembled))", ":effect (disassembled)))", "line 4[0-9]: unbalanced"),
        (":negative-preconditions", ":negative-preconditions :bogus", "unknown requirement :bogus"),
        ("(socketed) (not (disassembled))", "(socketd) (not (disassembled))", "socketd"),
        ("(:action Move", "(:actoin Move", "ParseException"),
    ],
    ids=["missing-close", "extra-close", "requirement", "undefined-predicate", "keyword"],
)
def test_malformed_pddl(tmp_path, old, new, cause):
    with pytest.raises(DomainError, match=rf"^disassembly\.pddl: .*{cause}"):
        load_domain(write(tmp_path, edited(old, new)))


def test_parametrised_action_is_refused(tmp_path):
    pddl = edited("(:action Move\n    :parameters ()", "(:action Move\n    :parameters (?s)")
    with pytest.raises(DomainError, match="action Move: parameters are not supported"):
        load_domain(write(tmp_path, pddl))


def test_missing_files(tmp_path):
    with pytest.raises(DomainError, match="cannot read"):
        load_domain(tmp_path / "nope.pddl", DEFAULT_METADATA)
    (tmp_path / "lonely.pddl").write_text(PDDL)
    with pytest.raises(DomainError, match=r"lonely\.pddl: no metadata file lonely\.json"):
        load_domain(tmp_path / "lonely.pddl")


def meta_with(**changes) -> dict:
    meta = json.loads(json.dumps(META))
    for dotted, value in changes.items():
        *parents, leaf = dotted.split("__")
        node = meta
        for p in parents:
            node = node[p]
        if value is None:
            del node[leaf]
        else:
            node[leaf] = value
    return meta


@pytest.mark.parametrize(
    ("changes", "field", "cause"),
    [
        ({"predicates__pattern": None}, "predicates", r"\['pattern'\] are not described"),
        (
            {"predicates__wet": {"neural": False, "source": "task", "doc": "x"}},
            "predicates",
            "'wet'.* not predicates",
        ),
        (
            {"predicates__socketed": {"source": "task", "doc": "x"}},
            "predicates.socketed",
            "neural predicate, defined in nesytamp.domain.predicates",
        ),
        ({"predicates__pattern__neural": True}, "predicates.pattern.neural", "defined in"),
        ({"predicates__pattern__modality": "vision"}, "predicates.pattern.modality", "symbolic"),
        ({"predicates__pattern__source": "oracle"}, "predicates.pattern.source", "oracle"),
        ({"predicates__pattern__neural": "no"}, "predicates.pattern.neural", "defined in"),
        ({"predicates__pattern__doc": ""}, "predicates.pattern.doc", "non-empty"),
        ({"predicates__pattern__modalty": "x"}, "predicates.pattern", "unknown field"),
        ({"goal": {"unscrewed": True}}, "goal", "'unscrewed' is not a predicate"),
        ({"goal": {"disassembled": 1}}, "goal.disassembled", "true or false"),
        ({"goal": {}}, "goal", "non-empty"),
        ({"verified_effects__Insrt": ["socketed"]}, "verified_effects", "'Insrt' is not an action"),
        (
            {"verified_effects__Insert": ["target_aim"]},
            "verified_effects.Insert",
            "'target_aim' is not an effect of Insert",
        ),
        ({"verified_effects": None}, r"\(top level\)", "missing field"),
        ({"notes": "hi"}, r"\(top level\)", "unknown field"),
        ({"domain_file": "other.pddl"}, "domain_file", "other.pddl"),
    ],
)
def test_metadata_mismatch(tmp_path, changes, field, cause):
    with pytest.raises(DomainError, match=rf"^disassembly\.json: {field}: .*{cause}"):
        load_domain(write(tmp_path, meta=meta_with(**changes)))


def test_invalid_json(tmp_path):
    path = write(tmp_path)
    (tmp_path / "disassembly.json").write_text('{"goal": {"disassembled": true},\n oops}')
    with pytest.raises(DomainError, match=r"disassembly\.json: line 2: invalid JSON"):
        load_domain(path)


def test_file_spelling_of_names_is_kept(tmp_path):
    pddl = edited("(:action Mate_vision", "(:action MATE_Vision")
    meta = meta_with(verified_effects={"Insert": ["socketed"]})
    d = load_domain(write(tmp_path, pddl, meta))
    assert "MATE_Vision" in d.actions and "Mate_vision" not in d.actions
    assert d.up_action_names["mate_vision"] == "MATE_Vision"
