"""`heli-experiment paper` (docs/paper.md): the paper's comparison in simulation. The
steps (Figs. 6-7) and the tracking references in both scenarios, for both starts and
every seed of experiment.seeds (J_IAE as the median with its min-max band); the paper's
claims over the reference's speed and the plant distribution (tools.paper_sweep); and
the paper's figures (Figs. 6-14) drawn as the paper draws them, each beside our verdict
for it, with the data behind it as CSV. The report names its revision, seeds and draws."""

from __future__ import annotations

import argparse
import resource
import subprocess
import time
from pathlib import Path

from rich.progress import Progress

from heli_hil.config import Config
from heli_hil.console import output_dir
from heli_hil.controllers.registry import CONTROLLER_NAMES
from heli_hil.references import TRACKING
from heli_hil.tools import figures, paper_sweep, report
from heli_hil.tools.experiment import (
    STARTS,
    RunSpec,
    _names,
    console,
    flown,
    print_table,
    run_all,
    start_text,
)
from heli_hil.tools.simulate import SimResult

REPO = Path(__file__).resolve().parents[1]
PAPER_FIGS = {  # reference: (plane or error figures, J_IAE bars)
    "circle": (("fig8_circle_plane.png", "Fig. 8"), ("fig9_circle_jiae.png", "Fig. 9")),
    "square": (("fig10_square_plane.png", "Fig. 10"), ("fig11_square_jiae.png", "Fig. 11")),
    "harmonic": (("fig12_harmonic_pitch_error.png", "Fig. 12"),
                 ("fig14_harmonic_jiae.png", "Fig. 14")),
}  # fmt: skip
FIG13 = "fig13_harmonic_yaw_error.png"


def revision() -> str:
    """The git revision of this checkout, '+ changes' when its tree differs from it;
    'unknown' outside a git checkout."""
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return f"{head} + uncommitted changes" if dirty else head


