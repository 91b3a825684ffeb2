"""What a pretraining run makes and how: the data generators and their counts, which models
each generator's records train, how each model is trained (``PretrainConfig``), and the one
error of pretraining (``PretrainError``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from nesytamp.domain.predicates import get_predicate, neural_predicates
from nesytamp.errors import NesytampError
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.training import TrainConfig

KIND_CODES = {"vision": 1, "probe": 2, "insert": 3, "unscrew": 4, "vision_mount": 5}
# The vision pose model is trained and judged on frames with the socket tip this far above the
# head top (m), where Mate_vision looks from: closer, the head leaves the view; farther, a pixel
# spans too much.
APPROACH_MIN_M = 0.010
APPROACH_MAX_M = 0.050


def at_approach_height(height_m: float) -> bool:
    """Whether a frame taken with the tip ``height_m`` above the head is one the vision pose
    model is trained and judged on."""
    return APPROACH_MIN_M <= height_m <= APPROACH_MAX_M


# Which generator's records train the pose models (a classifier's: its predicate's definition).
POSE_SOURCES: Mapping[str, tuple[str, ...]] = {"vision_pose": ("vision",), "force_pose": ("probe",)}


def model_sources(name: str) -> tuple[str, ...]:
    """The generators whose records train model ``name``."""
    if name in POSE_SOURCES:
        return POSE_SOURCES[name]
    return get_predicate(name).data_sources


class PretrainError(NesytampError, RuntimeError):
    """A pretraining run cannot proceed (existing output, a failed job, unusable data)."""


def default_train() -> dict[str, TrainConfig]:
    # Vision: thousands of frames, a CNN: few epochs of large batches. Force: a few hundred
    # records, small MLPs: many epochs of small batches (seconds either way). The geometry
    # classifiers (target_aim, above_screw) at 4e-3 with a 3-epoch warm-up: held out on 1,500
    # fresh nominal frames, target_aim reached 98.0-98.3 % over four seeds on 2,400 training
    # frames, 98.8-98.9 % on 3,300 (at 2e-3 without warm-up 96.2-98.3 %; without warm-up at
    # 4e-3 one seed in three lost the head for good: 89 %).
    by_kind = {
        "vision_region": TrainConfig(epochs=40, batch_size=64, lr=4e-3, warmup_epochs=3),
        "insert_trace": TrainConfig(epochs=150, batch_size=32, lr=2e-3),
        "unscrew_trace": TrainConfig(epochs=150, batch_size=32, lr=2e-3),
    }
    return {
        "vision_pose": TrainConfig(epochs=45, batch_size=64, lr=2e-3),
        "force_pose": TrainConfig(epochs=400, batch_size=16, lr=2e-3, weight_decay=1e-4),
        **{name: by_kind[p.model] for name, p in neural_predicates().items()},
    }


@dataclass(frozen=True)
class PretrainConfig:
    """How much data of each kind (and in what chunks), how to train, where to run.

    Default sizes fit ``nesytamp pretrain`` into 5 minutes on two cores: ~16 ms per frame,
    ~0.9 s per force probe, ~0.35 s per Insert, ~1.2 s per unscrew task on the twin. Vision
    frames are the cheap data and the vision classifiers' accuracy grows with them (see
    ``default_train``): 4,000 (3,250 for training).
    """

    n_vision: int = 4000
    n_probe: int = 150  # f_F: 0.18 mm median, 0.49 p95 on 100 fresh probes (60: 0.31 / 0.81)
    n_insert: int = 100
    n_unscrew: int = 25
    # Frames with the camera off its mounting, for the vision classifiers (datagen).
    n_vision_mount: int = 1500
    chunk: Mapping[str, int] = field(
        default_factory=lambda: {
            "vision": 150,
            "probe": 10,
            "insert": 15,
            "unscrew": 5,
            "vision_mount": 150,
        }
    )
    test_every: int = 5
    disturbance: str = "coarse"
    workers: int = 2
    train: Mapping[str, TrainConfig] = field(default_factory=default_train)

    def __post_init__(self) -> None:
        for name in ("n_vision", "n_probe", "n_insert", "n_unscrew", "n_vision_mount"):
            if getattr(self, name) < 0:
                raise ValueError(f"PretrainConfig.{name}: must be >= 0")
        if sorted(self.chunk) != sorted(KIND_CODES) or min(self.chunk.values()) < 1:
            raise ValueError(f"PretrainConfig.chunk: a size >= 1 for each of {sorted(KIND_CODES)}")
        if self.test_every < 2:
            raise ValueError("PretrainConfig.test_every: must be >= 2")
        if self.workers < 1:
            raise ValueError("PretrainConfig.workers: must be >= 1")
        unknown = sorted(set(self.train) - set(MODEL_SPECS))
        if unknown:
            raise ValueError(f"PretrainConfig.train: unknown models {unknown}")

    def counts(self) -> dict[str, int]:
        return {
            "vision": self.n_vision,
            "probe": self.n_probe,
            "insert": self.n_insert,
            "unscrew": self.n_unscrew,
            "vision_mount": self.n_vision_mount,
        }

    def scaled(self, factor: float) -> PretrainConfig:
        """The same run with every sample count times ``factor`` (at least one chunk each)."""
        from dataclasses import replace

        n = {k: max(self.chunk[k], round(v * factor)) if v else 0 for k, v in self.counts().items()}
        return replace(
            self,
            n_vision=n["vision"],
            n_probe=n["probe"],
            n_insert=n["insert"],
            n_unscrew=n["unscrew"],
            n_vision_mount=n["vision_mount"],
        )
