"""Hot-swap under load: many promotions while inference runs, in threads and in another process.

A registry holds ``VERSIONS`` versions of the ``socketed`` classifier, each with its own random
weights, so each version is identified by its outputs on a fixed probe batch (a model mixing
tensors of two versions would match neither). Then ``swaps`` promotions, each to a random other
version, while

- ``THREADS`` inference threads in this process take ``registry.current(name)`` and check that
  its outputs on the probe are bit-for-bit those of the version it says it is;
- a reader process opens a fresh ``ModelRegistry`` on the same directory again and again (what
  a restarted process does: read ``CURRENT.json``, load that version) and checks the same.

Counted: inferences, exceptions (untyped), half-loaded models (outputs that belong to no
version, or to another version than the card says: unsafe).
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nesytamp.perception.registry import Candidate, ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from tests.reliability.common import SWAPS, FamilyResult, describe_exception

MODEL = "socketed"
SPEC = MODEL_SPECS[MODEL]
VERSIONS = 12
THREADS = 3


def _probe() -> np.ndarray:
    return np.random.default_rng(123).normal(0.0, 1.0, (8, *SPEC.input_shape)).astype(np.float32)


def _expected(registry: ModelRegistry, probe: np.ndarray) -> dict[str, np.ndarray]:
    return {v: registry.load(MODEL, v).forward(probe) for v in registry.versions(MODEL)}


def _reader(conn: Any, root: str, stop_after: float) -> None:
    """Child: fresh registries on ``root`` until ``stop_after`` seconds passed or told to stop."""
    torch.set_num_threads(1)
    probe = _probe()
    expected = _expected(ModelRegistry(root), probe)
    conn.send(("ready", None))
    loads, errors, mixed, seen = 0, [], 0, set()
    t_end = time.monotonic() + stop_after
    while time.monotonic() < t_end and not conn.poll():
        try:
            served = ModelRegistry(root).current(MODEL)
            out = served.forward(probe)
            loads += 1
            seen.add(served.version)
            if not np.array_equal(out, expected[served.version]):
                mixed += 1
        except Exception as exc:
            errors.append(describe_exception(exc))
    conn.send(("done", (loads, errors[:5], len(errors), mixed, sorted(seen))))


def hotswap_family(swaps: int = SWAPS, seed: int = 0) -> FamilyResult:
    from tests.reliability.crash import context  # the same forkserver as the crash families

    result = FamilyResult("hot-swap under load (promote while inferring)")
    t0 = time.perf_counter()
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    try:
        with tempfile.TemporaryDirectory(prefix="nesytamp-hotswap-") as tmp:
            registry = ModelRegistry(Path(tmp) / "models")
            for k in range(VERSIONS):
                torch.manual_seed(seed * 1000 + k)
                registry.register(Candidate(MODEL, None, SPEC.build().state_dict(), f"v{k}"))
            versions = registry.versions(MODEL)
            registry.promote(MODEL, versions[0])
            probe = _probe()
            expected = _expected(registry, probe)
            outs = list(expected.values())
            if any(np.array_equal(a, b) for i, a in enumerate(outs) for b in outs[i + 1 :]):
                raise RuntimeError("two versions give the same outputs: cannot tell them apart")

            ctx = context()
            parent, child = ctx.Pipe()
            reader = ctx.Process(target=_reader, args=(child, str(registry.root), 600.0))
            reader.start()
            if not parent.poll(120.0):
                raise RuntimeError("the reader process did not start")
            parent.recv()

            stop = threading.Event()
            counts = [0] * THREADS
            seen: set[str] = set()
            lock = threading.Lock()

            def infer(i: int) -> None:
                while not stop.is_set():
                    try:
                        served = registry.current(MODEL)
                        out = served.forward(probe)
                        counts[i] += 1
                        if not np.array_equal(out, expected[served.version]):
                            with lock:
                                result.problem("unsafe", f"thread {i}: {served.version} mixed")
                        with lock:
                            seen.add(served.version)
                    except Exception as exc:
                        with lock:
                            result.problem("untyped", f"thread {i}: {describe_exception(exc)}")

            workers = [threading.Thread(target=infer, args=(i,)) for i in range(THREADS)]
            for w in workers:
                w.start()
            current = versions[0]
            t_swap = time.perf_counter()
            for _ in range(swaps):
                current = str(rng.choice([v for v in versions if v != current]))
                try:
                    registry.promote(MODEL, current)
                except Exception as exc:
                    result.problem("untyped", f"promote: {describe_exception(exc)}")
                result.cases += 1
                result.faults += 1
                time.sleep(0.0005)  # let the readers see most versions
            swap_s = time.perf_counter() - t_swap
            stop.set()
            for w in workers:
                w.join()
            parent.send("stop")
            if not parent.poll(120.0):
                raise RuntimeError("the reader process did not report")
            _, (loads, errors, n_errors, mixed, reader_seen) = parent.recv()
            reader.join(30.0)
            for e in errors:
                result.problem("untyped", f"reader process: {e}")
            result.untyped += max(0, n_errors - len(errors))
            for _ in range(mixed):
                result.problem("unsafe", "reader process: a model that is no version")
            if registry.current_version(MODEL) != current:
                result.problem("unsafe", "the last promotion is not the one served")
            if ModelRegistry(registry.root).current(MODEL).version != current:
                result.problem("unsafe", "CURRENT.json does not name the last promotion")
    finally:
        torch.set_num_threads(threads_before)
    result.figures.update(
        swaps=swaps,
        inferences=sum(counts),
        reader_loads=loads,
        versions_seen_threads=len(seen),
        versions_seen_reader=len(reader_seen),
        swaps_per_s=swaps / swap_s,
    )
    result.notes.append(
        f"{swaps} promotions in {swap_s:.1f} s among {VERSIONS} versions; "
        f"{sum(counts)} inferences in {THREADS} threads (saw {len(seen)} versions), "
        f"{loads} fresh-registry loads in another process (saw {len(reader_seen)} versions); "
        "every output matched its version bit for bit"
        if result.clean
        else "see examples"
    )
    result.seconds = time.perf_counter() - t0
    return result
