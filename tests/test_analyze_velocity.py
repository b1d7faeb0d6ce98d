"""`cdmtool analyze velocity` on run logs built from known signals (the bands known in
advance), against `sim run --json`, and the phases word for word as issue 9 defines them."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from test_analyze_logs import (
    DISPLACEMENTS,
    N_CABLES,
    PRE,
    cable_errors,
    error_line,
    invoke,
    known_profile,
    write_known_log,
)

from cdmtool.analysis.tracking import (
    ACCELERATION,
    CONSTANT,
    DECELERATION,
    REST,
    ZERO_TOLERANCE,
    motion_phases,
)
from cdmtool.analysis.velocity import desired_at, frame_gaps, velocity_from_positions
from cdmtool.planning.limits import MoveLimits

PHASE_NAMES = ("acceleration", "constant", "deceleration")
LIMITS = MoveLimits()


@pytest.fixture(scope="module")
def known_log(tmp_path_factory):
    return write_known_log(tmp_path_factory.mktemp("known") / "run.mcap")


def _json(result) -> dict:
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_the_bands_of_a_known_log_are_its_known_errors(known_log):
    out = _json(invoke("analyze", "velocity", known_log, "--json"))
    assert set(out) >= {"cables", "modules", "lost_frames", "source"}
    profile = known_profile()
    error = cable_errors()
    for c, entry in enumerate(out["cables"]):
        assert entry["cable"] == c + 1
        v = profile.velocity[:, c]
        moving = int(np.count_nonzero(np.abs(v) > ZERO_TOLERANCE * LIMITS.v_max))
        assert sum(entry[p]["samples"] for p in PHASE_NAMES) == moving
        for p in PHASE_NAMES:
            s = entry[p]
            assert set(s) >= {"min_mm_s", "max_mm_s", "rms_mm_s", "samples"}
            if s["samples"]:
                assert s["min_mm_s"] == pytest.approx(error[c], abs=1e-12)
                assert s["max_mm_s"] == pytest.approx(error[c], abs=1e-12)
                assert s["rms_mm_s"] == pytest.approx(abs(error[c]), abs=1e-12)
            else:
                assert s["min_mm_s"] is None and s["rms_mm_s"] is None
        # a long move cruises: acceleration until its first sample with a = 0
        if abs(DISPLACEMENTS[c]) >= 5.0:
            flat = np.flatnonzero((np.abs(profile.acceleration[:, c]) < 1e-9) & (np.abs(v) > 0))
            first = np.flatnonzero(np.abs(v) > 0)[0]
            assert entry["acceleration"]["samples"] == flat[0] - first
            assert entry["acceleration"]["start_s"] == pytest.approx((PRE + first) * 1e-3)
    assert out["cables"][6]["acceleration"]["samples"] == 0  # cable 07 does not move
    for m, module in enumerate(out["modules"]):
        assert module["module"] == m + 1 and module["cables"] == [3 * m + 1, 3 * m + 2, 3 * m + 3]
        for p in PHASE_NAMES:
            members = [error[c] for c in range(3 * m, 3 * m + 3)
                       if out["cables"][c][p]["samples"]]
            if members:
                assert module[p]["min_mm_s"] == pytest.approx(min(members), abs=1e-12)
                assert module[p]["max_mm_s"] == pytest.approx(max(members), abs=1e-12)
    # a simulated run's log: no CAN frames to count, and its ticks all on time
    assert out["lost_frames"] is None and out["late_frames"] is None
    assert all(c["lost_frames"] is None for c in out["cables"])
    assert (out["skipped_ticks"], out["late_ticks"]) == (0, 0) and out["ticks"] > 1000
    assert out["source"] == f"run log: {known_log}"
    # the positions agree with the velocities: the check of Eq. 36 finds nothing
    assert all(c["angle_check_rms_mm_s"] < 1e-9 for c in out["cables"])


def test_skipped_and_late_ticks_are_counted(tmp_path):
    """A run log's gaps between ticks are skipped ticks (not lost frames: those are of the
    CAN frames, which a simulated run has none of); a tick started over half a period late
    is late, one 0.5 ms late or less is not (docs/analysis.md's counts)."""
    path = write_known_log(tmp_path / "gaps.mcap", drop=[50, 51, 52, 900], late=[10, 20, 30])
    out = _json(invoke("analyze", "velocity", path, "--json"))
    assert (out["skipped_ticks"], out["late_ticks"]) == (4, 3)
    whole = _json(invoke("analyze", "velocity", write_known_log(tmp_path / "whole.mcap"),
                         "--json"))
    assert out["ticks"] == whole["ticks"] - 4 and out["lost_frames"] is None
    text = invoke("analyze", "velocity", path).stdout
    assert f"{out['ticks']:,} ticks over " in text and ": 4 skipped, 3 late; no CAN frames" in text


def test_a_late_tick_is_one_over_half_a_period_late():
    from cdmtool.analysis.velocity import is_late_tick, late_ticks, skipped_ticks

    assert is_late_tick([0.0, 499.9, 500.0, 500.1, 3000.0], 1e-3).tolist() == \
        [False, False, False, True, True]
    assert late_ticks([600.0, 1200.0], 2e-3) == 1   # half of a 2 ms period is 1 ms
    assert skipped_ticks([0.0, 1e-3, 4e-3, 5e-3, 6.4e-3], 1e-3) == 2   # 3 T: 2; 1.4 T: none


def test_thresholds_give_exit_1_when_a_band_is_exceeded(known_log):
    worst = float(np.abs(cable_errors()).max())
    result = invoke("analyze", "velocity", known_log, "--max-error-accel", worst / 2, "--json")
    assert result.exit_code == 1
    out = json.loads(result.stdout)
    assert out["exceeded"] and all("acceleration" in line or "deceleration" in line
                                   for line in out["exceeded"])
    assert out["thresholds_mm_s"] == {"acceleration": worst / 2, "deceleration": worst / 2}
    assert "exit 1" in result.stderr
    ok = invoke("analyze", "velocity", known_log, "--max-error-accel", worst * 1.01,
                "--max-error-constant", worst * 1.01)
    assert ok.exit_code == 0, ok.output
    const = invoke("analyze", "velocity", known_log, "--max-error-constant", 0.001, "--json")
    assert const.exit_code == 1
    assert all(" constant:" in line for line in json.loads(const.stdout)["exceeded"])


def test_the_table_prints_every_cable_and_module(known_log):
    result = invoke("analyze", "velocity", known_log)
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0].startswith("tracking error v − v_c [mm/s] per phase")
    assert [line.split()[0] for line in lines[2:14]] == [f"{c:02d}" for c in range(1, 13)]
    assert "ticks over 3.101 s: 0 skipped, 0 late; no CAN frames" in result.stdout


