"""`heli-train-mfdc`: learn the iPD-MFDDC compensator from a training-data file by
off-policy integral RL (eqs. 35-42) and write a weights file that `ipd_mfdc` loads,
only if data and weights pass the checks of docs/mfdc.md (else exit 2, nothing written).

    heli-train-mfdc --data data.csv --out weights.yaml [--window 12 15.5] [--tolerance 1e-8]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console

from heli_hil.commandline import Parser, add_config_argument, config_from, console_script, summary
from heli_hil.config import ConfigError
from heli_hil.console import fail
from heli_hil.controllers.weights import save_weights
from heli_hil.errors import HeliError
from heli_hil.tools.irl import IterationReport
from heli_hil.tools.mfdc_data import load_training_data
from heli_hil.tools.mfdc_learn import learn

console = Console(soft_wrap=True)  # a log of lines: none broken mid-sentence


def parser() -> argparse.ArgumentParser:
    p = Parser(prog="heli-train-mfdc", description=summary(__doc__))
    p.add_argument(
        "--data", type=Path, required=True,
        help="training data: heli-hil --probe --log FILE.csv, heli-collect-mfdc .npz/.csv, "
        "or a heli-telemetry .mcap recording",
    )  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="weights file to write (.yaml)")
    add_config_argument(p)
    p.add_argument("--window", type=float, nargs=2, metavar=("START", "END"), help="seconds")
    p.add_argument("--tolerance", type=float, help="stop when ||W_k+1 - W_k|| <= this")
    p.add_argument("--q", type=float, nargs=6, help="diagonal of Q over the error states")
    p.add_argument("--r", type=float, nargs=2, help="diagonal of R")
    return p


def writable(path: Path) -> None:
    """ConfigError now, before the training, where `path` cannot be written (a folder
    that is not there, no permission); nothing of it is left."""
    existed = path.exists()
    try:
        with path.open("a"):
            pass
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot write ({exc.strerror or exc})") from None
    if not existed:
        path.unlink()


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        if args.out.suffix not in (".yaml", ".yml"):
            raise ConfigError(f"--out {args.out}: weights are written as .yaml")
        writable(args.out)
        cfg = config_from(args.config, {
            "mfdc.train.window_s": args.window, "mfdc.train.tolerance": args.tolerance,
            "mfdc.train.q": args.q, "mfdc.train.r": args.r,
        })  # fmt: skip
        tcfg = cfg.mfdc.train
        data = load_training_data(args.data)
        console.print(
            f"{args.data}: {len(data.t)} samples at {data.dt * 1e3:g} ms; window "
            f"[{tcfg.window_s[0]:g}, {tcfg.window_s[1]:g}] s"
        )
        for a, b in data.gaps:
            lost = round((b - a) / data.dt) - 1
            console.print(f"  gap: {lost} sample(s) lost after t = {a:.3f} s")

        def show(it: IterationReport) -> None:
            console.print(
                f"  iteration {it.iteration:3d}: rank(P) {it.rank}/{it.unknowns}, "
                f"cond {it.condition:.3g}, ||dW|| {it.change:.3g}"
            )

        t0 = time.perf_counter()
        vetted = learn(data, cfg, show)
        elapsed = time.perf_counter() - t0
    except HeliError as exc:
        return fail("heli-train-mfdc", exc)
    weights, res, fig = vetted.weights, vetted.result, vetted.figures
    console.print(
        f"converged after {res.iterations} iterations in {elapsed * 1e3:.0f} ms; checks passed: "
        f"exploration {fig['exploration_pitch']:.2f}/{fig['exploration_yaw']:.2f}, damping "
        f"{fig['min_damping']:.2f}, held-out residual {fig['holdout_residual']:.3f} "
        f"(training window {fig['window_residual']:.3f})"
    )
    provenance = {
        "data": str(args.data),
        "data_meta": data.meta,
        "window_s": list(tcfg.window_s),
        "q": list(tcfg.q),
        "r": list(tcfg.r),
        "value_states": list(tcfg.value_states),
        "policy_states": list(tcfg.policy_states),
        "derivative": tcfg.derivative,
        "derivative_cutoff_hz": tcfg.derivative_cutoff_hz,
        "initial_policy": [list(r) for r in tcfg.initial_policy],
        "tolerance": tcfg.tolerance,
        "iterations": res.iterations,
        "converged": res.converged,
        "final_condition": res.history[-1].condition,
        "gaps": [list(g) for g in data.gaps],
        "checks": fig,
    }
    try:
        save_weights(args.out, weights, provenance)
    except OSError as exc:
        return fail("heli-train-mfdc", ConfigError(f"--out {args.out}: cannot write ({exc})"))
    for name, row in zip(("pitch", "yaw"), weights, strict=True):
        console.print(f"  w_u {name}: " + ", ".join(f"{v:+.4f}" for v in row))
    console.print(f"wrote {args.out}")
    return 0


script = console_script(main, "heli-train-mfdc")  # [project.scripts]

if __name__ == "__main__":
    script()
