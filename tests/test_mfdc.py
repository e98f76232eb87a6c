"""MFDDC from data: the recorder's files, bad data, and the learned compensator."""

import subprocess
import sys

import numpy as np
import pytest
import yaml

from controllers.registry import make_controller
from controllers.weights import load_weights
from heli_hil.config import CONFIG_DIR
from tools import train_mfdc
from tools.mfdc_data import (
    COLUMNS,
    DataError,
    collect_simulated,
    load_training_data,
    save_training_data,
)
from tools.simulate import simulate


@pytest.fixture(scope="module")
def recorded(cfg):
    return collect_simulated(cfg)


@pytest.fixture(scope="module")
def data_file(recorded, tmp_path_factory):
    path = tmp_path_factory.mktemp("mfdc") / "data.npz"
    save_training_data(path, recorded, {"source": "test"})
    return path


def test_recording_has_the_papers_sample_count(recorded):
    assert len(recorded["t"]) == 4001  # 20 s at 5 ms, Section V-B
    assert set(COLUMNS) <= set(recorded)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip(recorded, tmp_path, suffix):
    path = tmp_path / f"d{suffix}"
    save_training_data(path, recorded, {"source": "test"})
    data = load_training_data(path)
    assert np.allclose(data.x[:, 0], recorded["e_theta"], atol=1e-10)
    assert np.allclose(data.u_behaviour[:, 1], recorded["u_psi"] - recorded["u_mfc_psi"])
    assert data.dt == pytest.approx(0.005)


def _broken(recorded, tmp_path, change):
    cols = {k: np.array(v, copy=True) for k, v in recorded.items() if k in COLUMNS}
    change(cols)
    path = tmp_path / "bad.npz"
    np.savez(path, **cols)
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda c: c.pop("u_mfc_psi"), r"missing columns \['u_mfc_psi'\]"),
        (lambda c: c["de_theta"].__setitem__(100, np.nan), "column de_theta has a non-finite"),
        (lambda c: c["e_psi"].fill(0.25), "column e_psi is constant"),
        (lambda c: c["t"].__setitem__(50, 0.2501), "equal steps"),
        (lambda c: [c.__setitem__(k, v[:20]) for k, v in list(c.items())], "too short"),
    ],
)
def test_bad_data_is_refused_with_a_reason(recorded, tmp_path, change, message):
    with pytest.raises(DataError, match=message):
        load_training_data(_broken(recorded, tmp_path, change))


def test_unreadable_and_wrong_kind_of_file(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(DataError, match="unreadable"):
        load_training_data(junk)
    with pytest.raises(DataError, match=r"must be \.npz, \.csv or a \.mcap"):
        load_training_data(tmp_path / "x.parquet")
    with pytest.raises(DataError, match="no such file"):
        load_training_data(tmp_path / "missing.npz")


def test_cli_refuses_bad_data_in_one_line_and_writes_nothing(recorded, tmp_path):
    bad = _broken(recorded, tmp_path, lambda c: c["e_theta"].__setitem__(7, np.inf))
    out = tmp_path / "w.yaml"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.train_mfdc", "--data", str(bad), "--out", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    text = (proc.stdout + proc.stderr).strip()
    assert "Traceback" not in text and len(text.splitlines()) == 1
    assert "e_theta" in text and not out.exists()


def test_window_outside_the_data_is_refused(data_file, tmp_path):
    code = train_mfdc.main(
        ["--data", str(data_file), "--out", str(tmp_path / "w.yaml"), "--window", "30", "40"]
    )
    assert code == 2


def test_learned_compensator_beats_ipd_on_every_tracking_reference(cfg, data_file, tmp_path):
    """Issue bar: weights learned from simulated data (not the preset) make iPD-MFDDC
    stable and better than iPD on circle, square and harmonic, uncertain scenario."""
    out = tmp_path / "learned.yaml"
    assert train_mfdc.main(["--data", str(data_file), "--out", str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    assert doc["provenance"]["converged"]
    assert doc["provenance"]["window_s"] == list(cfg.mfdc.train.window_s)
    for ref in ("circle", "square", "harmonic"):
        ipd = simulate(cfg, "ipd", ref, "uncertain").j_iae()
        mfdc = simulate(cfg, make_controller("ipd_mfdc", cfg, out), ref, "uncertain").j_iae()
        assert mfdc < ipd, ref


def test_shipped_weights_are_what_the_documented_commands_produce(data_file, tmp_path):
    out = tmp_path / "w.yaml"
    assert train_mfdc.main(["--data", str(data_file), "--out", str(out)]) == 0
    shipped = np.array(load_weights(CONFIG_DIR / "weights" / "learned_sim.yaml"))
    assert np.allclose(np.array(load_weights(out)), shipped, atol=1e-6)


def test_paper_preset_loads_and_differs(cfg):
    preset = load_weights(CONFIG_DIR / "weights" / "paper_w13.yaml")
    assert preset[0][:2] == (-4.24, -13.89)
    assert preset != load_weights(cfg.resolve(cfg.controllers.ipd_mfdc.weights))
