"""Reference trajectories with analytic first and second derivatives.

Specs come in degrees from the config (a user-facing edge); samples are in radians.
Circle: eq. (59); harmonic: eqs. (60)-(61); square and step: see docs/design-choices.md.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from pathlib import Path
from typing import NamedTuple

import numpy as np

from heli_hil.config import Config, ConfigError, HarmonicAxis, ReferencesConfig
from heli_hil.units import deg2rad

TWO_PI = 2.0 * math.pi


class RefSample(NamedTuple):
    """Desired (theta, psi) with first and second time derivatives, rad, rad/s, rad/s^2."""

    pos: tuple[float, float]
    vel: tuple[float, float]
    acc: tuple[float, float]


class Reference(ABC):
    """A desired trajectory y_d(t) for (theta, psi)."""

    name: str

    @abstractmethod
    def sample(self, t: float) -> RefSample:
        """y_d, y_d' and y_d'' at time t (s)."""


class Step(Reference):
    """Hold `before` until `at_s`, then `after` (derivatives zero almost everywhere)."""

    name = "step"

    def __init__(self, before: tuple[float, float], after: tuple[float, float], at_s: float):
        self._before, self._after, self._at = before, after, at_s

    def sample(self, t: float) -> RefSample:
        return RefSample(self._after if t >= self._at else self._before, (0.0, 0.0), (0.0, 0.0))


class Circle(Reference):
    """Eq. (59): (theta_d - c_theta)^2 + (psi_d - c_psi)^2 = r^2, traversed at constant
    angular rate from the lowest point, pitch rising while yaw increases."""

    name = "circle"

    def __init__(self, center: tuple[float, float], radius: float, period_s: float):
        self._c, self._r, self._w = center, radius, TWO_PI / period_s

    def sample(self, t: float) -> RefSample:
        r, w = self._r, self._w
        c, s = math.cos(w * t), math.sin(w * t)
        return RefSample(
            (self._c[0] - r * c, self._c[1] + r * s),
            (r * w * s, r * w * c),
            (r * w * w * c, -r * w * w * s),
        )


class Square(Reference):
    """A square of side `side` about `center`, traversed at constant speed from the
    middle of its lowest edge in the same sense as the circle. Velocity is piecewise
    constant; its jumps at the corners are not represented in y_d'' (zero a.e.)."""

    name = "square"

    def __init__(self, center: tuple[float, float], side: float, period_s: float):
        self._c, self._half, self._period = center, side / 2.0, period_s
        self._speed = 4.0 * side / period_s

    def sample(self, t: float) -> RefSample:
        h, v = self._half, self._speed
        # arc length from the start point, along: bottom (+psi), right (+theta), top (-psi),
        # left (-theta), bottom again
        s = (t % self._period) * v
        if s < h:
            off, vel = (-h, s), (0.0, v)
        elif s < 3 * h:
            off, vel = (-h + (s - h), h), (v, 0.0)
        elif s < 5 * h:
            off, vel = (h, h - (s - 3 * h)), (0.0, -v)
        elif s < 7 * h:
            off, vel = (h - (s - 5 * h), -h), (-v, 0.0)
        else:
            off, vel = (-h, -h + (s - 7 * h)), (0.0, v)
        return RefSample((self._c[0] + off[0], self._c[1] + off[1]), vel, (0.0, 0.0))


class _HarmonicSum:
    """offset + sum_k a_k fn_k(w_k t + p_k) with its derivatives, in rad."""

    def __init__(self, axis: HarmonicAxis):
        self._offset = axis.si("offset_deg")
        # cos(x) = sin(x + pi/2): store every term as a sine
        self._terms = [
            (
                term.si("amp_deg"),
                term.omega_over_pi * math.pi,
                term.phase_over_pi * math.pi + (math.pi / 2 if term.fn == "cos" else 0.0),
            )
            for term in axis.terms
        ]

    def __call__(self, t: float) -> tuple[float, float, float]:
        y, dy, ddy = self._offset, 0.0, 0.0
        for a, w, p in self._terms:
            s, c = math.sin(w * t + p), math.cos(w * t + p)
            y += a * s
            dy += a * w * c
            ddy -= a * w * w * s
        return y, dy, ddy


