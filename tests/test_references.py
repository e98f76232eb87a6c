"""References: analytic derivatives, eq. (59) geometry, metrics (62)-(63)."""

import math

import numpy as np
import pytest

from heli_hil.metrics import j_e, j_iae
from heli_hil.references import REFERENCE_NAMES, make_reference
from heli_hil.units import deg2rad


@pytest.mark.parametrize("name", ["circle", "harmonic"])
def test_smooth_reference_derivatives_match_finite_differences(cfg, name):
    ref = make_reference(name, cfg.references)
    h = 1e-5
    for t in np.linspace(0.3, 79.0, 37):
        a, b = ref.sample(t - h), ref.sample(t + h)
        mid = ref.sample(t)
        for i in (0, 1):
            assert mid.vel[i] == pytest.approx((b.pos[i] - a.pos[i]) / (2 * h), abs=1e-6)
            assert mid.acc[i] == pytest.approx((b.vel[i] - a.vel[i]) / (2 * h), abs=1e-6)


def test_circle_lies_on_eq59(cfg):
    ref = make_reference("circle", cfg.references)
    for t in np.linspace(0, 80, 101):
        th, ps = ref.sample(t).pos
        assert (th - deg2rad(-10)) ** 2 + (ps - deg2rad(-20)) ** 2 == pytest.approx(
            deg2rad(20) ** 2
        )


def test_square_is_continuous_on_its_edges_with_piecewise_constant_speed(cfg):
    ref = make_reference("square", cfg.references)
    t = np.linspace(0, 40, 40001)
    pos = np.array([ref.sample(x).pos for x in t])
    vel = np.array([ref.sample(x).vel for x in t])
    assert np.max(np.abs(np.diff(pos, axis=0))) < deg2rad(0.01)
    speed = np.abs(vel).sum(axis=1)
    assert np.allclose(speed, deg2rad(8.0))  # 4 * 40 deg per 20 s
    off = np.abs(pos - np.array([deg2rad(-10), deg2rad(-20)]))
    assert np.allclose(off.max(axis=1), deg2rad(20))  # always on the square's boundary


def test_harmonic_is_eq60_61(cfg):
    ref = make_reference("harmonic", cfg.references)
    t = 13.7
    th = (
        -8 * math.cos(math.pi * t / 25)
        + 7 * math.sin(2 * math.pi * t / 25 + math.pi / 4)
        + 4 * math.sin(7 * math.pi * t / 50 + math.pi / 3)
        - 10
    )
    ps = (
        2 * math.sin(math.pi * t / 10)
        - 6 * math.sin(27 * math.pi * t / 50 + math.pi / 9)
        - 4 * math.cos(16 * math.pi * t / 25 + math.pi / 3)
        - 20
    )
    assert ref.sample(t).pos == pytest.approx((deg2rad(th), deg2rad(ps)))


def test_every_named_reference_builds(cfg):
    for name in REFERENCE_NAMES:
        assert make_reference(name, cfg.references).name == name


def test_metrics():
    t = np.linspace(0, 80, 16001)
    e1, e2 = np.full_like(t, 0.2), np.full_like(t, -0.4)
    assert j_iae(t, e1, e2) == pytest.approx(0.6)
    assert j_e(np.array([1.0]), np.array([-1.0]))[0] == pytest.approx(0.0)
    with pytest.raises(ValueError):
        j_iae(t[:1], e1[:1], e2[:1])


def test_j_e_of_zero_error_is_minus_infinity_without_a_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert j_e(np.array([0.0]), np.array([0.0]))[0] == -np.inf