def cpu_s() -> float:
    """CPU seconds of this process and the workers it has reaped."""
    own, kids = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                 resource.RUSAGE_CHILDREN))  # fmt: skip
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def cmd_paper(args: argparse.Namespace, cfg: Config) -> int:
    out: Path = args.out
    ctrls, e = _names(args.controller, CONTROLLER_NAMES, "controller"), cfg.experiment
    output_dir(out)  # before any run: a folder that cannot be written loses nothing
    seed0 = cfg.run.seed
    specs = [RunSpec(c, "step", s, seed0, "rest") for s in ("nominal", "uncertain") for c in ctrls]
    specs += [
        RunSpec(c, r, s, seed, start)
        for start in STARTS for seed in e.seeds for s in ("uncertain", "nominal")
        for r in TRACKING for c in ctrls
    ]  # fmt: skip
    t0, c0 = time.perf_counter(), cpu_s()
    every = run_all(cfg, specs, args.jobs)
    runs = flown(every)
    if len(runs) < len(every):  # the comparison needs every run
        console.print(f"no report: {len(every) - len(runs)} of {len(every)} runs ended FAULT")
        return 1
    n_sweep = paper_sweep.count(cfg, ctrls)
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task(f"sweep: {n_sweep} flights", total=n_sweep)
        rows = paper_sweep.fly(cfg, ctrls, args.jobs, lambda n: bar.advance(task, n))
    elapsed, cpu = time.perf_counter() - t0, cpu_s() - c0
    results = paper_sweep.evaluate(rows)
    if rows:
        paper_sweep.write_rows(out / paper_sweep.ROWS_FILE, rows)
    claim_pngs = paper_sweep.figures(results, out)

    by_spec = dict(zip(specs, runs, strict=True))
    steps = [r for sp, r in by_spec.items() if sp.reference == "step"]
    figures.step_figure(steps, out / "fig6_step_outputs.png", "output")
    figures.step_figure(steps, out / "fig7_step_inputs.png", "input")

    def tracking(scenario: str, start: str) -> list[SimResult]:
        return [
            r for sp, r in by_spec.items()
            if sp.reference != "step" and sp.scenario == scenario and sp.start == start
        ]  # fmt: skip

    bands = {(s, st): report.band_table(tracking(s, st)) for s in ("uncertain", "nominal")
             for st in STARTS}  # fmt: skip
    table_unc = report.medians(bands["uncertain", e.start])
    table_nom = report.medians(bands["nominal", e.start])
    table_step = {
        f"step ({s})": report.jiae_table([r for r in steps if r.scenario == s])["step"]
        for s in ("nominal", "uncertain")
    }
    shown = [
        r for sp, r in by_spec.items()
        if sp.reference != "step" and sp.start == e.start and sp.seed == e.seeds[0]
    ]  # fmt: skip
    unc = [r for r in shown if r.scenario == "uncertain"]
    paper_lines = _paper_figures(cfg, unc, bands["uncertain", e.start], table_unc, results, out)
    fig_lines = []
    for ref in TRACKING:
        group = [r for r in unc if r.reference == ref]
        figures.tracking_figure(group, out / f"{ref}_tracking.png")
        figures.voltage_figure(group, out / f"{ref}_voltages.png")
        fig_lines += [f"### {ref}", "", f"![{ref} tracking]({ref}_tracking.png)", "",
                      f"![{ref} voltages]({ref}_voltages.png)", ""]  # fmt: skip
    for r in [*steps, *shown]:
        r.save_csv(out / f"{r.scenario}_{r.reference}_{r.controller}.csv")
    vmax = report.max_voltages(runs)
    seeds = ", ".join(map(str, e.seeds))
    band_sections = []
    for s in ("uncertain", "nominal"):
        for st in (e.start, *[x for x in STARTS if x != e.start]):
            mark = " (the configured start)" if st == e.start else ""
            band_sections += [
                f"## J_IAE (eq. 63), {s} scenario, started {start_text(cfg, st)}{mark}",
                "", report.markdown_table(bands[s, st]), "",
            ]  # fmt: skip
    sw = cfg.paper.sweep
    n_flights = len(runs) + len(rows)
    text = [
        "# Paper comparison in simulation",
        "",
        f"Made by heli_hil revision **{revision()}** on "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: {n_flights} flights in "
        f"{elapsed:.0f} s ({cpu:.0f} s of CPU, {args.jobs} jobs).",
        "",
        f"Controllers {', '.join(figures.label(c) for c in ctrls)}; {cfg.run.duration_s:g} s "
        f"scored runs at {cfg.run.period_s * 1e3:g} ms with {cfg.run.substeps} RK4 substeps; "
        f"references traversed {e.direction}. The scenario runs: each J_IAE cell is the "
        f"median over the noise and disturbance seeds {seeds}, with the min-max band in "
        "brackets; two starts: on the reference (the arm first holds the reference's "
        f"first point for {e.settle_s:g} s, not scored: lift-off and settling) and at rest on "
        "the pitch stop (lift-off scored). The sweep: "
        + (
            f"{sw.draws} plants drawn from montecarlo.uncertainty with campaign seed "
            f"{sw.seed} (draw i from the generator seeded ({sw.seed}, i), docs/campaigns.md), "
            "the same plants at every speed, started as configured."
            if sw.draws
            else "not flown (paper.sweep.draws is 0)."
        )
        + " Model choices and every deviation from the paper: `docs/design-choices.md`.",
        "",
        "## The paper's claims over the reference's speed and the plants",
        "",
        "A claim X < Y holds on a plant when X's J_IAE (eq. 63) is below Y's there; at a "
        "speed it **holds** when the 95 % Clopper-Pearson interval of its share of plants "
        "lies above 50 %, **fails** when it lies below, and is **unclear** otherwise. Cells: "
        "share of plants (95 % CI) and verdict. The rows behind them: `sweep.csv`.",
        "",
        *(paper_sweep.tables(results, cfg) if results else ["Not flown.", ""]),
        *[f"![{p.stem}]({p.name})\n" for p in claim_pngs],
        "",
        *paper_lines,
        f"## Step responses (Figs. 6-7), J_IAE in degrees, seed {seed0}",
        "",
        report.markdown_table(table_step),
        "",
        *band_sections,
        "## Robustness: J_IAE uncertain / J_IAE nominal (medians, configured start; "
        "1 = unaffected)",
        "",
        report.markdown_table(report.robustness_table(table_unc, table_nom)),
        "",
        "## The paper's claims on the medians of the scenario runs (uncertain scenario, "
        "configured start, the default speeds)",
        "",
        *report.claims(table_unc),
        "",
        f"Largest applied voltages over the scenario runs: |V_theta| {vmax[0]:.2f} V, "
        f"|V_psi| {vmax[1]:.2f} V (clamps {cfg.safety.max_motor_volts[0]:g} / "
        f"{cfg.safety.max_motor_volts[1]:g} V).",
        "",
        f"## Overview figures (uncertain scenario, configured start, seed {e.seeds[0]})",
        "",
        *fig_lines,
        "Time series of the runs in the figures and of the steps are the CSV files beside "
        "this report (SI units, rad); each paper figure's CSV holds what it plots, in the "
        "units of its axes.",
        "",
    ]
    (out / "report.md").write_text("\n".join(text))
    print_table(f"J_IAE, uncertain scenario (medians over seeds {seeds})", table_unc)
    for ref in TRACKING:
        for c in paper_sweep.CLAIMS:
            s = paper_sweep.over_speed(results, c, ref)
            if s:
                console.print(f"{ref}: {c.text}: {paper_sweep.summary(s)}", soft_wrap=True,
                              highlight=False, markup=False)  # fmt: skip
    console.print(f"report: {out / 'report.md'} ({n_flights} flights in {elapsed:.1f} s, "
                  f"{cpu:.0f} s of CPU)")  # fmt: skip
    return 0