class Harmonic(Reference):
    """Eqs. (60)-(61): sums of harmonics on each axis."""

    name = "harmonic"

    def __init__(self, pitch: HarmonicAxis, yaw: HarmonicAxis):
        self._pitch, self._yaw = _HarmonicSum(pitch), _HarmonicSum(yaw)

    def sample(self, t: float) -> RefSample:
        p, y = self._pitch(t), self._yaw(t)
        return RefSample((p[0], y[0]), (p[1], y[1]), (p[2], y[2]))


class Reversed(Reference):
    """`base` traversed backwards from the same start point: y_d(-t), with its
    velocity negated (the circle and the square the other way round)."""

    def __init__(self, base: Reference):
        self._base, self.name = base, base.name

    def sample(self, t: float) -> RefSample:
        s = self._base.sample(-t)
        return RefSample(s.pos, (-s.vel[0], -s.vel[1]), s.acc)


class Settled(Reference):
    """`base`, holding its start point at rest before t = 0: a run's settling onto the
    reference before its recorded part (`heli-experiment run --start reference`)."""

    def __init__(self, base: Reference):
        self._base, self.name = base, base.name
        self._hold = RefSample(base.sample(0.0).pos, (0.0, 0.0), (0.0, 0.0))

    def sample(self, t: float) -> RefSample:
        return self._base.sample(t) if t >= 0.0 else self._hold


class FileReference(Reference):
    """A reference from a CSV file with columns t (s), theta_deg, psi_deg; linear
    interpolation, derivatives from the samples (np.gradient), held after the end."""

    name = "file"

    def __init__(self, path: Path):
        self.name = path.name  # what the summaries say it flew: the file's name
        try:
            table = np.genfromtxt(path, delimiter=",", names=True)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"reference {path}: unreadable ({exc})") from None
        names = table.dtype.names or ()
        if not {"t", "theta_deg", "psi_deg"} <= set(names):
            raise ConfigError(
                f"reference {path}: needs columns t, theta_deg, psi_deg; has {list(names)}"
            )
        t = np.atleast_1d(table["t"])
        if len(t) < 3 or not np.all(np.diff(t) > 0):
            raise ConfigError(f"reference {path}: t must increase over at least 3 rows")
        pos = [deg2rad(np.atleast_1d(table[c])) for c in ("theta_deg", "psi_deg")]
        if not all(np.all(np.isfinite(p)) for p in pos):
            raise ConfigError(f"reference {path}: non-finite angle")
        vel = [np.gradient(p, t) for p in pos]
        acc = [np.gradient(v, t) for v in vel]
        self._t, self._pos, self._vel, self._acc = t, pos, vel, acc

    def sample(self, t: float) -> RefSample:
        tt = self._t

        def at(series: list[np.ndarray]) -> tuple[float, float]:
            return float(np.interp(t, tt, series[0])), float(np.interp(t, tt, series[1]))

        return RefSample(at(self._pos), at(self._vel), at(self._acc))


REFERENCE_NAMES = ("step", "circle", "square", "harmonic")
TRACKING = ("circle", "square", "harmonic")  # the references a run tracks (not a step)


def hover_reference(hover: tuple[float, float]) -> Reference:
    """The MFDDC data collection's reference (Section V-B): the hover point (rad), from
    t = 0 (the arm lifts off its rest pose to it)."""
    ref = Step(hover, hover, 0.0)
    ref.name = "hover"
    return ref


def make_reference(name: str, cfg: ReferencesConfig) -> Reference:
    """The reference called `name`, built from its config section."""
    if name == "step":
        s = cfg.step
        return Step(s.si("before_deg"), s.si("after_deg"), s.at_s)
    if name == "circle":
        c = cfg.circle
        return Circle(c.si("center_deg"), c.si("radius_deg"), c.period_s)
    if name == "square":
        q = cfg.square
        return Square(q.si("center_deg"), q.si("side_deg"), q.period_s)
    if name == "harmonic":
        return Harmonic(cfg.harmonic.pitch, cfg.harmonic.yaw)
    if name.endswith(".csv"):
        return FileReference(Path(name))
    raise ConfigError(
        f"unknown reference '{name}' (choose from {', '.join(REFERENCE_NAMES)}, or a .csv file)"
    )


def reference_of(cfg: Config, name: str) -> Reference:
    """The reference `name`, traversed as experiment.direction says (the tracking
    references only: a step or a file has no direction to reverse)."""
    ref = make_reference(name, cfg.references)
    if cfg.experiment.direction == "reverse" and name in TRACKING:
        return Reversed(ref)
    return ref
