"""`heli-experiment faults`: the fault matrix against the controller service. Every
encoder, amplifier and bus fault that heli-devsim offers is injected during a flight
(a heli-devsim process, the service in this process, a real bus), and the table says
whether the service detected it, by which check, how fast, how long until the rig was
at 0 V and disarmed, and the peak true tracking error before detection.

In lockstep the fault starts at exactly `--at` seconds of flight (deterministic), and
the true angles are the device's physics replayed offline from the volts the service
applied, with the same fault (exact: lockstep reproduces the offline plant). In real
time the fault is injected through the device's control socket when the flight reaches
`--at`; an open-loop replay of an unstable plant would drift, so the table shows the
tracking error the service measured instead.
"""

from __future__ import annotations

import json
import re
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from heli_hil.backends.can import CanBackend
from heli_hil.config import Config
from heli_hil.controllers.registry import make_controller
from heli_hil.device_sim.device import Device
from heli_hil.device_sim.faults import parse_fault
from heli_hil.references import make_reference
from heli_hil.safety import State
from heli_hil.service import RunResult, Service
from heli_hil.telemetry import NoTelemetry
from heli_hil.tools.devclient import DeviceProcess, fresh_bus_spec
from heli_hil.tools.netns import network_namespace
from heli_hil.units import rad2deg

FAULTS: tuple[dict[str, Any], ...] = (
    *(
        {"target": f"encoder.{ch}", "kind": k, **extra}
        for ch in ("pitch", "yaw")
        for k, extra in (
            ("off", {}), ("stuck", {}), ("garbage", {}), ("offset", {"counts": 200}),
            ("drift", {}), ("slow", {}), ("delayed", {}), ("intermittent", {}),
        )
    ),
    *(
        {"target": f"amplifier.{ch}", "kind": k, **extra}
        for ch in ("pitch", "yaw")
        for k, extra in (("dead", {}), ("stuck", {}), ("gain", {"factor": 0.5}))
    ),
    *(
        {"target": "bus", "kind": k}
        for k in ("drop", "duplicate", "reorder", "delay", "error_frames")
    ),
)  # fmt: skip
IN_PROCESS = {"service": {"realtime": {"mlockall": False}}}


@dataclass
class Outcome:
    """One row of the fault table."""

    fault: str
    detected: bool
    check: str
    detect_s: float | None  # fault onset to the trip
    safe_s: float | None  # trip to 0 V and disarmed, confirmed by the device
    peak_error_deg: float  # before detection (or over the whole run if tolerated)
    end: str

    def row(self) -> str:
        def ms(x: float | None) -> str:
            return "-" if x is None else f"{x * 1e3:.0f}"

        return (
            f"| {self.fault} | {'yes' if self.detected else 'no'} | {self.check} | "
            f"{ms(self.detect_s)} | {ms(self.safe_s)} | {self.peak_error_deg:.2f} | {self.end} |"
        )


def header(lockstep: bool) -> str:
    error = "true" if lockstep else "measured"
    return (
        "| fault | detected | by | detection, ms | to 0 V and disarmed, ms | "
        f"peak {error} error before detection, deg | end |\n|---|---|---|---|---|---|---|"
    )


NO_FAULT = "none (the same flight, no fault)"  # the row a fault's peak error compares with


def label(spec: dict[str, Any] | None) -> str:
    if spec is None:
        return NO_FAULT
    extra = " ".join(f"{k}={v}" for k, v in spec.items() if k not in ("target", "kind"))
    return f"{spec['target']} {spec['kind']}" + (f" {extra}" if extra else "")


def true_peak_error(
    cfg: Config,
    scenario: str,
    res: RunResult,
    spec: dict[str, Any] | None,
    at: float,
    upto: float,
    seed: int | None = None,
) -> float:
    """The device's physics replayed from the applied volts, with the fault: the peak
    of max(|theta - theta_d|, |psi - psi_d|) over [at, upto], degrees (the plant's
    noise and disturbance of `seed`, default run.seed; no fault for `spec` None)."""
    dev = Device(cfg, scenario=scenario, seed=cfg.run.seed if seed is None else seed)
    if spec is not None:
        dev.faults.add(parse_fault({**spec, "at_s": at}), 0.0)
    dev.enabled = True
    dev.sample(0.0)  # the sample a lockstep device sends on ENABLE
    d, dt, peak = res.log, cfg.run.period_s, 0.0
    for k, t in enumerate(d["t"]):
        if at <= t <= upto:
            th, ps = dev.plant.state[0], dev.plant.state[1]
            e = max(abs(th - d["theta_ref"][k]), abs(ps - d["psi_ref"][k]))
            peak = max(peak, e)
        dev.motor = (float(d["u_theta"][k]), float(d["u_psi"][k]))
        dev.advance(t + dt)
        dev.sample(t + dt)
    return rad2deg(peak)


def fly(
    cfg: Config, spec: dict[str, Any] | None, *, controller: str, reference: str,
    scenario: str, at: float, duration: float, lockstep: bool, tmp: Path,
) -> RunResult:  # fmt: skip
    """One flight of the service against its own heli-devsim, with `spec` injected at
    `at` s (none when None)."""
    bus = fresh_bus_spec()
    args = ["--scenario", scenario, "--seed", str(cfg.run.seed)]
    if lockstep:
        args.append("--lockstep")
        if spec is not None:
            args += ["--fault", json.dumps({**spec, "at_s": at})]
    dev = DeviceProcess(bus, tmp, *args)
    try:
        svc_cfg = cfg.updated(IN_PROCESS)
        backend = CanBackend.from_config(svc_cfg, bus, lockstep=lockstep)
        svc = Service(
            svc_cfg, backend, make_controller(controller, svc_cfg),
            make_reference(reference, svc_cfg.references), NoTelemetry(),
            duration=duration, lockstep=lockstep,
        )  # fmt: skip
        injector = None
        if spec is not None and not lockstep:
            injector = threading.Thread(target=_inject_at, args=(svc, dev, spec, at), daemon=True)
            injector.start()
        try:
            return svc.run()
        finally:
            backend.close()
            if injector is not None:
                svc.stop.set()
                injector.join(timeout=5)
    finally:
        dev.stop()


