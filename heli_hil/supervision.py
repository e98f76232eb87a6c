"""Health checks on the rig, below every controller and the same for every backend
(docs/faults.md, *What the service detects*). Each cycle the service hands over the
sample it flies on, the volts it applied, and the rig's self-report; a check that
trips raises `HealthFault` naming itself and its figures, and the service makes the
rig safe. Stale samples are the Guard's (heli_hil.safety): held, then a fault. The
checks one sample can trip are gates (`gate`: before the controller flies on it); those
that need a hold of more than a period watch (`watch`: after the command is out).

- `device` (always on): the rig reports its watchdog expired or its amplifiers disabled.
- `pitch_range`: pitch outside the mechanical stops (plus a margin): a sensor fault.
- `jump`: a sample that moved more than the rig can move since the last new sample (a
  reading that stood still has no speed to jump with).
- `frozen`: a channel that reads exactly constant, with the pitch more than
  `rest_margin_deg` off its rest stop (a resting or lifting arm is rightly constant),
  either for `frozen_s` while its own volts swing by `frozen_volts` (per axis; a volt
  counts once it has been in force as long as the nominal model, eq. 2, takes to move
  the arm a count on that swing: a step in the last samples, as an excitation's
  telegraph gives, has not had time to move it), or for
  longer than its own noise allows: where the last NOISE_SAMPLES readings repeated with
  chance p, a run of n repeats has chance p^n, a fault below `frozen_chance`. That
  holds for a channel whose changes are noise, not motion: only where at least
  NOISE_REVERSALS of its latest changes reversed the one before (noise reverses two
  in three; a quantised moving arm hardly ever), and where p is at most
  NOISE_MAX_REPEAT (noise of a count or more), otherwise it is left to the volts.
- `coast`: a noiseless channel (no flicker, a change undone at the next sample, in its
  latest NOISE_SAMPLES) that was moving steadily (its latest COAST_CHANGES
  changes one way, at most COAST_REVERSALS turns in its latest COAST_WINDOW) and then
  reads constant for longer than the arm could take to stop short of its next count:
  under the braking eq. (2)'s nominal model gives for the volts applied since, plus
  `coast_margin` (rad/s^2, per axis) for what the model does not know (gain errors,
  disturbance, friction), from the least speed its changes allow at the latest one
  (each reading within half a count of the angle, so the changes' span less a count,
  less what the model's braking at that change took off over their time: an arm
  braking toward a turn, as under an excitation's telegraph, is slower at its latest
  change than its changes' mean). Off the stops only (a stop is a brake the model
  does not have).
- `actuator`: the volts the rig reports applying against what was commanded by the
  command that report reflects, on every report.
- `index`: where the rig latches its encoders' index pulses (the CAN device does), the
  shaft passes the same angle once a revolution, so every pulse of a run must read
  (modulo a revolution) the rig's index angle `index_deg`, or for an axis without one
  what its first pulse of the run read, within `index_tolerance_deg`: a counter that
  drifted, slipped, froze or started off its zero does not. It needs the flight to
  pass the index; it is the one check that sees a slow encoder drift.
- `saturated_still`: a channel at its clamp for `saturated_s` that has not moved
  `still_deg` in the direction it is pushed (stalled, or moving against full voltage).
- `residual` (off unless asked for): the plant-level residual. The iPD's estimate of
  the unknown dynamics, F-hat = y'' - alpha u (eq. 10), less what eq. (2) explains with
  the nominal model: r = y'' - f(x) - G(theta) u, with y', y'' from the differentiators
  of eqs. (6)-(7) and u through their low-pass. What is left is Delta f and the model's
  error; a sudden, sustained step in it (its `residual_fast_s` mean leaving its
  `residual_slow_s` mean by more than `residual_limit`, rad/s^2, for `residual_hold_s`)
  is a fault no other check sees without a volt monitor: an amplifier that stopped
  driving. Off the stops only (contact is a force the model does not have).
- `balance`: the pitch's gravity balance (eq. 2 at quasi-steady state): the torque the
  volts in force give, k_pp V_theta + k_py V_psi, against the torque that holds the
  measured pitch, m_h g l_cm cos(theta) plus b_p theta' and Lambda_1 theta'' (nominal
  model), both through the same low-pass of `balance_filter_s`. Their ratio is the rig's
  thrust gain as this flight shows it (off the nominal by its gain errors, constant in a
  flight); a `balance_slow_s` mean of it is the baseline, and the low-passed ratio
  leaving it by more than `balance_limit` (relative) for `balance_hold_s` is a fault:
  the angle the counter reads is not the one the volts hold, a pitch encoder that
  drifted. Judged only at quasi-steady state (the damping and inertia torques under
  `balance_dynamic_share` of gravity's: the nominal model's b_p and J are uncertain)
  and `balance_settle_s` after the pitch left the stops' margin. Gravity's torque has
  no slope at level, so it sees a drift once the true pitch is far enough from the
  measured one for cos to differ by the limit (docs/faults.md).
- `envelope` (off unless asked for; on while collecting MFDDC data, `heli-hil --probe`):
  once the arm has lifted off its rest stop (its pitch twice `envelope_margin_deg` from
  both stops), the pitch within `envelope_margin_deg` of a stop, or a channel at its
  clamp, ends the run: data with stop or clamp contact cannot train a compensator
  (docs/mfdc.md).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from heli_hil.backends.base import BackendStatus
from heli_hil.config import Config, SupervisionConfig
from heli_hil.filters import DerivativeFilter
from heli_hil.model import HeliParams, accelerations, input_gains
from heli_hil.rig import IndexLatch
from heli_hil.safety import AT_CLAMP, SafetyFault
from heli_hil.units import rad2deg

AXES = ("pitch", "yaw")


class HealthFault(SafetyFault):
    """A health check tripped: its name and the figures that tripped it."""

    def __init__(self, check: str, message: str, figures: dict[str, float]):
        super().__init__(f"{check}: {message}")
        self.check, self.figures = check, figures


NOISE_SAMPLES = 400  # the latest samples (2 s at 5 ms) a channel's repeat chance is taken over
NOISE_REVERSALS = 0.4  # share of its latest changes that reversed: a channel's changes are noise
# the noise test's largest repeat chance: noise of about a count or more. Below that, a
# reading flickers near a count's edge and holds far from it, so its repeats depend on
# where the arm sits in a count, which p^n does not model (Monte Carlo false alarms at
# p = 0.55-0.84, docs/campaigns.md); such a channel is left to the volts
NOISE_MAX_REPEAT = 0.4
COAST_CHANGES = 4  # changes one way that make a channel's speed (one count each, noiseless)
COAST_WINDOW = 20  # ... among its latest this many changes, of which at most COAST_REVERSALS
COAST_REVERSALS = 2  # reversed the one before (noise: two in three; a moving arm: at turns)


class _Window:
    """The latest `size` yes/no outcomes and how many were yes (`yes`, of `n`), kept as
    they come in a ring (this runs for every sample of every channel)."""

    def __init__(self, size: int):
        self._items = [False] * size
        self._size, self._at = size, 0
        self.n = 0  # outcomes held, up to size
        self.yes = 0

    def push(self, outcome: bool) -> None:
        at = self._at
        if self.n == self._size:
            self.yes -= self._items[at]
        else:
            self.n += 1
        self._items[at] = outcome
        self.yes += outcome
        self._at = at + 1 if at + 1 < self._size else 0


@dataclass
class _Axis:
    last_y: float | None = None
    last_t: float = 0.0  # time of the latest new sample
    same_since: float = 0.0  # time the reading became constant
    volts: tuple[float, float] = (math.inf, -math.inf)  # range of own volts since then
    answering: deque[tuple[float, float]] = field(default_factory=deque)  # (t, volts) not yet
    repeats: _Window = field(default_factory=lambda: _Window(NOISE_SAMPLES))  # per sample
    reversals: _Window = field(default_factory=lambda: _Window(NOISE_SAMPLES))  # per change
    rising: bool = True  # the direction of the latest change
    log_p: float = 0.0  # log of the repeat chance when the reading became constant
    run: int = 0  # repeats since
    changes: deque[tuple[float, float]] = field(  # (t, reading) of its latest changes
        default_factory=lambda: deque(maxlen=COAST_CHANGES + 1)
    )
    turns: _Window = field(default_factory=lambda: _Window(COAST_WINDOW))  # per change
    # per sample: a change that undid the one of the sample before (A, B, A): noise
    flickers: _Window = field(default_factory=lambda: _Window(NOISE_SAMPLES))
    one_way: int = 0  # changes in a row the same way as the latest
    speed: float | None = None  # rad/s, from its latest changes: `_speed`
    floor: float = 0.0  # rad/s, the least speed at its latest change: `_coasting`
    brake: float = 0.0  # the most braking the model gave since the latest change, rad/s^2
    sat_since: float | None = None
    sat_sign: float = 0.0  # the direction pushed
    sat_from: float = 0.0  # the reading when saturation began
    sat_best: float = 0.0  # the furthest it got in the direction pushed


def _speed(ax: _Axis) -> float | None:
    """The speed (rad/s) its latest changes show, for a channel moving one way; None for
    one that is not: too few changes, a turn among them, or a channel whose changes
    reverse (noise)."""
    turns = ax.turns
    if turns.n < COAST_WINDOW or turns.yes > COAST_REVERSALS or ax.one_way < COAST_CHANGES:
        return None
    if ax.flickers.yes:  # it flickered within its last NOISE_SAMPLES: noise, if under a
        return None  # count (docs/campaigns.md); its readings lag the arm by up to one
    (t0, y0), (t1, y1) = ax.changes[0], ax.changes[-1]
    return (y1 - y0) / (t1 - t0)


def _log_repeat_chance(ax: _Axis) -> float:
    """log of the chance that a noisy reading repeats, from a full window of samples
    (Laplace's rule); 0 (certainty) until the window is full, or where the channel's
    changes are not noise."""
    repeats, rev = ax.repeats, ax.reversals
    if repeats.n < NOISE_SAMPLES or rev.n < 50 or rev.yes < NOISE_REVERSALS * rev.n:
        return 0.0
    p = (repeats.yes + 1) / (repeats.n + 2)
    return math.log(p) if p <= NOISE_MAX_REPEAT else 0.0


class _Residual:
    """The `residual` check's state: the differentiators of eqs. (6)-(7) on both angles
    and both volts, and a fast and a slow mean of r per axis."""

    def __init__(self, cfg: Config):
        f, dt = cfg.derivative_filter, cfg.run.period_s
        self._y = [DerivativeFilter(f.omega_cf, f.zeta, dt) for _ in AXES]
        self._u = [DerivativeFilter(f.omega_cf, f.zeta, dt) for _ in AXES]
        s = cfg.supervision
        self._fast = dt / s.residual_fast_s
        self._slow = dt / s.residual_slow_s
        self._params: HeliParams = cfg.rig.params.to_params()
        self.fast: list[float] | None = None  # the means of r (pitch, yaw), rad/s^2
        self.slow = [0.0, 0.0]
        self.since: list[float | None] = [None, None]  # when a departure began
        self.off_since: float | None = None  # when the pitch last left the stops' margin

    def update(self, y: tuple[float, float], u: tuple[float, float]) -> list[float]:
        """One sample; returns |fast - slow| per axis (rad/s^2)."""
        (dth, ddth), (dps, ddps) = (f.update(v) for f, v in zip(self._y, y, strict=True))
        for f, v in zip(self._u, u, strict=True):
            f.update(v)
        u_lag = (self._u[0].value, self._u[1].value)  # u through the same low-pass
        a1, a2 = accelerations(self._params, y[0], dth, dps, u_lag)
        r = (ddth - a1, ddps - a2)
        if self.fast is None:
            self.fast, self.slow = list(r), list(r)
        for i in range(2):
            self.fast[i] += self._fast * (r[i] - self.fast[i])
            self.slow[i] += self._slow * (r[i] - self.slow[i])
        return [abs(a - b) for a, b in zip(self.fast, self.slow, strict=True)]


class _Balance:
    """The `balance` check's state: the low-pass (two first-order lags of half
    `balance_filter_s` each) of the torque the volts give and of gravity's torque on the
    measured pitch, the pitch through the same filter for its rate and acceleration, and
    the baseline ratio (eq. 2, nominal Table 1 parameters)."""

    def __init__(self, cfg: Config):
        p: HeliParams = cfg.rig.params.to_params()
        s, dt = cfg.supervision, cfg.run.period_s
        self._k = (p.k_pp, p.k_py)
        self._mgl, self._b, self._j = p.m_heli * p.gravity * p.l_cm, p.b_p, p.lambda1
        self._tau = s.balance_filter_s / 2.0
        self._a = dt / self._tau  # each lag's step
        self.slow_a = dt / s.balance_slow_s
        self._share = s.balance_dynamic_share
        # torque, gravity and pitch after one lag and two: (q1, q2, g1, g2, t1, t2)
        self._x: tuple[float, ...] | None = None
        self.slow: float | None = None  # the baseline ratio
        self.n = 0  # ratios averaged into it
        self.since: float | None = None  # when a departure began
        self.off_since: float | None = None  # when the pitch last left the stops' margin

    def reset(self) -> None:
        """On a stop, or not yet settled: no baseline, no departure."""
        self.slow, self.n, self.since = None, 0, None

    def update(self, theta: float, u: tuple[float, float]) -> float | None:
        """One sample; returns the low-passed ratio where the arm is quasi-steady, else
        None. Each signal passes two lags (x1, then x2 of x1): the filtered pitch's rate
        is (x1 - x2) / tau and its acceleration (theta - 2 x1 + x2) / tau^2."""
        torque = self._k[0] * u[0] + self._k[1] * u[1]
        gravity = self._mgl * math.cos(theta)
        if self._x is None:
            self._x = (torque, torque, gravity, gravity, theta, theta)
        q1, q2, g1, g2, t1, t2 = self._x
        a, tau = self._a, self._tau
        q1 += a * (torque - q1)
        g1 += a * (gravity - g1)
        t1 += a * (theta - t1)
        q2 += a * (q1 - q2)
        g2 += a * (g1 - g2)
        t2 += a * (t1 - t2)
        self._x = (q1, q2, g1, g2, t1, t2)
        dyn = (self._b * (t1 - t2) + self._j * (theta - 2.0 * t1 + t2) / tau) / tau
        if abs(dyn) > self._share * g2:
            return None
        return q2 / (g2 + dyn)


class _Coast:
    """The `coast` check's figures: the nominal model (eq. 2), each channel's count
    size, the margin and the sampling slack."""

    def __init__(self, cfg: Config):
        self.params: HeliParams = cfg.rig.params.to_params()
        rig = cfg.rig.io()
        self.count = (rig.pitch_encoder.rad_per_count, rig.yaw_encoder.rad_per_count)
        self.margin = cfg.supervision.coast_margin
        self.slack = 2.0 * cfg.run.period_s  # a change is seen up to a sample late, either end


def _answer_s(cfg: Config) -> tuple[float, float]:
    """Per axis, the time a swing of `frozen_volts` takes to move the arm a count from
    rest under eq. (2)'s nominal input gain (level pitch): sqrt(2 q / (g V))."""
    g11, _, _, g22 = input_gains(cfg.rig.params.to_params(), 0.0)
    rig, volts = cfg.rig.io(), cfg.supervision.frozen_volts
    counts = (rig.pitch_encoder.rad_per_count, rig.yaw_encoder.rad_per_count)
    pitch, yaw = (math.sqrt(2.0 * q / (abs(g) * v))
                  for q, g, v in zip(counts, (g11, g22), volts, strict=True))  # fmt: skip
    return pitch, yaw


