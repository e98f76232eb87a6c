"""The guard and the state machine, which every actuation path goes through."""

import math

import pytest

from heli_hil.safety import Guard, SafetyFault, State, Supervisor, VoltageClamp

P = 0.005


def guard(slew=None):
    return Guard(VoltageClamp(24.0, 15.0), P, 3, 3, slew)


def test_clamp_and_nan():
    g = guard()
    assert g.command((30.0, -40.0)) == (24.0, -15.0)
    with pytest.raises(SafetyFault, match="not finite"):
        g.command((math.nan, 0.0))


def test_slew_rate_limits_each_step():
    g = guard(slew=100.0)  # 0.5 V per 5 ms period
    assert g.command((10.0, -10.0)) == (0.5, -0.5)
    assert g.command((10.0, -10.0)) == (1.0, -1.0)


def test_stale_sample_and_stopped_counter():
    g = guard()
    g.check_sample(1, 0.001)
    with pytest.raises(SafetyFault, match="stale"):
        g.check_sample(2, 3 * P + 1e-4)
    g = guard()
    g.check_sample(7, 0.0)
    g.check_sample(7, 0.0)
    g.check_sample(7, 0.0)
    with pytest.raises(SafetyFault, match="counter stopped at 7"):
        g.check_sample(7, 0.0)


def test_fault_latches_until_reset():
    s = Supervisor()
    s.go(State.ARMED)
    s.go(State.RUNNING)
    s.trip("boom")
    s.go(State.STOPPING)
    s.go(State.SAFE)
    assert s.state is State.FAULT and s.fault == "boom"
    s.reset()
    assert s.state is State.INIT
    with pytest.raises(RuntimeError):
        s.go(State.SAFE)  # INIT cannot jump to SAFE
