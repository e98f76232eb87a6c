"""Paper-style figures (PNG) from simulation or HIL time series; degrees on the axes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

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


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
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
    for r in runs:
        row = names.index(r.controller)
        d = r.data
        if signal == "output":
            series = tuple(rad2deg(a) for a in r.angles())
            refs = (rad2deg(d["theta_ref"]), rad2deg(d["psi_ref"]))
            for col in (0, 1):
                ax[row, col].plot(r.t, refs[col], "b-", lw=0.8)
        else:
            series = (d["u_theta"], d["u_psi"])
        color = "r" if r.scenario != "nominal" else "g"
        for col in (0, 1):
            ax[row, col].plot(r.t, series[col], color, lw=0.8, label=r.scenario)
    unit = "[deg]" if signal == "output" else "[V]"
    for row, name in enumerate(names):
        ax[row, 0].set_ylabel(f"{label(name)}\npitch {unit}")
        ax[row, 1].set_ylabel(f"yaw {unit}")
        for col in (0, 1):
            ax[row, col].grid(alpha=0.3)
            ax[row, col].legend(fontsize=7)
    ax[-1, 0].set_xlabel("t [s]")
    ax[-1, 1].set_xlabel("t [s]")
    return _save(fig, path)


def jiae_bars(table: dict[str, float], title: str, path: Path) -> Path:
    """J_IAE per controller (degrees), as Figs. 9, 11 and 14."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = list(table)
    ax.bar([label(n) for n in names], [table[n] for n in names], color="tab:blue")
    for i, n in enumerate(names):
        ax.text(i, table[n], f"{table[n]:.3f}", ha="center", va="bottom", fontsize=8)
    ax.set_ylabel("J_IAE, eq. (63) [deg]")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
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
