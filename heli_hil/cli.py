"""`heli-hil`: fly the helicopter with one controller through a backend, safely.

    heli-hil --bus vcan0 --controller ipd_mfdc [--reference circle] [--duration 80]
    heli-hil --backend quanser --board q2_usb:0 --controller ipd_mfdc
    heli-hil --backend sim --controller ipd      (the simulated rig in this process)
    heli-hil --bus vcan0 --probe --log data.csv  (MFDDC training data, docs/mfdc.md)
    heli-hil --bus vcan0 --controller ./my_ctrl.py:MyPD   (your own, docs/controllers.md)
    heli-hil --list-controllers
    heli-hil doctor [--json]    (what this machine gives the real-time loop, docs/realtime.md)

Telemetry goes out over Zenoh. Exit codes: 0 the run ended SAFE, 1 FAULT, 2 a user
mistake (command line, config, output path, or a rig that does not match the run;
nothing was armed), 3 internal error (after the rig was made safe), 4 the rig is still
driven after DISABLE (a stuck amplifier: cut amplifier power).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from heli_hil import doctor
from heli_hil.backends import BackendRefused, backend_names, make_backend
from heli_hil.commandline import (
    Parser,
    RawDescriptionHelpFormatter,
    add_bus_argument,
    add_config_argument,
    add_rig_argument,
    config_from,
    console_script,
    existing_file,
    path_flag,
    positive,
)
from heli_hil.config import Config, ConfigError
from heli_hil.console import fail
from heli_hil.controller import Controller
from heli_hil.controllers.registry import (
    BUILT_IN,
    CONTROLLER_NAMES,
    SPEC_HELP,
    installed,
    make_controller,
    make_probing_controller,
)
from heli_hil.csvio import OutputFile
from heli_hil.lab.client import RIG_DIRS, lab_client
from heli_hil.lab.deadman import Deadman
from heli_hil.lab.estop import EstopError, EstopGate, trusted_operators
from heli_hil.loop import check_log_fits
from heli_hil.references import REFERENCE_NAMES, Reference, hover_reference, make_reference
from heli_hil.safety import State
from heli_hil.service import RemoteGate, RunResult, Service
from heli_hil.telemetry import NoTelemetry, Telemetry, TelemetryError
from heli_hil.units import rad2deg

PROG = "heli-hil"


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=PROG,
        description=__doc__.replace("`", ""),
        formatter_class=RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--backend", help=f"{', '.join(backend_names())} (default: can, which needs --bus)"
    )
    add_bus_argument(p, "for the can backend")
    p.add_argument("--board", help="the quanser backend's board, TYPE:ID (default: quanser.board)")
    p.add_argument("--controller", help=f"{', '.join(CONTROLLER_NAMES)}; {SPEC_HELP}")
    p.add_argument(
        "--list-controllers", action="store_true",
        help="list the shipped and the installed controllers, and exit",
    )  # fmt: skip
    p.add_argument(
        "--probe", nargs="?", const="config", metavar="SCALE",
        help="collect MFDDC training data instead: iPD holding mfdc.collect.hover_deg with "
        "SCALE x the eq. (54) probe (default: mfdc.collect.probe_scale), ending at a stop "
        "or clamp; needs --log",
    )  # fmt: skip
    add_config_argument(p)
    p.add_argument(
        "--reference", help=f"{', '.join(REFERENCE_NAMES)} or a .csv file (default: circle)"
    )
    p.add_argument(
        "--duration",
        type=positive,
        help="seconds (default: run.duration_s; with --probe mfdc.collect.duration_s)",
    )
    add_rig_argument(p)
    p.add_argument("--period", type=float, help="control period, s (default: run.period_s)")
    p.add_argument("--lockstep", action="store_true", help="device in lockstep: no deadlines")
    p.add_argument("--weights", type=existing_file, help="compensator weights for ipd_mfdc")
    p.add_argument("--no-telemetry", action="store_true", help="do not open a Zenoh session")
    p.add_argument(
        "--ros2", action="store_true",
        help="also publish the telemetry as ROS 2 topics, rmw_zenoh's format (docs/ros2.md)",
    )  # fmt: skip
    p.add_argument("--zenoh-listen", action="append", help="Zenoh endpoint to listen on")
    p.add_argument("--zenoh-connect", action="append", help="Zenoh endpoint to connect to")
    p.add_argument(
        "--log", type=Path,
        help="write every cycle of the run here (.csv: angles, volts, the controller's "
        "internals), also after a fault",
    )  # fmt: skip
    p.add_argument(
        "--clear-watchdog", action="store_true",
        help="clear a watchdog latched in an earlier run (look at why it expired first)",
    )  # fmt: skip
    p.add_argument(
        "--wait-for-subscriber", type=float, metavar="S",
        help="before arming, wait up to S s for a telemetry subscriber (e.g. a recorder)",
    )  # fmt: skip
    return p


def flags(args: argparse.Namespace) -> dict[str, object]:
    """The command line as config keys (heli_hil.commandline: defaults < file < flags)."""
    return {
        "supervision.envelope": True if args.probe is not None else None,
        ("run.duration_s" if args.probe is None else "mfdc.collect.duration_s"): args.duration,
        "controllers.ipd_mfdc.weights": path_flag(args.weights),
        "run.period_s": args.period,
        "service.rig": args.rig,
        "telemetry.enabled": False if args.no_telemetry else None,
        "telemetry.listen": args.zenoh_listen,
        "telemetry.connect": args.zenoh_connect,
        "telemetry.wait_for_subscriber_s": args.wait_for_subscriber,
        # --no-telemetry: no session, so no ROS 2 topics either (both flags: refused)
        "telemetry.ros2.enabled": True if args.ros2 else (False if args.no_telemetry else None),
    }


def summary_lines(
    cfg: Config, res: RunResult, controller: str, reference: str, collected: Path | None = None,
    stopped: tuple[str, float] | None = None,
) -> list[str]:  # fmt: skip
    """What a user reads at the end of a run; for a --probe collection (`collected`: its
    --log file) what it collected instead of a J_IAE, which means nothing there. A run
    `stopped` by a signal (its name, and the duration asked for) says so: its figures
    are of the part flown."""
    t = res.timing
    j = res.j_iae()
    driven = res.still_driven
    flown = float(res.log["t"][-1]) if t.cycles and len(res.log.get("t", ())) else 0.0
    lines = [
        f"{PROG}: {controller} on {reference}: {res.state.value}"
        + (f", RIG STILL DRIVEN (pitch {driven[0]:.1f} V, yaw {driven[1]:.1f} V applied after "
           "DISABLE): cut amplifier power" if driven is not None else "")
        + (f" ({res.fault})" if res.fault else "")
        + (f" (stopped by {stopped[0]} at t = {flown:.2f} s of {stopped[1]:g} s: the "
           "figures below are of the part flown)" if stopped is not None else "")
    ]  # fmt: skip
    if t.cycles and collected is not None:
        times = res.log["t"]
        if res.state is State.SAFE:
            held = "the envelope held"
        else:
            by = "the envelope ended it" if res.detection is not None and (
                res.detection.check == "envelope") else "it ended"  # fmt: skip
            held = f"{by} at t = {times[-1]:.2f} s (the data up to there is kept)"
        lines.append(
            f"  collected {len(times)} samples, t {times[0]:.3f} to {times[-1]:.3f} s of "
            f"{cfg.mfdc.collect.duration_s:g} s, every cycle, into {collected}; {held}"
        )
    if t.cycles and collected is None:  # a flight: how well it tracked
        lines.append(
            f"  J_IAE (eq. 63, measured angles): {rad2deg(j):.3f} deg" if j is not None
            else "  J_IAE: -"
        )  # fmt: skip
    if t.cycles:  # a run that never flew has no figures to show
        lines += [
            f"  cycles {t.cycles} at {cfg.run.period_s * 1e3:g} ms; wake-up lateness "
            f"p50/p99/max {t.lateness_us[0]:.0f}/{t.lateness_us[1]:.0f}/{t.lateness_us[2]:.0f}"
            f" us; compute p50/p99/max {t.compute_us[0]:.0f}/{t.compute_us[1]:.0f}/"
            f"{t.compute_us[2]:.0f} us; overruns {t.overruns}, missed cycles {t.missed_cycles}",
            "  stages p50/p99 us: "
            + ", ".join(f"{n} {v[0]:.0f}/{v[1]:.0f}" for n, v in t.stages_us.items()),
            f"  deadline to command written p50/p99/max {t.response_us[0]:.0f}/"
            f"{t.response_us[1]:.0f}/{t.response_us[2]:.0f} us (lateness and compute together)",
            *([gap_line(t.command_gap)] if t.command_gap[0] else []),  # two commands or more
            f"  sample age at the read p50/p99/max {t.age_us[0]:.0f}/{t.age_us[1]:.0f}/"
            f"{t.age_us[2]:.0f} us (from when the rig took it)",
            f"  stale-sample holds {res.holds} (oldest sample flown on: "
            f"{res.max_age_s * 1e3:.1f} ms; limit {cfg.service.stale_limit_s * 1e3:.0f} ms)",
        ]
        lines += index_lines(res.index_reads)
    lines += [f"  note: {n}" for n in res.notes]
    return lines


def gap_line(gap: tuple[float, float, bool]) -> str:
    """The summary's line for the longest time between two commands written (what the
    rig's watchdog measures)."""
    span, after, open_ = gap
    end = " (the run faulted before the next)" if open_ else ""
    return (f"  longest between two commands written: {span * 1e3:.1f} ms, after the "
            f"command of t = {after:.3f} s{end}")  # fmt: skip


