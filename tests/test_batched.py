"""Batched flights (docs/campaigns.md, *Batches*): N draws flown at once through the same
equations as one flight, elementwise (heli_hil.elementwise). Issue bar: for every
controller a batch equals the flight of each of its draws alone to 1e-9; a campaign's
rows do not depend on the batch size; a controller that cannot be batched still flies,
one draw at a time, with the same numbers."""

import math

import numpy as np
import pytest

from heli_hil.config import load_config
from heli_hil.contract import CheckedBatch
from heli_hil.controllers.base import Controller
from heli_hil.tools import experiment, montecarlo
from heli_hil.tools.montecarlo import read_rows
from heli_hil.tools.simulate import BASE_COLUMNS, simulate, simulate_batch
from heli_hil.tools.uncertainty import draw, point

SHIPPED = ["lqr", "oflc", "ipd", "ipd_mfsmc", "ipd_mfdc"]
DATA = "tests/data/batch_controllers.py"


@pytest.mark.parametrize("name", SHIPPED)
def test_a_batch_equals_each_draw_flown_alone(name):
    """Three random draws and Section V-C's point, through lift-off from the rest stop
    (the stops' branch), the settle and 3 s of the circle."""
    cfg = load_config()
    draws = [draw(cfg, 7, i) for i in range(3)] + [point(cfg, "uncertain")]
    batch = simulate_batch(cfg, name, "circle", [d.scenario for d in draws],
                           [d.seed for d in draws], duration=3.0, settle_s=2.0)  # fmt: skip
    assert np.isnan(batch.faulted_at).all()
    for j, d in enumerate(draws):
        alone = simulate(cfg.with_scenario("draw", d.scenario), name, "circle", "draw",
                         seed=d.seed, duration=3.0, settle_s=2.0)  # fmt: skip
        got = batch.run(j)
        for col in BASE_COLUMNS:
            assert np.max(np.abs(got.data[col] - alone.data[col])) <= 1e-9, (col, j)
        assert got.j_iae() == pytest.approx(alone.j_iae(), abs=1e-9)
    # the draws differ: a batch is not one flight copied
    assert len({float(batch.data["u_theta"][-1, j]) for j in range(len(draws))}) == len(draws)


def _at(pair, j):
    return float(pair[0][j]), float(pair[1][j])


def test_the_plant_kernel_gives_each_draw_its_own_bits_in_any_batch_size():
    """device_sim.kernel runs LANES draws side by side: for 7 draws (a lane short) from
    random states, some on or past a pitch stop, with the transport delay's step and
    without, each draw is bitwise the scalar RK4's on Python floats."""
    from heli_hil.device_sim.plant import Plant

    cfg = load_config()
    scenarios = [draw(cfg, 5, i).scenario for i in range(7)]
    batch = Plant.batch(cfg, scenarios)
    r = np.random.default_rng(3)
    state = tuple(r.uniform(-1.0, 1.0, (4, 7)))
    u, before = tuple(r.uniform(-12, 12, (2, 7))), tuple(r.uniform(-12, 12, (2, 7)))
    dist, delay = tuple(r.normal(0.0, 0.1, (2, 7))), r.uniform(0.0, 0.004, 7)
    batch.state = state
    got = batch.advance(u, 0.005, 5, dist, (before, delay))
    then = batch.advance(before, 0.005, 5, dist)  # without the delay's step
    for j, sc in enumerate(scenarios):
        one = Plant.from_config(cfg, sc)
        one.state = tuple(float(x[j]) for x in state)
        alone = one.advance(_at(u, j), 0.005, 5, _at(dist, j), (_at(before, j), float(delay[j])))
        assert tuple(float(x[j]) for x in got) == alone, j
        alone = one.advance(_at(before, j), 0.005, 5, _at(dist, j))
        assert tuple(float(x[j]) for x in then) == alone, j


def test_a_users_numpy_controller_flies_a_batch_with_the_compiled_ones_bits():
    """A batchable controller of the user's, written in numpy (the iPD's equations on
    arrays, TrackingError included), flies a batch with the bits of the shipped iPD's
    compiled step."""
    cfg = load_config()
    draws = [draw(cfg, 7, i) for i in range(3)]
    scenarios, seeds = [d.scenario for d in draws], [d.seed for d in draws]
    numpy_ = simulate_batch(cfg, f"{DATA}:NumpyIPD", "circle", scenarios, seeds, duration=2.0)
    compiled = simulate_batch(cfg, "ipd", "circle", scenarios, seeds, duration=2.0)
    for col in BASE_COLUMNS:
        assert np.array_equal(numpy_.data[col], compiled.data[col]), col


