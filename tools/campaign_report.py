"""The statistics of a Monte Carlo campaign's rows (docs/campaigns.md): per controller the
median, p5-p95 and CVaR95 of J_IAE, the win rate against iPD with a bootstrap
confidence interval, and the rank correlation of J_IAE with each drawn parameter;
DIR/summary.md and the figures. J_IAE of a flight that a health check ended is +inf:
worse than any flight that tracked."""

from __future__ import annotations

import math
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
    rho: dict[str, float]  # Spearman rank correlation with each drawn parameter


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


def stats(rows: list[dict[str, Any]], seed: int) -> list[ControllerStats]:
    """Per controller, over the draws every controller flew (the paired design)."""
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
        rho = {}
        finite = np.isfinite(j)
        for p in params:
            x = np.array([d[i][p] for i in common])
            if finite.sum() > 2:
                r = spearmanr(x[finite], j[finite]).statistic
                rho[p] = float(r) if np.isfinite(r) else 0.0
        qs = (0.05, 0.5, 0.95)  # empirical (inverted CDF): an inf is never interpolated
        p5, med, p95 = np.quantile(j, qs, method="inverted_cdf") if common else (math.nan,) * 3
        out.append(ControllerStats(name, len(common), ends, float(med), float(p5), float(p95),
                                   _cvar(j), win, rho))  # fmt: skip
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


def most_influential(st: list[ControllerStats]) -> str | None:
    """The parameter with the largest mean |rank correlation| over the controllers."""
    names = {p for s in st for p in s.rho}
    if not names:
        return None
    return max(sorted(names), key=lambda p: np.mean([abs(s.rho.get(p, 0.0)) for s in st]))


def write_summary(out: Path, rows: list[dict[str, Any]], st: list[ControllerStats],
                  title: str, healthy: bool) -> Path:  # fmt: skip
    """DIR/summary.md with the figures beside it."""
    params = drawn_columns(rows)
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
    if params:
        lines += ["", "## Sensitivity: Spearman rank correlation of J_IAE with each drawn "
                  "parameter (flights that tracked or hit a stop)", "",
                  "| parameter | " + " | ".join(label(s.name) for s in st) + " |",
                  "|---" * (len(st) + 1) + "|"]  # fmt: skip
        order = sorted(params, key=lambda p: -np.mean([abs(s.rho.get(p, 0.0)) for s in st]))
        for p in order:
            lines.append(f"| {p} | " + " | ".join(f"{s.rho.get(p, 0.0):+.2f}" for s in st) + " |")
        lines += ["", "Most influential per controller: " + ", ".join(
            f"{label(s.name)} {max(s.rho, key=lambda p: abs(s.rho[p]))}" for s in st if s.rho
        ) + "."]  # fmt: skip
    lines += ["", "## Supervision on healthy plants", "", *supervision_lines(rows, healthy), ""]
    lines += ["", "![ECDF of J_IAE](ecdf.png)", ""]
    top = most_influential(st)
    if top is not None:
        lines += [f"![J_IAE against {top}](sensitivity.png)", ""]
    _figures(out, rows, st, top)
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path


def _figures(out: Path, rows: list[dict[str, Any]], st: list[ControllerStats],
             top: str | None) -> None:  # fmt: skip
    fig, ax = plt.subplots(figsize=(7, 4))
    for s in st:
        j = np.sort([rad2deg(r["j_iae_rad"]) for r in rows if r["controller"] == s.name])
        ax.step(j, np.arange(1, len(j) + 1) / len(j), where="post", label=label(s.name))
    _finish(fig, ax, "J_IAE [deg]", "share of draws at or below", out / "ecdf.png")
    if top is None:
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    for s in st:
        mine = [r for r in rows if r["controller"] == s.name and math.isfinite(r["j_iae_rad"])]
        ax.scatter([r[top] for r in mine], [rad2deg(r["j_iae_rad"]) for r in mine], s=8,
                   label=label(s.name))  # fmt: skip
    _finish(fig, ax, top, "J_IAE [deg]", out / "sensitivity.png")


def _finish(fig: plt.Figure, ax: plt.Axes, xlabel: str, ylabel: str, path: Path) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
