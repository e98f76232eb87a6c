"""The health checks (heli_hil.supervision): each trips on what it is for and not on a
healthy flight; and through the service over a real bus, in lockstep."""

import contextlib
import itertools
import json
import math
import re
from pathlib import Path

import pytest

from heli_hil.backends.base import BackendStatus
from heli_hil.config import load_config
from heli_hil.supervision import HealthFault, HealthMonitor
from heli_hil.tools.simulate import simulate
from tests.harness import hil

DT = 0.005


def monitor(**supervision):
    return HealthMonitor.from_config(load_config(overrides={"supervision": supervision}))


def fly(m, ys, us, report=None):
    """Feed samples (deg) and volts, one per period; the cycle it tripped, or None."""
    report = report or BackendStatus(enabled=True)
    for k, (y, u) in enumerate(zip(ys, us, strict=True)):
        m.check(k * DT, (math.radians(y[0]), math.radians(y[1])), u, report)


def test_pitch_outside_the_stops_is_a_sensor_fault():
    with pytest.raises(HealthFault, match=r"pitch_range: pitch 50\.0 deg") as exc:
        fly(monitor(), [(0.0, 0.0), (50.0, 0.0)], [(0.0, 0.0)] * 2)
    assert exc.value.check == "pitch_range" and exc.value.figures["pitch_deg"] == 50.0


def test_a_jump_the_rig_cannot_make_trips_and_noise_does_not():
    fly(monitor(), [(0.0, 0.0), (0.8, -0.8), (0.0, 0.0)], [(0.0, 0.0)] * 3)  # noise: fine
    with pytest.raises(HealthFault, match=r"jump: yaw moved 10\.00 deg in 5 ms"):
        fly(monitor(), [(0.0, 0.0), (0.0, 10.0)], [(0.0, 0.0)] * 2)
    # a reading that stood still 0.2 s has no speed to jump 8.8 deg with in one period
    with pytest.raises(HealthFault, match=r"jump: yaw moved 8\.80 deg in 5 ms"):
        fly(monitor(), [(-10.0, 0.0)] * 40 + [(-10.0, 8.8)], [(12.0, 0.0)] * 41)


def test_a_frozen_channel_trips_only_off_the_rest_stop_and_with_effort():
    n = round(0.25 / DT)
    ramp = [(12.0 + 4.0 * k / n, 0.0) for k in range(n)]  # 4 V of swing on pitch
    with pytest.raises(HealthFault, match="frozen: pitch reads constant"):
        fly(monitor(), [(-10.0, 0.0)] * n, ramp)
    fly(monitor(), [(-38.0, 0.0)] * n, ramp)  # near its rest stop: constant is right
    fly(monitor(), [(-10.0, 0.0)] * n, [(12.0, 0.0)] * n)  # a steady hover: fine


def _noisy(n, seed=5):
    """A hovering pitch (-10 deg) read through a 4096-count encoder with 0.12 deg of
    noise, as the uncertain scenario gives: it repeats a reading about one time in five."""
    import numpy as np

    count = 360.0 / 4096
    noise = np.random.default_rng(seed).normal(0.0, 0.12, n)
    return [(round((-10.0 + e) / count) * count, 0.0) for e in noise]


def test_a_noisy_channel_that_stops_changing_trips_within_its_noise():
    m, n = monitor(), 500  # 2.5 s: a full window of the channel's noise first
    ys = _noisy(n)
    fly(m, ys, [(12.0, 0.0)] * n)  # healthy: noise alone never repeats that long
    with pytest.raises(HealthFault, match=r"frozen: pitch reads constant .* repeats\) where its "
                       r"noise repeats a reading with p = 0\.\d\d") as exc:  # fmt: skip
        for k in range(40):  # stuck: trips in 16-17 repeats at p ~ 0.18 (1e-12)
            m.check((n + k) * DT, (math.radians(ys[-1][0]), 0.0), (12.0, 0.0),
                    BackendStatus(enabled=True))  # fmt: skip
    assert k < 25 and exc.value.figures["pitch_repeat_chance"] < 0.3
    held = monitor()
    fly(held, ys, [(12.0, 0.0)] * n)
    for k in range(40):  # the same reading held by the service (nothing new): not a run
        held.check((n + k) * DT, (math.radians(ys[-1][0]), 0.0), (12.0, 0.0),
                   BackendStatus(enabled=True), new=False)  # fmt: skip


