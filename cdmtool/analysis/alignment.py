"""Where a profile starts in a raw CAN log: the offset that best fits the measured velocities
to the profile (issue 15 §2), on arrays.

A raw capture does not start at the move (the tare and the hold before it send holding
currents; a capture may begin mid-move), so the profile's time 0 is found from the data: the
offset s (s from the log's first frame, negative when the capture began after the profile's
start) that minimises Σ (v_i − V(t_i − s))² over every cable's feedback frames, V the
profile's velocity in force at an instant (sample n over [nT, (n+1)T), the first sample
before the profile, the last after it; :func:`cdmtool.analysis.velocity.desired_at`).

1. Coarse: the frames' velocities averaged on a grid of the profile's period (or a multiple
   of it for a long log, at most :data:`MAX_GRID` bins), the cost of every whole-bin shift
   at once by FFT correlation (the cost of a shift is Σ w·m² − 2·Σ w·m·P + Σ w·P²).
2. Fine: the exact cost on the frames (at most :data:`MAX_FRAMES_FINE` of them, evenly
   strided) at steps of T/:data:`FINE_STEPS` over ±2 bins of the coarse best; the cost is
   constant while no frame crosses a sample boundary, so the offset is the middle of the
   longest run of steps at the minimum.

The **fit** is the RMS of v − V over the frames where the profile moves, against the RMS of
the profile's velocity there (``fit`` = their ratio: 0 is perfect; a log of another move
gives about 1 or more). :data:`POOR_FIT` and above is poor.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from cdmtool.analysis.velocity import desired_at
from cdmtool.errors import InputError

#: the coarse grid's bins, at most
MAX_GRID = 1 << 21
#: frames used by the fine search and the fit, at most
MAX_FRAMES_FINE = 1 << 20
#: fine steps per sample period
FINE_STEPS = 20
#: a fit ratio of this or more is poor
POOR_FIT = 0.5


@dataclasses.dataclass(frozen=True)
class Alignment:
    """The profile's time 0 in a log and how well the profile fits there."""

    #: s from the log's first frame (negative: before it)
    offset_s: float
    #: RMS of measured − profile velocity where the profile moves (mm/s)
    rms_mm_s: float
    #: RMS of the profile's velocity there (mm/s)
    moving_rms_mm_s: float
    #: frames where the profile moves (of those the fit used)
    moving_frames: int
    #: "best fit" or "--offset"
    method: str

    @property
    def fit(self) -> float:
        """rms / moving_rms: 0 a perfect fit, ≥ :data:`POOR_FIT` poor."""
        return self.rms_mm_s / self.moving_rms_mm_s if self.moving_rms_mm_s > 0 else np.inf

    @property
    def poor(self) -> bool:
        return not self.fit < POOR_FIT

    def summary(self) -> dict:
        return {"offset_s": self.offset_s, "method": self.method, "rms_mm_s": self.rms_mm_s,
                "moving_rms_mm_s": self.moving_rms_mm_s, "moving_frames": self.moving_frames,
                "fit": None if not np.isfinite(self.fit) else float(self.fit),
                "poor": self.poor, "poor_from": POOR_FIT}


