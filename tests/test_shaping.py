"""Vibration suppression (--suppress-hz): resting cables, notches that cannot be placed, and
the synchronization of the shaped plan through the CLI."""

import json
import warnings

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings, strategies as st
from strategies import limits_and_rate

from cdmtool.cli.main import cli
from cdmtool.errors import InputError
from cdmtool.planning.convolution import convolution_profile, plan_convolution
from cdmtool.planning.limits import MoveLimits


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.mark.parametrize("d", [[0.0, 0.0], [8.0, 0.0, -3.0], [0.0]])
@pytest.mark.parametrize("sync", ["phase", "time", "none"])
def test_a_resting_cable_with_suppression_has_no_nan_and_no_warning(d, sync):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the RuntimeWarning of 0/0
        p = convolution_profile(d, MoveLimits(), 1000.0, sync, 4.0)
    for x in (p.position, p.velocity, p.acceleration, p.jerk):
        assert np.isfinite(x).all()
    rest = np.asarray(d) == 0
    assert not p.velocity[:, rest].any()
    info = p.details["suppression"]
    assert all(np.isfinite(v) for v in info.values() if isinstance(v, float))
    summary = json.dumps(p.summary())
    assert "NaN" not in summary


def test_resting_cables_through_the_cli():
    r = run("plan", "move", "-d", "0,0", "--suppress-hz", "4", "--json")
    assert r.exit_code == 0, r.output
    assert "Warning" not in r.output and "NaN" not in r.stdout
    assert json.loads(r.stdout)["suppression"]["box"] == "none"


def test_a_notch_that_cannot_be_placed_is_refused_with_the_nearest_that_can():
    """499 Hz at 1 kHz: every box's zeros miss it (or sit at Nyquist); it said 'notch 500 Hz,
    0.0 dB' and exited 0."""
    with pytest.raises(InputError, match=r"499 Hz cannot be placed.*nearest that can: 498\.37 Hz$"):
        plan_convolution([8.0], MoveLimits(), 1000.0, suppress_hz=499.0)
    r = run("plan", "move", "-d", "8", "--suppress-hz", "499")
    assert r.exit_code == 3
    assert r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1
    assert "Traceback" not in r.output


def test_the_nearest_frequencies_named_can_be_placed():
    with pytest.raises(InputError) as e:
        plan_convolution([8.0], MoveLimits(), 1000.0, suppress_hz=499.0)
    named = [float(w) for w in str(e.value).split("can: ")[1].replace(" or", "").split(" Hz")
             if w.strip()]
    for f in named:
        info = plan_convolution([8.0], MoveLimits(), 1000.0, suppress_hz=f).details["suppression"]
        assert abs(info["notch_hz"] - f) <= 0.01 * 1000.0 / 2


BOX_COUNTS = {"jerk": ("m_jI", "m_jII"), "accel": ("m_aI", "m_aII"),
              "jerk+accel": ("m_jI", "m_aII"), "accel+jerk": ("m_aI", "m_jII"),
              "extra": ("m_extra",)}


def _acceleration_response(profile, f):
    k = np.arange(profile.n_samples)
    return np.abs(np.exp(-2j * np.pi * f * profile.period * k) @ profile.acceleration).max()


@given(limits_and_rate(), st.floats(0.5, 120.0))
@settings(max_examples=200)
def test_a_placed_notch_is_near_the_request_and_a_missed_one_is_refused(lim_rate, freq):
    """Placed: a zero of the spectrum below Nyquist, within 1% of its box's zero spacing
    rate/m of the request; otherwise an InputError."""
    lim, rate = lim_rate
    if freq >= rate / 2:
        return
    try:
        shaped = convolution_profile([8.0, -3.0], lim, rate, "phase", freq)
    except InputError as e:
        assert "cannot be placed" in str(e)
        return
    info = shaped.details["suppression"]
    notch = info["notch_hz"]
    m = [shaped.cable_details[0]["box_samples"][name] for name in BOX_COUNTS[info["box"]]]
    assert notch < rate / 2
    assert abs(notch - freq) <= 0.01 * rate / min(m) * (1 + 1e-9)
    # each edge's spectrum is its boxes' (|DFT| ≤ Σ|a|) times the cancelling box's, which is
    # ≤ sin(π·0.01)/2 < 0.02 within 1% of one of its zeros
    bound = np.abs(shaped.acceleration).sum(axis=0).max()
    assert _acceleration_response(shaped, freq) <= 0.02 * bound
    if len(set(m)) == 1:  # one box length: an exact zero at the notch
        assert _acceleration_response(shaped, notch) <= 1e-9 * bound


def test_the_issue_example_through_the_cli():
    """`plan move -d 8,-3,1 --suppress-hz 4 --json`: one t0 and cruise for every cable, and a
    duration of 1.884 s, not 1.8840000000000001."""
    out = json.loads(run("plan", "move", "-d", "8,-3,1", "--suppress-hz", "4", "--json").stdout)
    times = [c["phase_times_s"] for c in out["cables"]]
    assert all(t == times[0] for t in times)
    assert times[0]["t0"] >= times[0]["t_aI"] + times[0]["t_jI"]
    assert out["duration_s"] == 1.884 and out["suppression"]["duration_cost_s"] == 0.15
    assert [c["duration_s"] for c in out["cables"]] == [1.884] * 3
    out = json.loads(run("plan", "move", "-d", "8,-3,1", "--suppress-hz", "4", "--sync", "time",
                         "--json").stdout)
    ends = [t["t0"] + t["t_aII"] + t["t_jII"] + t["extra"]
            for t in (c["phase_times_s"] for c in out["cables"])]
    assert ends == pytest.approx([out["continuous_duration_s"]] * 3, abs=1e-12)
    assert [c["duration_s"] for c in out["cables"]] == [1.884] * 3