def test_a_noiseless_arm_that_slows_down_is_not_frozen():
    """A quantised arm moving a count per sample repeats rarely, then stops: its changes
    were motion, not noise, so a long constant reading is right."""
    n = 500
    count = 360.0 / 4096
    ys = [(-30.0 + count * k, 0.0) for k in range(n)] + [(-30.0 + count * n, 0.0)] * 200
    fly(monitor(coast=False), ys, [(12.0, 0.0)] * len(ys))
    with pytest.raises(HealthFault, match="coast: pitch stopped dead"):  # from 17.6 deg/s
        fly(monitor(), ys, [(12.0, 0.0)] * len(ys))  # at once, on 12 V: coast's to judge


def _hover(fault_at: float | None, seconds: float = 5.0) -> float | None:
    """A PD hover at -10 deg on the nominal plant with the `residual` check on; from
    `fault_at` the pitch amplifier drives 0 V whatever is commanded. The time it
    tripped, or None."""
    from heli_hil.config import ScenarioConfig
    from heli_hil.device_sim.plant import Plant

    cfg = load_config(overrides={"supervision": {"residual": True}})
    p, plant = cfg.rig.params.to_params(), Plant.from_config(cfg, ScenarioConfig())
    plant.state = (math.radians(-10.0), 0.0, 0.0, 0.0)
    m, u = HealthMonitor.from_config(cfg), (0.0, 0.0)
    for k in range(round(seconds / DT)):
        th, ps, dth, dps = plant.state
        try:
            m.check(k * DT, (th, ps), u, BackendStatus(enabled=True))
        except HealthFault as exc:
            assert exc.check == "residual" and "pitch's unexplained acceleration" in str(exc)
            return k * DT
        u = (p.gravity_voltage(th) + 20.0 * (math.radians(-10.0) - th) - 3.0 * dth, -2.0 * dps)
        dead = fault_at is not None and k * DT >= fault_at
        plant.advance((0.0 if dead else u[0], u[1]), DT, 5, (0.0, 0.0))
    return None


def test_the_plant_residual_sees_a_dead_amplifier_and_not_a_hover():
    assert _hover(None) is None
    tripped = _hover(3.0)
    assert tripped is not None and 3.0 < tripped <= 3.2  # about 12 V of thrust gone


def envelope_monitor():
    return HealthMonitor.from_config(load_config(overrides={"supervision": {"envelope": True}}))


def test_the_envelope_ends_a_lifted_flight_near_a_stop_or_at_a_clamp():
    lift = [(-40.5 + 2.0 * k, 0.0) for k in range(8)]  # off the rest stop to -26.5 deg
    fly(envelope_monitor(), lift + lift[::-1][:3], [(15.0, 0.0)] * 11)  # -30.5: inside
    with pytest.raises(
        HealthFault, match=r"envelope: pitch -36\.0 deg came within 5 deg of its lower"
    ):
        fly(
            envelope_monitor(),
            [*lift, (-30.0, 0.0), (-33.0, 0.0), (-36.0, 0.0)],
            [(15.0, 0.0)] * 11,
        )
    with pytest.raises(HealthFault, match="envelope: yaw reached its 15 V clamp"):
        fly(envelope_monitor(), [*lift, (-26.5, 0.0)], [(15.0, 0.0)] * 8 + [(15.0, -15.0)])
    # before lift-off the arm lies on its stop, pushed hard: not the envelope's business
    fly(envelope_monitor(), [(-40.5, 0.0)] * 5, [(24.0, 15.0)] * 5)
    down = [(-26.5 - 2.0 * k, 0.0) for k in range(1, 6)]  # back to -36.5 deg
    fly(monitor(), lift + down, [(15.0, 0.0)] * 13)  # off by default


