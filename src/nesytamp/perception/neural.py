"""``NeuralPerception``: the forward flow's ``Perception`` over the served models.

Every input a model reads is first written to the sensor store, and the value returned carries
its ``input_ref`` and the ``model_version`` that produced it, so the backward learning flow can
relabel exactly that input and know which model it corrects. Perception reads the robot only
through ``ctx.backend`` (``RobotBackend``) and the records primitives left in ``ctx.logs``; a
simulator's oracles are out of its reach.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from nesytamp.errors import NesytampError
from nesytamp.execution.backend import RGBDFrame
from nesytamp.execution.records import ForceProbe, VisionCapture
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import TaskType, check_domain
from nesytamp.perception.store import SensorStore
from nesytamp.values import Modality, PoseEstimate, PredicateValue

if TYPE_CHECKING:
    from nesytamp.domain import Domain
    from nesytamp.execution.context import TaskContext


class PerceptionInputError(NesytampError, TypeError):
    """A record of the wrong type where a model expects its input (e.g.
    ``ctx.logs.records["Insert"]`` is not an ``InsertRecord``)."""


def _camera_pose(backend: Any) -> tuple[float, ...] | None:
    """The camera's believed world pose, when the backend offers ``camera_pose()`` (not part of
    ``RobotBackend``: a real cell may only know its hand-eye calibration)."""
    fn = getattr(backend, "camera_pose", None)
    return None if fn is None else tuple(float(v) for v in fn())


class NeuralPerception:
    """Neural predicates and pose estimates from the models served by ``registry``.

    - vision predicates (``above_screw``, ``target_aim``) capture a fresh frame from
      ``ctx.backend`` at the current TCP;
    - force predicates read the last record of their primitive in ``ctx.logs.records``
      (``socketed`` <- ``records["Insert"]``, an ``InsertRecord``; ``disassembled`` <-
      ``records["Disassemble"]``, an ``UnscrewRecord``) and give ``None`` while there is none
      (nothing was sensed that could tell);
    - ``estimate_pose_vision(frame, ctx)`` must be called with the tool still where ``frame``
      was captured (the TCP pose is read from the backend to place the estimate in the world);
    - ``estimate_pose_force(probe, ctx)`` reads a ``ForceProbe``.
    Stored inputs get ``task_id`` and ``screw_id`` in their metadata. Construction loads every
    served model (NoModelError / CheckpointError if one is missing or unsound).
    """

    def __init__(
        self, registry: ModelRegistry, store: SensorStore, domain: Domain | None = None
    ) -> None:
        if domain is None:
            from nesytamp.domain import load_domain

            domain = load_domain()
        check_domain(domain, registry.specs)
        self.registry = registry
        self.store = store
        self.domain = domain
        # Load every served model now: a missing or unsound one is an error at start-up
        # (NoModelError / CheckpointError naming it), not in the middle of a task.
        for name in sorted(registry.specs):
            registry.current(name)

    def _meta(self, ctx: TaskContext) -> dict[str, Any]:
        return {"task_id": ctx.task.task_id, "screw_id": ctx.task.screw_id}

    def _capture(self, ctx: TaskContext, frame: RGBDFrame | None = None) -> VisionCapture:
        if frame is None:
            frame = ctx.backend.capture_rgbd()
        return VisionCapture(frame, ctx.backend.tcp_pose(), _camera_pose(ctx.backend))

    def _run(self, name: str, record: Any, ctx: TaskContext):
        arrays, meta = record.to_arrays()
        ref = self.store.put(record.KIND, arrays, {**meta, **self._meta(ctx)})
        model = self.registry.current(name)  # one complete version for this whole inference
        x = model.spec.featurise(arrays, meta)
        return model, ref, meta, x

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        """p_true of a neural predicate now; ``None`` if a force predicate's primitive has not
        left a record yet."""
        if not self.domain.is_neural(predicate):
            raise ValueError(f"{predicate!r} is not a neural predicate of the domain")
        spec = self.registry.spec(predicate)
        if spec.modality is Modality.VISION:
            record: Any = self._capture(ctx)
        else:
            record = ctx.logs.records.get(spec.log_key)
            if record is None:
                return None
            if not isinstance(record, spec.record_type()):
                raise PerceptionInputError(
                    f"{predicate}: ctx.logs.records[{spec.log_key!r}] is a "
                    f"{type(record).__name__}, expected {spec.record_type().__name__}"
                )
        model, ref, _, x = self._run(predicate, record, ctx)
        p_true = float(model.proba(x)[1])
        return PredicateValue(predicate, p_true >= 0.5, p_true, spec.modality, ref, model.version)

    def _pose(self, name: str, record: Any, ctx: TaskContext) -> PoseEstimate:
        model, ref, meta, x = self._run(name, record, ctx)
        if model.spec.task is not TaskType.POSE:
            raise TypeError(f"{name} is not a pose model")
        pose = model.spec.decode(model.forward(x), meta)
        return PoseEstimate(pose, model.spec.modality, model.version, ref)

    def estimate_pose_vision(self, frame: RGBDFrame, ctx: TaskContext) -> PoseEstimate:
        """f_V: the screw pose (world) seen in ``frame`` from the current TCP."""
        if not isinstance(frame, RGBDFrame):
            raise PerceptionInputError(
                f"vision_pose needs an RGBDFrame, got {type(frame).__name__}"
            )
        return self._pose("vision_pose", self._capture(ctx, frame), ctx)

    def estimate_pose_force(self, probe: object, ctx: TaskContext) -> PoseEstimate:
        """f_F: the screw pose (world) from exploratory touches; θ is the probe centre's."""
        if not isinstance(probe, ForceProbe):
            raise PerceptionInputError(f"force_pose needs a ForceProbe, got {type(probe).__name__}")
        return self._pose("force_pose", probe, ctx)

    def served_versions(self) -> Mapping[str, str | None]:
        """model name -> the version served now (for traces and reports)."""
        return {n: self.registry.current_version(n) for n in self.registry.specs}
