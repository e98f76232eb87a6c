"""`python -m heli_hil.tools.bench_sim`: offline speed of the control core (docs/benchmarks.md).

Reports, as markdown: the wall time of one 80 s closed-loop run per controller (RK4 with
the configured sub-steps), the cost of one controller step and of one plant period in
microseconds, and the MFDDC training time on the paper's 700-interval window.
"""

from __future__ import annotations

import platform
import sys
import time
from collections.abc import Callable, Sequence

from heli_hil.commandline import Parser, summary
from heli_hil.config import load_config
from heli_hil.controllers.registry import CONTROLLER_NAMES, make_controller
from heli_hil.device_sim.plant import Plant
from heli_hil.model import accelerations
from heli_hil.references import make_reference
from heli_hil.tools.mfdc_data import TrainingData, collect_simulated
from heli_hil.tools.mfdc_learn import train
from heli_hil.tools.simulate import simulate


def best_of(repeat: int, fn: Callable[[], object]) -> float:
    """The fastest of `repeat` timed calls, seconds."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: Sequence[str] | None = None) -> int:
    p = Parser(prog="python -m heli_hil.tools.bench_sim", description=summary(__doc__))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--substeps", type=int, default=5)
    args = p.parse_args(argv)
    cfg = load_config(overrides={"run": {"substeps": args.substeps}})
    dt, n = cfg.run.period_s, round(cfg.run.duration_s / cfg.run.period_s)
    ref = make_reference("circle", cfg.references)
    print(
        f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}"
    )
    print(
        f"{cfg.run.duration_s:g} s runs, {n} periods of {dt * 1e3:g} ms, "
        f"{args.substeps} RK4 substeps, circle, uncertain scenario"
    )
    print()
    print("| controller | 80 s run [s] | controller step [us] |")
    print("|---|---|---|")
    for name in CONTROLLER_NAMES:
        run_s = best_of(args.repeat, lambda name=name: simulate(cfg, name, "circle", "uncertain"))
        trace = simulate(cfg, name, "circle", "uncertain")
        ys = list(zip(trace.data["theta"], trace.data["psi"], strict=True))
        us = list(zip(trace.data["u_theta"], trace.data["u_psi"], strict=True))
        refs = [ref.sample(k * dt) for k in range(n + 1)]
        ctrl = make_controller(name, cfg)

        def steps(ctrl=ctrl, ys=ys, us=us, refs=refs) -> None:
            ctrl.reset()
            u = (0.0, 0.0)
            for k in range(len(ys)):
                ctrl.step(k * dt, ys[k], refs[k], u)
                u = us[k]

        step_us = best_of(args.repeat, steps) / len(ys) * 1e6
        print(f"| {name} | {run_s:.3f} | {step_us:.1f} |")
    plant = Plant.from_config(cfg, cfg.scenario("uncertain"))
    plant_us = (
        best_of(
            args.repeat,
            lambda: [plant.advance((12.0, 1.0), dt, args.substeps, (0.1, 0.3)) for _ in range(n)],
        )
        / n
        * 1e6
    )
    p = plant.p
    accel_us = (
        best_of(
            args.repeat, lambda: [accelerations(p, 0.1, 0.2, 0.3, (12.0, 1.0)) for _ in range(n)]
        )
        / n
        * 1e6
    )
    print()
    print(f"plant: {plant_us:.1f} us per {dt * 1e3:g} ms period ({args.substeps} RK4 substeps)")
    print(
        f"eq. (2) through heli_hil.model.accelerations: {accel_us:.2f} us a call, so "
        f"{4 * accel_us * args.substeps:.1f} us per period for the four calls of each RK4 "
        "substep alone (why device_sim.plant inlines it, with the uncertainty)"
    )
    cols = collect_simulated(cfg)
    data = TrainingData.from_columns(cols, {})
    paper = cfg.mfdc.train.model_copy(update={"window_s": (12.0, 15.5)})
    for label, tcfg in (("configured", cfg.mfdc.train), ("paper's", paper)):
        win = data.window(*tcfg.window_s)
        train_s = best_of(args.repeat, lambda tcfg=tcfg: train(data, tcfg))
        _, res = train(data, tcfg)
        print(
            f"MFDDC training, {label} window {list(tcfg.window_s)} s: {len(win.t) - 1} "
            f"intervals, {res.iterations} iterations, {train_s * 1e3:.0f} ms "
            "(including the zero-phase derivative of the whole record)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
