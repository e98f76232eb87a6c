"""The 2-DOF helicopter model of the paper, eqs. (1)-(2), with Table 1 parameters.

State x = (theta, psi, theta_dot, psi_dot) in rad and rad/s, inputs u = (V_theta, V_psi)
in motor volts. The functions here are the nominal model (Delta f = 0, delta_ij = 0);
the simulator adds the uncertainty of Section V-C on top, and the model-based
controllers (LQR, OFLC) use this nominal model, as the paper does.
"""

from dataclasses import dataclass

import numpy as np

from heli_hil.elementwise import cos, sin

Terms = tuple[float, float, float, float, float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class HeliParams:
    """Table 1 of the paper (SI units) plus gravity."""

    m_heli: float
    l_cm: float
    j_eq_p: float
    j_eq_y: float
    k_pp: float
    k_py: float
    k_yp: float
    k_yy: float
    b_p: float
    b_y: float
    gravity: float

    @property
    def lambda1(self) -> float:
        """Lambda_1 = J_p + m l^2, eq. (2)."""
        return self.j_eq_p + self.m_heli * self.l_cm**2

    def lambda2(self, theta: float) -> float:
        """Lambda_2 = J_y + m l^2 cos^2(theta), eq. (2)."""
        return yaw_inertia(self.j_eq_y, self.m_heli * self.l_cm**2, cos(theta))

    def gravity_voltage(self, theta: float) -> float:
        """Pitch voltage that balances gravity at theta, m g l cos(theta) / K_pp, eq. (44)."""
        return self.m_heli * self.gravity * self.l_cm * cos(theta) / self.k_pp

    @property
    def terms(self) -> Terms:
        """Eq. (2)'s constants, for `drift_at` and `gains_at`: (m l^2, b_p, m g l,
        Lambda_1, b_y, J_y, K_pp, K_py, K_yp, K_yy)."""
        ml2 = self.m_heli * self.l_cm**2
        return (ml2, self.b_p, self.m_heli * self.gravity * self.l_cm, self.lambda1,
                self.b_y, self.j_eq_y, self.k_pp, self.k_py, self.k_yp, self.k_yy)  # fmt: skip


def yaw_inertia(j_y: float, ml2: float, c: float) -> float:
    """Lambda_2 = J_y + m l^2 cos^2(theta) of eq. (2) at c = cos(theta)."""
    return j_y + ml2 * (c * c)


def drift_at(k: Terms, s: float, c: float, dtheta: float, dpsi: float) -> tuple[float, float]:
    """Nominal drift accelerations (f_1, f_2) of eq. (2) without Delta f, at s = sin(theta)
    and c = cos(theta), from the model's `terms`. Elementwise; controllers/kernel.py
    compiles it for a batch of draws (the OFLC's model, eq. 48)."""
    ml2, bp, mgl, l1, by, jy = k[0], k[1], k[2], k[3], k[4], k[5]
    f1 = -(ml2 * dpsi * dpsi * s * c + bp * dtheta + mgl * c) / l1
    f2 = (2.0 * ml2 * dtheta * dpsi * s * c - by * dpsi) / yaw_inertia(jy, ml2, c)
    return f1, f2


def gains_at(k: Terms, c: float) -> tuple[float, float, float, float]:
    """Nominal input matrix entries (g_11, g_12, g_21, g_22) of eq. (2) at c = cos(theta),
    from the model's `terms` (as `drift_at`)."""
    l1, l2 = k[3], yaw_inertia(k[5], k[0], c)
    return k[6] / l1, k[7] / l1, k[8] / l2, k[9] / l2


def drift(p: HeliParams, theta: float, dtheta: float, dpsi: float) -> tuple[float, float]:
    """Nominal drift accelerations (f_1, f_2) of eq. (2) without Delta f."""
    return drift_at(p.terms, sin(theta), cos(theta), dtheta, dpsi)


def input_gains(p: HeliParams, theta: float) -> tuple[float, float, float, float]:
    """Nominal input matrix entries (g_11, g_12, g_21, g_22) of eq. (2)."""
    return gains_at(p.terms, cos(theta))


def accelerations(
    p: HeliParams, theta: float, dtheta: float, dpsi: float, u: tuple[float, float]
) -> tuple[float, float]:
    """(theta'', psi'') of eq. (2) with the nominal model (Delta f = 0) for volts u."""
    k, c = p.terms, cos(theta)
    f1, f2 = drift_at(k, sin(theta), c, dtheta, dpsi)
    g11, g12, g21, g22 = gains_at(k, c)
    return f1 + g11 * u[0] + g12 * u[1], f2 + g21 * u[0] + g22 * u[1]


def linearised_lqi(p: HeliParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the model linearised at theta = 0 with gravity fed forward, augmented
    with the integrals of theta and psi: state [theta, psi, theta', psi', int theta,
    int psi], as in Quanser's LQR+I design behind eq. (45)."""
    g11, g12, g21, g22 = input_gains(p, 0.0)
    a = np.zeros((6, 6))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 2] = -p.b_p / p.lambda1
    a[3, 3] = -p.b_y / p.lambda2(0.0)
    a[4, 0] = a[5, 1] = 1.0
    b = np.zeros((6, 2))
    b[2] = (g11, g12)
    b[3] = (g21, g22)
    return a, b
