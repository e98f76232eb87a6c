"""Paper-style figures (PNG) from simulation or HIL time series; degrees on the axes.
The paper's figures (docs/paper.md) have the data they plot beside them, in the units
of their axes: a CSV of the same name."""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from heli_hil.csvio import write_columns
from heli_hil.metrics import j_e
from heli_hil.tools.simulate import SimResult
from heli_hil.units import rad2deg

LABELS = {
    "lqr": "LQR",
    "oflc": "OFLC",
    "ipd": "iPD",
    "ipd_mfsmc": "iPD-MFSMC",
    "ipd_mfdc": "iPD-MFDDC",
}


def label(name: str) -> str:
    return LABELS.get(name, name)


MODEL_FREE = ("ipd", "ipd_mfsmc", "ipd_mfdc")
PAPER_COLORS = {"lqr": "tab:blue", "oflc": "tab:red"}  # Figs. 8-13; model-free: green


def _save(fig: plt.Figure, path: Path, data: dict[str, np.ndarray] | None = None) -> Path:
    """The figure as PNG, and with `data` (the series it plots, each column named with
    the unit of its axis) the CSV of the same name beside it."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    if data is not None:
        write_columns(path.with_suffix(".csv"), data)
    return path


def tracking_figure(runs: Sequence[SimResult], path: Path) -> Path:
    """Pitch and yaw against their reference, the (psi, theta) plane, errors and J_e."""
    fig, ax = plt.subplots(3, 2, figsize=(11, 10))
    ref = runs[0].data
    t = runs[0].t
    ax[0, 0].plot(t, rad2deg(ref["theta_ref"]), "k--", lw=1, label="reference")
    ax[0, 1].plot(t, rad2deg(ref["psi_ref"]), "k--", lw=1, label="reference")
    ax[1, 0].plot(
        rad2deg(ref["psi_ref"]), rad2deg(ref["theta_ref"]), "k--", lw=1, label="reference"
    )
    for r in runs:
        (th, ps), name = (rad2deg(a) for a in r.angles()), label(r.controller)
        et, ep = (rad2deg(e) for e in r.errors())
        ax[0, 0].plot(r.t, th, lw=1, label=name)
        ax[0, 1].plot(r.t, ps, lw=1, label=name)
        ax[1, 0].plot(ps, th, lw=0.8, label=name)
        ax[1, 1].plot(r.t, et, lw=0.8, label=f"{name} pitch")
        ax[2, 0].plot(r.t, ep, lw=0.8, label=f"{name} yaw")
        ax[2, 1].plot(r.t, j_e(et, ep), lw=0.6, label=name)
    titles = [
        ("pitch theta [deg]", "t [s]"),
        ("yaw psi [deg]", "t [s]"),
        ("theta [deg]", "psi [deg]"),
        ("pitch error [deg]", "t [s]"),
        ("yaw error [deg]", "t [s]"),
        ("J_e, eq. (62) [log10 deg]", "t [s]"),
    ]
    for a, (yl, xl) in zip(ax.flat, titles, strict=True):
        a.set_ylabel(yl)
        a.set_xlabel(xl)
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"{runs[0].reference}, {runs[0].scenario} scenario")
    return _save(fig, path)


def voltage_figure(runs: Sequence[SimResult], path: Path) -> Path:
    """Applied motor voltages of each run (pitch, yaw)."""
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for r in runs:
        ax[0].plot(r.t, r.data["u_theta"], lw=0.6, label=f"{label(r.controller)} ({r.scenario})")
        ax[1].plot(r.t, r.data["u_psi"], lw=0.6, label=f"{label(r.controller)} ({r.scenario})")
    ax[0].set_ylabel("V_theta [V]")
    ax[1].set_ylabel("V_psi [V]")
    ax[1].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"motor voltages, {runs[0].reference}")
    return _save(fig, path)


def step_figure(runs: Sequence[SimResult], path: Path, signal: str) -> Path:
    """Figs. 6-7 layout: one row per controller, pitch and yaw columns, each scenario a
    curve. `signal` is 'output' (angles, Fig. 6) or 'input' (voltages, Fig. 7)."""
    names = list(dict.fromkeys(r.controller for r in runs))
    fig, ax = plt.subplots(
        len(names), 2, figsize=(11, 2.3 * len(names)), sharex=True, squeeze=False
    )
    unit = "deg" if signal == "output" else "v"
    data = {"t_s": runs[0].t}
    for r in runs:
        row = names.index(r.controller)
        d = r.data
        if signal == "output":
            series = tuple(rad2deg(a) for a in r.angles())
            refs = (rad2deg(d["theta_ref"]), rad2deg(d["psi_ref"]))
            data |= {"theta_ref_deg": refs[0], "psi_ref_deg": refs[1]}
            for col in (0, 1):
                ax[row, col].plot(r.t, refs[col], "b-", lw=0.8)
        else:
            series = (d["u_theta"], d["u_psi"])
        data |= {f"{r.controller}_{r.scenario}_{a}_{unit}": v
                 for a, v in zip(("theta", "psi"), series, strict=True)}  # fmt: skip
        color = "r" if r.scenario != "nominal" else "g"
        for col in (0, 1):
            ax[row, col].plot(r.t, series[col], color, lw=0.8, label=r.scenario)
    unit = "[deg]" if signal == "output" else "[V]"
    for row, name in enumerate(names):
        ax[row, 0].set_ylabel(f"{label(name)}\npitch {unit}")
        ax[row, 1].set_ylabel(f"yaw {unit}")
        for col in (0, 1):
            tag = "abcdefghij"[row] if row < 10 else str(row + 1)
            ax[row, col].set_title(f"({tag}{col + 1}) {label(name)}", fontsize=8)
            ax[row, col].grid(alpha=0.3)
            ax[row, col].legend(fontsize=7)
    ax[-1, 0].set_xlabel("t [s]")
    ax[-1, 1].set_xlabel("t [s]")
    return _save(fig, path, data)


def jiae_bars(table: dict[str, float], title: str, path: Path,
              band: dict[str, tuple[float, float]] | None = None) -> Path:  # fmt: skip
    """J_IAE per controller (degrees), as Figs. 9, 11 and 14, with its (min, max) band
    over the seeds where given; the bars' CSV beside it."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = list(table)
    err = None
    if band is not None:
        err = [[table[n] - band[n][0] for n in names], [band[n][1] - table[n] for n in names]]
    ax.bar([label(n) for n in names], [table[n] for n in names], yerr=err, capsize=3,
           color="tab:blue")  # fmt: skip
    for i, n in enumerate(names):
        ax.text(i, table[n], f"{table[n]:.3f}", ha="center", va="bottom", fontsize=8)
    ax.set_ylabel("J_IAE, eq. (63) [deg]")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    with path.with_suffix(".csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("controller", "j_iae_deg", "j_iae_min_deg", "j_iae_max_deg"))
        for n in names:
            lo, hi = band[n] if band is not None else (table[n], table[n])
            w.writerow((label(n), f"{table[n]:.6g}", f"{lo:.6g}", f"{hi:.6g}"))
    return _save(fig, path)


def ecdf_pair(before: Sequence[float], after: Sequence[float], path: Path, name: str) -> Path:
    """The ECDF of J_IAE (rad in, deg on the axis) before and after a tuning."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for j, what in ((before, "shipped"), (after, "tuned")):
        x = sorted(rad2deg(v) for v in j)
        ax.step(x, [(i + 1) / len(x) for i in range(len(x))], where="post",
                label=f"{name}, {what}")  # fmt: skip
    ax.set_xlabel("J_IAE [deg]")
    ax.set_ylabel("share of draws at or below")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(fig, path)


def _je_panel(ax: plt.Axes, runs: dict[str, SimResult], data: dict[str, np.ndarray]) -> None:
    """J_e of eq. (62) over time, in log10 deg, as panel (d) of Figs. 8, 10, 12, 13: LQR
    blue, OFLC red, the mean of the model-free controllers' J_e green."""
    t = next(iter(runs.values())).t
    je = {c: j_e(*(rad2deg(e) for e in r.errors())) for c, r in runs.items()}
    for c in ("lqr", "oflc"):
        if c in je:
            ax.plot(t, je[c], color=PAPER_COLORS[c], lw=0.6, label=label(c))
            data[f"{c}_je_log10deg"] = je[c]
    mf = [je[c] for c in MODEL_FREE if c in je]
    if mf:
        mean = np.mean(mf, axis=0)
        ax.plot(t, mean, color="tab:green", lw=0.6, label="model-free (mean)")
        data["model_free_mean_je_log10deg"] = mean
    ax.set_xlabel("t [s]")
    ax.set_ylabel("J_e, eq. (62) [log10 deg]")
    ax.set_title("(d)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _paper_panels(runs: Sequence[SimResult]) -> tuple[dict[str, SimResult], list[str]] | None:
    by = {r.controller: r for r in runs}
    mf = [c for c in MODEL_FREE if c in by]
    return (by, mf) if mf else None


def _against_baselines(
    axes: np.ndarray,
    by: dict[str, SimResult],
    mf: list[str],
    series: Callable[[str], tuple[np.ndarray, np.ndarray]],
    xlabel: str,
    ylabel: str,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """Panels (a)-(c) of Figs. 8, 10, 12, 13: one per model-free controller (green)
    against LQR (blue) and OFLC (red), `series(c)` giving controller c's (x, y), over the
    reference (black, dashed) when given; the panels left unused are blanked."""  # fmt: skip
    for ax, c, tag in zip(axes.flat, mf, "abc", strict=False):
        if reference is not None:
            ax.plot(*reference, "k--", lw=1, label="reference")
        for b in ("lqr", "oflc"):
            if b in by:
                ax.plot(*series(b), color=PAPER_COLORS[b], lw=0.7, label=label(b))
        ax.plot(*series(c), color="tab:green", lw=0.7, label=label(c))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"({tag}) {label(c)}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.flat[len(mf) : 3]:
        ax.set_axis_off()


def plane_figure(runs: Sequence[SimResult], path: Path) -> Path | None:
    """Figs. 8 and 10: the pitch-yaw plane, one panel per model-free controller (green)
    against LQR (blue) and OFLC (red) and the reference (black), yaw psi [deg] across
    and pitch theta [deg] up; panel (d) J_e over time. None without a model-free run."""
    got = _paper_panels(runs)
    if got is None:
        return None
    by, mf = got
    fig, axes = plt.subplots(2, 2, figsize=(10, 8.5))
    first = next(iter(by.values()))
    t, d = first.t, first.data
    data = {"t_s": t, "theta_ref_deg": rad2deg(d["theta_ref"]),
            "psi_ref_deg": rad2deg(d["psi_ref"])}  # fmt: skip
    for c, r in by.items():
        th, ps = (rad2deg(a) for a in r.angles())
        data |= {f"{c}_theta_deg": th, f"{c}_psi_deg": ps}
    _against_baselines(
        axes, by, mf, lambda c: (data[f"{c}_psi_deg"], data[f"{c}_theta_deg"]),
        "yaw psi [deg]", "pitch theta [deg]", (data["psi_ref_deg"], data["theta_ref_deg"]),
    )  # fmt: skip
    _je_panel(axes[1, 1], by, data)
    fig.suptitle(f"{first.reference}, {first.scenario} scenario")
    return _save(fig, path, data)


def error_figure(runs: Sequence[SimResult], path: Path, axis: str) -> Path | None:
    """Figs. 12 (`axis` 'pitch') and 13 ('yaw'): that axis' tracking error [deg] over
    time, one panel per model-free controller (green) against LQR (blue) and OFLC (red);
    panel (d) J_e over time (eq. 62 takes both errors: the same in both figures)."""
    got = _paper_panels(runs)
    if got is None:
        return None
    by, mf = got
    which = 0 if axis == "pitch" else 1
    col = "e_theta_deg" if axis == "pitch" else "e_psi_deg"
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    first = next(iter(by.values()))
    data = {"t_s": first.t}
    for c, r in by.items():
        data[f"{c}_{col}"] = rad2deg(r.errors()[which])
    _against_baselines(
        axes, by, mf, lambda c: (first.t, data[f"{c}_{col}"]),
        "t [s]", f"{axis} error {'e_theta' if which == 0 else 'e_psi'} [deg]",
    )  # fmt: skip
    _je_panel(axes[1, 1], by, data)
    fig.suptitle(f"{first.reference}, {first.scenario} scenario: {axis} tracking error")
    return _save(fig, path, data)
