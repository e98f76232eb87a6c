"""The voltage clamp that sits below every controller, in one place.

Every path from a controller to a plant or an amplifier goes through `VoltageClamp`:
it refuses non-finite commands and limits each channel to its configured bound.
"""

import math
from dataclasses import dataclass


class NonFiniteCommand(RuntimeError):
    """A controller produced NaN or infinity; the caller must go to the safe state."""


@dataclass(frozen=True, slots=True)
class VoltageClamp:
    """Motor-voltage limits (pitch, yaw) in volts, symmetric about zero."""

    pitch_max: float
    yaw_max: float

    def apply(self, u: tuple[float, float]) -> tuple[float, float]:
        """`u` limited to the clamps; raises NonFiniteCommand on NaN or infinity."""
        up, uy = u
        if not (math.isfinite(up) and math.isfinite(uy)):
            raise NonFiniteCommand(f"controller output is not finite: ({up}, {uy}) V")
        pm, ym = self.pitch_max, self.yaw_max
        return (
            pm if up > pm else -pm if up < -pm else up,
            ym if uy > ym else -ym if uy < -ym else uy,
        )
