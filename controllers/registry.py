"""Controllers by name: the one place that knows which classes exist."""

from __future__ import annotations

from heli_hil.config import Config, ConfigError
from heli_hil.controllers.base import Controller
from heli_hil.controllers.ipd import IPD
from heli_hil.controllers.ipd_mfdc import IPDMFDC, probe_eq54
from heli_hil.controllers.ipd_mfsmc import IPDMFSMC
from heli_hil.controllers.lqr import LQR
from heli_hil.controllers.oflc import OFLC
from heli_hil.controllers.weights import load_weights

CONTROLLER_NAMES = ("lqr", "oflc", "ipd", "ipd_mfsmc", "ipd_mfdc")
ALIASES = {"ipd_mfddc": "ipd_mfdc"}


def canonical_name(name: str) -> str:
    """The controller's canonical name, or a ConfigError listing the valid ones."""
    name = ALIASES.get(name, name)
    if name not in CONTROLLER_NAMES:
        raise ConfigError(
            f"unknown controller '{name}' (choose from {', '.join(CONTROLLER_NAMES)})"
        )
    return name


def make_controller(name: str, cfg: Config) -> Controller:
    """A fresh controller `name` with its parameters (and ipd_mfdc's weight file) from
    `cfg`."""
    name = canonical_name(name)
    c, filt, dt = cfg.controllers, cfg.derivative_filter, cfg.run.period_s
    params = cfg.rig.params.to_params()
    if name == "lqr":
        return LQR(c.lqr, params, filt, dt)
    if name == "oflc":
        return OFLC(c.oflc, params, filt, dt)
    if name == "ipd":
        return IPD(c.ipd, filt, dt)
    if name == "ipd_mfsmc":
        return IPDMFSMC(c.ipd, c.ipd_mfsmc, filt, dt)
    try:
        weights = load_weights(cfg.resolve(c.ipd_mfdc.weights))
    except ConfigError as exc:
        raise ConfigError(
            f"ipd_mfdc weights (controllers.ipd_mfdc.weights, --weights): {exc}"
        ) from None
    return IPDMFDC(c.ipd, weights, filt, dt)


def make_probing_controller(cfg: Config, scale: float) -> Controller:
    """The MFDDC data collection's controller (Section V-B): the iPD loop with the
    initial policy mfdc.train.initial_policy plus `scale` x the eq. (54) probe as the
    behaviour compensator."""
    c = cfg.controllers
    w0 = cfg.mfdc.train.initial_policy
    return IPDMFDC(c.ipd, w0, cfg.derivative_filter, cfg.run.period_s, probe_eq54(scale))
