"""Backends by name, as python-can picks interfaces: `can` (the device protocol over a
python-can bus), `quanser` (a Quanser HIL board), `sim` (the simulated rig in this
process). Third-party backends register under the entry-point group
`heli_hil.backends` with a Backend subclass that has `from_config(cfg, channel, *,
lockstep)`; `channel` is what the backend is pointed at (a bus, a board) or None.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from heli_hil.backends.base import (
    Backend,
    BackendError,
    BackendRefused,
    BackendStatus,
    RigStillDriven,
    Sample,
)
from heli_hil.config import Config

ENTRY_POINT_GROUP = "heli_hil.backends"
BUILTIN: dict[str, str] = {
    "can": "heli_hil.backends.can:CanBackend",
    "quanser": "heli_hil.backends.quanser:QuanserBackend",
    "sim": "heli_hil.backends.sim:SimBackend",
}

__all__ = [
    "BUILTIN",
    "Backend",
    "BackendError",
    "BackendRefused",
    "BackendStatus",
    "RigStillDriven",
    "Sample",
    "backend_names",
    "make_backend",
]


def _third_party() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name not in BUILTIN}


def backend_names() -> list[str]:
    """Every backend name this installation knows."""
    return [*BUILTIN, *sorted(_third_party())]


def backend_class(name: str) -> type[Backend]:
    """The Backend class registered as `name`, or BackendRefused listing the known."""
    if name in BUILTIN:
        module, _, attr = BUILTIN[name].partition(":")
        return getattr(importlib.import_module(module), attr)
    ep = _third_party().get(name)
    if ep is None:
        raise BackendRefused(f"unknown backend '{name}' (known: {', '.join(backend_names())})")
    try:
        cls = ep.load()
    except Exception as exc:  # a broken plug-in: say which, never a traceback
        raise BackendRefused(f"backend '{name}' ({ep.value}) failed to load: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, Backend)):
        raise BackendRefused(f"backend '{name}' ({ep.value}) is not a heli_hil Backend")
    return cls


def make_backend(name: str, cfg: Config, channel: str | None, *, lockstep: bool) -> Backend:
    """The backend `name` for a run of `cfg`, pointed at `channel` (a bus, a board)."""
    return backend_class(name).from_config(cfg, channel, lockstep=lockstep)  # type: ignore[attr-defined]
