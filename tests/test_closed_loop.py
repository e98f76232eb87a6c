"""Closed-loop behaviour of the five controllers in simulation."""

import math

import numpy as np
import pytest

from heli_hil.config import load_config
from heli_hil.controllers.registry import CONTROLLER_NAMES, make_controller
from heli_hil.references import REFERENCE_NAMES, RefSample
from heli_hil.safety import NonFiniteCommand, VoltageClamp
from heli_hil.tools.simulate import simulate

SETTLE_S = 15.0  # lift-off from the stop and the slow MFSMC surface (lambda = 5 s) are over
STABLE_DEG = 6.0  # a stable run tracks within this after settling; unstable runs leave by 30+


@pytest.mark.parametrize("reference", REFERENCE_NAMES)
@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_every_controller_is_stable_on_every_reference_nominal(cfg, controller, reference):
    run = simulate(cfg, controller, reference, "nominal", duration=40.0)
    et, ep = run.errors()
    late = run.t >= SETTLE_S
    worst = math.degrees(max(np.abs(et[late]).max(), np.abs(ep[late]).max()))
    assert worst < STABLE_DEG
    assert np.abs(run.data["u_theta"]).max() <= 24.0
    assert np.abs(run.data["u_psi"]).max() <= 15.0


def test_lowered_clamps_bound_every_applied_voltage(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("safety: {max_motor_volts: [14.0, 4.0]}\n")
    cfg = load_config(path)
    run = simulate(cfg, "lqr", "step", "uncertain", duration=5.0)
    assert np.abs(run.data["u_theta"]).max() == pytest.approx(14.0)  # saturates at take-off
    assert np.abs(run.data["u_psi"]).max() <= 4.0
    assert np.abs(run.data["u_cmd_theta"]).max() > 14.0  # the controller asked for more


def test_clamp_refuses_non_finite():
    clamp = VoltageClamp(24.0, 15.0)
    assert clamp.apply((30.0, -20.0)) == (24.0, -15.0)
    assert clamp.apply((1.5, -2.5)) == (1.5, -2.5)
    with pytest.raises(NonFiniteCommand):
        clamp.apply((float("nan"), 0.0))
    with pytest.raises(NonFiniteCommand):
        clamp.apply((0.0, float("inf")))
    # a batch of draws (compiled): each draw as alone, and one that is not finite refused
    up, uy = clamp.apply((np.array([30.0, 1.5, -30.0]), np.array([-20.0, -2.5, 15.0])))
    assert up.tolist() == [24.0, 1.5, -24.0] and uy.tolist() == [-15.0, -2.5, 15.0]
    for bad in ((np.array([0.0, np.nan]), np.zeros(2)), (np.zeros(2), np.array([np.inf, 0.0]))):
        with pytest.raises(NonFiniteCommand):
            clamp.apply(bad)


def test_same_seed_same_run_other_seed_other_noise(cfg):
    a = simulate(cfg, "ipd", "circle", "uncertain", duration=3.0, seed=7)
    b = simulate(cfg, "ipd", "circle", "uncertain", duration=3.0, seed=7)
    c = simulate(cfg, "ipd", "circle", "uncertain", duration=3.0, seed=8)
    for key in a.data:
        assert np.array_equal(a.data[key], b.data[key]), key
    assert not np.array_equal(a.data["theta"], c.data["theta"])


def test_ipd_estimates_h_as_eq5(cfg):
    """At rest on the stop y'' = 0, so h_hat(k) = -alpha u(k-1) and each step raises the
    pitch voltage by k_p |e| / alpha (eqs. 5, 10)."""
    ctrl = make_controller("ipd", cfg)
    y = (math.radians(-40.5), 0.0)
    ref = RefSample((math.radians(-10.5), 0.0), (0.0, 0.0), (0.0, 0.0))
    u = ctrl.step(0.0, y, ref, (0.0, 0.0))
    u2 = ctrl.step(0.005, y, ref, u)
    alpha, kp = cfg.controllers.ipd.alpha[0], cfg.controllers.ipd.kp[0]
    assert ctrl.internals()["h_hat_theta"] == pytest.approx(-alpha * u[0], abs=1e-9)
    assert u2[0] - u[0] == pytest.approx(kp * math.radians(30.0) / alpha, rel=1e-6)


def test_uncertainty_hurts_model_based_more_than_model_free(cfg):
    """The robustness claim of Section V-C on the circle: the model-based controllers lose
    more from nominal to uncertain than iPD does."""

    def loss(name):
        nom = simulate(cfg, name, "circle", "nominal", duration=40.0).j_iae()
        unc = simulate(cfg, name, "circle", "uncertain", duration=40.0).j_iae()
        return unc / nom

    assert loss("ipd") < loss("lqr") and loss("ipd") < loss("oflc")


def test_skipped_cycles_hold_their_volts_and_are_not_recorded(cfg):
    """`skipped` replays a real-time loop's missed cycles offline: no step, no row, the
    last volts held over the gap (what the rig did while the loop was late)."""
    fly = {"duration": 2.0, "settle_s": 10.0}  # off the stop: the held volts move the arm
    full = simulate(cfg, "ipd", "circle", "uncertain", **fly)
    gap = range(200, 220)  # 100 ms missed at t = 1 s
    run = simulate(cfg, "ipd", "circle", "uncertain", **fly, skipped=gap)
    k = np.rint(run.t / cfg.run.period_s).astype(int)
    assert len(run.t) == len(full.t) - len(gap) and not set(gap) & set(k.tolist())
    before = {n: run.data[n][k < 200] for n in ("theta", "u_theta")}
    assert all(np.array_equal(v, full.data[n][: len(v)]) for n, v in before.items())
    # the arm flew on under the held volts: the first sample after the gap differs
    after = int(np.searchsorted(k, 220))
    assert run.data["theta_true"][after] != full.data["theta_true"][220]
