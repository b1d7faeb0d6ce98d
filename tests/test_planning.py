"""Properties of the convolution planner (Section 3): limits, displacement, optimality, cases."""

import tracemalloc
import warnings

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import displacement, limits, limits_and_rate

from cdmtool.errors import InputError
from cdmtool.planning.baselines import ruckig_trajectory
from cdmtool.planning.continuous import (
    CASES,
    COMPILED_FROM_MOVES,
    ramp_displacement,
    time_optimal_plans,
)
from cdmtool.planning.convolution import convolution_profile, plan_convolution
from cdmtool.planning.discrete import (
    MAX_PROFILE_BYTES,
    check_profile_size,
    edge_cdf,
    offline_samples,
)
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.sync import synchronized_plans

TOL = 1e-9


def random_moves(rng, n, symmetric):
    lim = []
    for _ in range(n):
        lim.append(MoveLimits(
            v_max=rng.uniform(0.5, 20), a_max=rng.uniform(2, 100), j_max=rng.uniform(20, 2000),
            k_a=1.0 if symmetric else rng.uniform(0.25, 4), k_j=1.0))
    # displacements spread over decades so that every case occurs
    d = 10 ** rng.uniform(-3, 2, n) * rng.choice([-1, 1], n)
    return lim, d


def ruckig_duration(d, lim):
    return ruckig_trajectory(np.array([d]), lim).duration


@pytest.mark.parametrize("symmetric", [True, False], ids=["symmetric", "ka-asymmetric"])
def test_continuous_duration_equals_ruckig(symmetric):
    """K_a = K_j = 1: ruckig's time-optimal duration; K_j = 1, K_a ≠ 1: the same with the
    deceleration limit given to ruckig by the move's direction."""
    rng = np.random.default_rng(2022)
    lims, ds = random_moves(rng, 3000, symmetric)
    worst = 0.0
    seen = set()
    for lim, d in zip(lims, ds):
        plan = time_optimal_plans([d], lim)
        seen.add(plan.case_names[0])
        worst = max(worst, abs(plan.duration[0] - ruckig_duration(d, lim)))
    assert worst <= 1e-8
    assert seen >= ({"ultra-long", "medium", "short"} | (set() if symmetric else {"long"}))


def test_vectorized_plans_match_one_by_one():
    lim = MoveLimits(k_a=1.7, k_j=0.6)
    d = np.concatenate([-np.logspace(-3, 2, 400), np.logspace(-3, 2, 400)])
    batch = time_optimal_plans(d, lim)
    single = np.array([time_optimal_plans([x], lim).duration[0] for x in d[::37]])
    assert np.allclose(batch.duration[::37], single, rtol=0, atol=1e-12)


@given(limits(), st.lists(displacement(1e4), min_size=1, max_size=40))
@settings(max_examples=300, deadline=None)
def test_compiled_and_interpreted_passes_plan_the_same(lim, ds):
    """The batch pass is one piece of code: compiled (large batches) or interpreted (a few
    moves) it gives the same plans, bit for bit, in every case and with asymmetric limits."""
    ds += [5e-320, -1e-300, 1e9]  # subnormal, tiny and huge moves too
    interpreted = time_optimal_plans(ds, lim, compiled=False)
    compiled = time_optimal_plans(ds, lim, compiled=True)
    for field in ("velocity", "rectangle", "case", "duration"):
        assert np.array_equal(getattr(interpreted, field), getattr(compiled, field)), field
    for field in ("accel_I", "jerk_I", "accel_II", "jerk_II"):
        assert np.array_equal(getattr(interpreted.boxes, field), getattr(compiled.boxes, field))


def test_a_large_batch_gives_ruckigs_durations_and_names_a_bad_move():
    rng = np.random.default_rng(7)
    d = 10 ** rng.uniform(-3, 3, COMPILED_FROM_MOVES) * rng.choice([-1.0, 1.0], COMPILED_FROM_MOVES)
    plans = time_optimal_plans(d, MoveLimits())
    sample = rng.choice(d.size, 300, replace=False)
    expected = [ruckig_duration(d[i], MoveLimits()) for i in sample]
    assert np.abs(plans.duration[sample] - expected).max() <= 1e-12
    d[12_344] = np.nan
    with pytest.raises(InputError, match="displacement of cable 12345 must be finite"):
        time_optimal_plans(d, MoveLimits())


