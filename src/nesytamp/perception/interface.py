"""The interface the forward flow and the primitives use to perceive."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from nesytamp.values import PoseEstimate, PredicateValue

if TYPE_CHECKING:
    from nesytamp.execution.backend import RGBDFrame
    from nesytamp.execution.primitive import TaskContext


class Perception(Protocol):
    """Neural predicates with confidences, and screw-pose estimates, from sensed data only.

    ``evaluate`` is called by the forward flow for neural predicates only (non-neural ones come
    from the flow's own belief). A vision predicate captures a fresh frame from
    ``ctx.backend``; a force predicate reads the contact record the last primitive left in
    ``ctx.logs``. Every value carries ``input_ref``: the stored sensor sample it came from.
    """

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        """Perceive ``predicate`` now. ``None`` means the modality has nothing to observe it
        from at this moment (e.g. ``disassembled`` before the spindle ever turned): the flow
        then keeps its belief for that atom."""
        ...

    def estimate_pose_vision(self, frame: RGBDFrame, ctx: TaskContext) -> PoseEstimate: ...

    def estimate_pose_force(self, probe: object, ctx: TaskContext) -> PoseEstimate: ...
