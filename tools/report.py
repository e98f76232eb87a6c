"""The markdown report of a controller comparison: J_IAE tables, the paper's claims
checked against this run, and the figures."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from heli_hil.metrics import j_iae
from heli_hil.references import TRACKING
from heli_hil.tools.figures import label
from heli_hil.tools.simulate import SimResult
from heli_hil.units import rad2deg

PAPER_GAIN_OVER_IPD = {  # Section V-D: improvement over iPD reported in the paper, %
    ("ipd_mfsmc", "circle"): 5.41,
    ("ipd_mfdc", "circle"): 9.48,
    ("ipd_mfsmc", "square"): 4.93,
    ("ipd_mfdc", "square"): 5.27,
    ("ipd_mfsmc", "harmonic"): 5.58,
    ("ipd_mfdc", "harmonic"): 9.68,
}


def jiae_deg(run: SimResult, t_from: float = 0.0) -> float:
    """J_IAE (eq. 63) in degrees, over [t_from, T]."""
    m = run.t >= t_from
    et, ep = run.errors()
    return rad2deg(j_iae(run.t[m], et[m], ep[m]))


def jiae_table(runs: Sequence[SimResult], t_from: float = 0.0) -> dict[str, dict[str, float]]:
    """{reference: {controller: J_IAE deg}} for the given runs."""
    out: dict[str, dict[str, float]] = {}
    for r in runs:
        out.setdefault(r.reference, {})[r.controller] = jiae_deg(r, t_from)
    return out


Band = tuple[float, float, float]  # median, min, max


def band_table(runs: Sequence[SimResult]) -> dict[str, dict[str, Band]]:
    """{reference: {controller: (median, min, max) of J_IAE deg}} over the runs' seeds."""
    values: dict[str, dict[str, list[float]]] = {}
    for r in runs:
        values.setdefault(r.reference, {}).setdefault(r.controller, []).append(jiae_deg(r))
    return {
        ref: {c: (float(np.median(v)), min(v), max(v)) for c, v in row.items()}
        for ref, row in values.items()
    }


def medians(table: dict[str, dict[str, Band]]) -> dict[str, dict[str, float]]:
    return {ref: {c: b[0] for c, b in row.items()} for ref, row in table.items()}


def _cell(value: float | Band) -> str:
    if isinstance(value, tuple):
        return f"{value[0]:.3f} [{value[1]:.3f}-{value[2]:.3f}]"
    return f"{value:.3f}"


def markdown_table(
    table: dict[str, dict[str, float]] | dict[str, dict[str, Band]], rows: str = "controller"
) -> str:
    """Controllers (or what `rows` names) as rows, references as columns, J_IAE in
    degrees (or a median with its [min-max] band)."""
    refs = list(table)
    ctrls = list(dict.fromkeys(c for ref in refs for c in table[ref]))
    lines = [f"| {rows} | " + " | ".join(refs) + " |", "|---" * (len(refs) + 1) + "|"]
    for c in ctrls:
        cells = [_cell(table[ref][c]) if c in table[ref] else "-" for ref in refs]
        lines.append(f"| {label(c)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def claims(table: dict[str, dict[str, float]]) -> list[str]:
    """The paper's J_IAE claims (Section V-D) checked against `table`, one line each."""
    lines = []
    for ref in TRACKING:
        row = table.get(ref)
        if not row:
            continue
        base = [c for c in ("lqr", "oflc") if c in row]
        for mf in ("ipd", "ipd_mfsmc", "ipd_mfdc"):
            if mf not in row or not base:
                continue
            beats = all(row[mf] < row[b] for b in base)
            vs = ", ".join(f"{label(b)} {row[b]:.3f}" for b in base)
            verdict = "holds" if beats else "does NOT hold"
            lines.append(f"- {ref}: {label(mf)} ({row[mf]:.3f} deg) lower than {vs}: **{verdict}**")
        if "ipd" in row:
            for comp in ("ipd_mfsmc", "ipd_mfdc"):
                if comp in row:
                    gain = 100.0 * (row["ipd"] - row[comp]) / row["ipd"]
                    paper = PAPER_GAIN_OVER_IPD[(comp, ref)]
                    lines.append(
                        f"- {ref}: {label(comp)} vs iPD: {gain:+.2f} % here (paper: +{paper:.2f} %)"
                    )
    return lines


def robustness_table(
    uncertain: dict[str, dict[str, float]], nominal: dict[str, dict[str, float]]
) -> dict[str, dict[str, float]]:
    """J_IAE(uncertain) / J_IAE(nominal) per reference and controller: how much each
    controller loses to the Section V-C perturbation (1 = nothing)."""
    return {
        ref: {c: uncertain[ref][c] / nominal[ref][c] for c in uncertain[ref] if c in nominal[ref]}
        for ref in uncertain
        if ref in nominal
    }


def max_voltages(runs: Sequence[SimResult]) -> tuple[float, float]:
    """Largest applied |V_theta|, |V_psi| over all runs."""
    return (
        max(float(abs(r.data["u_theta"]).max()) for r in runs),
        max(float(abs(r.data["u_psi"]).max()) for r in runs),
    )
