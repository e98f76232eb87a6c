"""Issue 35: excite the simulated rig over a real bus, identify its plant from the
service's own log, refuse bad recordings, and tune iPD for robustness over draws."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from heli_hil.config import load_config
from heli_hil.tools import experiment
from heli_hil.tools.identify import METHOD_IV, combinations, effective, identify
from tests.harness import TOLERANT, DeviceProcess, free_port, fresh_bus_spec

SHORT = str(Path(__file__).parent / "data" / "tune_short.yaml")


def test_excite_over_the_bus_identifies_the_worn_plant(netns, tmp_path):
    """`heli-experiment excite` against heli-devsim (lockstep, the `worn` plant, off
    Table 1 by known amounts) over udp_multicast, recorded by `heli-telemetry record`
    over Zenoh; `identify` on the service's log: every combination and every term it
    does not hold lies inside its 95 % interval, and the plant file it writes is a
    config whose rig.params are those terms. `identify` on the MCAP recording of the
    same flight finds the same (its instruments included)."""
    bus, out = fresh_bus_spec(), tmp_path / "ex"
    port, rec_file = free_port(), tmp_path / "excite.mcap"
    conf = tmp_path / "excite.yaml"  # every check on, `coast` too (the telegraph's turns)
    conf.write_text(
        Path(TOLERANT).read_text() + "run:\n  period_s: 0.01\n"  # half the cycles
        f"telemetry:\n  listen: ['tcp/127.0.0.1:{free_port()}']\n"
        f"  connect: ['tcp/127.0.0.1:{port}']\n  wait_for_subscriber_s: 60\n"
    )
    rec = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.telemetry_cli", "record", "--out", str(rec_file),
         "--listen", f"tcp/127.0.0.1:{port}", "--duration", "600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    dev = DeviceProcess(bus, tmp_path, "--lockstep", "--scenario", "worn", config=conf)
    try:
        assert "recording" in (rec.stdout.readline() if rec.stdout else "")
        proc = subprocess.run(
            [sys.executable, "-m", "heli_hil.tools.experiment", "excite", "--bus", bus,
             "--lockstep", "--config", str(conf), "--duration", "30", "--out", str(out)],
            capture_output=True, text=True, timeout=300, check=False,
        )  # fmt: skip
    finally:
        dev.stop()
        rec.send_signal(signal.SIGINT)  # the recorder ends its file and exits 0
        rec_out, rec_err = rec.communicate(timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SAFE" in proc.stdout
    assert rec.returncode == 0, rec_out + rec_err
    cfg = load_config()
    truth = effective(cfg.scenario("worn"), cfg.rig.params)
    ident = identify(load_config(conf), out / "excite.csv")
    want = combinations(truth, ident.theta0)

    bad = [(k, e, want[k]) for k, e in ident.combos.items() if not e.low <= want[k] <= e.high]
    assert not bad, bad
    free = [k for k in ident.terms if k not in ident.held]
    assert {"j_eq_p", "j_eq_y", "k_pp", "k_py", "k_yp", "k_yy", "b_p", "b_y"} <= set(free)
    bad = [(k, e) for k in free if not (e := ident.terms[k]).low <= getattr(truth, k) <= e.high]
    assert not bad, bad
    assert all(ident.terms[k].rel < 0.25 for k in free), ident.terms
    assert ident.val_nrmse[1] < 0.1 and ident.sim_rms_deg[0] < 1.0
    code = experiment.main(["identify", str(out / "excite.csv"), "--out", str(out),
                            "--intervals"])  # fmt: skip
    assert code == 0
    plant = load_config(out / "plant.yaml")
    for k in free:
        assert plant.rig.params.model_dump()[k] == pytest.approx(ident.terms[k].value, rel=1e-5)
        drawn = plant.montecarlo.uncertainty[f"plant.{k}"].uniform
        assert drawn == pytest.approx((ident.terms[k].low, ident.terms[k].high), rel=1e-5)
    assert "gain_error.g11" not in plant.montecarlo.uncertainty
    df = plant.scenario(plant.device.scenario).disturbance_mean  # heli-devsim's plant
    assert df == pytest.approx((ident.combos["df1"].value, ident.combos["df2"].value), rel=1e-5)
    assert (out / "identified.png").stat().st_size > 0
    # the MCAP: the same samples (but those its publisher dropped), the same fit
    from_mcap = identify(load_config(conf), rec_file)
    assert from_mcap.method == METHOD_IV, from_mcap.warnings
    for k, e in ident.combos.items():
        m = from_mcap.combos[k]
        assert abs(m.value - e.value) <= 0.25 * (e.high - e.low), (k, m, e)


def _log(path: Path, n: int, **over: np.ndarray | float) -> Path:
    t = np.arange(n) * 0.005
    cols = {"t": t, "k": np.arange(n, dtype=float), "theta": -0.2 + 0.1 * np.sin(t),
            "psi": 0.3 * np.sin(0.7 * t), "theta_ref": 0 * t, "psi_ref": 0 * t,
            "u_cmd_theta": 14 + np.sin(3 * t), "u_cmd_psi": np.sin(5 * t),
            "u_theta": 14 + np.sin(3 * t), "u_psi": np.sin(5 * t)}  # fmt: skip
    for k, v in over.items():
        cols[k] = np.broadcast_to(v, t.shape).astype(float)
    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="")  # fmt: skip
    return path


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda p: _log(p, 1000), "too short"),
        (lambda p: _log(p, 12000, u_theta=24.0), "saturated"),
        (lambda p: _log(p, 12000, theta=-0.2, psi=0.0, u_theta=14.0, u_psi=0.0), "no excitation"),
        (lambda p: (p.write_text("a,b\n1,2\n3,4\n"), p)[1], "missing t, theta"),
        (lambda p: _log(p, 12000, theta=np.where(np.arange(12000) == 77, np.nan, -0.2)),
         "not finite at row 78 (1 row)"),
        (lambda p: _log(p, 12000, theta=np.where(np.arange(12000) >= 77, np.nan, -0.2)),
         "not finite at row 78 (11923 rows)"),
        (lambda p: p, "rec.csv: no such file"),
    ],
)  # fmt: skip
def test_bad_recordings_are_refused_in_one_line(tmp_path, capsys, make, says):
    rec = make(tmp_path / "rec.csv")
    code = experiment.main(["identify", str(rec), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and says in err and err.count(str(rec)) == 1, err
    assert not (tmp_path / "o" / "plant.yaml").exists()


def test_identify_names_what_it_wrote_on_one_line_however_narrow(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(experiment, "console", Console(width=40))
    assert experiment.main(["excite", "--backend", "offline", "--out", str(tmp_path)]) == 0
    assert experiment.main(["identify", str(tmp_path / "excite.csv"), "--out", str(tmp_path)]) == 0
    wrote = [line for line in capsys.readouterr().out.splitlines() if "plant.yaml" in line]
    assert wrote == [f"wrote {tmp_path / 'plant.yaml'}, {tmp_path / 'identify.md'}, "
                     f"{tmp_path / 'identified.png'}"]  # fmt: skip


def test_tune_ipd_beats_the_shipped_gains_on_fresh_draws(tmp_path):
    """iPD tuned for p95 over 100 draws in 30 trials (CI-size flights): on 100 fresh
    draws its p95 and median are below the shipped gains', the lockstep flight through
    the service ends SAFE, and the preflight passes the tuned gains. --resume with as
    many trials flies none; a second tuning in the same folder is refused."""
    out = tmp_path / "tune"
    args = ["tune", "--controller", "ipd", "--objective", "p95", "--draws", "100",
            "--trials", "30", "--config", SHORT, "--jobs", "1", "--out", str(out)]  # fmt: skip
    assert experiment.main(args) == 0
    res = json.loads((out / "tune.json").read_text())
    v = res["validation_rad"]
    assert res["trials"] == 30 and res["validation_seed"] != 1
    assert v["p95"]["tuned"] < v["p95"]["shipped"]
    assert v["median"]["tuned"] < v["median"]["shipped"]
    both = tmp_path / "tuned_short.yaml"  # the short flights and the tuned section
    both.write_text(Path(SHORT).read_text() + (out / "tuned.yaml").read_text())
    pf = subprocess.run(
        [sys.executable, "-m", "heli_hil.tools.experiment", "preflight", "--controller", "ipd",
         "--config", str(both)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert pf.returncode == 0 and "preflight PASSED" in pf.stdout, pf.stdout + pf.stderr
    assert experiment.main(args) == 2  # the folder holds a tuning: refused, nothing flown
    args[args.index("--trials") + 1] = "31"
    assert experiment.main([*args, "--resume"]) == 0  # one more trial, on the same study
    assert json.loads((out / "tune.json").read_text())["trials"] == 31


def interrupted(args: list[str], after: str) -> tuple[int, str, str]:
    """heli-experiment `args` sent SIGINT at its first line that starts with `after`:
    its exit code, the rest of its output and its errors."""
    proc = subprocess.Popen([sys.executable, "-m", "heli_hil.tools.experiment", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(after):
                break
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=180)
    finally:
        proc.kill()
    return proc.returncode, rest, err


def test_ctrl_c_keeps_the_best_trial_so_far(tmp_path):
    """SIGINT during the search: exit 130, the best of the trials that ended written to
    tuned.yaml (a config whose section validates), the study kept for --resume."""
    out = tmp_path / "t"
    code, rest, err = interrupted(
        ["tune", "--controller", "ipd", "--draws", "12", "--trials", "500", "--config", SHORT,
         "--jobs", "1", "--out", str(out)], "trial 1:",  # the second trial has ended
    )  # fmt: skip
    assert code == 130, err
    assert "--resume goes on" in rest
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err  # the trial unsaid
    import optuna

    from heli_hil.tools.tune import journal

    best = optuna.load_study(study_name="tune", storage=journal(out / "study.journal"))
    ipd = load_config(out / "tuned.yaml").controllers.section("ipd")
    assert ipd.kp == pytest.approx((best.best_params["kp.0"], best.best_params["kp.1"]))
    assert ipd.kd == pytest.approx((best.best_params["kd.0"], best.best_params["kd.1"]))
    assert not (out / "tune.md").exists()  # no validation of an interrupted search


def test_resume_refuses_another_search_and_says_when_none_is_left(tmp_path, capsys):
    """--resume of a study made for another search (the controller, the objective, the
    draws, the flights' duration; either engine) is refused in one line naming what
    differs, the study untouched; --trials no more than it holds says so and validates
    its best. The flight through the service is said to be one from rest, not the
    validation's measure."""
    out = tmp_path / "t"
    base = ["tune", "--draws", "3", "--config", SHORT, "--jobs", "1", "--out", str(out)]
    assert experiment.main([*base, "--controller", "ipd", "--trials", "2"]) == 0
    said = capsys.readouterr().out
    assert "Then the tuned controller flies once through the service" in said
    assert "from rest on the stop" in said and "from rest on the stop" in (
        out / "tune.md").read_text()  # fmt: skip
    study = (out / "study.journal").read_bytes()
    for other, names in [
        (["--controller", "lqr"], "controller ipd there, lqr here"),
        (["--controller", "ipd", "--objective", "median"], "objective p95 there, median here"),
        (["--controller", "ipd", "--draws", "5"], "draws 3 there, 5 here"),
        (["--controller", "ipd", "--duration", "2"], "duration_s 1.5 there, 2.0 here"),
        (["--controller", "ipd", "--draws", "5", "--engine", "ray"], "draws 3 there, 5 here"),
    ]:
        assert experiment.main([*base, "--trials", "3", "--resume", *other]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "holds another tuning" in err and names in err, err
    assert (out / "study.journal").read_bytes() == study
    assert experiment.main([*base, "--controller", "ipd", "--trials", "1", "--resume"]) == 0
    said = capsys.readouterr().out
    assert "the study holds 2 complete trials already (--trials 1): nothing to search" in said


def test_refusals_create_nothing_and_excite_writes_its_config(tmp_path, capsys):
    """A refused tune, excite or identify creates no --out folder; excite names the
    backends it knows, offline too, as heli-experiment; an offline excite writes the
    config it flew, as over a bus."""
    out = tmp_path / "o"
    for argv in (
        ["tune", "--controller", "ipd", "--trials", "0"],
        ["tune", "--controller", "nope"],
        ["excite", "--backend", "offlin"],
        ["identify", str(tmp_path / "none.csv")],
    ):
        assert experiment.main([*argv, "--out", str(out)]) == 2, argv
        assert not out.exists(), argv
    err = capsys.readouterr().err
    assert "heli-experiment: error: unknown backend 'offlin' (known: can, quanser, sim, " \
        "offline)" in err, err  # fmt: skip
    argv = ["excite", "--backend", "offline", "--duration", "17", "--config", SHORT]
    assert experiment.main([*argv, "--out", str(out)]) == 0
    assert load_config(out / "excite_config.yaml").run.duration_s == 17
    assert (out / "excite.csv").stat().st_size > 0


def test_ctrl_c_in_a_flight_is_said_without_a_traceback(tmp_path, capfd, monkeypatch):
    """Ctrl-C while a trial flies (the second: its flight ends at once, as a real one's
    does): no traceback of Optuna's, exit 130, the trial kept as failed, the first one's
    values in tuned.yaml."""
    import optuna

    from heli_hil.tools import tune

    flown = []

    def score(cfg, job, objective, values):  # the second flight is interrupted
        flown.append(values)
        if len(flown) == 2:
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        return 0.1

    monkeypatch.setattr(tune, "score", score)
    out = tmp_path / "t"
    argv = ["tune", "--controller", "ipd", "--draws", "3", "--trials", "5", "--config", SHORT,
            "--out", str(out)]  # fmt: skip
    assert experiment.main(argv) == 130
    said = capfd.readouterr()
    assert "Traceback" not in said.err and "KeyboardInterrupt" not in said.err, said.err
    assert "interrupted: the best of 1 trials" in said.out
    st = optuna.load_study(study_name="tune", storage=tune.journal(out / "study.journal"))
    assert [t.state.name for t in st.trials] == ["COMPLETE", "FAIL"]
    ipd = load_config(out / "tuned.yaml").controllers.section("ipd")
    assert ipd.kp == pytest.approx((flown[0]["kp.0"], flown[0]["kp.1"]))


def test_tune_on_ray_tune_writes_what_the_local_engine_writes(netns, tmp_path):
    """--engine ray: Ray Tune's OptunaSearch on a Ray this command starts on 127.0.0.1
    (2 CPUs: two trials at once), 3 trials of 3 draws; each trial's result is in Tune's
    experiment folder and the same value is the study's trial; the report, the tuned
    section, the validation and the lockstep flight are written as the local engine's,
    and --resume on Ray goes on from the study, keeps the best so far on SIGINT, and the
    local engine resumes it."""
    import optuna

    from heli_hil.tools.tune import EXPERIMENT, journal

    out = tmp_path / "ray"
    args = ["tune", "--controller", "ipd", "--draws", "3", "--trials", "3", "--config", SHORT,
            "--jobs", "2", "--engine", "ray", "--out", str(out)]  # fmt: skip
    proc = subprocess.run([sys.executable, "-m", "heli_hil.tools.experiment", *args],
                          capture_output=True, text=True, timeout=600, check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SAFE" in proc.stdout
    results = [json.loads(line) for f in (out / EXPERIMENT).glob("*/result.json")
               for line in f.read_text().splitlines()]  # fmt: skip
    st = optuna.load_study(study_name="tune", storage=journal(out / "study.journal"))
    values = sorted(t.value for t in st.trials if t.value is not None)
    assert sorted(r["objective"] for r in results) == pytest.approx(values) and len(values) == 3
    res = json.loads((out / "tune.json").read_text())
    assert res["engine"] == "ray" and res["trials"] == 3 and res["validation_seed"] != 1
    ipd = load_config(out / "tuned.yaml").controllers.section("ipd")
    assert ipd.kp == pytest.approx((st.best_params["kp.0"], st.best_params["kp.1"]))
    assert "on Ray Tune" in (out / "tune.md").read_text()
    assert (out / "ecdf.png").stat().st_size > 0 and (out / "hil.csv").stat().st_size > 0
    assert experiment.main(args) == 2  # the folder holds a tuning: refused before Ray starts
    # --resume on Ray goes on from the study; SIGINT once a trial of it has ended: exit
    # 130, the best so far in tuned.yaml
    args[args.index("--trials") + 1] = "40"
    code, rest, err = interrupted([*args, "--resume"], "trial ")
    assert code == 130 and "--resume goes on" in rest, rest + err
    st = optuna.load_study(study_name="tune", storage=journal(out / "study.journal"))
    done = [t for t in st.trials if t.value is not None]
    assert 4 <= len(done) < 40
    ipd = load_config(out / "tuned.yaml").controllers.section("ipd")
    assert ipd.kp == pytest.approx((st.best_params["kp.0"], st.best_params["kp.1"]))
    more = len(done) + 1  # complete trials: those in flight at the SIGINT do not count
    local = ["tune", "--controller", "ipd", "--draws", "3", "--trials", str(more),
             "--config", SHORT, "--jobs", "1", "--resume", "--out", str(out)]  # fmt: skip
    assert experiment.main(local) == 0  # the local engine goes on with the same study
    assert json.loads((out / "tune.json").read_text())["trials"] == more
    st = optuna.load_study(study_name="tune", storage=journal(out / "study.journal"))
    assert sum(t.value is not None for t in st.trials) == more


def test_tune_on_ray_refuses_bad_input_in_one_line(tmp_path, capsys, monkeypatch):
    """No Ray installed, or a --ray-address where nothing answers: one line, nothing
    written (Ray's own join would retry without end)."""
    out = tmp_path / "t"
    base = ["tune", "--controller", "ipd", "--engine", "ray", "--out", str(out)]
    assert experiment.main([*base, "--ray-address", "127.0.0.1:1"]) == 2
    assert "--ray-address 127.0.0.1:1: cannot join the Ray cluster" in capsys.readouterr().err
    assert experiment.main([*base, "--ray-address", "nohost"]) == 2
    assert "not HOST:PORT" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as without it
    assert experiment.main(base) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'heli-hil[ray]'" in err, err
    assert not (out / "study.journal").exists()


def test_a_best_value_at_its_bound_is_said():
    """A tunable within 2 % of its range from a bound is named, with the bound; one
    inside is not (the user's ipd kp.0 39.3 of [1, 40], lqr gains at 80)."""
    from heli_hil.tools.tune import at_bounds

    bounds = {"kp.0": (1.0, 40.0), "kp.1": (1.0, 40.0), "kd.0": (0.5, 20.0)}
    said = at_bounds({"kp.0": 39.3, "kp.1": 12.0, "kd.0": 0.6}, bounds)
    assert said == ["kp.0 = 39.3 is at its upper bound 40", "kd.0 = 0.6 is at its lower bound 0.5"]
    assert at_bounds({"kp.0": 38.0, "kp.1": 2.0, "kd.0": 1.0}, bounds) == []


def test_excite_on_a_bus_the_service_refuses_leaves_no_files(tmp_path, capsys):
    """The service refuses a --bus it cannot open (one line, exit 2): the reference and
    the config excite wrote for it go again, and the --out folder it made."""
    out = tmp_path / "ex"
    assert experiment.main(["excite", "--bus", "nosuchcan9", "--out", str(out)]) == 2
    assert "nosuchcan9" in capsys.readouterr().err
    assert not out.exists()