def test_a_users_subclass_with_its_own_law_flies_its_law_in_a_batch():
    """A subclass of the iPD whose `mfc` is its own (0.5 V more on pitch, 0.9 of yaw):
    its batch equals each of its draws alone, and not the shipped iPD's batch (the
    compiled step holds the shipped law, which would have flown instead)."""
    cfg = load_config()
    draws = [draw(cfg, 7, i) for i in range(2)]
    spec = f"{DATA}:BiasedIPD"
    batch = simulate_batch(cfg, spec, "circle", [d.scenario for d in draws],
                           [d.seed for d in draws], duration=1.0)  # fmt: skip
    shipped = simulate_batch(cfg, "ipd", "circle", [d.scenario for d in draws],
                             [d.seed for d in draws], duration=1.0)  # fmt: skip
    for j, d in enumerate(draws):
        alone = simulate(cfg.with_scenario("draw", d.scenario), spec, "circle", "draw",
                         seed=d.seed, duration=1.0)  # fmt: skip
        for col in BASE_COLUMNS:
            assert np.max(np.abs(batch.run(j).data[col] - alone.data[col])) <= 1e-9, (col, j)
    assert np.max(np.abs(batch.data["u_theta"] - shipped.data["u_theta"])) > 0.1


class _NaNOnSecondDraw(Controller):
    name = "nan_on_second"
    batchable = True

    def __init__(self) -> None:
        self.steps = 0

    def reset(self) -> None:
        self.steps = 0

    def step(self, t, y, ref, u_prev):
        self.steps += 1
        a = np.full(3, 1.5)
        if self.steps == 2:
            a[1] = math.nan
        return a, 2.0


def test_a_draw_whose_volts_are_not_finite_is_faulted_alone():
    checked = CheckedBatch(_NaNOnSecondDraw(), 3)
    y = (np.zeros(3), np.zeros(3))
    first = checked.step(0.0, y, None, (0.0, 0.0))
    assert first[0].tolist() == [1.5] * 3 and first[1].tolist() == [2.0] * 3
    assert np.isnan(checked.faulted_at).all()
    checked.step(0.005, y, None, first)
    third = checked.step(0.010, y, None, first)  # it gave finite volts again: still faulted
    assert checked.faulted_at[1] == 0.005 and np.isnan(checked.faulted_at[[0, 2]]).all()
    assert third[0].tolist() == [1.5, 0.0, 1.5] and third[1].tolist() == [2.0, 0.0, 2.0]


def test_long_runs_fly_fewer_draws_a_task():
    """A task's time series stay under montecarlo.TASK_BYTES: an hour at 5 ms is not 500
    draws at once (3.5 GB), and at 1 ms fewer still."""
    from heli_hil.tools.montecarlo import batch_size

    assert batch_size(load_config(), 500) == 500
    hour = batch_size(load_config(overrides={"run": {"duration_s": 3600.0}}), 500)
    fast = batch_size(load_config(overrides={"run": {"duration_s": 3600.0, "period_s": 0.001}}),
                      500)  # fmt: skip
    assert 1 <= fast < hour < 500


def test_a_task_of_fewer_than_batch_from_draws_flies_them_alone_with_the_same_rows(
    monkeypatch,
):
    """A task of fewer than BATCH_FROM draws flies them one by one (no batch, so no
    numba in its process), with the rows the same draws give as a batch; from
    BATCH_FROM draws on, a batch (the costs behind BATCH_FROM: docs/campaigns.md)."""
    cfg = load_config(overrides={"run": {"duration_s": 1.0}})
    flyer = montecarlo.Flyer(cfg, montecarlo.campaign(["ipd"], "circle", 5, 3, None))
    batches: list[int] = []
    real = montecarlo.simulate_batch
    monkeypatch.setattr(montecarlo, "simulate_batch",
                        lambda *a, **k: batches.append(len(a[3])) or real(*a, **k))  # fmt: skip
    few = tuple(range(montecarlo.BATCH_FROM - 1))
    alone = flyer(("ipd", few))
    assert batches == []
    monkeypatch.setattr(montecarlo, "BATCH_FROM", 1)
    assert flyer(("ipd", few)) == alone and batches == [len(few)]


def _rows(out):
    return {(r["draw"], r["controller"]): r for r in read_rows(out / "draws.csv")}


def test_campaign_rows_do_not_depend_on_the_batch_size_and_unbatchable_ones_fly(
    tmp_path, monkeypatch
):
    """The same rows for --batch 1, 2 and the default, in tasks that fly their draws at
    once and in tasks that fly them one by one (fewer than BATCH_FROM); the iPD's
    equations give the same numbers batched, one draw at a time (not batchable), after a
    batch that failed on arrays, and through the health checks."""
    specs = f"ipd,oflc,{DATA}:PlainIPD,{DATA}:ClaimsBatchable"
    common = ["montecarlo", "--controller", specs, "--draws", "3", "--seed", "5",
              "--duration", "4", "--jobs", "1"]  # fmt: skip
    flown = {}
    for b, batch_from in (("1", None), ("2", 1), (None, 1), (None, None)):
        if batch_from is not None:
            monkeypatch.setattr(montecarlo, "BATCH_FROM", batch_from)
        else:
            monkeypatch.undo()
        out = tmp_path / f"b{b}_{batch_from}"
        assert experiment.main([*common, "--out", str(out), *(["--batch", b] if b else [])]) == 0
        flown[b, batch_from] = _rows(out)
    first, *others = flown.values()
    assert all(rows == first for rows in others) and len(first) == 12
    healthy = tmp_path / "healthy"
    assert experiment.main([*common[:2], "ipd", *common[3:], "--healthy", "--out",
                            str(healthy)]) == 0  # fmt: skip
    checked = _rows(healthy)
    for i in range(3):
        ipd = first[(i, "ipd")]
        assert ipd["end"] == "tracked"
        for other in ("plain_ipd", "claims_batchable"):
            row = first[(i, other)]
            assert row["j_iae_rad"] == ipd["j_iae_rad"]
            assert row["peak_u_theta_v"] == ipd["peak_u_theta_v"]
        assert checked[(i, "ipd")] == ipd
    # the same equations tie with iPD on every draw: half a win each, not a loss
    summary = (tmp_path / "bNone_None" / "summary.md").read_text()
    assert "| plain_ipd |" in summary and "50.0% (50.0% to 50.0%)" in summary


