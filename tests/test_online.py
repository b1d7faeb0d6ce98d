"""The online generator of the 1 kHz loop: the offline samples bit for bit, any start
position, hold, a jerk-limited abort from any state, and no allocation per tick."""

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import displacement, limits_and_rate

from cdmtool.errors import InputError
from cdmtool.planning.convolution import plan_convolution
from cdmtool.planning.discrete import offline_samples
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.online import HOLDING, OnlineProfileGenerator

TOL = 1e-9


def run(gen, ticks=None):
    """Every state from the current one until done (or ``ticks`` more), copied."""
    rows = [tuple(x.copy() for x in (gen.position, gen.velocity, gen.acceleration, gen.jerk))]
    while (not gen.done) if ticks is None else len(rows) <= ticks:
        rows.append(tuple(x.copy() for x in gen.step()))
    return [np.array([r[k] for r in rows]) for k in range(4)]


@given(limits_and_rate(), st.lists(displacement(30.0), min_size=1, max_size=12),
       st.sampled_from(["phase", "time", "none"]),
       st.one_of(st.none(), st.floats(0.5, 20.0)), st.booleans())
@settings(max_examples=150, deadline=None)
def test_online_generator_gives_the_offline_samples_to_the_last_bit(lim_rate, ds, sync,
                                                                     suppress, compiled):
    """The README's "to the last bit": positions differed by 1.4e-13 mm, jerks by 1.4e-9.
    Compiled (the default) or interpreted, the tick is the same code."""
    lim, rate = lim_rate
    suppress = suppress if suppress and suppress < rate / 2 else None
    try:
        move = plan_convolution(ds, lim, rate, sync, suppress)
    except Exception as e:  # a notch the boxes cannot place (tests/test_shaping.py)
        assert suppress is not None and "cannot be placed" in str(e)
        return
    gen = OnlineProfileGenerator(move.sampled, compiled=compiled)
    online = run(gen)
    for ours, offline in zip(online, offline_samples(move.sampled)):
        assert np.array_equal(ours.view(np.int64), offline.view(np.int64))  # every bit
        assert not np.signbit(ours[ours == 0]).any()  # no −0.0 ("-0" in a CSV)
    gen.reset()
    assert gen.index == 0 and not gen.velocity.any() and not gen.position.any()


def test_the_start_offset_shifts_the_positions_only():
    move = plan_convolution([10.0, -5.0, 0.0], MoveLimits(), 1000.0, "time")
    start = np.array([100.0, -2.5, 7.0])
    p, v, a, j = run(OnlineProfileGenerator(move.sampled, start=start))
    offline = offline_samples(move.sampled)
    assert np.array_equal(p, start + offline[0])
    assert all(np.array_equal(x, y) for x, y in zip((v, a, j), offline[1:]))


def test_no_allocation_per_tick():
    rng = np.random.default_rng(3)
    move = plan_convolution(rng.uniform(-60, 60, 12), MoveLimits(), 1000.0, "none")
    gen = OnlineProfileGenerator(move.sampled)
    first = gen.step()
    for _ in range(100):
        assert all(x is y for x, y in zip(gen.step(), first))
    tracemalloc.start()
    try:
        for _ in range(200):
            gen.step()
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(5000):
            gen.step()
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert after - before < 1024


def test_hold_at_rest_keeps_the_position_and_refuses_a_moving_arm():
    move = plan_convolution([2.0], MoveLimits(), 1000.0)
    gen = OnlineProfileGenerator(move.sampled, start=[5.0])
    gen.hold()  # at rest at the start: stays there
    for _ in range(10):
        p, v, a, j = gen.step()
    assert p.tolist() == [5.0] and not (v.any() or a.any() or j.any())
    gen.reset(start=[5.0])
    for _ in range(300):
        gen.step()
    with pytest.raises(ValueError, match="abort"):
        gen.hold()
    run(gen)
    gen.hold()
    end = gen.position.copy()
    for _ in range(10):
        gen.step()
    assert np.array_equal(gen.position, end) and gen.position[0] == pytest.approx(7.0)


def assert_stop_respects(lim, rate, p, v, a, j, a0):
    """From row 0 (the state at the abort): the limits of the stop, rest at the end, no jump
    of position (each step is v·t_s)."""
    a_stop, j_stop = min(lim.a_max, lim.a_dec), min(lim.j_max, lim.j_dec)
    # differences of velocity samples carry their rounding (~1e-16·|v|) times rate, rate²
    noise = 1e-13 * max(np.abs(v).max(), 1.0)
    assert np.all(np.abs(a[1:]) <= np.maximum(a_stop, np.abs(a0)) * (1 + TOL) + noise * rate)
    assert np.all(np.abs(j[1:]) <= j_stop * (1 + TOL) + noise * rate ** 2)
    assert not (v[-3:].any() or a[-2:].any() or j[-1:].any())
    assert np.allclose(np.diff(p, axis=0), v[1:] / rate, rtol=0,
                       atol=1e-15 * max(np.abs(p).max(), 1.0))


@given(limits_and_rate(), st.integers(1, 4), st.data())
@settings(max_examples=150)
def test_abort_from_any_state_within_the_limits(lim_rate, n, data):
    """A jerk-limited stop from any (v, a) with |v| ≤ v_max, |a| ≤ max(a_max, a_max/K_a):
    acceleration within min(a_max, a_max/K_a) (or |a| at the abort, if higher), jerk within
    min(j_max, j_max/K_j), ends at rest and holds."""
    lim, rate = lim_rate
    a_lim = max(lim.a_max, lim.a_dec)
    state = st.tuples(st.floats(-lim.v_max, lim.v_max), st.floats(-a_lim, a_lim))
    states = data.draw(st.lists(state, min_size=n, max_size=n))
    v0, a0 = (np.array(x) for x in zip(*states))
    move = plan_convolution(np.ones(n), lim, rate, "none")
    gen = OnlineProfileGenerator(move.sampled, start=np.arange(n, dtype=float))
    gen.velocity[:], gen.acceleration[:] = v0, a0  # put the cables in that state
    gen.abort()
    p, v, a, j = run(gen)
    assert gen.mode == HOLDING
    assert_stop_respects(lim, rate, p, v, a, j, a0)


@given(limits_and_rate(), st.lists(displacement(30.0), min_size=1, max_size=6),
       st.sampled_from(["phase", "time", "none"]), st.floats(0.0, 1.0))
@settings(max_examples=100)
def test_abort_during_a_planned_move(lim_rate, ds, sync, when):
    lim, rate = lim_rate
    move = plan_convolution(ds, lim, rate, sync)
    gen = OnlineProfileGenerator(move.sampled)
    run(gen, ticks=int(when * (move.sampled.n_samples - 1)))
    a0 = gen.acceleration.copy()
    gen.abort()
    p, v, a, j = run(gen)
    assert_stop_respects(lim, rate, p, v, a, j, a0)
    end = gen.position.copy()
    for _ in range(3):
        gen.step()
    assert np.array_equal(gen.position, end) and gen.done


@pytest.mark.parametrize("start", [[float("nan"), 0.0], [1.0, 2.0, 3.0], float("inf")])
def test_a_bad_start_position_is_an_input_error(start):
    move = plan_convolution([1.0, 2.0], MoveLimits(), 1000.0)
    with pytest.raises(InputError, match="start position"):
        OnlineProfileGenerator(move.sampled, start=start)
