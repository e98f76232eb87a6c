"""What the rig's I/O does to signals: encoder counts and amplifier volts.

One definition of every conversion between the device's units (encoder counts, board
command volts) and the controller's (rad, motor volts), shared by the device simulator
and the service backends.
"""

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class EncoderSpec:
    """A quadrature encoder: counts per revolution and the sign of counting."""

    counts_per_rev: int
    sign: int  # +1 or -1 (Quanser's pitch encoder counts down as the nose goes up)

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / self.counts_per_rev

    def counts(self, angle: float) -> int:
        """The count an ideal encoder shows at `angle` rad (from its zero)."""
        return self.sign * round(angle / self.rad_per_count)

    def angle(self, counts: int) -> float:
        """The angle in rad that `counts` stands for."""
        return self.sign * counts * self.rad_per_count

    def quantise(self, angle: float) -> float:
        """The angle as the encoder resolves it."""
        return self.angle(self.counts(angle))


@dataclass(frozen=True, slots=True)
class AmplifierSpec:
    """A Quanser UPM channel: board volts times gain, saturating at +-max motor volts."""

    gain: float
    max_motor_volts: float

    def motor_volts(self, board_volts: float) -> float:
        """Motor voltage the amplifier drives for a board command, with saturation."""
        v = board_volts * self.gain
        return min(self.max_motor_volts, max(-self.max_motor_volts, v))

    def board_volts(self, motor_volts: float) -> float:
        """Board command that asks for `motor_volts` at the motor."""
        return motor_volts / self.gain
