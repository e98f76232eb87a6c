"""`python -m heli_hil.tools.bench_service`: the whole HIL chain under time (docs/benchmarks.md).

Three OS processes in a network namespace this tool makes (root and iproute2 needed):
heli-devsim (real time, uncertain plant), heli-hil (SCHED_FIFO when permitted) and
heli-telemetry record. Reports the service's wake-up lateness, compute time, overruns
and missed cycles, and the telemetry samples the recorder missed. Bounded in time.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from heli_hil.commandline import Parser
from heli_hil.tools.devclient import DeviceProcess, fresh_bus_spec
from heli_hil.tools.netns import network_namespace


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


KHZ_CONFIG = """
device: {encoder_rate_hz: 2000.0, realtime: {cpu: 0}}
service: {realtime: {cpu: 1}}
"""  # at 1 kHz: the device samples faster than the loop, freshness limits of 10 ms, and
# the device and the loop each on a CPU of their own


def run(tmp: Path, seconds: float, period: float, controller: str) -> None:
    spec = fresh_bus_spec()
    cfg = tmp / f"bench-{period}.yaml"
    cfg.write_text(KHZ_CONFIG if period < 0.005 else "{}\n")
    dev = DeviceProcess(spec, tmp, "--scenario", "uncertain", config=cfg)
    rec_port, svc_port = free_port(), free_port()
    out = tmp / f"bench-{period}.mcap"
    rec = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "record", "--out", str(out),
         "--listen", f"tcp/127.0.0.1:{rec_port}"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert rec.stdout is not None
    rec.stdout.readline()  # "recording ..." once it listens
    try:
        svc = subprocess.run(
            [sys.executable, "-m", "heli_hil", "--bus", spec, "--controller", controller,
             "--duration", str(seconds), "--period", str(period), "--config", str(cfg),
             "--wait-for-subscriber", "20",
             "--zenoh-listen", f"tcp/127.0.0.1:{svc_port}",
             "--zenoh-connect", f"tcp/127.0.0.1:{rec_port}"],
            capture_output=True, text=True, timeout=seconds + 60,
        )  # fmt: skip
        print(svc.stdout.strip())
        if svc.returncode != 0:
            print(f"heli-hil exited {svc.returncode}: {svc.stderr.strip()}")
        rec.wait(timeout=30)
        print(rec.stdout.read().strip())
    finally:
        if rec.poll() is None:
            rec.terminate()
        dev.stop()


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_service", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=600.0, help="200 Hz run length")
    p.add_argument("--khz-seconds", type=float, default=60.0, help="1 kHz run length")
    p.add_argument("--controller", default="ipd_mfdc")
    args = p.parse_args(argv)
    with network_namespace() as ns, tempfile.TemporaryDirectory() as tmp:
        if ns is None:
            print("bench_service needs root and iproute2 (it makes its own network namespace)")
            return 2
        print(f"== 200 Hz, {args.seconds:g} s")
        run(Path(tmp), args.seconds, 0.005, args.controller)
        print(f"== 1 kHz, {args.khz_seconds:g} s")
        run(Path(tmp), args.khz_seconds, 0.001, args.controller)
    return 0


if __name__ == "__main__":
    sys.exit(main())
