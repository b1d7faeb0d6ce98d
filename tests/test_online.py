"""The planner's online part, the stream's soft stop: the fastest jerk-limited stop from any
state the cables are in, within the planner's limits, at rest at its end (Eq. 10 from a
moving state)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import displacement, limits_and_rate

from cdmtool.planning.convolution import plan_convolution
from cdmtool.planning.discrete import offline_samples
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.online import stop_duration, stop_limits, stop_samples, stop_ticks

TOL = 1e-9


def stop_rows(lim, rate, p0, v0, a0):
    """The stop from (p0, v0, a0), with the state it starts from as row 0."""
    stop = stop_samples(p0, v0, a0, *stop_limits(lim), 1.0 / rate)
    assert stop is not None
    start = (p0, v0, a0, np.zeros_like(v0))
    return [np.vstack([x0[None, :], x]) for x0, x in zip(start, stop)]


def assert_stop_respects(lim, rate, p, v, a, j, a0):
    """From row 0 (the state at the stop signal): the limits of the stop, rest at the end, no
    jump of position (each step is v·t_s)."""
    a_stop, j_stop = stop_limits(lim)
    assert (a_stop, j_stop) == (min(lim.a_max, lim.a_dec), min(lim.j_max, lim.j_dec))
    # differences of velocity samples carry their rounding (~1e-16·|v|) times rate, rate²
    noise = 1e-13 * max(np.abs(v).max(), 1.0)
    assert np.all(np.abs(a[1:]) <= np.maximum(a_stop, np.abs(a0)) * (1 + TOL) + noise * rate)
    assert np.all(np.abs(j[1:]) <= j_stop * (1 + TOL) + noise * rate ** 2)
    assert not (v[-3:].any() or a[-2:].any() or j[-1:].any())
    assert np.allclose(np.diff(p, axis=0), v[1:] / rate, rtol=0,
                       atol=1e-15 * max(np.abs(p).max(), 1.0))


@given(limits_and_rate(), st.integers(1, 4), st.data())
@settings(max_examples=150)
def test_a_stop_from_any_state_is_within_the_limits(lim_rate, n, data):
    """A jerk-limited stop from any (v, a) with |v| ≤ v_max, |a| ≤ max(a_max, a_max/K_a):
    acceleration within min(a_max, a_max/K_a) (or |a| at the signal, if higher), jerk within
    min(j_max, j_max/K_j), at rest at its end, as long as stop_duration says."""
    lim, rate = lim_rate
    a_lim = max(lim.a_max, lim.a_dec)
    state = st.tuples(st.floats(-lim.v_max, lim.v_max), st.floats(-a_lim, a_lim))
    states = data.draw(st.lists(state, min_size=n, max_size=n))
    v0, a0 = (np.array(x) for x in zip(*states))
    if not (v0.any() or a0.any()):
        assert stop_samples(np.zeros(n), v0, a0, *stop_limits(lim), 1.0 / rate) is None
        return
    p, v, a, j = stop_rows(lim, rate, np.arange(n, dtype=float), v0, a0)
    assert_stop_respects(lim, rate, p, v, a, j, a0)
    assert len(v) - 1 == np.ceil(stop_duration(v0, a0, *stop_limits(lim)) * rate) + 3


@given(limits_and_rate(), st.lists(displacement(30.0), min_size=1, max_size=6),
       st.sampled_from(["phase", "time", "none"]), st.floats(0.0, 1.0))
@settings(max_examples=100, deadline=None)
def test_a_stop_during_a_planned_move_fits_the_room_the_stream_keeps(lim_rate, ds, sync, when):
    """From any sample of a move (the stream's commanded state when the signal comes): within
    the limits, and no longer than the room the stream allocates before the loop."""
    lim, rate = lim_rate
    move = plan_convolution(ds, lim, rate, sync)
    p, v, a, _ = offline_samples(move.sampled)
    k = int(when * (len(v) - 1))
    room = stop_ticks(v, a, *stop_limits(lim), 1.0 / rate)
    if not (v[k].any() or a[k].any()):
        return
    rows = stop_rows(lim, rate, p[k], v[k], a[k])
    assert_stop_respects(lim, rate, *rows, a[k])
    assert len(rows[0]) - 1 <= room


def test_cables_at_rest_need_no_stop():
    assert stop_samples(np.ones(3), np.zeros(3), np.zeros(3), 20.0, 200.0, 1e-3) is None
    assert stop_duration(np.zeros(3), np.zeros(3), 20.0, 200.0) == 0.0


def test_the_stop_of_the_prototypes_top_speed_lasts_what_the_limits_give():
    """From v_max at zero acceleration with a = 20 mm/s², j = 200 mm/s³: the acceleration
    reaches −a (v_max > a²/j), so the stop lasts v/a + a/j = 0.3 + 0.1 s."""
    lim = MoveLimits()
    assert stop_duration(np.array([lim.v_max]), np.zeros(1), *stop_limits(lim)) == \
        pytest.approx(0.4, rel=1e-12)


@given(limits_and_rate(), st.lists(displacement(30.0), min_size=1, max_size=12),
       st.floats(0.0, 1.0))
@settings(max_examples=30, deadline=None)
def test_the_stream_computes_the_same_stop_compiled(lim_rate, ds, when):
    """The stream runs the stop compiled (its mode), the tests mostly interpreted: the same
    samples and the same duration either way."""
    from cdmtool import jit

    lim, rate = lim_rate
    p, v, a, _ = offline_samples(plan_convolution(ds, lim, rate, "none").sampled)
    k = int(when * (len(v) - 1))
    args = (p[k], v[k], a[k], *stop_limits(lim), 1.0 / rate)
    interpreted = stop_samples(*args)
    longest = stop_duration(v, a, *stop_limits(lim))
    with jit.using("compiled"):
        compiled = stop_samples(*args)
        assert stop_duration(v, a, *stop_limits(lim)) == pytest.approx(longest, rel=1e-12)
    if interpreted is None:
        assert compiled is None
        return
    np.testing.assert_allclose(compiled, interpreted, rtol=1e-12, atol=1e-9)
