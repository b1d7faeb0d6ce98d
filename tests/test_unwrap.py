"""Multi-turn unwrapping of the rotor angle with lost frames (DESIGN §2, Eq. 35)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from cdmtool.drives.unwrap import COUNTS_PER_TURN, RotorUnwrapper

PERIOD = 1e-3


def _rotor(seed: int, n: int, top_rpm: float) -> tuple[np.ndarray, np.ndarray]:
    """True rotor counts and rpm at 1 ms frames: smooth speed changes within the motor's
    acceleration (≤ 500 rpm per ms), up to ±top_rpm."""
    rng = np.random.default_rng(seed)
    rpm = np.empty(n)
    rpm[0] = rng.uniform(-top_rpm, top_rpm)
    for k in range(1, n):
        rpm[k] = np.clip(rpm[k - 1] + rng.uniform(-500, 500), -top_rpm, top_rpm)
    # counts advance by the trapezoid of the speeds (the rotor's acceleration is piecewise
    # constant between frames)
    steps = 0.5 * (rpm[1:] + rpm[:-1]) / 60.0 * COUNTS_PER_TURN * PERIOD
    counts = rng.uniform(0, 5e5) + np.concatenate([[0.0], np.cumsum(steps)])
    return counts, rpm


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), top=st.sampled_from([500.0, 9000.0, 18000.0, 20000.0]),
       drop=st.floats(0.0, 0.5))
def test_unwrapped_counts_survive_lost_frames_at_full_speed(seed, top, drop):
    counts, rpm = _rotor(seed, 800, top)
    rng = np.random.default_rng(seed + 1)
    kept = rng.random(counts.size) >= drop
    kept[0] = True
    # never more than 5 frames in a row lost
    for k in range(1, kept.size):
        if not kept[max(0, k - 5):k + 1].any():
            kept[k] = True
    u = RotorUnwrapper(1, PERIOD)
    true = np.floor(counts).astype(np.int64)
    u.reset(np.array([true[0] % COUNTS_PER_TURN]), 0.0, np.array([round(rpm[0])]),
            turns=np.array([true[0] // COUNTS_PER_TURN]))
    for k in np.flatnonzero(kept)[1:]:
        got = u.update(0, int(true[k] % COUNTS_PER_TURN), int(round(rpm[k])), k * PERIOD)
        assert got == true[k]
    last = np.flatnonzero(kept)[-1]  # frames lost after the last one are not known yet
    assert u.lost_frames[0] == (~kept[:last]).sum()


def test_a_plain_half_turn_unwrap_aliases_where_this_does_not():
    # 18000 rpm = 0.3 rev/ms; one lost frame: 0.6 rev between frames
    counts = np.arange(0, 10) * 0.3 * COUNTS_PER_TURN
    frames = [0, 1, 3, 4]  # frame 2 lost
    angle = (np.floor(counts) % COUNTS_PER_TURN).astype(int)
    plain = [int(angle[0])]
    for k in frames[1:]:
        step = (angle[k] - plain[-1]) % COUNTS_PER_TURN
        plain.append(plain[-1] + (step - COUNTS_PER_TURN if step > COUNTS_PER_TURN // 2 else step))
    assert plain[2] != int(counts[3])  # the usual unwrap loses a turn
    u = RotorUnwrapper(1)
    u.reset(angle[:1], 0.0, np.array([18000]))
    assert [u.update(0, int(angle[k]), 18000, k * PERIOD) for k in frames[1:]] == \
        [int(np.floor(counts[k])) for k in frames[1:]]
    assert u.lost_frames[0] == 1


def test_all_motors_at_once_agree_with_one_at_a_time():
    rng = np.random.default_rng(5)
    n = 12
    tracks = [_rotor(s, 300, 18000.0) for s in range(n)]
    counts = np.floor(np.array([c for c, _ in tracks]).T).astype(np.int64)
    rpm = np.rint(np.array([r for _, r in tracks]).T)
    a, b = RotorUnwrapper(n), RotorUnwrapper(n)
    a.reset(counts[0] % COUNTS_PER_TURN, 0.0, rpm[0], turns=counts[0] // COUNTS_PER_TURN)
    b.reset(counts[0] % COUNTS_PER_TURN, 0.0, rpm[0], turns=counts[0] // COUNTS_PER_TURN)
    for k in range(1, 300):
        if rng.random() < 0.2:
            continue
        got = a.update_all(counts[k] % COUNTS_PER_TURN, rpm[k], k * PERIOD).copy()
        one = [b.update(m, int(counts[k, m] % COUNTS_PER_TURN), int(rpm[k, m]), k * PERIOD)
               for m in range(n)]
        np.testing.assert_array_equal(got, one)
        np.testing.assert_array_equal(got, counts[k])
    np.testing.assert_array_equal(a.lost_frames, b.lost_frames)


def test_frames_delivered_late_in_a_burst_unwrap_by_the_stamps_they_were_sent_with():
    """A held sender (a late tick, a slow adapter) delivers 30 ms of frames at once. Stamped
    when due, a period apart, they unwrap to the rotor's counts; stamped on arrival, the
    first of them would span the whole gap at its speed: the stamps, not the arrival, carry
    the time (so a bus must keep the sender's stamps: :func:`~cdmtool.runtime.emulated.
    emulated_arm`). The unwrapper says so: the frames no time apart are crowded."""
    counts = np.floor(123_456 + np.arange(100) * 0.2 * COUNTS_PER_TURN).astype(np.int64)
    rpm = np.full(100, 12000)   # 0.2 rev per 1 ms frame
    due = np.arange(100) * PERIOD
    # frames 0…59 arrive on time, 60…89 together at 90 ms, 90…99 on time again
    arrival = np.where((due >= 0.060) & (due < 0.090), 0.090, due)
    for stamps, exact in ((due, True), (arrival, False)):
        u = RotorUnwrapper(1, PERIOD)
        u.reset(counts[:1] % COUNTS_PER_TURN, 0.0, rpm[:1], turns=counts[:1] // COUNTS_PER_TURN)
        got = [u.update(0, int(c % COUNTS_PER_TURN), int(r), float(t))
               for c, r, t in zip(counts[1:], rpm[1:], stamps[1:])]
        if exact:
            assert got == counts[1:].tolist()
            assert u.lost_frames[0] == 0 and u.crowded_frames[0] == 0
        else:   # frame 60 taken 31 periods on, not 1: 6 turns ahead from there
            assert got[:59] == counts[1:60].tolist()
            assert round((got[-1] - counts[-1]) / COUNTS_PER_TURN) == 6
            # 30 counted lost before frame 60, and frames 61…90 no time apart
            assert u.lost_frames[0] == 30 and u.crowded_frames[0] == 30


def test_a_frame_repeated_at_once_is_not_crowded_nor_one_of_other_values_a_period_on():
    """The same values again at once (a frame echoed or logged twice) and frames a period
    apart count nothing; other values 0.2 ms after the last one are crowded."""
    u = RotorUnwrapper(1, PERIOD)
    u.reset(np.array([100]), 0.0, np.array([600.0]))
    step = round(600 / 60 * COUNTS_PER_TURN * PERIOD)      # 82 counts a period
    u.update(0, 100 + step, 600, PERIOD)
    u.update(0, 100 + step, 600, PERIOD)                   # the same frame twice
    u.update(0, 100 + 2 * step, 600, 2 * PERIOD)
    assert u.crowded_frames[0] == 0 and u.lost_frames[0] == 0
    u.update(0, 100 + 2 * step + 16, 600, 2.2 * PERIOD)   # other values, 0.2 ms on
    assert u.crowded_frames[0] == 1
    u.reset(np.array([0]), 0.0)
    assert u.crowded_frames[0] == 0 and u.lost_frames[0] == 0
