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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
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
from heli_hil.console import fail, output_dir, output_file, plural
from heli_hil.errors import EXIT_FAULT, EXIT_SAFE, HeliError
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


@dataclass
class Loss:
    """A rig's liveliness token gone without its end status: from `since_ns`, when its
    last sample before arrived, to `back_ns`, when its token or a sample came again
    (None: not back); times of arrival, ns."""

    t: float | None  # the rig's own time (its last state sample's `t`), s
    seq: int | None  # its last state sample's seq
    k: int | None  # and loop counter
    since_ns: int
    back_ns: int | None = None
    # across it, from the first state sample after: the cycles not recorded (by `k`),
    # and of them the samples missing by `seq` (the service builds none while no
    # subscriber matches, as while the router is away: `seq` counts only those sent)
    cycles: int | None = None
    missing: int | None = None

    @property
    def at(self) -> str:
        return "before its first state sample" if self.t is None else f"at t = {self.t:.1f} s"

    @property
    def seconds(self) -> float:
        """How long it lasted, until it was back."""
        return ((self.back_ns or self.since_ns) - self.since_ns) / 1e9

    def describe(self, rig: str) -> str:
        if self.back_ns is None:
            return f"{rig} lost {self.at} (no end status), not back when the recording ended"
        gap = f"{rig} lost {self.at} for {self.seconds:.1f} s (no end status)"
        if self.cycles is None:
            return gap
        return f"{gap}, {self.cycles} cycles not recorded ({self.missing} missing by seq)"


class Runs:
    """Each rig's run as a recording sees it: seen (by its token or a sample), ended by
    its last status (SAFE or FAULT), or lost while its token is gone without that status
    (the router died or stalled, or the service was killed), until it is back; `note`
    says each loss and each return as it happens. A token's end overtakes the samples
    sent before it (Zenoh sends declarations ahead of data), so it is a loss only when
    no end status followed within GRACE_NS."""

    GRACE_NS = 500_000_000

    def __init__(self, note: Callable[[str], None]) -> None:
        self._note = note
        self._gone: dict[str, int] = {}  # rigs whose token went, by when, in the grace
        self.seen: set[str] = set()
        self.ended: set[str] = set()
        self.losses: dict[str, list[Loss]] = collections.defaultdict(list)
        self._state: dict[str, tuple[float | None, int, int | None]] = {}  # last (t, seq, k)
        self._arrived: dict[str, int] = {}  # when the last sample arrived, ns

    def _lost(self, rig: str) -> Loss | None:
        losses = self.losses.get(rig)
        return losses[-1] if losses and losses[-1].back_ns is None else None

    def token(self, rig: str, alive: bool, t_ns: int) -> None:
        self.seen.add(rig)
        lost = self._lost(rig)
        if alive:
            self._gone.pop(rig, None)
            if lost is not None:
                self._back(rig, lost, t_ns)
        elif lost is None and rig not in self.ended:
            self._gone.setdefault(rig, t_ns)

    def tick(self, now_ns: int | None) -> None:
        """Each token gone for GRACE_NS without the rig's end status is a loss (at the
        recording's end, `now_ns` None: each gone at all)."""
        for rig, since in list(self._gone.items()):
            if now_ns is None or now_ns - since >= self.GRACE_NS:
                del self._gone[rig]
                t, seq, k = self._state.get(rig, (None, None, None))
                loss = Loss(t, seq, k, self._arrived.get(rig, since))
                self.losses[rig].append(loss)
                self._note(
                    f"{rig} lost {loss.at} (its token went, no end status): recording on "
                    "until its end status, --duration or Ctrl-C"
                )

    def _back(self, rig: str, lost: Loss, t_ns: int) -> None:
        lost.back_ns = t_ns
        self._note(f"{rig} back after {lost.seconds:.1f} s")

    def sample(self, rig: str, stream: str, d: dict, t_ns: int) -> None:
        self.seen.add(rig)
        self._arrived[rig] = t_ns
        if (lost := self._lost(rig)) is not None:
            self._back(rig, lost, t_ns)
        if stream == "state":
            losses = self.losses.get(rig)
            gap = losses[-1] if losses and losses[-1].cycles is None else None
            seq, k = int(d["seq"]), d.get("k")
            k = k if isinstance(k, int) else None  # not a number: no cycles counted
            if gap is not None and gap.seq is not None and None not in (gap.k, k):
                gap.cycles, gap.missing = max(0, k - gap.k - 1), max(0, seq - gap.seq - 1)
            self._state[rig] = (d.get("t"), seq, k)
        elif stream == "status" and d.get("state") in ("SAFE", "FAULT"):
            self.ended.add(rig)
            self._gone.pop(rig, None)

    @property
    def done(self) -> bool:
        """Every rig seen has ended its run."""
        return bool(self.seen) and self.seen <= self.ended

    @property
    def still_lost(self) -> list[str]:
        """The rigs lost and not back."""
        return sorted(r for r in self.losses if self._lost(r) is not None)

    def report(self) -> str:
        """The losses, `; `-joined, each rig's in order (empty without any)."""
        return "; ".join(x.describe(r) for r in sorted(self.losses) for x in self.losses[r])


