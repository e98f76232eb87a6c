"""The statistics of a Monte Carlo campaign's rows (docs/campaigns.md): per controller the
median, p5-p95 and CVaR95 of J_IAE, the win rate against iPD with a bootstrap
confidence interval, and the sensitivity of J_IAE to each drawn parameter (a rank
correlation that sees a V-shaped effect too); DIR/summary.md and the figures. J_IAE of
a flight that a health check ended is +inf: worse than any flight that tracked."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import beta, spearmanr

from heli_hil.config import UNCERTAIN_PARAMETERS
from heli_hil.tools.figures import label
from heli_hil.units import rad2deg

BOOTSTRAP = 2000  # resamples of the win rate's confidence interval
BASELINE = "ipd"
UNITS = {p.column: p.unit for p in UNCERTAIN_PARAMETERS.values()}


@dataclass(frozen=True)
class Sensitivity:
    """The Spearman rank correlation of J_IAE with a parameter x, or with its distance
    from nominal |x - x0| where that one is the larger in magnitude: a V-shaped effect
    (J_IAE grows either side of nominal, as with an encoder offset) has a signed
    correlation near 0, and a monotone one a distance correlation near 0 when the
    draws are centred on nominal."""

    rho: float
    distance: bool  # rho is on |x - x0|

    def __str__(self) -> str:
        return f"{self.rho:+.2f}" + (" |Δ|" if self.distance else "")


def sensitivity(x: np.ndarray, x0: float, j: np.ndarray) -> Sensitivity:
    """J_IAE `j` against the draws `x` of a parameter whose nominal value is `x0`."""
    signed, dist = (_spearman(v, j) for v in (x, np.abs(x - x0)))
    return Sensitivity(dist, True) if abs(dist) > abs(signed) else Sensitivity(signed, False)


def _spearman(x: np.ndarray, j: np.ndarray) -> float:
    r = spearmanr(x, j).statistic
    return float(r) if np.isfinite(r) else 0.0  # a constant x (|x - x0| at one value)


@dataclass
class ControllerStats:
    name: str
    n: int
    ends: dict[str, int]
    median: float  # J_IAE, rad
    p5: float
    p95: float
    cvar95: float  # mean of the worst 5 %
    win: tuple[float, float, float] | None  # rate of draws better than iPD, 95 % CI
    sens: dict[str, Sensitivity]  # with each drawn parameter, over the finite J_IAE

    def strength(self, p: str) -> float:
        return abs(self.sens[p].rho) if p in self.sens else 0.0


def _cvar(j: np.ndarray, q: float = 0.95) -> float:
    tail = np.sort(j)[math.floor(q * len(j)) :]
    return float(np.mean(tail)) if tail.size else float("nan")


def _win(j: np.ndarray, base: np.ndarray, seed: int) -> tuple[float, float, float]:
    wins = (j < base) + 0.5 * (j == base)  # a tie (equal J, or both ended early): half
    rng = np.random.default_rng(seed)
    boot = wins[rng.integers(0, len(wins), (BOOTSTRAP, len(wins)))].mean(axis=1)
    lo, hi = np.percentile(boot, (2.5, 97.5))
    return float(wins.mean()), float(lo), float(hi)


def drawn_columns(rows: list[dict[str, Any]]) -> list[str]:
    """The parameter columns that vary across the campaign's draws."""
    cols = [p.column for p in UNCERTAIN_PARAMETERS.values()]
    return [c for c in cols if len({r[c] for r in rows}) > 1]


