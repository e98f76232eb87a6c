"""Off-policy integral reinforcement learning: actor-critic least-squares policy
iteration from input-state data, eqs. (35)-(42). No model of the system is used.

Data: states x(t_j) sampled at a fixed step and the behaviour input u'(t_j) that was
applied. Critic V = w_V^T phi_V(x) with phi_V the quadratic monomials of chosen states;
actor u = w_u^T phi_u(x) with phi_u a chosen set of states (linear). For a linear system
and these bases this is Kleinman's policy iteration done from data (Jiang & Jiang 2012);
on the helicopter's error state it is not, and converges only linearly (docs/mfdc.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from heli_hil.errors import HeliError


class TrainingError(HeliError, ValueError):
    """The data cannot support the least-squares problem (rank, conditioning, size)."""


@dataclass(frozen=True)
class Basis:
    """Which state columns form phi_V (quadratic monomials) and phi_u (linear)."""

    value_states: tuple[int, ...]
    policy_states: tuple[int, ...]

    @property
    def value_pairs(self) -> list[tuple[int, int]]:
        v = self.value_states
        return [(v[a], v[b]) for a in range(len(v)) for b in range(a, len(v))]

    def phi_v(self, x: np.ndarray) -> np.ndarray:
        """phi_V at every row of x: (N, K_V)."""
        return np.stack([x[:, a] * x[:, b] for a, b in self.value_pairs], axis=1)

    def phi_u(self, x: np.ndarray) -> np.ndarray:
        """phi_u at every row of x: (N, K_u)."""
        return x[:, list(self.policy_states)]


@dataclass
class IterationReport:
    iteration: int
    rank: int
    unknowns: int
    condition: float
    change: float


@dataclass
class TrainingResult:
    w_u: np.ndarray  # (K_u, m): u = w_u^T phi_u
    w_v: np.ndarray  # (K_V,)
    iterations: int
    converged: bool
    history: list[IterationReport] = field(default_factory=list)


def _interval_integral(y: np.ndarray, step: int, dt: float) -> np.ndarray:
    """Trapezoidal integrals of sampled rows y over consecutive intervals of `step`
    samples: (N_intervals, ...)."""
    trap = 0.5 * dt * (y[1:] + y[:-1])
    n = (len(trap) // step) * step
    return trap[:n].reshape(len(trap) // step, step, *y.shape[1:]).sum(axis=1)


class Equations:
    """Eqs. (36)-(39) over the data: for an actor w, the rows of P (rho) and the
    right-hand side pi of the least-squares problem (40), one per interval of
    `interval` samples."""

    def __init__(
        self, x: np.ndarray, u_behaviour: np.ndarray, dt: float, basis: Basis,
        q: np.ndarray, r: np.ndarray, interval: int,
    ):  # fmt: skip
        self.u_b, self.dt, self.r, self.interval = u_behaviour, dt, r, interval
        phi_v = basis.phi_v(x)
        self.phi_u = basis.phi_u(x)
        self.k_v, self.k_u = phi_v.shape[1], self.phi_u.shape[1]
        self.m = u_behaviour.shape[1]
        self.unknowns = self.k_v + self.m * self.k_u
        self.d_phi_v = phi_v[:-interval:interval] - phi_v[interval::interval]
        self.n_int = len(self.d_phi_v)
        self.xqx = np.einsum("ni,ij,nj->n", x, q, x)

    def rows(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u_k = self.phi_u @ w  # (N, m) target policy on the data
        r_delta = (self.u_b - u_k) @ self.r  # R (u' - u^k), R symmetric
        n = len(u_k)
        kron = (r_delta[:, :, None] * self.phi_u[:, None, :]).reshape(n, self.m * self.k_u)
        integ = _interval_integral(kron, self.interval, self.dt)[: self.n_int]
        rho = np.hstack([self.d_phi_v, -integ])
        cost = 0.5 * (self.xqx + np.einsum("ni,ij,nj->n", u_k, self.r, u_k))
        return rho, _interval_integral(cost, self.interval, self.dt)[: self.n_int]


def bellman_residual(eq: Equations, result: TrainingResult) -> float:
    """How well a trained critic and actor predict the data's integral Bellman equation
    (35) over the intervals of `eq`: ||P theta - pi|| / ||pi|| (0 is exact). On data the
    training did not see, this is the prediction check of docs/mfdc.md."""
    if eq.n_int < 1:
        raise TrainingError(f"the data hold no interval of {eq.interval} samples")
    rho, pi = eq.rows(result.w_u)
    theta = np.concatenate([result.w_v, result.w_u.ravel(order="F")])
    return float(np.linalg.norm(rho @ theta - pi) / np.linalg.norm(pi))


def policy_iteration(
    x: np.ndarray,
    u_behaviour: np.ndarray,
    dt: float,
    basis: Basis,
    q: np.ndarray,
    r: np.ndarray,
    w_u0: np.ndarray,
    *,
    tolerance: float = 1e-8,
    max_iterations: int = 100,
    max_condition: float = 1e12,
    interval: int = 1,
    report: Callable[[IterationReport], None] | None = None,
) -> TrainingResult:
    """Iterate eqs. (35)-(40) from the initial actor `w_u0` (K_u x m) until
    ||W_{k+1} - W_k|| <= tolerance (eq. 40's stopping rule)."""
    eq = Equations(x, u_behaviour, dt, basis, q, r, interval)
    k_v, k_u, m, unknowns = eq.k_v, eq.k_u, eq.m, eq.unknowns
    if eq.n_int < unknowns:
        raise TrainingError(
            f"{eq.n_int} intervals for {unknowns} unknowns: need at least as many intervals "
            "as weights (longer window or shorter interval)"
        )
    w = np.asarray(w_u0, dtype=float)
    w_bar = np.concatenate([np.zeros(k_v), w.ravel(order="F")])
    history: list[IterationReport] = []
    for k in range(1, max_iterations + 1):
        rho, pi = eq.rows(w)
        sv = np.linalg.svd(rho, compute_uv=False)
        tol_rank = sv[0] * max(rho.shape) * np.finfo(float).eps
        rank = int(np.sum(sv > tol_rank))
        condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
        if rank < unknowns:
            raise TrainingError(
                f"iteration {k}: P has rank {rank} < {unknowns} unknowns: the data does not "
                "excite every basis function (constant signal, or too little probing)"
            )
        if condition > max_condition:
            raise TrainingError(
                f"iteration {k}: least-squares condition number {condition:.3g} exceeds "
                f"{max_condition:.3g}: the data is too poorly excited to trust the weights"
            )
        new = np.linalg.lstsq(rho, pi, rcond=None)[0]  # eq. (40)
        change = float(np.linalg.norm(new - w_bar))
        w_bar = new
        w = new[k_v:].reshape(k_u, m, order="F")
        it = IterationReport(k, rank, unknowns, condition, change)
        history.append(it)
        if report is not None:
            report(it)
        if change <= tolerance:
            return TrainingResult(w, new[:k_v], k, True, history)
    return TrainingResult(w, w_bar[:k_v], max_iterations, False, history)
