"""`heli-experiment montecarlo` (docs/campaigns.md): the uncertainty model as data, draws
reproducible from (seed, index), a paired campaign whose rows do not depend on the jobs,
Section V-C as a named point equal to `heli-experiment run --scenario uncertain`, an
interrupted campaign that keeps its rows and resumes, and the summary."""

import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml

from heli_hil.config import ConfigError, load_config
from heli_hil.tools import experiment
from heli_hil.tools.bench_service import cpu_s
from heli_hil.tools.montecarlo import Flyer, RowWriter, campaign, read_rows
from heli_hil.tools.simulate import simulate
from heli_hil.tools.uncertainty import draw
from tests.harness import children_of, free_port, wait_until

SHORT = ["--duration", "4"]  # scored seconds after the 10 s settle: enough to compare rows


def rows_of(folder) -> list[dict]:
    return sorted(read_rows(folder / "draws.csv"), key=lambda r: (str(r["draw"]), r["controller"]))


@pytest.mark.parametrize(
    "over, says",
    [
        ({"disturbance_variance.pitch": {"normal": [0.2, -0.1]}}, "standard deviation is negative"),
        ({"plant.mass": {"uniform": [1.0, 2.0]}}, "uncertainty.plant.mass: unknown parameter"),
        ({"plant.m_heli": {"uniform": [-0.2, 1.5]}}, "plant.m_heli: draws could reach -0.2"),
        ({"plant.j_eq_p": {"normal": [0.04, 0.01]}}, "plant.j_eq_p: draws could reach"),
        ({"gain_error.g11": {"uniform": [0.2, -0.2]}}, "high is below low"),
        (
            {
                "transport_delay_s": {"uniform": [0.0, 0.004]},
                "transport_jitter_s": {"normal": [0.001, 0.0001]},
            },
            "transport_delay_s + transport_jitter_s could reach 0.0056 s",
        ),
        ({"transport_jitter_s": {"uniform": [-0.001, 0.001]}}, "transport_jitter_s: draws could"),
    ],
)
def test_a_bad_uncertainty_spec_is_one_line_naming_the_key(tmp_path, capsys, over, says):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"montecarlo": {"uncertainty": over}}))
    rc = experiment.main(["montecarlo", "--config", str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and says in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o" / "draws.csv").exists()  # nothing flown


def test_a_spec_entry_replaces_the_default_whole_and_null_removes_it():
    cfg = load_config(overrides={"montecarlo": {"uncertainty": {
        "plant.m_heli": {"normal": [1.39, 0.02]}, "plant.l_cm": None}}})  # fmt: skip
    spec = cfg.montecarlo.uncertainty
    assert spec["plant.m_heli"].uniform is None and spec["plant.m_heli"].normal == (1.39, 0.02)
    assert "plant.l_cm" not in spec


def test_a_draw_is_reproducible_from_seed_and_index_alone():
    cfg = load_config()
    a = draw(cfg, 7, 3)
    assert draw(cfg, 7, 3) == a  # again, after any other draws
    assert draw(cfg, 7, 4) != a and draw(cfg, 8, 3) != a
    cols = a.columns(cfg.rig.params)
    lo, hi = cfg.montecarlo.uncertainty["plant.m_heli"].uniform
    assert lo <= cols["m_heli"] <= hi and cols["m_heli"] != cfg.rig.params.m_heli
    # a parameter taken out of the spec stays nominal, and the others keep their values
    fewer = load_config(overrides={"montecarlo": {"uncertainty": {"plant.b_y": None}}})
    assert draw(fewer, 7, 3).columns(fewer.rig.params)["b_y"] == cfg.rig.params.b_y


def test_section_v_c_as_a_point_is_heli_experiment_run_uncertain():
    """Issue bar: the draw at Section V-C's point equals the run of that scenario, 1e-6."""
    cfg = load_config(overrides={"run": {"duration_s": 6.0}})
    c = campaign(["lqr", "oflc", "ipd", "ipd_mfsmc", "ipd_mfdc"], "circle", 1, 1, "uncertain")
    flyer = Flyer(cfg, c)
    for name in c.specs:
        (row,) = flyer((name, ("uncertain",)))
        run = simulate(cfg, name, experiment.reference_of(cfg, "circle"), "uncertain",
                       settle_s=cfg.experiment.settle_s)  # fmt: skip
        assert row["end"] == "tracked" and row["j_iae_rad"] == pytest.approx(run.j_iae(), rel=1e-6)


def test_the_rows_do_not_depend_on_the_jobs_and_the_summary_is_written(tmp_path, capsys):
    common = ["montecarlo", "--controller", "ipd,lqr", "--draws", "3", "--seed", "5", *SHORT]
    assert experiment.main([*common, "--jobs", "1", "--out", str(tmp_path / "a")]) == 0
    assert "J_IAE [deg] over 3 draws" in capsys.readouterr().out  # summary.md's unit too
    assert experiment.main([*common, "--jobs", "2", "--out", str(tmp_path / "b")]) == 0
    a, b = rows_of(tmp_path / "a"), rows_of(tmp_path / "b")
    assert len(a) == 6 and a == b
    assert {r["controller"] for r in a} == {"ipd", "lqr"}
    assert sorted({r["draw"] for r in a}) == [0, 1, 2]  # paired: both flew every draw
    summary = (tmp_path / "a" / "summary.md").read_text()
    assert "| iPD |" in summary and "Sensitivity" in summary and "false alarm" in summary
    assert (tmp_path / "a" / "ecdf.png").stat().st_size > 0
    assert (tmp_path / "a" / "sensitivity.png").stat().st_size > 0


def test_a_controller_that_faults_on_every_draw_is_said_why_and_exits_1(tmp_path, capsys):
    """Every draw of it ended in a controller fault (a ZeroDivisionError in its step):
    the table said 'controller fault 3' and the campaign exited 0; now a line gives the
    fault in the contract's words, from its first draw flown alone, and the exit is 1.
    The other controller's rows are as they are."""
    bad = "tests/data/bad_controllers.py:Raises"
    argv = ["montecarlo", "--controller", f"ipd,{bad}", "--draws", "3", *SHORT,
            "--out", str(tmp_path / "mc")]  # fmt: skip
    assert experiment.main(argv) == 1
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "every draw ended in a controller fault" in x)
    assert "draw 0's:" in line and "ZeroDivisionError" in line, line
    assert sum(r["end"] == "tracked" for r in rows_of(tmp_path / "mc")) == 3  # the iPD's


def test_an_interrupted_campaign_keeps_its_rows_and_resumes(tmp_path):
    out = tmp_path / "mc"
    args = [sys.executable, "-m", "heli_hil.tools.experiment", "montecarlo", "--controller",
            "ipd", "--draws", "10", "--seed", "3", "--jobs", "1", "--batch", "1", "--out",
            str(out), *SHORT]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rows = out / "draws.csv"
    wait_until(lambda: rows.exists() and len(read_rows(rows)) >= 2, "no rows", 120)
    proc.send_signal(signal.SIGINT)  # Ctrl-C, with 8 flights (1 s or more) to go
    # (under pytest-xdist the child inherits SIGINT ignored: the command installs its own)
    text, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (text, err)
    kept = read_rows(rows)
    assert 2 <= len(kept) < 10 and "--resume flies the rest" in text
    # a last line cut short (kill -9 mid-write) is dropped, not misread
    with rows.open("a") as fh:
        fh.write("7,ipd,12")
    assert read_rows(rows) == kept
    rows.write_text(rows.read_text()[: -len("7,ipd,12")])
    # the same folder again without --resume, or resumed with another seed, is refused
    argv = args[3:]
    assert experiment.main(argv) == 2
    assert experiment.main([*argv, "--resume", "--seed", "4"]) == 2
    assert experiment.main([*argv, "--resume"]) == 0
    whole = [*argv[: argv.index("--out")], "--out", str(tmp_path / "whole"), *SHORT]
    assert experiment.main(whole) == 0
    assert rows_of(out) == rows_of(tmp_path / "whole")


SYNTHETIC = [{"draw": i, "controller": c, "seed": 17 + i, "j_iae_rad": 0.1 * i + 0.01,
              "end": "tracked"} for i in range(2) for c in ("ipd", "oflc")]  # fmt: skip


def test_a_resume_after_a_line_cut_at_any_byte_loses_and_merges_no_row(tmp_path):
    """A kill mid-write can cut the file anywhere: RowWriter cuts a last line short of its
    end off the file before it appends, so the rows flown again follow whole lines, and
    the file is the one written without the kill, byte for byte."""
    path = tmp_path / "draws.csv"
    writer = RowWriter(path)
    for row in SYNTHETIC:
        writer.add(row)
    writer.close()
    whole = path.read_bytes()
    assert read_rows(path) == SYNTHETIC
    for cut in range(len(whole)):  # every byte of the header and of every row
        path.write_bytes(whole[:cut])
        kept = read_rows(path)
        assert kept == SYNTHETIC[: len(kept)]
        writer = RowWriter(path)
        for row in SYNTHETIC[len(kept) :]:  # --resume flies what is missing
            writer.add(row)
        writer.close()
        assert path.read_bytes() == whole, cut


def test_rows_merged_into_one_line_are_one_line_naming_it(tmp_path):
    """A draws.csv whose rows were merged (as the append onto a cut line once did) is
    refused in one line naming the line, not a traceback of float('oflc')."""
    path = tmp_path / "draws.csv"
    writer = RowWriter(path)
    for row in SYNTHETIC:
        writer.add(row)
    writer.close()
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join([*lines[:2], lines[2][:9] + lines[3], *lines[4:]]))
    with pytest.raises(ConfigError, match=r"draws\.csv: line 3 has not the 5 fields"):
        read_rows(path)
    path.write_text("".join([lines[0], "0,ipd,17,oflc,tracked\n"]))
    with pytest.raises(ConfigError, match="line 2: j_iae_rad is 'oflc', not a number"):
        read_rows(path)


