"""`python -m heli_hil.tools.bench_service`: the whole HIL chain under time, and against
another revision in the same run (docs/benchmarks.md).

Each flight is three OS processes in a network namespace this tool makes (root and
iproute2 needed): heli-devsim (real time, uncertain plant), heli-hil (iPD-MFDDC on the
circle, telemetry on) and heli-telemetry record (from this tree, the subscriber). With
`--compare REV` the device and the service of git revision REV fly too, alternating
with this tree's flight by flight (this VM's timing drifts by 2x within an hour: only
flights flown side by side compare). Reports per side the median of the service's
compute and lateness percentiles, missed cycles, and the device's CPU time per second
of flight, with the ratios REV / this tree; `--json FILE` keeps every flight. A bare
sleep loop at the same period, flown first, shows what the machine itself misses, and
the bus I/O floor what a device's frames alone cost it (`io_floor`). `--ros2` flies this
tree against itself with the ROS 2 topics on (docs/ros2.md), alternating the same way.
Bounded: every flight ends by itself.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from heli_hil.commandline import Parser, config_from, summary
from heli_hil.config import CONFIG_DIR
from heli_hil.errors import HeliError
from heli_hil.tools.devclient import READY_TIMEOUT_S, die_with_parent, fresh_bus_spec
from heli_hil.tools.netns import free_port, network_namespace

SOURCE = Path(__file__).resolve().parents[1]
REPO = SOURCE if (SOURCE / ".git").exists() else Path.cwd()  # an installed copy: the clone here
FIGURES = re.compile(
    r"lateness p50/p99/max (\d+)/(\d+)/(\d+) us; compute p50/p99/max (\d+)/(\d+)/(\d+) us; "
    r"overruns (\d+), missed cycles (\d+)"
)
STAGES = re.compile(r"stages p50/p99 us: (.*)")
J_IAE = re.compile(r"J_IAE \(eq\. 63, measured angles\): ([\d.]+) deg")
AGE = re.compile(r"sample age at the read p50/p99/max (\d+)/(\d+)/(\d+) us")
RESPONSE = re.compile(r"deadline to command written p50/p99/max (\d+)/(\d+)/(\d+) us")
GAP = re.compile(r"longest between two commands written: ([\d.]+) ms")


ROS2_SIDE = "this tree, ros2 on"


class DidNotStart(RuntimeError):
    """A side's heli-devsim refused to start (its stderr's line), e.g. a config that
    revision does not know."""


def checkout(rev: str, into: Path) -> Path:
    """REV's tree laid out as its wheel installs it (`laid_out`), for PYTHONPATH: the same
    interpreter and dependencies, that revision's code."""
    src = into / "src"
    src.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", rev], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    return laid_out(src, into / "site")


def laid_out(src: Path, site: Path) -> Path:
    """The tree at `src` laid out at `site` as its wheel installs it (its pyproject's
    package-dir and package-data), for PYTHONPATH. Both sides of an A/B fly so: this
    tree's code from the editable install measured 5-13 % slower than the same code laid
    out so (docs/benchmarks-log.md, 2026-12-22), a bias of the layout, not of the code."""
    tool = tomllib.loads((src / "pyproject.toml").read_text())["tool"]["setuptools"]
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for package, folder in sorted(tool["package-dir"].items()):  # parents first
        shutil.copytree(src / folder, site / package.replace(".", "/"), dirs_exist_ok=True,
                        ignore=ignore)  # fmt: skip
    for package, patterns in tool.get("package-data", {}).items():
        for pattern in patterns:
            for f in (src / tool["package-dir"].get(package, package)).glob(pattern):
                dest = (
                    site
                    / package.replace(".", "/")
                    / f.relative_to(src / tool["package-dir"].get(package, package))
                )
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, dest)
    return site


def cpu_s(pid: int) -> float:
    """The CPU time a process has run so far, s: the scheduler's own account
    (/proc/PID/schedstat), exact to the ns; utime and stime are sampled at timer ticks,
    which a loop woken on the tick is charged for whole."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[0]) * 1e-9
    except (OSError, ValueError, IndexError):
        return float("nan")


def steady_cpu(samples: list[tuple[float, float, float]]) -> tuple[float, float]:
    """CPU per second of (device, service) between a quarter and nine tenths of the
    samples (t, device s, service s): the flight, without start-up and shutdown."""
    a, b = samples[len(samples) // 4], samples[(len(samples) * 9) // 10]
    dt = b[0] - a[0]
    return (b[1] - a[1]) / dt, (b[2] - a[2]) / dt


def bare_loop(period: float, seconds: float) -> dict[str, float]:
    """What a loop that does nothing but sleep to its deadlines (SCHED_FIFO when
    permitted, /dev/cpu_dma_latency at 0) is woken late on this machine, in a child."""
    code = f"""