def _symmetric_cruises(distance, a, j, v_max):
    lim = MoveLimits(v_max=v_max, a_max=a, j_max=j)
    return time_optimal_plans([distance], lim).cruise[0] > 1e-12


@given(limits(), displacement(1000.0))
@settings(max_examples=1500)
def test_cases_are_labelled_as_the_paper_defines_them(lim, d):
    """ultra-long: both symmetric curves y_I, y_II cruise; long: only the joined curve does;
    medium: no cruise but the acceleration side reaches a_max; short: it does not."""
    plan = time_optimal_plans([d], lim)
    case = plan.case_names[0]
    dist = abs(d)
    cruise_I = _symmetric_cruises(dist, lim.a_max, lim.j_max, lim.v_max)
    cruise_II = _symmetric_cruises(dist, lim.a_dec, lim.j_dec, lim.v_max)
    cruises = plan.cruise[0] > 1e-9 * max(1.0, plan.duration[0])
    if case == "rest":
        assert d == 0 and plan.duration[0] == 0.0
        return
    peak_accel = plan.peak_acceleration()[0][0]
    if case == "ultra-long":
        assert cruise_I and cruise_II and np.isclose(plan.velocity[0], lim.v_max)
    elif case == "long":
        assert cruises and not (cruise_I and cruise_II)
    elif case == "medium":
        assert plan.velocity[0] <= lim.v_max * (1 + 1e-12)
        assert np.isclose(peak_accel, lim.a_max, rtol=1e-9)
    else:
        assert case == "short"
        assert peak_accel <= lim.a_max * (1 + 1e-12)
        assert plan.velocity[0] <= lim.a_max ** 2 / lim.j_max * (1 + 1e-9)


def test_all_four_cases_occur_with_the_default_limits_and_asymmetry():
    lim = MoveLimits(k_a=2.0)  # D_I = 1.2, D_II = 1.95, D_a ≈ 0.4 mm
    names = time_optimal_plans([20.0, 3.5, 1.5, 0.3, 0.0], lim).case_names
    assert names == ("ultra-long", "long", "medium", "short", "rest")


def test_short_case_matches_eq_26_when_the_paper_is_time_optimal():
    """Eq. 26, a = ∛(2·D·j²/(2 + K_a + K_j/K_a)), holds when K_j = K_a² (both sides triangular)."""
    for k_a in (0.5, 1.0, 1.5, 3.0):
        lim = MoveLimits(k_a=k_a, k_j=k_a ** 2)
        d = 0.05
        plan = time_optimal_plans([d], lim)
        assert plan.case_names == ("short",)
        eq26 = (2 * d * lim.j_max ** 2 / (2 + k_a + lim.k_j / k_a)) ** (1 / 3)
        assert plan.peak_acceleration()[0][0] == pytest.approx(eq26, rel=1e-12)


def test_thresholds_follow_eqs_15_to_22():
    lim = MoveLimits()  # v 6, a 20, j 200
    # D_I = v_max·(t_aI + t_jI)/2 with t_aI = v/a = 0.3 s, t_jI = a/j = 0.1 s (Eqs. 11-12)
    assert ramp_displacement(np.array(6.0), lim) == pytest.approx(2 * 6.0 * 0.4 / 2)
    # D_a at v_a = a²/j = 2 mm/s (Eqs. 21-22)
    assert ramp_displacement(np.array(2.0), lim) == pytest.approx(2.0 * 0.2)


def _split(sampled, i):
    """Sample ranges of the rising and falling edges of cable i."""
    m0 = int(sampled.rectangle[i])
    return slice(0, m0 + 1), slice(m0 + 1, None)


