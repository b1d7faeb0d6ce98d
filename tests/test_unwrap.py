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
