"""heli-experiment: how runs start, which way they go, and the seed bands of the paper
report (issue 11, *a fair comparison*)."""

import contextlib
import math

import numpy as np
import pytest

from heli_hil.references import Reversed, make_reference
from heli_hil.tools import experiment, report
from heli_hil.tools.simulate import SimResult, simulate


@pytest.mark.parametrize("name", ["circle", "square", "harmonic"])
def test_reversed_reference_starts_at_the_same_point_and_goes_the_other_way(cfg, name):
    fwd = make_reference(name, cfg.references)
    rev = Reversed(fwd)
    assert rev.sample(0.0).pos == pytest.approx(fwd.sample(0.0).pos)
    for t in (0.3, 4.1, 13.7):
        assert rev.sample(t).pos == pytest.approx(fwd.sample(-t).pos)
        h = 1e-5  # its velocity is its own derivative
        num = [
            (a - b) / (2 * h)
            for a, b in zip(rev.sample(t + h).pos, rev.sample(t - h).pos, strict=True)
        ]
        assert rev.sample(t).vel == pytest.approx(num, abs=1e-4)
    if name == "circle":  # yaw rises forwards, falls backwards
        assert fwd.sample(0.0).vel[1] > 0 > rev.sample(0.0).vel[1]


def test_a_settled_run_starts_on_the_reference_and_scores_only_after(cfg):
    rest = simulate(cfg, "ipd", "circle", "uncertain", duration=4.0)
    settled = simulate(cfg, "ipd", "circle", "uncertain", duration=4.0, settle_s=10.0)
    assert len(settled.t) == len(rest.t) and settled.t[0] == 0.0
    e0 = [math.degrees(abs(e[0])) for e in rest.errors()]
    e0_settled = [math.degrees(abs(e[0])) for e in settled.errors()]
    assert e0[0] > 9.0  # from the stop: 10.5 deg of pitch below the circle's lowest point
    assert e0_settled[0] < 1.0  # on the reference
    assert settled.j_iae() < 0.5 * rest.j_iae()


def _run(ctrl, seed, value):
    t = np.linspace(0.0, 1.0, 11)
    d = {"t": t, "theta_true": np.full(11, math.radians(value)), "psi_true": np.zeros(11),
         "theta_ref": np.zeros(11), "psi_ref": np.zeros(11)}  # fmt: skip
    return SimResult(ctrl, "circle", "uncertain", seed, d)


def test_seed_bands_are_median_min_and_max():
    runs = [_run("ipd", s, v) for s, v in enumerate((2.0, 1.0, 4.0))] + [_run("lqr", 0, 3.0)]
    bands = report.band_table(runs)
    assert bands["circle"]["ipd"] == pytest.approx((2.0, 1.0, 4.0))
    assert bands["circle"]["lqr"] == pytest.approx((3.0, 3.0, 3.0))
    assert "| iPD | 2.000 [1.000-4.000] |" in report.markdown_table(bands)


def test_start_and_direction_flags_reach_the_runs(capsys):
    base = ["--duration", "1", "--jobs", "1"]
    assert experiment.main([*base, "--start", "rest", "run", "--controller", "lqr"]) == 0
    rest = " ".join(capsys.readouterr().out.split())  # as words: rich wraps the title
    assert experiment.main([*base, "--direction", "reverse", "run", "--controller", "lqr"]) == 0
    rev = " ".join(capsys.readouterr().out.split())
    assert "started at rest on the stop, forward" in rest
    assert "on the reference after 10 s unscored, reverse" in rev
    assert "circle J_IAE [deg]" in rev  # the unit in brackets is not taken for a style


@pytest.mark.parametrize(
    "argv",
    [
        ["--start", "rest", "--duration", "1", "run", "--controller", "lqr"],
        ["run", "--controller", "lqr", "--start", "rest", "--duration", "1"],
        ["--duration", "1", "run", "--start", "rest", "--controller", "lqr"],
    ],
)
def test_options_work_before_and_after_the_subcommand(argv, capsys):
    assert experiment.main(["--jobs", "1", *argv]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "started at rest on the stop" in out and "1 run(s)" in out
    args = experiment.parse(argv)
    assert args.duration == 1.0 and args.start == "rest" and args.jobs == 2


def test_a_run_without_true_angles_is_scored_on_the_measured_ones():
    """A HIL recording (heli-telemetry plot) has the measured angles only; an offline run
    has the true ones too and is scored on them (docs/service.md, *The log*)."""
    t = np.linspace(0.0, 1.0, 11)
    hil = {"t": t, "theta": np.full(11, 0.1), "psi": np.zeros(11), "theta_ref": np.zeros(11),
           "psi_ref": np.zeros(11)}  # fmt: skip
    assert SimResult("ipd", "recording", "hil", 0, hil).j_iae() == pytest.approx(0.1)
    offline = hil | {"theta_true": np.full(11, 0.3), "psi_true": np.zeros(11)}
    assert SimResult("ipd", "circle", "uncertain", 0, offline).j_iae() == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("spec", "error"),
    [
        ('{"target": 3', "--fault '{\"target\": 3' is not JSON"),
        ("encoder.pitch", "give TARGET KIND"),
        (
            "encoder.pitch drift counts_per_z=5",
            "counts_per_z: unknown key (did you mean counts_per_s or counts?)",
        ),
    ],
)
def test_a_bad_fault_for_the_campaign_is_one_line_before_any_flight(spec, error, capsys):
    assert experiment.main(["faults", "--fault", spec]) == 2
    err = capsys.readouterr().err
    assert err.startswith("heli-experiment: error: ") and error in err
    assert err.count("\n") == 1