@given(limits_and_rate(), displacement(200.0))
@settings(max_examples=800)
def test_sampled_profile_respects_every_limit_and_reaches_d(lim_rate, d):
    lim, rate = lim_rate
    move = plan_convolution([d], lim, rate)
    s = move.sampled
    assert all(np.issubdtype(getattr(s.counts, f).dtype, np.integer)
               for f in ("accel_I", "jerk_I", "accel_II", "jerk_II", "extra"))
    if d == 0:
        assert s.n_samples == 2 and not any(x.any() for x in offline_samples(s))
        return
    _, v, a, j = (x[:, 0] * np.sign(d) for x in offline_samples(s))
    rise, fall = _split(s, 0)
    assert v.min() >= 0.0  # never backwards
    assert v.max() <= lim.v_max * (1 + TOL)
    assert a[rise].max() <= lim.a_max * (1 + TOL) and a[rise].min() >= -TOL * lim.a_max
    assert -a[fall].min() <= lim.a_dec * (1 + TOL) and a[fall].max() <= TOL * lim.a_dec
    assert np.abs(j[rise]).max() <= lim.j_max * (1 + TOL)
    assert np.abs(j[fall]).max() <= lim.j_dec * (1 + TOL)
    assert abs(v.sum() * s.period - abs(d)) <= TOL * max(1.0, abs(d))
    assert v[0] == 0 and v[-2:].tolist() == [0.0, 0.0] and a[-1] == 0 and j[-1] == 0
    # rounding to whole samples costs a few samples at most
    assert move.continuous.duration[0] <= s.duration + 1e-9
    assert s.duration <= move.continuous.duration[0] + 8 * s.period


@pytest.mark.parametrize("sync", ["phase", "time", "none"])
def test_many_cable_continuous_duration_equals_ruckig(sync):
    rng = np.random.default_rng(7)
    for _ in range(40):
        lim = MoveLimits(v_max=rng.uniform(1, 10), a_max=rng.uniform(5, 50),
                         j_max=rng.uniform(50, 500), k_a=rng.uniform(0.5, 2))
        d = rng.uniform(-20, 20, 12)
        ours = synchronized_plans(d, lim, sync).duration.max()
        assert ours == pytest.approx(ruckig_trajectory(d, lim, sync).duration, abs=1e-8)


def test_time_synchronized_cables_keep_their_own_shape():
    lim = MoveLimits()
    plan = synchronized_plans(np.array([10.0, 1.0]), lim, "time")
    assert plan.duration[0] == pytest.approx(plan.duration[1])
    # the short cable cruises slower but still accelerates with its own ramps
    assert plan.velocity[1] < plan.velocity[0]
    assert plan.boxes.accel_I[1] != plan.boxes.accel_I[0]


def _acceleration_response(profile, f):
    k = np.arange(profile.n_samples)
    return np.abs(np.exp(-2j * np.pi * f * profile.period * k) @ profile.acceleration).max()


@pytest.mark.parametrize("k_a,k_j", [(1.0, 1.0), (2.0, 1.5), (0.6, 0.8)])
@pytest.mark.parametrize("freq", [2.0, 4.0, 3.7, 12.5])
def test_vibration_suppression_zeroes_the_spectrum(k_a, k_j, freq):
    lim = MoveLimits(k_a=k_a, k_j=k_j)
    d = [8.0, -3.0, 1.0]
    plain = convolution_profile(d, lim)
    shaped = convolution_profile(d, lim, suppress_hz=freq)
    info = shaped.details["suppression"]
    notch = info["notch_hz"]
    assert abs(notch - freq) <= 0.01 * freq
    # exactly zero at the sampled notch, strongly attenuated at the asked frequency
    assert _acceleration_response(shaped, notch) <= 1e-9 * _acceleration_response(plain, notch)
    assert info["attenuation_db"] <= (-100 if notch == freq else -25)
    assert info["attenuation_db"] == pytest.approx(
        20 * np.log10(_acceleration_response(shaped, freq) / _acceleration_response(plain, freq)),
        abs=1e-6)
    # it costs time, but never more than adding one box of 1/f would
    assert 0 <= info["duration_cost_s"] <= 1 / freq + 3 * shaped.period
    assert info["duration_cost_s"] == pytest.approx(shaped.duration - plain.duration)
    assert np.allclose(shaped.position[-1], d, atol=1e-9)
    assert np.abs(shaped.acceleration).max() <= max(lim.a_max, lim.a_dec) * (1 + TOL)
    assert np.abs(shaped.jerk).max() <= max(lim.j_max, lim.j_dec) * (1 + TOL)


@pytest.mark.parametrize("bad", [
    dict(v_max=0), dict(v_max=-1), dict(a_max=float("nan")), dict(j_max=float("inf")),
    dict(k_a=0), dict(k_j=-2),
])
def test_bad_limits_are_refused(bad):
    with pytest.raises(InputError):
        MoveLimits(**bad)


@pytest.mark.parametrize("d", [[float("nan")], [1.0, float("inf")], []])
def test_bad_displacements_are_refused(d):
    with pytest.raises(InputError):
        time_optimal_plans(d, MoveLimits())


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan"), 5.0])
def test_bad_or_too_low_rates_are_refused(rate):
    with pytest.raises(InputError):
        convolution_profile([1.0], MoveLimits(), rate)