def index_lines(reads: tuple[list[float], list[float]]) -> list[str]:
    """Where the encoders' index pulses read this run: what `supervision.index_deg` of a
    rig is (docs/faults.md)."""
    axes = []
    for name, r in zip(("pitch", "yaw"), reads, strict=True):
        if r:  # about the first read, so that a spread across +-180 deg stays one range
            a = [r[0] + math.remainder(x - r[0], 2.0 * math.pi) for x in r]
            axes.append(f"{name} {len(r)} at {rad2deg(min(a)):.2f} to {rad2deg(max(a)):.2f} deg")
    return [f"  index pulses read: {', '.join(axes)}"] if axes else []


def open_log(path: Path) -> OutputFile:
    """The --log file, claimed before anything is armed so a bad path flies nothing."""
    try:
        return OutputFile(path)
    except OSError as exc:
        raise ConfigError(f"--log {path}: cannot write ({exc.strerror or exc})") from None


def backend_choice(args: argparse.Namespace) -> tuple[str, str | None]:
    """(backend name, what it is pointed at) from --backend, --bus and --board."""
    name = args.backend or "can"
    if args.bus is not None and name != "can":
        raise ConfigError(f"--bus is for the can backend, not '{name}'")
    if args.board is not None and name != "quanser":
        raise ConfigError(f"--board is for the quanser backend, not '{name}'")
    if name == "can" and args.bus is None:
        raise ConfigError(
            "give --bus (the can backend: vcan0, udp_multicast, ...) or --backend "
            f"({', '.join(backend_names())})"
        )
    return name, args.bus if name == "can" else args.board