class HealthMonitor:
    """The checks of docs/faults.md, each on or off and with its thresholds from
    `supervision` in the config."""

    def __init__(
        self,
        cfg: SupervisionConfig,
        clamps: tuple[float, float],
        pitch_stops: tuple[float, float],
        rest_pitch: float,
        residual: _Residual | None = None,
        coast: _Coast | None = None,
        balance: _Balance | None = None,
        answer_s: tuple[float, float] = (0.0, 0.0),
    ):
        self.cfg, self.clamps, self._residual, self._coast = cfg, clamps, residual, coast
        self._answer = answer_s  # the time a volts swing takes to move the arm a count
        self._balance = balance
        m = cfg.si("pitch_margin_deg")
        self._range = (pitch_stops[0] - m, pitch_stops[1] + m)
        self._rest = rest_pitch
        self._rates = cfg.si("max_rate_deg_s")
        self._jump_margin = cfg.si("jump_margin_deg")
        self._still = cfg.si("still_deg")
        self._rest_margin = r = cfg.si("rest_margin_deg")
        self._off_stops = (pitch_stops[0] + r, pitch_stops[1] - r)
        self._log_chance = math.log(cfg.frozen_chance) if cfg.frozen_chance > 0 else -math.inf
        self._pitch = rest_pitch  # the newest pitch reading
        e = self._margin = cfg.si("envelope_margin_deg")
        self._envelope = (pitch_stops[0] + e, pitch_stops[1] - e)
        self._lifted = False
        self._axes = (_Axis(), _Axis())
        self._report_serial = -1
        self._index_seen: list[int | None] = [None, None]  # pulse count last seen
        # where each index must read: the rig's, or (None) the run's first latch
        self._index_ref: list[float | None] = list(cfg.si("index_deg"))
        self._index_learnt = [ref is None for ref in self._index_ref]
        self.index_reads: tuple[list[float], list[float]] = ([], [])  # this run's pulses, rad
        self._index_tolerance = cfg.si("index_tolerance_deg")

    @classmethod
    def from_config(cls, cfg: Config) -> HealthMonitor:
        return cls(
            cfg.supervision, cfg.safety.max_motor_volts, cfg.rig.si("pitch_stops_deg"),
            cfg.rig.si("rest_pose_deg")[0],
            _Residual(cfg) if cfg.supervision.residual else None,
            _Coast(cfg) if cfg.supervision.coast else None,
            _Balance(cfg) if cfg.supervision.balance else None, _answer_s(cfg),
        )  # fmt: skip

    def check(
        self,
        t: float,
        y: tuple[float, float],
        u: tuple[float, float],
        report: BackendStatus,
        new: bool = True,
        index: tuple[IndexLatch | None, IndexLatch | None] = (None, None),
    ) -> None:
        """One cycle, at the time t (s) its sample was taken: measured y (rad), the volts
        u in force, the rig's newest self-report, and the sample's index latches. A held
        sample (`new` false: the rig sent nothing since) says nothing about the sensors,
        so their checks skip it. The gates, then the watch: where nothing runs between
        them (the batched campaigns, the tests)."""
        self.gate(t, y, u, report, new, index)
        self.watch(t, y, u, new)

    def gate(
        self,
        t: float,
        y: tuple[float, float],
        u: tuple[float, float],
        report: BackendStatus,
        new: bool = True,
        index: tuple[IndexLatch | None, IndexLatch | None] = (None, None),
    ) -> None:
        """The checks one sample or one report can trip (`device`, `pitch_range`,
        `envelope`, `jump`, `index`, `actuator`): before the controller flies on it."""
        if report.watchdog_expired or not report.enabled:
            what = "watchdog expired" if report.watchdog_expired else "amplifiers disabled"
            raise HealthFault("device", f"{what} under the loop", {})
        c = self.cfg
        if c.pitch_range and not self._range[0] <= y[0] <= self._range[1]:
            deg = rad2deg(y[0])
            raise HealthFault(
                "pitch_range", f"pitch {deg:.1f} deg is outside the stops", {"pitch_deg": deg}
            )
        self._pitch = y[0]
        if c.envelope:
            self._in_envelope(y[0], u)
        if new:
            if c.jump:
                for i, ax in enumerate(self._axes):
                    self._jump(i, ax, t, y[i])
            if c.index:
                self._index(index)
        if c.actuator and report.serial != self._report_serial:
            self._report_serial = report.serial
            if report.commanded_volts is not None:
                self._actuator(report.commanded_volts, report.motor_volts)

    def watch(self, t: float, y: tuple[float, float], u: tuple[float, float],
              new: bool = True) -> None:  # fmt: skip
        """The checks that take a hold of more than a period to trip (`frozen`,
        `coast`, `saturated_still`, `residual`, `balance`), on the same sample and volts as its
        gates: the service runs them after the cycle's command is written and logged,
        and a trip ends the run before the next one (docs/faults.md)."""
        if not new:
            return
        for i, ax in enumerate(self._axes):
            self._sensor(i, ax, t, y[i], u[i])
        if self._coast is not None:
            self._coasting(self._coast, t, y[0], u)
        if self._residual is not None:
            self._plant(self._residual, t, y, u)
        if self._balance is not None:
            self._balanced(self._balance, t, y[0], u)

    def _balanced(self, b: _Balance, t: float, pitch: float, u: tuple[float, float]) -> None:
        """The `balance` check, once the pitch has been off the stops `balance_settle_s`:
        the baseline is the mean of the quasi-steady ratios since (their running mean
        until it spans `balance_slow_s`, then a lag of that time constant)."""
        c = self.cfg
        ratio = b.update(pitch, u)
        lo, hi = self._off_stops
        if not lo <= pitch <= hi:
            b.off_since = None
        elif b.off_since is None:
            b.off_since = t
        if b.off_since is None or t - b.off_since < c.balance_settle_s:
            b.reset()
            return
        if ratio is None:
            b.since = None
            return
        if b.slow is None:
            b.slow = ratio
        b.n += 1
        off = ratio / b.slow - 1.0
        if abs(off) <= c.balance_limit:
            b.since = None
            b.slow += max(b.slow_a, 1.0 / b.n) * (ratio - b.slow)
            return
        start = b.since = t if b.since is None else b.since
        if t - start >= c.balance_hold_s:
            raise HealthFault(
                "balance", f"pitch's volts give {abs(off):.1%} {'more' if off > 0 else 'less'} "
                f"torque than its reading needs against gravity (eq. 2) for {t - start:.2f} s: "
                "the angle is not where it reads, or the thrust not what the volts give",
                {"pitch_balance_off": off},
            )  # fmt: skip

    def _plant(
        self, res: _Residual, t: float, y: tuple[float, float], u: tuple[float, float]
    ) -> None:
        """The `residual` check, once the pitch has been off the stops `residual_slow_s`
        (until then the slow mean follows the fast one: contact is no baseline)."""
        c = self.cfg
        gaps = res.update(y, u)
        lo, hi = self._off_stops
        if not lo <= y[0] <= hi:
            res.off_since = None
        elif res.off_since is None:
            res.off_since = t
        if res.off_since is None or t - res.off_since < c.residual_slow_s:
            res.slow[:] = res.fast or res.slow
            res.since[:] = [None, None]
            return
        for i, name in enumerate(AXES):
            if gaps[i] <= c.residual_limit[i]:
                res.since[i] = None
                continue
            start = res.since[i] = t if res.since[i] is None else res.since[i]
            if t - start >= c.residual_hold_s:
                raise HealthFault(
                    "residual", f"{name}'s unexplained acceleration stepped by {gaps[i]:.1f} "
                    f"rad/s^2 for {t - start:.2f} s", {f"{name}_residual_step": gaps[i]},
                )  # fmt: skip

    def _index(self, index: tuple[IndexLatch | None, IndexLatch | None]) -> None:
        """The `index` check: a pulse before this run's first sample (another session)
        is not read; every later one must read the rig's index angle (`index_deg`), or
        where an axis has none, the angle its first pulse of this run read, modulo a
        revolution."""
        for i, latch in enumerate(index):
            events, angle = latch if latch is not None else (0, 0.0)
            seen, self._index_seen[i] = self._index_seen[i], events
            if seen is None or events == seen:
                continue
            self.index_reads[i].append(math.remainder(angle, 2.0 * math.pi))
            ref = self._index_ref[i]
            if ref is None:
                self._index_ref[i] = angle
                continue
            off = math.remainder(angle - ref, 2.0 * math.pi)
            if abs(off) > self._index_tolerance:
                deg = rad2deg(off)
                where = (
                    "where it read it first this run" if self._index_learnt[i]
                    else "the rig's index (supervision.index_deg)"
                )  # fmt: skip
                raise HealthFault(
                    "index", f"{AXES[i]} reads its index pulse {deg:+.2f} deg from {where}",
                    {f"{AXES[i]}_index_off_deg": deg},
                )  # fmt: skip

    def _in_envelope(self, pitch: float, u: tuple[float, float]) -> None:
        lo, hi = self._envelope
        if not self._lifted:  # off the rest stop: the margin inside the envelope
            m = self._margin
            self._lifted = lo + m <= pitch <= hi - m
            return
        if not lo <= pitch <= hi:
            deg, which = rad2deg(pitch), "lower" if pitch < lo else "upper"
            raise HealthFault(
                "envelope", f"pitch {deg:.1f} deg came within {self.cfg.envelope_margin_deg:g} "
                f"deg of its {which} stop", {"pitch_deg": deg},
            )  # fmt: skip
        for i, name in enumerate(AXES):
            if abs(u[i]) >= self.clamps[i] * AT_CLAMP:
                raise HealthFault(
                    "envelope", f"{name} reached its {self.clamps[i]:g} V clamp",
                    {f"{name}_volts": u[i]},
                )  # fmt: skip

    def _jump(self, i: int, ax: _Axis, t: float, y: float) -> None:
        """The `jump` check: a move since the latest new sample faster than the rig's."""
        if ax.last_y is not None and y != ax.last_y:
            step, dt = abs(y - ax.last_y), t - ax.last_t
            if step > self._rates[i] * dt + self._jump_margin:
                deg = rad2deg(step)
                raise HealthFault(
                    "jump", f"{AXES[i]} moved {deg:.2f} deg in {dt * 1e3:.0f} ms",
                    {f"{AXES[i]}_step_deg": deg, "dt_s": dt},
                )  # fmt: skip

    def _sensor(self, i: int, ax: _Axis, t: float, y: float, u: float) -> None:
        """One new sample of a channel: its changes and runs, `frozen`, `saturated_still`."""
        c, name = self.cfg, AXES[i]
        changed = ax.last_y is None or y != ax.last_y
        flicker = False
        if changed:
            if ax.last_y is not None:
                rising = y > ax.last_y
                turn = rising != ax.rising
                flicker = turn and bool(ax.changes) and ax.changes[-1][0] == ax.last_t
                ax.reversals.push(turn)
                ax.turns.push(turn)
                ax.one_way = 1 if turn else ax.one_way + 1
                ax.rising = rising
            ax.same_since = t
            ax.flickers.push(flicker)
            ax.changes.append((t, y))
            ax.speed = _speed(ax) if self._coast is not None else None
            ax.volts = (math.inf, -math.inf)
            ax.answering.clear()
            ax.log_p, ax.run = _log_repeat_chance(ax), 0
        else:
            ax.run += 1
            ax.flickers.push(False)
        ax.last_y, ax.last_t = y, t
        if abs(self._pitch - self._rest) < self._rest_margin:
            ax.run = 0  # on the rest stop a constant reading is right: no run counts
        elif c.frozen:
            ax.repeats.push(not changed)
            ax.answering.append((t, u))
            while t - ax.answering[0][0] >= self._answer[i]:  # in force long enough
                old = ax.answering.popleft()[1]
                ax.volts = (min(ax.volts[0], old), max(ax.volts[1], old))
            lo, hi = ax.volts
            span = t - ax.same_since
            if span >= c.frozen_s[i] and hi - lo >= c.frozen_volts[i]:
                raise HealthFault(
                    "frozen", f"{name} reads constant for {span:.2f} s while its volts swing "
                    f"{hi - lo:.1f} V", {f"{name}_constant_s": span, "volts_swing": hi - lo},
                )  # fmt: skip
            if ax.run * ax.log_p < self._log_chance:
                p = math.exp(ax.log_p)
                raise HealthFault(
                    "frozen", f"{name} reads constant for {span:.3f} s ({ax.run} repeats) where "
                    f"its noise repeats a reading with p = {p:.2f}",
                    {f"{name}_constant_s": span, f"{name}_repeat_chance": p},
                )  # fmt: skip
        if c.saturated_still:
            self._saturation(i, ax, t, y, u)

    def _coasting(self, m: _Coast, t: float, pitch: float, u: tuple[float, float]) -> None:
        """The `coast` check, after `_sensor` has taken this sample on both axes."""
        lo, hi = self._off_stops
        speeds = [ax.speed for ax in self._axes]
        if not lo <= pitch <= hi:  # at a stop: nothing to judge until a change off it
            for ax in self._axes:
                ax.floor = 0.0
            return
        if speeds == [None, None]:
            return
        accel = accelerations(m.params, pitch, speeds[0] or 0.0, speeds[1] or 0.0, u)
        for i, ax in enumerate(self._axes):
            v = speeds[i]
            if v is None:  # not coasting
                ax.brake = 0.0
                continue
            against, q = -accel[i] * math.copysign(1.0, v), m.count[i]
            if ax.changes[-1][0] == t:  # it just changed: the least speed it has now
                (t0, y0), (t1, y1) = ax.changes[0], ax.changes[-1]
                span = t1 - t0
                ax.floor = (abs(y1 - y0) - q) / span - max(against, 0.0) * span / 2.0
                ax.brake = 0.0
                continue
            ax.brake = max(ax.brake, against)
            b, s = max(ax.brake, 0.0) + m.margin[i], ax.floor
            if s <= 0.0 or s * s <= 2.0 * b * q:  # it could stop within a count
                continue
            must = (s - math.sqrt(s * s - 2.0 * b * q)) / b  # the next count by then
            span = t - ax.changes[-1][0]
            if span > must + m.slack:
                name = AXES[i]
                raise HealthFault(
                    "coast", f"{name} stopped dead: constant for {span * 1e3:.0f} ms after "
                    f"moving at {rad2deg(abs(v)):.1f} deg/s, where the volts could not stop it "
                    f"within a count in {must * 1e3:.0f} ms",
                    {f"{name}_constant_s": span, f"{name}_speed_deg_s": rad2deg(abs(v))},
                )  # fmt: skip

    def _saturation(self, i: int, ax: _Axis, t: float, y: float, u: float) -> None:
        sign = math.copysign(1.0, u)
        if abs(u) < self.clamps[i] * AT_CLAMP or (ax.sat_since is not None and sign != ax.sat_sign):
            ax.sat_since = None
            if abs(u) < self.clamps[i] * AT_CLAMP:
                return
        if ax.sat_since is None:
            ax.sat_since, ax.sat_sign, ax.sat_from, ax.sat_best = t, sign, y, 0.0
        ax.sat_best = max(ax.sat_best, sign * (y - ax.sat_from))
        moved = ax.sat_best
        held = t - ax.sat_since
        if held >= self.cfg.saturated_s and moved < self._still:
            name = AXES[i]
            raise HealthFault(
                "saturated_still",
                f"{name} at its {self.clamps[i]:g} V clamp for {held:.2f} s without moving "
                "the way it is pushed",
                {f"{name}_saturated_s": held, f"{name}_moved_deg": rad2deg(moved)},
            )

    def _actuator(self, commanded: tuple[float, float], applied: tuple[float, float]) -> None:
        c = self.cfg
        for i, name in enumerate(AXES):
            want, got = commanded[i], applied[i]
            if abs(got - want) > c.actuator_tolerance_v + c.actuator_tolerance_rel * abs(want):
                raise HealthFault(
                    "actuator", f"{name} amplifier applies {got:.2f} V for {want:.2f} V commanded",
                    {f"{name}_commanded_v": want, f"{name}_applied_v": got},
                )  # fmt: skip