def test_the_applied_volts_must_match_the_command_they_reflect():
    m = monitor()
    ok = BackendStatus(1, (15.0, -6.0), enabled=True, motor_volts=(15.0, -6.01))
    m.check(0.0, (0.0, 0.0), (15.0, -6.0), ok)
    dead = BackendStatus(2, (15.0, -6.0), enabled=True, motor_volts=(0.0, -6.0))
    with pytest.raises(HealthFault, match=r"actuator: pitch amplifier applies 0\.00 V for 15\.00"):
        m.check(DT, (0.0, 0.0), (15.0, -6.0), dead)
    unknown = BackendStatus(3, None, enabled=True, motor_volts=(0.0, 0.0))
    monitor().check(0.0, (0.0, 0.0), (15.0, -6.0), unknown)  # nothing to hold it against


def test_full_voltage_without_effect_trips():
    n = round(0.6 / DT)
    with pytest.raises(HealthFault, match="saturated_still: pitch at its 24 V clamp"):
        fly(monitor(), [(-10.0 - 0.02 * k, 0.0) for k in range(n)], [(24.0, 0.0)] * n)
    fly(monitor(), [(-10.0 + 0.1 * k, 0.0) for k in range(n)], [(24.0, 0.0)] * n)  # it rises


@pytest.mark.parametrize(
    ("controller", "reference", "scenario"),
    list(
        itertools.product(
            ["lqr", "oflc", "ipd", "ipd_mfsmc", "ipd_mfdc"],
            ["circle", "square", "harmonic"],
            ["nominal", "uncertain"],
        )
    ),
)
def test_no_false_alarm_in_a_healthy_80_s_flight(controller, reference, scenario):
    """Issue 9's bar, through the same checks the service runs, offline (a trip raises)."""
    run = simulate(load_config(), controller, reference, scenario, supervise=True)
    assert len(run.t) == 16001


def _lockstep_drift(at: float, duration: float, **supervision):
    """The service in lockstep on the sim backend (iPD-MFDDC, circle, uncertain plant)
    with a pitch encoder drift of 100 counts/s (8.8 deg/s) from `at` s: its run and the
    peak true error (deg) from the onset to the cycle it faulted in (or its end)."""
    from heli_hil.controllers.registry import make_controller
    from heli_hil.device_sim.board_backend import SimBackend
    from heli_hil.device_sim.faults import parse_fault
    from heli_hil.references import reference_of
    from heli_hil.service import Service
    from heli_hil.telemetry import NoTelemetry
    from heli_hil.tools.fault_campaign import trip_time, true_peak_error

    over = {"service": {"realtime": {"mlockall": False}}, "supervision": supervision}
    cfg = load_config(overrides=over)
    spec = {"target": "encoder.pitch", "kind": "drift", "counts_per_s": 100.0}
    backend = SimBackend(cfg, lockstep=True, scenario="uncertain", seed=cfg.run.seed)
    backend.board.hw.faults.add(parse_fault({**spec, "at_s": at}), 0.0)
    svc = Service(cfg, backend, make_controller("ipd_mfdc", cfg), reference_of(cfg, "circle"),
                  NoTelemetry(), duration=duration, lockstep=True)  # fmt: skip
    with backend:
        res = svc.run()
    return res, true_peak_error(cfg, "uncertain", res, spec, at, trip_time(cfg, res))


def test_a_pitch_encoder_drift_mid_flight_is_caught_by_the_gravity_balance():
    """Issue 32: 8 s into a 16 s circle the other checks see nothing for 8 s (the true
    pitch on its upper stop); `balance` sees the volts hold a torque the reading does
    not need, within docs/faults.md's bound (here 0.55 s, 3.9 deg)."""
    res, peak = _lockstep_drift(8.0, 16.0)
    assert res.detection is not None and res.detection.check == "balance", res.fault
    assert res.tripped_t is not None and 8.0 < res.tripped_t <= 8.0 + 1.5
    assert peak < 10.0
    res, peak = _lockstep_drift(8.0, 16.0, balance=False)
    assert res.fault is None and peak > 40.0  # what it was: SAFE, the arm on its stop


