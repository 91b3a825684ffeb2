"""Hand-made traces for the learning tests: the paper's worked case and variants."""

from __future__ import annotations

from nesytamp.domain import Domain
from nesytamp.execution.primitive import OutcomeStatus, PrimitiveOutcome
from nesytamp.trace import EffectCheck, StepKind, StepRecord, TaskStatus, Trace
from nesytamp.values import Modality, PoseEstimate, PredicateValue

VISION_POSE = PoseEstimate((0.1030, 0.2010, 0.05, 0.1), Modality.VISION, "vision_pose@0", "rgbd/1")
FORCE_POSE = PoseEstimate((0.1002, 0.2001, 0.05, 0.3), Modality.FORCE, "force_pose@0", "ft/mate/3")
COARSE_POSE = PoseEstimate((0.1, 0.2, 0.05, 0.0), Modality.SYMBOLIC)


def pv(
    name: str, p_true: float, ref: str | None, modality: Modality | None = None
) -> PredicateValue:
    mod = modality or (Modality.FORCE if name in ("socketed", "disassembled") else Modality.VISION)
    return PredicateValue(name, p_true >= 0.5, p_true, mod, ref, f"{name}@0")


def sym(name: str, value: bool) -> PredicateValue:
    return PredicateValue.symbolic(name, value)


class TraceBuilder:
    """Appends StepRecords with consistent indices, plans and replans counts."""

    def __init__(self, domain: Domain, task_id: str = "t0") -> None:
        self.domain = domain
        self.task_id = task_id
        self.steps: list[StepRecord] = []
        self.plans: list[tuple[str, ...]] = []
        self.replans = 0
        self._plan_index = 0

    def plan(self, *names: str) -> TraceBuilder:
        if self.plans:
            self.replans += 1
        self.plans.append(tuple(names))
        self._plan_index = 0
        return self

    def step(
        self,
        primitive: str,
        pre: dict[str, PredicateValue],
        *,
        pose: PoseEstimate | None = None,
        effect: dict[str, PredicateValue] | None = None,
        status: OutcomeStatus = OutcomeStatus.DONE,
        precondition_failed: tuple[str, ...] = (),
    ) -> TraceBuilder:
        kind = StepKind.PRECONDITION_FAILED if precondition_failed else StepKind.EXECUTED
        outcome = check = None
        if kind is StepKind.EXECUTED:
            outcome = PrimitiveOutcome(status, pose_estimate=pose)
            if effect is not None:
                expected = self.domain.verified_expectations(primitive)
                ok = all(v.value == expected[n] for n, v in effect.items())
                check = EffectCheck(expected, effect, ok)
        self.steps.append(
            StepRecord(
                index=len(self.steps),
                primitive=primitive,
                kind=kind,
                state_before=self.domain.state([]),
                preconditions=pre,
                plan=self.plans[-1],
                plan_index=self._plan_index,
                replans_before=self.replans,
                outcome=outcome,
                effect_check=check,
                pose_estimate=pose,
                failed_preconditions=precondition_failed,
            )
        )
        self._plan_index += 1
        return self

    def build(
        self, status: TaskStatus = TaskStatus.SUCCESS, final_pose: PoseEstimate | None = None
    ) -> Trace:
        return Trace(
            task_id=self.task_id,
            screw_id="s0",
            steps=tuple(self.steps),
            status=status,
            replans=self.replans,
            plans=tuple(self.plans),
            final_pose=final_pose,
        )


def worked_case(
    domain: Domain, target_aim_p: float = 0.62, above_screw_p: float = 0.81, task_id: str = "t0"
) -> Trace:
    """The paper's illustrative case: Move, Mate_vision, Insert (force: not socketed) → replan →
    Mate_force, Insert, Disassemble succeed. ``*_p`` are p_true of Insert's first preconditions."""
    b = TraceBuilder(domain, task_id)
    b.plan("Move", "Mate_vision", "Insert", "Disassemble")
    b.step(
        "Move",
        {"have_coarse_pose": sym("have_coarse_pose", True), "near_screw": sym("near_screw", False)},
        pose=COARSE_POSE,
    )
    b.step(
        "Mate_vision",
        {
            "pattern": sym("pattern", False),
            "near_screw": sym("near_screw", True),
            "target_aim": pv("target_aim", 0.08, "rgbd/0"),
        },
        pose=VISION_POSE,
    )
    b.step(
        "Insert",
        {
            "target_aim": pv("target_aim", target_aim_p, "rgbd/2"),
            "above_screw": pv("above_screw", above_screw_p, "rgbd/2"),
        },
        pose=VISION_POSE,
        effect={"socketed": pv("socketed", 0.1, "ft/insert/2")},
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step(
        "Mate_force",
        {
            "pattern": sym("pattern", True),
            "near_screw": sym("near_screw", True),
            "above_screw": pv("above_screw", 0.2, "rgbd/3"),
            "target_aim": pv("target_aim", 0.3, "rgbd/3"),
        },
        pose=FORCE_POSE,
    )
    b.step(
        "Insert",
        {
            "target_aim": pv("target_aim", 0.9, "rgbd/4"),
            "above_screw": pv("above_screw", 0.95, "rgbd/4"),
        },
        pose=FORCE_POSE,
        effect={"socketed": pv("socketed", 0.97, "ft/insert/4")},
    )
    b.step(
        "Disassemble",
        {
            "socketed": pv("socketed", 0.97, "ft/insert/4"),
            "disassembled": pv("disassembled", 0.05, "ft/insert/4"),
        },
        effect={"disassembled": pv("disassembled", 0.99, "ft/dis/5")},
    )
    return b.build(TaskStatus.SUCCESS, FORCE_POSE)