import os, struct, time
try:
    fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY); os.write(fd, struct.pack("i", 0))
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
except OSError:
    pass
n = round({seconds} / {period}); lat = []; t0 = time.monotonic()
for k in range(n):
    d = t0 + k * {period}
    left = d - 1e-4 - time.monotonic()
    if left > 0:
        time.sleep(left)
    while time.monotonic() < d:
        pass
    lat.append(time.monotonic() - d)
lat.sort()
print(lat[len(lat) // 2] * 1e6, lat[int(len(lat) * 0.99)] * 1e6, lat[-1] * 1e6,
      sum(x > {period} for x in lat), n)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    p50, p99, top, late, n = (float(x) for x in out.split())
    return {"lateness_p50_us": p50, "lateness_p99_us": p99, "lateness_max_us": top,
            "late_by_a_period": late, "cycles": n}  # fmt: skip


def io_floor_child(role: str, spec: str, interval: float, seconds: float) -> None:
    """One end of the bus I/O floor, in its own process: every `interval` s, sleep to
    the deadline, take the frames that came and send one ready frame, as heli-devsim
    (`role` device: HELI_ENC, its echo dropped in the kernel, its real-time settings) or
    heli-hil (`role` service: HELI_CMD) do, and nothing else, from the "go" line on its
    stdin (both ends ready); prints its CPU share."""
    import gc

    from heli_hil import protocol as P
    from heli_hil.bus import Pending, open_bus
    from heli_hil.config import load_config
    from heli_hil.rt import make_realtime

    cfg, device = load_config(), role == "device"
    own, fid = (P.DEVICE_TX, P.ENC) if device else (P.SERVICE_TX, P.CMD)
    bus = open_bus(spec, own=own)
    msg = P.message(fid, bytes(P.CODECS[fid].length))
    make_realtime(cfg.device.realtime if device else cfg.service.realtime)
    pending, frames = Pending(bus), 0
    gc.collect()
    gc.freeze()
    print("ready", flush=True)
    sys.stdin.readline()  # "go": the other end is ready too
    t0, c0, k = time.monotonic(), time.thread_time(), 0
    while (k := k + 1) * interval < seconds:
        if (left := t0 + k * interval - time.monotonic()) > 0:
            time.sleep(left)
        frames += sum(1 for _ in pending())
        bus.send(msg)
    share = (time.thread_time() - c0) / (time.monotonic() - t0)
    bus.shutdown()
    print(share, frames, flush=True)


def io_floor(encoder_rate_hz: float, period: float, seconds: float) -> dict[str, float]:
    """What bus I/O alone costs a device at `encoder_rate_hz` beside a service at
    `period` on this machine: two `io_floor_child` processes, no physics, no codec, no
    checks. A device in Python on python-can cannot cost less than its share."""
    spec = fresh_bus_spec()

    def child(role: str, interval: float, secs: float) -> subprocess.Popen[str]:
        code = (f"from heli_hil.tools.bench_service import io_floor_child; "
                f"io_floor_child({role!r}, {spec!r}, {interval!r}, {secs!r})")  # fmt: skip
        c = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                             stdin=subprocess.PIPE, stderr=subprocess.PIPE,
                             preexec_fn=die_with_parent)  # fmt: skip
        assert c.stdout is not None and c.stderr is not None
        if c.stdout.readline().strip() != "ready":
            why = " ".join(c.stderr.read().split()[-12:])
            raise DidNotStart(f"the bus I/O floor's {role} end did not start: {why}")
        return c

    svc = child("service", period, seconds + 2.0)  # beside the device all its flight
    dev = child("device", 1.0 / encoder_rate_hz, seconds)
    for c in (svc, dev):  # both joined the bus: the service's frames reach the device
        assert c.stdin is not None
        c.stdin.write("go\n")
        c.stdin.flush()
    share, frames = dev.communicate(timeout=seconds + 60)[0].split()
    svc.communicate(timeout=60)
    return {"device_cpu_per_s": float(share), "frames_in": float(frames),
            "encoder_rate_hz": encoder_rate_hz}  # fmt: skip


# a ROS 2 subscriber without ROS: every topic of the domain, as rmw_zenoh's are keyed
ROS2_SUBSCRIBER = """import json, sys, threading, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
s = zenoh.open(c)
s.declare_subscriber("0/**", lambda sample: None)
print("ready", flush=True)
threading.Event().wait()
"""


