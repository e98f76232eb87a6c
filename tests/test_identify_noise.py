"""Issue 35, a user's acceptance: identify under encoder noise and Delta f (two-stage
least squares on the flight's own inputs), the terms that follow from a held one marked
as such, the poor-excitation warnings, and ident_coverage's help."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from heli_hil.commandline import config_from
from heli_hil.references import FileReference
from heli_hil.tools import excite, experiment
from heli_hil.tools.identify import POOR_REL, effective, identify, report_lines, solve
from heli_hil.tools.simulate import simulate


def test_instruments_remove_the_bias_of_a_fed_back_noise():
    """A regressor that carries the equation's own noise (as the closed loop feeds the
    encoders' noise into the volts): least squares is biased, the instruments are not."""
    rng = np.random.default_rng(3)
    r, e = rng.standard_normal(20000), rng.standard_normal(20000)
    x = np.column_stack([r + 0.8 * e, np.ones_like(r)])
    y = 2.0 * x[:, 0] + 0.5 + e
    z = np.column_stack([r, np.ones_like(r)])
    assert abs(solve(x, y, None)[0] - 2.0) > 0.3
    assert np.allclose(solve(x, y, z), (2.0, 0.5), atol=0.03)


def test_a_noisy_flight_marks_what_follows_from_a_held_term(tmp_path):
    """A plant of l_cm +4 % under the `uncertain` scenario's noise and Delta f, offline,
    30 s at 10 ms: l_cm is held, so every term is given as its consequence, compared
    with the truth mapped alike; the poorly fixed c1 is a warning that says what it costs."""
    conf = tmp_path / "shifted.yaml"
    conf.write_text(
        "scenarios:\n  shifted:\n    plant: {l_cm: 0.19344}\n"
        "    disturbance_mean: [0.14, 0.31]\n    disturbance_variance: [0.27, 0.23]\n"
        "    sensor_noise_variance_deg2: 0.0141\n"
    )
    cfg = config_from(conf, {"run.period_s": 0.01, "excite.duration_s": 30.0})
    flying = excite.plan(cfg)
    ref = excite.write_reference(flying.excite, tmp_path / "reference.csv")
    log = tmp_path / "excite.csv"
    simulate(flying, excite.SPEC, FileReference(ref), "shifted").save_csv(log)
    ident = identify(cfg, log)
    assert ident.method.startswith("two-stage")
    assert "l_cm" in ident.held
    known = cfg.scenario("shifted")
    truth = effective(known, cfg.rig.params)
    lines = report_lines(ident, truth, known.disturbance_mean)
    true_t = ident.true_terms(truth, known.disturbance_mean)
    row = next(ln for ln in lines if ln.startswith("| k_pp |"))
    assert "l_cm held" in row and f"{true_t['k_pp']:.5g}" in row
    assert true_t["k_pp"] != truth.k_pp  # the held value moves it
    if ident.combos["c1"].rel > POOR_REL:
        assert any("c1 is known to" in ln and "l_cm is held" in ln for ln in lines)
    assert not any("df1" in w or "df2" in w for w in ident.warnings)


def test_ident_coverage_help_is_whole_sentences():
    out = subprocess.run(
        [sys.executable, "-m", "heli_hil.tools.ident_coverage", "--help"],
        capture_output=True, text=True, check=True, cwd=Path(__file__).parent,
    ).stdout  # fmt: skip
    description = " ".join(out.split("options:")[0].split("\n\n", 1)[1].split())
    assert description.endswith(".") and "held" in description


def test_excite_refuses_a_scenario_it_would_not_fly(tmp_path, capsys):
    """Over a bus the device's plant flies: `--scenario` there is a one-line refusal."""
    code = experiment.main(["excite", "--bus", "vcan9", "--scenario", "worn", "--out",
                            str(tmp_path / "ex")])  # fmt: skip
    assert code == 2
    assert "--backend offline" in capsys.readouterr().err
    assert not (tmp_path / "ex" / "excite.csv").exists()
