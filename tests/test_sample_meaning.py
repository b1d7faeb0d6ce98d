"""Issue 15 §3: one meaning of a sample. Sample n of a profile holds over [nT, (n+1)T) from
the move's start — its velocity over that period, its position where the period ends — in the
planner, `sim run`, `stream` and the analysis alike; a motor that follows it exactly is
reported with zero error."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from test_analyze_logs import N_CABLES, PERIOD, invoke, known_profile

from cdmtool.analysis.tracking import MOVING_PHASES
from cdmtool.analysis.velocity import desired_at
from cdmtool.config import Config, to_toml
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter

DISPLACEMENTS = np.array([3.0, -1.2, 0.5, 2.0, 0.0, -0.8, 1.1, 0.3, -2.5, 0.9, -0.4, 1.6])


def _motor_following(profile, instants: np.ndarray, lead: int = 0) -> np.ndarray:
    """The velocity at ``instants`` (s from the move's start) of a motor that holds sample n
    over [nT, (n+1)T) (``lead`` 1: the planner's former meaning, ((n−1)T, nT])."""
    k = np.floor(instants / profile.period + 1e-9).astype(int) + lead
    return profile.velocity[np.clip(k, 0, profile.n_samples - 1)]


def _run_log(path, profile, time, v, start):
    """A run log of ticks at ``time`` measuring ``v``, desired = the sample in force."""
    from test_analyze_logs import profile_csv

    csv = profile_csv(profile)
    v_d = desired_at(time, start, profile.period, profile.velocity)
    metadata = {"config": to_toml(Config()), "tick_period_s": repr(PERIOD),
                "move_start_s": repr(start), "impedance": "false"}
    with RunLogWriter(path, N_CABLES, metadata=metadata,
                      attachments=(("profile.csv", "text/csv", csv),)) as log:
        x = np.zeros(N_CABLES)
        for k in range(time.size):
            row = {name: np.zeros(N_CABLES) for name in TICK_CABLE_FIELDS}
            row["v_desired_mm_s"] = v_d[k]
            row["v_command_mm_s"] = v_d[k]
            row["v_mm_s"] = v[k]
            if k:
                x = x + v[k] * (time[k] - time[k - 1])
            row["x_mm"] = x
            log.tick(float(time[k]), row)
    return path


@settings(max_examples=5, deadline=None)
@given(st.floats(0.0, 0.999), st.integers(0, 2**31))
def test_a_motor_that_follows_the_meaning_is_reported_with_zero_error(tmp_path_factory, phase,
                                                                      seed):
    """Measured at any instant of each period (ticks at nT + a random phase in [0, T)),
    a motor that holds sample n over [nT, (n+1)T) is 0 off in every phase; one that holds it
    over ((n−1)T, nT] is not (a·T: 0.02 mm/s where the acceleration is 20 mm/s²)."""
    profile = known_profile(DISPLACEMENTS)
    start = 0.2
    rng = np.random.default_rng(seed)
    n = profile.n_samples + 400
    time = np.arange(n) * PERIOD + PERIOD * np.minimum(
        phase + 0.3 * rng.random(n), 0.999)
    folder = tmp_path_factory.mktemp("meaning")
    exact = _run_log(folder / "exact.mcap", profile, time,
                     _motor_following(profile, time - start), start)
    out = json.loads(invoke("analyze", "velocity", exact, "--json").stdout)
    for cable in out["cables"]:
        for p in MOVING_PHASES:
            if cable[p]["samples"]:
                assert cable[p]["min_mm_s"] == 0.0 and cable[p]["max_mm_s"] == 0.0, cable
    ahead = _run_log(folder / "ahead.mcap", profile, time,
                     _motor_following(profile, time - start, lead=1), start)
    off = json.loads(invoke("analyze", "velocity", ahead, "--json").stdout)
    worst = max(c["acceleration"]["max_mm_s"] or 0.0 for c in off["cables"])
    assert worst == pytest.approx(profile.acceleration.max() * PERIOD, rel=1e-6)


def test_the_controller_is_told_each_sample_at_its_tick(tmp_path):
    """`sim run` ticks the move's sample n at nT with v_d = its velocity and X_d = its
    position, where its period ends (the position to reach by the next tick): the run log's
    desired columns are those, from the move's start."""
    from cdmtool.planning.convolution import convolution_profile
    from cdmtool.runlog.reader import read_run_log, tick_column

    profile_path = tmp_path / "move.csv"
    assert invoke("plan", "move", "-d", "1.5,-0.7,0.4", "-o", profile_path).exit_code == 0
    log = tmp_path / "run.mcap"
    ran = invoke("sim", "run", profile_path, "-o", log, "--no-impedance", "--json")
    assert ran.exit_code == 0, ran.output
    run = read_run_log(log)
    start = float(run.metadata["move_start_s"])
    profile = convolution_profile(np.array([1.5, -0.7, 0.4]), Config().planner.limits, 1000.0,
                                  "phase", None)
    time = run.ticks["time_s"].to_numpy()
    k = np.flatnonzero(np.isclose(time, start))[0]
    segment = slice(k, k + profile.n_samples)
    np.testing.assert_allclose(time[segment] - start, profile.time, atol=1e-9)
    for c in range(3):
        x_d = run.ticks[tick_column(c + 1, "x_desired_mm")].to_numpy()
        v_d = run.ticks[tick_column(c + 1, "v_desired_mm_s")].to_numpy()
        np.testing.assert_allclose(v_d[segment], profile.velocity[:, c], atol=1e-12)
        np.testing.assert_allclose(x_d[segment] - x_d[0], profile.position[:, c], atol=1e-9)
        # the position where sample n's period ends is the running sum through sample n
        np.testing.assert_allclose(profile.position[:, c],
                                   np.cumsum(profile.velocity[:, c]) * profile.period,
                                   atol=1e-9)
