"""The loop's real-time plumbing (heli_hil.rt): the wait for a deadline, the timing
statistics and the phase lock of the deadlines to a rig that streams its samples."""

import time

import numpy as np
import pytest

from heli_hil.rt import STAGES, PhaseLock, TimingStats, idle_until, sleep_until


def test_the_busy_wait_warms_once_as_it_begins_and_polls_each_turn():
    """The write is readied once when the spin starts (not on every turn: its code is
    then hot, and the spin stays fine-grained), frames are taken on every turn, and the
    wait ends at the deadline, not before."""
    calls: list[str] = []
    deadline = time.monotonic() + 0.02
    woke = sleep_until(deadline, 0.005, idle_until, lambda: calls.append("poll"),
                       lambda: calls.append("warm"))  # fmt: skip
    assert woke >= deadline
    assert calls[0] == "warm" and calls.count("warm") == 1
    assert calls.count("poll") >= 1


def test_a_wait_already_past_its_deadline_warms_nothing():
    """An idle that overslept the deadline (a stall) leaves no time to ready the
    write: the cycle starts at once."""
    calls: list[str] = []
    deadline = time.monotonic() + 0.001
    sleep_until(deadline, 0.0005, lambda t: idle_until(t + 0.002),
                lambda: calls.append("poll"), lambda: calls.append("warm"))  # fmt: skip
    assert calls == []


def test_the_timing_keeps_each_samples_age():
    """The summary's sample age is the distribution of the ages given with each cycle
    (p50 and p99 as numpy interpolates them), beside, not among, the stages; a ring that
    wrapped keeps the newest cycles."""
    rng = np.random.default_rng(3)
    ages = rng.uniform(0.0, 1e-3, 500)
    stats = TimingStats(400)
    for a in ages:
        stats.add(1e-6, 50e-6, tuple(1e-6 for _ in STAGES), float(a))
    t = stats.summary()
    kept = ages[-400:] * 1e6
    assert t.age_us == pytest.approx(
        (np.percentile(kept, 50), np.percentile(kept, 99), kept.max()), rel=1e-9
    )
    assert t.stages_us["read"][0] == pytest.approx(1.0) and t.compute_us[0] == pytest.approx(50.0)
    assert t.as_dict()["age_max_us"] == t.age_us[2]


def test_the_response_is_each_cycles_lateness_and_compute_together():
    """Deadline to command written, per cycle, then its percentiles: not the sum of the
    two columns' percentiles (a cycle woken late need not compute long), so work moved
    before the deadline that spills past it shows here."""
    rng = np.random.default_rng(4)
    late = rng.exponential(20e-6, 1000)
    comp = rng.uniform(40e-6, 90e-6, 1000)
    late[::50] = 300e-6  # one cycle in fifty woken 0.3 ms late, computing as usual
    stats = TimingStats(1000)
    for a, b in zip(late, comp, strict=True):
        stats.add(float(a), float(b), tuple(0.0 for _ in STAGES), 0.0)
    t = stats.summary()
    both = (late + comp) * 1e6
    assert t.response_us == pytest.approx(
        (np.percentile(both, 50), np.percentile(both, 99), both.max()), rel=1e-9
    )
    assert t.response_us[1] != pytest.approx(t.lateness_us[1] + t.compute_us[1], rel=1e-3)
    assert t.as_dict()["response_p99_us"] == t.response_us[1]


@pytest.mark.parametrize("start_phase", [0.0, 0.2e-3, 0.49e-3, 0.51e-3, 0.9e-3])
def test_the_deadlines_lock_after_the_samples(start_phase):
    """A 1 kHz loop beside a rig streaming 2 kHz samples whose frames take 30-130 us
    to arrive (seeded), from any starting phase: the deadlines settle this lead after a
    sample, so the sample read is then about the lead old, every cycle, instead of
    whatever the start made it; a frame late for its deadline (its transit beyond the
    lead) leaves the previous sample, one interval older, and does not throw the lock."""
    interval, period, lead = 0.5e-3, 1e-3, 0.15e-3
    lock = PhaseLock(interval, lead)
    rng = np.random.default_rng(5)
    transit = rng.uniform(30e-6, 130e-6, 10_000)
    early, ages = 0.0, []
    for k in range(3000):
        deadline = start_phase + k * period - early
        j = int(deadline // interval)  # the newest sample taken by the deadline
        while j * interval + transit[j % len(transit)] > deadline:
            j -= 1  # not arrived yet: the one before
        age = deadline - j * interval
        ages.append(age)
        early += lock.shift(age)
    settled = np.array(ages[1000:])
    assert np.median(settled) == pytest.approx(lead, abs=20e-6)
    assert settled.max() < interval + lead  # never more than one interval late