class BatchMonitor:
    """The health checks of N draws flown at once (a batch, heli_hil.loop): each draw's
    own HealthMonitor on its own numbers (the checks are scalar: the cost of a flight
    alone), the gates before the controller and the watch after the command, as in a
    flight. A draw whose check trips, or whose controller faulted (`faulted_at` not
    NaN, the batch contract's), is no longer checked: its flight is over, and `tripped`
    holds the check that ended it. Nothing is raised: the other draws fly on."""

    def __init__(self, cfg: Config, faulted_at: Any):
        self.faulted_at = faulted_at
        self.monitors = [HealthMonitor.from_config(cfg) for _ in range(len(faulted_at))]
        self.tripped: list[HealthFault | None] = [None] * len(faulted_at)
        self._flying: list[int] = []
        self._numbers: tuple[list[float], ...] = ()  # the cycle's y and u, per draw

    def gate(self, t: float, y: Any, u: Any, report: list[BackendStatus], new: bool = True,
             index: Any = None) -> None:  # fmt: skip
        """Each draw still flying's gates; `report` and `index` have one per draw."""
        f, tripped = self.faulted_at, self.tripped
        self._flying = [j for j in range(len(f)) if tripped[j] is None and f[j] != f[j]]
        self._numbers = y0, y1, u0, u1 = tuple(_broadcast(v, len(f)) for v in (*y, *u))
        for j in self._flying:
            try:
                self.monitors[j].gate(t, (y0[j], y1[j]), (u0[j], u1[j]), report[j], new, index[j])
            except HealthFault as exc:
                tripped[j] = exc

    def watch(self, t: float, y: Any, u: Any, new: bool = True) -> None:
        """The watch of the draws that flew this cycle and passed its gates (on the
        gates' sample and volts, as a flight's watch)."""
        y0, y1, u0, u1 = self._numbers
        for j in self._flying:
            if self.tripped[j] is None:
                try:
                    self.monitors[j].watch(t, (y0[j], y1[j]), (u0[j], u1[j]), new)
                except HealthFault as exc:
                    self.tripped[j] = exc


def _broadcast(v: Any, n: int) -> list[float]:
    return np.broadcast_to(v, (n,)).tolist()
