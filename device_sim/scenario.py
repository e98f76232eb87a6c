"""The simulated plant's deviation from the nominal model, Section V-C.

Gain errors delta_ij as fractions of the nominal g_ij, random drift disturbances
Delta f_i (Gaussian, drawn once per control period and held), and Gaussian sensor noise
on theta and psi. All draws come from one seeded generator, in blocks, so a run is
reproducible bit for bit and drawing costs nothing per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from heli_hil.config import ScenarioConfig

_BLOCK = 4096


@dataclass(frozen=True, slots=True)
class Uncertainty:
    """Multipliers (1 + delta_ij) on g_11, g_12, g_21, g_22 (times 1 + the amplifier
    gain error of the column's motor) and the Delta f statistics."""

    gain_scale: tuple[float, float, float, float]
    dist_mean: tuple[float, float]
    dist_std: tuple[float, float]
    noise_std: float  # rad, on theta and psi

    @classmethod
    def from_config(cls, cfg: ScenarioConfig) -> Uncertainty:
        g, a = cfg.gain_error, cfg.amplifier_error
        ap, ay = 1.0 + a.pitch, 1.0 + a.yaw
        return cls(
            ((1.0 + g.g11) * ap, (1.0 + g.g12) * ay, (1.0 + g.g21) * ap, (1.0 + g.g22) * ay),
            cfg.disturbance_mean,
            (math.sqrt(cfg.disturbance_variance[0]), math.sqrt(cfg.disturbance_variance[1])),
            math.sqrt(cfg.si("sensor_noise_variance_deg2")),
        )


class RandomStreams:
    """Seeded per-period draws: drift disturbance (Delta f_1, Delta f_2) and sensor noise."""

    def __init__(self, unc: Uncertainty, seed: int):
        self._unc = unc
        self._rng = np.random.default_rng(seed)
        self._i = _BLOCK
        self._block: list[tuple[float, float, float, float]] = []

    def _refill(self) -> None:
        u = self._unc
        z = self._rng.standard_normal((_BLOCK, 4))
        z[:, 0] = u.dist_mean[0] + u.dist_std[0] * z[:, 0]
        z[:, 1] = u.dist_mean[1] + u.dist_std[1] * z[:, 1]
        z[:, 2:] *= u.noise_std
        self._block = [tuple(row) for row in z.tolist()]
        self._i = 0

    def next(self) -> tuple[float, float, float, float]:
        """(Delta f_1, Delta f_2, noise_theta, noise_psi) for the next control period."""
        if self._i >= _BLOCK:
            self._refill()
        row = self._block[self._i]
        self._i += 1
        return row