def cmd_record(args: argparse.Namespace) -> int:
    if args.out.suffix != ".mcap":
        raise ConfigError(f"--out {args.out}: recordings are MCAP files (.mcap)")
    output_file(args.out, how="give another --out, or move that recording away first")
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

    st = Station(args)  # every refusal comes before the file is created
    try:  # before any subscription: a path that cannot be written records nothing
        recorder = Recorder(args.out, rig, ros2)
    except OSError as exc:
        st.close()
        raise ConfigError(f"--out {args.out}: cannot write ({exc.strerror or exc})") from None
    # samples and each rig's liveliness token (PUT: its service is up), in arrival order
    q: collections.deque[tuple[str, bytes, int]] = collections.deque()
    subs = [
        st.session.declare_subscriber(
            key(rig, s),
            lambda smp: q.append((str(smp.key_expr), smp.payload.to_bytes(), time.time_ns())),
        )
        for s in STREAMS
    ]
    token_sub = st.session.liveliness().declare_subscriber(
        key(rig, "alive"),
        lambda smp: q.append((str(smp.key_expr), str(smp.kind).encode(), time.time_ns())),
        history=True,
    )
    stop = _stop_on_signals()
    t_end = None if args.duration is None else time.monotonic() + args.duration
    print(f"{PROG}: recording heli/{rig}/ to {args.out}", flush=True)
    runs = Runs(lambda text: print(f"{PROG}: {text}", flush=True))

    def take(topic: str, payload: bytes, t_ns: int) -> None:
        stream = topic.rsplit("/", 1)[-1]
        if stream == "alive":
            runs.token(rig_of(topic), payload.endswith(b"PUT"), t_ns)
        elif (d := recorder.add(topic, payload, t_ns)) is not None:
            runs.sample(rig_of(topic), stream, d, t_ns)

    # the recording ends when every rig it has seen has ended its run; a rig lost is
    # waited for (the session reconnects by itself when the router is back)
    try:
        while not stop.is_set():
            while q:
                take(*q.popleft())
            runs.tick(time.time_ns())
            if runs.done or (t_end is not None and time.monotonic() >= t_end):
                break
            time.sleep(0.005)
    finally:
        for s in subs:
            s.undeclare()
        token_sub.undeclare()
        while q:  # what arrived before the subscribers closed is kept too
            take(*q.popleft())
        runs.tick(None)
        recorder.close()
        st.close()
    c, m = recorder.count, recorder.missing
    rigs = recorder.rigs
    held = f" ({plural(len(rigs), 'rig')}: {', '.join(rigs)})" if rig == ALL_RIGS else ""
    lost = runs.report()
    print(
        f"{PROG}: wrote {args.out}{held}: "
        + ", ".join(f"{s} {c[s]} samples ({m[s]} missing)" for s in STREAMS)
        + (f"; {lost}" if lost else ""),
        flush=True,
    )
    if recorder.ros2 is not None:
        topics = ", ".join(f"{t} {n}" for t, n in recorder.ros2.counts.items())
        print(f"{PROG}: ROS 2 messages: {topics}", flush=True)
    return EXIT_FAULT if runs.still_lost else EXIT_SAFE


def cmd_plot(args: argparse.Namespace) -> int:
    from heli_hil.tools.figures import tracking_figure, voltage_figure
    from heli_hil.tools.recording import read_stream, state_columns
    from heli_hil.tools.report import jiae_deg, markdown_table
    from heli_hil.tools.simulate import SimResult

    cols = state_columns(args.recording, args.rig)
    statuses = read_stream(args.recording, "status", args.rig)
    flown = next((s["controller"] for s in reversed(statuses) if s.get("controller")), None)
    name = args.label or flown or args.recording.stem
    run = SimResult(name, "recording", "hil", 0, cols)
    output_dir(args.out)
    tracking_figure([run], args.out / "tracking.png")
    voltage_figure([run], args.out / "voltages.png")
    j = jiae_deg(run)
    span = f"t = {cols['t'][0]:.2f}-{cols['t'][-1]:.2f} s"
    if unrecorded := int(cols["k"][-1] - cols["k"][0] + 1 - len(cols["k"])):
        span += f", {unrecorded} cycles in it not recorded, bridged by straight lines"
    table = markdown_table(
        {"recorded part": {name: j}}, rows="controller" if name == flown else "run"
    )
    (args.out / "report.md").write_text(
        f"# HIL recording {args.recording.name}\n\n{len(cols['t'])} samples, "
        f"{cols['t'][-1] - cols['t'][0]:.2f} s. J_IAE (eq. 63, measured angles), degrees, "
        f"over the recorded part of the flight only ({span}):\n\n"
        f"{table}\n\n![tracking](tracking.png)\n\n![voltages](voltages.png)\n"
    )
    print(
        f"{PROG}: J_IAE {j:.3f} deg over the recorded part only ({span}, "
        f"{len(cols['t'])} samples); figures in {args.out}"
    )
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
