"""What the rig's I/O does to signals: encoder counts and amplifier volts.

One definition of every conversion between the device's units (encoder counts, board
command volts) and the controller's (rad, motor volts), shared by the device simulator
and the service backends.
"""

import math
from dataclasses import dataclass

from heli_hil.elementwise import rounded

IndexLatch = tuple[int, float]  # an encoder's index latch: (pulses seen, 1-255 cycling; rad)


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
        return self.sign * rounded(angle / self.rad_per_count)

    def angle(self, counts: int) -> float:
        """The angle in rad that `counts` stands for."""
        return self.sign * counts * self.rad_per_count


# Rated output voltage of each amplifier model heli_hil knows, from its datasheet
# (docs/hardware.md, *The vendor facts*). A config names the model; the rating
# is never a free number, so no config can drive a motor past its amplifier.
AMPLIFIER_RATINGS_V: dict[str, float] = {
    "UPM-24-05": 24.0,  # Quanser UPM, 24 V / 5 A: the 2-DOF helicopter's pitch motor
    "UPM-15-03": 15.0,  # Quanser UPM, 15 V / 3 A: its yaw motor
}
UPM_CABLE_GAINS = (1, 3, 5)  # the gain cables a Quanser UPM takes (board volts to motor volts)


@dataclass(frozen=True, slots=True)
class AmplifierSpec:
    """A Quanser UPM channel: board volts times gain, saturating at +-max motor volts."""

    gain: float
    max_motor_volts: float

    def clip(self, motor_volts: float) -> float:
        """What the amplifier can drive of `motor_volts`: its rails."""
        return min(self.max_motor_volts, max(-self.max_motor_volts, motor_volts))

    def motor_volts(self, board_volts: float) -> float:
        """Motor voltage the amplifier drives for a board command, with saturation."""
        return self.clip(board_volts * self.gain)

    def saturates(self, board_volts: float) -> bool:
        """Whether a board command asks for more than the amplifier's rails."""
        return abs(board_volts * self.gain) > self.max_motor_volts

    def board_volts(self, motor_volts: float) -> float:
        """Board command that asks for `motor_volts` at the motor."""
        return motor_volts / self.gain


@dataclass(frozen=True, slots=True)
class RigIO:
    """The rig's two channels: encoder counts (zeroed at the rest pose, as the board's
    counters are at power-up) to angles in rad, and motor volts to board volts."""

    pitch_encoder: EncoderSpec
    yaw_encoder: EncoderSpec
    pitch_amp: AmplifierSpec
    yaw_amp: AmplifierSpec
    rest_pose: tuple[float, float]  # rad, where the counters read zero

    def counts(self, theta: float, psi: float) -> tuple[int, int]:
        """What the encoders read at (theta, psi)."""
        return (
            self.pitch_encoder.counts(theta - self.rest_pose[0]),
            self.yaw_encoder.counts(psi - self.rest_pose[1]),
        )

    def index_latches(
        self, events: tuple[int, int], counts: tuple[int, int]
    ) -> tuple[IndexLatch | None, IndexLatch | None]:
        """Each encoder's index latch as (pulses seen, the angle it latched, rad, modulo a
        revolution); None for an encoder whose pulse count is 0 (no pulse yet)."""
        encoders = (self.pitch_encoder, self.yaw_encoder)
        p, y = (
            (e, rest + enc.angle(c)) if e else None
            for e, c, enc, rest in zip(events, counts, encoders, self.rest_pose, strict=True)
        )
        return p, y

    def angles(self, pitch_counts: int, yaw_counts: int) -> tuple[float, float]:
        """The angles (rad) that encoder readings stand for."""
        return (
            self.rest_pose[0] + self.pitch_encoder.angle(pitch_counts),
            self.rest_pose[1] + self.yaw_encoder.angle(yaw_counts),
        )

    def board_volts(self, u: tuple[float, float]) -> tuple[float, float]:
        """Board command for motor volts u (pitch, yaw)."""
        return self.pitch_amp.board_volts(u[0]), self.yaw_amp.board_volts(u[1])

    def motor_volts(self, board: tuple[float, float]) -> tuple[float, float]:
        """Motor volts the amplifiers drive for a board command, with saturation."""
        return self.pitch_amp.motor_volts(board[0]), self.yaw_amp.motor_volts(board[1])

    def clip(self, motor: tuple[float, float]) -> tuple[float, float]:
        """What the amplifiers can drive of motor volts (pitch, yaw): their rails."""
        return self.pitch_amp.clip(motor[0]), self.yaw_amp.clip(motor[1])

    def saturated(self, board: tuple[float, float]) -> tuple[bool, bool]:
        """Per channel, whether a board command asks for more than the rails."""
        return self.pitch_amp.saturates(board[0]), self.yaw_amp.saturates(board[1])
