"""The planners we compare against: ruckig and the paper's iterative Jacobian (Fig. 5a)."""

import csv
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings, strategies as st
from strategies import displacement

from cdmtool.cli.main import cli
from cdmtool.errors import InputError
from cdmtool.planning.baselines import (
    JacobianSettings,
    jacobian_profile,
    ruckig_profile,
    ruckig_trajectory,
)
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.methods import METHODS, MoveRequest, plan_with_comparison, profile_by_method


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def jacobian_recursion(d, limits, rate_hz, settings):
    """The method as the paper states it, one sample at a time: the reference for the
    vectorized closed form. Returns the positions and velocities of the moving samples."""
    period = 1.0 / rate_hz
    x = np.zeros(d.size)
    positions, velocities = [x], [np.zeros(d.size)]
    while True:
        error = d - x
        active = np.abs(error) >= settings.tolerance
        if not active.any():
            return np.array(positions), np.array(velocities)
        v = np.where(active, np.clip(settings.gain * error, -limits.v_max, limits.v_max), 0.0)
        x = x + v * period
        positions.append(x)
        velocities.append(v)


# --- the sample semantics every method shares (README, "Sampled profiles") ---

@settings(max_examples=30, deadline=None)
@given(method=st.sampled_from(METHODS),
       d=st.lists(displacement(40.0), min_size=1, max_size=4),
       k_a=st.sampled_from([1.0, 0.5, 2.0]),
       rate=st.sampled_from([500.0, 1000.0]),
       sync=st.sampled_from(["phase", "time", "none"]))