def stats(rows: list[dict[str, Any]], seed: int,
          nominal: Mapping[str, float]) -> list[ControllerStats]:  # fmt: skip
    """Per controller, over the draws every controller flew (the paired design);
    `nominal` is every parameter column's nominal value (uncertainty.nominal)."""
    by: dict[str, dict[Any, dict[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["controller"], {})[r["draw"]] = r
    common = sorted(set.intersection(*(set(d) for d in by.values())), key=str) if by else []
    params = drawn_columns(rows)
    out = []
    for name, d in by.items():
        j = np.array([d[i]["j_iae_rad"] for i in common])
        ends: dict[str, int] = {}
        for i in common:
            ends[d[i]["end"]] = ends.get(d[i]["end"], 0) + 1
        base = by.get(BASELINE)
        win = None
        if base is not None and name != BASELINE and common:
            win = _win(j, np.array([base[i]["j_iae_rad"] for i in common]), seed)
        sens = {}
        finite = np.isfinite(j)
        for p in params:
            x = np.array([d[i][p] for i in common])
            if finite.sum() > 2:
                sens[p] = sensitivity(x[finite], nominal[p], j[finite])
        qs = (0.05, 0.5, 0.95)  # empirical (inverted CDF): an inf is never interpolated
        p5, med, p95 = np.quantile(j, qs, method="inverted_cdf") if common else (math.nan,) * 3
        out.append(ControllerStats(name, len(common), ends, float(med), float(p5), float(p95),
                                   _cvar(j), win, sens))  # fmt: skip
    return out


def supervision_lines(rows: list[dict[str, Any]], healthy: bool) -> list[str]:
    """What the summary and the console say of the health checks: the false alarms with
    --healthy; without it, that the checks were not flown."""
    if not healthy:
        return ["The health checks were not flown (they cost about ten times a batched "
                "flight): add --healthy for their false alarms."]  # fmt: skip
    x, n, bound, trips = false_alarms(rows)
    if x < n:
        rate = f"a rate of at most {bound:.2%} (one-sided 95 % upper bound)"
    else:  # no flight that did not trip: nothing bounds the rate from above
        rate = (f"every flight tripped, so no bound under 100 % holds: the rate is at "
                f"least {bound:.2%} (one-sided 95 % lower bound)")  # fmt: skip
    return [f"Every flight ran through the service's health checks (docs/faults.md), and no "
            f"fault was injected: {x} false alarm(s) in {n} flights, {rate}.",
            *(f"- {t}" for t in trips)]  # fmt: skip


def false_alarms(rows: list[dict[str, Any]]) -> tuple[int, int, float, list[str]]:
    """The health checks' trips over the campaign's flights, all healthy (no fault is
    injected): how many (x), of how many (n), a one-sided 95 % Clopper-Pearson bound on
    their rate, and which (draw, controller, check) they were. The bound is the upper
    one (about 3/n for none) while some flight did not trip; when all n tripped it is the
    lower one, 0.05^(1/n): the upper one is then 100 %, which says nothing."""
    trips = [f"draw {r['draw']} {r['controller']}: {r['end']}" for r in rows
             if str(r["end"]).startswith("tripped")]  # fmt: skip
    n, x = len(rows), len(trips)
    if x < n:
        return x, n, float(beta.ppf(0.95, x + 1, n - x)), trips
    return x, n, float(beta.ppf(0.05, x, 1)), trips


def deg(x: float) -> str:
    return "inf" if math.isinf(x) else f"{rad2deg(x):.3f}"


def top(s: ControllerStats) -> str | None:
    """The parameter that J_IAE of `s` is most sensitive to."""
    return max(sorted(s.sens), key=s.strength) if s.sens else None


def write_summary(out: Path, rows: list[dict[str, Any]], st: list[ControllerStats],
                  title: str, healthy: bool) -> Path:  # fmt: skip
    """DIR/summary.md with the figures beside it."""
    params = drawn_columns(rows)
    by_name = {s.name: s for s in st}
    lines = [f"# {title}", "",
             f"{st[0].n if st else 0} draws, every controller on the same draws. J_IAE "
             "(eq. 63, true angles) in degrees; a flight that ended early (a health check, "
             "a controller fault) counts as inf (worse than any that tracked). CVaR95: the "
             "mean of the worst 5 %. "
             "Quantiles are empirical (the inverted CDF: an inf is never interpolated).", "",
             "| controller | median | p5 | p95 | CVaR95 | ends | wins against iPD (95 % CI) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for s in st:
        ends = ", ".join(f"{k} {v}" for k, v in sorted(s.ends.items()))
        win = "-" if s.win is None else f"{s.win[0]:.1%} ({s.win[1]:.1%} to {s.win[2]:.1%})"
        lines.append(f"| {label(s.name)} | {deg(s.median)} | {deg(s.p5)} | {deg(s.p95)} | "
                     f"{deg(s.cvar95)} | {ends} | {win} |")  # fmt: skip
    tops = {s.name: p for s in st if (p := top(s)) is not None}
    if params:
        lines += ["", "## Sensitivity of J_IAE to each drawn parameter (flights that tracked "
                  "or hit a stop)", "",
                  "Spearman's rank correlation of J_IAE with the parameter x, or, marked "
                  "|Δ|, with its distance from nominal |x - x0| where that one is "
                  "the larger: a V-shaped effect (J_IAE growing either side of nominal) has a "
                  "signed correlation near 0. Ranked by the mean magnitude over the "
                  "controllers.", "",
                  "| parameter | " + " | ".join(label(s.name) for s in st) + " |",
                  "|---" * (len(st) + 1) + "|"]  # fmt: skip
        order = sorted(params, key=lambda p: -np.mean([s.strength(p) for s in st]))
        for p in order:
            cells = [str(s.sens[p]).replace("|", "\\|") if p in s.sens else "-" for s in st]
            lines.append(f"| {p} | " + " | ".join(cells) + " |")
        lines += ["", "Most influential per controller: " + ", ".join(
            f"{label(name)} {p} ({by_name[name].sens[p]})" for name, p in tops.items()
        ) + "."]  # fmt: skip
    lines += ["", "## Supervision on healthy plants", "", *supervision_lines(rows, healthy), ""]
    lines += ["", "![ECDF of J_IAE](ecdf.png)", ""]
    if tops:
        lines += ["![J_IAE against each controller's most influential parameter]"
                  "(sensitivity.png)", ""]  # fmt: skip
    _figures(out, rows, st, tops)
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path


def _figures(out: Path, rows: list[dict[str, Any]], st: list[ControllerStats],
             tops: dict[str, str]) -> None:  # fmt: skip
    """ecdf.png, and sensitivity.png (sensitivity_figure)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for s in st:
        j = np.sort([rad2deg(r["j_iae_rad"]) for r in rows if r["controller"] == s.name])
        ax.step(j, np.arange(1, len(j) + 1) / len(j), where="post", label=label(s.name))
    ax.legend()
    _axes(ax, "J_IAE [deg]", "share of draws at or below")
    _save(fig, out / "ecdf.png")
    if tops:
        _save(sensitivity_figure(rows, st, tops), out / "sensitivity.png")


def sensitivity_figure(rows: list[dict[str, Any]], st: list[ControllerStats],
                       tops: dict[str, str]) -> plt.Figure:  # fmt: skip
    """A panel per controller (its own J_IAE scale): J_IAE against the parameter `tops`
    names for it (the one it is most sensitive to, in SI units), with the median of
    J_IAE over bins of the parameter."""
    cols = min(3, len(tops))
    fig, axes = plt.subplots(math.ceil(len(tops) / cols), cols, squeeze=False,
                             figsize=(4.2 * cols, 3.2 * math.ceil(len(tops) / cols)))  # fmt: skip
    by_name = {s.name: s for s in st}
    for ax, (name, p) in zip(axes.flat, tops.items(), strict=False):
        mine = [r for r in rows if r["controller"] == name and math.isfinite(r["j_iae_rad"])]
        x = np.array([r[p] for r in mine])
        j = rad2deg(np.array([r["j_iae_rad"] for r in mine]))
        ax.scatter(x, j, s=6, alpha=0.5, color="tab:blue", linewidths=0)
        mid, med = _binned_median(x, j)
        ax.plot(mid, med, "k-", lw=1.5)
        sens = by_name[name].sens[p]
        on = "|x - x0|" if sens.distance else "x"
        ax.set_title(f"{label(name)}: Spearman {sens.rho:+.2f} on {on}", fontsize=9)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))  # 1e-3 rad: no overlap
        _axes(ax, f"{p} [{UNITS[p]}]", "J_IAE [deg]")
    for ax in axes.flat[len(tops) :]:
        ax.set_axis_off()
    return fig


def _binned_median(x: np.ndarray, j: np.ndarray, bins: int = 10) -> tuple[np.ndarray, ...]:
    """The median of `j` in each of `bins` bins of `x` holding equal shares of the draws,
    at each bin's median x."""
    parts = np.array_split(np.argsort(x, kind="stable"), min(bins, len(x)))
    return tuple(np.array([np.median(v[k]) for k in parts]) for v in (x, j))


def _axes(ax: plt.Axes, xlabel: str, ylabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def _save(fig: plt.Figure, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
