"""The trainer is Kleinman's policy iteration from data: on a linear system with known
A, B (used only to make the data), it must reach the Riccati gain."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are

from heli_hil.tools.irl import Basis, TrainingError, policy_iteration

A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-0.1, -0.5, -0.7]])
B = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 1.0]])
Q = np.diag([4.0, 1.0, 0.5])
R = np.diag([1.0, 2.0])
K0 = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # stabilising, far from optimal
DT = 0.005


def probe(t):
    return np.array(
        [
            0.8 * np.sin(1.3 * t) + 0.5 * np.sin(7.1 * t),
            0.6 * np.sin(2.9 * t) + 0.4 * np.cos(5.3 * t),
        ]
    )


def collect(seconds=6.0):
    """Behaviour: u = -K0 x + probe(t), simulated finely, sampled every DT."""
    t = np.arange(0.0, seconds + DT / 2, DT)
    sol = solve_ivp(
        lambda tt, x: A @ x + B @ (-K0 @ x + probe(tt)),
        (0, seconds), np.array([1.0, -0.5, 0.3]), t_eval=t, rtol=1e-10, atol=1e-12,
    )  # fmt: skip
    x = sol.y.T
    u = np.array([-K0 @ xi + probe(ti) for xi, ti in zip(x, t, strict=True)])
    return x, u


BASIS = Basis(value_states=(0, 1, 2), policy_states=(0, 1, 2))


def test_converges_to_riccati_gain_within_one_percent():
    x, u = collect()
    res = policy_iteration(x, u, DT, BASIS, Q, R, -K0.T, tolerance=1e-8)
    k_opt = np.linalg.solve(R, B.T @ solve_continuous_are(A, B, Q, R))
    k_learned = -res.w_u.T
    assert res.converged
    assert np.all(np.abs(k_learned - k_opt) <= 0.01 * np.abs(k_opt) + 1e-6)
    # and the critic is the Riccati solution: V = 1/2 x^T P x
    p = solve_continuous_are(A, B, Q, R)
    assert res.w_v[0] == pytest.approx(0.5 * p[0, 0], rel=0.01)


def test_starting_from_the_behaviour_gain_is_not_the_answer():
    x, u = collect()
    res = policy_iteration(x, u, DT, BASIS, Q, R, -K0.T, max_iterations=1)
    k_opt = np.linalg.solve(R, B.T @ solve_continuous_are(A, B, Q, R))
    assert np.max(np.abs(-res.w_u.T - k_opt)) > 0.05  # one step is not yet converged


def test_unexcited_data_is_refused():
    x, _ = collect(2.0)
    u = np.zeros((len(x), 2))
    x[:, 2] = 0.0  # a state that never moves: its monomials are all zero
    with pytest.raises(TrainingError, match="rank"):
        policy_iteration(x, u, DT, BASIS, Q, R, -K0.T)


def test_too_few_samples_refused():
    x, u = collect(0.05)
    with pytest.raises(TrainingError, match="intervals for"):
        policy_iteration(x, u, DT, BASIS, Q, R, -K0.T)
