"""The one interface the service flies the rig through. The CAN backend implements it on
the device protocol; a hardware backend for Q2-style boards implements the same class.
Nothing transport-specific lives above it."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any


class BackendError(RuntimeError):
    """The rig cannot be reached or refuses, with what to do in one line."""


@dataclass(frozen=True, slots=True)
class Sample:
    """The newest encoder sample: angles in rad, its counter, and its age in s."""

    angles: tuple[float, float]
    counter: int
    age_s: float


@dataclass
class BackendStatus:
    """What the rig reports about itself."""

    enabled: bool = False
    watchdog_expired: bool = False
    saturated: tuple[bool, bool] = (False, False)
    motor_volts: tuple[float, float] = (0.0, 0.0)
    rejected: int = 0
    dropped: int = 0
    heartbeat_age_s: float = float("inf")
    extra: dict[str, Any] = field(default_factory=dict)


class Backend(ABC):
    """Open/arm, read the latest sample, write motor volts, disarm to the safe state."""

    @abstractmethod
    def open(self) -> None:
        """Connect and wait for the rig's heartbeat; BackendError if there is none."""

    @abstractmethod
    def arm(self) -> None:
        """Enable the amplifiers (outputs at 0 V)."""

    @abstractmethod
    def read_sample(self) -> Sample:
        """The newest sample (in lockstep: the one answering the last command)."""

    @abstractmethod
    def write(self, motor_volts: tuple[float, float]) -> None:
        """Command motor volts (already clamped by the caller)."""

    @abstractmethod
    def disarm(self) -> None:
        """0 V on both channels, amplifiers disabled. Must be safe to call at any time."""

    @abstractmethod
    def status(self) -> BackendStatus:
        """The rig's latest self-report."""

    @abstractmethod
    def close(self) -> None:
        """Release the transport (after disarm)."""
