"""The eq. (6)-(7) differentiators against analytic derivatives."""

import math

import numpy as np
import pytest

from heli_hil.controllers.filters import DerivativeFilter, tustin

W, Z, DT = 20 * math.pi, 0.85, 0.005


def run(signal, n):
    f = DerivativeFilter(W, Z, DT)
    out = np.array([f.update(signal(k * DT)) for k in range(n)])
    return out[:, 0], out[:, 1]


def test_ramp_slope_is_exact_in_steady_state():
    dy, ddy = run(lambda t: 0.3 * t - 0.1, 400)
    assert dy[-1] == pytest.approx(0.3, rel=1e-9)
    assert abs(ddy[-1]) < 1e-9


def test_parabola_curvature_exact_and_slope_lags_by_filter_delay():
    c = 0.7
    dy, ddy = run(lambda t: c * t * t, 600)
    t_end = 599 * DT
    assert ddy[-1] == pytest.approx(2 * c, rel=1e-6)
    # H(s) lags a ramp by 2 zeta / omega: L1 of c t^2 tends to 2 c (t - 2 zeta / omega)
    assert dy[-1] == pytest.approx(2 * c * (t_end - 2 * Z / W), rel=1e-4)


def test_value_is_the_low_passed_signal():
    """`value` is H y (eq. 6's y_f): a ramp comes out late by 2 zeta / omega."""
    f = DerivativeFilter(W, Z, DT)
    for k in range(600):
        f.update(0.3 * k * DT)
    assert f.value == pytest.approx(0.3 * (599 * DT - 2 * Z / W), rel=1e-4)


@pytest.mark.parametrize("freq_hz", [0.2, 1.0, 3.0])
def test_sine_matches_continuous_filter_response(freq_hz):
    w = 2 * math.pi * freq_hz
    n = 4000
    dy, ddy = run(lambda t: math.sin(w * t), n)
    t = np.arange(n) * DT
    s = 1j * w
    h = W * W / (s * s + 2 * Z * W * s + W * W)
    for est, gain in ((dy, s * h), (ddy, s * s * h)):
        expected = np.imag(gain * np.exp(1j * w * t))  # steady state of L(s) on sin(w t)
        tail = slice(n // 2, None)
        err = np.max(np.abs(est[tail] - expected[tail])) / abs(gain)
        assert err < 0.01  # Tustin warping at these frequencies is far below 1 %


def test_first_sample_starts_at_rest_and_reset_forgets():
    f = DerivativeFilter(W, Z, DT)
    assert f.update(-0.7) == pytest.approx((0.0, 0.0), abs=1e-12)
    for _ in range(50):
        f.update(0.5)
    f.reset()
    assert f.update(2.0) == pytest.approx((0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize(
    ("omega", "zeta", "dt"), [(W, Z, DT), (5.0, 0.3, 0.001), (80.0, 1.2, 0.02)]
)
def test_tustin_is_scipys_bilinear_cont2discrete(omega, zeta, dt):
    from scipy.signal import cont2discrete

    a = np.array([[0.0, 1.0], [-omega * omega, -2.0 * zeta * omega]])
    b = np.array([[0.0], [omega * omega]])
    c, d = a.copy(), b.copy()
    ours = tustin(a, b, c, d, dt)
    theirs = cont2discrete((a, b, c, d), dt, method="bilinear")[:4]
    for mine, ref in zip(ours, theirs, strict=True):
        assert np.allclose(mine, ref, rtol=1e-12, atol=1e-12)
