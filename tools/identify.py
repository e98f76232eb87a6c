"""`heli-experiment identify RECORDING`: eq. (2)'s terms from a flight, by two-stage least
squares (docs/identify-and-tune.md).

Eq. (1) divided by each row's inertia is linear in the combinations the data fix:

    pitch: theta'' = -c1 psi'^2 sin cos - b1 theta' - a1 cos + g11 V_theta + g12 V_psi
           c1 = m l^2/L1, b1 = B_p/L1, a1 = m g l/L1, g11 = k_pp/L1, g12 = k_py/L1
    yaw:   psi'' = -r0 ((cos^2 - cos0^2) psi'' - 2 theta' psi' sin cos)
                   + q21 V_theta + q22 V_psi - beta psi'
           r0 = m l^2/L2(theta0), q21 = k_yp/L2(theta0), q22 = k_yy/L2(theta0),
           beta = B_y/L2(theta0)

(L1 = J_p + m l^2, L2(theta0) = J_y + m l^2 cos^2 theta0, theta0 the flight's mean pitch:
the yaw terms over the yaw inertia where the arm flew, which the flight fixes well, and
r0, which only the change of that inertia with pitch reveals). Scaling every term of
eq. (1) by one factor leaves the motion as it was, so no flight fixes the absolute
values: they follow from the combinations once the mass is given (it is weighed:
rig.params.m_heli or --mass), and l_cm from c1/a1 only where the flight excited the
centrifugal term well enough (else it is held at rig.params too, and said so). An
amplifier's gain error multiplies the same columns as its motor's thrust
gains, so the k found are the products. The states come from a zero-phase low-pass of
the encoder angles (scipy's filtfilt), the accelerations from its second differences,
and the volts are filtered alike: the equation holds for the filtered signals as for
the raw ones. The loop feeds the encoders' noise and Delta f into the volts and states,
so each row is solved by two-stage least squares on instruments made of the excitation's
reference and telegraph alone (`instruments`, `solve`). Intervals: a moving-block
bootstrap over the fit segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import butter, filtfilt, lfilter
from threadpoolctl import threadpool_limits

from heli_hil.config import UNCERTAIN_PARAMETERS, Config, ParamsConfig, ScenarioConfig
from heli_hil.console import plural
from heli_hil.errors import HeliError
from heli_hil.model import HeliParams

NEEDED = ("t", "theta", "psi", "u_theta", "u_psi")
# the flight's own inputs, which neither the encoders' noise nor Delta f moves: the
# instruments' source (excite's log has them; without them, plain least squares)
EXOGENOUS = ("theta_ref", "psi_ref", "u_excite_theta", "u_excite_psi")
LAGS_S = (0.05, 0.2, 0.5)  # the telegraph's causal low-passes among the instruments
CUTOFF_HZ = 4.0  # the zero-phase low-pass before the differences
# the fit again with these cutoffs: how far it moves widens the intervals (the filter's
# own bias on the nonlinear terms, which no resampling of the residuals shows)
ALT_CUTOFF = (0.7, 1.4)
EDGE_S = 0.5  # dropped at each end of a contiguous stretch (the filter's edges)
STOP_MARGIN_DEG = 1.5  # samples this near a pitch stop are not fitted (contact)
MIN_USABLE_S = 20.0  # airborne seconds a recording must have
SATURATED_SHARE = 0.9  # a recording with a clamp ridden this much of the time is refused
MIN_VOLTS_SD = 0.05  # V: less than this in both motors' volts is no excitation
HOLDOUT = 0.25  # the last quarter of the usable time validates the fit
BLOCK_S = 1.0  # the bootstrap's blocks (the residuals are correlated over the filter)
RESAMPLES = 400
POOR_REL = 0.2  # a combination known to worse than +-20 % is poorly excited
L_REL = 0.1  # l_cm from c1/a1 only when that ratio is known to +-10 %
JY_REL = 0.15  # J_y from r only when r is known to +-15 %
WINDOW_S = 2.0  # the simulated-vs-measured check restarts from the measured state this often

METHOD_IV = "two-stage least squares on the reference and the telegraph (instruments)"
METHOD_LS = ("least squares (no reference and telegraph columns: biased low under encoder "
             "noise, docs/identify-and-tune.md)")  # fmt: skip
PITCH = ("c1", "b1", "a1", "g11", "g12", "df1")
YAW = ("r0", "q21", "q22", "beta", "df2")
OFFSETS = ("df1", "df2")  # may be zero: a relative +- says nothing, so no warning from it
# what a poorly fixed combination costs, and the motion that fixes it
HOLDS = {"c1": ("l_cm", "fast yaw at a pitch off level"),
         "r0": ("j_eq_y", "yaw flown at pitches far apart")}  # fmt: skip
TERMS = ("j_eq_p", "j_eq_y", "l_cm", "k_pp", "k_py", "k_yp", "k_yy", "b_p", "b_y")


class RecordingRefused(HeliError, ValueError):
    """A recording that cannot identify the plant, with the one-line reason."""


def read_recording(path: Path) -> dict[str, np.ndarray]:
    """The columns of a HIL log (.csv, heli_hil.flightlog) or an MCAP recording's state
    stream; RecordingRefused names what is wrong."""
    if path.suffix == ".mcap":
        from heli_hil.tools.recording import RecordingError, state_columns

        try:
            cols = state_columns(path)
        except RecordingError as exc:
            raise RecordingRefused(str(exc)) from None
    else:
        try:
            table = np.genfromtxt(path, delimiter=",", names=True)
        except FileNotFoundError:
            raise RecordingRefused(f"{path}: no such file") from None
        except (OSError, ValueError) as exc:  # an OSError's text repeats the path
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise RecordingRefused(f"{path}: not a readable CSV log ({why})") from None
        names = table.dtype.names or ()
        cols = {n: np.atleast_1d(table[n]).astype(float) for n in names}
    missing = [c for c in NEEDED if c not in cols]
    if missing:
        raise RecordingRefused(
            f"{path}: not a flight log: needs columns {', '.join(NEEDED)} (missing "
            f"{', '.join(missing)})"
        )
    for c in NEEDED:
        bad = np.flatnonzero(~np.isfinite(cols[c]))
        if len(bad):
            raise RecordingRefused(
                f"{path}: column {c} is not finite at row {bad[0] + 1} ({plural(len(bad), 'row')})"
            )
    return cols


@dataclass
class Signals:
    """The filtered signals of the usable samples (airborne, off the stops, away from
    the filter's edges), in time order; `t` in s."""

    t: np.ndarray
    th: np.ndarray
    dth: np.ndarray
    ddth: np.ndarray
    dps: np.ndarray
    ddps: np.ndarray
    vp: np.ndarray
    vy: np.ndarray
    period: float
    raw: dict[str, np.ndarray] = field(repr=False)
    keep: np.ndarray = field(repr=False)  # the usable rows of raw
    z: np.ndarray | None = field(repr=False, default=None)  # instruments (`instruments`)


def _stretches(cols: dict[str, np.ndarray], period: float) -> list[np.ndarray]:
    """Row indices of each stretch without a missed cycle (k, else t, steps by one)."""
    step = np.diff(cols["k"]) if "k" in cols else np.diff(cols["t"]) / period
    cuts = np.flatnonzero(np.abs(step - 1.0) > 0.5) + 1
    return [s for s in np.split(np.arange(len(cols["t"])), cuts) if len(s)]


def instruments(cols: dict[str, np.ndarray], rows: np.ndarray, b: np.ndarray, a: np.ndarray,
                period: float) -> np.ndarray:  # fmt: skip
    """Functions of the reference and the telegraph alone over one stretch (rows x 18):
    eq. (1)'s regressors of the filtered reference, and the telegraph with causal
    low-passes of it (how the arm's rates follow it). Uncorrelated with the encoders'
    noise and with Delta f, which the closed loop feeds back into the volts and the
    states (the bias of least squares on noisy data)."""
    thr, psr = (filtfilt(b, a, cols[n][rows]) for n in ("theta_ref", "psi_ref"))
    dthr, dpsr = np.gradient(thr, period), np.gradient(psr, period)
    ddthr, ddpsr = np.gradient(dthr, period), np.gradient(dpsr, period)
    sn, cs = np.sin(thr), np.cos(thr)  # (sin itself would repeat thr)
    tele = [cols[n][rows] for n in ("u_excite_theta", "u_excite_psi")]
    lows = [lfilter([period / tau], [1.0, period / tau - 1.0], v) for v in tele for tau in LAGS_S]
    return np.column_stack([np.ones_like(thr), thr, cs, dthr, ddthr, dpsr, ddpsr,
                            dpsr**2 * sn * cs, dthr * dpsr * sn * cs, cs**2 * ddpsr,
                            *tele, *lows])  # fmt: skip


def signals(cfg: Config, cols: dict[str, np.ndarray], path: Path,
            cutoff_hz: float = CUTOFF_HZ) -> Signals:  # fmt: skip
    """The filtered states, accelerations and volts of `cols`; the recording refused in
    one line if it is too short, saturated throughout, or not excited."""
    t = cols["t"]
    if len(t) < 10:
        raise RecordingRefused(f"{path}: {len(t)} samples: too short to identify anything")
    period = float(np.median(np.diff(t)))
    if not period > 0:
        raise RecordingRefused(f"{path}: t does not increase")
    lim = cfg.safety.max_motor_volts
    sat = (np.abs(cols["u_theta"]) >= 0.98 * lim[0]) | (np.abs(cols["u_psi"]) >= 0.98 * lim[1])
    if sat.mean() > SATURATED_SHARE:
        raise RecordingRefused(
            f"{path}: a clamp is ridden in {sat.mean():.0%} of the samples: saturated, the "
            "volts say nothing of the gains"
        )
    b, a = butter(2, cutoff_hz * 2.0 * period)
    lo, hi = (math.radians(x) for x in cfg.rig.pitch_stops_deg)
    margin = math.radians(STOP_MARGIN_DEG)
    edge = round(EDGE_S / period)
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("i", "th", "dth", "ddth", "dps", "ddps", "vp", "vy", "z")
    }
    exogenous = all(n in cols for n in EXOGENOUS)
    for rows in _stretches(cols, period):
        if len(rows) < 2 * edge + 3 * max(len(a), len(b)) + 3:
            continue
        # the volts of period k act over [t_k, t_k+1]: at t_k their mean with k-1's
        u = {n: np.concatenate(([cols[n][rows][0]], cols[n][rows]))
             for n in ("u_theta", "u_psi")}  # fmt: skip
        u_at = {n: 0.5 * (v[1:] + v[:-1]) for n, v in u.items()}
        th = filtfilt(b, a, cols["theta"][rows])
        ps = filtfilt(b, a, cols["psi"][rows])
        dth, dps = np.gradient(th, period), np.gradient(ps, period)
        ddth = np.concatenate(([0.0], np.diff(th, 2) / period**2, [0.0]))
        ddps = np.concatenate(([0.0], np.diff(ps, 2) / period**2, [0.0]))
        raw_th = cols["theta"][rows]
        ok = np.zeros(len(rows), bool)
        ok[edge:-edge] = True
        # off the stops: no sample within `edge` of a contact
        near = (raw_th <= lo + margin) | (raw_th >= hi - margin)
        if near.any():
            spread = np.convolve(near.astype(float), np.ones(2 * edge + 1), mode="same") > 0
            ok &= ~spread
        for k, v in (("i", rows), ("th", th), ("dth", dth), ("ddth", ddth), ("dps", dps),
                     ("ddps", ddps), ("vp", filtfilt(b, a, u_at["u_theta"])),
                     ("vy", filtfilt(b, a, u_at["u_psi"]))):  # fmt: skip
            parts[k].append(v[ok])
        if exogenous:
            parts["z"].append(instruments(cols, rows, b, a, period)[ok])
    keep = np.concatenate(parts["i"]) if parts["i"] else np.zeros(0, int)
    usable = len(keep) * period
    if usable < MIN_USABLE_S:
        raise RecordingRefused(
            f"{path}: {usable:.1f} s airborne and off the stops, need {MIN_USABLE_S:g} s: too short"
        )
    s = {k: np.concatenate(v) for k, v in parts.items() if k not in ("i", "z")}
    if np.std(s["vp"]) < MIN_VOLTS_SD and np.std(s["vy"]) < MIN_VOLTS_SD:
        raise RecordingRefused(
            f"{path}: the volts hardly vary (sd {np.std(s['vp']):.3f}, {np.std(s['vy']):.3f} V): "
            "no excitation; fly heli-experiment excite"
        )
    if np.std(s["ddth"]) < 1e-3 or np.std(s["ddps"]) < 1e-3:
        raise RecordingRefused(f"{path}: the arm hardly accelerates: no excitation")
    return Signals(cols["t"][keep], s["th"], s["dth"], s["ddth"], s["dps"], s["ddps"], s["vp"],
                   s["vy"], period, cols, keep,
                   np.concatenate(parts["z"]) if exogenous else None)  # fmt: skip


