"""`heli-experiment`: the paper's experiments in simulation, without a bus.

heli-experiment run --controller ipd --reference circle --scenario uncertain --out DIR
heli-experiment paper --out DIR
heli-experiment preflight --controller ./my_ctrl.py:MyPD
heli-experiment montecarlo --controller all --reference circle --draws 100 --out DIR
heli-experiment excite --bus udp_multicast --lockstep --out DIR
heli-experiment identify DIR/excite.csv --out DIR
heli-experiment tune --controller ipd --objective p95 --draws 100 --trials 30 --out DIR
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rich.console import Console
from rich.markup import escape  # a unit in brackets, [deg], is not a style
from rich.progress import Progress
from rich.table import Table

from heli_hil.commandline import (
    Parser,
    add_config_argument,
    config_from,
    console_script,
    existing_file,
    path_flag,
    positive,
    summary,
)
from heli_hil.config import Config, ConfigError
from heli_hil.console import fail, output_dir
from heli_hil.contract import ControllerFault, interrupt
from heli_hil.controllers.registry import (
    CONTROLLER_NAMES,
    SPEC_HELP,
    controller_class,
    make_controller,
)
from heli_hil.errors import EXIT_REFUSED, HeliError
from heli_hil.references import REFERENCE_NAMES, TRACKING, reference_of
from heli_hil.safety import State
from heli_hil.tools import figures, report
from heli_hil.tools.simulate import SimResult, check_flights, simulate

if TYPE_CHECKING:
    from heli_hil.tools.montecarlo import Campaign

console = Console()
STARTS = ("reference", "rest")
OFFLINE = ("run", "paper", "preflight", "montecarlo", "tune")  # fly run.duration_s offline


@dataclass(frozen=True)
class RunSpec:
    """One simulated run: what flies, on what, in which plant, with which noise seed,
    started at rest on the stop or on the reference (experiment.start)."""

    controller: str
    reference: str
    scenario: str
    seed: int
    start: str


def _names(text: str, known: Sequence[str], what: str) -> list[str]:
    """The comma-separated names of `text`, `all` standing for every known one; a
    controller may be any --controller spec (docs/controllers.md)."""
    out: list[str] = []
    for name in text.split(","):
        name = name.strip()
        if name == "all":
            out += [k for k in known if k not in out]
            continue
        if what == "controller":
            controller_class(name)  # a spec that names nothing ends here, before any run
        elif name not in known:
            raise ConfigError(f"unknown {what} '{name}' (choose from {', '.join(known)}, all)")
        out.append(name)
    return out


@dataclass(frozen=True)
class Faulted:
    """A run whose controller broke its contract (heli_hil.contract): it flew no further."""

    spec: RunSpec
    fault: str

    def line(self) -> str:
        """The one line that reports it."""
        s = self.spec
        return f"FAULT: {s.controller} on {s.reference}, {s.scenario} scenario: {self.fault}"


class _Worker:
    def __init__(self, cfg: Config):
        self.cfg = cfg

    def __call__(self, spec: RunSpec) -> SimResult | Faulted:
        on_ref = spec.start == "reference" and spec.reference in TRACKING
        try:
            return simulate(
                self.cfg, spec.controller, reference_of(self.cfg, spec.reference),
                spec.scenario, seed=spec.seed,
                settle_s=self.cfg.experiment.settle_s if on_ref else 0.0,
            )  # fmt: skip
        except ControllerFault as exc:
            return Faulted(spec, str(exc))


class FlightsLost(HeliError):
    """A worker process died during the flights (a controller that ended it, os._exit)."""


def run_all(cfg: Config, specs: list[RunSpec], jobs: int) -> list[SimResult | Faulted]:
    """Run every spec, `jobs` at a time, with a progress bar; results in spec order, a
    run whose controller faulted as Faulted. A process pool that loses a worker says so
    (FlightsLost) instead of waiting for it for ever, as multiprocessing.Pool does."""
    worker = _Worker(cfg)
    results: dict[RunSpec, SimResult | Faulted] = {}
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task(f"simulating {len(specs)} run(s)", total=len(specs))
        if jobs <= 1 or len(specs) == 1:
            for spec in specs:
                results[spec] = worker(spec)
                bar.advance(task)
        else:
            pool = ProcessPoolExecutor(min(jobs, len(specs)), mp_context=get_context("fork"))
            try:
                for spec, res in zip(specs, pool.map(worker, specs), strict=True):
                    results[spec] = res
                    bar.advance(task)
            except BrokenProcessPool:
                raise FlightsLost(
                    "a worker process died during the flights (a controller that ends its "
                    "process, os._exit?)"
                ) from None
            finally:
                pool.shutdown(cancel_futures=True)  # its threads joined: none left at exit
    return [results[s] for s in specs]


def flown(runs: list[SimResult | Faulted]) -> list[SimResult]:
    """The runs that flew to the end; each faulted one reported in one line."""
    for r in runs:
        if isinstance(r, Faulted):
            console.print(r.line(), soft_wrap=True, highlight=False, markup=False)
    return [r for r in runs if isinstance(r, SimResult)]


def print_table(title: str, table: dict[str, dict[str, float]]) -> None:
    t = Table(title=title)
    t.add_column("controller")
    refs = list(table)
    for ref in refs:
        t.add_column(escape(f"{ref} J_IAE [deg]"), justify="right")
    ctrls = list(dict.fromkeys(c for ref in refs for c in table[ref]))
    for c in ctrls:
        t.add_row(figures.label(c), *(f"{table[r][c]:.3f}" if c in table[r] else "-" for r in refs))
    console.print(t)


def cmd_run(args: argparse.Namespace, cfg: Config) -> int:
    ctrls = _names(args.controller, CONTROLLER_NAMES, "controller")
    refs = _names(args.reference, REFERENCE_NAMES, "reference")
    scens = _names(args.scenario, sorted(cfg.scenarios), "scenario")
    if args.out:  # before any run: a folder that cannot be written loses nothing
        output_dir(args.out)
    e = cfg.experiment
    specs = [RunSpec(c, r, s, cfg.run.seed, e.start) for s in scens for r in refs for c in ctrls]
    t0 = time.perf_counter()
    every = run_all(cfg, specs, args.jobs)
    elapsed = time.perf_counter() - t0
    how = f"started {start_text(cfg, e.start)}, {e.direction}, seed {cfg.run.seed}"
    runs = flown(every)
    for s in scens:
        table = report.jiae_table([r for r in runs if r.scenario == s])
        print_table(f"{s} scenario ({how})", table)
    if args.out:
        for r in runs:
            r.save_csv(args.out / f"{r.scenario}_{r.reference}_{r.controller}.csv")
        for s in scens:
            for ref in refs:
                group = [r for r in runs if r.scenario == s and r.reference == ref]
                if group:  # not where every controller faulted
                    figures.tracking_figure(group, args.out / f"{s}_{ref}_tracking.png")
                    figures.voltage_figure(group, args.out / f"{s}_{ref}_voltages.png")
        console.print(f"wrote {len(runs)} CSV file(s) and figures to {args.out}")
    faulted = len(every) - len(runs)
    ended = f", {faulted} FAULT" if faulted else ""
    console.print(f"{len(every)} run(s) in {elapsed:.1f} s{ended}")
    return 1 if faulted else 0


def start_text(cfg: Config, start: str) -> str:
    if start == "rest":
        return "at rest on the stop"
    return f"on the reference after {cfg.experiment.settle_s:g} s unscored"


def cmd_paper(args: argparse.Namespace, cfg: Config) -> int:
    """The paper's comparison, its claims over speed and plants, its figures
    (tools.paper_report, docs/paper.md)."""
    from heli_hil.tools.paper_report import cmd_paper as paper

    return paper(args, cfg)


COMMON_DEFAULTS = {"config": None, "jobs": 2, "weights": None, "duration": None,
                   "start": None, "direction": None}  # fmt: skip


def common_options() -> argparse.ArgumentParser:
    """The options every subcommand takes, before or after its name (defaults filled
    in by `parse`, so a value given after the subcommand is not overwritten)."""
    c = Parser(add_help=False, argument_default=argparse.SUPPRESS)
    add_config_argument(c)
    c.add_argument("--jobs", type=int, help="runs in parallel (default 2)")
    c.add_argument("--weights", type=existing_file, help="compensator weights file for ipd_mfdc")
    c.add_argument("--duration", type=positive, help="seconds per run (default: run.duration_s)")
    c.add_argument(
        "--start", choices=STARTS,
        help="runs start on the reference or at rest on the stop (default: experiment.start)",
    )  # fmt: skip
    c.add_argument(
        "--direction", choices=("forward", "reverse"),
        help="traversal of circle, square, harmonic (default: experiment.direction)",
    )  # fmt: skip
    return c


def parser() -> argparse.ArgumentParser:
    common = common_options()
    p = Parser(prog="heli-experiment", description=summary(__doc__), parents=[common])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser(
        "run",
        help="run controllers on references and print J_IAE",
        description="Run controllers on references in simulation and print their J_IAE (eq. 63).",
        parents=[common],
    )
    r.add_argument(
        "--controller",
        default="ipd",
        help=f"{', '.join(CONTROLLER_NAMES)}, a list, or all; {SPEC_HELP}",
    )
    r.add_argument(
        "--reference", default="circle", help=f"{', '.join(REFERENCE_NAMES)}, a list, or all"
    )
    r.add_argument("--scenario", default="uncertain", help="nominal, uncertain, a list, or all")
    r.add_argument("--out", type=Path, help="folder for CSV time series and figures")
    pp = sub.add_parser(
        "paper",
        help="the paper's whole comparison, with a markdown report",
        description="The paper's whole comparison in simulation, with a markdown report.",
        parents=[common],
    )
    pp.add_argument("--out", type=Path, required=True, help="folder for the report")
    pp.add_argument(
        "--controller", default="all",
        help="all (the paper's five, the default) or a list of --controller specs, e.g. "
        "all,./my_ctrl.py:MyPD",
    )  # fmt: skip
    f = sub.add_parser(
        "faults", help="inject every device fault during a HIL flight and tabulate detection",
        description="Inject every device fault during a HIL flight and tabulate its detection.",
        parents=[common],
    )  # fmt: skip
    f.add_argument(
        "--controller", default="ipd_mfdc", help=f"{', '.join(CONTROLLER_NAMES)}; {SPEC_HELP}"
    )
    f.add_argument("--reference", default="circle", help=", ".join(REFERENCE_NAMES))
    f.add_argument("--scenario", default="uncertain", help="the simulated plant's scenario")
    f.add_argument("--at", type=float, default=5.0, help="fault onset, s into the flight")
    f.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    f.add_argument("--only", action="append", help="faults whose label starts with this")
    f.add_argument(
        "--fault", action="append", metavar="SPEC",
        help="fly this fault instead of the matrix, as heli-devsim fault takes it "
        "('encoder.pitch drift counts_per_s=50' or JSON); repeat for more",
    )  # fmt: skip
    f.add_argument(
        "--healthy", action="store_true",
        help="no fault: fly every controller on circle, square, harmonic in both scenarios "
        "(80 s each) and report any check that trips",
    )  # fmt: skip
    f.add_argument("--out", type=Path, help="write the table here (markdown)")
    mc = sub.add_parser(
        "montecarlo", help="every controller on the same random plants: J_IAE's distribution",
        description="A Monte Carlo campaign over the plant's uncertainty (montecarlo.uncertainty "
        "of the config, docs/campaigns.md): every controller flies the same draws offline, "
        "--batch of them at once, through the contract and the clamps (and with --healthy "
        "every health check); rows to DIR/draws.csv as they are flown, then DIR/summary.md "
        "and figures.",
        parents=[common],
    )  # fmt: skip
    mc.add_argument(
        "--controller", default="all", help=f"all (the paper's five), a list; {SPEC_HELP}"
    )
    mc.add_argument("--reference", default="circle", help=", ".join(REFERENCE_NAMES))
    mc.add_argument("--draws", type=int, default=100, help="plants to draw (default 100)")
    mc.add_argument("--seed", type=int, default=1, help="the campaign's seed (default 1)")
    mc.add_argument(
        "--point", help="fly one named scenario (nominal, uncertain: Section V-C) instead of draws"
    )
    mc.add_argument("--out", type=Path, required=True, help="folder for draws.csv and summary.md")
    mc.add_argument(
        "--healthy", action="store_true",
        help="fly every health check too (no fault is injected) and report their false "
        "alarms; exit 1 if there is one",
    )  # fmt: skip
    mc.add_argument(
        "--resume", action="store_true", help="continue the campaign in --out: fly what is missing"
    )
    mc.add_argument(
        "--faults", action="store_true",
        help="inject every encoder and amplifier fault of docs/faults.md at a random time "
        "into every draw (the service's loop over the sim backend, lockstep): detection "
        "times per check, into DIR/faults.md",
    )  # fmt: skip
    mc.add_argument(
        "--engine", choices=("local", "ray"), default="local",
        help="local: a process pool of --jobs (default); ray: the tasks of a Ray cluster",
    )  # fmt: skip
    mc.add_argument("--ray-address", help="the Ray cluster's HOST:PORT (with --engine ray)")
    mc.add_argument(
        "--batch", type=int, default=BATCH,
        help=f"draws a task flies at once (default {BATCH}): the rows are the same for any",
    )  # fmt: skip
    pf = sub.add_parser(
        "preflight", help="check a controller offline before it goes near hardware",
        description="Fly a controller offline on every reference in both scenarios through "
        "the contract, the clamps and the health checks, and check it (docs/controllers.md). "
        "Exit 0 only when every check passes.",
        parents=[common],
    )  # fmt: skip
    pf.add_argument(
        "--controller", required=True, help=f"{', '.join(CONTROLLER_NAMES)}; {SPEC_HELP}"
    )
    ex = sub.add_parser(
        "excite", help="a safe excitation flight for identify (any backend, or offline)",
        description="Fly the excitation of the config's excite section (a multisine on the "
        "reference, a random telegraph added to the command) through the clamps and the "
        "supervision: on a backend as heli-hil does (--bus, --backend sim|quanser, "
        "--lockstep), or --backend offline; the log goes to DIR/excite.csv "
        "(docs/identify-and-tune.md).",
        parents=[common],
    )  # fmt: skip
    ex.add_argument("--out", type=Path, required=True, help="folder for excite.csv and its config")
    ex.add_argument("--backend", help="can (with --bus), sim, quanser, or offline (no rig)")
    ex.add_argument("--bus", help="the can backend's bus, as heli-hil takes it")
    ex.add_argument("--board", help="the quanser backend's board, TYPE:ID")
    ex.add_argument("--lockstep", action="store_true", help="device in lockstep: no deadlines")
    ex.add_argument(
        "--scenario",
        help="the plant of --backend offline only (default nominal; a rig's backend flies "
        "the device's plant: heli-devsim --scenario)",
    )  # fmt: skip
    ex.add_argument("--seed", type=int, help="the excitation's seed (default: excite.seed)")
    ex.add_argument("--no-telemetry", action="store_true", help="do not open a Zenoh session")
    idf = sub.add_parser(
        "identify", help="fit eq. (2)'s terms to a flight log or MCAP recording",
        description="Fit eq. (2)'s identifiable combinations to a recording by two-stage "
        "least squares (instruments: the excitation's reference and telegraph), with "
        "bootstrap intervals, a held-out validation and a plot; write a plant config "
        "(docs/identify-and-tune.md).",
        parents=[common],
    )  # fmt: skip
    idf.add_argument("recording", type=Path, help="a HIL log (.csv) or an MCAP recording")
    idf.add_argument("--out", type=Path, required=True, help="folder for plant.yaml, report, plot")
    idf.add_argument("--mass", type=positive, help="the weighed mass, kg (default: rig.params)")
    idf.add_argument(
        "--intervals", action="store_true",
        help="montecarlo.uncertainty of plant.yaml draws uniformly within the intervals found",
    )  # fmt: skip
    idf.add_argument("--truth", help="a scenario whose plant is known: its terms beside the fit")
    tu = sub.add_parser(
        "tune", help="search a controller's tunables for robustness over Monte Carlo draws",
        description="Search the controller's declared tunables with Optuna for the objective "
        "of J_IAE over --draws plants of montecarlo.uncertainty, validate on fresh draws, "
        "write DIR/tuned.yaml and DIR/tune.md, and fly the tuned controller in lockstep "
        "through the service (docs/identify-and-tune.md).",
        parents=[common],
    )  # fmt: skip
    tu.add_argument(
        "--controller", required=True, help=f"{', '.join(CONTROLLER_NAMES)}; {SPEC_HELP}"
    )
    tu.add_argument("--objective", choices=("median", "p95", "cvar95"), default="p95")
    tu.add_argument("--draws", type=int, default=100, help="plants each trial flies (default 100)")
    tu.add_argument("--trials", type=int, default=30, help="trials of the search (default 30)")
    tu.add_argument("--seed", type=int, default=1, help="the tuning draws' campaign seed")
    tu.add_argument("--reference", default="circle", help=", ".join(REFERENCE_NAMES))
    tu.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe")
    tu.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local: Optuna in this process, a trial's draws on --jobs processes; ray: "
        "Ray Tune's Optuna search, --jobs trials at once on a Ray of this machine's, or on "
        "the cluster at --ray-address",
    )
    tu.add_argument("--ray-address", help="a Ray cluster's HOST:PORT (with --engine ray)")
    tu.add_argument("--resume", action="store_true", help="continue the search in --out")
    tu.add_argument("--out", type=Path, required=True, help="folder for the study and report")
    return p


BATCH = 500  # draws a Monte Carlo task flies at once (docs/campaigns.md, *Batches*)


def cmd_montecarlo(args: argparse.Namespace, cfg: Config) -> int:
    from heli_hil.tools import fault_draws as fd
    from heli_hil.tools import montecarlo as mc
    from heli_hil.tools.uncertainty import check_delays

    if args.reference not in REFERENCE_NAMES:
        raise ConfigError(f"unknown reference '{args.reference}' (choose from "
                          f"{', '.join(REFERENCE_NAMES)})")  # fmt: skip
    if args.point is not None:
        cfg.scenario(args.point)  # an unknown name ends here
    if args.batch < 1:
        raise ConfigError("--batch must be at least 1")
    c = mc.campaign(_names(args.controller, CONTROLLER_NAMES, "controller"), args.reference,
                    args.seed, args.draws, args.point, args.faults, args.healthy)  # fmt: skip
    mc.check_engine(args.engine, args.ray_address)
    check_delays(cfg)
    done = mc.prepare(args.out, cfg, c, args.resume)
    if c.faults:
        flyer, every = fd.FaultFlyer(cfg, c.specs, c.seed), fd.jobs(c.draws, list(c.specs))
        fault_no = {fd.label(f): k for k, f in enumerate(fd.IN_PROCESS)}
        have = {(r["draw"], r["controller"], fault_no[r["fault"]]) for r in done}
    else:
        flyer, every = mc.Flyer(cfg, c), c.jobs()
        have = {(r["draw"], r["controller"]) for r in done}
    todo = [j for j in every if j not in have]
    work = todo if c.faults else mc.tasks(todo, mc.batch_size(cfg, args.batch))
    rows, path = list(done), mc.rows_path(args.out, c)
    writer = mc.RowWriter(path)
    if writer.dropped:
        console.print(f"{path}: its last line was cut short (killed mid-write): dropped, its row "
                      "flown again", highlight=False, soft_wrap=True)  # fmt: skip
    for sig in (signal.SIGINT, signal.SIGTERM):  # even where a parent ignored them: the rows
        signal.signal(sig, interrupt)  # flown so far are kept, and said so (a KeyboardInterrupt
        # the contract tells from a controller's own)
    t0 = time.perf_counter()
    try:
        with Progress(console=console, transient=True) as bar:
            task = bar.add_task(f"{len(todo)} flights ({len(done)} done before)", total=len(todo))

            def on_rows(flown: list[dict]) -> None:
                # the report's imports (scipy.stats: about 1 s) while the workers fly,
                # not after them: this process waits for rows anyway
                from heli_hil.tools import campaign_report  # noqa: F401

                for row in flown:
                    writer.add(row)
                rows.extend(flown)
                bar.advance(task, len(flown))

            mc.fly(flyer, work, args.jobs, on_rows, args.engine, args.ray_address)
    except KeyboardInterrupt:
        console.print(f"interrupted: {len(rows)} of {len(every)} rows kept in {path}; "
                      "--resume flies the rest")  # fmt: skip
        return 130
    finally:
        writer.close()
    try:
        return _campaign_report(args, cfg, c, rows, every, len(todo), time.perf_counter() - t0)
    except KeyboardInterrupt:
        console.print(f"interrupted while writing the report: all {len(rows)} rows are in "
                      f"{path}; --resume writes it")  # fmt: skip
        return 130


def _campaign_report(args: argparse.Namespace, cfg: Config, c: Campaign, rows: list[dict],
                     every: list, flown: int, elapsed: float) -> int:  # fmt: skip
    """The table, DIR/summary.md (or faults.md) and the exit code of a campaign."""
    from heli_hil.tools import campaign_report as cr
    from heli_hil.tools import fault_draws as fd
    from heli_hil.tools import montecarlo as mc
    from heli_hil.tools.uncertainty import nominal

    rate = flown / elapsed if elapsed > 0 else float("nan")
    how = f"{args.jobs} jobs" if args.engine == "local" else f"Ray at {args.ray_address}"
    done_line = f"{flown} flights in {elapsed:.1f} s ({rate:.1f}/s, {how})"
    if c.faults:
        lines = fd.table(rows)
        title = f"# Faults at random times: {args.draws} draws, seed {args.seed}"
        (args.out / "faults.md").write_text("\n".join([title, "", *lines, ""]))
        for line in lines:
            console.print(line, highlight=False, soft_wrap=True)
        console.print(f"{done_line}; {args.out / 'faults.md'}")
        return 1 if any(r["end"].startswith("tripped before") for r in rows) else 0
    wanted = set(every)
    rows = [r for r in rows if (r["draw"], r["controller"]) in wanted]
    st = cr.stats(rows, args.seed, nominal(cfg))
    what = f"point {args.point}" if args.point else f"{args.draws} draws, seed {args.seed}"
    summary = cr.write_summary(
        args.out, rows, st, f"Monte Carlo campaign: {args.reference}, {what}", c.healthy
    )
    t = Table(title=escape(f"J_IAE [deg] over {what} ({args.reference})"))
    for col in ("controller", "median", "p5", "p95", "CVaR95", "wins vs iPD", "ends"):
        t.add_column(col, justify="left" if col in ("controller", "ends") else "right")
    for s in st:
        win = "-" if s.win is None else f"{s.win[0]:.0%} [{s.win[1]:.0%}, {s.win[2]:.0%}]"
        ends = ", ".join(f"{k} {v}" for k, v in sorted(s.ends.items()))
        t.add_row(figures.label(s.name), cr.deg(s.median), cr.deg(s.p5), cr.deg(s.p95),
                  cr.deg(s.cvar95), win, ends)  # fmt: skip
    console.print(t)
    for line in cr.supervision_lines(rows, c.healthy):
        console.print(line, highlight=False, soft_wrap=True)
    # a controller that broke its contract on every draw: why, from its first draw alone
    broken = [s.name for s in st if s.n and s.ends.get("controller fault", 0) == s.n]
    for name in broken:
        first = min(r["draw"] for r in rows if r["controller"] == name)
        why = mc.Flyer(cfg, c).fault_of(name, first)
        console.print(f"{figures.label(name)}: every draw ended in a controller fault; draw "
                      f"{first}'s: {why or 'not again when flown alone'}", highlight=False,
                      soft_wrap=True, markup=False)  # fmt: skip
    console.print(f"{done_line}; {summary}")
    return 1 if broken or (c.healthy and cr.false_alarms(rows)[0]) else 0


def cmd_preflight(args: argparse.Namespace, cfg: Config) -> int:
    from heli_hil.tools.preflight import preflight

    t0 = time.perf_counter()
    flights, checks = preflight(cfg, args.controller)
    if flights:
        t = Table(title=f"preflight of {args.controller}: the flights (from rest on the stop, "
                  f"{cfg.run.duration_s:g} s each)")  # fmt: skip
        for col in ("scenario", "reference", "end", "J_IAE [deg]", "step p99 [us]",
                    "on a clamp [s]"):  # fmt: skip
            t.add_column(
                escape(col), justify="left" if col in ("scenario", "reference", "end") else "right"
            )
        for f in flights:
            p99 = f"{np.percentile(f.steps, 99) * 1e6:.1f}" if f.steps else "-"
            j = "-" if f.j_iae_deg is None else f"{f.j_iae_deg:.3f}"
            clamp = "-" if f.j_iae_deg is None else f"{f.clamp_s:.2f}"
            t.add_row(f.scenario, f.reference, f.end, j, p99, clamp)
        console.print(t)
    c = Table(title="preflight checks")
    for col in ("check", "result", "figure"):
        c.add_column(col)
    for ch in checks:
        verdict = {True: "[green]PASS[/]", False: "[red]FAIL[/]", None: "not checked"}[ch.passed]
        c.add_row(ch.name, verdict, ch.figure)
    console.print(c)
    passed = all(ch.passed for ch in checks)
    console.print(
        f"preflight {'PASSED' if passed else 'FAILED'} in {time.perf_counter() - t0:.1f} s"
    )
    return 0 if passed else 1


def fault_spec(text: str) -> dict[str, Any]:
    """A --fault argument as a fault mapping, checked as the device checks it (a
    FaultError naming the problem, before any flight)."""
    import json

    from heli_hil.device_sim.cli import fault_from_words
    from heli_hil.device_sim.faults import FaultError, parse_fault

    words = [text] if text.lstrip().startswith("{") else text.split()
    try:
        spec = fault_from_words(words)
    except json.JSONDecodeError as exc:
        raise FaultError(f"--fault {text!r} is not JSON ({exc.msg})") from None
    parse_fault(spec)
    return spec


def cmd_faults(args: argparse.Namespace, cfg: Config) -> int:
    from heli_hil.tools.fault_campaign import header, run_campaign, run_healthy, summary

    if args.healthy:
        print("| controller | reference | scenario | end | J_IAE, deg | fault |\n"
              "|---|---|---|---|---|---|", flush=True)  # fmt: skip
        runs = run_healthy(
            cfg, controllers=CONTROLLER_NAMES, references=("circle", "square", "harmonic"),
            scenarios=("nominal", "uncertain"), duration=cfg.run.duration_s,
            lockstep=not args.realtime,
        )  # fmt: skip
        tripped = [r for *_, r in runs if r.state is not State.SAFE]
        print(f"{len(runs) - len(tripped)} of {len(runs)} healthy flights ended SAFE")
        return 1 if tripped else 0

    make_controller(args.controller, cfg)  # a spec or config that fails ends here, before a flight
    specs = [fault_spec(f) for f in args.fault] if args.fault else None
    duration = cfg.run.duration_s if args.duration is not None else args.at + 7.0
    if not 0 < args.at < duration:
        raise ConfigError("--at must lie inside the flight (0 < at < --duration)")
    if args.out is not None:  # the table's file, in a folder that can be written
        output_dir(args.out.parent)
    mode = "real time" if args.realtime else "lockstep"
    print(
        f"{args.controller} on the {args.reference}, {args.scenario} plant, {mode}, fault at "
        f"{args.at:g} s of {duration:g} s\n{header(not args.realtime)}",
        flush=True,
    )
    rows = run_campaign(
        cfg, controller=args.controller, reference=args.reference, scenario=args.scenario,
        at=args.at, duration=duration, lockstep=not args.realtime, only=args.only,
        specs=specs,
    )  # fmt: skip
    print(summary(rows))
    if args.out is not None:
        table = "\n".join(o.row() for o in rows)
        args.out.write_text(f"{header(not args.realtime)}\n{table}\n")
    return 0


def cmd_excite(args: argparse.Namespace, cfg: Config) -> int:
    import yaml

    from heli_hil import cli
    from heli_hil.backends import backend_names
    from heli_hil.references import FileReference
    from heli_hil.tools import excite

    known = [*backend_names(), "offline"]
    if args.backend is not None and args.backend not in known:
        raise ConfigError(f"unknown backend '{args.backend}' (known: {', '.join(known)})")
    offline = args.backend == "offline"
    if args.scenario is not None and not offline:
        raise ConfigError(
            "--scenario is the plant of --backend offline: on a rig's backend the "
            "device's plant flies (heli-devsim --scenario NAME --config FILE)"
        )
    for flag in ("bus", "board"):
        if offline and getattr(args, flag) is not None:
            raise ConfigError(f"--{flag} is for a rig's backend, not offline")
    scenario = args.scenario or "nominal"
    if offline:
        cfg.scenario(scenario)  # an unknown name ends here
    over: dict[str, Any] = {}
    if args.duration is not None:
        over["duration_s"] = args.duration
    if args.seed is not None:
        over["seed"] = args.seed
    flying = excite.plan(cfg.updated({"excite": over}) if over else cfg)
    made = not args.out.exists()
    output_dir(args.out)
    ref = excite.write_reference(flying.excite, args.out / "excite_reference.csv")
    log, cfg_path = args.out / "excite.csv", args.out / "excite_config.yaml"
    dump = flying.model_dump(mode="json", exclude={"source_dir"})
    cfg_path.write_text(yaml.safe_dump(dump, sort_keys=False))
    if offline:
        res = simulate(flying, excite.SPEC, FileReference(ref), scenario)
        res.save_csv(log)
        console.print(f"excitation flown offline ({scenario} plant, "
                      f"{flying.run.duration_s:g} s): {log}")  # fmt: skip
        return 0
    argv = ["--config", str(cfg_path), "--controller", excite.SPEC, "--reference", str(ref),
            "--log", str(log)]  # fmt: skip
    for flag in ("backend", "bus", "board"):
        if getattr(args, flag) is not None:
            argv += [f"--{flag}", getattr(args, flag)]
    argv += ["--lockstep"] * args.lockstep + ["--no-telemetry"] * args.no_telemetry
    code = cli.main(argv)
    if code == EXIT_REFUSED:  # the service refused the rig (a bus, a board): nothing stays
        for f in (ref, cfg_path):
            f.unlink(missing_ok=True)
        if made and not any(args.out.iterdir()):
            args.out.rmdir()
    return code


def cmd_identify(args: argparse.Namespace, cfg: Config) -> int:
    from heli_hil.tools import identify as idn

    known = cfg.scenario(args.truth) if args.truth else None
    truth = idn.effective(known, cfg.rig.params) if known else None
    ident = idn.identify(cfg, args.recording, args.mass)  # a recording refused ends here
    output_dir(args.out)
    lines = idn.report_lines(ident, truth, known.disturbance_mean if known else (0.0, 0.0))
    plot = args.out / "identified.png"
    idn.plot(ident, plot)
    (args.out / "plant.yaml").write_text(idn.plant_yaml(cfg, ident, args.recording,
                                                        args.intervals))  # fmt: skip
    md = [f"# Identified from {args.recording}", "", *lines, "",
          "![measured against simulated](identified.png)", ""]  # fmt: skip
    (args.out / "identify.md").write_text("\n".join(md))
    for line in lines:
        console.print(line, highlight=False, soft_wrap=True, markup=False)
    console.print(f"wrote {args.out / 'plant.yaml'}, {args.out / 'identify.md'}, {plot}",
                  highlight=False, soft_wrap=True)  # fmt: skip
    return 0


def cmd_tune(args: argparse.Namespace, cfg: Config) -> int:
    from heli_hil import cli
    from heli_hil.tools import montecarlo as mc
    from heli_hil.tools import tune

    if args.reference not in REFERENCE_NAMES:
        raise ConfigError(f"unknown reference '{args.reference}'")
    if args.draws < 1 or args.trials < 1:
        raise ConfigError("--draws and --trials must be at least 1")
    spec = args.controller
    tune.tunables(spec)  # a controller without tunables ends here
    mc.check_engine(args.engine, args.ray_address, local=True)
    job = tune.Job(spec, args.reference, args.draws, args.seed, args.jobs, args.engine,
                   args.ray_address)  # fmt: skip
    ident = tune.identity(cfg, job, args.objective, args.sampler)
    tune.check_out(args.out, args.resume, ident)  # before a Ray starts, or a trial flies
    output_dir(args.out)
    with contextlib.ExitStack() as on_ray:
        if args.engine == "ray":  # the search, and the validation's draws
            on_ray.enter_context(mc.ray_cluster(args.ray_address, args.jobs, tune.RAY_ENV))
            tune.need_ray_tune()
        code = _tune_and_validate(args, cfg, job, ident)
    if code is not None:
        return code
    return cli.main(["--backend", "sim", "--lockstep", "--no-telemetry", "--controller", spec,
                     "--config", str(args.out / "tuned_config.yaml"), "--reference",
                     args.reference, "--log", str(args.out / "hil.csv")])  # fmt: skip


def _tune_and_validate(args: argparse.Namespace, cfg: Config, job: Any,
                       ident: dict[str, Any]) -> int | None:  # fmt: skip
    """cmd_tune's search, its validation and its report, with the engine's Ray joined
    (for --engine ray); the exit code of a search that ended early, or None: the flight
    is next."""
    import json

    import yaml

    from heli_hil.tools import tune

    spec, bounds = args.controller, tune.tunables(args.controller)
    name = controller_class(spec).name
    st = tune.study(args.out, args.resume, args.sampler, args.seed, ident)
    held = tune.complete_trials(st)
    if held >= args.trials:
        console.print(f"the study holds {held} complete trials already (--trials "
                      f"{args.trials}): nothing to search; validating its best",
                      highlight=False, soft_wrap=True)  # fmt: skip
    t0 = time.perf_counter()
    stop = tune.Stop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop.handler)

    def said(k: int, v: float) -> None:
        console.print(f"trial {k}: {args.objective} {np.degrees(v):.4f} deg", highlight=False)

    try:
        if args.engine == "ray":
            tune.search_on_ray(cfg, job, args.objective, args.trials, st, args.out, said, stop)
        else:
            tune.search(cfg, job, args.objective, args.trials, st, said, stop)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, interrupt)
    interrupted = stop.asked
    complete = [t for t in st.trials if t.value is not None]
    if not complete:
        console.print("interrupted before a trial ended: nothing to keep; --resume goes on")
        return 130
    best = min(complete, key=lambda t: t.value)
    shipped = tune.current(cfg, name, list(bounds))
    tuned_cfg = tune.with_values(cfg, name, best.params)
    section = tuned_cfg.controllers.section(name)
    dumped = section.model_dump(mode="json") if hasattr(section, "model_dump") else section
    (args.out / "tuned.yaml").write_text(
        f"# heli-experiment tune --controller {spec} --objective {args.objective}: the best "
        f"of {len(complete)} trials on {args.draws} draws (seed {args.seed})\n"
        + yaml.safe_dump({"controllers": {name: dumped}}, sort_keys=False)
    )
    if interrupted:
        console.print(f"interrupted: the best of {len(complete)} trials is in "
                      f"{args.out / 'tuned.yaml'}; --resume goes on")  # fmt: skip
        return 130
    v_seed = args.seed + tune.VALIDATION_OFFSET
    before, after = job.j_iae(cfg, v_seed), job.j_iae(tuned_cfg, v_seed)
    stats = {o: (tune.statistic(before, o), tune.statistic(after, o)) for o in tune.OBJECTIVES}
    wins = float(np.mean((after < before) + 0.5 * (after == before)))
    figures.ecdf_pair(before, after, args.out / "ecdf.png", figures.label(name))
    rows = [f"| {p} | {shipped[p]:.5g} | {best.params[p]:.5g} | [{lo:g}, {hi:g}] |"
            for p, (lo, hi) in bounds.items()]  # fmt: skip
    srows = [f"| {o} | {np.degrees(b):.4f} | {np.degrees(a):.4f} |" for o, (b, a) in stats.items()]
    base = complete[0].value if complete[0].number == 0 else float("nan")
    edges = tune.at_bounds(best.params, bounds)
    validation = f"## Validation: {args.draws} fresh draws (seed {v_seed}), J_IAE [deg]"
    for line in edges:
        console.print(
            f"WARNING: {line}: the best may lie beyond it (widen the bounds in "
            f"the controller's Params.tunables, docs/controllers.md)",
            highlight=False,
        )
    md = [
        f"# Tuning {spec}: {args.objective} of J_IAE over {args.draws} draws",
        "",
        f"{len(complete)} trials ({args.sampler}{', on Ray Tune' * (args.engine == 'ray')}), "
        f"{time.perf_counter() - t0:.1f} s; "
        f"{args.reference}, {cfg.run.duration_s:g} s scored, started "
        f"{start_text(cfg, cfg.experiment.start)}; "
        f"tuning seed {args.seed}: the shipped values {np.degrees(base):.4f} deg, the best "
        f"{np.degrees(best.value):.4f} deg.",
        "",
        "| tunable | shipped | tuned | bounds |", "|---|---|---|---|", *rows, "",
        *[f"**At a bound:** {line}: the best may lie beyond it." for line in edges],
        *([""] if edges else []),
        validation, "",
        "| statistic | shipped | tuned |", "|---|---|---|", *srows, "",
        f"The tuned values win on {wins:.0%} of the validation draws (a tie counts half)."
        + (" No trial beat the shipped values: they are the tuned ones." if best.number == 0
           else ""), "",
        service_flight(cfg, args.reference), "",
        "![ECDF of J_IAE, shipped and tuned](ecdf.png)", "",
    ]  # fmt: skip
    (args.out / "tune.md").write_text("\n".join(md))
    (args.out / "tune.json").write_text(json.dumps({
        "objective": args.objective, "engine": args.engine, "trials": len(complete),
        "shipped": shipped,
        "tuned": best.params, "validation_seed": v_seed, "wins": wins,
        "validation_rad": {o: {"shipped": b, "tuned": a} for o, (b, a) in stats.items()},
    }, indent=2) + "\n")  # fmt: skip
    for line in md[4:-2]:  # the tunables, the validation, then what the flight is
        console.print(line, highlight=False, soft_wrap=True, markup=False)
    dump = tuned_cfg.model_dump(mode="json", exclude={"source_dir"})
    (args.out / "tuned_config.yaml").write_text(yaml.safe_dump(dump, sort_keys=False))
    return None


def service_flight(cfg: Config, reference: str) -> str:
    """What tune's flight through the service is, and how its J_IAE differs from the
    validation's: one flight on one plant from rest, not a statistic of draws."""
    return (
        f"Then the tuned controller flies once through the service (sim backend, lockstep, "
        f"into hil.csv): the {cfg.device.scenario} plant, {reference} for "
        f"{cfg.run.duration_s:g} s from rest on the stop, the lift-off scored too. Its "
        f"J_IAE, in heli-hil's summary, is of that one flight, not a statistic of the "
        f"validation's draws (started {start_text(cfg, cfg.experiment.start)})."
    )


def parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    args = parser().parse_args(argv)
    for name, value in COMMON_DEFAULTS.items():
        if not hasattr(args, name):
            setattr(args, name, value)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    try:
        if args.jobs < 1:
            raise ConfigError("--jobs must be at least 1")
        cfg = config_from(args.config, {
            "experiment.start": args.start, "experiment.direction": args.direction,
            "run.duration_s": args.duration,
            "controllers.ipd_mfdc.weights": path_flag(args.weights),
        })  # fmt: skip
        if args.command in OFFLINE:
            check_flights(cfg)
        cmds = {
            "run": cmd_run,
            "paper": cmd_paper,
            "faults": cmd_faults,
            "preflight": cmd_preflight,
            "montecarlo": cmd_montecarlo,
            "excite": cmd_excite,
            "identify": cmd_identify,
            "tune": cmd_tune,
        }
        cmd = cmds[args.command]
        return cmd(args, cfg)
    except HeliError as exc:
        return fail("heli-experiment", exc)


script = console_script(main, "heli-experiment")  # [project.scripts]

if __name__ == "__main__":
    script()
