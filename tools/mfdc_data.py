"""Training data for the MFDDC compensator (Section V-B): collect, save, load, check.

The file holds, per sample, the tracking error state of the iPD loop (e, e' estimate,
integral of e), the iPD's own input u_mfc and the voltage actually applied u; the
behaviour compensator is u' = u - u_mfc. Any source that can name those signals (the
simulator here, a HIL recording, a hardware log) writes the same file with
`save_training_data`, so the trainer never knows where the samples came from.
Formats: .npz (arrays plus a JSON `meta`) or .csv (a header row of column names).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.signal import butter, filtfilt

from heli_hil.config import Config
from heli_hil.controllers.registry import make_probing_controller
from heli_hil.csvio import write_columns
from heli_hil.errors import HeliError
from heli_hil.references import hover_reference
from heli_hil.tools.simulate import simulate

STATE_COLUMNS = ("e_theta", "e_psi", "de_theta", "de_psi", "int_e_theta", "int_e_psi")
COLUMNS = ("t", "theta", "psi", *STATE_COLUMNS, "u_mfc_theta", "u_mfc_psi", "u_theta", "u_psi")
FORMAT = "heli_hil.mfdc_data/2"


class DataError(HeliError, ValueError):
    """A training-data file that cannot be used, with what is wrong in one line."""


Gap = tuple[float, float]  # (t of the last sample before, t of the first after)


@dataclass
class TrainingData:
    """Samples on a fixed time grid, possibly with gaps (lost samples); `x` the error
    state (N, 6), `u_behaviour` = u - u_mfc, `y` the measured angles and `u` the applied
    volts (N, 2 each)."""

    t: np.ndarray
    x: np.ndarray
    u_behaviour: np.ndarray
    y: np.ndarray
    u: np.ndarray
    dt: float
    meta: dict[str, Any]
    gaps: tuple[Gap, ...] = ()

    @classmethod
    def from_columns(
        cls,
        cols: dict[str, np.ndarray],
        meta: dict[str, Any],
        dt: float | None = None,
        gaps: tuple[Gap, ...] = (),
    ) -> TrainingData:
        """From COLUMNS (checked by the caller; by default gap-free at the median step);
        u' = u - u_mfc."""
        dt = float(np.median(np.diff(cols["t"]))) if dt is None else dt
        x = np.column_stack([cols[c] for c in STATE_COLUMNS])
        u = np.column_stack([cols["u_theta"], cols["u_psi"]])
        u_b = u - np.column_stack([cols["u_mfc_theta"], cols["u_mfc_psi"]])
        y = np.column_stack([cols["theta"], cols["psi"]])
        return cls(cols["t"], x, u_b, y, u, dt, meta, gaps)

    def _take(self, m: np.ndarray, gaps: tuple[Gap, ...]) -> TrainingData:
        return TrainingData(
            self.t[m], self.x[m], self.u_behaviour[m], self.y[m], self.u[m], self.dt,
            self.meta, gaps,
        )  # fmt: skip

    def segment(self, start: float, end: float, what: str = "training window") -> TrainingData:
        """The gap-free stretch of samples that holds [start, end]; a DataError if the
        data does not cover it or a gap falls inside it."""
        if start < self.t[0] - 1e-9 or end > self.t[-1] + 1e-9:
            raise DataError(
                f"{what} [{start:g}, {end:g}] s is not inside the data, which spans "
                f"[{self.t[0]:g}, {self.t[-1]:g}] s"
            )
        lo, hi = -np.inf, np.inf
        for a, b in self.gaps:
            if a < end and b > start:
                lost = round((b - a) / self.dt) - 1
                raise DataError(
                    f"{lost} lost sample(s) between t = {a:.3f} and {b:.3f} s fall inside "
                    f"the {what} [{start:g}, {end:g}] s; choose a stretch without gaps"
                )
            if b <= start:
                lo = max(lo, b)
            elif a >= end:
                hi = min(hi, a)
        return self._take((self.t >= lo - 1e-9) & (self.t <= hi + 1e-9), ())

    def window(self, start: float, end: float, what: str = "training window") -> TrainingData:
        """The samples with start <= t <= end, none lost in between."""
        seg = self.segment(start, end, what)
        m = (seg.t >= start - 1e-9) & (seg.t <= end + 1e-9)
        if m.sum() < 2:
            raise DataError(f"{what} [{start:g}, {end:g}] s holds {int(m.sum())} samples")
        return seg._take(m, ())

    def zero_phase(self, cutoff_hz: float) -> TrainingData:
        """The error state recomputed offline from the recorded errors: e low-passed
        forwards and backwards (no lag), e' its derivative, int e its integral. The
        online e' estimate lags e, so (e, [e']_est) is not a state whose derivative is
        (e', e''); this one is (docs/mfdc.md). Only for gap-free data (`segment`)."""
        if self.gaps:
            raise DataError("the zero-phase filter needs gap-free data (take a segment first)")
        nyquist = 0.5 / self.dt
        if not 0.0 < cutoff_hz < nyquist:
            raise DataError(f"derivative cutoff {cutoff_hz:g} Hz must lie in (0, {nyquist:g}) Hz")
        b, a = butter(2, cutoff_hz / nyquist)
        if len(self.t) <= 3 * max(len(a), len(b)):
            raise DataError(f"{len(self.t)} samples are too few for the zero-phase filter")
        e = filtfilt(b, a, self.x[:, :2], axis=0)
        de = np.gradient(e, self.dt, axis=0)
        ie = cumulative_trapezoid(e, dx=self.dt, axis=0, initial=0.0) + self.x[0, 4:]
        return TrainingData(
            self.t, np.hstack([e, de, ie]), self.u_behaviour, self.y, self.u, self.dt, self.meta
        )


