"""The exploratory Mate_force option (issue 7): after k failed Inserts of a task, several
standard force probes around the estimate and the medoid estimate.

Force "perception" here is a test-only stand-in returning the twin's true pose plus a chosen
error per probe (allowed: the test checks the motion program, not the force model).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from nesytamp.execution.context import TaskContext
from nesytamp.execution.exploration import (
    ExploreConfig,
    failed_alignments,
    medoid,
    probe_centres,
)
from nesytamp.execution.primitive import OutcomeStatus
from nesytamp.execution.primitives import PrimitiveConfig, make_primitives
from nesytamp.execution.records import ForceProbe
from nesytamp.values import Modality, PoseEstimate


class ScriptedForce:
    """Estimate k = true pose + errors[k] (m, x/y); records each probe's centre."""

    def __init__(self, oracle, errors):
        self.oracle, self.errors = oracle, list(errors)
        self.centres: list[tuple[float, ...]] = []

    def evaluate(self, predicate, ctx):
        return None

    def estimate_pose_vision(self, frame, ctx):  # pragma: no cover - not used here
        raise AssertionError("not used")

    def estimate_pose_force(self, probe, ctx):
        assert isinstance(probe, ForceProbe) and probe.n_touches == 7  # the standard program
        k = len(self.centres)
        self.centres.append(probe.center)
        x, y, z, _ = self.oracle.screw_pose(ctx.task.screw_id)
        dx, dy = self.errors[k]
        return PoseEstimate((x + dx, y + dy, z, probe.center[3]), Modality.FORCE, "f@0", f"p/{k}")


@pytest.fixture(scope="module")
def twin():
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.twin import Twin

    t = Twin.create(seed=11, disturbance=preset("coarse"))
    yield t
    t.close()


def _ctx(twin, index, perception, mates):
    task = twin.new_task(index)
    ctx = TaskContext(task, twin.backend, perception, np.random.default_rng(index))
    ctx.pose_estimate = PoseEstimate(task.coarse_pose, Modality.SYMBOLIC)
    if mates:
        ctx.logs.mates = mates
    return ctx


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="explore_after_failed_alignments"):
        PrimitiveConfig(explore_after_failed_alignments=-1)
    with pytest.raises(ValueError, match="probes"):
        ExploreConfig(probes=1)
    with pytest.raises(ValueError, match="radius_m"):
        ExploreConfig(radius_m=0.01)


def test_probe_centres_ring_and_medoid() -> None:
    rng = np.random.default_rng(0)
    cs = probe_centres((0.1, 0.2, 0.05, 0.3), ExploreConfig(probes=4, radius_m=0.002), rng)
    assert cs[0] == (0.1, 0.2, 0.05, 0.3)
    assert [round(math.hypot(c[0] - 0.1, c[1] - 0.2), 9) for c in cs[1:]] == [0.002] * 3
    assert all(c[2:] == (0.05, 0.3) for c in cs)
    est = [PoseEstimate((x, 0.0, 0.0, 0.0), Modality.FORCE) for x in (0.0, 0.0004, 0.009)]
    assert medoid(est) == 1  # closest to the others; the outlier at 9 mm is never kept
    assert medoid(est[:1] * 2) == 0  # ties keep the earlier probe


def test_mates_count_the_alignments(twin) -> None:
    prims = make_primitives()
    force = ScriptedForce(twin.oracle, [(0.0, 0.0), (0.0, 0.0)])
    ctx = _ctx(twin, 0, force, 0)
    assert failed_alignments(ctx) == 0
    prims["Mate_force"].execute(ctx)
    assert failed_alignments(ctx) == 1
    prims["Mate_force"].execute(ctx)
    assert ctx.logs.mates == 2


def test_below_k_failed_alignments_mate_force_probes_once(twin) -> None:
    prims = make_primitives(PrimitiveConfig(explore_after_failed_alignments=2))
    force = ScriptedForce(twin.oracle, [(0.0, 0.0)])
    ctx = _ctx(twin, 1, force, mates=1)
    out = prims["Mate_force"].execute(ctx)
    assert out.status is OutcomeStatus.DONE and len(force.centres) == 1
    assert out.input_refs == ("p/0",)


def test_after_k_failed_alignments_the_medoid_outvotes_an_outlier_probe(twin) -> None:
    cfg = PrimitiveConfig(explore_after_failed_alignments=2, explore=ExploreConfig(3, 0.0015))
    prims = make_primitives(cfg)
    # The first probe (at the current estimate) is an outlier 4 mm off; the others agree.
    force = ScriptedForce(twin.oracle, [(0.004, 0.0), (0.0002, 0.0), (0.0, -0.0001)])
    ctx = _ctx(twin, 2, force, mates=2)
    start = ctx.pose_estimate.pose
    out = prims["Mate_force"].execute(ctx)
    assert out.status is OutcomeStatus.DONE, out.message
    assert len(force.centres) == 3 and out.input_refs == ("p/0", "p/1", "p/2")
    # Probes around the estimate: the first at it, the others 1.5 mm away.
    assert force.centres[0][:2] == pytest.approx(start[:2])
    radii = [math.hypot(c[0] - start[0], c[1] - start[1]) for c in force.centres[1:]]
    assert radii == pytest.approx([0.0015, 0.0015], abs=1e-9)
    assert out.pose_estimate.input_ref == "p/1" and ctx.pose_estimate is out.pose_estimate
    assert "exploratory: 3 probes" in out.message and "kept probe 1" in out.message
    # The tool hovers over the kept estimate: within 0.3 mm of the true axis.
    assert math.hypot(*twin.oracle.socket_offset(ctx.task.screw_id)[:2]) < 0.0004