def fly_one(
    cfg: Config, spec: dict[str, Any] | None, *, controller: str, reference: str, scenario: str,
    at: float, duration: float, lockstep: bool, tmp: Path,
) -> Outcome:  # fmt: skip
    res = fly(cfg, spec, controller=controller, reference=reference, scenario=scenario,
              at=at, duration=duration, lockstep=lockstep, tmp=tmp)  # fmt: skip
    t_trip = trip_time(cfg, res)
    detected = res.state is State.FAULT and t_trip >= at
    check = res.detection.check if res.detection is not None else what_tripped(res.fault)
    if lockstep:
        peak = true_peak_error(cfg, scenario, res, spec, at, t_trip)
    else:
        d = res.log
        w = (d["t"] >= at) & (d["t"] <= t_trip)
        e = np.maximum(np.abs(d["theta"] - d["theta_ref"]), np.abs(d["psi"] - d["psi_ref"]))
        peak = rad2deg(float(e[w].max())) if w.any() else 0.0
    end = res.state.value if res.fault is None else f"{res.state.value}: {res.fault}"
    if res.still_driven is not None:
        end = f"RIG STILL DRIVEN ({res.still_driven[0]:.1f}/{res.still_driven[1]:.1f} V); {end}"
    return Outcome(
        label(spec), detected, check if detected else "-",
        t_trip - at if detected else None, res.safe_after_s if detected else None, peak,
        end.replace("|", "/"),
    )  # fmt: skip


def trip_time(cfg: Config, res: RunResult) -> float:
    """The time t of the cycle the run faulted in (its row is logged when a check that
    watches tripped after its command); for a run that did not fault in its loop, its
    end: one period after its last row."""
    if res.tripped_t is not None:
        return res.tripped_t
    return (float(res.log["t"][-1]) if len(res.log["t"]) else 0.0) + cfg.run.period_s


def what_tripped(fault: str | None) -> str:
    """A short name for a fault that no health check raised ('stale encoder sample',
    'device watchdog expired', 'no lockstep sample', ...)."""
    return re.split(r":| on bus| \(| within", fault)[0].strip() if fault else "-"


def _inject_at(svc: Service, dev: DeviceProcess, spec: dict[str, Any], at: float) -> None:
    """Inject `spec` when the real-time flight reaches `at` seconds (its loop's rows:
    one per cycle flown)."""
    period = svc.period
    while not svc.stop.is_set():
        if svc.loop is not None and svc.loop.rows * period >= at:
            dev.ask("fault", fault=spec)
            return
        svc.stop.wait(0.005)


def run_campaign(
    cfg: Config, *, controller: str, reference: str, scenario: str, at: float,
    duration: float, lockstep: bool, only: Sequence[str] | None = None,
    specs: Sequence[dict[str, Any]] | None = None,
) -> list[Outcome]:  # fmt: skip
    """Every fault of `specs` (default FAULTS), or those whose label starts with one of
    `only`, after the same flight without a fault (NO_FAULT: the controller's own peak
    error over the same span, which a fault's row compares with)."""
    specs = [s for s in specs or FAULTS if not only or any(label(s).startswith(o) for o in only)]
    out = []
    with network_namespace(), tempfile.TemporaryDirectory() as tmp:
        for spec in [None, *specs]:
            o = fly_one(cfg, spec, controller=controller, reference=reference,
                        scenario=scenario, at=at, duration=duration, lockstep=lockstep,
                        tmp=Path(tmp))  # fmt: skip
            print(o.row(), flush=True)
            out.append(o)
    return out


def summary(outcomes: Sequence[Outcome]) -> str:
    outcomes = [o for o in outcomes if o.fault != NO_FAULT]
    det = [o for o in outcomes if o.detected]
    times = np.array([o.detect_s for o in det if o.detect_s is not None])
    worst = f", slowest {times.max() * 1e3:.0f} ms" if len(times) else ""
    return f"{len(det)} of {len(outcomes)} faults detected{worst}"


def run_healthy(
    cfg: Config, *, controllers: Sequence[str], references: Sequence[str],
    scenarios: Sequence[str], duration: float, lockstep: bool,
) -> list[tuple[str, str, str, RunResult]]:  # fmt: skip
    """Fault-free flights of every combination: what the checks trip when nothing is wrong
    (nothing, by their defaults; docs/faults.md)."""
    out = []
    with network_namespace(), tempfile.TemporaryDirectory() as tmp:
        for s in scenarios:
            for r in references:
                for c in controllers:
                    res = fly(cfg, None, controller=c, reference=r, scenario=s, at=0.0,
                              duration=duration, lockstep=lockstep, tmp=Path(tmp))  # fmt: skip
                    j = res.j_iae()
                    jd = "-" if j is None else f"{rad2deg(j):.3f}"
                    print(f"| {c} | {r} | {s} | {res.state.value} | {jd} | {res.fault or ''} |",
                          flush=True)  # fmt: skip
                    out.append((c, r, s, res))
    return out
