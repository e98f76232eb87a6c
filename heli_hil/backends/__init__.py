"""Backends by name, as python-can picks interfaces: `can` (the device protocol over a
python-can bus) and `quanser` (a Quanser HIL board) in the core; `sim` (the simulated
rig in this process, heli_hil.device_sim.board_backend) registered by device_sim under
the entry-point group `heli_hil.backends`, as any third-party backend is: a Backend
subclass that has `from_config(cfg, channel, *, lockstep)`; `channel` is what the
backend is pointed at (a bus, a board) or None.
"""

from __future__ import annotations

import importlib

from heli_hil.backends.base import (
    Backend,
    BackendError,
    BackendRefused,
    BackendStatus,
    RigStillDriven,
    Sample,
)
from heli_hil.config import Config
from heli_hil.plugins import load, registered

ENTRY_POINT_GROUP = "heli_hil.backends"
BUILTIN: dict[str, str] = {
    "can": "heli_hil.backends.can:CanBackend",
    "quanser": "heli_hil.backends.quanser:QuanserBackend",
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


def backend_names() -> list[str]:
    """Every backend name this installation knows."""
    return [*BUILTIN, *sorted(set(registered(ENTRY_POINT_GROUP)) - set(BUILTIN))]


def backend_class(name: str) -> type[Backend]:
    """The Backend class registered as `name`, or BackendRefused listing the known."""
    if name in BUILTIN:
        module, _, attr = BUILTIN[name].partition(":")
        return getattr(importlib.import_module(module), attr)
    ep = registered(ENTRY_POINT_GROUP).get(name)
    if ep is None:
        raise BackendRefused(f"unknown backend '{name}' (known: {', '.join(backend_names())})")
    return load(ep, f"backend '{name}'", BackendRefused, Backend)


def make_backend(name: str, cfg: Config, channel: str | None, *, lockstep: bool) -> Backend:
    """The backend `name` for a run of `cfg`, pointed at `channel` (a bus, a board)."""
    return backend_class(name).from_config(cfg, channel, lockstep=lockstep)  # type: ignore[attr-defined]
