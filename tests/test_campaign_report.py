"""A campaign's statistics and figures (docs/campaigns.md, *What a campaign writes*) on
synthetic rows with known effects: the sensitivity sees a V-shaped effect, and
sensitivity.png gives each controller a panel of its own with the parameter's unit."""

import numpy as np

from heli_hil.config import load_config
from heli_hil.tools import campaign_report as cr
from heli_hil.tools.uncertainty import nominal

N = 200
OFFSET = np.random.default_rng(3).uniform(-0.0017, 0.0017, N)  # rad, as +-0.1 deg
DF_VAR = np.random.default_rng(4).uniform(0.0, 0.4, N)


def synthetic_rows() -> list[dict]:
    """iPD-MFDDC's J_IAE grows with the magnitude of the yaw encoder offset (a V about
    nominal, 0) and, less, with the yaw disturbance's variance; iPD's falls with the
    pitch thrust gain."""
    x0 = nominal(load_config())
    k_pp = np.random.default_rng(5).uniform(0.9, 1.1, N) * x0["k_pp"]
    noise = np.random.default_rng(6).normal(0.0, 1e-4, N)
    rows = []
    for i in range(N):
        common = x0 | {"enc_offset_yaw_rad": OFFSET[i], "df_var_yaw": DF_VAR[i],
                       "k_pp": k_pp[i], "draw": i, "end": "tracked"}  # fmt: skip
        j_mfdc = 0.0025 + abs(OFFSET[i]) + 0.002 * DF_VAR[i] + noise[i]
        j_ipd = 0.01 - 0.02 * (k_pp[i] - x0["k_pp"]) + noise[i]
        rows += [common | {"controller": "ipd_mfdc", "j_iae_rad": j_mfdc},
                 common | {"controller": "ipd", "j_iae_rad": j_ipd}]  # fmt: skip
    return rows


def test_the_sensitivity_ranks_a_v_shaped_effect_first(tmp_path):
    """Spearman on the signed offset is near 0 for a V; on |x - x0| it is near 1. The
    summary ranks the offset above the (monotone, weaker) disturbance variance."""
    rows = synthetic_rows()
    st = {s.name: s for s in cr.stats(rows, 1, nominal(load_config()))}
    mfdc = st["ipd_mfdc"].sens
    assert mfdc["enc_offset_yaw_rad"].distance and mfdc["enc_offset_yaw_rad"].rho > 0.8
    assert not mfdc["df_var_yaw"].distance and mfdc["df_var_yaw"].rho > 0.2
    assert not st["ipd"].sens["k_pp"].distance and st["ipd"].sens["k_pp"].rho < -0.9
    assert cr.top(st["ipd_mfdc"]) == "enc_offset_yaw_rad" and cr.top(st["ipd"]) == "k_pp"
    text = cr.write_summary(tmp_path, rows, list(st.values()), "synthetic", False).read_text()
    assert "iPD-MFDDC enc_offset_yaw_rad (+0.89 |Δ|), iPD k_pp (-0.92)" in text
    sensitivity = text[text.index("## Sensitivity") :].splitlines()
    table = [line for line in sensitivity if line.startswith("| ")][1:]  # below its header
    first, second = (line.split(" | ") for line in table[:2])
    assert {first[0], second[0]} == {"| enc_offset_yaw_rad", "| k_pp"}
    assert any(cell.endswith("\\|Δ\\|") for cell in first + second)  # marked, escaped


def test_sensitivity_png_has_a_panel_per_controller_with_units_and_no_legend():
    """The old figure put every controller on one axis against one parameter: iPD's
    band (0.45-0.65 deg) sat under the others' points, with a legend over the data and a
    bare column name on x. Now each has its own axes, J_IAE scale and parameter."""
    rows = synthetic_rows()
    st = cr.stats(rows, 1, nominal(load_config()))
    fig = cr.sensitivity_figure(rows, st, {s.name: cr.top(s) for s in st})
    panels = [ax for ax in fig.axes if ax.axison]
    assert [ax.get_xlabel() for ax in panels] == ["enc_offset_yaw_rad [rad]", "k_pp [N m/V]"]
    assert all(ax.get_legend() is None for ax in fig.axes)
    for ax, name in zip(panels, ("ipd_mfdc", "ipd"), strict=True):
        j = np.degrees([r["j_iae_rad"] for r in rows if r["controller"] == name])
        lo, hi = ax.get_ylim()
        assert lo <= j.min() and j.max() <= hi and hi - lo < 1.5 * np.ptp(j)  # its own scale
        assert len(ax.lines) == 1  # the binned median
