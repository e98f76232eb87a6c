"""`heli-devsim`: the simulated rig on a CAN bus, and its fault-injection control.

heli-devsim --bus udp_multicast [--lockstep] [--scenario uncertain] [--fault JSON]
heli-devsim fault  --bus udp_multicast encoder.pitch stuck [for_s=2]
heli-devsim status --bus udp_multicast
heli-devsim clear-faults --bus udp_multicast
heli-devsim quanser [--board q2_usb:0] [--scenario uncertain]   (a FAKE Quanser board)
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from heli_hil.bus import open_bus
from heli_hil.commandline import (
    Parser,
    add_bus_argument,
    add_config_argument,
    config_from,
    console_script,
    positive,
    summary,
)
from heli_hil.config import ConfigError
from heli_hil.console import fail
from heli_hil.device_sim.device import Device
from heli_hil.device_sim.faults import FaultError, parse_fault
from heli_hil.device_sim.runner import (
    ControlServer,
    Runner,
    SocketHeld,
    control_request,
    default_control_path,
)
from heli_hil.errors import HeliError
from heli_hil.protocol import DEVICE_TX
from heli_hil.rt import make_realtime

PROG = "heli-devsim"
CONTROL_OPS = {  # heli-devsim OP: a request to a running device's control socket
    "fault": "Inject a fault into the running device (docs/faults.md).",
    "status": "Print the running device's state as JSON: session, amplifiers, counters, faults.",
    "commands": "Print as JSON the latest commands the device took: sequence number, device time.",
    "clear-faults": "Remove every injected fault from the running device.",
    "stop": "Stop the running device.",
}


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def fault_from_words(words: Sequence[str]) -> dict[str, Any]:
    """`encoder.pitch stuck for_s=2` or a JSON object, as a fault mapping."""
    if len(words) == 1 and words[0].lstrip().startswith("{"):
        spec = json.loads(words[0])
        if not isinstance(spec, dict):
            raise FaultError("a JSON fault must be an object")
        return spec
    if len(words) < 2:
        raise FaultError("give TARGET KIND [key=value ...], e.g. encoder.pitch stuck")
    spec: dict[str, Any] = {"target": words[0], "kind": words[1]}
    for w in words[2:]:
        key, eq, val = w.partition("=")
        if not eq:
            raise FaultError(f"'{w}' is not key=value")
        spec[key] = _value(val)
    return spec


def _fault_json(text: str) -> dict[str, Any]:
    """A --fault argument as a mapping, or FaultError naming --fault."""
    try:
        spec = json.loads(text)
    except ValueError as exc:
        raise FaultError(f"--fault {text!r} is not JSON ({exc.msg})") from None
    if not isinstance(spec, dict):
        raise FaultError(f"--fault {text!r} must be a JSON object")
    return spec


def run_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=PROG,
        description=summary(__doc__),
        epilog=f"control a running device: heli-devsim {{{','.join(CONTROL_OPS)}}} "
        "--bus BUS ... (heli-devsim fault --help); a fake Quanser board: heli-devsim quanser",
    )
    add_bus_argument(p, required=True)
    add_config_argument(p)
    p.add_argument("--scenario", help="plant scenario (default: device.scenario)")
    p.add_argument("--seed", type=int, help="disturbance and noise seed (default: run.seed)")
    p.add_argument("--lockstep", action="store_true", help="one control period per command")
    p.add_argument("--period", type=float, help="control period, s (default: run.period_s)")
    p.add_argument("--duration", type=positive, help="stop after this many device seconds")
    p.add_argument("--fault", action="append", default=[], help="JSON fault to start with")
    p.add_argument("--control", type=Path, help="control socket path")
    return p


def control_parser(op: str) -> argparse.ArgumentParser:
    p = Parser(prog=f"{PROG} {op}", description=CONTROL_OPS[op])
    add_bus_argument(p, "the running device's (it names the control socket)")
    p.add_argument("--control", type=Path, help="control socket path")
    if op == "fault":
        p.add_argument("spec", nargs="+", help="TARGET KIND [key=value ...] or a JSON object")
    return p


def _control_path(args: argparse.Namespace) -> Path:
    if args.control:
        return args.control
    if args.bus:
        return default_control_path(args.bus)
    raise ConfigError("give --bus or --control to find the running device")


def control_main(op: str, argv: Sequence[str]) -> int:
    args = control_parser(op).parse_args(argv)
    try:
        path = _control_path(args)
        req: dict[str, Any] = {"op": op.replace("-", "_")}
        if op == "fault":
            req["fault"] = fault_from_words(args.spec)
            parse_fault(req["fault"])  # refuse here already, before it travels
        answer = control_request(path, req)
    except (HeliError, ValueError) as exc:
        return fail(f"{PROG} {op}", exc)
    except OSError as exc:
        return fail(f"{PROG} {op}", OSError(f"no device answers on {path} ({exc.strerror or exc})"))
    if not answer.get("ok"):
        return fail(f"{PROG} {op}", ValueError(answer.get("error", "refused")))
    print(json.dumps(answer, indent=2))
    return 0


def quanser_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog=f"{PROG} quanser",
        description="A FAKE Quanser HIL board with the simulated helicopter on it, for "
        "heli-hil --backend quanser with device_sim/fake_quanser on PYTHONPATH "
        "(docs/hardware.md). Not the vendor's software.",
    )
    p.add_argument("--board", default="q2_usb:0", help="TYPE:ID (q2_usb, q8_usb)")
    add_config_argument(p)
    p.add_argument("--scenario", help="plant scenario (default: device.scenario)")
    p.add_argument("--seed", type=int, help="disturbance and noise seed (default: run.seed)")
    p.add_argument("--duration", type=positive, help="stop after this many seconds")
    p.add_argument(
        "--no-expiration-state", action="store_true",
        help="act as a board that cannot set a watchdog expiration state",
    )  # fmt: skip
    return p


def quanser_main(argv: Sequence[str]) -> int:
    from heli_hil.device_sim.fake_quanser.server import FakeBoardServer

    args = quanser_parser().parse_args(argv)
    kind, _, ident = args.board.partition(":")
    try:
        cfg = config_from(args.config, {"device.scenario": args.scenario, "run.seed": args.seed})
        server = FakeBoardServer(
            cfg, kind, ident or "0",
            expiration_state=False if args.no_expiration_state else None,
        )  # fmt: skip
    except HeliError as exc:
        return fail(f"{PROG} quanser", exc)
    except OSError as exc:
        return fail(f"{PROG} quanser", OSError(f"cannot listen: {exc.strerror or exc}"))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: setattr(server, "stopping", True))
    # the CPU latency hold, but not SCHED_FIFO: a FIFO board process answered worse here
    # (30 s flights: lateness p99 4.3 ms with it, 1.0 ms without; docs/hardware.md)
    rt = cfg.device.realtime.model_copy(update={"sched_fifo_priority": 0})
    for note in make_realtime(rt):
        print(f"{PROG} quanser: {note}", file=sys.stderr, flush=True)
    print(f"{PROG} quanser: FAKE board {server.name} ready on {server.path}", flush=True)
    server.run(args.duration)
    print(f"{PROG} quanser: stopped", flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in CONTROL_OPS:
        return control_main(argv[0], argv[1:])
    if argv and argv[0] == "quanser":
        return quanser_main(argv[1:])
    args = run_parser().parse_args(argv)
    try:
        flags = {"run.period_s": args.period, "device.scenario": args.scenario,
                 "run.seed": args.seed}  # fmt: skip
        # --fault adds to the configured faults: the file's list, then the flags'
        configured = config_from(args.config, flags).device.faults
        faults = [*configured, *(_fault_json(f) for f in args.fault)]
        cfg = config_from(args.config, {**flags, "device.faults": faults})
        for spec in faults:
            parse_fault(spec)
        device = Device(cfg)
        bus = open_bus(args.bus, own=DEVICE_TX)  # its echo: dropped in the kernel
    except (HeliError, ValueError) as exc:
        return fail(PROG, exc)
    control_path = args.control or default_control_path(args.bus)
    try:
        control = ControlServer(control_path)
    except SocketHeld as exc:
        bus.shutdown()
        return fail(PROG, exc)
    except OSError as exc:
        bus.shutdown()
        return fail(PROG, OSError(f"cannot listen on {control_path}: {exc.strerror or exc}"))
    runner = Runner(device, bus, cfg.device, control)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: runner.stop.set())
    if not args.lockstep:
        for note in make_realtime(cfg.device.realtime):
            print(f"{PROG}: {note}", file=sys.stderr, flush=True)
    gc.collect()
    gc.freeze()  # start-up objects never need scanning again: shorter collector pauses
    mode = "lockstep" if args.lockstep else "real time"
    print(f"{PROG}: ready on {args.bus} ({mode}), control {control_path}", flush=True)
    try:
        if args.lockstep:
            runner.run_lockstep(args.duration)
        else:
            runner.run_realtime(args.duration)
    finally:
        control.close()
        bus.shutdown()
    print(f"{PROG}: stopped", flush=True)
    return 0


script = console_script(main, PROG)  # [project.scripts]

if __name__ == "__main__":
    script()