def test_every_method_samples_mean_velocities_with_the_same_columns(method, d, k_a, rate, sync):
    """Sample i holds the mean velocity over ((i−1)·t_s, i·t_s]: the position is its running
    sum, acceleration and jerk are backward differences, the profile starts and ends at rest
    and reaches D."""
    p = profile_by_method(method, MoveRequest(d, MoveLimits(k_a=k_a), rate, sync))
    t_s = 1.0 / rate
    scale = max(1.0, np.abs(d).max())
    np.testing.assert_allclose(p.position, np.cumsum(p.velocity, axis=0) * t_s,
                               rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(p.acceleration, np.diff(p.velocity, axis=0, prepend=0.0) / t_s,
                               rtol=0, atol=1e-12 * scale / t_s)
    np.testing.assert_allclose(p.jerk, np.diff(p.acceleration, axis=0, prepend=0.0) / t_s,
                               rtol=0, atol=1e-12 * scale / t_s ** 2)
    for row in (0, -1):
        assert not p.velocity[row].any() and not p.acceleration[row].any()
        assert not p.jerk[row].any()
    assert not p.position[0].any()
    tolerance = JacobianSettings().tolerance if method == "jacobian" else 1e-12 * scale
    assert np.all(np.abs(p.position[-1] - p.displacement) < tolerance)


@pytest.mark.parametrize("sync", ["phase", "time", "none"])
def test_ruckig_positions_are_its_exact_positions_at_the_sample_instants(sync):
    lim = MoveLimits(k_a=1.5)
    d = np.array([6.0, -2.0, 0.5])
    p = ruckig_profile(d, lim, 1000.0, sync)
    trajectory = ruckig_trajectory(d, lim, sync, 0.001)
    for i in range(0, p.n_samples, 97):
        t = i * 0.001
        exact = trajectory.at_time(t)[0] if t < trajectory.duration else d
        np.testing.assert_allclose(p.position[i], exact, rtol=0, atol=1e-12)
    # the mean velocity over a sample, not the instant value at its end
    i = 150
    mean = (np.array(trajectory.at_time(i * 1e-3)[0])
            - np.array(trajectory.at_time((i - 1) * 1e-3)[0])) / 1e-3
    np.testing.assert_allclose(p.velocity[i], mean, rtol=0, atol=1e-9)


# --- the Jacobian baseline ---

@settings(max_examples=60, deadline=None)
@given(d=st.lists(displacement(30.0), min_size=1, max_size=3),
       gain=st.sampled_from([0.5, 2.0, 3.0, 7.5, 1000.0]),
       tolerance=st.sampled_from([1e-4, 1e-3, 0.05]),
       v_max=st.sampled_from([1.0, 6.0, 20.0]))
def test_jacobian_closed_form_equals_the_sample_by_sample_recursion(d, gain, tolerance, v_max):
    """Constant velocity while clipped, then geometric decay (1 − g·t_s)^k: the same samples
    as the paper's recursion x_{k+1} = x_k + clip(g·(D − x_k), ±v)·t_s."""
    d = np.array(d)
    lim = MoveLimits(v_max=v_max)
    jac = JacobianSettings(gain=gain, tolerance=tolerance)
    position, velocity = jacobian_recursion(d, lim, 1000.0, jac)
    p = jacobian_profile(d, lim, 1000.0, jac)
    n = velocity.shape[0]
    assert p.n_samples == n + 3  # to rest: zero velocity, then acceleration, then jerk
    np.testing.assert_allclose(p.velocity[:n], velocity, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.position[:n], position, rtol=1e-12, atol=1e-12)
    assert not p.velocity[n:].any()
    assert np.all(p.position[n:] == p.position[n - 1])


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


@pytest.mark.parametrize("max_duration,converges", [(5.0, False), (6.0, True)])
def test_jacobian_gives_up_when_it_cannot_converge_in_time(max_duration, converges):
    # 15 mm at 10 Hz: 2 s at 6 mm/s, then geometric decay from 3 mm to 1 µm: 5.6 s in all
    lim, d = MoveLimits(), [15.0]
    jac = JacobianSettings(max_duration=max_duration)
    steps = jacobian_recursion(np.array(d), lim, 10.0, jac)[1].shape[0] - 1
    assert 50 < steps <= 60
    if converges:
        assert jacobian_profile(d, lim, 10.0, jac).n_samples == steps + 4
    else:
        with pytest.raises(InputError, match="did not converge within 5 s"):
            jacobian_profile(d, lim, 10.0, jac)


def test_jacobian_gives_up_at_once_on_a_move_far_beyond_its_time():
    """No sample arrays are built for a move it cannot finish (10¹² mm), nor for a gain too
    small for the error ever to decay."""
    with pytest.raises(InputError, match="converge"):
        jacobian_profile([1e12], MoveLimits(), 1000.0)
    with pytest.raises(InputError, match="converge"):
        jacobian_profile([1.0], MoveLimits(), 1000.0, JacobianSettings(gain=1e-300))


def test_jacobian_refuses_a_profile_too_large_to_hold_before_building_it():
    """Given all the time in the world, a 10⁹ mm move would need 1.7·10¹¹ samples."""
    jac = JacobianSettings(max_duration=1e12)
    with pytest.raises(InputError, match=r"^the profile would have 166,666,6\d\d,\d\d\d samples "
                                         r"for 2 cables, about .* of arrays"):
        jacobian_profile([1e9, 1.0], MoveLimits(), 1000.0, jac)


# --- ruckig ---

@pytest.mark.parametrize("sync", ["phase", "time", "none"])
def test_ruckig_profile_is_sampled_from_its_discrete_trajectory(sync):
    lim = MoveLimits(k_a=1.5)
    d = np.array([6.0, -2.0, 0.5])
    p = ruckig_profile(d, lim, 1000.0, sync)
    discrete = ruckig_trajectory(d, lim, sync, 0.001).duration
    assert p.details["discrete_duration_s"] == pytest.approx(discrete)
    # a whole number of samples; the last one in motion ends at the trajectory's end, and
    # its acceleration and jerk (backward differences) return to zero two samples later
    moving = np.nonzero(p.velocity.any(axis=1))[0].max()
    assert moving * 0.001 == pytest.approx(np.ceil(discrete / 0.001 - 1e-9) * 0.001, abs=1e-9)
    assert p.duration == pytest.approx((moving + 2) * 0.001, abs=1e-9)
    assert p.continuous_duration == pytest.approx(ruckig_trajectory(d, lim, sync).duration)
    assert np.abs(p.velocity).max() <= lim.v_max * (1 + 1e-9)
    assert np.abs(p.acceleration).max() <= lim.a_max * (1 + 1e-9)
    assert np.abs(p.jerk).max() <= lim.j_max * (1 + 1e-6)


@pytest.mark.parametrize("k_a", [2.0, 0.5])
def test_ruckig_decelerates_within_amax_over_ka(k_a):
    """The deceleration side (acceleration against the move's direction) is held to
    a_max/K_a, the acceleration side to a_max, and ruckig uses both."""
    lim = MoveLimits(j_max=2000.0, k_a=k_a)
    d = np.array([6.0, -4.0, 1.0])
    p = ruckig_profile(d, lim, 1000.0, "none")
    along = p.acceleration * np.sign(d)
    assert along.max() <= lim.a_max * (1 + 1e-9)
    assert -along.min() <= lim.a_dec * (1 + 1e-9)
    assert along.max() > 0.99 * lim.a_max and -along.min() > 0.99 * lim.a_dec


def test_ruckig_cannot_take_a_deceleration_jerk_and_says_so():
    """K_j = 2: ruckig decelerates with j_max, twice j_max/K_j; the note says so."""
    lim = MoveLimits(k_j=2.0)
    p = ruckig_profile([5.0], lim)
    assert "K_j is ignored" in p.details["notes"][0]
    deceleration_side = p.jerk[np.argmax(p.velocity[:, 0]):, 0]
    assert np.abs(deceleration_side).max() > 1.5 * lim.j_dec
    assert np.abs(p.jerk).max() <= lim.j_max * (1 + 1e-6)
    assert "notes" not in ruckig_profile([5.0], MoveLimits(k_a=2.0)).details


def test_ruckig_failing_on_a_move_is_an_input_error_not_a_traceback():
    with pytest.raises(InputError, match=r"^ruckig could not plan this move \(error in step 1"):
        ruckig_profile([1e9], MoveLimits())


# --- comparisons ---

def test_compared_methods_do_not_get_vibration_suppression():
    req = MoveRequest([5.0, 1.0], MoveLimits(), suppress_hz=4.0)
    main, others = plan_with_comparison("convolution", ("ruckig", "jacobian"), req)
    assert "suppression" in main.details
    assert set(others) == {"ruckig", "jacobian"}
    assert all("suppression" not in p.details for p in others.values())
    with pytest.raises(InputError, match="convolution planner only"):
        plan_with_comparison("ruckig", (), req)


def test_a_compared_method_that_fails_is_reported_and_the_main_result_kept():
    req = MoveRequest([20.0], MoveLimits(), jacobian=JacobianSettings(max_duration=1.0))
    main, others = plan_with_comparison("convolution", ("jacobian", "ruckig"), req)
    assert main.method == "convolution"
    assert list(others) == ["ruckig"]  # the planned profiles only
    assert list(others.outcomes) == ["jacobian", "ruckig"]  # in the order asked
    assert "did not converge" in others.failures["jacobian"]
    # the main method failing is still an error
    with pytest.raises(InputError, match="did not converge"):
        plan_with_comparison("jacobian", ("convolution",), req)


#: the Jacobian baseline given 1 s: a 20 mm move needs 2.8 s at 6 mm/s and 4 s of decay
SHORT_JACOBIAN = "[planner.jacobian]\nmax_duration = 1.0\n"
#: its message, the setting spelt as the config file does
NOT_CONVERGED = (r"the jacobian baseline did not converge within 1 s "
                 r"\(raise planner\.jacobian\.max_duration or the gain\)")


@pytest.fixture
def short_jacobian(tmp_path):
    config = tmp_path / "lab.toml"
    config.write_text(SHORT_JACOBIAN)
    return config


def test_plan_move_reports_a_jacobian_that_does_not_converge_and_keeps_the_result(
        tmp_path, short_jacobian):
    out = tmp_path / "move.csv"
    r = run("--config", short_jacobian, "plan", "move", "-d", "20", "--compare",
            "jacobian,ruckig", "-o", out)
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0].startswith("convolution: 3.7")
    [failed] = [line for line in lines if line.startswith("jacobian: ")]
    assert re.fullmatch(f"jacobian: failed: {NOT_CONVERGED}", failed)
    assert any(line.startswith("ruckig: 3.7") for line in lines)
    assert out.exists() and out.with_suffix(".json").exists()


