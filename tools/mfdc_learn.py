"""Learning the iPD-MFDDC compensator from a training-data file (Section IV), and the
checks a learned compensator must pass before it is written (docs/mfdc.md, *What the
trainer refuses*): data that explores, no stop or clamp contact, error dynamics that are
stable and damped, and a critic that predicts held-out data.

The policy iteration itself (tools.irl) knows nothing of helicopters; this module maps
the error state of the iPD loop onto its bases and judges the result on this loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from heli_hil.config import Config, MfdcTrainConfig
from heli_hil.controllers.ipd import IpdParams
from heli_hil.controllers.weights import Weights
from heli_hil.safety import AT_CLAMP
from heli_hil.tools.irl import (
    Basis,
    Equations,
    IterationReport,
    TrainingError,
    TrainingResult,
    bellman_residual,
    policy_iteration,
)
from heli_hil.tools.mfdc_data import STATE_COLUMNS, TrainingData
from heli_hil.units import rad2deg


def basis_of(tcfg: MfdcTrainConfig) -> tuple[list[int], Basis]:
    """The columns of the error state the training uses (those named in either basis),
    and the bases as indices into those columns."""
    named = set(tcfg.value_states) | set(tcfg.policy_states)
    cols = [i for i, s in enumerate(STATE_COLUMNS) if s in named]
    pos = {STATE_COLUMNS[c]: i for i, c in enumerate(cols)}
    basis = Basis(
        tuple(pos[s] for s in tcfg.value_states), tuple(pos[s] for s in tcfg.policy_states)
    )
    return cols, basis


def prepared(
    data: TrainingData, tcfg: MfdcTrainConfig, span: tuple[float, float], what: str
) -> TrainingData:
    """The samples of `span` with the error state the training uses: the gap-free
    stretch around it, zero-phase filtered if configured, then cut to the span."""
    seg = data.segment(*span, what)
    if tcfg.derivative == "zero_phase":
        seg = seg.zero_phase(tcfg.derivative_cutoff_hz)
    return seg.window(*span, what)


def _costs(tcfg: MfdcTrainConfig, cols: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Q over the columns used, and R."""
    return np.diag(np.asarray(tcfg.q)[cols]), np.diag(tcfg.r)


def train(
    data: TrainingData,
    tcfg: MfdcTrainConfig,
    report: Callable[[IterationReport], None] | None = None,
) -> tuple[Weights, TrainingResult]:
    """Policy iteration on the configured window; weights as 2 rows over STATE_COLUMNS."""
    win = prepared(data, tcfg, tcfg.window_s, "training window")
    cols, basis = basis_of(tcfg)
    q, r = _costs(tcfg, cols)
    policy_cols = [cols[i] for i in basis.policy_states]
    w0 = np.array(tcfg.initial_policy).T[policy_cols]  # (K_u, m)
    res = policy_iteration(
        win.x[:, cols], win.u_behaviour, data.dt, basis, q, r, w0,
        tolerance=tcfg.tolerance, max_iterations=tcfg.max_iterations,
        max_condition=tcfg.max_condition, report=report,
    )  # fmt: skip
    full = np.zeros((2, len(STATE_COLUMNS)))
    full[:, policy_cols] = res.w_u.T
    return (tuple(full[0]), tuple(full[1])), res


# -- the checks -------------------------------------------------------------------------
AXES = ("pitch", "yaw")


def check_data(data: TrainingData, cfg: Config) -> dict[str, float]:
    """Before training: the training window must explore (a behaviour input that the
    compensator's own basis does not explain) and be free of stop and clamp contact.
    Returns the figures; TrainingError names what fails."""
    tcfg, checks = cfg.mfdc.train, cfg.mfdc.train.checks
    win = data.window(*tcfg.window_s)  # as recorded: the online state the compensator saw
    cols, basis = basis_of(tcfg)
    policy_cols = [cols[i] for i in basis.policy_states]
    u_b = win.u_behaviour
    rms = np.sqrt(np.mean(u_b**2, axis=0))
    if np.any(rms == 0.0):
        axis = AXES[int(np.argmin(rms))]
        raise TrainingError(
            f"the {axis} behaviour input u - u_mfc is zero in the training window: closed-loop "
            "data without probing; collect with `heli-hil --probe`"
        )
    regressors = np.column_stack([win.x[:, policy_cols], np.ones(len(win.t))])
    fit = np.linalg.lstsq(regressors, u_b, rcond=None)[0]
    unexplained = np.sqrt(np.mean((u_b - regressors @ fit) ** 2, axis=0)) / rms
    if np.any(unexplained < checks.min_exploration):
        i = int(np.argmin(unexplained))
        raise TrainingError(
            f"closed-loop-only data: the compensator's own basis explains "
            f"{100 * (1 - unexplained[i]):.1f} % of the {AXES[i]} behaviour input u - u_mfc "
            f"(at most {100 * (1 - checks.min_exploration):.0f} % allowed); collect with "
            "`heli-hil --probe`"
        )
    lo, hi = cfg.rig.si("pitch_stops_deg")
    margin = checks.si("contact_margin_deg")
    pitch = win.y[:, 0]
    near = (pitch <= lo + margin) | (pitch >= hi - margin)
    if near.any():
        at = float(win.t[np.argmax(near)])
        raise TrainingError(
            f"the pitch touches a stop in the training window (first at t = {at:.2f} s, "
            f"{rad2deg(pitch[np.argmax(near)]):.1f} deg): collect with a smaller probe"
        )
    clamps = np.asarray(cfg.safety.max_motor_volts)
    at_clamp = np.abs(win.u) >= AT_CLAMP * clamps
    if at_clamp.any():
        row, i = np.argwhere(at_clamp)[0]
        raise TrainingError(
            f"the {AXES[i]} volts reach their {clamps[i]:g} V clamp in the training window "
            f"(first at t = {win.t[row]:.2f} s): collect with a smaller probe"
        )
    return {
        "exploration_pitch": float(unexplained[0]),
        "exploration_yaw": float(unexplained[1]),
    }


