"""Controllers by name, file, module or entry point: the one place that turns a
`--controller` spec into a controller, the same in every tool (docs/controllers.md).

    ipd                      a shipped controller (BUILT_IN)
    my_pd                    a name an installed package registers under the entry-point
                             group `heli_hil.controllers`
    ./my_ctrl.py:MyPD        a class in a Python file
    mypkg.ctrl:MyPD          a class in an importable module
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from heli_hil.config import Config, ConfigError
from heli_hil.contract import RAISED, described, mark_interrupts, signalled, where
from heli_hil.controller import Controller, ControllerContext
from heli_hil.controllers.ipd import IPD
from heli_hil.controllers.ipd_mfdc import IPDMFDC, probe_eq54
from heli_hil.controllers.ipd_mfsmc import IPDMFSMC
from heli_hil.controllers.lqr import LQR
from heli_hil.controllers.oflc import OFLC
from heli_hil.plugins import load, registered

BUILT_IN: dict[str, type[Controller]] = {c.name: c for c in (LQR, OFLC, IPD, IPDMFSMC, IPDMFDC)}
CONTROLLER_NAMES = tuple(BUILT_IN)  # the paper's five, in its order
ALIASES = {"ipd_mfddc": "ipd_mfdc"}
ENTRY_POINT_GROUP = "heli_hil.controllers"
SPEC_HELP = "a shipped or installed name (--list-controllers), FILE.py:Class or module:Class"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class ControllerLoadError(ConfigError):
    """A controller that cannot be loaded or built: a user mistake, refused before
    anything is armed (exit 2)."""


@dataclass(frozen=True)
class Installed:
    """A controller an installed package registers (entry point `heli_hil.controllers`)."""

    name: str
    target: str  # module:Class
    package: str


def installed() -> list[Installed]:
    """The installed packages' controllers, by name (not the shipped ones, which
    register under the same group: heli_hil.config validates their sections so)."""
    shipped = {f"{c.__module__}:{c.__qualname__}" for c in BUILT_IN.values()}
    return sorted(
        (Installed(ep.name, ep.value, ep.dist.name if ep.dist is not None else "?")
         for ep in registered(ENTRY_POINT_GROUP).values() if ep.value not in shipped),
        key=lambda i: i.name,
    )  # fmt: skip


def canonical_name(name: str) -> str:
    """A shipped controller's canonical name, or a ControllerLoadError listing them."""
    name = ALIASES.get(name, name)
    if name not in BUILT_IN:
        raise ControllerLoadError(
            f"unknown controller '{name}' (choose from {', '.join(CONTROLLER_NAMES)})"
        )
    return name


def _import(spec: str, target: str) -> object:
    """The module of `target`: a file path or an importable module name."""
    if target.endswith(".py") or "/" in target:
        path = Path(target)
        if not path.is_file():
            raise ControllerLoadError(f"controller {spec}: no such file {target}")
        module = f"heli_hil_user_{re.sub(r'[^A-Za-z0-9_]', '_', path.resolve().stem)}"
        loader = importlib.util.spec_from_file_location(module, path)
        assert loader is not None and loader.loader is not None
        mod = importlib.util.module_from_spec(loader)
        sys.modules[module] = mod  # dataclasses, pickling and the fork pool find it
        try:
            loader.loader.exec_module(mod)
        except Exception as exc:
            del sys.modules[module]
            raise ControllerLoadError(
                f"controller {spec}: cannot load {target}: {type(exc).__name__}: {exc}{where(exc)}"
            ) from None
        return mod
    try:
        return importlib.import_module(target)
    except ModuleNotFoundError as exc:
        if exc.name is not None and target.startswith(exc.name):
            raise ControllerLoadError(f"controller {spec}: no module named '{target}'") from None
        raise ControllerLoadError(f"controller {spec}: cannot import {target}: {exc}") from None
    except Exception as exc:
        raise ControllerLoadError(
            f"controller {spec}: cannot import {target}: {type(exc).__name__}: {exc}{where(exc)}"
        ) from None


def _checked_class(spec: str, obj: object) -> type[Controller]:
    if not (isinstance(obj, type) and issubclass(obj, Controller)):
        raise ControllerLoadError(
            f"controller {spec}: {obj!r} is not a subclass of heli_hil.controllers.base.Controller"
        )
    name = getattr(obj, "name", None)
    if not isinstance(name, str) or not _NAME.match(name):
        raise ControllerLoadError(
            f"controller {spec}: its class attribute `name` must be an identifier (its "
            f"config section controllers.<name>), got {name!r}"
        )
    return obj


def controller_class(spec: str) -> type[Controller]:
    """The controller class a `--controller` spec names (module docstring)."""
    spec = spec.strip()
    if ":" in spec:
        target, _, attr = spec.rpartition(":")
        mod = _import(spec, target)
        if not hasattr(mod, attr):
            raise ControllerLoadError(f"controller {spec}: {target} has no class '{attr}'")
        return _checked_class(spec, getattr(mod, attr))
    name = ALIASES.get(spec, spec)
    if name in BUILT_IN:
        return BUILT_IN[name]
    ep = registered(ENTRY_POINT_GROUP).get(name)
    if ep is not None:
        return _checked_class(spec, load(ep, f"controller {spec}", ControllerLoadError, Controller))
    known = [*CONTROLLER_NAMES, *(i.name for i in installed())]
    raise ControllerLoadError(
        f"unknown controller '{spec}' (choose from {', '.join(known)}, or give "
        "FILE.py:Class or module:Class)"
    )


def make_controller(spec: str, cfg: Config) -> Controller:
    """A fresh controller for `spec`, built from its config section and reset once: a
    constructor or a reset that fails is a ControllerLoadError, before anything flies."""
    cls = controller_class(spec)
    ctx = ControllerContext.of(cls.name, cfg)
    mark_interrupts()
    try:
        ctrl = cls.from_config(ctx)
    except ConfigError:
        raise
    except RAISED as exc:  # a sys.exit() in it too (heli_hil.contract)
        if signalled(exc):
            raise
        raise ControllerLoadError(
            f"controller '{cls.name}' ({spec}): building it failed: {described(exc)}"
        ) from None
    if not isinstance(ctrl, Controller):
        raise ControllerLoadError(
            f"controller '{cls.name}' ({spec}): from_config returned {type(ctrl).__name__}, "
            "not a Controller"
        )
    try:
        ctrl.reset()
    except RAISED as exc:
        if signalled(exc):
            raise
        raise ControllerLoadError(
            f"controller '{cls.name}' ({spec}): reset failed: {described(exc)}"
        ) from None
    return ctrl


def make_probing_controller(cfg: Config, scale: float) -> Controller:
    """The MFDDC data collection's controller (Section V-B): the iPD loop with the
    initial policy mfdc.train.initial_policy plus `scale` x the eq. (54) probe as the
    behaviour compensator."""
    c = cfg.controllers
    w0 = cfg.mfdc.train.initial_policy
    return IPDMFDC(c.ipd, w0, cfg.derivative_filter, cfg.run.period_s, probe_eq54(scale))