def test_plan_move_plots_the_methods_that_planned(tmp_path, short_jacobian):
    figure = tmp_path / "fig.png"
    r = run("--config", short_jacobian, "plan", "move", "-d", "20,-5", "--compare",
            "ruckig,jacobian", "--plot", figure)
    assert r.exit_code == 0, r.output
    assert figure.stat().st_size > 0


def test_plan_move_json_gives_the_failed_comparison_an_error_and_no_samples(short_jacobian):
    r = run("--config", short_jacobian, "plan", "move", "-d", "20", "--compare",
            "ruckig,jacobian", "--json")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["method"] == "convolution" and summary["cables"]
    assert list(summary["comparison"]) == ["ruckig", "jacobian"]
    assert summary["comparison"]["ruckig"]["cables"]
    failed = summary["comparison"]["jacobian"]
    assert set(failed) == {"method", "error"} and failed["method"] == "jacobian"
    assert re.fullmatch(NOT_CONVERGED, failed["error"])


def test_plan_move_with_a_failing_main_method_is_still_an_error(short_jacobian):
    r = run("--config", short_jacobian, "plan", "move", "-d", "20", "--method", "jacobian",
            "--compare", "convolution")
    assert r.exit_code == 3
    assert r.stdout == ""
    [line] = r.stderr.strip().splitlines()
    assert re.fullmatch(f"error: {NOT_CONVERGED}", line)


def test_batch_summary_skips_a_failed_comparison(tmp_path, short_jacobian):
    job = tmp_path / "job.toml"
    job.write_text('[[move]]\nname = "far"\ndisplacements = [20.0, -3.0]\n'
                   'compare = ["ruckig", "jacobian"]\n')
    r = run("--config", short_jacobian, "plan", "batch", job, "-o", tmp_path / "out", "--json")
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader((tmp_path / "out" / "summary.csv").open()))
    assert [(row["method"], row["cable"]) for row in rows] == [
        ("convolution", "1"), ("convolution", "2"), ("ruckig", "1"), ("ruckig", "2")]
    move = json.loads(r.stdout)["moves"][0]
    assert set(move["comparison"]["jacobian"]) == {"method", "error"}
    assert re.fullmatch(NOT_CONVERGED, move["comparison"]["jacobian"]["error"])


def test_baseline_times_are_sample_counts_over_the_rate():
    request = MoveRequest([3.0, -1.0], MoveLimits(), rate_hz=1e5)
    for method in ("ruckig", "jacobian"):
        p = profile_by_method(method, request)
        assert p.rate_hz == 1e5
        assert p.time[7] == 7 / 1e5  # not 7 · (1/1e5), which prints 7.000000000000001e-05
        assert p.duration == round(p.duration * 1e5) / 1e5
