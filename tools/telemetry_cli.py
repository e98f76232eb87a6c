"""`heli-telemetry`: watch, record and plot the service's telemetry (docs/telemetry.md).

heli-telemetry echo   [--rig sim|'*'] [--stream state|status|timing|all] [--every 20]
heli-telemetry record [--rig sim|'*'] --out run.mcap [--duration S]
heli-telemetry plot   run.mcap --out DIR [--rig NAME]
heli-telemetry foxglove [--rig sim|'*'] [--port 8765]   (a live view in Foxglove)

`--rig '*'` takes every rig at once (on the lab router: docs/lab.md); samples, channels and
recordings keep each rig's own topic heli/<rig>/<stream>. With `lab.enabled` every tool is a
TLS client of the lab router as the station `lab.name` (`--station NAME`) and declares the
liveliness token lab/station/<name> while it runs.
"""

from __future__ import annotations

import argparse
import collections
import json
import signal
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from heli_hil.commandline import (
    Parser,
    add_config_argument,
    add_rig_argument,
    config_from,
    console_script,
    positive,
    summary,
)
from heli_hil.config import Config, ConfigError
from heli_hil.console import fail, output_dir
from heli_hil.errors import HeliError
from heli_hil.lab.client import lab_client
from heli_hil.telemetry import ALL_RIGS, STREAMS, key, open_session, rig_of
from heli_hil.tools.recording import Recorder
from heli_hil.units import rad2deg

PROG = "heli-telemetry"
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def _config(args: argparse.Namespace) -> Config:
    """A subscriber's config: it connects to the service (default endpoint) unless told
    to listen (in the lab: to the lab router)."""
    return config_from(args.config, {
        "service.rig": None if args.rig == ALL_RIGS else args.rig,
        "telemetry.listen": args.listen or [],
        "telemetry.connect": args.connect or ([] if args.listen else [DEFAULT_CONNECT]),
        "lab.name": getattr(args, "station", None),
    })  # fmt: skip


class Station:
    """A tool's Zenoh session, the rig (or ALL_RIGS) it watches, and in the lab the
    station's liveliness token lab/station/<name>, held while the tool runs."""

    def __init__(self, args: argparse.Namespace):
        cfg = _config(args)
        self.rig = ALL_RIGS if args.rig == ALL_RIGS else cfg.service.rig
        lab = lab_client(cfg, cfg.lab.name, "lab.name (--station)")
        if lab is not None and (args.connect or args.listen):
            raise ConfigError("--connect/--listen: in the lab (lab.enabled) tools dial lab.router")
        self.session = open_session(cfg.telemetry, lab)
        self._token = None if lab is None else self.session.liveliness().declare_token(lab.token)

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
        self.session.close()


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _line(stream: str, d: dict) -> str:
    if stream == "state":
        y, r, u = d["y"], d["y_ref"], d["u"]
        return (
            f"state  #{d['seq']:7d} t={d['t']:8.3f}s theta={rad2deg(y[0]):7.2f} deg "
            f"(ref {rad2deg(r[0]):7.2f}) psi={rad2deg(y[1]):7.2f} deg (ref {rad2deg(r[1]):7.2f}) "
            f"V=({u[0]:6.2f}, {u[1]:6.2f}) age={d['age_s'] * 1e3:.1f} ms"
        )
    if stream == "status":
        dev = d["device"]
        mv = dev["motor_volts"]
        return (
            f"status #{d['seq']:7d} {d['state']}{' (' + d['fault'] + ')' if d['fault'] else ''} "
            f"enabled={dev['enabled']} watchdog_expired={dev['watchdog_expired']} "
            f"motor_V=({mv[0]:.2f}, {mv[1]:.2f})"
        )
    return (
        f"timing #{d['seq']:7d} lateness p50/p99/max {d['lateness_p50_us']:.0f}/"
        f"{d['lateness_p99_us']:.0f}/{d['lateness_max_us']:.0f} us, compute p99 "
        f"{d['compute_p99_us']:.0f} us, overruns {d['overruns']}, missed {d['missed_cycles']}"
    )