def test_zero_displacements_plan_a_rest_profile():
    p = convolution_profile([0.0, 0.0], MoveLimits())
    assert p.duration == 0.0 and p.cases == ("rest", "rest")
    assert not p.velocity.any()


def test_case_names_are_the_papers():
    assert CASES[:4] == ("ultra-long", "long", "medium", "short")


@given(st.lists(st.integers(1, 40), min_size=1, max_size=3))
def test_edge_cdf_is_the_cumulative_of_the_convolved_boxes(boxes):
    kernel = np.ones(1, dtype=np.int64)
    for m in boxes:
        kernel = np.convolve(kernel, np.ones(m, dtype=np.int64))
    cdf = np.cumsum(kernel)
    assert np.array_equal(edge_cdf(tuple(boxes)), np.concatenate(([0.0], cdf / cdf[-1])))


def test_edge_cdf_of_long_boxes_is_the_closed_form():
    """-d 10 --rate 1e6 has boxes of 300,000 and 100,000 samples: np.convolve's O(m_a·m_j) did
    not finish in minutes. The cumulative of two boxes a ≥ b is piecewise quadratic."""
    a, b = 300_000, 100_000
    cdf = edge_cdf((a, b, 1))
    assert cdf.size == a + b
    n = np.array([0, 1, b // 2, b - 1, b, a // 2, a - 1, a, a + b // 2, a + b - 2])
    # samples done after n + 1 kernel elements: ramp, plateau of height b, ramp down
    k = n + 1
    done = np.where(k <= b, k * (k + 1) // 2,
                    np.where(k <= a, b * (b + 1) // 2 + b * (k - b),
                             a * b - (a + b - 1 - k) * (a + b - k) // 2))
    assert np.array_equal(cdf[k], done / (a * b))
    assert cdf[0] == 0.0 and cdf[-1] == 1.0


def test_a_profile_too_big_for_memory_is_refused_before_any_work():
    """-d 1e6 took 14 s and 11.7 GB; now refused at once, with the estimated size."""
    tracemalloc.start()
    try:
        with pytest.raises(InputError, match=r"166,666,669 samples for 1 cable, about 6\.21 GiB"):
            convolution_profile([1e6], MoveLimits())
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2 ** 20
    with pytest.raises(InputError, match="GiB.*a box would be"):  # a box beyond any profile
        convolution_profile([1.0], MoveLimits(j_max=1e-9, k_j=1e9), 1000.0)
    with pytest.raises(InputError, match="GiB.*a box would be 1e\\+09 s long; check --suppress-hz"):
        convolution_profile([1.0], MoveLimits(), 1000.0, suppress_hz=1e-9)
    assert MAX_PROFILE_BYTES == 2 * 2 ** 30  # README: 2 GiB
    assert check_profile_size(MAX_PROFILE_BYTES // 40, 1) is None


@pytest.mark.parametrize("rate", [1000.0, 1e5, 49.0, 3000.0])
def test_times_are_sample_counts_over_the_rate(rate):
    """1884 samples at 1 kHz last 1.884 s, not 1.8840000000000001 (i/rate, not i·period)."""
    lim = MoveLimits(j_max=min(200.0, 20.0 * rate))
    p = convolution_profile([8.0, -3.0], lim, rate, suppress_hz=4.0 if rate > 49 else 3.5)
    n = p.n_samples
    assert np.array_equal(p.time, np.arange(n) / rate)
    assert p.duration == (n - 2) / rate
    assert p.cable_durations().tolist() == [(n - 2) / rate] * 2
    move = plan_convolution([8.0], lim, rate)
    assert move.sampled.duration == (move.sampled.n_samples - 2) / rate
    assert p.summary()["duration_s"] == (n - 2) / rate


def test_peaks_of_a_resting_cable_are_zero_not_nan():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plan = time_optimal_plans([0.0, 1.0], MoveLimits())
        (acc_I, acc_II), (jerk_I, jerk_II) = plan.peak_acceleration(), plan.peak_jerk()
    assert [acc_I[0], acc_II[0], jerk_I[0], jerk_II[0]] == [0.0] * 4
    assert acc_I[1] == pytest.approx(20.0, rel=1e-12)  # medium case: it reaches a_max
