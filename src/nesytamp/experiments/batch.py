"""Many independent runs (seeds × scenarios × ablations): planned into run directories, run
one after the other in this process, or fanned out on Ray.

    specs = plan_runs(RunConfig(max_tasks=50), [load_scenario("all")], seeds=[0, 1],
                      ablations=parse_ablations("paper,improved"), out=Path("runs/ablations"))
    outcomes = run_batch(specs, workers=2)          # local Ray, 2 worker processes

Layout: one run → ``out`` itself; several → ``out/<scenario>/<ablation>/seed<k>`` (``base``
when no ablation is named). Each run directory is written by one run only (``ClosedLoopRun``),
so runs never share files and the worker count cannot change what a run writes: a run's
records depend on its ``RunConfig`` (seed included) alone.

Idempotent run directories: a finished run leaves ``complete.json`` (its configuration, the
digest of the code that ran it (``source_digest``), the attempt that finished it); planning the
same run again finds it and does not run it twice (status ``existing``) when both its
configuration and its code match; otherwise the run is run again in its directory (``replaced``
in its outcome says why). A run interrupted before ``complete.json`` (a worker killed, a crash)
is started afresh in the same directory; ``worker.json`` records the worker's pid and attempt
number.

Ray (``workers`` or ``ray_address`` given): a local Ray is started with ``num_cpus=workers``
on loopback only, without dashboard or usage statistics, and stopped afterwards; or the batch
joins the cluster at ``ray_address`` (at most ``workers`` runs in flight if given); a Ray
session the caller already started is used as it is (and left running). Each run is
one Ray task of one CPU; a task whose worker dies is retried up to ``max_retries`` times by Ray,
then reported ``failed`` (as is a run that raises: errors are not retried, they would repeat).
Without those flags the runs are executed here, in order, as plain function calls.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import socket
import time
import traceback
from collections.abc import Callable, Collection, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from nesytamp.allocator import fix_mmap_threshold
from nesytamp.atomic import write_text_atomic
from nesytamp.errors import NesytampError

if TYPE_CHECKING:
    from nesytamp.experiments.ablations import Ablation
    from nesytamp.experiments.scenarios import Scenario

COMPLETE_FILE = "complete.json"
WORKER_FILE = "worker.json"


class BatchError(NesytampError, RuntimeError):
    """The batch cannot be planned or started (two runs in one directory, a bad Ray address)."""


@dataclass(frozen=True)
class RunSpec:
    """One planned run: ``key`` names it in reports (``<scenario>/<ablation>/seed<k>``)."""

    key: str
    config: Any  # RunConfig (typed loosely: this module imports the harness lazily)
    out: str
    scenario: str
    ablation: str | None
    seed: int


@dataclass
class RunOutcome:
    """How one run ended. ``status``: ``done`` (ran now), ``existing`` (found finished on
    disk), ``failed`` (``error`` says why). ``attempt``: the attempt that finished it (1 = first
    try). ``iterations``: the per-iteration rows of its ``metrics.json``."""

    key: str
    out: str
    status: str
    attempt: int = 0
    error: str = ""
    tasks: int = 0
    iterations: list[dict[str, Any]] = field(default_factory=list)
    replaced: str = ""  # why a finished run found on disk was run again (config or code differ)
    removed_rate: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    cpu_s: float = 0.0  # CPU time of the run's process while it ran (all its threads)


def config_dict(config: Any) -> dict[str, Any]:
    """A RunConfig as JSON data, the disturbance resolved (what ``complete.json`` keeps)."""
    d = asdict(config)
    d["disturbance"] = asdict(config.disturbance_config())
    return json.loads(json.dumps(d))


def plan_runs(
    base: Any,
    scenarios: Sequence[Scenario],
    seeds: Sequence[int],
    ablations: Sequence[Ablation] | None,
    out: Path | str,
    keep: Collection[str] = (),
) -> list[RunSpec]:
    """Every (scenario, ablation, seed) combination of ``base`` (a RunConfig). A scenario's
    ``[run]`` table overrides ``base`` except for the fields in ``keep`` (those the user set
    explicitly); an ablation's overrides win over both."""
    if not scenarios or not seeds:
        raise BatchError("a batch needs at least one scenario and one seed")
    if len(set(seeds)) != len(seeds):
        raise BatchError(f"seeds repeat: {list(seeds)}")
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise BatchError(f"two scenarios share a name: {names}")
    out = Path(out)
    abl: list[Ablation | None] = list(ablations) if ablations else [None]
    single = len(scenarios) == 1 and len(seeds) == 1 and not ablations
    specs = []
    for sc in scenarios:
        for a in abl:
            for seed in seeds:
                cfg = dataclasses.replace(
                    base,
                    seed=seed,
                    scenario=sc.name,
                    disturbance=sc.run_disturbance,
                )
                extra = {k: v for k, v in sc.run.items() if k not in keep}
                cfg = dataclasses.replace(cfg, **extra)
                if a is not None:
                    cfg = a.apply(cfg)
                label = a.name if a is not None else "base"
                key = f"{sc.name}/{label}/seed{seed}"
                run_dir = out if single else out / sc.name / label / f"seed{seed}"
                specs.append(RunSpec(key, cfg, str(run_dir), sc.name, label, seed))
    return specs


