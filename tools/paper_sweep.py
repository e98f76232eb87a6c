"""The paper's claims as functions of the reference's speed (docs/paper.md): every
controller flies the same Monte Carlo draws of the plant (montecarlo.uncertainty) at
each lap time of the circle and the square and each time scale of the harmonic of eqs.
(60)-(61), and on the step of Figs. 6-7. A claim "X < Y" holds on a plant when X's J_IAE
(eq. 63) is below Y's there; at each speed it **holds** when the 95 % Clopper-Pearson
interval of its share of plants lies above one half, **fails** when it lies below, and
is **unclear** otherwise. The verdict is a function of speed, never one word."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from scipy.stats import beta

from heli_hil.config import Config
from heli_hil.tools import montecarlo as mc
from heli_hil.tools.figures import label

SHAPES = ("circle", "square", "harmonic")
STEP = "step"
NOMINAL = "nominal"  # the step claim's baseline: every controller on the nominal plant
MODEL_FREE = ("ipd", "ipd_mfsmc", "ipd_mfdc")
MODEL_BASED = ("lqr", "oflc")
ROWS_FILE = "sweep.csv"


@dataclass(frozen=True)
class Claim:
    """'`better` has a lower J_IAE than `worse`' (on the step: grows less from the nominal
    plant to the drawn one), and where the paper says it."""

    better: str
    worse: str
    group: str  # the claims drawn in one figure
    source: str

    @property
    def text(self) -> str:
        return f"{label(self.better)} < {label(self.worse)}"


GROUPS = {  # figure file stem: title
    "model_free_vs_model_based": "model-free < model-based (Sections V-C, V-D; Figs. 9, 11, 14)",
    "mfsmc_vs_ipd": "iPD-MFSMC < iPD (Figs. 9, 11, 14: +4.9 to +5.6 %)",
    "mfddc_vs_ipd": "iPD-MFDDC < iPD (Figs. 9, 11, 14: +5.3 to +9.7 %)",
    "mfddc_vs_mfsmc": "iPD-MFDDC < iPD-MFSMC (Section VI, 3)",
    "oflc_vs_lqr": "OFLC < LQR (the text of Fig. 8)",
}
CLAIMS = (
    *(Claim(mf, mb, "model_free_vs_model_based", "Sections V-C, V-D")
      for mf in MODEL_FREE for mb in MODEL_BASED),
    Claim("ipd_mfsmc", "ipd", "mfsmc_vs_ipd", "Figs. 9, 11, 14"),
    Claim("ipd_mfdc", "ipd", "mfddc_vs_ipd", "Figs. 9, 11, 14"),
    Claim("ipd_mfdc", "ipd_mfsmc", "mfddc_vs_mfsmc", "Section VI"),
    Claim("oflc", "lqr", "oflc_vs_lqr", "Section V-D, Fig. 8"),
)  # fmt: skip
STEP_CLAIMS = tuple(Claim(mf, mb, "step", "Section V-C, Figs. 6-7")
                    for mf in MODEL_FREE for mb in MODEL_BASED)  # fmt: skip


@dataclass(frozen=True)
class Point:
    """One reference at one speed: a lap time in s (circle, square) or a time scale
    (harmonic: y_d(t / scale)); the step has none (speed 0)."""

    reference: str
    speed: float

    @property
    def key(self) -> str:
        return f"{self.reference}@{self.speed:g}"


def points(cfg: Config) -> list[Point]:
    """The sweep of paper.sweep, the tracking references first (slowest last)."""
    s = cfg.paper.sweep
    out = [Point("circle", v) for v in sorted(s.circle_lap_s)]
    out += [Point("square", v) for v in sorted(s.square_lap_s)]
    out += [Point("harmonic", v) for v in sorted(s.harmonic_scale)]
    return out


def default_speed(cfg: Config, reference: str) -> float:
    """The speed the rest of the report flies: references.*.period_s, harmonic scale 1."""
    if reference == "circle":
        return cfg.references.circle.period_s
    if reference == "square":
        return cfg.references.square.period_s
    return 1.0


def point_config(cfg: Config, p: Point) -> Config:
    """`cfg` with the reference of `p` at its speed."""
    if p.reference in ("circle", "square"):
        return cfg.updated({"references": {p.reference: {"period_s": p.speed}}})
    if p.reference == "harmonic":
        h = cfg.references.harmonic.model_dump()
        for axis in h.values():
            for term in axis["terms"]:
                term["omega_over_pi"] /= p.speed
        return cfg.updated({"references": {"harmonic": h}})
    return cfg


def speed_text(reference: str, speed: float) -> str:
    return f"{speed:g}x" if reference == "harmonic" else f"{speed:g} s"


# --- flying -----------------------------------------------------------------------------


class SweepFlyer:
    """Flies a (point key, task) job with the Monte Carlo flyer of that point: a
    picklable callable for tools.montecarlo.fly. Rows carry their point."""

    def __init__(self, flyers: dict[str, tuple[Point | None, mc.Flyer]]):
        self.flyers = flyers

    def __call__(self, job: tuple[str, mc.Task]) -> list[dict[str, Any]]:
        key, task = job
        p, flyer = self.flyers[key]
        ref, speed = (STEP, 0.0) if p is None else (p.reference, p.speed)
        return [{"reference": ref, "speed": speed, "draw": r["draw"],
                 "controller": r["controller"], "j_iae_rad": r["j_iae_rad"], "end": r["end"]}
                for r in flyer(task)]  # fmt: skip


def jobs(cfg: Config, specs: Sequence[str]) -> tuple[SweepFlyer, list[tuple[str, mc.Task]]]:
    """The flyer and its jobs: each point's draws as one task per controller (batched),
    and with paper.sweep.step the step on the same draws and on the nominal plant."""
    s = cfg.paper.sweep
    flyers: dict[str, tuple[Point | None, mc.Flyer]] = {}
    todo: list[tuple[str, mc.Task]] = []
    if s.draws == 0:
        return SweepFlyer(flyers), todo
    plan: list[tuple[str, Point | None, Config, str, str | None]] = [
        (p.key, p, point_config(cfg, p), p.reference, None) for p in points(cfg)
    ]
    if s.step:
        plan += [(f"{STEP}@draws", None, cfg, STEP, None), (f"{STEP}@{NOMINAL}", None, cfg,
                 STEP, NOMINAL)]  # fmt: skip
    for key, p, pcfg, ref, point_name in plan:
        c = mc.campaign(list(specs), ref, s.seed, s.draws, point_name)
        flyers[key] = (p, mc.Flyer(pcfg, c))
        todo += [(key, t) for t in mc.tasks(c.jobs(), s.draws)]
    return SweepFlyer(flyers), todo


def fly(cfg: Config, specs: Sequence[str], n_jobs: int,
        on_rows: Callable[[int], None] = lambda n: None) -> list[dict[str, Any]]:  # fmt: skip
    """Every row of the sweep, `n_jobs` tasks at a time (tools.montecarlo.fly)."""
    flyer, todo = jobs(cfg, specs)
    rows: list[dict[str, Any]] = []

    def got(flown: list[dict[str, Any]]) -> None:
        rows.extend(flown)
        on_rows(len(flown))

    mc.fly(flyer, todo, n_jobs, got)
    return rows


def count(cfg: Config, specs: Sequence[str]) -> int:
    """How many flights the sweep flies."""
    s = cfg.paper.sweep
    if s.draws == 0:
        return 0
    n = len(points(cfg)) * s.draws + (s.draws + 1 if s.step else 0)
    return n * len(specs)


def write_rows(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """The sweep's rows (one per point, draw and controller; J_IAE in rad) as CSV."""
    cols = ("reference", "speed", "draw", "controller", "j_iae_rad", "end")
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(r[k]) if isinstance(r[k], float) else r[k] for k in cols})


