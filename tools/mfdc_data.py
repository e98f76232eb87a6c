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
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.signal import butter, filtfilt

from controllers.ipd_mfdc import IPDMFDC
from heli_hil.config import Config
from heli_hil.csvio import write_columns
from heli_hil.references import Step
from heli_hil.units import deg2rad
from tools.simulate import simulate

STATE_COLUMNS = ("e_theta", "e_psi", "de_theta", "de_psi", "int_e_theta", "int_e_psi")
COLUMNS = ("t", *STATE_COLUMNS, "u_mfc_theta", "u_mfc_psi", "u_theta", "u_psi")
FORMAT = "heli_hil.mfdc_data/1"


class DataError(ValueError):
    """A training-data file that cannot be used, with what is wrong in one line."""


@dataclass
class TrainingData:
    """Samples at a fixed step; `x` the error state (N, 6), `u_behaviour` = u - u_mfc."""

    t: np.ndarray
    x: np.ndarray
    u_behaviour: np.ndarray
    dt: float
    meta: dict[str, Any]

    @classmethod
    def from_columns(cls, cols: dict[str, np.ndarray], meta: dict[str, Any]) -> TrainingData:
        """From COLUMNS (checked by the caller); u' = u - u_mfc."""
        x = np.column_stack([cols[c] for c in STATE_COLUMNS])
        u_b = np.column_stack(
            [cols["u_theta"] - cols["u_mfc_theta"], cols["u_psi"] - cols["u_mfc_psi"]]
        )
        return cls(cols["t"], x, u_b, float(np.median(np.diff(cols["t"]))), meta)

    def window(self, start: float, end: float) -> TrainingData:
        """The samples with start <= t <= end."""
        m = (self.t >= start - 1e-9) & (self.t <= end + 1e-9)
        if m.sum() < 2:
            raise DataError(
                f"window [{start:g}, {end:g}] s holds {int(m.sum())} samples; the data spans "
                f"[{self.t[0]:g}, {self.t[-1]:g}] s"
            )
        return TrainingData(self.t[m], self.x[m], self.u_behaviour[m], self.dt, self.meta)

    def zero_phase(self, cutoff_hz: float) -> TrainingData:
        """The error state recomputed offline from the recorded errors: e low-passed
        forwards and backwards (no lag), e' its derivative, int e its integral. The
        online e' estimate lags e, so (e, [e']_est) is not a state whose derivative is
        (e', e''); this one is (docs/mfdc.md)."""
        nyquist = 0.5 / self.dt
        if not 0.0 < cutoff_hz < nyquist:
            raise DataError(f"derivative cutoff {cutoff_hz:g} Hz must lie in (0, {nyquist:g}) Hz")
        b, a = butter(2, cutoff_hz / nyquist)
        if len(self.t) <= 3 * max(len(a), len(b)):
            raise DataError(f"{len(self.t)} samples are too few for the zero-phase filter")
        e = filtfilt(b, a, self.x[:, :2], axis=0)
        de = np.gradient(e, self.dt, axis=0)
        ie = cumulative_trapezoid(e, dx=self.dt, axis=0, initial=0.0) + self.x[0, 4:]
        return TrainingData(self.t, np.hstack([e, de, ie]), self.u_behaviour, self.dt, self.meta)


def probe_eq54(scale: float) -> Any:
    """The probing signal of eq. (54), times `scale`."""

    def probe(t: float) -> tuple[float, float]:
        return (
            -0.5 * scale * (math.sin(0.4 * t) + 2.0 * math.sin(1.6 * t)),
            -0.5 * scale * (math.sin(0.5 * t) + math.sin(1.9 * t) + math.sin(9.1 * t)),
        )

    return probe