def _paper_figures(cfg: Config, unc: list[SimResult], bands: dict[str, dict[str, report.Band]],
                   table: dict[str, dict[str, float]], results: list[paper_sweep.Result],
                   out: Path) -> list[str]:  # fmt: skip
    """Figs. 6-14 drawn and placed, each beside our verdict for it: the sweep's at the
    speed the figure flies and over the speeds, and the check on the scenario's medians."""
    seed = cfg.experiment.seeds[0]
    lines = ["## The paper's figures, reproduced beside our verdicts", "",
             f"Drawn as the paper draws them (the uncertain scenario stands for its rig; seed "
             f"{seed}, the configured start, the default speeds). The CSV of the same name "
             "beside each PNG holds what it plots.", "",
             "### Figs. 6-7: step responses (blue: reference, red: with the uncertainties, "
             "green: nominal)", "",
             "![Fig. 6: step outputs](fig6_step_outputs.png)", "",
             "![Fig. 7: step inputs](fig7_step_inputs.png)", "",
             "Paper (Section V-C): on the nominal plant all five track; with the "
             "uncertainties LQR and OFLC get worse while the model-free three stay "
             "satisfactory. Ours, over the drawn plants:", ""]  # fmt: skip
    step = [r for r in results if r.reference == paper_sweep.STEP]
    lines += [f"- {r.claim.text} (J_IAE grows less): {paper_sweep.summary([r])}" for r in step]
    lines += ["" if step else "- not flown (paper.sweep)", ""]
    for ref in TRACKING:
        group = [r for r in unc if r.reference == ref]
        (main_png, main_no), (bar_png, bar_no) = PAPER_FIGS[ref]
        if ref == "harmonic":
            figures.error_figure(group, out / main_png, "pitch")
            figures.error_figure(group, out / FIG13, "yaw")
        else:
            figures.plane_figure(group, out / main_png)
        figures.jiae_bars(table[ref], f"{ref}, uncertain scenario (median over seeds)",
                          out / bar_png, {c: b[1:] for c, b in bands[ref].items()})  # fmt: skip
        d = paper_sweep.default_speed(cfg, ref)
        what = "tracking error" if ref == "harmonic" else "the pitch-yaw plane"
        lines += [f"### {main_no}{', Fig. 13' if ref == 'harmonic' else ''}, {bar_no}: {ref} "
                  f"({what}; J_e of eq. 62 in (d); J_IAE bars), at "
                  f"{paper_sweep.speed_text(ref, d)}", "",
                  f"![{main_no}]({main_png})", ""]  # fmt: skip
        if ref == "harmonic":
            lines += [f"![Fig. 13]({FIG13})", ""]
        lines += [f"![{bar_no}]({bar_png})", "", f"Our verdicts on the {ref}:", ""]
        for c in paper_sweep.CLAIMS:
            s = paper_sweep.over_speed(results, c, ref)
            if not s:
                continue
            here = [r for r in s if r.speed == d]
            at = f"at {paper_sweep.speed_text(ref, d)} {here[0].share.text()} " \
                 f"{here[0].share.verdict}; " if here else ""  # fmt: skip
            lines.append(f"- {c.text}: {at}over the speeds: {paper_sweep.summary(s)}")
        lines += ["", "On the medians of the scenario runs (Section V-C's plant):", ""]
        lines += [x for x in report.claims(table) if x.startswith(f"- {ref}:")]
        lines.append("")
    return lines
