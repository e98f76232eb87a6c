"""The helicopter model: eq. (45) from an LQR design, the plant's physics."""

import math

import numpy as np
import pytest

from heli_hil.config import ScenarioConfig
from heli_hil.controllers.lqr import design_gain
from heli_hil.device_sim.plant import Plant
from heli_hil.device_sim.scenario import Uncertainty
from heli_hil.model import drift, input_gains

QUANSER_Q = [200, 150, 100, 200, 50, 50]


def test_eq45_gain_is_the_lqr_design_on_the_linearised_model(cfg):
    k = design_gain(cfg.rig.params.to_params(), QUANSER_Q, [1, 1])
    paper = np.array(cfg.controllers.lqr.gain)
    assert np.max(np.abs(k - paper)) < 0.1


def test_a_different_weighting_gives_a_different_gain(cfg):
    k = design_gain(cfg.rig.params.to_params(), [1] * 6, [1, 1])
    assert np.max(np.abs(k - np.array(cfg.controllers.lqr.gain))) > 1.0


def nominal_plant(cfg):
    return Plant.from_config(cfg, ScenarioConfig())


def test_plant_accelerations_follow_eq1(cfg):
    plant = nominal_plant(cfg)
    p = cfg.rig.params.to_params()
    x0 = (0.1, 0.2, 0.3, -0.4)
    u = (9.0, -2.0)
    h = 1e-6
    plant.state = x0
    x1 = plant.advance(u, h, 1, (0.0, 0.0))
    f1, f2 = drift(p, x0[0], x0[2], x0[3])
    g11, g12, g21, g22 = input_gains(p, x0[0])
    assert (x1[2] - x0[2]) / h == pytest.approx(f1 + g11 * u[0] + g12 * u[1], rel=1e-4)
    assert (x1[3] - x0[3]) / h == pytest.approx(f2 + g21 * u[0] + g22 * u[1], rel=1e-4)


def test_gravity_voltage_holds_level_flight(cfg):
    plant = nominal_plant(cfg)
    p = cfg.rig.params.to_params()
    plant.state = (0.0, 0.0, 0.0, 0.0)
    # balance gravity on pitch with zero yaw torque: both motors act on both axes (eq. 1)
    mgl = p.m_heli * p.gravity * p.l_cm
    vp, vy = np.linalg.solve([[p.k_pp, p.k_py], [p.k_yp, p.k_yy]], [mgl, 0.0])
    for _ in range(200):
        plant.advance((vp, vy), 0.005, 5, (0.0, 0.0))
    assert abs(plant.state[0]) < 1e-9 and abs(plant.state[1]) < 1e-9


def test_rests_on_stop_without_power_and_amplifiers_saturate(cfg):
    plant = nominal_plant(cfg)
    for _ in range(100):
        plant.advance((0.0, 0.0), 0.005, 5, (0.0, 0.0))
    assert plant.state[0] == pytest.approx(math.radians(-40.5))
    assert plant.state[2] == 0.0
    assert cfg.rig.io().clip((100.0, -100.0)) == (24.0, -15.0)  # the amplifiers' rails


def test_uncertainty_scales_gains_as_section_vc(cfg):
    unc = Uncertainty.from_config(cfg.scenario("uncertain"))
    assert unc.gain_scale == pytest.approx((0.847, 1.165, 1.137, 0.815))
    assert unc.noise_std == pytest.approx(math.radians(math.sqrt(0.0141)))
