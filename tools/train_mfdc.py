"""`heli-train-mfdc`: learn the iPD-MFDDC compensator from a training-data file by
off-policy integral RL (eqs. 35-42) and write a weights file that `ipd_mfdc` loads.

    heli-train-mfdc --data data.npz --out weights.yaml [--window 12 15.5] [--tolerance 1e-8]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from rich.console import Console

from controllers.weights import Weights, save_weights
from heli_hil.config import ConfigError, MfdcTrainConfig, load_config
from heli_hil.console import fail
from tools.irl import Basis, IterationReport, TrainingError, TrainingResult, policy_iteration
from tools.mfdc_data import STATE_COLUMNS, DataError, TrainingData, load_training_data

console = Console()


def basis_of(tcfg: MfdcTrainConfig) -> tuple[list[int], Basis]:
    """The columns of the error state the training uses (those named in either basis),
    and the bases as indices into those columns."""
    named = set(tcfg.value_states) | set(tcfg.policy_states)
    cols = [i for i, s in enumerate(STATE_COLUMNS) if s in named]
    pos = {STATE_COLUMNS[c]: i for i, c in enumerate(cols)}
    basis = Basis(
        tuple(pos[s] for s in tcfg.value_states), tuple(pos[s] for s in tcfg.policy_states)
    )
    return cols, basis


def train(
    data: TrainingData,
    tcfg: MfdcTrainConfig,
    report: Callable[[IterationReport], None] | None = None,
) -> tuple[Weights, TrainingResult]:
    """Policy iteration on the configured window; weights as 2 rows over STATE_COLUMNS."""
    if tcfg.derivative == "zero_phase":
        data = data.zero_phase(tcfg.derivative_cutoff_hz)
    win = data.window(*tcfg.window_s)
    cols, basis = basis_of(tcfg)
    policy_cols = [cols[i] for i in basis.policy_states]
    w0 = np.array(tcfg.initial_policy).T[policy_cols]  # (K_u, m)
    res = policy_iteration(
        win.x[:, cols], win.u_behaviour, data.dt, basis,
        np.diag(np.asarray(tcfg.q)[cols]), np.diag(tcfg.r), w0,
        tolerance=tcfg.tolerance, max_iterations=tcfg.max_iterations,
        max_condition=tcfg.max_condition, report=report,
    )  # fmt: skip
    full = np.zeros((2, len(STATE_COLUMNS)))
    full[:, policy_cols] = res.w_u.T
    return (tuple(full[0]), tuple(full[1])), res


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="heli-train-mfdc", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="training data (.npz or .csv)")
    p.add_argument("--out", type=Path, required=True, help="weights file to write (.yaml)")
    p.add_argument("--config", type=Path, help="YAML merged over configs/default.yaml")
    p.add_argument("--window", type=float, nargs=2, metavar=("START", "END"), help="seconds")
    p.add_argument("--tolerance", type=float, help="stop when ||W_k+1 - W_k|| <= this")
    p.add_argument("--q", type=float, nargs=6, help="diagonal of Q over the error states")
    p.add_argument("--r", type=float, nargs=2, help="diagonal of R")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    overrides = {
        k: v
        for k, v in (
            ("window_s", args.window), ("tolerance", args.tolerance), ("q", args.q), ("r", args.r)
        )
        if v is not None
    }  # fmt: skip
    try:
        if args.out.suffix not in (".yaml", ".yml"):
            raise ConfigError(f"--out {args.out}: weights are written as .yaml")
        cfg = load_config(args.config, {"mfdc": {"train": overrides}} if overrides else None)
        tcfg = cfg.mfdc.train
        data = load_training_data(args.data)
        console.print(
            f"{args.data}: {len(data.t)} samples at {data.dt * 1e3:g} ms; window "
            f"[{tcfg.window_s[0]:g}, {tcfg.window_s[1]:g}] s"
        )

        def show(it: IterationReport) -> None:
            console.print(
                f"  iteration {it.iteration:3d}: rank(P) {it.rank}/{it.unknowns}, "
                f"cond {it.condition:.3g}, ||dW|| {it.change:.3g}"
            )

        t0 = time.perf_counter()
        weights, res = train(data, tcfg, show)
        elapsed = time.perf_counter() - t0
    except (ConfigError, DataError, TrainingError) as exc:
        return fail("heli-train-mfdc", exc)
    status = "converged" if res.converged else "did NOT converge"
    console.print(f"{status} after {res.iterations} iterations in {elapsed * 1e3:.0f} ms")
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
    }
    save_weights(args.out, weights, provenance)
    for name, row in zip(("pitch", "yaw"), weights, strict=True):
        console.print(f"  w_u {name}: " + ", ".join(f"{v:+.4f}" for v in row))
    console.print(f"wrote {args.out}")
    return 0 if res.converged else 1


if __name__ == "__main__":
    sys.exit(main())
