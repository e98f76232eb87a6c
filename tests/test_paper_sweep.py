"""The paper's claims over the reference's speed and the plants (issue 36,
tools/paper_sweep.py, docs/paper.md): verdicts as functions of speed, their shares and
intervals, and the paper's figures with the data behind each beside it."""

import csv
import math

import numpy as np
import pytest
import yaml

from heli_hil.tools import experiment, paper_sweep
from heli_hil.tools.paper_sweep import Share

MFSMC_OFLC = next(c for c in paper_sweep.CLAIMS if c.text == "iPD-MFSMC < OFLC")


def _rows(ref, per_speed, n=20):
    """Synthetic sweep rows: at each speed, iPD-MFSMC beats OFLC on `k` of `n` plants."""
    rows = []
    for speed, k in per_speed.items():
        for d in range(n):
            mfsmc = 0.01 if d < k else 0.03
            for c, j in (("ipd_mfsmc", mfsmc), ("oflc", 0.02)):
                rows.append({"reference": ref, "speed": speed, "draw": d, "controller": c,
                             "j_iae_rad": j, "end": "tracked"})  # fmt: skip
    return rows


def _summary(rows, ref="square"):
    results = paper_sweep.evaluate(rows)
    return paper_sweep.summary(paper_sweep.over_speed(results, MFSMC_OFLC, ref)), results


