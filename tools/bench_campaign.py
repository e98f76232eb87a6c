"""`python -m heli_hil.tools.bench_campaign --compare REV`: the Monte Carlo campaign's
throughput against another revision's `heli-experiment run` path, in the same run
(docs/benchmarks.md, *Campaigns*).

This tree flies `heli-experiment montecarlo --controller all --reference circle
--draws N` (80 s runs). REV flies `heli-experiment run --controller all --reference
circle,square,harmonic --scenario all` (30 flights), before and after, because this
VM's speed drifts within an hour. Both are timed from the outside, start-up included,
with the same --jobs; the figure is flights per second and the ratio this tree / REV.
With `--campaign`, REV flies the same campaign too, before and after this tree's, and
`campaign_ratio` is REV's campaign time over this tree's (at least 1: no slower).
`--json FILE` keeps every timing.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from heli_hil.commandline import Parser, summary
from heli_hil.tools.bench_service import checkout

BASELINE_FLIGHTS = 30  # 5 controllers x 3 references x 2 scenarios


def timed(cmd: list[str], site: Path | None, cwd: Path) -> float:
    """The wall time of `cmd` (s), with the code at `site` (None: this tree); a command
    that fails ends the benchmark with its error."""
    env = dict(os.environ)
    if site is not None:
        env["PYTHONPATH"] = str(site)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    took = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"bench_campaign: {' '.join(cmd[2:5])} failed: {done.stderr.strip()}")
    return took


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_campaign", description=summary(__doc__))
    p.add_argument("--compare", metavar="REV", help="time REV's run path before and after")
    p.add_argument("--draws", type=int, default=1000, help="this tree's campaign (default 1000)")
    p.add_argument("--jobs", type=int, default=2, help="processes for both (default 2)")
    p.add_argument("--campaign", action="store_true",
                   help="also fly REV's campaign, before and after this tree's")  # fmt: skip
    p.add_argument("--json", type=Path, help="write every timing here")
    args = p.parse_args(argv)
    exp = [sys.executable, "-m", "heli_hil.tools.experiment"]
    jobs = ["--jobs", str(args.jobs)]
    with tempfile.TemporaryDirectory() as tmp_:
        tmp = Path(tmp_)
        site = checkout(args.compare, tmp / "rev") if args.compare else None
        base = [*exp, "run", "--controller", "all", "--reference", "circle,square,harmonic",
                "--scenario", "all", *jobs]  # fmt: skip
        mc = [*exp, "montecarlo", "--controller", "all", "--reference", "circle", "--draws",
              str(args.draws), "--out", str(tmp / "mc"), *jobs]  # fmt: skip
        report: dict[str, Any] = {"draws": args.draws, "jobs": args.jobs, "baseline_s": [],
                                  "rev_campaign_s": []}  # fmt: skip

        def rev_side() -> None:
            if site is None:
                return
            report["baseline_s"].append(timed(base, site, tmp))
            print(f"  {args.compare} run: {report['baseline_s'][-1]:.1f} s", flush=True)
            if args.campaign:
                shutil.rmtree(tmp / "mc", ignore_errors=True)
                report["rev_campaign_s"].append(timed(mc, site, tmp))
                print(f"  {args.compare} montecarlo: {report['rev_campaign_s'][-1]:.1f} s",
                      flush=True)  # fmt: skip

        rev_side()
        shutil.rmtree(tmp / "mc", ignore_errors=True)
        report["campaign_s"] = timed(mc, None, tmp)
        flights = 5 * args.draws
        report["campaign_flights_per_s"] = flights / report["campaign_s"]
        print(f"  this tree montecarlo: {flights} flights in {report['campaign_s']:.1f} s "
              f"({report['campaign_flights_per_s']:.1f}/s)", flush=True)  # fmt: skip
        rev_side()
        if site is not None:
            rate = BASELINE_FLIGHTS / statistics.mean(report["baseline_s"])
            report["baseline_flights_per_s"] = rate
            report["ratio"] = report["campaign_flights_per_s"] / rate
            print(f"== {args.compare} run path {rate:.2f} flights/s; this tree's campaign "
                  f"{report['ratio']:.1f}x that", flush=True)  # fmt: skip
        if report["rev_campaign_s"]:
            ratio = statistics.mean(report["rev_campaign_s"]) / report["campaign_s"]
            report["campaign_ratio"] = ratio
            print(f"== this tree's campaign {ratio:.2f}x as fast as {args.compare}'s "
                  "(at least 1: no slower)", flush=True)  # fmt: skip
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