def fly(
    site: Path | None, tmp: Path, seconds: float, period: float, config: Path | None,
    recorder: bool, ros2: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """One flight of the chain with the code at `site` (None: this tree); with `ros2`, the
    service publishes its ROS 2 topics (heli-hil --ros2) to a subscriber of them all."""
    env = dict(os.environ)
    if site is not None:
        env["PYTHONPATH"] = str(site)
    spec = fresh_bus_spec()
    cfg = ["--config", str(config)] if config is not None else []
    dev = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.device_sim", "--bus", spec, "--scenario", "uncertain",
         *cfg], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        preexec_fn=die_with_parent, cwd=tmp,  # not this folder: it would shadow PYTHONPATH
    )  # fmt: skip
    assert dev.stdout is not None
    deadline = time.monotonic() + READY_TIMEOUT_S
    while "ready" not in dev.stdout.readline():
        if dev.poll() is not None or time.monotonic() > deadline:
            why = dev.stderr.read() if dev.stderr else ""
            raise DidNotStart(" ".join(why.split()) or "heli-devsim did not start")
    rec = None
    svc_port = free_port()
    args = ["--zenoh-listen", f"tcp/127.0.0.1:{svc_port}"]
    if recorder:
        rec_port = free_port()
        rec = subprocess.Popen(
            [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "record",
             "--out", str(tmp / f"bench-{rec_port}.mcap"),  # a new file each flight
             "--listen", f"tcp/127.0.0.1:{rec_port}"],
            stdout=subprocess.PIPE, text=True, preexec_fn=die_with_parent, cwd=tmp,
        )  # fmt: skip
        assert rec.stdout is not None
        if "recording" not in rec.stdout.readline():  # "recording ..." once it listens
            raise DidNotStart("heli-telemetry record did not start (its error is above)")
        args += ["--zenoh-connect", f"tcp/127.0.0.1:{rec_port}", "--wait-for-subscriber", "20"]
    ros_sub = None
    if ros2:
        ros_port = free_port()
        ros_sub = subprocess.Popen(
            [sys.executable, "-c", ROS2_SUBSCRIBER, f"tcp/127.0.0.1:{ros_port}"],
            stdout=subprocess.PIPE, text=True, preexec_fn=die_with_parent, cwd=tmp,
        )  # fmt: skip
        assert ros_sub.stdout is not None
        ros_sub.stdout.readline()  # "ready" once it listens
        args += ["--ros2", "--zenoh-connect", f"tcp/127.0.0.1:{ros_port}"]
    try:
        svc = subprocess.Popen(
            [sys.executable, "-m", "heli_hil", "--bus", spec, "--controller", "ipd_mfdc",
             "--duration", str(seconds), "--period", str(period), *cfg, *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp,
            preexec_fn=die_with_parent,
        )  # fmt: skip
        samples: list[tuple[float, float, float]] = []
        end = time.monotonic() + seconds + 120
        while svc.poll() is None and time.monotonic() < end:
            samples.append((time.monotonic(), cpu_s(dev.pid), cpu_s(svc.pid)))
            time.sleep(0.25)
        if svc.poll() is None:
            svc.kill()
        stdout, stderr = svc.communicate()
        dev_cpu, svc_cpu = steady_cpu(samples[:-1]) if len(samples) > 8 else (math.nan,) * 2
    finally:
        for p in (rec, ros_sub, dev):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=30)
    m = FIGURES.search(stdout)
    if m is None:
        return {"end": "no summary", "output": (stdout + stderr).strip()[-500:]}
    lat, comp = [float(x) for x in m.groups()[:3]], [float(x) for x in m.groups()[3:6]]
    out: dict[str, Any] = {
        "end": stdout.split(":", 2)[-1].split("\n")[0].strip(),
        "lateness_us": lat, "compute_us": comp,
        "overruns": int(m.group(7)), "missed_cycles": int(m.group(8)),
        "device_cpu_per_s": dev_cpu, "service_cpu_per_s": svc_cpu,
        "j_iae_deg": float(j.group(1)) if (j := J_IAE.search(stdout)) else None,
    }  # fmt: skip
    if (age := AGE.search(stdout)) is not None:  # a revision before it printed none
        out["sample_age_us"] = [float(v) for v in age.groups()]
    if (resp := RESPONSE.search(stdout)) is not None:  # nor this
        out["response_us"] = [float(v) for v in resp.groups()]
    if (gap := GAP.search(stdout)) is not None:  # nor this
        out["command_gap_ms"] = float(gap.group(1))
    if (st := STAGES.search(stdout)) is not None:
        out["stages_us"] = {
            name: [float(v) for v in fig.split("/")]
            for name, fig in (part.rsplit(" ", 1) for part in st.group(1).split(", "))
        }
    return out