def test_each_draw_of_a_supervised_batch_trips_as_it_does_alone():
    """The health checks of a batch are each draw's own: with a jump limit that noise
    of about a count trips, each noisy draw trips with the same check and figures as it
    does flown alone, and the noiseless nominal point flies on."""
    from heli_hil.supervision import HealthFault

    cfg = load_config(overrides={"supervision": {"jump_margin_deg": 0.45,
                                                 "max_rate_deg_s": [5.0, 5.0]}})  # fmt: skip
    draws = [draw(cfg, 7, i) for i in range(4)] + [point(cfg, "nominal")]
    batch = simulate_batch(cfg, "ipd", "circle", [d.scenario for d in draws],
                           [d.seed for d in draws], duration=3.0, settle_s=2.0,
                           supervise=True)  # fmt: skip
    outcomes = []
    for j, d in enumerate(draws):
        try:
            simulate(cfg.with_scenario("draw", d.scenario), "ipd", "circle", "draw",
                     seed=d.seed, duration=3.0, settle_s=2.0, supervise=True)  # fmt: skip
            alone = None
        except HealthFault as exc:
            alone = exc
        got = batch.tripped[j]
        assert (got is None) == (alone is None), j
        if alone is not None:
            assert (str(got), got.figures) == (str(alone), alone.figures)
        outcomes.append(alone is None)
    assert outcomes[-1] and not all(outcomes)  # the nominal point flew; some draw tripped


def test_transport_delay_shifts_the_flight_and_encoder_offsets_read_off_the_truth():
    """A command acts transport_delay_s after its sample: under constant volts from the
    first cycle, the delayed flight is the prompt one later by the delay. The encoders
    read encoder_offset_deg off the true angle (to a count)."""
    cfg = load_config()
    spec = f"{DATA}:ConstantVolts"

    def fly(**scenario):
        c = cfg.with_scenario("s", cfg.scenario("nominal").model_copy(update=scenario))
        return simulate(c, spec, "circle", "s", duration=0.5)

    prompt, late = fly(), fly(transport_delay_s=0.002)
    t = prompt.t[50:]  # after lift-off
    shifted = np.interp(t - 0.002, prompt.t, prompt.data["psi_true"])
    assert np.max(np.abs(late.data["psi_true"][50:] - shifted)) < 1e-5
    assert np.max(np.abs(late.data["psi_true"][50:] - prompt.data["psi_true"][50:])) > 1e-4
    from heli_hil.config import EncoderOffset

    off = fly(encoder_offset_deg=EncoderOffset(pitch=0.5, yaw=-0.3))
    count = cfg.rig.io().pitch_encoder.rad_per_count
    read = off.data["theta"] - off.data["theta_true"]
    assert np.all(np.abs(read - math.radians(0.5)) <= count)
    read_yaw = off.data["psi"] - off.data["psi_true"]
    assert np.all(np.abs(read_yaw + math.radians(0.3)) <= count)


def test_an_encoder_offset_past_the_index_tolerance_is_the_index_checks_fault():
    """The counters read the offset; the index pulse fires where the shaft is. So a
    healthy offset (inside supervision.index_tolerance_deg) flies, a larger one is the
    `index` check's fault, in one flight and in a batch alike."""
    from heli_hil.config import EncoderOffset
    from heli_hil.supervision import HealthFault

    cfg = load_config()
    scenarios = [cfg.scenario("uncertain").model_copy(
        update={"encoder_offset_deg": EncoderOffset(pitch=o)}) for o in (0.3, 1.0)]  # fmt: skip
    fly = {"duration": 10.0, "settle_s": 10.0, "supervise": True}
    simulate(cfg.with_scenario("s", scenarios[0]), "ipd", "circle", "s", **fly)  # flies
    with pytest.raises(HealthFault, match="index: pitch reads its index pulse"):
        simulate(cfg.with_scenario("s", scenarios[1]), "ipd", "circle", "s", **fly)
    batch = simulate_batch(cfg, "ipd", "circle", scenarios, [cfg.run.seed] * 2, **fly)
    assert batch.tripped[0] is None and batch.tripped[1].check == "index"
