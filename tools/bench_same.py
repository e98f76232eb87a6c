"""`python -m heli_hil.tools.bench_same --compare REV`: that this tree flies the same
numbers as git revision REV, in one run (docs/benchmarks.md, *Same numbers*).

Both trees run each case below with the same interpreter and dependencies (REV's code
on PYTHONPATH, as bench_service lays it out), and every file a case writes is compared
byte for byte: the offline flights of all five controllers on every reference in both
scenarios (from the reference and from rest), the preflight's verdicts, a 30-draw
Monte Carlo campaign with and without the health checks, and two draws of the fault
campaign. Exit 0 only when every file is the same; each differing file is named with
its first differing line.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from heli_hil.commandline import Parser, summary
from heli_hil.tools.bench_service import checkout

ALL = ["--controller", "all"]
CASES: dict[str, list[str]] = {  # heli-experiment's arguments; each writes into --out
    "run": ["run", *ALL, "--reference", "all", "--scenario", "all"],
    "run-rest": ["run", *ALL, "--reference", "all", "--scenario", "all", "--start", "rest"],
    "montecarlo": ["montecarlo", *ALL, "--draws", "30", "--batch", "15"],
    "healthy": ["montecarlo", *ALL, "--draws", "30", "--batch", "15", "--healthy"],
    "faults": ["montecarlo", *ALL, "--faults", "--draws", "2"],
}
COMPARED = (".csv",)  # the data; figures and reports carry timings and paths


def fly(case: list[str], out: Path, site: Path | None, jobs: int) -> float:
    """Run one case into `out` (s of wall time); `site` is REV's code (None: this tree)."""
    env = dict(os.environ)
    if site is not None:
        env["PYTHONPATH"] = str(site)
    cmd = [sys.executable, "-m", "heli_hil.tools.experiment", *case, "--out", str(out),
           "--jobs", str(jobs)]  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode not in (0, 1):  # 1: a campaign's false alarm, still its data
        raise SystemExit(f"bench_same: {' '.join(case)} failed: {done.stderr.strip()[-400:]}")
    return time.perf_counter() - t0


def differences(a: Path, b: Path) -> list[str]:
    """One line per data file of `a` that `b` lacks or has otherwise."""
    out = []
    for f in sorted(p for p in a.rglob("*") if p.suffix in COMPARED):
        g = b / f.relative_to(a)
        if not g.exists():
            out.append(f"{f.relative_to(a)}: only in one tree")
            continue
        x, y = f.read_text().splitlines(), g.read_text().splitlines()
        if x != y:
            i = next(
                (i for i, (p, q) in enumerate(zip(x, y, strict=False)) if p != q),
                min(len(x), len(y)),
            )
            out.append(f"{f.relative_to(a)}: line {i + 1} differs ({len(x)} vs {len(y)} lines)")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_same", description=summary(__doc__))
    p.add_argument("--compare", metavar="REV", required=True, help="the revision to match")
    p.add_argument("--jobs", type=int, default=2, help="processes for both (default 2)")
    p.add_argument("--case", action="append", choices=sorted(CASES), help="only these cases")
    args = p.parse_args(argv)
    bad = 0
    with tempfile.TemporaryDirectory() as tmp_:
        tmp = Path(tmp_)
        site = checkout(args.compare, tmp / "rev")
        for name in args.case or CASES:
            rev = fly(CASES[name], tmp / name / "rev", site, args.jobs)
            here = fly(CASES[name], tmp / name / "here", None, args.jobs)
            diff = differences(tmp / name / "rev", tmp / name / "here")
            files = sum(1 for f in (tmp / name / "rev").rglob("*") if f.suffix in COMPARED)
            verdict = "same" if not diff else f"DIFFERENT in {len(diff)} file(s)"
            print(f"{name}: {files} file(s) {verdict} ({args.compare} {rev:.0f} s, "
                  f"this tree {here:.0f} s)", flush=True)  # fmt: skip
            for line in diff:
                print(f"  {line}")
            bad += bool(diff) or files == 0
    print("== every case flies the same numbers" if not bad else f"== {bad} case(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