def planned(
    args: argparse.Namespace,
) -> tuple[str, str | None, Config, tuple[Controller, Reference, float]]:
    """What the command line asks to fly, checked before anything starts: the backend
    and its channel, the config, and the flight (ConfigError names a mistake)."""
    name, channel = backend_choice(args)
    cfg = config_from(args.config, flags(args))
    controller, reference, duration = flight(args, cfg)
    check_log_fits(cfg.run.period_s, round(duration / cfg.run.period_s) + 1)
    return name, channel, cfg, (controller, reference, duration)


def flight(args: argparse.Namespace, cfg: Config) -> tuple[Controller, Reference, float]:
    """The controller, reference and duration to fly: the ones asked for, or with
    --probe the MFDDC data collection of Section V-B."""
    if args.probe is None:
        if args.controller is None:
            raise ConfigError(f"give --controller ({', '.join(CONTROLLER_NAMES)}) or --probe")
        controller = make_controller(args.controller, cfg)
        reference = make_reference(args.reference or "circle", cfg.references)
        return controller, reference, cfg.run.duration_s
    clash = [f for f, v in (("--controller", args.controller), ("--reference", args.reference),
                            ("--weights", args.weights)) if v is not None]  # fmt: skip
    if clash:
        raise ConfigError(f"--probe flies its own controller and reference; drop {clash[0]}")
    if args.log is None:
        raise ConfigError("--probe collects training data: give --log FILE.csv to keep it")
    c = cfg.mfdc.collect
    scale = c.probe_scale if args.probe == "config" else _scale(args.probe)
    reference = hover_reference(c.si("hover_deg"))
    return make_probing_controller(cfg, scale), reference, c.duration_s


