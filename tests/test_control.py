"""The impedance controller's pieces against scipy and hand-worked cases (Eqs. 29–37)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy import signal

from cdmtool.control.impedance import (
    AdmittanceFilter,
    TensionFilter,
    admittance_coefficients,
    check_stability,
)
from cdmtool.control.velocity import DriveFeedForward, VelocityLoop, quantize_current
from cdmtool.errors import InputError

T = 0.001

positive = st.floats(1e-4, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(m=positive, b=positive, k=positive, period=st.sampled_from([1e-4, 1e-3, 2e-3, 0.01]))
def test_coefficients_are_scipys_bilinear_transform(m, b, k, period):
    c = admittance_coefficients(m, b, k, period)
    num, den, _ = signal.cont2discrete(([1.0], [m, b, k]), period, method="bilinear")
    num = np.ravel(num) / den[0]
    den = np.asarray(den) / den[0]
    np.testing.assert_allclose([c.b0[0], c.b1[0], c.b2[0]], num, rtol=0, atol=1e-12)
    np.testing.assert_allclose([c.a1[0], c.a2[0]], den[1:], rtol=0, atol=1e-12)


def test_coefficients_are_the_papers_w1_w2_w3():
    m, b, k = 2e-3, 0.1, 15.0
    c = admittance_coefficients(m, b, k, T)
    w1, w2, w3 = 4 * m + 2 * b * T + k * T * T, 2 * k * T * T - 8 * m, k * T * T + 4 * m - 2 * b * T
    assert c.b0[0] == pytest.approx(T * T / w1, rel=1e-15)
    assert c.a1[0] == pytest.approx(w2 / w1, rel=1e-15)
    assert c.a2[0] == pytest.approx(w3 / w1, rel=1e-15)


def _run(f: AdmittanceFilter, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e, r = [], []
    for x in inputs:
        a, b = f.update(x)
        e.append(a.copy())
        r.append(b.copy())
    return np.array(e), np.array(r)


def test_filter_equals_lfilter_and_its_rate_is_the_bilinear_derivative():
    m = np.array([2e-3, 5e-3, 1e-2])
    b = np.array([0.1, 0.3, 0.05])
    k = np.array([15.0, 12.0, 20.0])
    c = admittance_coefficients(m, b, k, T)
    rng = np.random.default_rng(3)
    df = rng.normal(size=(500, 3))
    e, rate = _run(AdmittanceFilter(c), df)
    for j in range(3):
        num, den, _ = signal.cont2discrete(([1.0], [m[j], b[j], k[j]]), T, method="bilinear")
        np.testing.assert_allclose(e[:, j], signal.lfilter(np.ravel(num), den, df[:, j]),
                                   rtol=1e-9, atol=1e-15)
        # s·H(s) through the same transform
        num, den, _ = signal.cont2discrete(([1.0, 0.0], [m[j], b[j], k[j]]), T,
                                           method="bilinear")
        np.testing.assert_allclose(rate[:, j], signal.lfilter(np.ravel(num), den, df[:, j]),
                                   rtol=1e-9, atol=1e-12)
    # ė is the trapezoidal derivative of e: ė(n) + ė(n−1) = (2/T)(e(n) − e(n−1))
    np.testing.assert_allclose(rate[1:] + rate[:-1], 2 / T * np.diff(e, axis=0), rtol=1e-6,
                               atol=1e-9)


def test_a_step_of_tension_error_settles_at_one_over_k_d():
    k = np.array([15.0, 30.0])
    f = AdmittanceFilter(admittance_coefficients([2e-3, 2e-3], [0.2, 0.2], k, T))
    e, rate = _run(f, np.ones((5000, 2)))
    np.testing.assert_allclose(e[-1], 1.0 / k, rtol=1e-9)
    np.testing.assert_allclose(rate[-1], 0.0, atol=1e-9)


def test_update_allocates_nothing():
    f = AdmittanceFilter(admittance_coefficients(np.full(12, 2e-3), np.full(12, 0.1),
                                                 np.full(12, 15.0), T))
    loop = VelocityLoop(12, T, 5.0, 1.0, 20.0, 10.0,
                        DriveFeedForward(np.ones(12), 1.0, 0.18, 0.034))
    df, x = np.ones(12), np.zeros(12)
    for _ in range(10):
        f.update(df)
        loop.update(x, x, x, x, df)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(2000):
        e, r = f.update(df)
        loop.update(e, r, x, x, df)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096


def test_unstable_impedance_is_refused_naming_the_cable_and_its_stiffness():
    k = np.array([13.6, 12.1])
    check_stability([1e-3, 1e-3], [0.1, 0.1], [14.0, 13.0], k)
    with pytest.raises(InputError, match=r"cable 02: K_d = 12 N/mm must exceed .* k = EA/ℓ = 12\.1"):
        check_stability([1e-3, 1e-3], [0.1, 0.1], [14.0, 12.0], k)
    with pytest.raises(InputError, match="cable 01: the impedance needs M_d > 0 and B_d > 0"):
        check_stability([1e-3, 1e-3], [0.0, 0.1], [14.0, 13.0], k)
    with pytest.raises(InputError, match="M_d of cable 02 must be finite"):
        check_stability([1e-3, np.nan], [0.1, 0.1], [14.0, 13.0], k)


def test_tension_filter_is_first_order_with_unit_gain():
    f = TensionFilter(0.01, T, 2)
    out = [f.update(np.array([20.0, 20.0])).copy()]
    out += [f.update(np.array([21.0, 25.0])).copy() for _ in range(200)]
    np.testing.assert_allclose(out[0], 20.0)
    np.testing.assert_allclose(out[-1], [21.0, 25.0], rtol=1e-6)
    # a first-order step response, lagging half a sample (the transform interpolates the input
    # linearly between samples)
    np.testing.assert_allclose(out[10][1], 20.0 + 5.0 * (1 - np.exp(-9.5 / 10)), rtol=1e-4)
    passthrough = TensionFilter(0.0, T, 1)
    passthrough.update(np.array([1.0]))
    assert passthrough.update(np.array([7.0]))[0] == pytest.approx(7.0)


def test_c610_current_encoding_matches_the_protocol_example():
    counts = quantize_current(np.array([1.0, -1.0, 10.0, -10.0, 12.0, 0.0004, -0.0006]))
    assert counts.dtype == np.int16
    assert counts.astype(">i2")[:4].tobytes().hex().upper() == "03E8FC182710D8F0"
    assert counts[4:].tolist() == [10000, 0, -1]


def test_velocity_loop_clamps_and_does_not_wind_up():
    ff = DriveFeedForward(np.ones(1), 1.0, 0.18, 0.034)
    loop = VelocityLoop(1, T, 5.0, 2.0, 50.0, 10.0, ff)
    zero = np.zeros(1)
    # a stalled motor asked for 6 mm/s: the output saturates, the integral stops growing
    for _ in range(3000):
        i = loop.update(zero, np.array([6.0]), zero, zero, zero)
    assert i[0] == 10.0 and loop.saturated[0]
    held = loop.integral[0]
    for _ in range(1000):
        loop.update(zero, np.array([6.0]), zero, zero, zero)
    assert loop.integral[0] == held
    # once the motor catches up, the output leaves the limit at once (no stored wind-up)
    i = loop.update(zero, np.array([6.0]), zero, np.array([6.0]), zero)
    assert abs(i[0]) < 10.0


@settings(max_examples=100, deadline=None)
@given(ticks=st.lists(st.tuples(st.floats(-5, 5), st.floats(-20, 20), st.floats(-5, 5),
                                st.floats(-20, 20), st.floats(0, 60), st.booleans()),
                      min_size=1, max_size=40))
def test_a_tick_without_new_feedback_holds_the_feedback_part_and_leaves_no_trace(ticks):
    """A tick whose X and v are not new readings (``measured`` False) commands the
    feed-forward of its own command plus the feedback part k_p·e_v + ∫ of the last measured
    tick, and leaves the loop's state as if it had not happened: the loop then goes on exactly
    as one that saw only the measured ticks (a stale reading is not an error to integrate
    again: frames held up for 10 ms wound the current up to its 10 A limit)."""
    ff = DriveFeedForward(np.ones(1), 1.0, 0.18, 0.034)
    loop, measured_only = (VelocityLoop(1, T, 20.0, 10.0, 200.0, 10.0, ff) for _ in range(2))
    for x_c, v_c, x, v, tension, measured in ticks:
        args = [np.array([a]) for a in (x_c, v_c, x, v, tension)]
        held = loop.feedback.copy()
        i = loop.update(*args, measured=np.array([measured]))[0]
        if measured:
            assert i == measured_only.update(*args)[0]
        else:
            feed = ff.current(args[1], args[4], np.zeros(1))[0]
            assert i == min(max(feed + held[0], -10.0), 10.0)
        assert loop.integral[0] == measured_only.integral[0]
        assert loop.feedback[0] == measured_only.feedback[0]
    assert loop.unmeasured[0] == sum(not measured for *_, measured in ticks)   # counted


def test_feed_forward_is_the_drive_model():
    ff = DriveFeedForward(np.array([1.0, -1.0]), 1.0, 0.18, 0.034)
    out = ff.current(np.array([6.0, 6.0]), np.array([20.0, 20.0]), np.zeros(2))
    # b·ω/K_t + T·l_s/(2π)/K_t with ω = v·2π/l_s
    expected = 0.034 * 6.0 * 2 * np.pi / 0.18 + 20.0 * 1e-3 / (2 * np.pi) / 0.18
    np.testing.assert_allclose(out, [expected, -expected], rtol=1e-12)


# -- the controller of the 12 cables ------------------------------------------------------------

from cdmtool.control.controller import ImpedanceController
from cdmtool.control.design import impedance_design
from cdmtool.control.settings import (
    PAPER_STIFFENING,
    ControlSettings,
)
from cdmtool.model.parameters import ArmParameters

ARM = ArmParameters()


def test_default_k_d_stiffens_each_default_cable_by_the_papers_factor():
    k = ARM.arrays.cable_stiffness
    np.testing.assert_allclose(np.repeat((13.6212, 12.1276, 10.9292, 9.9464), 3), k, rtol=1e-5)
    k_d = impedance_design(ControlSettings(), ARM).stiffness
    # quasi-static stiffening of a position-controlled cable: 1/(1 − k/K_d)
    np.testing.assert_allclose(1.0 / (1.0 - k / k_d), PAPER_STIFFENING, rtol=1e-3)


def test_controller_offsets_the_command_by_the_settled_compensation():
    ctl = ImpedanceController(ControlSettings(tension_filter_s=0.0), ARM)
    zeros = np.zeros(12)
    desired = np.full(12, 20.0)
    tension = desired + np.linspace(-1.0, 1.0, 12)
    for _ in range(20000):  # B_d/K_d ≈ 0.5 s: 20 s settles to 1e-6
        out = ctl.tick(zeros, zeros, zeros, zeros, tension, desired)
    np.testing.assert_allclose(out.x_command, (tension - desired) / ctl.design.stiffness,
                               rtol=1e-6)
    np.testing.assert_allclose(out.tension_error, tension - desired)
    assert out.current_counts.dtype == np.int16
    np.testing.assert_array_equal(out.current_counts, np.rint(out.current * 1000))


def test_impedance_off_tracks_the_profile_only():
    ctl = ImpedanceController(ControlSettings(impedance=False, stiffness=(1.0,) * 12), ARM)
    x_d, v_d = np.full(12, 0.5), np.full(12, 2.0)
    out = ctl.tick(x_d, v_d, np.zeros(12), np.zeros(12), np.full(12, 25.0), np.full(12, 20.0))
    np.testing.assert_array_equal(out.x_command, x_d)
    np.testing.assert_array_equal(out.v_command, v_d)
    assert not out.compensation.any()
    assert (np.abs(out.current) <= 10.0).all()


def test_an_unstable_k_d_is_refused_when_impedance_is_on():
    with pytest.raises(InputError, match=r"cable 01: K_d = 10 N/mm must exceed .* 13\.62"):
        ImpedanceController(ControlSettings(stiffness=(10.0,) * 12), ARM)


def test_a_controller_tick_allocates_nothing():
    ctl = ImpedanceController(ControlSettings(), ARM)
    a, t = np.ones(12), np.full(12, 20.0)
    for _ in range(10):
        ctl.tick(a, a, a, a, t, t)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(2000):
        ctl.tick(a, a, a, a, t + 0.5, t)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    # t + 0.5 above allocates one array per tick in the test itself, freed again
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096
