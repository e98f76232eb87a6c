"""The columns of a flight's log: one schema for the service's `--log` (HIL), the
offline runs (`heli-experiment run --out`, the campaigns' flights) and the MFDDC
training data read from either (docs/service.md, *The log*). SI units, rad."""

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
