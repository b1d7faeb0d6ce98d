"""The planners we compare against: ruckig and the paper's iterative Jacobian (Fig. 5a)."""

import numpy as np
import pytest

from cdmtool.errors import InputError
from cdmtool.planning.baselines import (
    JacobianSettings,
    jacobian_profile,
    ruckig_profile,
    ruckig_trajectory,
)
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.methods import MoveRequest, plan_with_comparison


def test_jacobian_velocity_follows_the_remaining_error_clipped_to_vmax():
    lim = MoveLimits()
    settings = JacobianSettings(gain=3.0, tolerance=1e-3)
    d = np.array([10.0, -0.5, 2.0])
    p = jacobian_profile(d, lim, 1000.0, settings)
    x_before = np.vstack([np.zeros(3), p.position[:-1]])
    error = d - x_before
    active = np.abs(error) >= settings.tolerance
    expected = np.where(active, np.clip(settings.gain * error, -lim.v_max, lim.v_max), 0.0)
    assert np.allclose(p.velocity[1:], expected[1:], atol=1e-12)
    assert np.all(np.abs(p.position[-1] - d) < settings.tolerance)


def test_jacobian_jumps_at_the_start_where_the_convolution_is_smooth():
    lim = MoveLimits()
    d = [10.0]
    jac = jacobian_profile(d, lim, 1000.0)
    assert jac.velocity[1, 0] == lim.v_max  # full speed on the first sample
    assert jac.acceleration[1, 0] == pytest.approx(lim.v_max * 1000.0)  # a spike
    main, _ = plan_with_comparison("convolution", (), MoveRequest(d, lim))
    assert np.abs(main.acceleration).max() <= lim.a_max * (1 + 1e-9)


def test_jacobian_refuses_an_unstable_gain():
    with pytest.raises(InputError, match="gain"):
        jacobian_profile([1.0], MoveLimits(), 100.0, JacobianSettings(gain=500.0))


def test_jacobian_gives_up_when_it_cannot_converge_in_time():
    with pytest.raises(InputError, match="converge"):
        jacobian_profile([100.0], MoveLimits(), 1000.0, JacobianSettings(max_duration=1.0))


@pytest.mark.parametrize("sync", ["phase", "time", "none"])
def test_ruckig_profile_is_sampled_from_its_discrete_trajectory(sync):
    lim = MoveLimits(k_a=1.5)
    d = np.array([6.0, -2.0, 0.5])
    p = ruckig_profile(d, lim, 1000.0, sync)
    discrete = ruckig_trajectory(d, lim, sync, 0.001).duration
    assert p.details["discrete_duration_s"] == pytest.approx(discrete)
    # a whole number of samples (ruckig leaves unsynchronized DoFs continuous)
    assert p.duration == pytest.approx(np.ceil(discrete / 0.001 - 1e-9) * 0.001, abs=1e-9)
    assert p.continuous_duration == pytest.approx(ruckig_trajectory(d, lim, sync).duration)
    assert np.allclose(p.position[-1], d, atol=1e-9)
    assert np.abs(p.velocity).max() <= lim.v_max * (1 + 1e-9)
    assert np.abs(p.acceleration).max() <= lim.a_max * (1 + 1e-9)
    assert np.abs(p.jerk).max() <= lim.j_max * (1 + 1e-6)


def test_ruckig_cannot_take_a_deceleration_jerk_and_says_so():
    p = ruckig_profile([5.0], MoveLimits(k_j=2.0))
    assert "K_j is ignored" in p.details["notes"][0]


def test_compared_methods_do_not_get_vibration_suppression():
    req = MoveRequest([5.0, 1.0], MoveLimits(), suppress_hz=4.0)
    main, others = plan_with_comparison("convolution", ("ruckig", "jacobian"), req)
    assert "suppression" in main.details
    assert set(others) == {"ruckig", "jacobian"}
    assert all("suppression" not in p.details for p in others.values())
    with pytest.raises(InputError, match="convolution planner only"):
        plan_with_comparison("ruckig", (), req)
