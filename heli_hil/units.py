"""The one place where degrees meet radians.

Everything inside the package is SI with angles in radians; degrees appear only at
user-facing edges (reference specs, config angles, plots, tables) and are converted
here.
"""

import math

RAD_PER_DEG = math.pi / 180.0
DEG_PER_RAD = 180.0 / math.pi


def deg2rad(value_deg: float) -> float:
    """Degrees to radians."""
    return value_deg * RAD_PER_DEG


def rad2deg(value_rad: float) -> float:
    """Radians to degrees (also works element-wise on numpy arrays)."""
    return value_rad * DEG_PER_RAD


def deg2_to_rad2(variance_deg2: float) -> float:
    """A variance in deg^2 to rad^2."""
    return variance_deg2 * RAD_PER_DEG * RAD_PER_DEG
