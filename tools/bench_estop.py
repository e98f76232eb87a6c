"""`python -m heli_hil.tools.bench_estop`: a flood of bad E-stops against a flying rig
(docs/benchmarks.md, docs/estop.md).

One real-time flight (heli-devsim and heli-hil, iPD on the circle, the E-stop intake on,
trusting a lab CA this tool makes) in a network namespace of its own (root and iproute2
needed). Its 1 s timing windows alternate quiet and flood: in a flood window this tool
puts `--rate` bad E-stops in one second on heli/<rig>/estop (forged, re-targeted and
malformed, in turn). Reports the median of the service's compute p99 over the quiet
windows and over the flood windows, their ratio, the refusals the service counted, and
how the run ended (it must end SAFE). Bounded: `--windows` windows, then the flight ends.
"""

from __future__ import annotations

import itertools
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
import zenoh

from heli_hil.commandline import Parser, summary
from heli_hil.console import fail
from heli_hil.errors import HeliError
from heli_hil.lab import estop as E
from heli_hil.tools.devclient import DeviceProcess, die_with_parent, fresh_bus_spec
from heli_hil.tools.labcerts import Lab
from heli_hil.tools.netns import free_port, network_namespace


def bad_messages(alice_key: Path, forger_key: Path, rig: str, n: int) -> list[bytes]:
    """`n` bad E-stops in turn: signed by a key the rig does not trust, for another rig,
    malformed."""
    forger = E.load_signing_key(forger_key)
    alice = E.load_signing_key(alice_key)
    ts = E.timestamp_now()
    kinds = itertools.cycle(("forged", "retargeted", "malformed"))
    out = []
    for i, kind in zip(range(n), kinds, strict=False):
        if kind == "forged":
            out.append(E.sign(E.Estop(rig, "alice", ts, i + 1), forger))
        elif kind == "retargeted":
            out.append(E.sign(E.Estop(f"{rig}x", "alice", ts, i + 1), alice))
        else:
            out.append(b"HEST" + i.to_bytes(8, "big"))
    return out


def flood(pub: zenoh.Publisher, messages: list[bytes], rate: float, seconds: float) -> int:
    """Put `messages` (cycled) at `rate` a second for `seconds`, in bursts every 5 ms."""
    t0 = time.monotonic()
    sent = 0
    it = itertools.cycle(messages)
    while (now := time.monotonic()) < t0 + seconds:
        due = int((now - t0) * rate) + 1
        while sent < due:
            pub.put(next(it))
            sent += 1
        time.sleep(0.005)
    for _ in range(int(rate * seconds) - sent):  # the last burst's share, to the count
        pub.put(next(it))
        sent += 1
    return sent


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_estop", description=summary(__doc__))
    p.add_argument("--windows", type=int, default=12, help="1 s windows, alternating (<= 60)")
    p.add_argument("--rate", type=float, default=10000.0, help="bad E-stops a second (<= 20000)")
    p.add_argument("--json", type=Path, help="write every window's figures here")
    args = p.parse_args(argv)
    if not 2 <= args.windows <= 60 or not 0 < args.rate <= 20000:
        p.error("--windows 2-60, --rate up to 20000")
    with network_namespace() as ns, tempfile.TemporaryDirectory() as tmp_:
        if ns is None:
            return fail(p.prog, HeliError("needs root and iproute2 for a network namespace"))
        return fly(Path(tmp_), args)


def fly(tmp: Path, args: Any) -> int:
    lab = Lab(tmp / "lab")
    _, alice_key = lab.issue("operator", "alice")
    _, forger_key = Lab(tmp / "other").issue("operator", "alice")  # another CA's "alice"
    port = free_port()
    cfg = tmp / "bench.yaml"
    cfg.write_text(yaml.safe_dump({
        "service": {"rig": "bench"},
        "telemetry": {"listen": [f"tcp/127.0.0.1:{port}"]},
        "estop": {"enabled": True, "ca": str(lab.ca), "operators": [str(lab.root / "operators")]},
    }))  # fmt: skip
    dev = DeviceProcess(fresh_bus_spec(), tmp, "--config", str(cfg))
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(c)
    timing: list[dict[str, Any]] = []
    status: list[dict[str, Any]] = []
    got = threading.Condition()

    def on(sample: zenoh.Sample, into: list[dict[str, Any]]) -> None:
        with got:
            into.append(json.loads(sample.payload.to_bytes()))
            got.notify_all()

    session.declare_subscriber("heli/bench/timing", lambda s: on(s, timing))
    session.declare_subscriber("heli/bench/status", lambda s: on(s, status))
    pub = session.declare_publisher("heli/bench/estop")
    messages = bad_messages(alice_key, forger_key, "bench", 3000)
    duration = args.windows + 4  # two windows to settle, two to spare
    proc = subprocess.Popen(
        [sys.executable, "-m", "heli_hil", "--bus", dev.bus, "--controller", "ipd",
         "--config", str(cfg), "--duration", str(duration)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=die_with_parent,
    )  # fmt: skip
    windows: list[tuple[str, dict[str, Any]]] = []
    sent = 0
    try:
        with got:  # settle: two timing windows
            got.wait_for(lambda: len(timing) >= 2, timeout=60)
        for w in range(args.windows):
            phase = "flood" if w % 2 else "quiet"
            with got:
                n = len(timing)
            if phase == "flood":
                sent += flood(pub, messages, args.rate, 1.0)
            with got:
                if not got.wait_for(lambda n=n: len(timing) > n, timeout=10):
                    break
                windows.append((phase, timing[n]))
        out, err = proc.communicate(timeout=duration + 60)
    finally:
        if proc.poll() is None:
            proc.kill()
        session.close()
        dev.stop()
    end = out.strip().splitlines()[0] if out.strip() else err.strip()[-300:]
    refused = next((s["estop"]["refused"] for s in reversed(status) if "estop" in s), {})
    p99 = {ph: [t["compute_p99_us"] for p, t in windows if p == ph] for ph in ("quiet", "flood")}
    q, f = statistics.median(p99["quiet"]), statistics.median(p99["flood"])
    print(f"bench_estop: {sent} bad E-stops in {len(p99['flood'])} flood windows of 1 s")
    print(f"  compute p99 median: quiet {q:.0f} us, flood {f:.0f} us, flood/quiet {f / q:.2f}")
    print(f"  refused by the service: {refused}")
    print(f"  the run: {end}")
    if args.json:
        args.json.write_text(json.dumps({"windows": windows, "refused": refused, "end": end}))
    return 0 if ": SAFE" in end else 1


if __name__ == "__main__":
    sys.exit(main())
