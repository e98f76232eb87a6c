"""`python -m heli_hil.tools.mfdc_study`: what each choice of the MFDDC training recipe does.

Each variant changes one thing of the configured recipe (`mfdc` in the config), or
reproduces the paper as written; for several seeds it collects data in simulation,
trains, and flies iPD-MFDDC on circle, square and harmonic in the uncertain scenario.
Prints a markdown table of the J_IAE change against iPD (docs/mfdc.md).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from multiprocessing import get_context
from typing import Any

import numpy as np

from heli_hil.commandline import Parser, summary
from heli_hil.config import Config, load_config
from heli_hil.controllers.ipd_mfdc import IPDMFDC
from heli_hil.tools.irl import TrainingError
from heli_hil.tools.mfdc_data import DataError, TrainingData, collect_simulated
from heli_hil.tools.mfdc_learn import train
from heli_hil.tools.simulate import simulate
from heli_hil.units import rad2deg

REFS = ("circle", "square", "harmonic")
ALL6 = ["e_theta", "e_psi", "de_theta", "de_psi", "int_e_theta", "int_e_psi"]
VARIANTS: dict[str, dict[str, Any]] = {
    "recipe (configured)": {},
    "paper as written": {
        "collect": {"probe_scale": 1.0},
        "train": {
            "value_states": ALL6[:4],
            "policy_states": ALL6,
            "derivative": "recorded",
            "q": [100.0, 100.0, 1.0, 1.0, 10.0, 10.0],
        },
    },
    "recorded (online) e' instead of zero-phase": {"train": {"derivative": "recorded"}},
    "integrals in phi_V and phi_u": {
        "train": {"value_states": ALL6, "policy_states": ALL6},
        "collect": {},
        "initial_policy": True,
    },
    "probe x 0.02": {"collect": {"probe_scale": 0.02}},
    "probe x 1 (eq. 54 as printed)": {"collect": {"probe_scale": 1.0}},
    "Q weight on e' 1 instead of 10": {"train": {"q": [100.0, 100.0, 1.0, 1.0, 10.0, 10.0]}},
    "zero-phase cutoff 20 Hz": {"train": {"derivative_cutoff_hz": 20.0}},
    "window [12, 15.5] s (paper)": {"train": {"window_s": [12.0, 15.5]}},
    "window [12, 15.5] s, probe x 0.08": {
        "train": {"window_s": [12.0, 15.5]},
        "collect": {"probe_scale": 0.08},
    },
}
UNSTABLE_DEG = 10.0  # a J_IAE this large means the helicopter left the trajectory
INTEGRAL_W0 = [[0.0, 0.0, 0.0, 0.0, -0.02, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, -0.02]]


def _variant_config(name: str) -> Config:
    v = VARIANTS[name]
    train_over = dict(v.get("train", {}))
    if v.get("initial_policy"):
        train_over["initial_policy"] = INTEGRAL_W0
    return load_config(overrides={"mfdc": {"collect": v.get("collect", {}), "train": train_over}})


def jiae(cfg: Config, controller: Any, ref: str) -> float:
    return rad2deg(simulate(cfg, controller, ref, "uncertain").j_iae())


def evaluate(job: tuple[str, int]) -> tuple[str, int, list[float] | str]:
    """Collect, train and fly one variant with one seed: J_IAE per reference, or why not."""
    name, seed = job
    cfg = _variant_config(name)
    cols = collect_simulated(cfg, seed)
    try:
        weights, _ = train(TrainingData.from_columns(cols, {}), cfg.mfdc.train)
    except (TrainingError, DataError) as exc:
        return name, seed, f"refused: {exc}"
    ctrl = IPDMFDC(cfg.controllers.ipd, weights, cfg.derivative_filter, cfg.run.period_s)
    out = []
    for ref in REFS:
        ctrl.reset()
        out.append(jiae(cfg, ctrl, ref))
    return name, seed, out


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.mfdc_study", description=summary(__doc__))
    p.add_argument("--seeds", type=int, nargs="+", default=[7, 8, 9])
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    cfg = load_config()
    ipd = np.array([jiae(cfg, "ipd", r) for r in REFS])
    jobs = [(name, s) for name in VARIANTS for s in args.seeds]
    with get_context("fork").Pool(args.jobs) as pool:
        results = pool.map(evaluate, jobs)
    print(
        "iPD J_IAE [deg], uncertain: "
        + ", ".join(f"{r} {v:.3f}" for r, v in zip(REFS, ipd, strict=True))
    )
    print()
    print(
        "| variant | seeds improving all three "
        "| J_IAE change vs iPD, worst seed (circle / square / harmonic) |"
    )
    print("|---|---|---|")
    for name in VARIANTS:
        rows = [r for n, _, r in results if n == name]
        ok = [np.array(r) for r in rows if not isinstance(r, str)]
        better = [100.0 * (ipd - j) / ipd for j in ok]
        n_good = sum(bool(np.all(b > 0)) for b in better)
        refused = len(rows) - len(ok)
        if better:
            worst = np.min(np.array(better), axis=0)
            flown = np.max(np.array(ok), axis=0)
            cells = " / ".join(
                "unstable" if j > UNSTABLE_DEG else f"{v:+.1f} %"
                for v, j in zip(worst, flown, strict=True)
            )
        else:
            cells = "-"
        note = f" ({refused} refused)" if refused else ""
        print(f"| {name} | {n_good} of {len(rows)}{note} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