def test_the_campaign_flies_the_faults_it_is_given(monkeypatch, capsys):
    """`--fault` replaces the matrix: the spec as heli-devsim takes it, with its parameters."""
    from heli_hil.tools import fault_campaign

    flown = []

    def fly_one(cfg, spec, **kw):
        flown.append(spec)
        return fault_campaign.Outcome(fault_campaign.label(spec), False, "-", None, None, 0.0,
                                      "SAFE")  # fmt: skip

    monkeypatch.setattr(fault_campaign, "fly_one", fly_one)
    monkeypatch.setattr(fault_campaign, "network_namespace", contextlib.nullcontext)
    argv = ["faults", "--fault", "encoder.pitch drift counts_per_s=50", "--fault",
            '{"target": "amplifier.yaw", "kind": "gain", "factor": 0.25}']  # fmt: skip
    assert experiment.main(argv) == 0
    assert flown == [
        None,  # the same flight without a fault first: the peak error the rows compare with
        {"target": "encoder.pitch", "kind": "drift", "counts_per_s": 50},
        {"target": "amplifier.yaw", "kind": "gain", "factor": 0.25},
    ]
    out = capsys.readouterr().out
    assert "| encoder.pitch drift counts_per_s=50 | no |" in out
    assert f"| {fault_campaign.NO_FAULT} | no |" in out and "0 of 2 faults detected" in out


@pytest.mark.parametrize(
    "command",
    [
        ["run", "--controller", "ipd", "--reference", "circle"],
        ["preflight", "--controller", "ipd"],
        ["montecarlo", "--controller", "ipd", "--draws", "2"],
        ["tune", "--controller", "ipd", "--draws", "2", "--trials", "1"],
    ],
)
@pytest.mark.parametrize(
    ("duration", "says"),
    [
        ("0.001", "a flight of 0.001 s (--duration, run.duration_s) is shorter than one "
         "control period (run.period_s 0.005 s): it has no J_IAE to score"),
        ("1e9", "a flight of 1e+09 s (2e+11 cycles of 0.005 s) needs at least"),
    ],
)  # fmt: skip
def test_a_duration_no_flight_can_fly_is_refused_before_anything_is_written(
    command, duration, says, tmp_path, capsys
):
    """Shorter than a period (no J_IAE), or a log beyond the machine's memory: one line,
    exit 2, and no --out folder, so the same --out is still free."""
    out = tmp_path / "out"
    argv = [*command, "--duration", duration]
    assert experiment.main(argv + ["--out", str(out)] * (command[0] != "preflight")) == 2
    err = capsys.readouterr().err.strip()
    assert says in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_each_flight_checks_its_own_log_against_the_memory(cfg, tmp_path, capsys):
    """The check at the allocation, with the flight's own columns, for a caller that
    did not check up front; and heli-hil's, before it opens a backend or a --log."""
    from heli_hil import cli
    from heli_hil.loop import FlightTooLong

    with pytest.raises(FlightTooLong, match=r"flight of 1e\+09 s .* more than this machine's"):
        simulate(cfg, "ipd", "circle", "nominal", duration=1e9)
    log = tmp_path / "hil.csv"
    argv = ["--backend", "sim", "--lockstep", "--no-telemetry", "--controller", "ipd",
            "--duration", "1e9", "--log", str(log)]  # fmt: skip
    assert cli.main(argv) == 2
    assert "needs at least" in capsys.readouterr().err and not log.exists()


@pytest.mark.parametrize("command", [["run", "--controller", "lqr"], ["identify", "x.csv"]])
def test_a_missing_weights_file_is_refused_whatever_the_controller(command, tmp_path, capsys):
    """--weights is read by ipd_mfdc only: a missing one is refused for any command."""
    from heli_hil import cli

    gone = str(tmp_path / "gone.yaml")
    for main, argv in (
        (experiment.main, [*command, "--weights", gone, "--out", str(tmp_path / "o")]),
        (cli.main, ["--backend", "sim", "--controller", "lqr", "--weights", gone]),
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and f"argument --weights: {gone}: no such file" in err, err
    assert not (tmp_path / "o").exists()