def error_dynamics(weights: Weights, ipd: IpdParams) -> np.ndarray:
    """Eigenvalues of the tracking-error dynamics that the compensator gives on the
    ultra-local model with an exact h-hat: e'' = -k_p e - k_d e' + alpha u_ddc (eq. 12
    plus eq. 43), over (e, e') and, where a weight uses them, the integrals."""
    w = np.asarray(weights)  # (2, 6) over STATE_COLUMNS
    a = np.diag(ipd.alpha)
    top = np.hstack([np.zeros((2, 2)), np.eye(2), np.zeros((2, 2))])
    kp, kd = np.diag(ipd.kp), np.diag(ipd.kd)
    acc = np.hstack([-kp + a @ w[:, 0:2], -kd + a @ w[:, 2:4], a @ w[:, 4:6]])
    integ = np.hstack([np.eye(2), np.zeros((2, 4))])
    full = np.vstack([top, acc, integ])
    n = 6 if np.any(w[:, 4:6]) else 4
    return np.linalg.eigvals(full[:n, :n])


def check_result(
    data: TrainingData, cfg: Config, weights: Weights, result: TrainingResult
) -> dict[str, float]:
    """After training: converged, error dynamics stable and damped, and the critic and
    actor predicting held-out data (eq. 35) as well as a healthy recipe does."""
    tcfg, checks = cfg.mfdc.train, cfg.mfdc.train.checks
    if not result.converged:
        raise TrainingError(
            f"the policy iteration did not converge in {result.iterations} iterations"
        )
    eig = error_dynamics(weights, cfg.controllers.ipd)
    if np.max(eig.real) >= 0:
        raise TrainingError(
            "the learned weights make the tracking-error dynamics unstable (eigenvalue "
            f"{_worst(eig)}; pitch e weight {weights[0][0]:+.3f}, yaw {weights[1][1]:+.3f}): "
            "the data cannot support this compensator"
        )
    damping = float(np.min(-eig.real / np.abs(eig)))
    if damping < checks.min_damping:
        raise TrainingError(
            f"the learned weights leave the tracking-error dynamics damped by {damping:.2f} "
            f"< {checks.min_damping:g} (eigenvalue {_worst(eig)})"
        )
    cols, basis = basis_of(tcfg)
    q, r = _costs(tcfg, cols)
    block = max(1, round(checks.holdout_block_s / data.dt))

    def residual(span: tuple[float, float], what: str) -> float:
        part = prepared(data, tcfg, span, what)
        eq = Equations(part.x[:, cols], part.u_behaviour, data.dt, basis, q, r, block)
        return bellman_residual(eq, result)

    held_out = residual(checks.holdout_s, "held-out window")
    in_window = residual(tcfg.window_s, "training window")
    if held_out > checks.max_holdout_residual:
        raise TrainingError(
            f"the learned critic predicts held-out data {list(checks.holdout_s)} s with a "
            f"residual of {held_out:.3f} (limit {checks.max_holdout_residual:g}; "
            f"{in_window:.3f} on the training window): the weights do not generalise"
        )
    return {"min_damping": damping, "holdout_residual": held_out, "window_residual": in_window}


def _worst(eig: np.ndarray) -> str:
    z = eig[np.argmax(eig.real)]
    return f"{z.real:+.2f}{z.imag:+.2f}j"


@dataclass
class Vetted:
    """A compensator that passed every check, with the figures of each."""

    weights: Weights
    result: TrainingResult
    figures: dict[str, float]


def learn(
    data: TrainingData, cfg: Config, report: Callable[[IterationReport], None] | None = None
) -> Vetted:
    """Check the data, train, check the result: what heli-train-mfdc writes, or a
    TrainingError saying why not."""
    figures = check_data(data, cfg)
    weights, result = train(data, cfg.mfdc.train, report)
    figures |= check_result(data, cfg, weights, result)
    return Vetted(weights, result, figures)
