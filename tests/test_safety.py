"""The guard and the state machine, which every actuation path goes through."""

import math

import pytest

from heli_hil.safety import Guard, SafetyFault, State, Supervisor, VoltageClamp

P = 0.005


def guard(slew=None):
    return Guard(VoltageClamp(24.0, 15.0), P, 0.04, slew)


def test_clamp_and_nan():
    g = guard()
    assert g.command((30.0, -40.0)) == (24.0, -15.0)
    with pytest.raises(SafetyFault, match="not finite"):
        g.command((math.nan, 0.0))


def test_slew_rate_limits_each_step():
    g = guard(slew=100.0)  # 0.5 V per 5 ms period
    assert g.command((10.0, -10.0)) == (0.5, -0.5)
    assert g.command((10.0, -10.0)) == (1.0, -1.0)


def test_a_late_sample_is_held_and_counted_then_faults_past_the_limit():
    g = guard()  # 40 ms, whatever the period
    assert g.check_sample(1, 0.001)  # new
    assert not g.check_sample(1, 0.006)  # no new sample this cycle: hold the last one
    assert not g.check_sample(1, 0.039)
    assert g.check_sample(2, 0.002)
    assert g.holds == 2 and g.max_age_s == 0.039
    with pytest.raises(SafetyFault, match=r"stale encoder sample: 41\.0 ms old \(limit 40 ms\)"):
        g.check_sample(2, 0.041)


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