def test_exploration_probes_at_the_layout_height(twin) -> None:
    """An estimate 15 mm too high (a displaced camera's vision z) would put every touch in the
    air: the exploratory probes use the layout's head height instead."""
    cfg = PrimitiveConfig(explore_after_failed_alignments=1)
    force = ScriptedForce(twin.oracle, [(0.0, 0.0)] * 3)
    ctx = _ctx(twin, 3, force, mates=1)
    x, y, z, th = ctx.task.coarse_pose
    ctx.pose_estimate = PoseEstimate((x, y, z + 0.015, th), Modality.VISION)
    out = make_primitives(cfg)["Mate_force"].execute(ctx)
    assert out.status is OutcomeStatus.DONE, out.message
    assert [c[2] for c in force.centres] == pytest.approx([z] * 3)
    # Off: the probes follow the estimate's height.
    cfg = PrimitiveConfig(
        explore_after_failed_alignments=1, explore=ExploreConfig(z_from_coarse=False)
    )
    force = ScriptedForce(twin.oracle, [(0.0, 0.0)] * 3)
    ctx = _ctx(twin, 4, force, mates=1)
    x, y, z, th = ctx.task.coarse_pose
    ctx.pose_estimate = PoseEstimate((x, y, z + 0.015, th), Modality.VISION)
    make_primitives(cfg)["Mate_force"].execute(ctx)
    assert [c[2] for c in force.centres] == pytest.approx([z + 0.015] * 3)


class _Classifiers:
    """Vision classifiers that always say "not aimed, not above" (a camera displaced beyond what
    they learnt), force ones that say True; every question is logged."""

    def __init__(self, inner: ScriptedForce) -> None:
        self.inner = inner
        self.asked: list[str] = []

    def evaluate(self, predicate, ctx):
        from nesytamp.values import PredicateValue

        self.asked.append(predicate)
        vision = predicate in ("target_aim", "above_screw")
        modality = Modality.VISION if vision else Modality.FORCE
        return PredicateValue(predicate, not vision, 0.1 if vision else 0.9, modality)

    def estimate_pose_vision(self, frame, ctx):  # pragma: no cover - not used here
        raise AssertionError("not used")

    def estimate_pose_force(self, probe, ctx):
        return self.inner.estimate_pose_force(probe, ctx)


def test_after_an_exploratory_alignment_vision_is_not_asked_until_the_next_mate(twin) -> None:
    """``ExplorationTrust``: while the tool stands where exploration aligned it, the vision
    predicates are answered None (the flow's belief); force ones and every other moment pass."""
    from nesytamp.domain import load_domain
    from nesytamp.execution.exploration import (
        ExplorationTrust,
        aligned_by_exploration,
    )

    domain = load_domain()
    force = ScriptedForce(twin.oracle, [(0.0, 0.0)] * 5)  # 1 + 3 exploratory + 1
    inner = _Classifiers(force)
    trust = ExplorationTrust(inner, domain)
    assert trust.vision == {"target_aim", "above_screw"}
    ctx = _ctx(twin, 5, trust, mates=0)
    # A plain Mate_force (below k): vision is asked, and says "not aimed".
    prims = make_primitives(PrimitiveConfig(explore_after_failed_alignments=2))
    assert prims["Mate_force"].execute(ctx).status is OutcomeStatus.DONE
    assert not aligned_by_exploration(ctx)
    assert trust.evaluate("target_aim", ctx).value is False and trust.trusted == 0
    # The exploratory one (k reached): vision is not asked; force is.
    ctx.logs.mates = 2
    out = prims["Mate_force"].execute(ctx)
    assert out.status is OutcomeStatus.DONE and "exploratory" in out.message
    assert aligned_by_exploration(ctx) and ctx.logs.explored is out.pose_estimate
    asked = len(inner.asked)
    assert trust.evaluate("target_aim", ctx) is None and trust.evaluate("above_screw", ctx) is None
    assert trust.evaluate("socketed", ctx).value is True
    assert inner.asked[asked:] == ["socketed"] and trust.trusted == 2
    # Another Mate replaces the estimate: vision is asked again.
    ctx.logs.mates = 0
    prims["Mate_force"].execute(ctx)
    assert not aligned_by_exploration(ctx)
    assert trust.evaluate("target_aim", ctx).value is False