@pytest.mark.parametrize("end", ["low", "high"])
def test_a_healthy_uncertain_flight_is_not_flagged_at_its_thrust_gains_ends(end):
    """The uncertain plant with Table 1's thrust gains at either end of their Monte
    Carlo range (k_pp, k_yy +-15 %, and the input-gain deltas of Section V-C on top):
    `balance` judges against the flight's own thrust gain, so no end trips it."""
    cfg = load_config()
    mc = cfg.montecarlo.uncertainty
    pick = 0 if end == "low" else 1
    plant = {k: mc[f"plant.{k}"].uniform[pick] for k in ("k_pp", "k_yy")}
    scenario = cfg.scenario("uncertain").model_copy(
        update={"plant": cfg.scenario("uncertain").plant.model_copy(update=plant)}
    )
    cfg = cfg.with_scenario(end, scenario)
    for reference in ("circle", "square"):
        run = simulate(cfg, "ipd_mfdc", reference, end, supervise=True)
        assert len(run.t) == 16001


def coasting_yaw(stop_at: int | None = None, brake: float = 0.0, n: int = 120):
    """A noiseless yaw reading moving at 6 deg/s (quantised to its counts) with the pitch
    hovering, and volts that give eq. (2)'s nominal model a yaw acceleration of -brake
    (rad/s^2); the true yaw slows at that rate, and from sample `stop_at` (if given) the
    reading sticks. Samples in deg, volts: for `fly`."""
    from heli_hil.model import drift, input_gains

    cfg = load_config()
    params, q = cfg.rig.params.to_params(), cfg.rig.io().yaw_encoder.rad_per_count
    theta, v0, u_p = math.radians(-10.0), math.radians(6.0), 12.0
    ys, us, psi, v = [], [], 0.0, v0
    for k in range(n):
        _, f2 = drift(params, theta, 0.0, v)
        _, _, g21, g22 = input_gains(params, theta)
        u_y = (-brake - f2 - g21 * u_p) / g22
        stuck = stop_at is not None and k >= stop_at
        reading = ys[-1][1] if stuck else math.degrees(round(math.radians(psi) / q) * q)
        ys.append((-10.0, reading))
        us.append((u_p, u_y))
        psi += math.degrees(v) * DT
        v = max(0.0, v - brake * DT)
    return ys, us


def test_a_moving_noiseless_channel_that_stops_dead_is_caught_by_coast():
    ys, us = coasting_yaw()
    fly(monitor(), ys, us)  # coasting on: nothing
    fly(monitor(), *coasting_yaw(brake=8.0))  # braked to rest by its volts: nothing
    ys, us = coasting_yaw(stop_at=60)
    with pytest.raises(HealthFault, match=r"coast: yaw stopped dead") as e:
        fly(monitor(), ys, us)
    assert e.value.figures["yaw_constant_s"] <= 0.035  # 6 deg/s: a count every 7 ms
    assert e.value.figures["yaw_speed_deg_s"] == pytest.approx(6.0, rel=0.2)
    fly(monitor(coast=False, frozen=False), ys, us)  # the check off: nothing trips


@pytest.mark.parametrize("period, seed", [(0.005, 1), (0.01, 6)])
def test_an_excitation_of_the_worn_plant_raises_no_false_alarm(tmp_path, period, seed):
    """The excitation (heli-experiment excite: its telegraph on the command) of the worn
    plant, every check on. At 5 ms (seed 1) its yaw brakes hard into a turn, a count a
    sample until it stands: the speed its changes showed was twice the arm's, and
    `coast` called it stopped dead at 23 s. At 10 ms (seed 6) the pitch stood within a
    count at a slow turn for 0.2 s, and the telegraph's 3 V step at its last sample made
    `frozen`'s volts swing, before the arm could answer it."""
    from heli_hil.references import FileReference
    from heli_hil.tools import excite

    over = {"excite": {"duration_s": 30.0, "seed": seed}, "run": {"period_s": period}}
    cfg = excite.plan(load_config(overrides=over))
    ref = excite.write_reference(cfg.excite, tmp_path / "excite.csv")
    run = simulate(cfg, excite.SPEC, FileReference(ref), "worn", supervise=True)
    assert run.t[-1] >= 30.0 - period


def index_pass(m, index, y=(0.0, 0.0)):
    m.check(0.0, y, (0.0, 0.0), BackendStatus(enabled=True), index=index)


