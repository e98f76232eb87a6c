"""The columns of a flight's log: one schema for the service's `--log` (HIL), the
offline runs (`heli-experiment run --out`, the campaigns' flights) and the MFDDC
training data read from either (docs/service.md, *The log*). SI units, rad."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from heli_hil.controller import Pair
    from heli_hil.references import RefSample

LOG_COLUMNS = (  # every log; then the controller's internals, by name
    "t",  # the cycle's time, s: k times the period
    "k",  # the cycle's index (a real-time loop's missed cycles have no row)
    "theta",  # measured angles: what the controller flew on
    "psi",
    "theta_ref",
    "psi_ref",
    "u_cmd_theta",  # the controller's volts
    "u_cmd_psi",
    "u_theta",  # the volts applied, after the clamps (and on the rig the slew limit)
    "u_psi",
)
TRUE_COLUMNS = ("theta_true", "psi_true")  # offline only: the plant's true angles


def log_row(t: float, k: int, y: Pair, r: RefSample, u_cmd: Pair, u: Pair) -> tuple[float, ...]:
    """A cycle's row of LOG_COLUMNS."""
    return (t, k, y[0], y[1], r.pos[0], r.pos[1], u_cmd[0], u_cmd[1], u[0], u[1])