def test_a_claim_that_holds_when_slow_and_fails_when_fast_is_said_so(cfg):
    text, results = _summary(_rows("square", {10.0: 2, 20.0: 11, 40.0: 19, 80.0: 20}))
    assert text.startswith("holds for lap >= 40 s on at least 95 % (75-100) of plants")
    assert "fails at 10 s" in text and "unclear at 20 s" in text
    verdicts = {r.speed: r.share.verdict for r in results}
    assert verdicts == {10.0: "fails", 20.0: "unclear", 40.0: "holds", 80.0: "holds"}
    row = next(x for x in paper_sweep.tables(results, cfg) if x.startswith("| iPD-MFSMC < OFLC"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:] == ["10 % (1-32) fails", "55 % (32-77) unclear",
                         "95 % (75-100) holds", "100 % (83-100) holds"]  # fmt: skip
    assert "20 s (default)" in paper_sweep.tables(results, cfg)[2]


@pytest.mark.parametrize(
    ("per_speed", "expect"),
    [
        ({10.0: 20, 20.0: 19, 40.0: 3}, "holds for lap <= 20 s on at least 95 % (75-100)"),
        ({10.0: 20, 20.0: 2, 40.0: 20}, "holds at 10 s, 40 s on at least 100 % (83-100)"),
        ({10.0: 20, 40.0: 18}, "holds at every speed swept (10 s to 40 s) on at least 90 %"),
        ({10.0: 0, 40.0: 3}, "fails at every speed swept (10 s to 40 s), on at most 15 % (3-38)"),
        ({10.0: 9, 40.0: 1}, "holds at no speed swept; fails at 40 s; unclear at 10 s"),
    ],
)
def test_the_summary_names_where_a_claim_holds(per_speed, expect):
    assert _summary(_rows("square", per_speed))[0].startswith(expect)


def test_the_harmonic_is_swept_by_time_scale():
    text, _ = _summary(_rows("harmonic", {0.5: 1, 1.0: 20, 2.0: 20}), "harmonic")
    assert text.startswith("holds for scale >= 1x") and "fails at 0.5x" in text


def test_shares_have_clopper_pearson_intervals_and_ended_flights_lose():
    assert Share(20, 20).ci == pytest.approx((0.025 ** (1 / 20), 1.0))
    assert Share(0, 20).ci == pytest.approx((0.0, 1 - 0.025 ** (1 / 20)))
    assert Share(10, 20).verdict == "unclear" and Share(3, 3).verdict == "unclear"
    rows = _rows("circle", {20.0: 0}, n=3)
    rows[0]["j_iae_rad"] = math.inf  # draw 0: iPD-MFSMC ended early, OFLC tracked
    rows[3]["j_iae_rad"] = rows[2]["j_iae_rad"] = math.inf  # draw 1: both ended early
    rows[5]["j_iae_rad"] = math.inf  # draw 2: OFLC ended early: MFSMC beats it
    (r,) = [x for x in paper_sweep.evaluate(rows) if x.claim == MFSMC_OFLC]
    assert (r.share.k, r.share.n) == (1, 3)


def test_the_step_claim_compares_the_growth_from_the_nominal_plant():
    """Figs. 6-7: a model-free controller worse than LQR on a plant still holds the
    claim there when its J_IAE grew less from the nominal one."""
    rows = [{"reference": "step", "speed": 0.0, "draw": d, "controller": c, "j_iae_rad": j,
             "end": "tracked"}
            for d, jl, ji in (("nominal", 0.01, 0.04), (0, 0.02, 0.06), (1, 0.02, 0.09))
            for c, j in (("lqr", jl), ("ipd", ji))]  # fmt: skip
    (r,) = paper_sweep.evaluate(rows)
    assert r.claim.text == "iPD < LQR" and (r.share.k, r.share.n) == (1, 2)


def _read(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _columns(path):
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {n: data[n] for n in data.dtype.names}


def test_the_claim_figures_have_their_shares_beside_them(tmp_path):
    rows = _rows("harmonic", {0.5: 1, 2.0: 20}) + [
        {"reference": "step", "speed": 0.0, "draw": d, "controller": c, "j_iae_rad": j,
         "end": "tracked"}
        for d in ("nominal", 0, 1) for c, j in (("lqr", 0.02), ("ipd", 0.01))]  # fmt: skip
    paths = paper_sweep.figures(paper_sweep.evaluate(rows), tmp_path)
    assert [p.name for p in paths] == ["claim_model_free_vs_model_based.png", "claim_step.png"]
    data = _read(tmp_path / "claim_model_free_vs_model_based.csv")
    assert [(r["claim"], r["speed"], r["speed_unit"], r["share_pct"], r["verdict"])
            for r in data] == [("iPD-MFSMC < OFLC", "0.5", "x", "5.00", "fails"),
                               ("iPD-MFSMC < OFLC", "2", "x", "100.00", "holds")]  # fmt: skip
    (step,) = _read(tmp_path / "claim_step.csv")
    assert (step["claim"], step["speed_unit"], step["plants"], step["holds_on"]) == (
        "iPD < LQR", "-", "2", "0")  # the same growth (x1) on both plants: not less  # fmt: skip


def test_a_small_sweep_gives_the_table_and_figures_with_their_data(tmp_path, cfg):
    """CI size: two lap times, six plants, 0.5 s flights; the paper's figures' axes and
    units are checked from the CSV beside each PNG."""
    conf = tmp_path / "small.yaml"
    conf.write_text(yaml.safe_dump({
        "experiment": {"seeds": [1, 2], "settle_s": 0.5},
        "paper": {"sweep": {"draws": 6, "seed": 5, "circle_lap_s": [10.0, 40.0],
                            "square_lap_s": [], "harmonic_scale": [], "step": False}},
    }))  # fmt: skip
    out = tmp_path / "paper"
    argv = ["--config", str(conf), "--duration", "0.5", "--jobs", "1", "paper", "--out", str(out)]
    assert experiment.main(argv) == 0
    text = (out / "report.md").read_text()
    # the scenario runs: both starts, with seed bands in every cell (issue 11)
    for s in ("uncertain", "nominal"):
        assert f"## J_IAE (eq. 63), {s} scenario, started on the reference after 0.5 s" in text
        assert f"## J_IAE (eq. 63), {s} scenario, started at rest on the stop" in text
    assert "the noise and disturbance seeds 1, 2" in text
    assert text.count(" [") >= 4 * 5 * 3  # a band in every cell of the four tables
    assert (out / "circle_tracking.png").stat().st_size > 10_000
    # the report says what made it
    assert "Made by heli_hil revision **" in text and "unknown" not in text.split("\n")[2]
    assert "6 plants drawn from montecarlo.uncertainty with campaign seed 5" in text
    assert "| claim | over the speeds | 10 s | 40 s |" in text
    rows = _read(out / "sweep.csv")
    assert len(rows) == 5 * 6 * 2 and {r["reference"] for r in rows} == {"circle"}
    # the claims' figures: share against lap time, as the table has it
    for png in ("claim_model_free_vs_model_based", "claim_mfsmc_vs_ipd"):
        assert (out / f"{png}.png").stat().st_size > 10_000 and f"({png}.png)" in text
    claim = _read(out / "claim_mfsmc_vs_ipd.csv")
    circle = [r for r in claim if r["reference"] == "circle"]
    assert [(r["speed"], r["speed_unit"], r["plants"]) for r in circle] == [
        ("10", "s", "6"), ("40", "s", "6")]  # fmt: skip
    for r in claim:
        share = 100 * int(r["holds_on"]) / int(r["plants"])
        assert float(r["ci_low_pct"]) <= float(r["share_pct"]) == pytest.approx(share, abs=0.01)
        assert f"{float(r['share_pct']):.0f} % (" in text  # the table's cell
    # Fig. 6: degrees, the step of references.step; Fig. 7: volts within the clamps
    f6 = _columns(out / "fig6_step_outputs.csv")
    assert f6["theta_ref_deg"][0] == pytest.approx(-40.5) and f6["t_s"][-1] == pytest.approx(0.5)
    assert {"ipd_nominal_theta_deg", "ipd_uncertain_psi_deg"} <= set(f6)
    f7 = _columns(out / "fig7_step_inputs.csv")
    assert max(np.abs(f7["lqr_uncertain_theta_v"])) <= 24.0 and "oflc_nominal_psi_v" in f7
    # Fig. 8: the pitch-yaw plane in degrees, the circle of eq. (59) about (-10, -20)
    f8 = _columns(out / "fig8_circle_plane.csv")
    radius = np.hypot(f8["theta_ref_deg"] + 10.0, f8["psi_ref_deg"] + 20.0)
    assert radius == pytest.approx(20.0, abs=1e-6)
    run = _columns(out / "uncertain_circle_lqr.csv")  # SI, rad
    assert f8["lqr_theta_deg"] == pytest.approx(np.degrees(run["theta_true"]), rel=1e-6)
    e = np.abs(f8["lqr_theta_deg"] - f8["theta_ref_deg"]) + np.abs(
        f8["lqr_psi_deg"] - f8["psi_ref_deg"])  # fmt: skip
    assert f8["lqr_je_log10deg"] == pytest.approx(np.log10(e / 2), abs=1e-6)  # eq. (62)
    assert "model_free_mean_je_log10deg" in f8
    # Figs. 12-13: the harmonic's errors in degrees
    f12, f13 = (
        _columns(out / f"fig1{n}_harmonic_{a}_error.csv") for n, a in ((2, "pitch"), (3, "yaw"))
    )
    run = _columns(out / "uncertain_harmonic_ipd_mfdc.csv")
    assert f12["ipd_mfdc_e_theta_deg"] == pytest.approx(
        np.degrees(run["theta_true"] - run["theta_ref"]), rel=1e-6, abs=1e-6
    )
    assert "ipd_mfdc_e_psi_deg" in f13 and f13["oflc_je_log10deg"] == pytest.approx(
        f12["oflc_je_log10deg"])  # fmt: skip
    # Figs. 9, 11, 14: the bars are the report's medians
    bars = _read(out / "fig9_circle_jiae.csv")
    lqr = next(b for b in bars if b["controller"] == "LQR")
    assert float(lqr["j_iae_min_deg"]) <= float(lqr["j_iae_deg"]) <= float(lqr["j_iae_max_deg"])
    assert f"| LQR | {float(lqr['j_iae_deg']):.3f} [" in text


def test_a_bad_sweep_is_refused_in_one_line_before_any_flight(tmp_path, capsys):
    conf = tmp_path / "bad.yaml"
    conf.write_text(yaml.safe_dump({"paper": {"sweep": {"circle_lap_s": [20.0, -5.0]}}}))
    argv = ["--config", str(conf), "paper", "--out", str(tmp_path / "out")]
    assert experiment.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("heli-experiment: error:") and "paper.sweep.circle_lap_s" in err
    assert "\n" not in err and not (tmp_path / "out" / "report.md").exists()
