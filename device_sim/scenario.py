"""The simulated plant's deviation from the nominal model, Section V-C.

Gain errors delta_ij as fractions of the nominal g_ij, random drift disturbances
Delta f_i (Gaussian, drawn once per control period and held), and Gaussian sensor noise
on theta and psi. All draws come from one seeded generator, in blocks, so a run is
reproducible bit for bit and drawing costs nothing per step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_hil.config import ScenarioConfig
from heli_hil.elementwise import stacked
from heli_hil.units import deg2rad

_BLOCK = 4096


@dataclass(frozen=True, slots=True)
class Uncertainty:
    """Multipliers (1 + delta_ij) on g_11, g_12, g_21, g_22 (times 1 + the amplifier
    gain error of the column's motor) and the Delta f statistics."""

    gain_scale: tuple[float, float, float, float]
    dist_mean: tuple[float, float]
    dist_std: tuple[float, float]
    noise_std: float  # rad, on theta and psi
    encoder_offset: tuple[float, float] = (0.0, 0.0)  # rad, on what the encoders read
    delay_s: float = 0.0  # offline: a command takes effect this long after its sample
    jitter_s: float = 0.0  # ... plus a uniform draw in [0, this) each period

    @classmethod
    def from_config(cls, cfg: ScenarioConfig) -> Uncertainty:
        g, a = cfg.gain_error, cfg.amplifier_error
        ap, ay = 1.0 + a.pitch, 1.0 + a.yaw
        return cls(
            ((1.0 + g.g11) * ap, (1.0 + g.g12) * ay, (1.0 + g.g21) * ap, (1.0 + g.g22) * ay),
            cfg.disturbance_mean,
            (math.sqrt(cfg.disturbance_variance[0]), math.sqrt(cfg.disturbance_variance[1])),
            math.sqrt(cfg.si("sensor_noise_variance_deg2")),
            (deg2rad(cfg.encoder_offset_deg.pitch), deg2rad(cfg.encoder_offset_deg.yaw)),
            cfg.transport_delay_s,
            cfg.transport_jitter_s,
        )


class RandomStreams:
    """Seeded per-period draws: drift disturbance (Delta f_1, Delta f_2) and sensor noise;
    `batch` gives those of N draws at once, each from its own generator as one run's."""

    def __init__(self, unc: Uncertainty, seed: int):
        self._sources = [(unc, np.random.default_rng(seed))]
        self._seeds = [seed]
        self._batched = False
        self._i = _BLOCK
        self._block: Sequence[Any] = []
        self._jitter: tuple[list[np.random.Generator], list[Any]] | None = None
        self._j = _BLOCK

    @classmethod
    def batch(cls, uncs: Sequence[Uncertainty], seeds: Sequence[int]) -> RandomStreams:
        """The streams of N runs (uncertainty and seed each), as arrays over the runs."""
        streams = cls(uncs[0], seeds[0])
        streams._sources = [(u, np.random.default_rng(s)) for u, s in zip(uncs, seeds, strict=True)]
        streams._seeds = list(seeds)
        streams._batched = True
        streams._stacked = stacked(list(uncs))
        return streams

    def jitter(self) -> float:
        """A uniform draw in [0, 1) for the next period's transport jitter, from a
        generator of its own (seeded with (seed, 1)), so the other draws stay as they
        are whether a run has jitter or not."""
        if self._jitter is None:
            self._jitter = ([np.random.default_rng([s, 1]) for s in self._seeds], [])
        gens, block = self._jitter
        if self._j >= _BLOCK:
            draws = np.stack([g.random(_BLOCK) for g in gens], axis=-1)
            block[:] = list(draws) if self._batched else draws[:, 0].tolist()
            self._j = 0
        self._j += 1
        return block[self._j - 1]

    def _refill(self) -> None:
        if self._batched:  # (_BLOCK, 4, N): a period's four draws, each over the runs
            normal = [rng.standard_normal((_BLOCK, 4)) for _, rng in self._sources]
            self._block = list(_scaled(np.stack(normal, axis=-1), self._stacked))
        else:
            unc, rng = self._sources[0]
            block = _scaled(rng.standard_normal((_BLOCK, 4)), unc)
            self._block = [tuple(row) for row in block.tolist()]
        self._i = 0

    def next(self) -> tuple[float, float, float, float]:
        """(Delta f_1, Delta f_2, noise_theta, noise_psi) for the next control period."""
        if self._i >= _BLOCK:
            self._refill()
        row = self._block[self._i]
        self._i += 1
        return row


def _scaled(z: np.ndarray, u: Uncertainty) -> np.ndarray:
    """The next _BLOCK periods' draws, (Delta f_1, Delta f_2, noise, noise), from standard
    normal ones `z`: of one run (_BLOCK, 4), or of N runs (_BLOCK, 4, N) with `u`'s terms
    arrays over them (the same operations on each number)."""
    z[:, 0] = u.dist_mean[0] + u.dist_std[0] * z[:, 0]
    z[:, 1] = u.dist_mean[1] + u.dist_std[1] * z[:, 1]
    z[:, 2:] *= u.noise_std
    return z
