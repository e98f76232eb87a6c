"""The batched plant, compiled: `device_sim.plant.integrate` (eq. (2) by RK4, onto the
pitch stops) and the `rates` it calls compiled by numba on `Lanes` (device_sim.lanes):
LANES draws at a time in one vector each, so their independent sin-cos calls and
divisions overlap instead of each waiting on the last. One compiled call a control
period: the transport delay's step and the rest (docs/campaigns.md, *Batches*). The
same functions fly one draw on Python floats, and each lane gets the same IEEE
operations in the same order on the same libm sin and cos: a draw of a batch has the
bits it has alone (tests/test_batched.py). Imported only for a batch: numba costs
about half a second to import. The machine code is cached beside the sources
(`cache=True`) in a folder named by the sources' hash (heli_hil.jit: this file's
`_advance` holds plant.py's and lanes.py's code), so a fresh clone, or an edit, compiles
once (docs/benchmarks.md)."""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any

import numpy as np

from heli_hil.device_sim.lanes import LANES, lane, load, splat, store, with_lane
from heli_hil.device_sim.plant import State, integrate, landed, rates
from heli_hil.jit import numba


def _compiled(fn: Callable[..., Any], **calls: Any) -> Any:
    """`fn` itself compiled, with the functions it calls by name bound to `calls`."""
    scope = {**fn.__globals__, **calls}
    code = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    return numba.njit(cache=True)(code)


_landed_one = numba.njit(cache=True)(landed)


@numba.njit(cache=True)
def _landed_each(th: Any, dth: Any, stops: tuple[float, float]) -> tuple[Any, Any]:
    """`landed` lane by lane (its stops are branches, not arithmetic)."""
    t, d = th, dth
    for i in range(LANES):
        a, b = _landed_one(lane(th, i), lane(dth, i), stops)
        t, d = with_lane(t, i, a), with_lane(d, i, b)
    return t, d


_integrate_lanes = _compiled(integrate, rates=numba.njit(cache=True)(rates), landed=_landed_each)


@numba.njit(cache=True)
def _advance(
    state: np.ndarray, b0: np.ndarray, b1: np.ndarray, delay: np.ndarray, u0: np.ndarray,
    u1: np.ndarray, span: float, substeps: int, df1: np.ndarray, df2: np.ndarray,
    coef: np.ndarray, lo: float, hi: float, delayed: bool,
) -> np.ndarray:  # fmt: skip
    """Rows theta, psi, theta', psi' of every draw after `span` s: with `delayed`, volts
    (b0, b1) over `delay` s (one RK4 step), then (u0, u1) over the rest; else (u0, u1)
    over it all. LANES draws at a time."""
    out = np.empty_like(state)
    for j in range(0, state.shape[1], LANES):
        terms = (load(coef[0], j), load(coef[1], j), load(coef[2], j), load(coef[3], j),
                 load(coef[4], j), load(coef[5], j), load(coef[6], j))  # fmt: skip
        gains = (load(coef[7], j), load(coef[8], j), load(coef[9], j), load(coef[10], j))
        s = (load(state[0], j), load(state[1], j), load(state[2], j), load(state[3], j))
        dist, rest = (load(df1, j), load(df2, j)), splat(span)
        if delayed:
            d = load(delay, j)
            s = _integrate_lanes(s, (load(b0, j), load(b1, j)), d, 1, dist, gains, terms,
                                 (lo, hi))  # fmt: skip
            rest = span - d
        s = _integrate_lanes(s, (load(u0, j), load(u1, j)), rest, substeps, dist, gains, terms,
                             (lo, hi))  # fmt: skip
        for i in range(4):
            store(out[i], j, s[i])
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
        self._zero = np.zeros(draws)  # the delay's volts and span where there is none
        self._out: np.ndarray | None = None  # the last call's rows, and the state they are
        self._state: State | None = None

    def _over(self, x: Any) -> np.ndarray:
        """x as the kernel takes it (one compiled signature): a C-contiguous float array
        over the draws."""
        if type(x) is np.ndarray and x.flags.c_contiguous and x.dtype == np.float64:
            return x
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (self.n,)))

    def rows(self, state: State) -> np.ndarray:
        """`state` as (4, N) rows: the last call's own, or stacked."""
        if state is self._state:
            return self._out  # type: ignore[return-value]
        return np.stack([self._over(x) for x in state])

    def __call__(self, state: State, u: tuple[Any, Any], span: float, substeps: int,
                 dist: tuple[Any, Any], before: tuple[Any, Any] | None = None,
                 delay: Any = None) -> State:  # fmt: skip
        """`state` after `span` s of volts `u`, or of `before` for the first `delay` s
        (one RK4 step) and `u` after."""
        f = self._over
        rows = self.rows(state)
        b0 = b1 = d = self._zero
        if before is not None:
            b0, b1, d = f(before[0]), f(before[1]), f(delay)
        self._out = out = _advance(rows, b0, b1, d, f(u[0]), f(u[1]), float(span), substeps,
                                   f(dist[0]), f(dist[1]), self.coef, self.lo, self.hi,
                                   before is not None)  # fmt: skip
        self._state = (out[0], out[1], out[2], out[3])
        return self._state