def test_a_campaign_cut_mid_row_resumes_to_the_rows_of_one_never_cut(tmp_path, capsys):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    args = ["montecarlo", "--controller", "ipd,lqr", "--draws", "2", "--seed", "3",
            "--duration", "1", "--jobs", "1"]  # fmt: skip
    assert experiment.main([*args, "--out", str(whole)]) == 0
    shutil.copytree(whole, cut)
    text = (cut / "draws.csv").read_bytes()
    last = text[:-1].rfind(b"\n") + 1
    (cut / "draws.csv").write_bytes(text[: last + (len(text) - last) // 2])  # the cut
    capsys.readouterr()
    assert experiment.main([*args, "--out", str(cut), "--resume"]) == 0
    assert (cut / "draws.csv").read_bytes() == text
    assert "last line was cut short (killed mid-write): dropped" in capsys.readouterr().out
    assert experiment.main([*args, "--out", str(cut), "--resume"]) == 0  # once more
    assert (cut / "draws.csv").read_bytes() == text


def test_a_killed_campaign_leaves_no_worker_flying(tmp_path):
    """kill -9 of the driver mid-campaign: its pool workers die with it at once (they
    would fly their batch on for seconds, for nobody, a task of 20 draws being about 7 s
    here), and no row of an unfinished task is written."""
    out = tmp_path / "mc"
    proc = subprocess.Popen(
        [sys.executable, "-m", "heli_hil.tools.experiment", "montecarlo", "--controller",
         "ipd", "--draws", "40", "--batch", "20", "--jobs", "2", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        wait_until(lambda: len(children_of(proc.pid)) >= 2, "no pool workers", 60)
        workers = children_of(proc.pid)
        # both are flying their first task (the pool is not merely started)
        wait_until(lambda: all(cpu_s(w) > 0.5 for w in workers), "workers idle", 60)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    wait_until(lambda: not any(Path(f"/proc/{w}").exists() for w in workers),
               "pool workers outlived the driver", 2.0)  # fmt: skip
    assert read_rows(out / "draws.csv") == []  # 80 s runs: no task had ended


@pytest.mark.parametrize(
    "index, controller",
    [(24, "lqr"), (92, "lqr"), (70, "oflc"), (81, "ipd_mfsmc"), (24, "oflc"), (88, "oflc")],
)
def test_healthy_draws_that_raised_false_alarms_now_fly(index, controller):
    """The first 100-draw campaign (seed 11) found `frozen` and `coast` tripping on healthy
    plants whose sensor noise is under a count (docs/campaigns.md); these are the draws
    whose false alarm came in the first seconds. The checks were fixed, not the draws."""
    cfg = load_config(overrides={"run": {"duration_s": 3.0}})
    c = campaign([controller], "circle", 11, 100, None, healthy=True)
    (row,) = Flyer(cfg, c)((controller, (index,)))
    assert row["end"] in ("tracked", "stop"), row["end"]


def test_a_healthy_campaign_whose_every_flight_trips_bounds_its_rate_from_below(tmp_path):
    """Encoder offsets past supervision.index_tolerance_deg: every flight trips `index`.
    The upper bound is then 100 % (it was printed as nan %); the summary gives the one
    that says something, the one-sided 95 % lower bound 0.05^(1/3) = 36.84 %."""
    path = tmp_path / "offset.yaml"
    path.write_text(yaml.safe_dump({"montecarlo": {"uncertainty": {
        "encoder_offset_deg.pitch": {"uniform": [0.7, 1.0]}}}}))  # fmt: skip
    out = tmp_path / "mc"
    argv = ["montecarlo", "--config", str(path), "--controller", "ipd", "--draws", "3",
            "--healthy", "--out", str(out), *SHORT]  # fmt: skip
    assert experiment.main(argv) == 1
    summary = (out / "summary.md").read_text()
    assert "3 false alarm(s) in 3 flights, every flight tripped" in summary
    assert "at least 36.84% (one-sided 95 % lower bound)" in summary and "nan" not in summary


@pytest.mark.realtime  # a Ray cluster's processes beside it would slow the parallel phase
def test_the_ray_engine_gives_the_rows_of_the_local_one(netns, tmp_path):
    """Issue bar: --engine ray on a local cluster of two nodes (started and stopped here,
    on 127.0.0.1 in the test run's network namespace, with its own auth token) gives the
    rows --engine local gives, byte for byte."""
    ray = Path(sys.executable).with_name("ray")
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0"}
    port, temp = free_port(), Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short paths
    ip = ["--node-ip-address", "127.0.0.1", "--num-cpus", "1"]
    common = ["montecarlo", "--controller", "ipd,lqr", "--draws", "3", "--seed", "5", *SHORT]
    try:
        for cmd in (["--head", "--port", str(port), "--include-dashboard", "false",
                     "--disable-usage-stats", "--temp-dir", str(temp)],
                    ["--address", f"127.0.0.1:{port}"]):  # fmt: skip
            started = subprocess.run([str(ray), "start", *cmd, *ip], env=env, text=True,
                                     capture_output=True, timeout=180)  # fmt: skip
            assert started.returncode == 0, started.stdout + started.stderr
        flown = subprocess.run(
            [sys.executable, "-m", "heli_hil.tools.experiment", *common, "--engine", "ray",
             "--ray-address", f"127.0.0.1:{port}", "--out", str(tmp_path / "ray")],
            env=env, text=True, capture_output=True, timeout=300,
        )  # fmt: skip
        assert flown.returncode == 0, flown.stdout + flown.stderr
    finally:
        subprocess.run([str(ray), "stop", "--force"], env=env, capture_output=True, timeout=180)
        shutil.rmtree(temp, ignore_errors=True)
    assert experiment.main([*common, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0
    local, remote = (tmp_path / "local" / "draws.csv"), (tmp_path / "ray" / "draws.csv")
    assert local.read_bytes() == remote.read_bytes()


def test_the_ray_engine_refuses_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "mc"
    assert experiment.main(["montecarlo", "--engine", "ray", "--out", str(out)]) == 2
    assert "--engine ray needs --ray-address" in capsys.readouterr().err
    assert experiment.main(["montecarlo", "--ray-address", "x:1", "--out", str(out)]) == 2
    assert not (out / "campaign.json").exists()


def test_faults_at_random_times_are_caught_through_the_services_loop(tmp_path):
    """--faults: every encoder and amplifier fault at an onset drawn from (seed, draw,
    fault), flown by the service over the sim backend in lockstep; a table per fault."""
    from heli_hil.tools.fault_draws import IN_PROCESS, ONSET_S, onset

    out = tmp_path / "f"
    rc = experiment.main(["montecarlo", "--faults", "--controller", "ipd", "--draws", "1",
                          "--seed", "4", "--out", str(out)])  # fmt: skip
    assert rc == 0
    rows = read_rows(out / "faults.csv")
    assert len(rows) == len(IN_PROCESS) == 22
    by = {r["fault"]: r for r in rows}
    assert all(ONSET_S[0] <= r["onset_s"] <= ONSET_S[1] for r in rows)
    assert by["encoder.pitch off"]["onset_s"] == onset(4, 0, 0)  # from (seed, draw, fault)
    assert by["encoder.pitch off"]["end"] == "detected jump"
    assert by["amplifier.pitch dead"]["end"] == "detected actuator"
    assert by["amplifier.pitch dead"]["detect_s"] < 0.05
    assert not any(r["end"].startswith("tripped before") for r in rows)
    table = (out / "faults.md").read_text()
    assert "| amplifier.yaw stuck | 1 | 1 | actuator 1 |" in table
