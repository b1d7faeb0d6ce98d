"""Motion phases and velocity-error bands (cdmtool.analysis.tracking): the phases follow the
desired profile's shape, and the band statistics are those of the samples in each phase."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cdmtool.analysis.tracking import (
    ACCELERATION,
    CONSTANT,
    DECELERATION,
    PHASES,
    REST,
    band_violations,
    motion_phases,
    velocity_error_bands,
)
from cdmtool.errors import InputError
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits

LIMITS = MoveLimits()
displacement = st.floats(-12.0, 12.0, allow_nan=False).filter(lambda d: abs(d) > 1e-3)


def runs(column: np.ndarray) -> list[int]:
    """The phase codes of a column with repeats collapsed: [0, 1, 2, 3, 0] for a cruise."""
    keep = np.concatenate([[True], column[1:] != column[:-1]])
    return column[keep].tolist()


@settings(max_examples=40)
@given(st.lists(displacement, min_size=1, max_size=12), st.sampled_from(["phase", "time", "none"]))
def test_a_planned_move_is_rest_acceleration_cruise_deceleration_rest(ds, sync):
    """Each cable: rest, acceleration, a cruise exactly when its case reaches v_max (long,
    ultra-long), deceleration, rest; the acceleration ends at the peak velocity."""
    profile = convolution_profile(ds, LIMITS, 1000.0, sync)
    phases = motion_phases(profile.velocity, profile.acceleration, LIMITS)
    for c in range(profile.n_cables):
        sequence = runs(phases[:, c])
        cruise = [REST, ACCELERATION, CONSTANT, DECELERATION, REST]
        assert sequence in (cruise, [REST, ACCELERATION, DECELERATION, REST]), sequence
        speed = np.abs(profile.velocity[:, c])
        accelerating = np.flatnonzero(phases[:, c] == ACCELERATION)
        assert speed[accelerating[-1]] == pytest.approx(speed.max(), rel=1e-9)
        if sync == "none":  # each cable on its own limits: its case says whether it cruises
            assert (CONSTANT in sequence) == (profile.cases[c] in ("long", "ultra-long")), \
                profile.cases[c]


def test_the_top_of_a_move_without_a_cruise_is_not_a_constant_phase():
    """The medium and short cases peak on two equal samples (a = 0 once): before the fix
    that sample was a one-sample 'constant' phase, judged in the ±0.01 mm/s band."""
    for d in (0.05, 0.3, 1.0, 2.0):
        profile = convolution_profile([d], LIMITS)
        assert profile.cases[0] in ("short", "medium")
        phases = motion_phases(profile.velocity, profile.acceleration, LIMITS)
        assert not (phases == CONSTANT).any()


@given(st.lists(st.floats(-8, 8, allow_nan=False), min_size=1, max_size=50),
       st.lists(st.floats(-300, 300, allow_nan=False), min_size=1, max_size=50))
def test_rest_is_exactly_where_the_velocity_is_zero(vs, accs):
    n = min(len(vs), len(accs))
    v = np.array(vs[:n])[:, None]
    a = np.array(accs[:n])[:, None]
    phases = motion_phases(v, a, LIMITS)
    assert np.array_equal(phases[:, 0] == REST, np.abs(v[:, 0]) <= 1e-6 * LIMITS.v_max)
    # a move (velocity leaving zero or changing sign) starts with its acceleration
    moving = np.abs(v[:, 0]) > 1e-6 * LIMITS.v_max
    sign = np.sign(v[:, 0]) * moving
    starts = moving & (sign != np.concatenate([[0.0], sign[:-1]]))
    assert (phases[starts, 0] == ACCELERATION).all()


def test_a_profile_with_two_moves_gets_phases_for_each():
    one = convolution_profile([2.0], LIMITS)
    v = np.concatenate([one.velocity, -one.velocity])
    a = np.concatenate([one.acceleration, -one.acceleration])
    assert runs(motion_phases(v, a, LIMITS)[:, 0]) == [REST, ACCELERATION, DECELERATION, REST,
                                                       ACCELERATION, DECELERATION, REST]


def _random_run(seed: int, n_cables: int):
    profile = convolution_profile(np.linspace(-6, 9, n_cables), LIMITS)
    rng = np.random.default_rng(seed)
    measured = profile.velocity + rng.normal(0, 0.01, profile.velocity.shape)
    phases = motion_phases(profile.velocity, profile.acceleration, LIMITS)
    return profile, measured, phases


@settings(max_examples=15)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12))
def test_the_bands_are_the_statistics_of_each_phase(seed, n_cables):
    profile, measured, phases = _random_run(seed, n_cables)
    bands = velocity_error_bands(profile.time, profile.velocity, measured, phases)
    error = measured - profile.velocity
    assert [c["cable"] for c in bands["cables"]] == list(range(1, n_cables + 1))
    assert [m["cables"] for m in bands["modules"]] == [
        list(range(s, min(s + 3, n_cables + 1))) for s in range(1, n_cables + 1, 3)]
    for cable in bands["cables"]:
        c = cable["cable"] - 1
        total = 0
        for name in ("acceleration", "constant", "deceleration"):
            s, e = cable[name], error[phases[:, c] == PHASES.index(name), c]
            total += s["samples"]
            assert s["samples"] == e.size
            if e.size:
                assert s["min_mm_s"] == e.min() and s["max_mm_s"] == e.max()
                assert s["rms_mm_s"] == pytest.approx(np.sqrt(np.mean(e ** 2)))
                assert s["min_mm_s"] <= s["max_mm_s"]
                assert s["rms_mm_s"] <= max(-s["min_mm_s"], s["max_mm_s"]) + 1e-15
        assert total == np.count_nonzero(phases[:, c] != REST)
    for module in bands["modules"]:
        members = [bands["cables"][c - 1] for c in module["cables"]]
        for name in ("acceleration", "constant", "deceleration"):
            s = module[name]
            n = [m[name]["samples"] for m in members]
            assert s["samples"] == sum(n)
            if s["samples"]:
                assert s["min_mm_s"] == min(m[name]["min_mm_s"] for m in members if m[name]["samples"])
                ms = sum(k * m[name]["rms_mm_s"] ** 2 for k, m in zip(n, members) if k)
                assert s["rms_mm_s"] == pytest.approx(np.sqrt(ms / sum(n)))


def test_a_constant_offset_gives_that_error_everywhere_and_the_phase_times():
    profile = convolution_profile([10.0], LIMITS)
    phases = motion_phases(profile.velocity, profile.acceleration, LIMITS)
    bands = velocity_error_bands(profile.time, profile.velocity, profile.velocity + 0.02, phases)
    acc, cruise = bands["cables"][0]["acceleration"], bands["cables"][0]["constant"]
    for s in (acc, cruise):
        assert s["min_mm_s"] == pytest.approx(0.02) and s["rms_mm_s"] == pytest.approx(0.02)
    assert acc["start_s"] == 0.001 and acc["end_s"] < cruise["start_s"]
    assert band_violations(bands) == ["cable 01 constant: 0.02 mm/s outside ±0.01 mm/s"]
    assert band_violations(velocity_error_bands(profile.time, profile.velocity,
                                                profile.velocity - 0.005, phases)) == []


def test_an_empty_phase_has_no_statistics():
    v = np.zeros((5, 2))
    bands = velocity_error_bands(np.arange(5) / 1e3, v, v, motion_phases(v, v, LIMITS))
    assert bands["cables"][1]["constant"] == {"min_mm_s": None, "max_mm_s": None,
                                              "rms_mm_s": None, "samples": 0,
                                              "start_s": None, "end_s": None}
    assert band_violations(bands) == []


def test_arrays_of_the_wrong_shape_are_refused():
    v = np.zeros((5, 2))
    with pytest.raises(InputError, match="desired acceleration must have shape"):
        motion_phases(v, np.zeros((5, 3)), LIMITS)
    with pytest.raises(InputError, match="time must have 5 samples"):
        velocity_error_bands(np.arange(4), v, v, np.zeros((5, 2)))
    with pytest.raises(InputError, match="measured velocity must have shape"):
        velocity_error_bands(np.arange(5), v, np.zeros((4, 2)), np.zeros((5, 2)))


def _float_phases(v: np.ndarray, a: np.ndarray, limits) -> np.ndarray:
    """The rule of one cable's phases as first written, in float64 and int64 (the oracle of
    the int8/int32 form that keeps a one-hour log's temporaries small)."""
    from cdmtool.analysis.tracking import ZERO_TOLERANCE

    moving = np.abs(v) > ZERO_TOLERANCE * limits.v_max
    flat = moving & (np.abs(a) <= ZERO_TOLERANCE * limits.a_max)
    before, after = np.zeros_like(flat), np.zeros_like(flat)
    before[1:], after[:-1] = flat[:-1], flat[1:]
    cruise = flat & (before | after)
    sign = np.sign(v) * moving
    starts = moving & (sign != np.concatenate([[0.0], sign[:-1]]))
    ends = moving & ~starts & (cruise | (~flat & (a * v < 0)))
    count = np.cumsum(ends)
    at_start = np.maximum.accumulate(np.where(starts, count - ends, -1))
    phases = np.full(v.shape, REST, dtype=np.int8)
    phases[moving] = DECELERATION
    phases[moving & cruise] = CONSTANT
    phases[moving & (count - np.maximum(at_start, 0) == 0)] = ACCELERATION
    return phases


step_value = st.sampled_from([0.0, 1e-9, 2.0, -2.0, 5.0, -0.5, float("nan")])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(step_value, step_value), min_size=1, max_size=60))
def test_the_phases_are_those_of_the_rule_and_take_the_acceleration_a_cable_at_a_time(pairs):
    v = np.array([[p[0], -p[0]] for p in pairs])
    a = np.array([[p[1], p[1]] for p in pairs])
    expected = np.column_stack([_float_phases(v[:, c], a[:, c], LIMITS) for c in range(2)])
    np.testing.assert_array_equal(motion_phases(v, a, LIMITS), expected)
    np.testing.assert_array_equal(motion_phases(v, lambda c: a[:, c], LIMITS), expected)
    with pytest.raises(InputError, match="acceleration of cable 1 must have shape"):
        motion_phases(v, lambda c: a[:-1, c] if len(a) > 1 else a[:, c][:, None], LIMITS)