def test_every_index_pulse_of_a_run_reads_where_its_first_did():
    m = monitor(index_deg=[None, None])  # no rig index angles: each run's first pulse
    index_pass(m, ((9, 0.3), None))  # a latch from before this run: no reference
    index_pass(m, ((10, 1.0), (1, -0.2)))  # the run's first pulses: the references
    index_pass(m, ((11, 1.0 + 2 * math.pi), (2, -0.2 + math.radians(0.4))))  # a turn on
    with pytest.raises(HealthFault, match=r"index: yaw reads its index pulse \+0\.60 deg") as e:
        index_pass(m, ((11, 1.0), (3, -0.2 + math.radians(0.6))))
    assert "first this run" in str(e.value)
    assert e.value.figures["yaw_index_off_deg"] == pytest.approx(0.6)
    off = monitor(index=False)
    for n, a in enumerate((0.0, 0.0, 1.0)):
        index_pass(off, ((n + 1, a), None))  # the check off: nothing trips


def test_an_index_pulse_must_read_the_rigs_index_angle_from_the_first_pass():
    """With the rig's index angles known (the default), the run's first pulse is checked
    too: a counter that started off its zero, or drifted from the start, is caught at
    its first pass; an axis set to null learns its reference from that pass."""
    pitch, yaw = (math.radians(a) for a in load_config().supervision.index_deg)
    m = monitor()
    index_pass(m, ((7, 1.0), (7, 2.0)))  # before this run: not read
    index_pass(m, ((8, pitch - 2 * math.pi + math.radians(0.3)), (8, yaw)))  # within 0.5 deg
    with pytest.raises(HealthFault, match=r"pitch reads its index pulse -4\.40 deg from the rig"):
        index_pass(m, ((9, pitch - math.radians(4.4)), (8, yaw)))
    first = monitor()
    index_pass(first, ((0, 0.0), (0, 0.0)))  # no pulse yet
    with pytest.raises(HealthFault, match=r"yaw reads its index pulse \+3\.00 deg from the rig"):
        index_pass(first, ((0, 0.0), (1, yaw + math.radians(3.0))))  # the very first pass
    mixed = monitor(index_deg=[math.degrees(pitch), None])
    index_pass(mixed, ((0, 0.0), (0, 0.0)))
    index_pass(mixed, ((1, pitch), (1, yaw + math.radians(3.0))))  # yaw: its reference
    with pytest.raises(HealthFault, match=r"yaw reads its index pulse -3\.00 deg from where"):
        index_pass(mixed, ((1, pitch), (2, yaw)))


def test_the_run_summary_says_where_the_index_pulses_read():
    from heli_hil.cli import index_lines

    assert index_lines(([], [])) == []
    near_180 = [math.radians(179.9), math.radians(-179.95)]  # one place, either side
    (line,) = index_lines(([math.radians(-20.0)] * 3, near_180))
    assert line == (
        "  index pulses read: pitch 3 at -20.00 to -20.00 deg, yaw 2 at 179.90 to 180.05 deg"
    )


def test_the_simulated_encoders_latch_their_index_pulse_as_a_decoder_does():
    """Each pass of `device.encoder_index_deg`, either way, latches the same reading on a
    healthy counter (exactly: the count at the edge); a drifting counter latches another."""
    from heli_hil.device_sim.faults import parse_fault
    from heli_hil.device_sim.hardware import Hardware

    hw = Hardware(load_config(), scenario="uncertain")
    hw.zero_encoders()
    idx = hw.index
    latches = []
    for k in range(3000):  # yaw swept 0 -> -40 -> 0 deg and back, noise included
        psi = math.radians(-20.0 - 20.0 * math.cos(2 * math.pi * k / 1500))
        hw.plant.state = (hw.plant.state[0], psi, 0.0, 0.0)
        hw.counts(k * 0.001)
        if idx.events[1] and (not latches or latches[-1][0] != idx.events[1]):
            latches.append((idx.events[1], idx.latched[1]))
    assert len(latches) >= 4 and len({c for _, c in latches}) == 1, latches
    hw.faults.add(parse_fault({"target": "encoder.yaw", "kind": "drift"}), 3.0)
    events = idx.events[1]
    for k in range(3000, 4500):
        psi = math.radians(-20.0 - 20.0 * math.cos(2 * math.pi * k / 1500))
        hw.plant.state = (hw.plant.state[0], psi, 0.0, 0.0)
        hw.counts(k * 0.001)
    assert idx.events[1] != events and idx.latched[1] != latches[0][1]


