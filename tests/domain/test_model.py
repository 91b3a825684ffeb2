"""The loaded domain: predicates, metadata, ActionSchema semantics, states."""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.domain import ActionSchema, DomainError, load_domain
from nesytamp.values import Modality

PREDICATES = (
    "have_coarse_pose",
    "pattern",
    "near_screw",
    "above_screw",
    "disassembled",
    "target_aim",
    "socketed",
)


@pytest.fixture(scope="module")
def domain():
    return load_domain()


def test_predicates_and_actions_in_file_order_and_spelling(domain):
    assert domain.name == "screw-disassembly"
    assert domain.predicates == PREDICATES
    assert list(domain.actions) == ["Move", "Mate_vision", "Mate_force", "Insert", "Disassemble"]
    assert domain.goal == {"disassembled": True}


def test_tables_i_to_iii(domain):
    a = domain.actions
    assert a["Move"].preconditions == {"have_coarse_pose": True, "near_screw": False}
    assert a["Move"].effects == {"near_screw": True, "above_screw": True}
    assert a["Mate_vision"].preconditions == {
        "near_screw": True,
        "pattern": False,
        "target_aim": False,
    }
    assert a["Mate_vision"].effects == {"pattern": True, "above_screw": True, "target_aim": True}
    assert a["Mate_force"].preconditions == {
        "pattern": True,
        "near_screw": True,
        "above_screw": False,
        "target_aim": False,
    }
    assert a["Mate_force"].effects == {"pattern": False, "above_screw": True, "target_aim": True}
    assert a["Insert"].pre_true == {"target_aim", "above_screw"} and not a["Insert"].pre_false
    assert a["Insert"].add == {"socketed"} and a["Insert"].delete == {"above_screw"}
    assert a["Disassemble"].preconditions == {"socketed": True, "disassembled": False}
    assert a["Disassemble"].effects == {"disassembled": True}


def test_metadata(domain):
    assert domain.neural() == ("above_screw", "disassembled", "target_aim", "socketed")
    assert domain.is_neural("socketed") and not domain.is_neural("pattern")
    assert domain.info["socketed"].modality is Modality.FORCE
    assert domain.info["target_aim"].modality is Modality.VISION
    assert domain.info["pattern"].modality is Modality.SYMBOLIC
    assert domain.info["pattern"].source == "memory"
    assert domain.verified_effects == {"Insert": ("socketed",), "Disassemble": ("disassembled",)}
    assert domain.verified_expectations("Insert") == {"socketed": True}
    assert domain.verified_expectations("Move") == {}
    with pytest.raises(DomainError, match="unknown action 'Fly'"):
        domain.action("Fly")
    with pytest.raises(DomainError, match="unknown predicate 'flying'"):
        domain.is_neural("flying")


def test_move_then_insert_semantics(domain):
    s0 = domain.state({"have_coarse_pose"})
    move = domain.actions["Move"]
    assert move.applicable(s0)
    s1 = move.apply(s0)
    assert s1["near_screw"] and s1["above_screw"] and s1["have_coarse_pose"]
    assert not move.applicable(s1)  # near_screw now holds
    assert not domain.actions["Insert"].applicable(s1)  # not aimed yet
    s2 = domain.actions["Mate_vision"].apply(s1)
    assert s2["pattern"] and s2["target_aim"]
    s3 = domain.actions["Insert"].apply(s2)
    assert s3["socketed"] and not s3["above_screw"] and s3["target_aim"]
    assert s0 == domain.state({"have_coarse_pose"})  # apply copies, never mutates


def test_mate_force_clears_pattern(domain):
    s = domain.state({"pattern", "near_screw"})
    mf = domain.actions["Mate_force"]
    assert mf.applicable(s) and not domain.actions["Mate_vision"].applicable(s)
    after = mf.apply(s)
    assert not after["pattern"] and after["target_aim"] and after["above_screw"]


def test_add_wins_over_delete():
    both = ActionSchema("Flip", frozenset(), frozenset(), frozenset({"p"}), frozenset({"p", "q"}))
    assert both.apply({"p": False, "q": True}) == {"p": True, "q": False}
    assert both.effects == {"p": True, "q": False}


def test_applicable_needs_every_mentioned_atom(domain):
    with pytest.raises(KeyError, match="near_screw"):
        domain.actions["Move"].applicable({"have_coarse_pose": True})


def test_state_closed_world_and_errors(domain):
    s = domain.state({"pattern": True, "near_screw": np.bool_(True), "socketed": False})
    assert s.key() == {"pattern", "near_screw"} and len(s) == 7
    assert domain.state(["pattern"]) == s.with_values({"near_screw": False})
    with pytest.raises(DomainError, match=r"unknown predicate 'nearscrew'.*known: \['have_coarse"):
        domain.state({"nearscrew"})
    with pytest.raises(DomainError, match="must be a bool"):
        domain.state({"pattern": 1})
    with pytest.raises(DomainError, match="not the string"):
        domain.state("pattern")


def test_digest_is_stable_and_content_based(domain, tmp_path):
    again = load_domain()
    assert again.digest == domain.digest and len(domain.digest) == 64
    (tmp_path / "disassembly.pddl").write_text(domain.path.read_text())
    meta = domain.metadata_path.read_text().replace("coarse screw position", "coarse position")
    (tmp_path / "disassembly.json").write_text(meta)
    assert load_domain(tmp_path / "disassembly.pddl").digest != domain.digest
