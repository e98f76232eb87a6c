"""Low-pass differentiators of eqs. (6)-(7), discretised for the control period.

One second-order low-pass H(s) = w^2 / (s^2 + 2 zeta w s + w^2) in state space gives
y_f = H y, y_f' = L_1 y (eq. 6) and y_f'' = L_2 y (eq. 7) from the same two states.
The state space is discretised with the bilinear (Tustin) transform: it maps the stable
filter to a stable one, keeps the DC gains (so a ramp's slope and a parabola's curvature
come out exact in steady state) and, unlike a zero-order hold of the input, does not
treat the sampled angle as a staircase. `tustin` is scipy.signal.cont2discrete's
bilinear formula (alpha 1/2) in numpy, checked against it in tests/test_filters.py:
importing scipy.signal costs every service start 2.6 s here (it imports scipy.stats),
and 60 s in an emulated guest.
"""

from __future__ import annotations

import numpy as np

Matrix = np.ndarray


def tustin(
    a: Matrix, b: Matrix, c: Matrix, d: Matrix, dt: float
) -> tuple[Matrix, Matrix, Matrix, Matrix]:
    """The bilinear transform of (A, B, C, D) at period dt, as scipy's cont2discrete
    (method "bilinear"): with M = (I - A dt/2)^-1, Ad = M (I + A dt/2), Bd = M B dt,
    Cd = C M, Dd = D + C M B dt/2."""
    eye = np.eye(a.shape[0])
    m = np.linalg.inv(eye - 0.5 * dt * a)
    return m @ (eye + 0.5 * dt * a), m @ b * dt, c @ m, d + c @ m @ b * (0.5 * dt)


class DerivativeFilter:
    """Filtered first and second derivative of one sampled signal, eqs. (6)-(7), and the
    low-passed signal itself (`value`)."""

    def __init__(self, omega: float, zeta: float, dt: float):
        a = np.array([[0.0, 1.0], [-omega * omega, -2.0 * zeta * omega]])
        b = np.array([[0.0], [omega * omega]])
        c = np.array([[0.0, 1.0], [-omega * omega, -2.0 * zeta * omega], [1.0, 0.0]])
        d = np.array([[0.0], [omega * omega], [0.0]])
        ad, bd, cd, dd = tustin(a, b, c, d, dt)
        self._a = tuple(map(float, ad.ravel()))
        self._b = tuple(map(float, bd.ravel()))
        self._c = tuple(map(float, cd.ravel()))
        self._d = tuple(map(float, dd.ravel()))
        # state that a constant input u settles to: x = (I - Ad)^-1 Bd u
        self._x_per_u = tuple(map(float, np.linalg.solve(np.eye(2) - ad, bd).ravel()))
        self._x0 = 0.0
        self._x1 = 0.0
        self._primed = False
        self.value = 0.0  # y_f = H y at the latest step (eq. 6's low-passed signal)

    def reset(self) -> None:
        """Forget the past; the next sample starts the filter at rest on its value."""
        self._primed = False

    def update(self, y: float) -> tuple[float, float]:
        """Feed sample y(k); returns ([y']_est, [y'']_est) at step k."""
        if not self._primed:
            self._x0, self._x1 = self.at_rest(y)
            self._primed = True
        self._x0, self._x1, dy, ddy, self.value = derivative_step(
            self._x0, self._x1, y, self._a, self._b, self._c, self._d
        )
        return dy, ddy

    def coefficients(self) -> tuple[tuple[float, ...], ...]:
        """(Ad, Bd, Cd, Dd), each flattened by rows."""
        return self._a, self._b, self._c, self._d

    def at_rest(self, y: float) -> tuple[float, float]:
        """The state that a constant input y settles to, where the first sample starts."""
        return self._x_per_u[0] * y, self._x_per_u[1] * y


def derivative_step(
    x0: float,
    x1: float,
    y: float,
    a: tuple[float, ...],
    b: tuple[float, ...],
    c: tuple[float, ...],
    d: tuple[float, ...],
) -> tuple[float, float, float, float, float]:
    """One step of the discretised filter from its state (x0, x1) on sample y(k): the
    next state, [y']_est, [y'']_est and y_f at step k (eqs. 6-7). On floats for one
    flight; controllers/kernel.py compiles it for a batch of draws."""
    dy = c[0] * x0 + c[1] * x1 + d[0] * y
    ddy = c[2] * x0 + c[3] * x1 + d[1] * y
    value = c[4] * x0 + c[5] * x1 + d[2] * y
    return a[0] * x0 + a[1] * x1 + b[0] * y, a[2] * x0 + a[3] * x1 + b[1] * y, dy, ddy, value