# --- judging ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Share:
    """On how many of n plants a claim holds, with its 95 % Clopper-Pearson interval."""

    k: int
    n: int

    @property
    def value(self) -> float:
        return self.k / self.n if self.n else math.nan

    @property
    def ci(self) -> tuple[float, float]:
        k, n = self.k, self.n
        if n == 0:
            return math.nan, math.nan
        lo = 0.0 if k == 0 else float(beta.ppf(0.025, k, n - k + 1))
        hi = 1.0 if k == n else float(beta.ppf(0.975, k + 1, n - k))
        return lo, hi

    @property
    def verdict(self) -> str:
        lo, hi = self.ci
        if lo > 0.5:
            return "holds"
        if hi < 0.5:
            return "fails"
        return "unclear"

    def text(self) -> str:
        lo, hi = self.ci
        return f"{100 * self.value:.0f} % ({100 * lo:.0f}-{100 * hi:.0f})"


@dataclass(frozen=True)
class Result:
    claim: Claim
    reference: str
    speed: float
    share: Share


def _by_plant(rows: Sequence[dict[str, Any]]) -> dict[tuple[str, float], dict[str, dict]]:
    """{(reference, speed): {controller: {draw: J_IAE rad}}}."""
    out: dict[tuple[str, float], dict[str, dict]] = {}
    for r in rows:
        at = out.setdefault((r["reference"], float(r["speed"])), {})
        at.setdefault(r["controller"], {})[r["draw"]] = float(r["j_iae_rad"])
    return out