@pytest.mark.parametrize(
    ("fault", "check"),
    [
        ({"target": "encoder.pitch", "kind": "off"}, "jump"),
        ({"target": "encoder.pitch", "kind": "stuck"}, "frozen"),
        ({"target": "amplifier.yaw", "kind": "dead"}, "actuator"),
        ({"target": "encoder.yaw", "kind": "drift"}, "index"),  # the next index pass, ~5.2 s
        ({"target": "encoder.pitch", "kind": "drift", "at_s": 0.0}, "index"),  # at lift-off
    ],
    ids=["pitch-off", "pitch-stuck", "yaw-amplifier-dead", "yaw-drift", "pitch-drift-from-start"],
)
def test_an_injected_fault_is_detected_and_the_rig_made_safe(netns, tmp_path, fault, check):
    from tests.harness import DeviceProcess, fresh_bus_spec

    bus = fresh_bus_spec()
    spec = json.dumps({"at_s": 3.0, **fault})
    dev = DeviceProcess(bus, tmp_path, "--lockstep", "--scenario", "uncertain", "--fault", spec)
    try:
        proc = hil(bus, "--controller", "ipd_mfdc", "--lockstep", "--duration", "6",
                   "--no-telemetry")  # fmt: skip
        out, err = proc.communicate(timeout=120)
        st = dev.ask("status")
    finally:
        dev.stop()
    assert proc.returncode == 1, out + err
    assert f"FAULT ({check}:" in out
    if check == "index":  # the summary says where the pulses read (the index_deg to set)
        assert re.search(r"index pulses read: pitch \d+ at -?\d+\.\d\d to", out), out
    assert not st["enabled"] and st["motor_v"] == [0.0, 0.0]


@pytest.mark.realtime
def test_the_real_time_fault_campaign_injects_its_fault_when_the_flight_reaches_it(netns, tmp_path):
    """`heli-experiment faults --realtime` gives the fault over the device's control socket
    once the flight has flown `--at` seconds (a lifted pitch counter reading 0, its rest
    count, is a jump at once)."""
    from heli_hil.tools.fault_campaign import fly_one

    o = fly_one(load_config(), {"target": "encoder.pitch", "kind": "off"}, controller="ipd",
                reference="circle", scenario="uncertain", at=2.5, duration=4.0,
                lockstep=False, tmp=tmp_path)  # fmt: skip
    assert o.detected and o.check == "jump", o.end
    assert o.detect_s is not None and o.detect_s < 0.5


@pytest.mark.realtime
def test_a_link_that_delays_frames_is_no_sensor_fault_in_real_time(netns, tmp_path):
    """A healthy noiseless rig whose frames are held back 20 ms at a time (bus delay, in
    windows): the samples that follow a window were taken earlier than the cycle that
    reads them, and the checks judge them on that time. On the cycle's time `coast`
    saw a moving yaw 'stop dead' at the first window."""
    from tests.harness import DeviceProcess, fresh_bus_spec

    tolerant = str(Path(__file__).parent / "data" / "tolerant.yaml")
    windows = [json.dumps({"target": "bus", "kind": "delay", "delay_s": 0.02,
                           "at_s": 2.0 + 0.5 * j, "for_s": 0.15}) for j in range(24)]  # fmt: skip
    faults = itertools.chain.from_iterable(("--fault", w) for w in windows)
    bus = fresh_bus_spec()
    dev = DeviceProcess(bus, tmp_path, "--config", tolerant, *faults)
    try:
        proc = hil(bus, "--controller", "ipd_mfdc", "--duration", "10", "--no-telemetry",
                   "--config", tolerant)  # fmt: skip
        out, err = proc.communicate(timeout=120)
    finally:
        dev.stop()
    assert proc.returncode == 0 and "SAFE" in out, out + err
    holds = int(re.search(r"stale-sample holds (\d+)", out).group(1))
    assert holds >= 24, out  # the windows came while it flew