def _strided(times: Sequence[np.ndarray], values: Sequence[np.ndarray], limit: int):
    total = sum(t.size for t in times)
    step = max(1, -(-total // limit))
    return [t[::step] for t in times], [v[::step] for v in values]


def fit_quality(times: Sequence[np.ndarray], velocities: Sequence[np.ndarray],
                profile_velocity: np.ndarray, period: float, offset_s: float,
                method: str = "--offset") -> Alignment:
    """The :class:`Alignment` of the profile (``profile_velocity`` (m, cables), period T)
    placed ``offset_s`` after time 0 of ``times`` (per cable, s) with ``velocities``."""
    times, velocities = _strided(times, velocities, MAX_FRAMES_FINE)
    square = reference = 0.0
    count = 0
    for c, (t, v) in enumerate(zip(times, velocities)):
        if not t.size:
            continue
        want = desired_at(t, offset_s, period, profile_velocity[:, c])
        moving = want != 0.0
        square += float(np.sum((v[moving] - want[moving]) ** 2))
        reference += float(np.sum(want[moving] ** 2))
        count += int(moving.sum())
    if not count:
        return Alignment(float(offset_s), 0.0, 0.0, 0, method)
    return Alignment(float(offset_s), float(np.sqrt(square / count)),
                     float(np.sqrt(reference / count)), count, method)


def _exact_cost(times, velocities, profile_velocity, period, offset) -> float:
    cost = 0.0
    for c, (t, v) in enumerate(zip(times, velocities)):
        if t.size:
            cost += float(np.sum((v - desired_at(t, offset, period, profile_velocity[:, c]))
                                 ** 2))
    return cost


def best_offset(times: Sequence[np.ndarray], velocities: Sequence[np.ndarray],
                profile_velocity: np.ndarray, period: float,
                checkpoint: Callable[[], None] = lambda: None) -> Alignment:
    """The offset of the profile's time 0 from time 0 of ``times`` (per cable, s, ≥ 0) that
    best fits ``velocities`` (per cable, mm/s) to ``profile_velocity`` ((m, cables), sample
    period ``period``), and its fit (the module doc). InputError if no cable has a frame.
    ``checkpoint()`` is called between cables and offsets tried (the caller's safe point)."""
    from scipy.signal import fftconvolve

    p = np.asarray(profile_velocity, dtype=float)
    m, n = p.shape
    used = [c for c in range(n) if times[c].size]
    if not used:
        raise InputError("no feedback frame to find the move in")
    end = max(float(times[c].max()) for c in used)
    factor = max(1, int(np.ceil((end / period + 1) / MAX_GRID)))
    step = factor * period
    bins = int(end / step) + 1
    # the profile on the coarse grid: each bin the mean of its samples
    pad = (-m) % factor
    coarse = np.vstack([p, np.repeat(p[-1:], pad, axis=0)]).reshape(-1, factor, n).mean(axis=1)
    cost = np.zeros(bins + coarse.shape[0] - 1)
    for c in used:
        checkpoint()
        k = np.minimum((times[c] / step).astype(np.int64), bins - 1)
        weight = np.bincount(k, minlength=bins).astype(float)
        total = np.bincount(k, weights=velocities[c], minlength=bins)
        mean = np.divide(total, weight, out=np.zeros(bins), where=weight > 0)
        # cost(j) for the profile's bin 0 at log bin j − (len − 1): the correlations
        cross = fftconvolve(weight * mean, coarse[::-1, c])
        power = fftconvolve(weight, coarse[::-1, c] ** 2)
        # the profile's resting ends outside the overlap fit the log's rest: beyond it the
        # profile holds its first and last samples, which are at rest (0)
        cost += power - 2.0 * cross
    j = int(np.argmin(cost))
    coarse_offset = (j - (coarse.shape[0] - 1)) * step
    fine_t, fine_v = _strided(times, velocities, MAX_FRAMES_FINE)
    candidates = coarse_offset + np.arange(-2 * factor * FINE_STEPS,
                                           2 * factor * FINE_STEPS + 1) * (period / FINE_STEPS)
    costs = np.empty(candidates.size)
    for i, s in enumerate(candidates):
        checkpoint()
        costs[i] = _exact_cost(fine_t, fine_v, p, period, s)
    best = costs <= costs.min() * (1 + 1e-9) + 1e-18
    # the middle of the longest run of steps at the minimum
    runs, start = [], None
    for i, flag in enumerate(np.append(best, False)):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            runs.append((i - start, start, i - 1))
            start = None
    _, first, last = max(runs)
    offset = float(candidates[(first + last) // 2]
                   if (last - first) % 2 == 0 else
                   0.5 * (candidates[(first + last) // 2] + candidates[(first + last) // 2 + 1]))
    return fit_quality(times, velocities, p, period, offset, "best fit")


#: the timeline of the commands is believed when it puts the profile within this of the best
#: fit of the velocities (s): the drives' lag behind their command is a few ms, and a
#: timeline counted on a wrong settle (the analysis config's, not the run's) is tens of ms off
TIMELINE_AGREES_S = 0.015


def command_ticks(times: Sequence[np.ndarray], currents: Sequence[np.ndarray], period: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The ticks of the command frames of every motor (times in s, any order, and their
    currents): frames less than half a period apart are one tick's. Returns each
    tick's time (its first frame's) and whether all its currents are zero."""
    if not len(times) or not sum(np.asarray(t).size for t in times):
        return np.zeros(0), np.zeros(0, dtype=bool)
    t = np.concatenate([np.asarray(x, dtype=float) for x in times])
    i = np.concatenate([np.asarray(x) for x in currents]) != 0
    order = np.argsort(t, kind="stable")
    t, i = t[order], i[order]
    # a tick's frames come within microseconds, the ticks a period apart
    starts = np.flatnonzero(np.concatenate([[True], np.diff(t) > 0.5 * period]))
    return t[starts], ~np.logical_or.reduceat(i, starts)


def timeline_offset(ticks: np.ndarray, zero: np.ndarray, period: float, tare_ticks: int,
                    hold_ticks: int) -> float | None:
    """Where a cdmtool stream's profile starts, from its command ticks (:func:`command_ticks`:
    times from the log's first frame, all-zero or not): the stream's first commands are the
    tare's (zero current, ``tare_ticks`` of them, counted; fewer if the log's leading zero
    ticks are fewer: the run's tare was shorter), then its loop plays the hold before the move
    (``hold_ticks``) and the move on the clock, each tick's command sent after its deadline.
    The offset pairs each feedback frame with the sample of the tick that reads it: time 0
    one period before the deadline of the move's first tick (a frame in (deadline k − 1,
    deadline k] is read by tick k). None if the log has no loop ticks, or no tare ticks at
    its start (a capture begun after the tare: the hold's ticks cannot be counted from it)."""
    leading = int(np.argmin(zero)) if not zero.all() else zero.size
    if leading == 0:
        return None
    tare_ticks = min(tare_ticks, leading)
    if ticks.size <= tare_ticks:
        return None
    loop = ticks[tare_ticks:]
    steps = np.rint((loop - loop[0]) / period)
    # the grid of the deadlines: from the median phase of the commands (the first may be
    # late), then each command is after its deadline
    steps = np.rint((loop - loop[0] - np.median(loop - loop[0] - steps * period)) / period)
    deadline0 = float(np.min(loop - steps * period))
    return deadline0 + (hold_ticks - 1) * period