def _share(better: dict, worse: dict, base: tuple[float, float] | None = None) -> Share:
    """The plants (draws both flew) where `better`'s J_IAE is below `worse`'s; with
    `base` (their nominal J_IAE), where it grew by less (ratios). A flight that ended
    early is inf: below it any finite J, and inf against inf holds for neither."""
    draws = sorted(set(better) & set(worse) - {NOMINAL}, key=str)
    k = 0
    for d in draws:
        b, w = better[d], worse[d]
        if base is not None:
            b, w = b / base[0], w / base[1]
        k += b < w
    return Share(k, len(draws))


def evaluate(rows: Sequence[dict[str, Any]]) -> list[Result]:
    """Every claim at every point the rows cover, for the controllers they have."""
    out = []
    for (ref, speed), by in _by_plant(rows).items():
        claims = STEP_CLAIMS if ref == STEP else CLAIMS
        for c in claims:
            if c.better not in by or c.worse not in by:
                continue
            base = None
            if ref == STEP:
                nb, nw = by[c.better].get(NOMINAL), by[c.worse].get(NOMINAL)
                if nb is None or nw is None:
                    continue
                base = (nb, nw)
            out.append(Result(c, ref, speed, _share(by[c.better], by[c.worse], base)))
    return out


def over_speed(results: Sequence[Result], claim: Claim, reference: str) -> list[Result]:
    return sorted((r for r in results if r.claim == claim and r.reference == reference),
                  key=lambda r: r.speed)  # fmt: skip


def summary(series: Sequence[Result]) -> str:
    """One claim on one reference over the speeds swept, in words: where it holds (as
    'for lap >= L s' when it holds at the slowest speeds, 'for lap <= L s' at the
    fastest), on what share of plants at worst, and where it fails or is unclear."""
    if not series:
        return "not flown"
    ref = series[0].reference
    if ref == STEP:
        r = series[0]
        return f"{r.share.verdict} on {r.share.text()} of plants"
    word = "scale" if ref == "harmonic" else "lap"
    verdicts = [r.share.verdict for r in series]
    held = [r for r in series if r.share.verdict == "holds"]
    speeds = [speed_text(ref, r.speed) for r in series]
    swept = f"{speeds[0]} to {speeds[-1]}" if len(series) > 1 else speeds[0]
    if not held:
        if all(v == "fails" for v in verdicts):
            worst = max(series, key=lambda r: r.share.value)
            return (f"fails at every speed swept ({swept}), on at most {worst.share.text()} "
                    "of plants")  # fmt: skip
        where = "holds at no speed swept"
    else:
        worst = min(held, key=lambda r: r.share.value)
        n = len(held)
        if n == len(series):
            where = f"holds at every speed swept ({swept})"
        elif verdicts[-n:] == ["holds"] * n:
            where = f"holds for {word} >= {speed_text(ref, held[0].speed)}"
        elif verdicts[:n] == ["holds"] * n:
            where = f"holds for {word} <= {speed_text(ref, held[-1].speed)}"
        else:
            where = "holds at " + ", ".join(speed_text(ref, r.speed) for r in held)
        where += f" on at least {worst.share.text()} of plants"
    rest = [f"{v} at {', '.join(speed_text(ref, r.speed) for r in series if r.share.verdict == v)}"
            for v in ("fails", "unclear") if v in verdicts]  # fmt: skip
    return "; ".join([where, *rest])


# --- tables and figures ---------------------------------------------------------------------


def tables(results: Sequence[Result], cfg: Config) -> list[str]:
    """Markdown: per reference a table of the claims (rows) over its speeds (columns):
    the share of plants (95 % CI) and the verdict, and the summary in words."""
    lines: list[str] = []
    for ref in (*SHAPES, STEP):
        mine = [r for r in results if r.reference == ref]
        if not mine:
            continue
        speeds = sorted({r.speed for r in mine})
        if ref == STEP:
            lines += ["### The step (Figs. 6-7): X's J_IAE grows less than Y's from the nominal "
                      "plant to the drawn one", "",
                      "| claim | share of plants (95 % CI) | verdict |",
                      "|---|---|---|"]  # fmt: skip
            for c in STEP_CLAIMS:
                s = over_speed(mine, c, ref)
                if s:
                    lines.append(f"| {c.text} | {s[0].share.text()} | {s[0].share.verdict} |")
            lines.append("")
            continue
        d = default_speed(cfg, ref)
        head = [speed_text(ref, v) + (" (default)" if v == d else "") for v in speeds]
        what = "lap time" if ref != "harmonic" else "time scale"
        lines += [f"### {ref}: share of plants on which the claim holds, by {what}", "",
                  "| claim | over the speeds | " + " | ".join(head) + " |",
                  "|---" * (len(speeds) + 2) + "|"]  # fmt: skip
        for c in CLAIMS:
            s = over_speed(mine, c, ref)
            if not s:
                continue
            cells = {r.speed: f"{r.share.text()} {r.share.verdict}" for r in s}
            lines.append(f"| {c.text} | {summary(s)} | "
                         + " | ".join(cells.get(v, "-") for v in speeds) + " |")  # fmt: skip
        lines.append("")
    return lines