def cmd_echo(args: argparse.Namespace) -> int:
    st = Station(args)
    streams = STREAMS if args.stream == "all" else (args.stream,)
    q: collections.deque[tuple[str, bytes]] = collections.deque()
    subs = [
        st.session.declare_subscriber(
            key(st.rig, s), lambda smp: q.append((str(smp.key_expr), smp.payload.to_bytes()))
        )
        for s in streams
    ]
    stop = _stop_on_signals()
    print(f"{PROG}: listening on heli/{st.rig}/ ({', '.join(streams)}); Ctrl-C to stop", flush=True)
    n = 0
    try:
        while not stop.is_set() and (args.count is None or n < args.count):
            if not q:
                time.sleep(0.01)
                continue
            topic, payload = q.popleft()
            stream, d = topic.rsplit("/", 1)[1], json.loads(payload)
            if stream == "state" and d["seq"] % args.every:
                continue
            prefix = f"{rig_of(topic)}: " if st.rig == ALL_RIGS else ""
            print(prefix + _line(stream, d), flush=True)
            n += 1
    finally:
        for s in subs:
            s.undeclare()
        st.close()
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    if args.out.suffix != ".mcap":
        raise ConfigError(f"--out {args.out}: recordings are MCAP files (.mcap)")
    cfg = _config(args)
    rig = ALL_RIGS if args.rig == ALL_RIGS else cfg.service.rig
    ros2 = None
    if args.profile == "ros2":
        from heli_hil.ros2.bag import Ros2Bag

        if rig == ALL_RIGS:
            raise ConfigError("--profile ros2 records one rig (its ROS namespace): not --rig '*'")
        try:
            namespace = cfg.ros2_namespace()
        except ValueError as exc:
            raise ConfigError(f"--profile ros2: {exc}; set telemetry.ros2.namespace") from None
        stops = cfg.rig.si("pitch_stops_deg")

        def ros2(w):
            return Ros2Bag(w, rig, namespace, stops)

    try:  # before any subscription: a path that cannot be written records nothing
        recorder = Recorder(args.out, rig, ros2)
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: cannot write ({exc.strerror or exc})") from None
    try:
        st = Station(args)
    except Exception:
        recorder.close()
        raise
    q: collections.deque[tuple[str, bytes, int]] = collections.deque()
    # each rig's liveliness token: seen (its service is up), gone (it left)
    alive: dict[str, str] = {}

    def on_token(sample) -> None:
        r = rig_of(str(sample.key_expr))
        if str(sample.kind).endswith("PUT"):
            alive[r] = "seen"
        elif r in alive:
            alive[r] = "gone"

    subs = [
        st.session.declare_subscriber(
            key(rig, s),
            lambda smp: q.append((str(smp.key_expr), smp.payload.to_bytes(), time.time_ns())),
        )
        for s in STREAMS
    ]
    token_sub = st.session.liveliness().declare_subscriber(
        key(rig, "alive"), on_token, history=True
    )
    stop = _stop_on_signals()
    t_end = None if args.duration is None else time.monotonic() + args.duration
    print(f"{PROG}: recording heli/{rig}/ to {args.out}", flush=True)
    # a rig's last status (SAFE or FAULT) marks the end of its run; the recording ends
    # when every rig it has seen (by token or sample) has ended or left
    ended: set[str] = set()
    try:
        while not stop.is_set():
            while q:
                topic, payload, t_ns = q.popleft()
                recorder.add(topic, payload, t_ns)
                if topic.endswith("/status") and json.loads(payload).get("state") in (
                    "SAFE", "FAULT",
                ):  # fmt: skip
                    ended.add(rig_of(topic))
            seen = set(alive) | set(recorder.rigs)
            done = {r for r in seen if r in ended or alive.get(r) == "gone"}
            if (seen and done == seen) or (t_end is not None and time.monotonic() >= t_end):
                break
            time.sleep(0.005)
    finally:
        for s in subs:
            s.undeclare()
        token_sub.undeclare()
        while q:  # what arrived before the subscribers closed is kept too
            recorder.add(*q.popleft())
        recorder.close()
        st.close()
    c, m = recorder.count, recorder.missing
    rigs = f" ({len(recorder.rigs)} rigs: {', '.join(recorder.rigs)})" if rig == ALL_RIGS else ""
    print(
        f"{PROG}: wrote {args.out}{rigs}: "
        + ", ".join(f"{s} {c[s]} samples ({m[s]} missing)" for s in STREAMS),
        flush=True,
    )
    if recorder.ros2 is not None:
        topics = ", ".join(f"{t} {n}" for t, n in recorder.ros2.counts.items())
        print(f"{PROG}: ROS 2 messages: {topics}", flush=True)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from heli_hil.tools.figures import tracking_figure, voltage_figure
    from heli_hil.tools.recording import state_columns
    from heli_hil.tools.report import jiae_deg, markdown_table
    from heli_hil.tools.simulate import SimResult

    cols = state_columns(args.recording, args.rig)
    controller = args.label or args.recording.stem
    run = SimResult(controller, "recording", "hil", 0, cols)
    output_dir(args.out)
    tracking_figure([run], args.out / "tracking.png")
    voltage_figure([run], args.out / "voltages.png")
    j = jiae_deg(run)
    table = markdown_table({"recording": {controller: j}})
    (args.out / "report.md").write_text(
        f"# HIL recording {args.recording.name}\n\n{len(cols['t'])} samples, "
        f"{cols['t'][-1] - cols['t'][0]:.2f} s. J_IAE (eq. 63, measured angles), degrees:\n\n"
        f"{table}\n\n![tracking](tracking.png)\n\n![voltages](voltages.png)\n"
    )
    print(f"{PROG}: J_IAE {j:.3f} deg over {len(cols['t'])} samples; figures in {args.out}")
    return 0