def collect_simulated(cfg: Config, seed: int | None = None) -> dict[str, np.ndarray]:
    """Fly the data collection of `mfdc.collect` in the simulator (the controller and
    reference of `heli-hil --probe`) and return the columns; `seed` defaults to the
    configured one."""
    c = cfg.mfdc.collect
    ctrl = make_probing_controller(cfg, c.probe_scale)
    ref = hover_reference(c.si("hover_deg"))
    run = simulate(
        cfg, ctrl, ref, c.scenario, duration=c.duration_s, seed=c.seed if seed is None else seed
    )
    return {name: run.data[name] for name in COLUMNS}


def save_training_data(path: Path, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write the columns (all of COLUMNS, and `k` if given; equal length) to .npz or .csv."""
    missing = [c for c in COLUMNS if c not in columns]
    if missing:
        raise DataError(f"cannot save training data without columns {missing}")
    names = [*COLUMNS, *(["k"] if "k" in columns else [])]
    if path.suffix == ".npz":
        meta_json = json.dumps({"format": FORMAT, "columns": names, **meta})
        np.savez(path, meta=np.array(meta_json), **{c: np.asarray(columns[c]) for c in names})
    elif path.suffix == ".csv":
        write_columns(path, {c: columns[c] for c in names}, fmt="%.12g")
    else:
        raise DataError(f"{path}: training data must be .npz or .csv")


def training_columns(cols: dict[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    """The COLUMNS (and `k` if present) from the time series of an iPD-based run, as the
    service's --log and the telemetry recorder write them; a plain iPD run has no
    compensator, so its u_mfc is its u_cmd."""
    if "de_theta" not in cols:
        raise DataError(f"{where}: the run has no iPD internals (fly ipd or ipd_mfdc)")
    out = dict(cols)
    for axis in ("theta", "psi"):
        if f"u_mfc_{axis}" in out:
            continue
        if f"u_ddc_{axis}" in out:  # a compensated run (a probe): its u_cmd is not its u_mfc
            raise DataError(f"{where}: column u_mfc_{axis} is missing (a compensated run logs it)")
        if f"u_cmd_{axis}" in out:
            out[f"u_mfc_{axis}"] = out[f"u_cmd_{axis}"]
    return {c: out[c] for c in (*COLUMNS, "k") if c in out}


def _from_recording(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Training columns from a heli-telemetry recording of an iPD-based controller."""
    from heli_hil.tools.recording import RecordingError, state_columns

    try:
        rec = state_columns(path)
    except RecordingError as exc:
        raise DataError(str(exc)) from None
    meta = {"source": "heli-telemetry recording", "file": str(path)}
    return training_columns(rec, str(path)), meta


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    """A header row of names and rows of numbers; a DataError names the row that is not
    (an empty file, a header alone, a truncated or garbled row)."""
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    if not lines:
        raise DataError(f"{path} is empty")
    header = [h.strip() for h in lines[0].split(",")]
    if len(lines) == 1:
        raise DataError(f"{path} has a header but no samples")
    table = np.empty((len(lines) - 1, len(header)))
    for i, line in enumerate(lines[1:]):
        values = line.split(",")
        if len(values) != len(header):
            raise DataError(
                f"{path}: sample {i + 1} has {len(values)} values where the header names "
                f"{len(header)} (a truncated file?)"
            )
        try:
            table[i] = [float(v) for v in values]
        except ValueError:
            bad = next(v for v in values if not _is_number(v))
            raise DataError(f"{path}: sample {i + 1}: {bad.strip()!r} is not a number") from None
    return header, table


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    if path.suffix == ".mcap":
        return _from_recording(path)
    if path.suffix not in (".npz", ".csv"):
        raise DataError(f"{path}: training data must be .npz, .csv or a .mcap recording")
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
                return {k: np.asarray(z[k], dtype=float) for k in z.files if k != "meta"}, meta
        header, table = _read_csv(path)
        cols = {h: table[:, i] for i, h in enumerate(header)}
        if "u_cmd_theta" in cols:  # a run's time series: a heli-hil --log
            meta = {"source": "heli-hil --log", "file": str(path)}
            return training_columns(cols, str(path)), meta
        return cols, {}
    except (ValueError, OSError, KeyError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"{path}: unreadable training data ({exc})") from None


def _grid(path: Path, t: np.ndarray, k: np.ndarray | None) -> tuple[float, tuple[Gap, ...]]:
    """The sample time and the gaps (lost samples) of a time column: every step must be
    one sample time, or a whole number of them where samples were lost. With the cycle
    index `k` the gaps are where k skips."""
    steps = np.diff(t)
    if k is not None:
        dk = np.diff(k)
        if np.any(dk < 1) or np.any(dk != np.round(dk)):
            raise DataError(f"{path}: the cycle index k must increase in whole steps")
        dt = float(np.median(steps / dk))
        lost = dk - 1
    else:
        dt = float(np.median(steps)) if len(steps) else 0.0
        lost = np.round(steps / dt) - 1 if dt > 0 else steps
    n_steps = lost + 1
    if (
        dt <= 0
        or np.any(n_steps < 1)
        or (np.max(np.abs(steps - n_steps * dt)) > 1e-6 * max(1.0, dt) + 1e-9)
    ):
        raise DataError(
            f"{path}: t must increase in equal steps (one sample time, or whole multiples "
            "of it where samples were lost)"
        )
    at = np.flatnonzero(lost > 0)
    return dt, tuple((float(t[i]), float(t[i + 1])) for i in at)


def load_training_data(path: Path, min_samples: int = 50) -> TrainingData:
    """Read and check a training-data file; a DataError says what is wrong. Lost
    samples are allowed: they are listed in `gaps`, and refused only where the
    training uses them (TrainingData.window)."""
    cols, meta = _read(path)
    missing = [c for c in COLUMNS if c not in cols]
    if missing:
        raise DataError(f"{path}: missing columns {missing} (need {list(COLUMNS)})")
    n = len(cols["t"])
    if any(len(cols[c]) != n for c in cols):
        raise DataError(f"{path}: columns have different lengths")
    if n < min_samples:
        raise DataError(f"{path}: {n} samples is too short (need at least {min_samples})")
    for c in COLUMNS:
        if not np.all(np.isfinite(cols[c])):
            bad = int(np.argmax(~np.isfinite(cols[c])))
            raise DataError(f"{path}: column {c} has a non-finite value at row {bad}")
    dt, gaps = _grid(path, cols["t"], cols.get("k"))
    for c in STATE_COLUMNS:
        if np.ptp(cols[c]) == 0.0:
            raise DataError(f"{path}: column {c} is constant, the data carries no excitation")
    return TrainingData.from_columns(cols, meta, dt, gaps)