def _scale(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 < value < 10.0 or value != value:
        raise ConfigError(f"--probe {text}: the scale of eq. (54) must be a number in (0, 10)")
    return value


def list_controllers() -> list[str]:
    """The lines of --list-controllers: the shipped controllers, then those that
    installed packages register (entry points heli_hil.controllers)."""
    lines = ["shipped:"]
    for n, c in BUILT_IN.items():
        doc = " ".join((sys.modules[c.__module__].__doc__ or "").strip().split("\n\n")[0].split())
        lines.append(f"  {n:<12} {doc}")
    plugins = installed()
    lines.append("installed (entry point group heli_hil.controllers):" if plugins else
                 "installed: none (a package registers one under the entry point group "
                 "heli_hil.controllers, docs/controllers.md)")  # fmt: skip
    for i in plugins:
        shadow = "  (shadowed by the shipped one)" if i.name in BUILT_IN else ""
        lines.append(f"  {i.name:<12} {i.target} from {i.package}{shadow}")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["doctor"]:  # the one subcommand; every other command line flies
        return doctor.main(argv[1:])
    args = parser().parse_args(argv)
    if args.list_controllers:
        print("\n".join(list_controllers()))
        return 0
    try:
        backend_name, channel, cfg, (controller, reference, duration) = planned(args)
        lab = (
            lab_client(cfg, cfg.service.rig, "service.rig", RIG_DIRS)
            if cfg.telemetry.enabled
            else None
        )
        log = open_log(args.log) if args.log is not None else None
        operators, trust_notes = (
            trusted_operators(cfg.estop.operators, cfg.estop.ca)
            if cfg.estop.enabled and cfg.estop.ca is not None else ({}, [])
        )  # fmt: skip
    except (ConfigError, EstopError) as exc:
        return fail(PROG, exc)
    with contextlib.ExitStack() as stack:
        if log is not None:
            stack.enter_context(log)
        try:  # a backend refused here opens no Zenoh session
            backend = stack.enter_context(
                make_backend(backend_name, cfg, channel, lockstep=args.lockstep)
            )
        except BackendRefused as exc:
            return fail(PROG, exc)
        try:
            telemetry = (
                Telemetry(
                    cfg.telemetry,
                    cfg.service.rig,
                    lab,
                    ros2_namespace=cfg.ros2_namespace() if cfg.telemetry.ros2.enabled else None,
                    pitch_stops=cfg.rig.si("pitch_stops_deg"),
                )
                if cfg.telemetry.enabled
                else NoTelemetry()
            )
        except TelemetryError as exc:
            return fail(PROG, exc)
        stack.callback(telemetry.close)
        remote: list[RemoteGate] = []
        if isinstance(telemetry, Telemetry):  # the config holds them off without telemetry
            if cfg.estop.enabled:
                remote.append(EstopGate.from_config(cfg, telemetry.session, operators))
            if cfg.deadman.enabled:
                remote.append(Deadman.from_config(cfg, telemetry.session))
        for g in remote:
            stack.callback(g.close)
        service = Service(
            cfg, backend, controller, reference, telemetry,
            duration=duration, lockstep=args.lockstep,
            clear_watchdog=args.clear_watchdog, remote=remote,
        )  # fmt: skip
        stopped_by: list[str] = []

        def stop(sig: int, _frame: object) -> None:
            stopped_by.append(signal.Signals(sig).name)
            service.stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, stop)
        result = service.run()
        result.notes += trust_notes
        if (src := controller.source()) is not None:
            result.notes.insert(0, f"{controller.name} flew {src}")
        if result.refused:
            return fail(PROG, RuntimeError(result.fault))
        name = controller.name if args.probe is None else "mfdc_probe"
        collected = args.log if args.probe is not None else None
        if log is not None and result.timing.cycles:  # the data first: a reader that
            log.write(result.log)  # went away (`| head`) must not lose it
        try:
            ended = (stopped_by[0], duration) if stopped_by else None
            for line in summary_lines(cfg, result, name, reference.name, collected, ended):
                print(line, flush=True)
        except BrokenPipeError:  # nobody reads the summary any more: the exit code says it
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return result.exit_code


script = console_script(main, PROG)  # [project.scripts]

if __name__ == "__main__":
    script()
