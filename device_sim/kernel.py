"""The batched plant, compiled: `device_sim.plant.integrate` (eq. (2) by RK4, onto the
pitch stops) compiled by numba and run over a batch's draws in one call per span
(docs/campaigns.md, *Batches*). The same function, on the same libm sin and cos and in
the same order of operations, flies one draw on Python floats: a draw of a batch has
the bits it has alone (tests/test_batched.py). Imported only for a batch: numba costs
about half a second to import. The machine code is cached beside the source
(`cache=True`), so a fresh clone compiles once (docs/benchmarks.md)."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from heli_hil.device_sim.plant import State, integrate

_one = numba.njit(cache=True)(integrate)


@numba.njit(cache=True)
def _integrate_all(
    th: np.ndarray, ps: np.ndarray, dth: np.ndarray, dps: np.ndarray,
    vp: np.ndarray, vy: np.ndarray, span: np.ndarray, substeps: int,
    df1: np.ndarray, df2: np.ndarray, coef: np.ndarray, lo: float, hi: float,
) -> np.ndarray:  # fmt: skip
    """Every draw's state after its span: rows theta, psi, theta', psi'."""
    n = th.shape[0]
    out = np.empty((4, n))
    for j in range(n):
        s = _one(
            (th[j], ps[j], dth[j], dps[j]), (vp[j], vy[j]), span[j], substeps,
            (df1[j], df2[j]), (coef[7, j], coef[8, j], coef[9, j], coef[10, j]),
            (coef[0, j], coef[1, j], coef[2, j], coef[3, j], coef[4, j], coef[5, j],
             coef[6, j]), (lo, hi),
        )  # fmt: skip
        out[0, j], out[1, j], out[2, j], out[3, j] = s
    return out


class BatchIntegrator:
    """`Plant.advance` for a batch of `draws`: eq. (2)'s terms and input gains (arrays
    over the draws) packed once; each call integrates every draw in one compiled call."""

    def __init__(self, terms: tuple[Any, ...], gains: tuple[Any, ...],
                 stops: tuple[float, float], draws: int):  # fmt: skip
        self.n = draws
        rows = [np.broadcast_to(np.asarray(x, dtype=float), (draws,)) for x in (*terms, *gains)]
        self.coef = np.ascontiguousarray(np.stack(rows))
        self.lo, self.hi = float(stops[0]), float(stops[1])

    def _over(self, x: Any) -> np.ndarray:
        """x as the kernel takes it (one compiled signature): a C-contiguous float array
        over the draws."""
        if type(x) is np.ndarray and x.flags.c_contiguous and x.dtype == np.float64:
            return x
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (self.n,)))

    def __call__(self, state: State, u: tuple[Any, Any], span: Any, substeps: int,
                 dist: tuple[Any, Any]) -> State:  # fmt: skip
        f = self._over
        out = _integrate_all(f(state[0]), f(state[1]), f(state[2]), f(state[3]), f(u[0]),
                             f(u[1]), f(span), substeps, f(dist[0]), f(dist[1]), self.coef,
                             self.lo, self.hi)  # fmt: skip
        return (out[0], out[1], out[2], out[3])