def cmd_foxglove(args: argparse.Namespace) -> int:
    from heli_hil.tools.foxglove_bridge import FoxgloveBridge

    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port {args.port}: must lie in 0-65535")
    st = Station(args)
    try:
        bridge = FoxgloveBridge(st.session, st.rig, args.host, args.port)
    except Exception as exc:  # the SDK raises its own types for a port in use
        st.close()
        raise ConfigError(f"cannot serve Foxglove on {args.host}:{args.port}: {exc}") from None
    stop = _stop_on_signals()
    print(
        f"{PROG}: serving heli/{st.rig}/ to Foxglove on ws://{args.host}:{bridge.port} (in "
        "Foxglove: Open connection, Foxglove WebSocket; layout configs/foxglove/heli_hil.json);"
        " Ctrl-C to stop", flush=True,
    )  # fmt: skip
    try:
        stop.wait(args.duration)
    finally:
        bridge.close()
        st.close()
    print(f"{PROG}: relayed " + ", ".join(f"{s} {n}" for s, n in bridge.count.items()))
    return 0


def parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description=summary(__doc__))
    sub = p.add_subparsers(dest="command", required=True)
    helps = {
        "echo": "Print the live telemetry, human-readable.",
        "record": "Record the live telemetry into an MCAP file (until the run ends).",
        "foxglove": "Serve the live telemetry to Foxglove over a WebSocket (127.0.0.1).",
    }
    for name, text in helps.items():
        s = sub.add_parser(name, help=text, description=text)
        add_rig_argument(s, metavar="NAME|'*'")
        add_config_argument(s)
        s.add_argument(
            "--station", metavar="NAME",
            help="in the lab (lab.enabled): this station's name, its certificate's (lab.name)",
        )  # fmt: skip
        s.add_argument(
            "--connect", action="append", help=f"Zenoh endpoint (default {DEFAULT_CONNECT})"
        )
        s.add_argument("--listen", action="append", help="Zenoh endpoint to listen on instead")
    echo = sub.choices["echo"]
    echo.add_argument("--stream", choices=[*STREAMS, "all"], default="all")
    echo.add_argument("--every", type=int, default=20, help="print every Nth state sample")
    echo.add_argument("--count", type=int, help="stop after this many lines")
    rec = sub.choices["record"]
    rec.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    rec.add_argument(
        "--duration", type=positive, help="seconds at most (default: until the service's run ends)"
    )
    rec.add_argument(
        "--profile", choices=["json", "ros2"], default="json",
        help="json: the JSON streams (default); ros2: the ROS 2 topics, CDR (docs/ros2.md)",
    )  # fmt: skip
    fox = sub.choices["foxglove"]
    fox.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    fox.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    fox.add_argument("--duration", type=positive, help="seconds at most (default: until Ctrl-C)")
    pl = sub.add_parser(
        "plot", help="Paper-style figures and J_IAE from a recording.",
        description="Paper-style figures and J_IAE from a recording.",
    )  # fmt: skip
    pl.add_argument("recording", type=Path)
    pl.add_argument("--out", type=Path, required=True)
    pl.add_argument("--label", help="name for the run in figures (default: the file name)")
    pl.add_argument("--rig", help="the rig to plot, of a recording of several")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        if getattr(args, "every", 1) < 1:
            raise ConfigError("--every must be at least 1")
        cmds = {"echo": cmd_echo, "record": cmd_record, "plot": cmd_plot, "foxglove": cmd_foxglove}
        return cmds[args.command](args)
    except HeliError as exc:
        return fail(PROG, exc)


script = console_script(main, PROG)  # [project.scripts]

if __name__ == "__main__":
    script()
