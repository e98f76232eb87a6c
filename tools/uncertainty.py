"""The plant's uncertainty as data (docs/campaigns.md): the draws of a Monte Carlo
campaign, each reproducible from (campaign seed, draw index) alone, as scenarios of
the simulated rig; and the named points of the same space (`nominal`, Section V-C's
`uncertain`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_hil.config import (
    UNCERTAIN_PARAMETERS,
    Config,
    ConfigError,
    ParamsConfig,
    ScenarioConfig,
)

AXES = {"pitch": 0, "yaw": 1}


@dataclass(frozen=True)
class Draw:
    """One plant of a campaign: its index (or a named point), its noise and disturbance
    seed, and its scenario (the drawn values where drawn, the nominal ones elsewhere)."""

    index: int | str
    seed: int
    scenario: ScenarioConfig

    def columns(self, nominal: ParamsConfig) -> dict[str, float]:
        """Every parameter of the space in SI units, under its documented column (Table 1
        values the draw leaves alone are `nominal`'s, rig.params)."""
        return {p.column: value(self.scenario, key, nominal) * p.si_scale
                for key, p in UNCERTAIN_PARAMETERS.items()}  # fmt: skip


def value(scenario: ScenarioConfig, key: str, nominal: ParamsConfig) -> float:
    """The parameter `key` (e.g. plant.m_heli, disturbance_mean.yaw) of `scenario`; a
    Table 1 value the scenario leaves nominal is `nominal`'s (rig.params)."""
    section, _, name = key.partition(".")
    if not name:
        return float(getattr(scenario, section))
    node = getattr(scenario, section)
    if section == "plant":
        v = getattr(node, name)
        return float(v if v is not None else getattr(nominal, name))
    if isinstance(node, tuple):
        return float(node[AXES[name]])
    return float(getattr(node, name))


def _set(tree: dict[str, Any], key: str, v: float) -> None:
    section, _, name = key.partition(".")
    if not name:
        tree[section] = v
    elif section in ("disturbance_mean", "disturbance_variance"):
        pair = list(tree.get(section, (0.0, 0.0)))
        pair[AXES[name]] = v
        tree[section] = pair
    else:
        tree.setdefault(section, {})[name] = v


def check_delays(cfg: Config) -> None:
    """A ConfigError unless every draw's transport delay and jitter stay under the
    control period (a command acts within the period of its sample)."""
    spec = cfg.montecarlo.uncertainty
    keys = [k for k in ("transport_delay_s", "transport_jitter_s") if spec.get(k) is not None]
    reach = sum(spec[k].highest() for k in keys)
    if reach >= cfg.run.period_s:
        raise ConfigError(
            f"montecarlo.uncertainty: {' + '.join(keys)} could reach {reach:g} s, not under "
            f"the control period (run.period_s {cfg.run.period_s:g} s)"
        )


def draw(cfg: Config, seed: int, index: int) -> Draw:
    """Draw `index` of the campaign with seed `seed`: its own generator, seeded with
    (seed, index), gives first the run's noise seed, then each parameter of
    montecarlo.uncertainty in the order of UNCERTAIN_PARAMETERS."""
    rng = np.random.default_rng([seed, index])
    run_seed = int(rng.integers(2**31 - 1))
    tree: dict[str, Any] = {}
    spec = cfg.montecarlo.uncertainty
    for key in UNCERTAIN_PARAMETERS:
        dist = spec.get(key)
        if dist is None:
            continue
        if dist.uniform is not None:
            v = float(rng.uniform(*dist.uniform))
        else:
            assert dist.normal is not None
            v = float(rng.normal(*dist.normal))
        _set(tree, key, v)
    try:
        scenario = ScenarioConfig.model_validate(tree)
    except ValueError as exc:  # a normal's tail past a bound (NORMAL_REACH deviations)
        raise ConfigError(f"montecarlo draw {index} of seed {seed}: {exc}") from None
    return Draw(index, run_seed, scenario)


def nominal(cfg: Config) -> dict[str, float]:
    """Every parameter's column at its nominal value, where a draw that leaves it alone
    has it (Table 1, every delta 0): the x0 of the sensitivity's |x - x0|."""
    return Draw("nominal", cfg.run.seed, ScenarioConfig()).columns(cfg.rig.params)


def point(cfg: Config, name: str) -> Draw:
    """The named scenario (`nominal`, `uncertain`, ...) as a point of the space, flown
    with run.seed: what `heli-experiment run --scenario NAME` flies."""
    return Draw(name, cfg.run.seed, cfg.scenario(name))