def side_summary(flights: list[dict[str, Any]]) -> dict[str, float]:
    ok = [f for f in flights if "compute_us" in f]
    if not ok:
        return {}

    def med(get: Any) -> float:
        return statistics.median(get(f) for f in ok)

    out = {
        "flights": len(ok),
        "compute_p50_us": med(lambda f: f["compute_us"][0]),
        "compute_p99_us": med(lambda f: f["compute_us"][1]),
        "lateness_p99_us": med(lambda f: f["lateness_us"][1]),
        "missed_cycles": med(lambda f: f["missed_cycles"]),
        "device_cpu_per_s": med(lambda f: f["device_cpu_per_s"]),
        "service_cpu_per_s": med(lambda f: f["service_cpu_per_s"]),
    }
    if all("response_us" in f for f in ok):  # a revision that prints it
        out["response_p50_us"] = med(lambda f: f["response_us"][0])
        out["response_p99_us"] = med(lambda f: f["response_us"][1])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_service", description=summary(__doc__))
    p.add_argument("--seconds", type=float, default=20.0, help="each flight (default 20)")
    p.add_argument("--period", type=float, default=0.005, help="control period, s")
    p.add_argument("--config", type=Path, help="for device and service, e.g. rates/1khz.yaml")
    p.add_argument("--compare", metavar="REV", help="also fly git revision REV, alternating")
    p.add_argument("--rounds", type=int, default=3, help="flights per side (default 3)")
    p.add_argument("--no-recorder", action="store_true", help="telemetry on, nobody subscribed")
    p.add_argument(
        "--ros2", action="store_true",
        help="fly this tree with its ROS 2 topics off and on (a subscriber to them), alternating",
    )  # fmt: skip
    p.add_argument("--json", type=Path, help="write every flight and the summary here")
    args = p.parse_args(argv)
    if args.ros2 and args.compare:
        p.error("--ros2 flies this tree against itself: not with --compare")
    with network_namespace() as ns, tempfile.TemporaryDirectory() as tmp_:
        if ns is None:
            print("bench_service needs root and iproute2 (it makes its own network namespace)")
            return 2
        tmp = Path(tmp_)
        if args.config is not None and not args.config.exists():
            args.config = CONFIG_DIR / args.config  # a shipped one: rates/1khz.yaml
        sides: dict[str, Path | None] = {"this tree": laid_out(REPO, tmp / "here")}
        if args.ros2:  # the same code, the ROS 2 topics on: the side named so
            sides = {ROS2_SIDE: sides["this tree"], **sides}
            args.compare = ROS2_SIDE
        if args.compare and not args.ros2:
            try:
                sides = {args.compare: checkout(args.compare, tmp / "rev"), **sides}
            except subprocess.CalledProcessError as exc:
                why = " ".join((exc.stderr or b"").decode(errors="replace").split())
                print(f"bench_service: cannot check out --compare {args.compare}: {why}")
                return 2
        try:
            rate = config_from(args.config, {}).device.encoder_rate_hz
        except HeliError as exc:
            print(f"bench_service: {exc}")
            return 2
        print(f"== bare sleep loop at {args.period * 1e3:g} ms, {args.seconds:g} s", flush=True)
        bare = bare_loop(args.period, args.seconds)
        print("  " + json.dumps(bare), flush=True)
        print(
            f"== bus I/O floor: a device at {rate:g} Hz beside a service at "
            f"{args.period * 1e3:g} ms, sending and taking frames only",
            flush=True,
        )
        try:
            floor = io_floor(rate, args.period, args.seconds)
        except DidNotStart as exc:
            print(f"bench_service: {exc}")
            return 2
        print("  " + json.dumps(floor), flush=True)
        flights: dict[str, list[dict[str, Any]]] = {s: [] for s in sides}
        order = list(sides)
        for r in range(args.rounds):
            for name in order if r % 2 == 0 else order[::-1]:
                try:
                    f = fly(sides[name], tmp, args.seconds, args.period, args.config,
                            not args.no_recorder, ros2=name == ROS2_SIDE)  # fmt: skip
                except DidNotStart as exc:  # e.g. a config key that revision does not know
                    print(f"bench_service: {name} cannot fly this run: {exc} (give --config "
                          "a file both revisions accept)")  # fmt: skip
                    return 2
                flights[name].append(f)
                print(f"  round {r + 1} {name}: " + json.dumps(f), flush=True)
        medians = {name: side_summary(fl) for name, fl in flights.items()}
        print("== medians per side")
        for name, s in medians.items():
            print(f"  {name}: " + json.dumps(s))
        ratios = {}
        if args.compare and medians[args.compare] and medians["this tree"]:
            base, new = medians[args.compare], medians["this tree"]
            ratios = {k: base[k] / new[k] for k in base if k != "flights" and new.get(k)}
            print(f"== {args.compare} / this tree (x lower here): " + json.dumps(
                {k: round(v, 2) for k, v in ratios.items()}))  # fmt: skip
        if args.json is not None:
            args.json.write_text(json.dumps(
                {"period_s": args.period, "seconds": args.seconds, "bare_loop": bare,
                 "io_floor": floor,
                 "flights": flights, "summary": medians, "ratios": ratios}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
