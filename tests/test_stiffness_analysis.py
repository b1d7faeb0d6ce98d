"""cdmtool.analysis.stiffness: stationary state, ΔD and K = F/ΔD (Eq. 38) on trajectories."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cdmtool.analysis.stiffness import (
    deflection,
    settled_from,
    stiffness_experiment,
    stiffness_n_per_m,
)
from cdmtool.errors import InputError

DT = 0.001


def _move(n_move: int, n_rest: int, lift_mm: float, sag_mm: float = 0.0) -> np.ndarray:
    """An end point that rises smoothly by lift_mm over n_move samples, then rests; the whole
    path lowered by sag_mm."""
    s = np.linspace(0.0, 1.0, n_move)
    z = np.concatenate([lift_mm * (3 * s**2 - 2 * s**3), np.full(n_rest, lift_mm)])
    p = np.zeros((z.size, 3))
    p[:, 0] = 400.0
    p[:, 2] = z - sag_mm
    return p


def test_the_paper_figures_follow_from_eq_38():
    # 16.81 mm and 1.96 mm under F = 1 N (the paper's convention) give its 59.49 and 510.20 N/m
    assert stiffness_n_per_m(1.0, 16.81) == pytest.approx(59.49, abs=0.005)
    assert stiffness_n_per_m(1.0, 1.96) == pytest.approx(510.20, abs=0.005)
    assert stiffness_n_per_m(0.981, 16.81) == pytest.approx(58.36, abs=0.005)


@pytest.mark.parametrize("moved", [0.0, -1.0])
def test_an_end_that_did_not_give_way_has_no_stiffness(moved):
    with pytest.raises(InputError, match="did not give way"):
        stiffness_n_per_m(1.0, moved)


@settings(max_examples=50, deadline=None)
@given(st.floats(1e-3, 100.0), st.floats(1e-3, 1e3))
def test_stiffness_times_deflection_is_the_force(force, moved):
    assert stiffness_n_per_m(force, moved) * moved / 1000.0 == pytest.approx(force, rel=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.integers(50, 400), st.integers(250, 400), st.floats(1.0, 50.0), st.floats(0.1, 30.0))
def test_the_stationary_state_starts_where_the_end_enters_its_final_band(n_move, n_rest, lift,
                                                                         sag):
    t = np.arange(n_move + n_rest) * DT
    p = _move(n_move, n_rest, lift, sag)
    start = settled_from(t, p)
    assert start <= n_move  # at rest from the end of the move on at the latest
    assert np.all(np.abs(p[start:, 2] - p[-1, 2]) <= 0.1)
    assert start == 0 or abs(p[start - 1, 2] - p[-1, 2]) > 0.1  # and not a sample later
    # the same path moved by a constant offset rests from the same sample
    assert settled_from(t, p + np.array([5.0, -3.0, 2.0])) == start


def test_a_small_ringing_about_the_final_pose_is_at_rest_and_its_mean_the_error():
    # the loaded arm rings at a few Hz by a few hundredths of a mm after the move
    t = np.arange(1500) * DT
    reference = _move(500, 1000, 5.0)
    loaded = _move(500, 1000, 5.0, 2.0)
    loaded[500:, 2] += 0.04 * np.sin(2 * np.pi * 2.5 * t[500:])
    result = stiffness_experiment(t, reference, loaded, 0.981)
    assert result.stationary_from_s <= 0.5
    assert result.final_error_mm == pytest.approx(2.0, abs=0.01)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.1, 30.0), st.floats(1.0, 20.0))
def test_the_final_error_is_the_sag_and_k_is_f_over_it(sag, lift):
    t = np.arange(700) * DT
    reference, loaded = _move(400, 300, lift), _move(400, 300, lift, sag)
    result = stiffness_experiment(t, reference, loaded, 0.981)
    assert result.final_error_mm == pytest.approx(sag, rel=1e-9)
    assert np.allclose(result.error_mm, sag)
    assert result.stiffness_n_m == pytest.approx(981.0 / sag, rel=1e-9)
    assert result.stationary_from_s <= 0.4


def test_deflection_is_reference_minus_loaded_and_antisymmetric():
    a, b = _move(100, 200, 5.0), _move(100, 200, 5.0, 2.0)
    assert np.allclose(deflection(a, b)[:, 2], 2.0)
    assert np.array_equal(deflection(a, b), -deflection(b, a))
    assert not deflection(a, a).any()


def test_an_arm_still_moving_at_the_end_is_refused():
    t = np.arange(300) * DT
    p = _move(300, 0, 10.0)
    with pytest.raises(InputError, match="not at rest"):
        settled_from(t, p)


def test_bad_trajectories_are_refused():
    t = np.arange(300) * DT
    p = _move(100, 200, 5.0)
    with pytest.raises(InputError, match="differ in shape"):
        deflection(p, p[:-1])
    with pytest.raises(InputError, match="shape"):
        stiffness_experiment(t, p[:, :2], p, 1.0)
    bad = p.copy()
    bad[5, 2] = np.nan
    with pytest.raises(InputError, match="sample 5"):
        stiffness_experiment(t, p, bad, 1.0)
    with pytest.raises(InputError, match="increase"):
        settled_from(t[::-1], p)
