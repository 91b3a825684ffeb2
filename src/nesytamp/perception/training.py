"""Training: from scratch (pretraining) and fine-tuning the served version on new samples.

Losses are the paper's: a pose model minimises the squared error of its target (the mean over
target components of ``((target - output) / scale)^2``: ½‖p_true − p_B‖² up to constant
factors, in the target units of ``nesytamp.perception.features`` weighted by the spec's
``target_scale``); a
classifier minimises cross-entropy against its (possibly flipped) label. Adam, mini-batches.

A vision classifier computes its class from regressed tip geometry
(``models.GeometryClassifierNet``). When its dataset carries that geometry (``ArrayDataset.aux``:
pretraining data, labelled from the twin's oracle truth) the loss adds
``GEOMETRY_WEIGHT`` x the smooth-L1 error of the geometry in units of the spec's
``geometry_scale`` (quadratic within half a unit): the class label alone says on which side of a
1-mm boundary a frame lies, the geometry says how far, which is what makes the boundary
learnable from a few thousand frames (target_aim 89 % -> 97 % held-out at 128 px, measured
with the same data). Fine-tuning data (relabelled predicates) has no geometry: cross-entropy
only, through the same geometry.

Determinism: the same seed, data and thread count give bit-identical weights. Initial weights
come from torch's global RNG, seeded under a module lock (other threads' inference uses no
RNG); batch order comes from a private ``torch.Generator``; the models have no dropout.
``cfg.threads`` is the intra-op thread count of the training (``perception.threads``: the
calling thread's, given back after; None = as the thread is). A fine-tune takes 1
(``FinetuneConfig``), so that an update makes the same weights in a task loop, in a Ray worker
and on a host with more cores.

Fine-tuning (``finetune``) — the update procedure of the continual-learning loop: start from the
weights currently served for the model and train Adam over the new samples plus any ``replay``
samples, in batches of ``batch_size`` (16), with the ``FinetuneConfig`` that
``FinetunePolicy`` gives the model's task:

- pose estimators (regression on cross-modal labels, which are as good as the other modality's
  estimate): 40 epochs at 3e-3, the pretraining rate. Measured on the 149 cross-modal
  vision_pose samples a paper-mode run on the default scenario collected (train on its first
  75, test on the 74 collected after them): the served model's lateral error on the later
  samples went 1.14 mm → 1.06 mm at 20 epochs / 3e-4 (the bias the camera and the tool wear
  give barely moved), 0.80 mm at 40 / 1e-3, 0.52 mm at 40 / 3e-3;
- classifiers (labels from flips, a fair share of them wrong, and mostly of one class): 20
  epochs at 3e-4, a tenth of the pretraining rate, so 75 such labels adapt the model without
  erasing what pretraining taught it. At 40 / 3e-3 a paper-mode run's first target_aim update
  learnt "aimed" nearly everywhere (SUS 92 % → 48 % over the next 40 tasks, most of them now
  blocked before Mate_vision); at 20 / 3e-4 the same update took SUS to 100 %.

``finetune`` returns an unregistered ``Candidate``; the caller registers, gates and promotes it.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from nesytamp.errors import NesytampError, UnknownNameError
from nesytamp.perception.registry import Candidate, LoadedModel, ModelRegistry
from nesytamp.perception.specs import ModelSpec, TaskType, get_spec
from nesytamp.perception.threads import torch_threads

if TYPE_CHECKING:
    from nesytamp.learning.samples import Sample
    from nesytamp.perception.store import SensorStore

_SEED_LOCK = threading.Lock()
GEOMETRY_WEIGHT = 1.0
GEOMETRY_BETA = 0.5  # smooth-L1: quadratic below half a scale unit, linear beyond


class TrainingError(NesytampError, ValueError):
    """Training data that cannot train the model (empty, wrong shapes, wrong record kind)."""


@dataclass(frozen=True)
class TrainConfig:
    """Pretraining hyper-parameters (from scratch)."""

    epochs: int = 40
    batch_size: int = 64
    lr: float = 3e-3  # Adam; the small nets here train stably at this rate
    weight_decay: float = 0.0
    lr_decay: bool = True  # cosine decay to 5% of lr over the epochs: steadier final weights
    threads: int | None = None
    # Linear warm-up of the rate over the first epochs (0 = none): the geometry classifiers
    # at 4e-3 sometimes lost the head in the first steps and never found it again.
    warmup_epochs: float = 0.0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(f"TrainConfig: epochs and batch_size must be >= 1, got {self}")
        if not (self.lr > 0 and self.weight_decay >= 0):
            raise ValueError(f"TrainConfig: lr must be > 0 and weight_decay >= 0, got {self}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"TrainConfig.threads: must be >= 1 or None, got {self.threads}")
        if not 0.0 <= self.warmup_epochs < self.epochs:
            raise ValueError(
                f"TrainConfig.warmup_epochs: must be in [0, epochs), got {self.warmup_epochs}"
            )


@dataclass(frozen=True)
class FinetuneConfig:
    """Continual-learning update hyper-parameters (see the module docstring)."""

    epochs: int = 20
    batch_size: int = 16
    lr: float = 3e-4
    weight_decay: float = 0.0
    threads: int | None = 1  # the same weights wherever the update runs (module docstring)

    def __post_init__(self) -> None:
        TrainConfig(self.epochs, self.batch_size, self.lr, self.weight_decay, False, self.threads)

    def as_train_config(self) -> TrainConfig:
        return TrainConfig(
            self.epochs, self.batch_size, self.lr, self.weight_decay, False, self.threads
        )


@dataclass(frozen=True)
class FinetunePolicy:
    """The ``FinetuneConfig`` of each kind of model (see the module docstring for why)."""

    pose: FinetuneConfig = FinetuneConfig(epochs=40, lr=3e-3)
    classifier: FinetuneConfig = FinetuneConfig(epochs=20, lr=3e-4)

    def for_spec(self, spec: ModelSpec) -> FinetuneConfig:
        return self.classifier if spec.task is TaskType.CLASSIFIER else self.pose


# Named fine-tuning policies (``RunConfig.finetune``): ``default`` is the one above; the others
# are gentler readings of the paper's "incremental model update" (which names no epochs or
# rate), to measure whether paper mode's fate depends on how hard an update trains.
FINETUNE_POLICIES: dict[str, FinetunePolicy] = {
    "default": FinetunePolicy(),
    "epochs_5": FinetunePolicy(
        pose=FinetuneConfig(epochs=5, lr=3e-3), classifier=FinetuneConfig(epochs=5, lr=3e-4)
    ),
    "epochs_1": FinetunePolicy(
        pose=FinetuneConfig(epochs=1, lr=3e-3), classifier=FinetuneConfig(epochs=1, lr=3e-4)
    ),
    "lr_x0.1": FinetunePolicy(
        pose=FinetuneConfig(epochs=40, lr=3e-4), classifier=FinetuneConfig(epochs=20, lr=3e-5)
    ),
}


def finetune_policy(name: str) -> FinetunePolicy:
    """The policy called ``name``; KeyError listing the names."""
    try:
        return FINETUNE_POLICIES[name]
    except KeyError:
        raise UnknownNameError("fine-tuning policy", name, sorted(FINETUNE_POLICIES)) from None


@dataclass(frozen=True)
class ArrayDataset:
    """Featurised inputs ``x`` (N, *input_shape) float32 and targets ``y``: (N, output_dim)
    float32 for a pose model, (N,) int64 class indices for a classifier; ``aux`` (N, G) float32
    (optional): a geometry classifier's geometry targets (``ModelSpec.geometry_target``)."""

    x: np.ndarray
    y: np.ndarray
    aux: np.ndarray | None = None

    def __post_init__(self) -> None:
        if len(self.x) != len(self.y):
            raise TrainingError(f"dataset: {len(self.x)} inputs but {len(self.y)} targets")
        if not np.isfinite(self.x).all():
            raise TrainingError("dataset: inputs contain NaN or Inf")
        if self.aux is not None:
            if self.aux.ndim != 2 or len(self.aux) != len(self.x):
                raise TrainingError(
                    f"dataset: geometry targets {self.aux.shape} for {len(self.x)} inputs"
                )
            if not np.isfinite(self.aux).all():
                raise TrainingError("dataset: geometry targets contain NaN or Inf")

    def __len__(self) -> int:
        return len(self.x)

    def digest(self) -> str:
        """sha256 of inputs and targets: the card's ``training_data_hash``."""
        h = hashlib.sha256()
        for a in (self.x, self.y) if self.aux is None else (self.x, self.y, self.aux):
            a = np.ascontiguousarray(a)
            h.update(str((a.dtype.str, a.shape)).encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def check(self, spec: ModelSpec) -> None:
        if len(self) == 0:
            raise TrainingError(f"{spec.name}: empty dataset")
        if tuple(self.x.shape[1:]) != spec.input_shape:
            raise TrainingError(
                f"{spec.name}: inputs are {self.x.shape[1:]}, the model needs {spec.input_shape}"
            )
        if spec.task is TaskType.POSE:
            if self.y.shape[1:] != (spec.output_dim,):
                raise TrainingError(
                    f"{spec.name}: pose targets are {self.y.shape[1:]}, need ({spec.output_dim},)"
                )
        elif self.y.ndim != 1 or not np.isin(self.y, (0, 1)).all():
            raise TrainingError(f"{spec.name}: classifier targets must be 0/1 class indices")
        if self.aux is not None:
            if spec.geometry_scale is None:
                raise TrainingError(f"{spec.name}: has geometry targets but regresses none")
            if self.aux.shape[1] != len(spec.geometry_scale):
                raise TrainingError(
                    f"{spec.name}: geometry targets are {self.aux.shape[1:]}, "
                    f"need ({len(spec.geometry_scale)},)"
                )

    @classmethod
    def concat(cls, parts: Sequence[ArrayDataset]) -> ArrayDataset:
        """One dataset of ``parts``; geometry targets are kept if every part has them, dropped
        if none has (a part with and one without is an error: a silent mix would train the
        geometry on part of the data only)."""
        with_aux = [p.aux is not None for p in parts]
        if any(with_aux) and not all(with_aux):
            raise TrainingError("concat: some parts have geometry targets and some do not")
        aux = np.concatenate([p.aux for p in parts]) if all(with_aux) and parts else None
        return cls(np.concatenate([p.x for p in parts]), np.concatenate([p.y for p in parts]), aux)


def _tensors(spec: ModelSpec, data: ArrayDataset) -> tuple[torch.Tensor, torch.Tensor]:
    x = torch.from_numpy(np.ascontiguousarray(data.x, dtype=np.float32))
    if spec.task is TaskType.POSE:
        y = torch.from_numpy(np.ascontiguousarray(data.y, dtype=np.float32))
    else:
        y = torch.from_numpy(np.ascontiguousarray(data.y, dtype=np.int64))
    return x, y


def _loss(spec: ModelSpec, out: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    if spec.task is TaskType.POSE:
        if spec.target_scale is None:
            return F.mse_loss(out, y)
        scale = torch.tensor(spec.target_scale, dtype=out.dtype)
        return F.mse_loss(out / scale, y / scale)
    return F.cross_entropy(out, y)


def _geometry_loss(spec: ModelSpec, g: torch.Tensor, aux: torch.Tensor) -> torch.Tensor:
    scale = torch.tensor(spec.geometry_scale, dtype=g.dtype)
    return F.smooth_l1_loss(g / scale, aux / scale, beta=GEOMETRY_BETA)


def _geometric(module: nn.Module, spec: ModelSpec, data: ArrayDataset) -> bool:
    """Whether training on ``data`` fits ``module``'s geometry too (see the module doc)."""
    if data.aux is None:
        return False
    if not callable(getattr(module, "geometry", None)):
        raise TrainingError(f"{spec.name}: the dataset has geometry targets, the model has none")
    return True


def evaluate(spec: ModelSpec, module: nn.Module, data: ArrayDataset) -> dict[str, float]:
    """Loss and task metrics of ``module`` on ``data`` (eval mode, no gradients).

    Classifier: ``loss``, ``accuracy``, ``ece`` (expected calibration error of the confidence
    max(p0, p1) over 10 equal-width bins); with geometry targets also ``err_uv_mm_median`` /
    ``err_h_mm_median`` (lateral and height error of the regressed geometry). Pose: ``loss``,
    ``err_xy_mm_median`` / ``_p95`` (planar distance; the target's xy is in mm, and a rotation
    preserves distances), ``err_z_mm_median``, and for ``vision_pose``
    ``err_theta_deg_median`` (hex angle, modulo 60°).
    """
    data.check(spec)
    x, y = _tensors(spec, data)
    was_training = module.training
    module.eval()
    geometric = _geometric(module, spec, data)
    with torch.inference_mode():
        if geometric:
            parts = [module.geometry(x[i : i + 256]) for i in range(0, len(x), 256)]
            out = torch.cat([p[0] for p in parts])
            geo = torch.cat([p[1] for p in parts]).double().numpy()
        else:
            out = torch.cat([module(x[i : i + 256]) for i in range(0, len(x), 256)])
        loss = float(_loss(spec, out, y))
    module.train(was_training)
    metrics = {"loss": loss, "n": float(len(x))}
    if geometric:
        t = np.asarray(data.aux, dtype=float)
        metrics["err_uv_mm_median"] = float(
            np.median(np.hypot(geo[:, 0] - t[:, 0], geo[:, 1] - t[:, 1]))
        )
        metrics["err_h_mm_median"] = float(np.median(np.abs(geo[:, 2] - t[:, 2])))
    if spec.task is TaskType.CLASSIFIER:
        p = torch.softmax(out.double(), dim=1).numpy()
        # A row with a non-finite output (a broken candidate) is wrong and falls in no bin:
        # argmax of NaNs would otherwise name class 0 and count as right where y is 0.
        finite = np.isfinite(p).all(axis=1)
        pred = p.argmax(axis=1)
        conf = np.where(finite, p.max(axis=1), 0.0)
        correct = (pred == y.numpy()) & finite
        bins = np.where(finite, np.minimum((conf - 0.5) / 0.05, 9), -1).astype(int)  # 10 bins
        ece = sum(
            abs(correct[bins == b].mean() - conf[bins == b].mean()) * (bins == b).mean()
            for b in range(10)
            if (bins == b).any()
        )
        metrics |= {"accuracy": float(correct.mean()), "ece": float(ece)}
    else:
        o, t = out.double().numpy(), y.double().numpy()
        exy = np.hypot(o[:, 0] - t[:, 0], o[:, 1] - t[:, 1])
        ez = np.abs(o[:, 2] - t[:, 2])
        metrics |= {
            "err_xy_mm_median": float(np.median(exy)),
            "err_xy_mm_p95": float(np.percentile(exy, 95)),
            "err_z_mm_median": float(np.median(ez)),
        }
        if spec.output_dim == 5:
            d = np.arctan2(o[:, 4], o[:, 3]) - np.arctan2(t[:, 4], t[:, 3])
            d = np.abs((d + np.pi) % (2 * np.pi) - np.pi) / 6.0  # 6θ space -> θ
            metrics["err_theta_deg_median"] = float(np.degrees(np.median(d)))
    return metrics


def train(
    model_name: str,
    dataset: ArrayDataset,
    cfg: TrainConfig,
    seed: int,
    init: Mapping[str, torch.Tensor] | nn.Module | None = None,
    on_epoch: Callable[[int, float], None] | None = None,
) -> tuple[nn.Module, dict[str, float]]:
    """Train ``model_name`` on ``dataset``; returns (module in eval mode, metrics).

    ``init``: start from these weights (a state dict or a module; copied, never modified)
    instead of a fresh initialisation from ``seed``. ``on_epoch(epoch, mean_loss)`` is called
    after each epoch (progress bars). Metrics: ``loss_initial`` / ``loss_final`` on the whole
    dataset before / after, ``epochs``, ``n``, ``seconds``, plus ``evaluate``'s figures on the
    training data prefixed ``train_``.
    """
    spec = get_spec(model_name)
    dataset.check(spec)
    with torch_threads(cfg.threads):
        return _train(spec, dataset, cfg, seed, init, on_epoch)


def _train(
    spec: ModelSpec,
    dataset: ArrayDataset,
    cfg: TrainConfig,
    seed: int,
    init: Mapping[str, torch.Tensor] | nn.Module | None,
    on_epoch: Callable[[int, float], None] | None,
) -> tuple[nn.Module, dict[str, float]]:
    if init is None:
        with _SEED_LOCK:
            torch.manual_seed(seed)
            module = spec.build()
    else:
        state = init.state_dict() if isinstance(init, nn.Module) else init
        module = spec.from_state({k: v.detach().clone() for k, v in state.items()})
    t0 = time.perf_counter()
    x, y = _tensors(spec, dataset)
    geometric = _geometric(module, spec, dataset)
    aux = torch.from_numpy(np.ascontiguousarray(dataset.aux, np.float32)) if geometric else None
    loss_initial = evaluate(spec, module, dataset)["loss"]
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(module.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = -(-len(x) // cfg.batch_size)
    total = cfg.epochs * steps_per_epoch
    warm = cfg.warmup_epochs * steps_per_epoch

    def rate(step: int) -> float:
        f = 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(step, total) / total))
        f = f if cfg.lr_decay else 1.0
        return f * min(1.0, (step + 1) / warm) if warm > 0 else f

    sched = (
        torch.optim.lr_scheduler.LambdaLR(opt, rate)
        if cfg.lr_decay or cfg.warmup_epochs > 0
        else None
    )
    module.train()
    for epoch in range(cfg.epochs):
        order = torch.randperm(len(x), generator=gen)
        running = 0.0
        for i in range(0, len(x), cfg.batch_size):
            idx = order[i : i + cfg.batch_size]
            opt.zero_grad(set_to_none=True)
            if aux is not None:
                logits, g = module.geometry(x[idx])
                loss = _loss(spec, logits, y[idx]) + GEOMETRY_WEIGHT * _geometry_loss(
                    spec, g, aux[idx]
                )
            else:
                loss = _loss(spec, module(x[idx]), y[idx])
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            running += loss.item() * len(idx)
        if on_epoch is not None:
            on_epoch(epoch, running / len(x))
    module.eval()
    final = evaluate(spec, module, dataset)
    metrics = {
        "loss_initial": loss_initial,
        "loss_final": final["loss"],
        "epochs": float(cfg.epochs),
        "n": float(len(x)),
        "seconds": time.perf_counter() - t0,
        **{f"train_{k}": v for k, v in final.items() if k not in ("loss", "n")},
    }
    return module, metrics


def dataset_from_samples(
    spec: ModelSpec, samples: Sequence[Sample], store: SensorStore
) -> ArrayDataset:
    """Featurise the stored inputs of ``samples`` and turn their labels into targets (a world
    pose label becomes the model's relative target using the capture metadata)."""
    xs, ys = [], []
    for s in samples:
        if s.model != spec.name:
            raise TrainingError(f"sample for {s.model!r} given to {spec.name!r} ({s.input_ref})")
        stored = store.get(s.input_ref)
        if stored.kind != spec.record_kind:
            raise TrainingError(
                f"{spec.name}: input {s.input_ref} is a {stored.kind!r} record, "
                f"the model reads {spec.record_kind!r}"
            )
        xs.append(spec.featurise(stored.arrays, stored.meta))
        ys.append(spec.target(s.label, stored.meta))
    if not xs:
        raise TrainingError(f"{spec.name}: no samples")
    return ArrayDataset(np.stack(xs), np.stack(ys))


def finetune(
    registry: ModelRegistry,
    model_name: str,
    samples: Sequence[Sample],
    store: SensorStore,
    cfg: FinetuneConfig | FinetunePolicy,
    seed: int,
    replay: Sequence[Sample] | None = None,
) -> Candidate:
    """Fine-tune the served version of ``model_name`` on ``samples`` (+ ``replay``), with
    ``cfg`` or, for a ``FinetunePolicy``, the config it gives this model.

    Returns an unregistered Candidate whose parent is the served version. Metrics:
    ``loss_before`` / ``loss_after`` on the new samples, ``n_new``, ``n_replay``, ``seconds``.
    Safe to call from a background thread while the task loop keeps using the served model.
    """
    spec = registry.spec(model_name)
    if isinstance(cfg, FinetunePolicy):
        cfg = cfg.for_spec(spec)
    base: LoadedModel = registry.current(model_name)
    new = dataset_from_samples(spec, samples, store)
    parts = [new]
    if replay:
        parts.append(dataset_from_samples(spec, replay, store))
    data = ArrayDataset.concat(parts)
    before = evaluate(spec, base.module, new)["loss"]
    module, metrics = train(model_name, data, cfg.as_train_config(), seed, init=base.module)
    after = evaluate(spec, module, new)["loss"]
    return Candidate(
        model=model_name,
        parent_version=base.version,
        state={k: v.detach().clone() for k, v in module.state_dict().items()},
        training_data_hash=data.digest(),
        metrics={
            "loss_before": before,
            "loss_after": after,
            "n_new": float(len(new)),
            "n_replay": float(len(data) - len(new)),
            "seconds": metrics["seconds"],
        },
        train_config={"kind": "finetune", "seed": seed, **asdict(cfg)},
    )


def candidate_from_training(
    model_name: str,
    module: nn.Module,
    data: ArrayDataset,
    metrics: Mapping[str, float],
    cfg: TrainConfig,
    seed: int,
    extra_config: Mapping[str, Any] | None = None,
) -> Candidate:
    """Wrap a model trained from scratch (pretraining) as a root Candidate (no parent)."""
    return Candidate(
        model=model_name,
        parent_version=None,
        state={k: v.detach().clone() for k, v in module.state_dict().items()},
        training_data_hash=data.digest(),
        metrics=dict(metrics),
        train_config={"kind": "pretrain", "seed": seed, **asdict(cfg), **(extra_config or {})},
    )


class HeldOutEvaluator:
    """Held-out loss for the continual updater's gate (``learning.training.updater.Evaluator``): the
    training loss of ``evaluate`` (MSE of the pose target / cross-entropy) of the served model
    and of a candidate on the same samples, inputs read from ``store``. Lower is better."""

    def __init__(self, registry: ModelRegistry, store: SensorStore) -> None:
        self.registry = registry
        self.store = store

    def served_loss(self, model_name: str, samples: Sequence[Sample]) -> float:
        served = self.registry.current(model_name)
        data = dataset_from_samples(served.spec, samples, self.store)
        return evaluate(served.spec, served.module, data)["loss"]

    def candidate_loss(self, candidate: Candidate, samples: Sequence[Sample]) -> float:
        spec = self.registry.spec(candidate.model)
        data = dataset_from_samples(spec, samples, self.store)
        return evaluate(spec, candidate.loaded(spec).module, data)["loss"]