def regressors(s: Signals, theta0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(X_pitch, y_pitch, X_yaw, y_yaw): the two rows of eq. (1) over the inertias."""
    sn, cs = np.sin(s.th), np.cos(s.th)
    one = np.ones_like(s.th)  # the mean of Delta f (eq. 2): a cable's torque, a bias
    xp = np.column_stack([-(s.dps**2) * sn * cs, -s.dth, -cs, s.vp, s.vy, one])
    dc2 = cs**2 - math.cos(theta0) ** 2
    xy = np.column_stack([-(dc2 * s.ddps - 2.0 * s.dth * s.dps * sn * cs), s.vp, s.vy, -s.dps, one])
    return xp, s.ddth, xy, s.ddps


class Row:
    """Eq. (1)'s row as [z x y] (the instruments, the regressors, the left side) with
    z and x scaled to rms one over the fit's rows, once: two-stage least squares does
    not depend on their scale (the regressors' is undone), so a bootstrap resample costs
    only its rows' product."""

    def __init__(self, x: np.ndarray, y: np.ndarray, z: np.ndarray | None):
        w = np.column_stack([x if z is None else z, x])
        scale = np.sqrt(np.mean(w**2, axis=0))
        scale[scale == 0] = 1.0
        self.k = w.shape[1] - x.shape[1]  # the instruments' columns
        self.scale = scale[self.k :]
        self.w = np.column_stack([w / scale, y])

    def solve(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """The row's combinations from `rows` (a resample's, or all) by two-stage least
        squares on the instruments (the regressors projected onto them, then least
        squares on the projection; Wooldridge, Econometric Analysis of Cross Section and
        Panel Data, 5.1), or by least squares where there are none (z = x: the same
        formula), from the moments of the scaled columns."""
        w, k = self.w[rows], self.k
        g = w.T @ w
        zz, zx, zy = g[:k, :k], g[:k, k:-1], g[:k, -1]
        proj = np.linalg.lstsq(zz, np.column_stack([zx, zy]), rcond=None)[0]
        a, b = zx.T @ proj[:, :-1], zx.T @ proj[:, -1]
        return np.linalg.lstsq(a, b, rcond=None)[0] / self.scale  # type: ignore[no-any-return]


def solve(x: np.ndarray, y: np.ndarray, z: np.ndarray | None) -> np.ndarray:
    """Eq. (1)'s row from all of x, y (and the instruments z, or none): Row.solve."""
    return Row(x, y, z).solve()


def physical(p: dict[str, float], m: float, l_nominal: float, jy_nominal: float, g: float,
             fix_l: bool, fix_jy: bool, theta0: float) -> dict[str, float]:  # fmt: skip
    """Table 1's terms from the combinations, the mass given (and l_cm, J_y where the
    flight does not fix them)."""
    l_cm = l_nominal if fix_l else g * p["c1"] / p["a1"]
    ml2 = m * l_cm * l_cm
    lam1 = m * g * l_cm / p["a1"]
    c02 = math.cos(theta0) ** 2
    lam2 = jy_nominal + ml2 * c02 if fix_jy else ml2 / p["r0"]
    j_y = lam2 - ml2 * c02
    return {
        "j_eq_p": lam1 - ml2, "j_eq_y": j_y, "l_cm": l_cm,
        "k_pp": p["g11"] * lam1, "k_py": p["g12"] * lam1,
        "k_yp": p["q21"] * lam2, "k_yy": p["q22"] * lam2,
        "b_p": p["b1"] * lam1, "b_y": p["beta"] * lam2,
    }  # fmt: skip


def effective(scenario: ScenarioConfig, nominal: ParamsConfig) -> HeliParams:
    """A scenario's plant as a recording sees it: Table 1 with its input-gain deltas and
    its amplifiers' errors folded into the thrust gains (each column's motor)."""
    p, g, a = scenario.params(nominal), scenario.gain_error, scenario.amplifier_error
    ap, ay = 1.0 + a.pitch, 1.0 + a.yaw
    return replace(p, k_pp=p.k_pp * (1 + g.g11) * ap, k_py=p.k_py * (1 + g.g12) * ay,
                   k_yp=p.k_yp * (1 + g.g21) * ap, k_yy=p.k_yy * (1 + g.g22) * ay)  # fmt: skip


def combinations(p: HeliParams, theta0: float,
                 disturbance: tuple[float, float] = (0.0, 0.0)) -> dict[str, float]:  # fmt: skip
    """The combinations eq. (2) fixes, of a plant given in full (a scenario's truth:
    its Table 1 and its mean Delta f)."""
    ml2, lam1, lam2 = p.m_heli * p.l_cm**2, p.lambda1, p.lambda2(theta0)
    return {
        "c1": ml2 / lam1, "b1": p.b_p / lam1, "a1": p.m_heli * p.gravity * p.l_cm / lam1,
        "g11": p.k_pp / lam1, "g12": p.k_py / lam1, "r0": ml2 / lam2,
        "q21": p.k_yp / lam2, "q22": p.k_yy / lam2, "beta": p.b_y / lam2,
        "df1": disturbance[0], "df2": disturbance[1],
    }  # fmt: skip


@dataclass
class Estimate:
    value: float
    low: float
    high: float

    @property
    def rel(self) -> float:
        """The interval's half-width relative to the value."""
        return 0.5 * (self.high - self.low) / abs(self.value) if self.value else math.inf


@dataclass
class Identified:
    """What a recording gave: the combinations and Table 1's terms with their 95 %
    intervals, which terms were held (and why), the fit and validation errors."""

    combos: dict[str, Estimate]
    terms: dict[str, Estimate]
    held: dict[str, str]  # term -> why it is held at rig.params
    mass: float
    theta0: float  # rad: the flight's mean pitch, where the yaw combinations hold
    fit_nrmse: tuple[float, float]  # pitch, yaw: rms residual / rms acceleration
    val_nrmse: tuple[float, float]
    sim_rms_deg: tuple[float, float]  # held-out segment, simulated from measured states
    warnings: list[str]
    usable_s: float
    condition: tuple[float, float]
    given: tuple[float, float, float]  # rig.params' l_cm, j_eq_y and gravity (`physical`)
    method: str  # how the rows were solved ("two-stage least squares ..." or "least squares")
    sim: dict[str, np.ndarray] = field(repr=False, default_factory=dict)

    def depends(self, term: str) -> list[str]:
        """The held terms whose given value `term`'s value follows from (none when free)."""
        if term in self.held:
            return []
        on = ["l_cm"] if "l_cm" in self.held else []
        if "j_eq_y" in self.held and term in ("k_yp", "k_yy", "b_y"):
            on.append("j_eq_y")
        return on

    def true_terms(self, truth: HeliParams,
                   disturbance: tuple[float, float] = (0.0, 0.0)) -> dict[str, float]:  # fmt: skip
        """A known plant's terms as this fit can tell them: the true combinations mapped
        with the same held values (`physical`); where nothing is held, Table 1's own."""
        c = combinations(truth, self.theta0, disturbance)
        return physical(c, self.mass, *self.given, "l_cm" in self.held, "j_eq_y" in self.held,
                        self.theta0)  # fmt: skip

    def params(self, cfg: Config) -> HeliParams:
        """The identified plant as a HeliParams (mass and gravity as given)."""
        base = cfg.rig.params.model_dump()
        return HeliParams(**{**base, "m_heli": self.mass,
                             **{k: e.value for k, e in self.terms.items()}})  # fmt: skip


def _rows(z: np.ndarray | None, i: np.ndarray | slice) -> np.ndarray | None:
    return None if z is None else z[i]


def _blocks(n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """Row indices of a moving-block bootstrap resample of n rows."""
    starts = rng.integers(0, max(1, n - size), size=math.ceil(n / size))
    return (starts[:, None] + np.arange(size)).ravel()[:n]


def _nrmse(x: np.ndarray, y: np.ndarray, p: np.ndarray) -> float:
    return float(np.sqrt(np.mean((y - x @ p) ** 2)) / np.sqrt(np.mean(y**2)))


@threadpool_limits.wrap(limits=1, user_api="blas")
def identify(cfg: Config, path: Path, mass: float | None = None, seed: int = 0) -> Identified:
    """Fit eq. (2)'s combinations to the recording at `path` and map them to Table 1's
    terms (module docstring); RecordingRefused for a recording that cannot. On one BLAS
    thread: its products are small, and more threads only contend (a bootstrap's
    solve took 5x as long on OpenBLAS's two threads of a busy 2-vCPU machine)."""
    cols = read_recording(path)
    s = signals(cfg, cols, path)
    theta0 = float(np.mean(s.th))
    xp, yp, xy, yy = regressors(s, theta0)
    n = len(yp)
    cut = int(n * (1.0 - HOLDOUT))
    fit, val = slice(0, cut), slice(cut, n)
    z = s.z
    rp, ry = Row(xp[fit], yp[fit], _rows(z, fit)), Row(xy[fit], yy[fit], _rows(z, fit))
    pp, py = rp.solve(), ry.solve()
    nom = cfg.rig.params
    m = nom.m_heli if mass is None else mass
    rng = np.random.default_rng(seed)
    size = max(1, round(BLOCK_S / s.period))
    boots = np.empty((RESAMPLES, len(PITCH) + len(YAW)))
    for b in range(RESAMPLES):
        i = _blocks(cut, size, rng)
        boots[b] = np.concatenate([rp.solve(i), ry.solve(i)])
    names = (*PITCH, *YAW)
    point = dict(zip(names, np.concatenate([pp, py]), strict=True))
    alts = []
    for scale in ALT_CUTOFF:
        sa = signals(cfg, cols, path, CUTOFF_HZ * scale)
        xa, ya, xb, yb = regressors(sa, theta0)
        i = slice(0, int(len(ya) * (1.0 - HOLDOUT)))
        row = np.concatenate([solve(xa[i], ya[i], _rows(sa.z, i)),
                              solve(xb[i], yb[i], _rows(sa.z, i))])  # fmt: skip
        alts.append(dict(zip(names, row, strict=True)))

    def interval(values: np.ndarray, at: float, others: list[float]) -> Estimate:
        lo, hi = np.percentile(values, [2.5, 97.5])
        wide = max(abs(o - at) for o in others)
        return Estimate(float(at), float(min(lo, at) - wide), float(max(hi, at) + wide))

    combos = {k: interval(boots[:, j], point[k], [a[k] for a in alts])
              for j, k in enumerate(names)}  # fmt: skip
    ratio = boots[:, names.index("c1")] / boots[:, names.index("a1")]
    gv = cfg.rig.params.gravity
    l_est = interval(gv * ratio, gv * point["c1"] / point["a1"],
                     [gv * a["c1"] / a["a1"] for a in alts])  # fmt: skip
    held: dict[str, str] = {
        "m_heli": f"given ({m:g} kg): eq. (1) fixes every term only up to one scale"
    }
    fix_l = l_est.rel > L_REL
    if fix_l:
        held["l_cm"] = (f"rig.params ({nom.l_cm:g} m): the flight fixes it to +-{l_est.rel:.0%} "
                        f"only (c1/a1, the centrifugal term)")  # fmt: skip
    fix_jy = combos["r0"].rel > JY_REL
    if fix_jy:
        held["j_eq_y"] = (f"rig.params ({nom.j_eq_y:g} kg m^2): r0 known to "
                          f"+-{combos['r0'].rel:.0%} only; k_yp, k_yy, b_y are fixed as ratios "
                          f"to the yaw inertia at {math.degrees(theta0):.1f} deg pitch (q21, "
                          "q22, beta)")  # fmt: skip
    g = nom.gravity

    def phys(row: dict[str, float]) -> dict[str, float]:
        return physical(row, m, nom.l_cm, nom.j_eq_y, g, fix_l, fix_jy, theta0)

    at = phys(point)
    boot_phys = [phys(dict(zip(names, row, strict=True))) for row in boots]
    alt_phys = [phys(a) for a in alts]
    terms = {k: interval(np.array([bp[k] for bp in boot_phys]), at[k], [a[k] for a in alt_phys])
             for k in TERMS}  # fmt: skip
    for k in held:
        if k in terms:
            terms[k] = Estimate(at[k], at[k], at[k])
    warnings = []
    for k, e in combos.items():
        if e.rel <= POOR_REL or k in OFFSETS:
            continue
        term, motion = HOLDS.get(k, ("", ""))
        cost = f": {term} is held at rig.params ({motion} fixes it)" if term in held else ""
        warnings.append(f"poor excitation: {k} is known to +-{e.rel:.0%} only{cost}")
    if z is None:
        warnings.append(f"no {', '.join(EXOGENOUS)} columns (fly heli-experiment "
                        "excite): least squares, too narrow under encoder noise")  # fmt: skip
    cond = tuple(float(np.linalg.cond(x / np.sqrt(np.mean(x**2, axis=0)))) for x in (xp, xy))
    for row, c in zip(("pitch", "yaw"), cond, strict=True):
        if c > 1e3:
            warnings.append(f"poor excitation: the {row} regressors are nearly dependent "
                            f"(condition {c:.0f})")  # fmt: skip
    ident = Identified(
        combos, terms, held, m, theta0,
        (_nrmse(xp[fit], yp[fit], pp), _nrmse(xy[fit], yy[fit], py)),
        (_nrmse(xp[val], yp[val], pp), _nrmse(xy[val], yy[val], py)),
        (math.nan, math.nan), warnings, n * s.period, cond, (nom.l_cm, nom.j_eq_y, g),
        METHOD_IV if z is not None else METHOD_LS,
    )  # fmt: skip
    ident.sim_rms_deg, ident.sim = simulated(cfg, ident, s, cut)
    return ident


def simulated(cfg: Config, ident: Identified, s: Signals,
              cut: int) -> tuple[tuple[float, float], dict[str, np.ndarray]]:  # fmt: skip
    """The identified plant flown with the recorded volts over the held-out segment,
    restarted from the measured (filtered) state every WINDOW_S: the RMS angle error
    (deg) and the series to plot."""
    from heli_hil.device_sim.plant import Plant
    from heli_hil.device_sim.scenario import Uncertainty

    raw, keep = s.raw, s.keep[cut:]
    plant = Plant(ident.params(cfg), Uncertainty((1.0,) * 4, (0.0, 0.0), (0.0, 0.0), 0.0),
                  cfg.rig.si("pitch_stops_deg"), cfg.rig.si("rest_pose_deg"))  # fmt: skip
    per = max(2, round(WINDOW_S / s.period))
    dist = (ident.combos["df1"].value, ident.combos["df2"].value)
    t_out: list[float] = []
    th_m: list[float] = []
    ps_m: list[float] = []
    th_s: list[float] = []
    ps_s: list[float] = []
    j = 0
    while j < len(keep) - 1:
        plant.state = (float(s.th[cut + j]), float(raw["psi"][keep[j]]),
                       float(s.dth[cut + j]), float(s.dps[cut + j]))  # fmt: skip
        q = j
        while q < min(j + per, len(keep) - 1) and keep[q + 1] == keep[q] + 1:
            r0 = keep[q]
            t_out.append(raw["t"][r0])
            th_m.append(raw["theta"][r0])
            ps_m.append(raw["psi"][r0])
            th_s.append(plant.state[0])
            ps_s.append(plant.state[1])
            plant.advance((raw["u_theta"][r0], raw["u_psi"][r0]), s.period, cfg.run.substeps,
                          dist)  # fmt: skip
            q += 1
        j = q + 1 if q == j else q
    series = {k: np.asarray(v) for k, v in (("t", t_out), ("theta", th_m), ("psi", ps_m),
                                             ("theta_sim", th_s), ("psi_sim", ps_s))}  # fmt: skip
    rms = tuple(float(np.degrees(np.sqrt(np.mean((series[f"{a}_sim"] - series[a]) ** 2))))
                for a in ("theta", "psi"))  # fmt: skip
    return (rms[0], rms[1]), series


def plot(ident: Identified, path: Path) -> None:
    """Measured against simulated on the held-out segment (deg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = ident.sim
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(10, 6))
    for ax, a, label in zip(axes, ("theta", "psi"), ("pitch", "yaw"), strict=True):
        ax.plot(d["t"], np.degrees(d[a]), ".", ms=1.5, label="measured")
        ax.plot(d["t"], np.degrees(d[f"{a}_sim"]), ".", ms=1.5, label="identified model")
        ax.set_ylabel(f"{label} [deg]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    axes[-1].set_xlabel(f"t [s] (held out; restarted from the measured state every "
                        f"{WINDOW_S:g} s)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plant_yaml(cfg: Config, ident: Identified, source: Path, intervals: bool) -> str:
    """A config file (merged over configs/default.yaml like any --config): rig.params
    the identified plant, and montecarlo.uncertainty's plant terms about it: the same
    relative spread as the config's (default) or, with `intervals`, uniform over the
    95 % intervals found (the thrust gains' deltas and the amplifiers' errors then
    removed: the intervals hold them)."""
    import yaml

    p = ident.params(cfg)
    params = {k: float(f"{getattr(p, k):.6g}") for k in cfg.rig.params.model_dump()}
    unc: dict[str, Any] = {}
    nom = cfg.rig.params
    for key, dist in cfg.montecarlo.uncertainty.items():
        section, _, name = key.partition(".")
        if section != "plant":
            continue
        est = ident.terms.get(name)
        if intervals and est is not None and est.high > est.low:
            unc[key] = {"uniform": [float(f"{est.low:.6g}"), float(f"{est.high:.6g}")]}
        elif dist.uniform is not None:
            scale = getattr(p, name) / getattr(nom, name)
            lo, hi = sorted(v * scale for v in dist.uniform)
            unc[key] = {"uniform": [float(f"{lo:.6g}"), float(f"{hi:.6g}")]}
    if intervals:
        for key in UNCERTAIN_PARAMETERS:
            if key.startswith(("gain_error.", "amplifier_error.")):
                unc[key] = None
    head = [
        f"# identified by heli-experiment identify from {source}",
        "# (docs/identify-and-tune.md): --config for heli-devsim, heli-hil, heli-experiment",
        f"# held, not identified: {'; '.join(f'{k}: {v}' for k, v in ident.held.items())}",
        "# 95 % intervals (bootstrap):",
        *(f"#   {k}: {e.value:.6g} [{e.low:.6g}, {e.high:.6g}]" for k, e in ident.terms.items()
          if k not in ident.held),
        "# montecarlo.uncertainty: " + ("uniform over those intervals" if intervals
                                        else "the config's spread, about the values found"),
    ]  # fmt: skip
    df = [float(f"{ident.combos[k].value:.6g}") for k in ("df1", "df2")]
    body = yaml.safe_dump({
        "rig": {"params": params},
        # heli-devsim's plant: the terms above and the mean Delta f found (eq. 2)
        "scenarios": {"identified": {"disturbance_mean": df}},
        "device": {"scenario": "identified"},
        "montecarlo": {"uncertainty": unc},
    }, sort_keys=False)  # fmt: skip
    return "\n".join(head) + "\n" + body


def report_lines(ident: Identified, truth: HeliParams | None = None,
                 disturbance: tuple[float, float] = (0.0, 0.0)) -> list[str]:  # fmt: skip
    """The identification as markdown lines: the combinations, the terms, what is held,
    the errors and the warnings."""
    lines = ["| combination | value | 95 % interval | +- |" + (" true |" if truth else ""),
             "|---|---|---|---|" + ("---|" if truth else "")]  # fmt: skip
    true_c = combinations(truth, ident.theta0, disturbance) if truth else {}
    for k, e in ident.combos.items():
        tv = f" {true_c[k]:.5g} |" if truth else ""
        lines.append(f"| {k} | {e.value:.5g} | [{e.low:.5g}, {e.high:.5g}] | {e.rel:.1%} |{tv}")
    lines += ["", "| term | value | 95 % interval | +- | given |" + (" true |" if truth else ""),
              "|---|---|---|---|---|" + ("---|" if truth else "")]  # fmt: skip
    true_t = ident.true_terms(truth, disturbance) if truth else {}
    for k, e in ident.terms.items():
        if k in ident.held:
            continue
        tv = f" {true_t[k]:.5g} |" if truth else ""
        on = ", ".join(f"{h} held" for h in ident.depends(k)) or "-"
        lines.append(f"| {k} | {e.value:.5g} | [{e.low:.5g}, {e.high:.5g}] | {e.rel:.1%} | "
                     f"{on} |{tv}")  # fmt: skip
    if any(ident.depends(k) for k in ident.terms):
        lines += ["", "A term `given` a held one is that held value's consequence, not the rig's "
                  "own: scale it with the held term's true value"
                  + (" (the `true` column is the known plant's, mapped with the same held value)"
                     if truth else "") + "."]  # fmt: skip
    lines += ["", f"- solved by {ident.method}",
              *(f"- held: {k} at {v}" for k, v in ident.held.items()),
              "- the amplifiers' gain errors are not told apart from the thrust gains: each "
              "multiplies its motor's column (k_pp, k_yp: pitch; k_py, k_yy: yaw), so the k "
              "found are the products",
              f"- {ident.usable_s:.1f} s usable; equation error (rms residual / rms "
              f"acceleration) fit {ident.fit_nrmse[0]:.3f} / {ident.fit_nrmse[1]:.3f}, held-out "
              f"{ident.val_nrmse[0]:.3f} / {ident.val_nrmse[1]:.3f} (pitch / yaw)",
              f"- simulated against measured on the held-out {HOLDOUT:.0%}: rms "
              f"{ident.sim_rms_deg[0]:.3f} deg pitch, {ident.sim_rms_deg[1]:.3f} deg yaw "
              f"(restarted from the measured state every {WINDOW_S:g} s)",
              *(f"- WARNING: {w}" for w in ident.warnings)]  # fmt: skip
    return lines