def collect_simulated(
    cfg: Config,
    scenario: str,
    duration: float,
    hover_deg: tuple[float, float],
    probe_scale: float,
    w_u0: tuple[tuple[float, ...], tuple[float, ...]],
    seed: int | None = None,
) -> dict[str, np.ndarray]:
    """Fly the iPD loop to a hover point with the eq. (54) probe (times `probe_scale`)
    plus the initial policy `w_u0` as behaviour compensator, and return the columns."""
    c = cfg.controllers
    ctrl = IPDMFDC(c.ipd, w_u0, cfg.derivative_filter, cfg.run.period_s, probe_eq54(probe_scale))
    hover = (deg2rad(hover_deg[0]), deg2rad(hover_deg[1]))
    rest = (deg2rad(cfg.rig.rest_pose_deg[0]), deg2rad(cfg.rig.rest_pose_deg[1]))
    run = simulate(cfg, ctrl, Step(rest, hover, 0.0), scenario, duration=duration, seed=seed)
    return {name: run.data[name] for name in COLUMNS}


def save_training_data(path: Path, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write the columns (all of COLUMNS, equal length) to .npz or .csv."""
    missing = [c for c in COLUMNS if c not in columns]
    if missing:
        raise DataError(f"cannot save training data without columns {missing}")
    if path.suffix == ".npz":
        meta_json = json.dumps({"format": FORMAT, "columns": list(COLUMNS), **meta})
        np.savez(path, meta=np.array(meta_json), **{c: np.asarray(columns[c]) for c in COLUMNS})
    elif path.suffix == ".csv":
        write_columns(path, {c: columns[c] for c in COLUMNS}, fmt="%.12g")
    else:
        raise DataError(f"{path}: training data must be .npz or .csv")


def _from_recording(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Training columns from a heli-telemetry recording of an iPD-based controller."""
    from tools.recording import RecordingError, state_columns

    try:
        rec = state_columns(path)
    except RecordingError as exc:
        raise DataError(str(exc)) from None
    if "de_theta" not in rec:
        raise DataError(f"{path}: the recording has no iPD internals (record ipd or ipd_mfdc)")
    cols = {c: rec[c] for c in ("t", *STATE_COLUMNS, "u_theta", "u_psi")}
    # u_mfc is the iPD's own share; a plain iPD run has no compensator (u_mfc = u_cmd)
    cols["u_mfc_theta"] = rec.get("u_mfc_theta", rec["u_cmd_theta"])
    cols["u_mfc_psi"] = rec.get("u_mfc_psi", rec["u_cmd_psi"])
    return cols, {"source": "heli-telemetry recording", "file": str(path)}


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
        if path.suffix == ".csv":
            with path.open() as fh:
                header = [h.strip() for h in fh.readline().split(",")]
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            if table.shape[1] != len(header):
                raise DataError(f"{path}: {table.shape[1]} values per row, {len(header)} names")
            return {h: table[:, i] for i, h in enumerate(header)}, {}
    except (ValueError, OSError, KeyError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"{path}: unreadable training data ({exc})") from None
    raise DataError(f"{path}: training data must be .npz, .csv or a .mcap recording")


def load_training_data(path: Path, min_samples: int = 50) -> TrainingData:
    """Read and check a training-data file; a DataError says what is wrong."""
    cols, meta = _read(path)
    missing = [c for c in COLUMNS if c not in cols]
    if missing:
        raise DataError(f"{path}: missing columns {missing} (need {list(COLUMNS)})")
    n = len(cols["t"])
    if any(len(cols[c]) != n for c in COLUMNS):
        raise DataError(f"{path}: columns have different lengths")
    if n < min_samples:
        raise DataError(f"{path}: {n} samples is too short (need at least {min_samples})")
    for c in COLUMNS:
        if not np.all(np.isfinite(cols[c])):
            bad = int(np.argmax(~np.isfinite(cols[c])))
            raise DataError(f"{path}: column {c} has a non-finite value at row {bad}")
    steps = np.diff(cols["t"])
    dt = float(np.median(steps))
    if dt <= 0 or np.max(np.abs(steps - dt)) > 1e-6 * max(1.0, dt) + 1e-9:
        raise DataError(f"{path}: t must increase in equal steps (fixed sample time)")
    for c in STATE_COLUMNS:
        if np.ptp(cols[c]) == 0.0:
            raise DataError(f"{path}: column {c} is constant, the data carries no excitation")
    return TrainingData.from_columns(cols, meta)
