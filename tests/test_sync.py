"""Synchronized moves of many cables: every cable within every limit, under every sync mode,
with and without vibration suppression, and phase times that describe the samples."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import displacement, limits_and_rate

from cdmtool.errors import InputError
from cdmtool.planning.convolution import convolution_profile, plan_convolution
from cdmtool.planning.discrete import offline_samples
from cdmtool.planning.limits import MoveLimits

TOL = 1e-9


def assert_within_limits(move, lim):
    """Every cable: v ≤ v_max; without an extra box, the rising edge (up to the rectangle's
    end) within a_max, j_max and the falling edge within a_max/K_a, j_max/K_j; with one, the
    extra box averages both sides, so a ∈ [−a_dec, a_max] and |j| ≤ max(j_max, j_dec)."""
    s = move.sampled
    _, v, a, j = offline_samples(s)
    sign = np.sign(s.displacement)
    for c in range(s.n_cables):
        if sign[c] == 0:
            assert not (v[:, c].any() or a[:, c].any() or j[:, c].any())
            continue
        vc, ac, jc = v[:, c] * sign[c], a[:, c] * sign[c], j[:, c] * sign[c]
        assert vc.min() >= 0.0 and vc.max() <= lim.v_max * (1 + TOL)
        assert ac.max() <= lim.a_max * (1 + TOL) and -ac.min() <= lim.a_dec * (1 + TOL)
        if s.counts.extra[c] > 1:
            assert np.abs(jc).max() <= max(lim.j_max, lim.j_dec) * (1 + TOL)
            continue
        m0 = int(s.rectangle[c])
        rise, fall = slice(0, m0 + 1), slice(m0 + 1, None)
        assert ac[rise].min() >= -TOL * lim.a_max and ac[fall].max() <= TOL * lim.a_dec
        assert np.abs(jc[rise]).max() <= lim.j_max * (1 + TOL)
        assert np.abs(jc[fall]).max() <= lim.j_dec * (1 + TOL)


def assert_phase_times_describe_the_plan(move, sync):
    """The continuous phase times are synchronized as the samples are."""
    c, s = move.continuous, move.sampled
    moving = c.displacement != 0
    b = c.boxes
    duration = c.rectangle + b.fall + b.extra
    ends = s.cable_samples
    if moving.sum() < 2 or sync == "none":
        return
    assert np.allclose(duration[moving], duration[moving].max(), rtol=1e-12, atol=1e-12)
    assert np.all(ends[moving] == ends[moving].max())
    if sync == "phase":
        for name in ("accel_I", "jerk_I", "accel_II", "jerk_II", "extra"):
            assert np.all(getattr(b, name)[moving] == getattr(b, name)[moving][0])
        assert np.all(c.rectangle[moving] == c.rectangle[moving][0])
        assert np.all(c.cruise[moving] == c.cruise[moving][0])
        assert np.all(s.rectangle[moving] == s.rectangle[moving][0])


@pytest.mark.parametrize("sync", ["phase", "time", "none"])
@pytest.mark.parametrize("suppress", [None, 4.0])
def test_issue_example_keeps_synchronization(sync, suppress):
    """-d 8,-3,1 --suppress-hz 4: t0 = 0.55 s and cruise 0 were reported for cables 02 and 03
    under phase, and continuous durations 1.883, 0.956, 0.666 s under time."""
    move = plan_convolution([8.0, -3.0, 1.0], MoveLimits(), 1000.0, sync, suppress)
    assert_phase_times_describe_the_plan(move, sync)
    assert_within_limits(move, MoveLimits())
    if sync != "none":
        longest = 1.8833333333333333 if suppress else 1.7333333333333333
        assert move.continuous.duration.tolist() == pytest.approx([longest] * 3, abs=1e-12)


@given(limits_and_rate(), st.lists(displacement(30.0), min_size=2, max_size=6),
       st.sampled_from(["phase", "time", "none"]),
       st.one_of(st.none(), st.floats(0.5, 20.0)))
@settings(max_examples=250)
def test_every_cable_within_every_limit_under_every_sync(lim_rate, ds, sync, suppress):
    lim, rate = lim_rate
    try:
        move = plan_convolution(ds, lim, rate, sync, suppress)
    except InputError as e:  # a notch the boxes cannot place is refused, and says so
        assert suppress is not None and "cannot be placed" in str(e)
        return
    assert_within_limits(move, lim)
    assert_phase_times_describe_the_plan(move, sync)
    s = move.sampled
    p = offline_samples(s)[0]
    assert np.allclose(p[-1], ds, rtol=0, atol=TOL * max(1.0, np.abs(ds).max()))


@given(limits_and_rate(), st.lists(displacement(30.0), min_size=2, max_size=12))
@settings(max_examples=150)
def test_synchronization_modes(lim_rate, ds):
    lim, rate = lim_rate
    d = np.array(ds)
    single = [convolution_profile([x], lim, rate).duration for x in d]
    phase = convolution_profile(d, lim, rate, "phase")
    time = convolution_profile(d, lim, rate, "time")
    none = convolution_profile(d, lim, rate, "none")
    moving = d != 0
    # phase: one shape, scaled by each cable's displacement (a straight line in cable space)
    ref = int(np.argmax(np.abs(d)))
    if d[ref] != 0:
        shape = phase.velocity[:, ref] / d[ref]
        assert np.allclose(phase.velocity, np.outer(shape, d), rtol=0,
                           atol=1e-12 * np.abs(d).max())
    # time: every moving cable ends on the same sample
    ends = time.cable_durations()[moving]
    assert np.all(ends == ends.max()) if ends.size else True
    # none: every cable as fast as on its own
    assert np.array_equal(none.cable_durations(), np.where(moving, single, 0.0))
    for p in (phase, time, none):
        assert p.duration == pytest.approx(max(single), abs=3 * p.period)
        assert np.allclose(p.position[-1], d, atol=TOL * max(1.0, np.abs(d).max()))
