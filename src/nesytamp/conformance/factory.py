"""The backend under check: ``MODULE:CALLABLE`` and its keyword string arguments, loaded and
called, its result checked to be a ``RobotBackend``."""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Sequence

from nesytamp.errors import NesytampError
from nesytamp.execution.backend import BackendCapabilities, RobotBackend

BackendFactory = Callable[[], RobotBackend]


class BackendLoadError(NesytampError, ValueError):
    """The backend factory cannot be had: a module that does not import, a name it lacks, a
    bad ``k=v`` argument, a factory that raises or returns something that is not a
    ``RobotBackend``; the message names which."""


def protocol_members() -> list[str]:
    """The names ``RobotBackend`` requires: its methods and its ``capabilities``."""
    methods = [n for n, v in vars(RobotBackend).items() if callable(v) and not n.startswith("_")]
    return sorted([*RobotBackend.__annotations__, *methods])


def parse_backend_args(args: Sequence[str]) -> dict[str, str]:
    """``["k=v", ...]`` → ``{"k": "v"}``; a malformed or repeated key: ``BackendLoadError``."""
    out: dict[str, str] = {}
    for arg in args:
        key, sep, value = arg.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise BackendLoadError(f"--backend-arg {arg!r} is not KEY=VALUE (KEY an identifier)")
        if key in out:
            raise BackendLoadError(f"--backend-arg {key!r} given twice")
        out[key] = value
    return out


def load_factory(spec: str, args: Sequence[str] = ()) -> BackendFactory:
    """The callable named by ``spec`` (``package.module:callable``, the callable possibly a
    dotted attribute), bound to the keyword string arguments ``args`` (``k=v``)."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise BackendLoadError(f"backend {spec!r} is not MODULE:CALLABLE")
    kwargs = parse_backend_args(args)
    try:
        obj: object = importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendLoadError(f"cannot import module {module_name!r}: {exc}") from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise BackendLoadError(f"{module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise BackendLoadError(f"{spec} is a {type(obj).__name__}, not a callable")
    return functools.partial(obj, **kwargs)


def make_backend(factory: BackendFactory) -> RobotBackend:
    """Call ``factory`` and check that it gave a ``RobotBackend`` with ``BackendCapabilities``."""
    try:
        backend = factory()
    except Exception as exc:  # whatever the factory raises, the run cannot start: say what
        raise BackendLoadError(f"the backend factory raised {type(exc).__name__}: {exc}") from exc
    if not isinstance(backend, RobotBackend):
        missing = [m for m in protocol_members() if not hasattr(backend, m)]
        raise BackendLoadError(
            f"the factory returned a {type(backend).__name__}, not a RobotBackend "
            f"(missing: {', '.join(missing)})"
        )
    if not isinstance(backend.capabilities, BackendCapabilities):
        raise BackendLoadError(
            f"the backend's capabilities is a {type(backend.capabilities).__name__}, not a "
            "BackendCapabilities"
        )
    return backend
