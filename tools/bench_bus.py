"""`python -m heli_hil.tools.bench_bus`: the device simulator on a real bus (docs/benchmarks.md).

Runs heli-devsim as a separate process on udp_multicast inside a network namespace this
tool makes (root and iproute2 needed), and reports:
  - lockstep throughput: control steps per second, command -> sample round trips;
  - real time: the encoder-frame period seen on the bus (p50/p99/max) and the
    command-to-effect latency (a command sent -> the first encoder frame sampled after
    the device applied it, arriving back on the bus), without and with injected jitter.
Every run is bounded in count and time and stops by itself.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from heli_hil import protocol as P
from heli_hil.commandline import Parser, summary
from heli_hil.tools.devclient import Client, DeviceProcess, fresh_bus_spec
from heli_hil.tools.netns import network_namespace


def pct(x: np.ndarray) -> str:
    p50, p99 = np.percentile(x, [50, 99])
    return f"{p50:.0f} / {p99:.0f} / {x.max():.0f}"


def lockstep(tmp: Path, steps: int) -> tuple[float, np.ndarray]:
    spec = fresh_bus_spec()
    dev = DeviceProcess(spec, tmp, "--lockstep", "--scenario", "uncertain")
    client = Client(spec)
    try:
        client.open_session()
        client.request(P.Request.ENABLE)
        client.frames(P.ENC, 1)
        rtt = np.empty(steps)
        t0 = time.perf_counter()
        for k in range(steps):
            ts = time.perf_counter()
            client.command(1.0, 0.2)
            client.frames(P.ENC, 1)
            rtt[k] = time.perf_counter() - ts
        return steps / (time.perf_counter() - t0), rtt * 1e6
    finally:
        client.close()
        dev.stop()


def realtime(tmp: Path, seconds: float, config: Path | None) -> tuple[np.ndarray, np.ndarray]:
    spec = fresh_bus_spec()
    dev = DeviceProcess(spec, tmp, "--scenario", "uncertain", config=config)
    client = Client(spec)
    try:
        client.open_session()
        client.enable()
        arrivals: list[tuple[float, int]] = []  # (monotonic arrival, device time us)
        sent: dict[int, float] = {}
        t_end = time.monotonic() + seconds
        next_cmd = time.monotonic()
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_cmd:
                client.command(1.0, 0.2)
                sent[client.seq] = time.monotonic()
                next_cmd += 0.005
            msg = client.bus.recv(timeout=max(0.0, next_cmd - time.monotonic()))
            if msg is not None and msg.arbitration_id == P.ENC and not msg.is_error_frame:
                arrivals.append((time.monotonic(), P.decode(msg, P.DEVICE_TX)["device_time_us"]))
        commands = dev.ask("commands")["commands"]
    finally:
        client.close()
        dev.stop()
    t_arr = np.array([a for a, _ in arrivals])
    t_dev = np.array([d for _, d in arrivals]) * 1e-6
    periods = np.diff(t_arr[len(t_arr) // 10 :]) * 1e6
    latency = []
    for seq, t_applied, _host in commands:
        if seq not in sent:
            continue
        j = np.searchsorted(t_dev, t_applied)  # first sample taken after the command applied
        if j < len(t_arr):
            latency.append((t_arr[j] - sent[seq]) * 1e6)
    return periods, np.array(latency[len(latency) // 10 :])


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_bus", description=summary(__doc__))
    p.add_argument("--steps", type=int, default=4000, help="lockstep steps (bounded)")
    p.add_argument("--seconds", type=float, default=10.0, help="real-time run length (bounded)")
    args = p.parse_args(argv)
    with network_namespace() as ns, tempfile.TemporaryDirectory() as tmp_s:
        if ns is None:
            print("bench_bus needs root and iproute2 (it makes its own network namespace)")
            return 2
        tmp = Path(tmp_s)
        rate, rtt = lockstep(tmp, args.steps)
        print(f"lockstep over udp_multicast: {args.steps} steps, {rate:.0f} steps/s, "
              f"command->sample round trip p50/p99/max {pct(rtt)} us")  # fmt: skip
        print()
        print(
            "| device timing | encoder period p50 / p99 / max [us] "
            "| command-to-effect p50 / p99 / max [us] |"
        )
        print("|---|---|---|")
        jitter = tmp / "jitter.yaml"
        jitter.write_text(json.dumps({"device": {"timing": {"jitter": "exponential",
                                                            "jitter_scale_s": 0.0002,
                                                            "latency_s": 0.0005}}}))  # fmt: skip
        for label, cfg in (("OS only", None), ("+0.5 ms latency, exp. jitter mean 0.2 ms", jitter)):
            periods, latency = realtime(tmp, args.seconds, cfg)
            print(f"| {label} | {pct(periods)} | {pct(latency)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