@contextlib.contextmanager
def statuses_on_zenoh():
    """A plain Zenoh subscriber of the status key (and the state key, which the service
    waits for); yields (the statuses so far, heli-hil's Zenoh arguments)."""
    from heli_hil.telemetry import key, open_session
    from tests.harness import free_port

    port = free_port()
    tel = load_config(overrides={"telemetry": {"listen": [f"tcp/127.0.0.1:{port}"]}}).telemetry
    session = open_session(tel)
    statuses: list[dict] = []
    subs = [
        session.declare_subscriber(
            key("sim", "status"), lambda s: statuses.append(json.loads(s.payload.to_bytes()))
        ),
        session.declare_subscriber(key("sim", "state"), lambda s: None),
    ]
    args = ("--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
            "--zenoh-connect", f"tcp/127.0.0.1:{port}", "--wait-for-subscriber", "20")  # fmt: skip
    try:
        yield statuses, args
    finally:
        for s in subs:
            s.undeclare()
        session.close()


def test_a_detection_is_published_on_the_status_key(netns, tmp_path):
    """A plain Zenoh subscriber sees the FAULT with the check's name and figures."""
    from tests.harness import DeviceProcess, fresh_bus_spec, wait_until

    bus = fresh_bus_spec()
    spec = json.dumps({"target": "amplifier.pitch", "kind": "dead", "at_s": 2.0})
    dev = DeviceProcess(bus, tmp_path, "--lockstep", "--fault", spec)
    try:
        with statuses_on_zenoh() as (statuses, zenoh_args):
            proc = hil(bus, "--controller", "ipd", "--lockstep", "--duration", "5", *zenoh_args)
            out, err = proc.communicate(timeout=120)
            final = wait_until(
                lambda: next((s for s in statuses if s["state"] == "FAULT"), None),
                "no FAULT status",
            )
    finally:
        dev.stop()
    assert proc.returncode == 1, out + err
    assert final["detection"]["check"] == "actuator"
    figures = {f["name"]: f["value"] for f in final["detection"]["figures"]}
    assert figures["pitch_applied_v"] == 0.0 and figures["pitch_commanded_v"] > 5.0
    assert not final["rig_still_driven"]


@pytest.mark.parametrize("axis", ["pitch", "yaw"])
def test_a_stuck_amplifier_still_driving_after_disable_is_said_everywhere(netns, tmp_path, axis):
    """The actuator check catches the stuck amplifier and the service disables the rig;
    the device confirms disabled but still applies the stuck volts. The run is then no
    made-safe FAULT: the summary's first line, the last status sample and the exit code
    (4) say that the rig is still driven, with the volts."""
    from tests.harness import DeviceProcess, fresh_bus_spec, wait_until

    bus = fresh_bus_spec()
    spec = json.dumps({"target": f"amplifier.{axis}", "kind": "stuck", "at_s": 4.0})
    dev = DeviceProcess(bus, tmp_path, "--lockstep", "--scenario", "uncertain", "--fault", spec)
    try:
        with statuses_on_zenoh() as (statuses, zenoh_args):
            proc = hil(bus, "--controller", "ipd_mfdc", "--lockstep", "--duration", "8",
                       *zenoh_args)  # fmt: skip
            out, err = proc.communicate(timeout=120)
            last = wait_until(
                lambda: next((s for s in statuses if s["rig_still_driven"]), None),
                "no status said the rig is still driven",
            )
        st = dev.ask("status")
    finally:
        dev.stop()
    assert proc.returncode == 4, out + err
    first = out.splitlines()[0]
    assert "FAULT, RIG STILL DRIVEN" in first and "cut amplifier power" in first, first
    stuck_v = st["motor_v"][0 if axis == "pitch" else 1]
    assert not st["enabled"] and abs(stuck_v) > 1.0  # the device really still drives it
    assert f"{axis} {stuck_v:.1f} V" in first, first
    assert last["state"] == "FAULT"
    assert abs(last["device"]["motor_volts"][0 if axis == "pitch" else 1]) > 1.0


def test_a_device_that_reports_expired_or_disabled_trips_at_once():
    m = monitor()
    m.check(0.0, (0.0, 0.0), (0.0, 0.0), BackendStatus(1, enabled=True))
    with pytest.raises(HealthFault, match="device: watchdog expired under the loop"):
        m.check(DT, (0.0, 0.0), (0.0, 0.0), BackendStatus(2, enabled=True, watchdog_expired=True))
    with pytest.raises(HealthFault, match="device: amplifiers disabled under the loop"):
        monitor().check(0.0, (0.0, 0.0), (0.0, 0.0), BackendStatus(1, enabled=False))
