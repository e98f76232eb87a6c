"""Tracking metrics of the paper: J_e (eq. 62) and J_IAE (eq. 63)."""

import numpy as np


def j_e(e_theta: np.ndarray, e_psi: np.ndarray) -> np.ndarray:
    """Eq. (62): log10((|e_theta| + |e_psi|) / 2), sample by sample, in the errors' unit.
    A sample with zero error gives -inf (plots leave it out)."""
    with np.errstate(divide="ignore"):
        return np.log10((np.abs(e_theta) + np.abs(e_psi)) / 2.0)


def j_iae(t: np.ndarray, e_theta: np.ndarray, e_psi: np.ndarray) -> float:
    """Eq. (63): (1/T) int_0^T (|e_theta| + |e_psi|) dt, trapezoidal, in the errors' unit."""
    span = float(t[-1] - t[0])
    if span <= 0.0:
        raise ValueError("J_IAE needs samples spanning a positive time")
    return float(np.trapezoid(np.abs(e_theta) + np.abs(e_psi), t) / span)
