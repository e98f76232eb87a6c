"""Benchmark: the README's main command (`heli-demo`: heli-devsim and heli-hil, 80 s of
iPD-MFDDC on the circle, real time) run N times in a row, in a network namespace of its
own. Prints one row per run: how it ended, J_IAE, stale-sample holds, the oldest sample
flown on, missed cycles; and how many ended SAFE (docs/benchmarks.md). With
`--fake-quanser` the same flight goes through the quanser backend to the FAKE Quanser
board process instead (uncertain plant, default limits; no namespace needed).

    python -m heli_hil.tools.bench_demo [--runs 10] [--duration 80] [--fake-quanser]
"""

from __future__ import annotations

import contextlib
import re
import subprocess
import sys
from collections.abc import Sequence

from heli_hil.commandline import Parser, positive, summary
from heli_hil.tools.devclient import FakeBoardProcess
from heli_hil.tools.netns import network_namespace

FIELDS = {
    "end": r"heli-hil: \S+ on \S+: (\w+)",
    "j_iae_deg": r"J_IAE \(eq\. 63, measured angles\): ([\d.]+) deg",
    "holds": r"stale-sample holds (\d+)",
    "oldest_ms": r"oldest sample flown on: ([\d.]+) ms",
    "missed": r"missed cycles (\d+)",
    "lateness_p99_us": r"wake-up lateness p50/p99/max \d+/(\d+)/",
}


def one_run(cmd: list[str], duration: float, env: dict[str, str] | None) -> dict[str, str]:
    proc = subprocess.run(
        [*cmd, "--duration", str(duration)],
        capture_output=True, text=True, timeout=duration + 120, env=env,
    )  # fmt: skip
    row = {
        k: (m.group(1) if (m := re.search(rx, proc.stdout)) else "-") for k, rx in FIELDS.items()
    }
    fault = re.search(r": FAULT \((.*)\)", proc.stdout)
    row["fault"] = fault.group(1) if fault else ""
    return row


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_demo", description=summary(__doc__))
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--duration", type=positive, default=80.0)
    p.add_argument("--fake-quanser", action="store_true", help="through the fake Quanser board")
    args = p.parse_args(argv)
    with contextlib.ExitStack() as stack:
        if args.fake_quanser:
            board = FakeBoardProcess("q2_usb:bench", "--scenario", "uncertain")
            stack.callback(board.stop)
            cmd = [sys.executable, "-m", "heli_hil", "--backend", "quanser", "--board",
                   board.board, "--controller", "ipd_mfdc", "--no-telemetry"]  # fmt: skip
            env: dict[str, str] | None = board.env
        else:
            if stack.enter_context(network_namespace()) is None:
                print("bench_demo needs root and iproute2 (it makes its own network namespace)")
                return 2
            cmd, env = [sys.executable, "-m", "heli_hil.tools.demo"], None
        print(
            "| run | end | J_IAE, deg | stale-sample holds | oldest sample, ms | missed "
            "cycles | lateness p99, us | fault |\n|---|---|---|---|---|---|---|---|",
            flush=True,
        )
        safe = 0
        for i in range(1, args.runs + 1):
            r = one_run(cmd, args.duration, env)
            safe += r["end"] == "SAFE"
            print(
                f"| {i} | {r['end']} | {r['j_iae_deg']} | {r['holds']} | {r['oldest_ms']} | "
                f"{r['missed']} | {r['lateness_p99_us']} | {r['fault']} |",
                flush=True,
            )
    print(f"{safe} of {args.runs} runs ended SAFE")
    return 0


if __name__ == "__main__":
    sys.exit(main())
