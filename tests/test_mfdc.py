"""MFDDC from data: the recorder's files, bad data, and the learned compensator."""

import subprocess
import sys

import numpy as np
import pytest
import yaml

from heli_hil.config import CONFIG_DIR, load_config
from heli_hil.controllers.registry import make_controller
from heli_hil.controllers.weights import load_weights
from heli_hil.tools import train_mfdc
from heli_hil.tools.irl import TrainingError, TrainingResult
from heli_hil.tools.mfdc_data import (
    COLUMNS,
    DataError,
    TrainingData,
    collect_simulated,
    load_training_data,
    save_training_data,
)
from heli_hil.tools.mfdc_learn import check_result, error_dynamics
from heli_hil.tools.simulate import simulate

# one worker takes this module (./run.sh test: --dist loadgroup): its module
# fixtures (the recording and the training) are made once, not once a worker
pytestmark = pytest.mark.xdist_group("mfdc")


@pytest.fixture(scope="module")
def recorded(cfg):
    return collect_simulated(cfg)


@pytest.fixture(scope="module")
def data_file(recorded, tmp_path_factory):
    path = tmp_path_factory.mktemp("mfdc") / "data.npz"
    save_training_data(path, recorded, {"source": "test"})
    return path


@pytest.fixture(scope="module")
def learned(data_file, tmp_path_factory):
    """The weights `heli-train-mfdc --data data_file` writes (at the defaults): one
    training, which three tests judge."""
    out = tmp_path_factory.mktemp("learned") / "learned.yaml"
    assert train_mfdc.main(["--data", str(data_file), "--out", str(out)]) == 0
    return out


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
        [sys.executable, "-m", "heli_hil.tools.train_mfdc", "--data", str(bad), "--out", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    text = (proc.stdout + proc.stderr).strip()
    assert "Traceback" not in text and len(text.splitlines()) == 1
    assert "e_theta" in text and not out.exists()


def test_an_out_that_cannot_be_written_is_refused_before_the_training(tmp_path, capsys):
    """--out in a folder that is not there: one line, exit 2, before the data is read
    (it trained for 8 s, then a FileNotFoundError traceback, exit 1)."""
    out = tmp_path / "no" / "such" / "w.yaml"
    assert train_mfdc.main(["--data", str(tmp_path / "unread.csv"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"--out {out}: cannot write" in err, err
    assert not out.parent.exists()


def test_window_outside_the_data_is_refused(data_file, tmp_path):
    code = train_mfdc.main(
        ["--data", str(data_file), "--out", str(tmp_path / "w.yaml"), "--window", "30", "40"]
    )
    assert code == 2


def test_learned_compensator_beats_ipd_on_every_tracking_reference(cfg, learned):
    """Issue bar: weights learned from simulated data (not the preset) make iPD-MFDDC
    stable and better than iPD on circle, square and harmonic, uncertain scenario."""
    out = learned
    doc = yaml.safe_load(out.read_text())
    assert doc["provenance"]["converged"]
    assert doc["provenance"]["window_s"] == list(cfg.mfdc.train.window_s)
    for ref in ("circle", "square", "harmonic"):
        ipd = simulate(cfg, "ipd", ref, "uncertain").j_iae()
        mfdc = simulate(
            cfg,
            make_controller(
                "ipd_mfdc", cfg.updated({"controllers": {"ipd_mfdc": {"weights": out}}})
            ),
            ref,
            "uncertain",
        ).j_iae()
        assert mfdc < ipd, ref


def test_heli_hil_names_the_weights_file_it_flew(learned, capsys):
    """A flight's summary says which weights ipd_mfdc flew: learned ones are files of
    the user's, and two look alike in a summary."""
    from heli_hil import cli

    argv = ["--backend", "sim", "--lockstep", "--no-telemetry", "--controller", "ipd_mfdc",
            "--weights", str(learned), "--duration", "0.2"]  # fmt: skip
    assert cli.main(argv) == 0
    assert f"note: ipd_mfdc flew the weights of {learned.resolve()}" in capsys.readouterr().out


def test_shipped_weights_are_what_the_documented_commands_produce(learned):
    shipped = np.array(load_weights(CONFIG_DIR / "weights" / "learned_sim.yaml"))
    assert np.allclose(np.array(load_weights(learned)), shipped, atol=1e-6)


def test_paper_preset_loads_and_differs(cfg):
    preset = load_weights(CONFIG_DIR / "weights" / "paper_w13.yaml")
    assert preset[0][:2] == (-4.24, -13.89)
    assert preset != load_weights(cfg.resolve(cfg.controllers.ipd_mfdc.weights))


# -- what the trainer refuses (issue 11), each with a one-line reason and exit 2 --------
def run_trainer(data, out, *extra):
    proc = subprocess.run(
        [sys.executable, "-m", "heli_hil.tools.train_mfdc", "--data", str(data), "--out", str(out),
         *extra], capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    return proc


def assert_refused(proc, out, message):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err = proc.stderr.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_probe_data_with_stop_contact_is_refused(cfg, tmp_path):
    """0.2 x eq. (54) throws the arm onto its stops during collection (docs/mfdc.md)."""
    strong = load_config(overrides={"mfdc": {"collect": {"probe_scale": 0.2}}})
    cols = collect_simulated(strong)
    lo, hi = np.radians(cfg.rig.pitch_stops_deg)
    assert cols["theta"].min() <= lo + 1e-3 and cols["theta"].max() >= hi - 1e-3  # both stops
    data = tmp_path / "strong.npz"
    save_training_data(data, cols, {"source": "test"})
    out = tmp_path / "w.yaml"
    assert_refused(run_trainer(data, out), out, "the pitch touches a stop in the training window")


def _with_lost_samples(recorded, tmp_path, t0, n):
    """The recording with n samples after t0 lost (gone from every column; k says so)."""
    cols = {c: np.asarray(v) for c, v in recorded.items() if c in COLUMNS}
    cols["k"] = np.arange(len(cols["t"]), dtype=float)
    keep = np.ones(len(cols["t"]), dtype=bool)
    i = int(np.searchsorted(cols["t"], t0))
    keep[i : i + n] = False
    path = tmp_path / f"gap{t0:g}.csv"
    save_training_data(path, {c: v[keep] for c, v in cols.items()}, {})
    return path


def test_a_gap_inside_the_window_is_refused(recorded, tmp_path):
    data = _with_lost_samples(recorded, tmp_path, 12.0, 3)
    out = tmp_path / "w.yaml"
    assert_refused(run_trainer(data, out), out, "3 lost sample(s) between t = 11.995 and 12.015")


def test_a_gap_outside_the_window_is_named_and_trains(recorded, learned, tmp_path):
    data = _with_lost_samples(recorded, tmp_path, 2.0, 3)
    loaded = load_training_data(data)
    assert loaded.gaps == ((pytest.approx(1.995), pytest.approx(2.015)),)
    out = tmp_path / "w.yaml"
    proc = run_trainer(data, out)
    assert proc.returncode == 0, proc.stderr
    assert "gap: 3 sample(s) lost after t = 1.995 s" in proc.stdout
    assert np.allclose(load_weights(out), load_weights(learned), atol=1e-6)  # the same window


def test_closed_loop_data_is_refused(cfg, tmp_path):
    """A flight of ipd_mfdc itself: its behaviour input is its own compensator."""
    run = simulate(cfg, "ipd_mfdc", "circle", "uncertain", duration=21.0)
    d = run.data
    data = tmp_path / "flight.npz"
    save_training_data(data, d, {})
    out = tmp_path / "w.yaml"
    assert_refused(run_trainer(data, out), out, "closed-loop-only data")


def test_weights_that_destabilise_the_loop_are_refused(cfg):
    """The issue's closed-loop recording trained to a pitch e weight of +1.86: with
    alpha = 18 that more than cancels k_p."""
    bad = ((1.86, 0.0, 0.0, 0.0, 0.0, 0.0), (0.0, -0.5, 0.0, -0.2, 0.0, 0.0))
    assert error_dynamics(bad, cfg.controllers.ipd).real.max() > 0
    shipped = load_weights(CONFIG_DIR / "weights" / "learned_sim.yaml")
    assert error_dynamics(shipped, cfg.controllers.ipd).real.max() < 0
    result = TrainingResult(np.zeros((4, 2)), np.zeros(10), 5, True)
    data = TrainingData.from_columns(collect_simulated(cfg), {})
    with pytest.raises(TrainingError, match="unstable"):
        check_result(data, cfg, bad, result)
    underdamped = ((-0.2, 0.0, 0.18, 0.0, 0.0, 0.0), (0.0, -0.2, 0.0, 0.2, 0.0, 0.0))
    with pytest.raises(TrainingError, match="damped by"):
        check_result(data, cfg, underdamped, result)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"checks": {"max_holdout_residual": 0.01}}, "do not generalise"),
        ({"max_iterations": 3}, "did not converge in 3 iterations"),
    ],
)
def test_a_result_that_fails_its_checks_is_not_written(data_file, tmp_path, override, message):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text(yaml.safe_dump({"mfdc": {"train": override}}))
    out = tmp_path / "w.yaml"
    assert_refused(run_trainer(data_file, out, "--config", str(cfg_file)), out, message)


def _csv(path, cols):
    names = list(cols)
    rows = np.column_stack([cols[n] for n in names])
    body = "\n".join(",".join(f"{v:.9g}" for v in r) for r in rows)
    path.write_text(",".join(names) + "\n" + body)
    return path


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p, c: p.write_text(""), "bad.csv is empty"),
        (lambda p, c: p.write_text(",".join(COLUMNS) + "\n"), "has a header but no samples"),
        (lambda p, c: p.write_text(_csv(p, c).read_text()[:-40]), "sample 4001 has"),
        (lambda p, c: p.write_text(_csv(p, c).read_text().replace("\n", "\nx", 2)), "'x0'"),
        (  # a probe run's log without its u_mfc columns: not a plain iPD run's u_cmd
            lambda p, c: _csv(
                p,
                {
                    **{k: v for k, v in c.items() if not k.startswith("u_mfc")},
                    "k": np.arange(len(c["t"])),
                    "u_cmd_theta": c["u_theta"],
                    "u_cmd_psi": c["u_psi"],
                    "u_ddc_theta": c["u_theta"] - c["u_mfc_theta"],
                    "u_ddc_psi": c["u_psi"] - c["u_mfc_psi"],
                },
            ),
            "column u_mfc_theta is missing",
        ),
    ],
    ids=["empty", "header-only", "truncated", "not-a-number", "u_mfc-missing"],
)
def test_the_trainer_refuses_a_broken_csv_in_one_line_naming_it(recorded, tmp_path, make, message):
    """Each is one line on stderr (no library warning, no numpy hint), exit 2, and no
    weights file."""
    cols = {k: np.asarray(recorded[k]) for k in COLUMNS}
    data = tmp_path / "bad.csv"
    make(data, cols)
    out = tmp_path / "w.yaml"
    assert_refused(run_trainer(data, out), out, message)
