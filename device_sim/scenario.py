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
_CHUNK = 64  # a batch's periods turned into (4, N) rows at once; divides _BLOCK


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
    `batch` gives those of N draws at once, each from its own generator as one run's.
    A batch draws each generator's block into its own row of one array, and turns
    _CHUNK periods at a time into (4, N) rows and scales them: the same operations on
    each number as a run alone does to its block."""

    def __init__(self, unc: Uncertainty, seed: int):
        self._sources = [(unc, np.random.default_rng(seed))]
        self._seeds = [seed]
        self._batched = False
        self._i = _BLOCK
        self._block: Any = []
        self._scale, self._mean = _scales(unc)
        self._jitter: tuple[list[np.random.Generator], np.ndarray] | None = None
        self._j = _BLOCK
        self._floats: list[float] = []
        self._rows = self._jitter_rows = np.empty(0)

    @classmethod
    def batch(cls, uncs: Sequence[Uncertainty], seeds: Sequence[int]) -> RandomStreams:
        """The streams of N runs (uncertainty and seed each), as arrays over the runs."""
        streams = cls(uncs[0], seeds[0])
        streams._sources = [(u, np.random.default_rng(s)) for u, s in zip(uncs, seeds, strict=True)]
        streams._seeds = list(seeds)
        streams._batched = True
        scale, mean = _scales(stacked(list(uncs)))  # (4, N), (2, N): a column per run
        streams._scale, streams._mean = scale.T, mean.T
        streams._block = np.empty((len(uncs), _BLOCK, 4))  # run, period, draw
        return streams

    def jitter(self) -> float:
        """A uniform draw in [0, 1) for the next period's transport jitter, from a
        generator of its own (seeded with (seed, 1)), so the other draws stay as they
        are whether a run has jitter or not."""
        if self._jitter is None:
            gens = [np.random.default_rng([s, 1]) for s in self._seeds]
            self._jitter = (gens, np.empty((len(gens), _BLOCK)))
        gens, block = self._jitter
        if self._j >= _BLOCK:
            for g, row in zip(gens, block, strict=True):
                g.random(out=row)
            self._floats = block[0].tolist()  # one run's: Python floats
            self._j = 0
        j, self._j = self._j, self._j + 1
        if not self._batched:
            return self._floats[j]
        if j % _CHUNK == 0:
            self._jitter_rows = np.ascontiguousarray(block[:, j : j + _CHUNK].T)
        return self._jitter_rows[j % _CHUNK]  # type: ignore[no-any-return]

    def _refill(self) -> None:
        if self._batched:
            for (_, rng), rows in zip(self._sources, self._block, strict=True):
                rng.standard_normal(out=rows)
        else:
            z = self._sources[0][1].standard_normal((_BLOCK, 4))
            block = _scaled(z, self._scale, self._mean)
            self._block = [tuple(row) for row in block.tolist()]
        self._i = 0

    def next(self) -> tuple[float, float, float, float]:
        """(Delta f_1, Delta f_2, noise_theta, noise_psi) for the next control period (a
        batch: a (4, N) array, a row each)."""
        if self._i >= _BLOCK:
            self._refill()
        i, self._i = self._i, self._i + 1
        if not self._batched:
            return self._block[i]  # type: ignore[no-any-return]
        if i % _CHUNK == 0:  # the next periods' draws, (period, draw, run), scaled
            rows = np.ascontiguousarray(self._block[:, i : i + _CHUNK].transpose(1, 2, 0))
            _scaled(rows.transpose(0, 2, 1), self._scale, self._mean)
            self._rows = rows
        return self._rows[i % _CHUNK]  # type: ignore[no-any-return]


def _scales(u: Uncertainty) -> tuple[np.ndarray, np.ndarray]:
    """The standard deviations of (Delta f_1, Delta f_2, noise, noise) and the means of
    (Delta f_1, Delta f_2): of one run, or of N with `u`'s terms arrays over them."""
    scale = np.array([u.dist_std[0], u.dist_std[1], u.noise_std, u.noise_std], dtype=float)
    return scale, np.array([u.dist_mean[0], u.dist_mean[1]], dtype=float)


def _scaled(z: np.ndarray, scale: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Standard normal draws `z`, (..., 4), as (Delta f_1, Delta f_2, noise, noise), in
    place: each times its deviation, the two Delta f plus their means (mean + std z)."""
    z *= scale
    z[..., :2] += mean
    return z