def read_complete(out: Path) -> dict[str, Any] | None:
    """The ``complete.json`` of a finished run directory, or None."""
    try:
        return json.loads((out / COMPLETE_FILE).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise BatchError(f"{out / COMPLETE_FILE}: unreadable ({exc}); remove it to rerun") from None


def _from_disk(
    spec: RunSpec, status: str, attempt: int, wall_s: float, cpu_s: float = 0.0
) -> RunOutcome:
    metrics = json.loads((Path(spec.out) / "metrics.json").read_text())
    return RunOutcome(
        key=spec.key,
        out=spec.out,
        status=status,
        attempt=attempt,
        tasks=int(metrics["tasks"]),
        iterations=list(metrics["iterations"]),
        removed_rate={str(k): float(v) for k, v in metrics["removed_rate"].items()},
        wall_s=wall_s,
        cpu_s=cpu_s,
    )


def _write_atomic(path: Path, data: dict[str, Any]) -> None:
    write_text_atomic(path, json.dumps(data, indent=2))


def execute_run(spec: RunSpec, overwrite: bool = False) -> RunOutcome:
    """Run ``spec`` to its end in this process (see the module docstring for idempotence).
    Raises what the run raises. This is where a Ray worker's process starts working: the
    allocator is fixed here (``nesytamp.allocator``; idempotent)."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported in a worker
    fix_mmap_threshold()
    from nesytamp.experiments.closed_loop import ClosedLoopRun
    from nesytamp.experiments.protocol import run_protocol
    from nesytamp.perception.checkpoint import source_digest

    out = Path(spec.out)
    done = read_complete(out)
    replaced = ""
    if done is not None and not overwrite:
        same_config = done.get("config") == config_dict(spec.config)
        if same_config and done.get("source") == source_digest():
            return _from_disk(spec, "existing", int(done.get("attempt", 1)), 0.0)
        replaced = (
            "its configuration differs"
            if not same_config
            else f"its code differs (source {done.get('source')} → {source_digest()})"
        )
    attempt = 1
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):  # no earlier attempt
        attempt += int(json.loads((out / WORKER_FILE).read_text())["attempt"])
    t0, c0 = time.perf_counter(), time.process_time()
    run = ClosedLoopRun(spec.config, out, overwrite=True)
    worker = {"pid": os.getpid(), "host": socket.gethostname(), "attempt": attempt}
    _write_atomic(out / WORKER_FILE, worker | {"started": time.time()})
    run_protocol(run)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    _write_atomic(
        out / COMPLETE_FILE,
        {
            "key": spec.key,
            "config": config_dict(spec.config),
            "source": source_digest(),
            "attempt": attempt,
            "finished": time.time(),
            "wall_s": wall,
            "cpu_s": cpu,
        },
    )
    outcome = _from_disk(spec, "done", attempt, wall, cpu)
    outcome.replaced = replaced
    return outcome


def _failed(spec: RunSpec, exc: BaseException) -> RunOutcome:
    detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return RunOutcome(spec.key, spec.out, "failed", error=detail)


def _check_unique(specs: Sequence[RunSpec]) -> None:
    seen: dict[str, str] = {}
    for s in specs:
        d = str(Path(s.out).resolve())
        if d in seen:
            raise BatchError(f"runs {seen[d]!r} and {s.key!r} would share the directory {d}")
        seen[d] = s.key


def ray_env() -> dict[str, str]:
    """Environment of the Ray workers: headless MuJoCo, no usage statistics."""
    env = {"RAY_USAGE_STATS_ENABLED": "0", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    if "PYOPENGL_PLATFORM" in os.environ:
        env["PYOPENGL_PLATFORM"] = os.environ["PYOPENGL_PLATFORM"]
    return env


def _ray_environment(address: str | None) -> None:
    """What must be in the environment before ``ray`` is first imported (``start_ray``)."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    if address is None:
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"


def start_ray(workers: int | None, address: str | None) -> Any:
    """Start a local Ray (``num_cpus=workers``, loopback, no dashboard) or join ``address``.

    Loopback only: ``ray.init`` turns ``_node_ip_address="127.0.0.1"`` back into the machine's
    address (``services.resolve_ip_for_localhost``), and Ray's servers then listen on every
    interface. With ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (Ray's single-machine mode, read
    when ``ray`` is imported) the node's address is the loopback one and every server of the
    local instance listens on 127.0.0.1 only; the node's address is checked after start-up
    and a non-loopback one is a ``BatchError``."""
    _ray_environment(address)
    import ray

    runtime_env = {"env_vars": ray_env()}
    if address is not None:
        try:
            return ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise BatchError(f"cannot join the Ray cluster at {address!r}: {exc}") from None
    if workers is None or workers < 1:
        raise BatchError(f"workers must be >= 1 to start a local Ray, got {workers!r}")
    os.environ.pop("RAY_ADDRESS", None)  # "local": a new instance, never someone else's
    context = ray.init(
        address="local",
        num_cpus=workers,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        runtime_env=runtime_env,
        log_to_driver=False,
    )
    node_ip = ray.util.get_node_ip_address()
    if node_ip not in ("127.0.0.1", "::1"):
        ray.shutdown()
        raise BatchError(
            f"the local Ray came up on {node_ip}, not loopback (ray was imported before "
            "start_ray set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0)"
        )
    return context


def _run_on_ray(
    specs: Sequence[RunSpec],
    workers: int | None,
    address: str | None,
    max_retries: int,
    overwrite: bool,
    progress: Callable[[RunOutcome], None] | None,
) -> dict[str, RunOutcome]:
    _ray_environment(address)
    import ray
    from ray.exceptions import RayError

    own = not ray.is_initialized()  # a caller's Ray session is used as it is, and kept
    if own:
        start_ray(workers, address)
    try:
        remote = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(
            execute_run
        )
        limit = workers if workers is not None else len(specs)
        waiting = list(specs)
        running: dict[Any, RunSpec] = {}
        results: dict[str, RunOutcome] = {}
        while waiting or running:
            while waiting and len(running) < limit:
                spec = waiting.pop(0)
                running[remote.remote(spec, overwrite)] = spec
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                spec = running.pop(ref)
                try:
                    outcome = ray.get(ref)
                except RayError as exc:
                    cause = getattr(exc, "cause", None)
                    outcome = _failed(spec, cause if isinstance(cause, BaseException) else exc)
                results[spec.key] = outcome
                if progress is not None:
                    progress(outcome)
        return results
    finally:
        if own:
            ray.shutdown()


def run_batch(
    specs: Sequence[RunSpec],
    workers: int | None = None,
    ray_address: str | None = None,
    max_retries: int = 2,
    overwrite: bool = False,
    progress: Callable[[RunOutcome], None] | None = None,
) -> list[RunOutcome]:
    """Run every spec once (module docstring); outcomes in the order of ``specs``."""
    _check_unique(specs)
    if max_retries < 0:
        raise BatchError(f"max_retries must be >= 0, got {max_retries}")
    if workers is not None or ray_address is not None:
        results = _run_on_ray(specs, workers, ray_address, max_retries, overwrite, progress)
    else:
        results = {}
        for spec in specs:
            try:
                outcome = execute_run(spec, overwrite)
            except Exception as exc:  # one bad run must not stop the others; it is reported
                outcome = _failed(spec, exc)
            results[spec.key] = outcome
            if progress is not None:
                progress(outcome)
    return [results[s.key] for s in specs]


def format_outcomes(outcomes: Sequence[RunOutcome], n_th: int = 10) -> str:
    """Markdown table: one row per run, its last iteration's SUS and n̄, the oracle's
    removal rate over all its tasks."""
    lines = [
        "| run | status | tasks | iterations | SUS (last it.) | n̄ (last it.) | removed (oracle) "
        "| attempt | wall |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for o in outcomes:
        if o.status == "failed":
            lines.append(f"| {o.key} | failed: {o.error} | – | – | – | – | – | – | – |")
            continue
        last = o.iterations[-1] if o.iterations else None
        sus = f"{100 * last['sus']:.2f}%" if last else "–"
        nbar = f"{last['mean_replans']:.3f}" if last else "–"
        counts = {str(r["iteration"]): r["tasks"] for r in o.iterations}
        removed = sum(o.removed_rate.get(k, 0.0) * n for k, n in counts.items())
        rate = f"{100 * removed / o.tasks:.1f}%" if o.tasks else "–"
        lines.append(
            f"| {o.key} | {o.status} | {o.tasks} | {len(o.iterations)} | {sus} | {nbar} "
            f"| {rate} | {o.attempt} | {o.wall_s:.0f} s |"
        )
    return "\n".join(lines)


__all__ = [
    "BatchError",
    "RunOutcome",
    "RunSpec",
    "config_dict",
    "execute_run",
    "format_outcomes",
    "plan_runs",
    "read_complete",
    "run_batch",
    "start_ray",
]
