"""`heli-collect-mfdc`: record MFDDC training data from the simulated helicopter: the
iPD loop holding a hover point with the eq. (54) probe as behaviour compensator
(Section V-B), written in the format `heli-train-mfdc` reads.

    heli-collect-mfdc --out data.npz [--scenario uncertain] [--duration 20] [--seed 7]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console

from heli_hil.commandline import (
    Parser,
    add_config_argument,
    config_from,
    console_script,
    positive,
    summary,
)
from heli_hil.console import fail
from heli_hil.errors import HeliError
from heli_hil.tools.mfdc_data import collect_simulated, save_training_data

console = Console()


def parser() -> argparse.ArgumentParser:
    p = Parser(prog="heli-collect-mfdc", description=summary(__doc__))
    p.add_argument("--out", type=Path, required=True, help="file to write (.npz or .csv)")
    add_config_argument(p)
    p.add_argument("--scenario", help="plant scenario (default: mfdc.collect.scenario)")
    p.add_argument("--duration", type=positive, help="seconds (default: mfdc.collect.duration_s)")
    p.add_argument("--probe-scale", type=float, help="times eq. (54)")
    p.add_argument("--seed", type=int, help="noise and disturbance seed")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        cfg = config_from(args.config, {
            "mfdc.collect.scenario": args.scenario, "mfdc.collect.duration_s": args.duration,
            "mfdc.collect.probe_scale": args.probe_scale, "mfdc.collect.seed": args.seed,
        })  # fmt: skip
        c = cfg.mfdc.collect
        cfg.scenario(c.scenario)
        cols = collect_simulated(cfg)
        meta = {
            "source": "simulation",
            "scenario": c.scenario,
            "duration_s": c.duration_s,
            "hover_deg": list(c.hover_deg),
            "probe": f"eq. (54) x {c.probe_scale:g}",
            "initial_policy": [list(r) for r in cfg.mfdc.train.initial_policy],
            "seed": c.seed,
            "period_s": cfg.run.period_s,
        }
        save_training_data(args.out, cols, meta)
    except HeliError as exc:
        return fail("heli-collect-mfdc", exc)
    console.print(f"wrote {len(cols['t'])} samples to {args.out}")
    return 0


script = console_script(main, "heli-collect-mfdc")  # [project.scripts]

if __name__ == "__main__":
    script()