def figures(results: Sequence[Result], out: Path) -> list[Path]:
    """claim_<group>.png per group of CLAIMS: a panel per reference, the share of plants
    on which each claim holds (with its 95 % CI) against the lap time (time scale for the
    harmonic), and claim_step.png (the step's shares as bars); a CSV beside each."""
    paths = []
    for group, title in GROUPS.items():
        claims = [c for c in CLAIMS if c.group == group]
        mine = [r for r in results if r.claim in claims]
        if mine:
            paths.append(_speed_figure(mine, claims, title, out / f"claim_{group}.png"))
    step = [r for r in results if r.reference == STEP]
    if step:
        paths.append(_step_figure(step, out / "claim_step.png"))
    return paths


CLAIM_COLORS = {"ipd": "tab:olive", "ipd_mfsmc": "tab:purple", "ipd_mfdc": "tab:green",
                "oflc": "tab:red"}  # fmt: skip
CSV_COLUMNS = ("claim", "reference", "speed", "speed_unit", "plants", "holds_on",
               "share_pct", "ci_low_pct", "ci_high_pct", "verdict")  # fmt: skip


def _csv(path: Path, results: Sequence[Result]) -> None:
    with path.with_suffix(".csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for r in results:
            lo, hi = r.share.ci
            unit = {"harmonic": "x", STEP: "-"}.get(r.reference, "s")
            w.writerow([r.claim.text, r.reference, f"{r.speed:g}", unit, r.share.n, r.share.k,
                        f"{100 * r.share.value:.2f}", f"{100 * lo:.2f}", f"{100 * hi:.2f}",
                        r.share.verdict])  # fmt: skip


def _speed_figure(results: Sequence[Result], claims: Sequence[Claim], title: str,
                  path: Path) -> Path:  # fmt: skip
    """A panel per reference (columns) and per controller beaten (rows: LQR and OFLC for
    the model-free group), a line per claim with its 95 % CI shaded, 50 % dotted."""
    refs = [ref for ref in SHAPES if any(r.reference == ref for r in results)]
    worse = list(dict.fromkeys(r.claim.worse for r in results))
    fig, axes = plt.subplots(len(worse), len(refs), squeeze=False,
                             figsize=(4.2 * len(refs), 3.3 * len(worse)))  # fmt: skip
    for row, w in enumerate(worse):
        for ax, ref in zip(axes[row], refs, strict=True):
            for c in (c for c in claims if c.worse == w):
                s = over_speed(results, c, ref)
                if not s:
                    continue
                x = [r.speed for r in s]
                lo, hi = zip(*(r.share.ci for r in s), strict=True)
                (line,) = ax.plot(x, [100 * r.share.value for r in s], "o-", lw=1.2, ms=4,
                                  label=c.text, color=CLAIM_COLORS.get(c.better))  # fmt: skip
                ax.fill_between(x, [100 * v for v in lo], [100 * v for v in hi],
                                color=line.get_color(), alpha=0.15, lw=0)  # fmt: skip
            ax.axhline(50, color="k", ls=":", lw=0.8)
            ax.set_xscale("log", base=2)
            xs = sorted({r.speed for r in results if r.reference == ref})
            ax.set_xticks(xs, [f"{v:g}" for v in xs])
            ax.minorticks_off()
            ax.set_xlabel("time scale [x]" if ref == "harmonic" else "lap time [s]")
            ax.set_ylabel("plants on which it holds [%]")
            ax.set_ylim(-2, 102)
            ax.set_title(f"{ref}: vs {label(w)}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    _csv(path, results)
    return _save(fig, path)


def _step_figure(results: Sequence[Result], path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.6))
    names = [r.claim.text for r in results]
    y = [100 * r.share.value for r in results]
    err = [[100 * (r.share.value - r.share.ci[0]) for r in results],
           [100 * (r.share.ci[1] - r.share.value) for r in results]]  # fmt: skip
    ax.bar(names, y, yerr=err, capsize=3, color="tab:green")
    ax.axhline(50, color="k", ls=":", lw=0.8)
    ax.set_ylabel("plants on which it holds [%]")
    ax.set_ylim(0, 102)
    ax.set_title("step (Figs. 6-7): X's J_IAE grows less than Y's from the nominal plant",
                 fontsize=9)  # fmt: skip
    ax.tick_params(axis="x", labelsize=7, rotation=20)
    ax.grid(axis="y", alpha=0.3)
    _csv(path, results)
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