def test_output_dir_holds_the_figure_the_tables_and_the_json(known_log, tmp_path):
    folder = tmp_path / "out"
    result = invoke("analyze", "velocity", known_log, "-o", folder, "--json")
    out = _json(result)
    assert json.loads((folder / "velocity.json").read_text()) == out
    assert (folder / "fig9.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader((folder / "velocity_cables.csv").read_text().splitlines()))
    assert [int(r["cable"]) for r in rows] == list(range(1, 13))
    assert float(rows[0]["tracking_acceleration_max_mm_s"]) == out["cables"][0]["acceleration"]["max_mm_s"]
    modules = list(csv.DictReader((folder / "velocity_modules.csv").read_text().splitlines()))
    assert modules[3]["cables"] == "10 11 12"


def test_a_log_without_its_profile_takes_the_phases_from_the_desired_velocity(tmp_path):
    with_profile = _json(invoke("analyze", "velocity", write_known_log(tmp_path / "a.mcap"),
                                "--json"))
    without = _json(invoke("analyze", "velocity",
                           write_known_log(tmp_path / "b.mcap", attach=False), "--json"))
    assert any("no profile is attached" in n for n in without["notes"])
    for a, b in zip(with_profile["cables"], without["cables"]):
        assert sum(a[p]["samples"] for p in PHASE_NAMES) == \
            sum(b[p]["samples"] for p in PHASE_NAMES)


def test_analyze_velocity_of_a_sim_run_log_agrees_with_sim_run_json(tmp_path):
    profile = tmp_path / "move.csv"
    assert invoke("plan", "move", "-d", "3,-1.5,0.8,2", "-o", profile).exit_code == 0
    log = tmp_path / "run.mcap"
    ran = invoke("sim", "run", profile, "-o", log, "--json")
    assert ran.exit_code == 0, ran.output
    sim = json.loads(ran.stdout)
    out = _json(invoke("analyze", "velocity", log, "--json"))
    for theirs, ours in zip(sim["cables"], out["cables"]):
        for p in PHASE_NAMES:
            assert ours[p] == theirs[p], (ours["cable"], p)
    for theirs, ours in zip(sim["modules"], out["modules"]):
        for p in PHASE_NAMES:
            assert ours[p] == theirs[p]
    assert out["lost_frames"] is None and out["skipped_ticks"] == 0
    assert out["duration_s"] == pytest.approx(sim["duration_s"])


# --- the pure pieces ------------------------------------------------------------------------

def test_frame_gaps_count_lost_and_late_frames():
    t = np.arange(100) * 1e-3
    assert frame_gaps(t, 1e-3) == (0, 0)
    gappy = np.delete(t, [10, 11, 50])  # 2 lost, then 1 lost
    assert frame_gaps(gappy, 1e-3) == (3, 0)
    late = t.copy()
    late[20:] += 0.3e-3  # one interval of 1.3 periods: late, none lost
    assert frame_gaps(late, 1e-3) == (0, 1)


def test_desired_at_holds_each_sample_over_its_period():
    values = np.array([[0.0], [1.0], [2.0], [0.0]])
    t = np.array([-0.5, 0.0, 0.999, 1.0, 1.5, 2.0, 3.0, 9.0])
    assert desired_at(t, 0.0, 1.0, values)[:, 0].tolist() == [0, 0, 0, 1, 1, 2, 0, 0]


def test_the_velocity_from_positions_is_their_difference():
    t = np.arange(5) * 0.01
    x = np.column_stack([2.0 * t, -t])
    assert np.allclose(velocity_from_positions(t, x), [[2.0, -1.0]] * 5)


def phases_by_the_words(v: np.ndarray, a: np.ndarray) -> list[int]:
    """Issue 9's definition read literally, one sample after another: a move starts where the
    velocity leaves zero (or changes sign) in acceleration, which lasts until the first sample
    where the acceleration is zero in a cruise (two samples or more) or until the peak
    velocity (the speed falls after it); then constant while a = 0, deceleration otherwise,
    until the velocity is zero."""
    tol_v, tol_a = ZERO_TOLERANCE * LIMITS.v_max, ZERO_TOLERANCE * LIMITS.a_max
    n = v.size
    flat = [abs(v[k]) > tol_v and abs(a[k]) <= tol_a for k in range(n)]
    cruise = [flat[k] and ((k > 0 and flat[k - 1]) or (k + 1 < n and flat[k + 1]))
              for k in range(n)]
    out, state, sign = [], REST, 0.0
    for k in range(n):
        if abs(v[k]) <= tol_v:
            state, sign = REST, 0.0
        elif np.sign(v[k]) != sign:
            state, sign = ACCELERATION, np.sign(v[k])
        elif state == ACCELERATION and (cruise[k] or (not flat[k] and a[k] * v[k] < 0)):
            state = DECELERATION
        out.append(state if state != DECELERATION or not cruise[k] else CONSTANT)
    return out


segment = st.tuples(st.sampled_from([-1.0, 0.0, 1.0]), st.integers(1, 6),
                    st.sampled_from([0.0, 0.5, -0.5]))


@settings(max_examples=200)
@given(st.lists(segment, min_size=1, max_size=12))
def test_the_phases_are_issue_9s_definition_word_for_word(segments):
    """Profiles of pieces: levels of velocity held or ramped (a zero, positive or negative),
    several moves, re-accelerations and sign changes: the vectorized phases are the literal
    reading of the definition."""
    v, a = [], []
    for level, length, slope in segments:
        for _ in range(length):
            value = level * 3.0 + (slope * (len(v) % 4) if level else 0.0)
            a.append((value - (v[-1] if v else 0.0)) / 1e-3)
            v.append(value)
    v, a = np.array(v), np.array(a)
    got = motion_phases(v[:, None], a[:, None], LIMITS)[:, 0].tolist()
    assert got == phases_by_the_words(v, a)


def test_a_move_that_speeds_up_again_is_decelerating_after_its_first_cruise():
    """The definition's consequence: one acceleration per move, at its start."""
    v = np.array([0, 1, 2, 2, 2, 3, 3, 3, 2, 1, 0], dtype=float)
    a = np.diff(v, prepend=0.0) / 1e-3
    phases = motion_phases(v[:, None], a[:, None], LIMITS)[:, 0].tolist()
    assert phases == [REST, ACCELERATION, ACCELERATION, CONSTANT, CONSTANT, DECELERATION,
                      CONSTANT, CONSTANT, DECELERATION, DECELERATION, REST]


def test_the_phases_of_a_planned_move_are_unchanged_by_the_definition():
    profile = known_profile()
    phases = motion_phases(profile.velocity, profile.acceleration, LIMITS)
    for c in range(N_CABLES):
        column = phases[:, c]
        keep = np.concatenate([[True], column[1:] != column[:-1]])
        assert column[keep].tolist() in ([REST], [REST, ACCELERATION, CONSTANT, DECELERATION,
                                                  REST], [REST, ACCELERATION, DECELERATION,
                                                          REST])


def test_a_raw_log_without_its_profile_is_refused(tmp_path):
    raw = tmp_path / "can.log"
    raw.write_text("(0.000000) can0 201#0000000000000000\n")
    result = invoke("analyze", "velocity", raw)
    assert result.exit_code == 3 and "--profile" in error_line(result)


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 40), st.lists(st.integers(0, 12), max_size=6), st.integers(0, 2**32 - 1))
def test_the_angle_check_reduced_batch_by_batch_is_that_of_the_whole_run(n, cuts, seed):
    """The check of Eq. 36 against Eq. 35 that a run log's reading reduces (its positions
    not kept) is the RMS of v − the velocity of the positions over the whole run, however
    the ticks come in batches (one tick alone: its position velocity is 0)."""
    from cdmtool.analysis.velocity import PositionVelocityCheck, velocity_from_positions

    rng = np.random.default_rng(seed)
    time = np.cumsum(rng.uniform(0.5e-3, 2e-3, n))
    x, v = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    whole = np.sqrt(np.mean((v - velocity_from_positions(time, x)) ** 2, axis=0))
    check = PositionVelocityCheck()
    assert check.rms_mm_s().size == 0
    edges = [0, *sorted(min(c, n) for c in cuts), n]
    for lo, hi in zip(edges[:-1], edges[1:]):
        check.add(time[lo:hi], x[lo:hi], v[lo:hi])
    np.testing.assert_allclose(check.rms_mm_s(), whole, rtol=1e-12)
