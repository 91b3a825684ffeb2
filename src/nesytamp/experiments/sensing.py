"""Sensing variants of a run: both modalities (the paper), vision only, force only.

The two single-modality variants are the ablations of the paper's cross-validation. Each is a
small, explicit change to three things the harness builds, and nothing else:

=============  ===========================  =========================  ======================
variant        perceived neural predicates  alignment programs         verified effects
=============  ===========================  =========================  ======================
both           all (vision and force)       Mate_vision = vision,      Insert: socketed,
                                            Mate_force = force probe   Disassemble: disassembled
vision_only    vision ones only             both Mates by vision       none
force_only     force ones only              both Mates by force probe  as in ``both``
=============  ===========================  =========================  ======================

- **vision_only**: the robot has no force sensing. The force predicates (``socketed``,
  ``disassembled``) are never perceived: the flow takes them from its belief, i.e. from the
  PDDL effects of what it did, so it believes every Insert engaged and every Disassemble freed
  the screw. The domain is the packaged one with *no verified effects* (its metadata is
  written into the run directory, ``domain_vision_only.json``, and loaded and validated like
  any domain), so nothing is cross-validated and no final pose is ever force-confirmed. The
  Mate_force primitive runs the vision alignment program (there is no force fallback). The
  cost shows in the oracle-graded ``removed`` flag of ``tasks.jsonl``: the flow reports
  successes the screw does not confirm.
- **force_only**: the robot has no camera. The vision predicates (``above_screw``,
  ``target_aim``) come from the belief (the Mate effects say the tool is above and aimed), and
  Mate_vision runs the force-probe alignment program (every alignment by exploratory contact).
  Insert is still verified by force, so a failed engagement still triggers a replan.

A blinded predicate is answered ``None`` by the perception wrapper, which the flow's checks read
as "nothing to observe it from" and replace by the belief (``verification.checks.perceive``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from nesytamp.domain import Domain, load_domain
from nesytamp.domain.model import DEFAULT_METADATA, DEFAULT_PDDL
from nesytamp.errors import UnknownNameError
from nesytamp.execution.context import Perception, PerceptionWrapper, TaskContext
from nesytamp.execution.primitive import Primitive
from nesytamp.execution.primitives import MateForce, MateVision, PrimitiveConfig
from nesytamp.values import Modality, PredicateValue


@dataclass(frozen=True)
class SensingVariant:
    """One row of the table in the module docstring. ``blind``: the modality whose neural
    predicates are never perceived (None = none); ``align``: the program both Mate primitives
    run (``None`` = each its own; ``"vision"`` / ``"force"``); ``verify``: keep the domain's
    verified effects."""

    name: str
    blind: Modality | None
    align: str | None
    verify: bool
    doc: str

    def domain(self, out: Path, pddl: Path | None = None) -> Domain:
        """The domain the run plans with: ``pddl`` with its ``<stem>.json`` metadata beside it
        (None: the packaged domain). ``out``: the run directory (a variant's metadata is written
        there so the run records exactly what it used)."""
        pddl = DEFAULT_PDDL if pddl is None else Path(pddl)
        metadata = DEFAULT_METADATA if pddl == DEFAULT_PDDL else pddl.with_suffix(".json")
        if self.verify:
            return load_domain(pddl, metadata)
        meta = json.loads(metadata.read_text())
        meta["verified_effects"] = {}
        path = Path(out) / f"domain_{self.name}.json"
        path.write_text(json.dumps(meta, indent=2) + "\n")
        return load_domain(pddl, path)

    def primitives(
        self, primitives: Mapping[str, Primitive], config: PrimitiveConfig
    ) -> dict[str, Primitive]:
        """``primitives`` with both Mates running the variant's alignment program (each keeps
        its PDDL name, so its records land under that name in ``ctx.logs``)."""
        out = dict(primitives)
        if self.align == "vision":
            out["Mate_force"] = MateVision(config, name="Mate_force")
        elif self.align == "force":
            out["Mate_vision"] = MateForce(config, name="Mate_vision")
        return out

    def perception(self, perception: Perception, domain: Domain) -> Perception:
        """The perception the flow sees: ``perception`` itself, or a wrapper answering
        ``None`` for the blinded modality's predicates."""
        if self.blind is None:
            return perception
        return BlindPerception(perception, domain, self.blind)


class BlindPerception(PerceptionWrapper):
    """A ``Perception`` that never perceives the neural predicates of ``blind`` (answers
    ``None``: the flow uses its belief) and passes everything else to ``inner``."""

    def __init__(self, inner: Perception, domain: Domain, blind: Modality) -> None:
        super().__init__(inner)
        self.blind = blind
        self.blinded = frozenset(p for p in domain.neural() if domain.info[p].modality is blind)

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        if predicate in self.blinded:
            return None
        return self.inner.evaluate(predicate, ctx)


SENSING: dict[str, SensingVariant] = {
    v.name: v
    for v in (
        SensingVariant("both", None, None, True, "vision and force, cross-validated (paper)"),
        SensingVariant(
            "vision_only",
            Modality.FORCE,
            "vision",
            False,
            "no force sensing: no cross-validation, no Mate_force fallback",
        ),
        SensingVariant(
            "force_only", Modality.VISION, "force", True, "no camera: every alignment by force"
        ),
    )
}


def sensing_variant(name: str) -> SensingVariant:
    """The variant called ``name``; KeyError listing the variants."""
    try:
        return SENSING[name]
    except KeyError:
        raise UnknownNameError("sensing variant", name, sorted(SENSING)) from None
