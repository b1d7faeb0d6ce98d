"""Velocity tracking of a run (the paper's Section 5.2, Fig. 9): the desired profile at the
instants of the measurements, frames lost or late, and the error bands per phase — on arrays.

The desired value at an instant t is the profile's sample in force then: sample n of a
profile played from ``start_s`` holds over [start_s + n·T, start_s + (n+1)·T) (the
controller sends sample n at its tick n·T); before the profile its first sample holds (rest),
after it its last. The measured velocity of a cable from its rotor speed is Eq. 36 without
the 2π, v = s_c·rpm·l_s/(60·gear ratio) mm/s (:func:`cdmtool.model.drive.
rotor_rpm_to_slider_velocity`); from its unwrapped angle, the positions' differences over the
frames' times (a check).

**Duplicated frames.** A motor's frame with the same bytes as the one before it (in time
order) and less than a quarter period after it is the same frame logged twice (a C610 sends
one a period): it is dropped before anything is counted, and counted itself. Two different
frames of one motor at one instant cannot both be right: the log is refused.

**The counts** (one definition, used by `stream`, `sim run` and `analyze` alike):

- *A lost frame*: a motor's feedback frames come every period T; a gap of 1.5 T or more
  between two of them lost round(gap/T) − 1 frames (:func:`frame_gaps`).
- *A late frame*: a gap of 1.25 T up to 1.5 T (more than a quarter period after its slot).
- *A crowded frame*: one that is not a duplicate, less than a quarter period after its
  motor's frame before it. A C610 cannot send it then: it was stamped when the host read it
  (docs/can-bus.md, "Frame timestamps"), and the gap before such a burst counts frames lost
  that were late (:func:`crowded_frames_note`). The stream's unwrapper counts them too
  (:mod:`cdmtool.drives.unwrap`, judging "the same frame" by its angle and rpm).
- *A skipped tick*: the loop's ticks are on a clock of period T; a deadline from the run's
  first to its last tick at which no tick ran (the loop was held past it) is skipped: before
  the first tick, round((first tick − first deadline)/T); between two ticks, a gap of 1.5 T
  or more skipped round(gap/T) − 1 (:func:`skipped_ticks`, the rule of lost frames).
- *A late tick*: one that started more than half a period after its deadline (``late_us``;
  :func:`late_ticks`). A stream's *deadline misses* are its late and skipped ticks.

A run's ticks are counted from its loop's first tick to its last (a stream's tare is before
them); a log's frames, all those it holds (a stream logs them from its pre-flight on).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from cdmtool.analysis.tracking import (
    CABLES_PER_MODULE,
    DEVIATION,
    ERROR_MEANINGS,
    MOVING_PHASES,
    TRACKING_ERROR,
    band_violations,
    error_bands,
    motion_phases,
    velocity_error_bands,
)
from cdmtool.errors import InputError
from cdmtool.params import check_number

#: a gap of this many periods or more lost frames; from LATE_AFTER up to it, a late frame
LOST_FROM = 1.5
LATE_AFTER = 1.25
#: a tick is late when it started more than this fraction of a period after its deadline
LATE_TICK_FRACTION = 0.5


#: a motor's frame repeating the one before it less than this fraction of a period after it
#: is a duplicate (the module doc)
DUPLICATE_WITHIN = 0.25


def duplicated_frames(time_s: Any, period_s: float, *fields: Any, what: str = "one motor"
                      ) -> np.ndarray:
    """The mask of the duplicated frames of one motor's frames at ``time_s`` (s, in time
    order) expected every ``period_s``, their decoded ``fields`` (arrays of the same length)
    equal to those of the frame before; InputError naming ``what`` for two different frames
    at one instant (the module doc)."""
    t = np.asarray(time_s, dtype=float)
    mask = np.zeros(t.size, dtype=bool)
    if t.size < 2:
        return mask
    dt = np.diff(t)
    same = np.ones(dt.size, dtype=bool)
    for values in fields:
        v = np.asarray(values)
        same &= v[1:] == v[:-1]
    mask[1:] = same & (dt < DUPLICATE_WITHIN * period_s)
    clash = np.flatnonzero((dt <= 0.0) & ~same)
    if clash.size:
        raise InputError(f"two different frames of {what} at the same instant "
                         f"({t[clash[0] + 1]:.6f} s) and {clash.size - 1} more such")
    return mask


def frame_gaps(time_s: Any, period_s: float) -> tuple[int, int]:
    """(lost, late) frames of one stream of frames at ``time_s`` (s, increasing) expected
    every ``period_s`` (the rule in the module doc)."""
    period = check_number("frame period", period_s, "s", minimum=0.0, exclusive=True)
    t = np.asarray(time_s, dtype=float)
    if t.size < 2:
        return 0, 0
    ratio = np.diff(t) / period
    gaps = ratio[ratio >= LOST_FROM]
    lost = int(np.sum(np.rint(gaps) - 1.0))
    late = int(np.count_nonzero((ratio >= LATE_AFTER) & (ratio < LOST_FROM)))
    return lost, late


def skipped_ticks(time_s: Any, period_s: float, first_deadline_s: float | None = None) -> int:
    """The deadlines skipped from the run's first deadline ``first_deadline_s`` (None: its
    first tick's) to its last tick, of ticks at ``time_s`` (s, increasing) on a clock of
    ``period_s``: those before the first tick, and between ticks by the rule of lost frames
    (the module doc)."""
    t = np.asarray(time_s, dtype=float)
    if t.size == 0:
        return 0
    leading = 0 if first_deadline_s is None else \
        max(0, int(np.rint((t[0] - first_deadline_s) / period_s)))
    return leading + frame_gaps(t, period_s)[0]


def is_late_tick(late_us: Any, period_s: float) -> np.ndarray:
    """Which ticks, started ``late_us`` (µs) after their deadlines, are late (the module
    doc)."""
    return np.asarray(late_us, dtype=float) > LATE_TICK_FRACTION * period_s * 1e6


def late_ticks(late_us: Any, period_s: float) -> int:
    """How many of the ticks are late (:func:`is_late_tick`)."""
    return int(np.count_nonzero(is_late_tick(late_us, period_s)))


def motor_frames(time_s: Any, period_s: float, *fields: Any, what: str = "one motor"
                 ) -> tuple[np.ndarray, int, int, int, int]:
    """One motor's frames at ``time_s`` with their decoded ``fields``: the indices of its
    frames in time order with the duplicates dropped (:func:`duplicated_frames`), and its
    duplicated, lost and late frames (:func:`frame_gaps`) and crowded ones (the module
    doc)."""
    t = np.asarray(time_s, dtype=float)
    order = np.argsort(t, kind="stable")
    twice = duplicated_frames(t[order], period_s, *(np.asarray(f)[order] for f in fields),
                              what=what)
    keep = order[~twice]
    lost, late = frame_gaps(t[keep], period_s)
    crowded = int(np.count_nonzero(np.diff(t[keep]) < DUPLICATE_WITHIN * period_s))
    return keep, int(np.count_nonzero(twice)), lost, late, crowded


def crowded_frames_note(crowded: Any, name: Callable[[int], str] | None = None) -> str:
    """What the crowded frames (per cable; ``name(c)`` of cable index c, default "cable 01")
    mean, "" if none (the module doc)."""
    name = name or (lambda c: f"cable {c + 1:02d}")
    crowded = np.asarray(crowded)
    cables = np.flatnonzero(crowded)
    if not cables.size:
        return ""
    total = int(crowded.sum())
    return (f"{total} feedback frame{'s' if total > 1 else ''} came less than a quarter period "
            "after their motor's previous one, with other values ("
            + ", ".join(f"{name(int(c))}: {int(crowded[c])}" for c in cables[:4])
            + (f" and {cables.size - 4} more motors" if cables.size > 4 else "")
            + "): they were stamped when the host read them, not when they were on the bus "
            "(a C610 sends one a period), so after a hold the unwrapped positions may be whole "
            "rotor turns off, and frames counted lost before them came late; use an interface "
            "with hardware or kernel timestamps (docs/can-bus.md, \"Frame timestamps\")")


def desired_at(time_s: Any, start_s: float, period_s: float, values: Any) -> np.ndarray:
    """The profile quantity ``values`` ((m,) or (m, cables), sample n at start_s + n·T) in
    force at each instant of ``time_s``: the sample whose period holds it, the first sample
    before the profile, the last after it (the module doc)."""
    v = np.asarray(values, dtype=float)
    if v.shape[0] == 0:
        raise InputError("the profile has no samples")
    return v[sample_in_force(time_s, start_s, period_s, v.shape[0])]


def sample_in_force(time_s: Any, start_s: float, period_s: float, samples: int) -> np.ndarray:
    """The index of the sample of :func:`desired_at` at each instant of ``time_s``, for a
    profile of ``samples`` samples (≥ 1)."""
    t = np.asarray(time_s, dtype=float)
    # a millionth of a period absorbs the rounding of tick times k·T
    k = np.floor((t - start_s) / period_s + 1e-6).astype(np.int64)
    return np.clip(k, 0, samples - 1)


def velocity_from_positions(time_s: Any, position_mm: Any) -> np.ndarray:
    """The velocity (mm/s) of positions (n,) or (n, k) sampled at ``time_s``: backward
    differences, the first sample's the same as the second's (the unwrapped-angle check of
    Eq. 36)."""
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(position_mm, dtype=float)
    if t.size < 2:
        return np.zeros_like(x)
    dt = np.diff(t).reshape((-1,) + (1,) * (x.ndim - 1))
    v = np.diff(x, axis=0) / dt
    return np.concatenate([v[:1], v])


class PositionVelocityCheck:
    """The check of Eq. 36 against Eq. 35: per cable, the RMS (mm/s) of the measured
    velocity v minus the velocity of the measured positions x
    (:func:`velocity_from_positions`), over ticks given a batch at a time, in time order
    (:meth:`add`): what a one-hour run log's analysis reduces as it reads, instead of
    keeping its 3.6 M × 12 positions."""

    #: the per-cable tick fields :meth:`add` takes, in its order
    fields = ("x_mm", "v_mm_s")

    def __init__(self) -> None:
        self._squares: np.ndarray | None = None
        self._count = 0
        #: the time and positions of the last tick added
        self._last: tuple[float, np.ndarray] | None = None
        #: the first tick's v, until the second's position velocity (which is its) is known
        self._first_v: np.ndarray | None = None

    def add(self, time_s: Any, x_mm: Any, v_mm_s: Any) -> None:
        """The next ticks: times (k,), positions and velocities (k, cables)."""
        t = np.asarray(time_s, dtype=float)
        x, v = np.asarray(x_mm, dtype=float), np.asarray(v_mm_s, dtype=float)
        if t.size == 0:
            return
        if self._last is None:
            self._first_v = v[0].copy()
            self._last = (float(t[0]), x[0].copy())
            t, x, v = t[1:], x[1:], v[1:]
            if t.size == 0:
                return
        t_before, x_before = self._last
        dt = np.diff(t, prepend=t_before)[:, None]
        v_positions = np.diff(x, axis=0, prepend=x_before[None]) / dt
        if self._first_v is not None:
            self._accumulate(self._first_v[None] - v_positions[:1])
            self._first_v = None
        self._accumulate(v - v_positions)
        self._last = (float(t[-1]), x[-1].copy())

    def _accumulate(self, difference: np.ndarray) -> None:
        squares = np.sum(difference * difference, axis=0)
        self._squares = squares if self._squares is None else self._squares + squares
        self._count += difference.shape[0]

    def rms_mm_s(self) -> np.ndarray:
        """Per cable, the RMS of the ticks added so far; empty before any tick. One tick
        alone has no position velocity: it is taken as 0 (as :func:`velocity_from_positions`
        does)."""
        if self._first_v is not None:
            squares, count = self._first_v ** 2, 1
        elif self._squares is None:
            return np.zeros(0)
        else:
            squares, count = self._squares, self._count
        return np.sqrt(squares / count)


def tracking_summary(time_s: Any, v_desired: Any, a_desired: Any, v_measured: Any, limits: Any,
                     lost: Any = None, late: Any = None, source: str = "",
                     v_command: Any = None, compensation: Any = None,
                     judged: str = TRACKING_ERROR) -> tuple[dict[str, Any], np.ndarray]:
    """The velocity analysis of one run and the phases of its samples ((n, cables) codes):
    per cable and per module the bands of each phase of the tracking error v − v_c and of
    the deviation from the plan v − v_d, the ``judged`` one at the phase keys
    (:func:`~cdmtool.analysis.tracking.error_bands`; ``v_command`` None: the deviation
    only), each cable's ``lost_frames`` and ``late_frames`` (``lost``, ``late``: one count
    per cable; None where not known, as a run with no CAN frames), their totals, the ``source`` and the ``duration_s``."""
    t = np.asarray(time_s, dtype=float)
    if t.size == 0:
        raise InputError("no samples to analyse")
    phases = motion_phases(v_desired, a_desired, limits)
    bands = error_bands(t, v_desired, v_command, v_measured, phases, compensation, judged)
    n = len(bands["cables"])
    lost, late = _frame_counts(lost, n), _frame_counts(late, n)
    cables = [{**c, "lost_frames": None if lost is None else int(lost[i]),
               "late_frames": None if late is None else int(late[i])}
              for i, c in enumerate(bands["cables"])]
    return ({"judged_error": bands["judged_error"], "errors": bands["errors"],
             "cables": cables, "modules": bands["modules"],
             "lost_frames": None if lost is None else int(lost.sum()),
             "late_frames": None if late is None else int(late.sum()), "source": source,
             "duration_s": float(t[-1] - t[0])}, phases)


def _frame_counts(counts: Any, n: int) -> np.ndarray | None:
    """One count per cable, as ints; None (not known: a run with no CAN frames) stays."""
    if counts is None:
        return None
    out = np.asarray(counts, dtype=int)
    if out.shape != (n,):
        raise InputError(f"give lost and late frames for each of the {n} cables")
    return out


def threshold_bands(max_error_accel: float | None, max_error_constant: float | None
                    ) -> dict[str, float]:
    """The bands (mm/s) to gate on: ``max_error_accel`` for acceleration and deceleration,
    ``max_error_constant`` at constant velocity; those not given are not checked."""
    bands: dict[str, float] = {}
    if max_error_accel is not None:
        a = check_number("--max-error-accel", max_error_accel, "mm/s", minimum=0.0)
        bands.update(acceleration=a, deceleration=a)
    if max_error_constant is not None:
        bands["constant"] = check_number("--max-error-constant", max_error_constant, "mm/s",
                                         minimum=0.0)
    return {p: bands[p] for p in MOVING_PHASES if p in bands}


def exceeded(summary: dict[str, Any], bands: dict[str, float]) -> list[str]:
    """The cable phases of a :func:`tracking_summary` outside ``bands``, one line each."""
    return band_violations(summary, bands) if bands else []


def unwrap_counts(time_s: Any, angle: Any, rpm: Any, counts_per_turn: int = 8192
                  ) -> np.ndarray:
    """Multi-turn rotor counts (int64) of one motor's feedback frames, all at once: the rule
    of :mod:`cdmtool.drives.unwrap` (each frame's count is the one congruent to its angle
    nearest to the previous count plus the trapezoid of the two rpm over the time between)
    in closed form — the turns between two frames depend on the previous count only through
    its angle, so the counts are the first angle plus the sum of the steps."""
    t = np.asarray(time_s, dtype=float)
    a = np.asarray(angle, dtype=np.int64)
    w = np.asarray(rpm, dtype=float)
    if a.size == 0:
        return a.copy()
    step = np.diff(a)
    travel = 0.5 * (w[1:] + w[:-1]) / 60.0 * counts_per_turn * np.diff(t)
    step = step + counts_per_turn * np.rint((travel - step) / counts_per_turn).astype(np.int64)
    return np.concatenate([a[:1], a[0] + np.cumsum(step)])


def cable_bands(time_s: Any, v_desired: Any, v_measured: Any, phases: Any) -> dict[str, Any]:
    """One cable measured at instants of its own (a raw log's feedback frames, (n,) arrays):
    the statistics of each moving phase, as in
    :func:`~cdmtool.analysis.tracking.velocity_error_bands`."""
    t = np.asarray(time_s, dtype=float)
    if t.size == 0:  # no sample: every phase empty
        z = np.zeros((1, 1))
        entry = velocity_error_bands(np.zeros(1), z, z, z)["cables"][0]
    else:
        entry = velocity_error_bands(t, np.asarray(v_desired, dtype=float)[:, None],
                                     np.asarray(v_measured, dtype=float)[:, None],
                                     np.asarray(phases)[:, None])["cables"][0]
    entry.pop("cable")
    return entry


def pooled_bands(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """The statistics of each phase over the samples of several cables (``entries`` of
    :func:`cable_bands`): min of the mins, max of the maxes, RMS from the mean squares
    weighted by the samples — a module's, without keeping its samples."""
    out: dict[str, Any] = {}
    for phase in MOVING_PHASES:
        parts = [e[phase] for e in entries if e[phase]["samples"]]
        if not parts:
            out[phase] = {"min_mm_s": None, "max_mm_s": None, "rms_mm_s": None, "samples": 0,
                          "start_s": None, "end_s": None}
            continue
        n = sum(p["samples"] for p in parts)
        square = sum(p["samples"] * p["rms_mm_s"] ** 2 for p in parts) / n
        out[phase] = {"min_mm_s": min(p["min_mm_s"] for p in parts),
                      "max_mm_s": max(p["max_mm_s"] for p in parts),
                      "rms_mm_s": float(np.sqrt(square)), "samples": n,
                      "start_s": min(p["start_s"] for p in parts),
                      "end_s": max(p["end_s"] for p in parts)}
    return out


def series_summary(bands: list[dict[str, Any] | None], lost: Any, late: Any, source: str,
                   duration_s: float) -> dict[str, Any]:
    """:func:`tracking_summary`'s object for cables measured at instants of their own:
    ``bands`` per cable (:func:`cable_bands`), None for a cable with no frame (listed in
    ``missing_cables``); a module's statistics pool its cables' (:func:`pooled_bands`).
    A raw log holds currents, not v_c: the bands are of the deviation from the plan
    v − v_d, which is what is judged (no tracking error)."""
    n = len(bands)
    empty = cable_bands([], [], [], [])
    entries = [empty if b is None else b for b in bands]
    lost = np.asarray(lost, dtype=int)
    late = np.asarray(late, dtype=int)
    cables = [{"cable": c + 1, **entries[c], TRACKING_ERROR: None,
               DEVIATION: dict(entries[c]), "compensation": None,
               "lost_frames": int(lost[c]), "late_frames": int(late[c])} for c in range(n)]
    modules = []
    for first in range(0, n, CABLES_PER_MODULE):
        members = list(range(first, min(first + CABLES_PER_MODULE, n)))
        pooled = pooled_bands([entries[c] for c in members])
        modules.append({"module": first // CABLES_PER_MODULE + 1,
                        "cables": [c + 1 for c in members], **pooled,
                        TRACKING_ERROR: None, DEVIATION: dict(pooled)})
    return {"judged_error": DEVIATION, "errors": {DEVIATION: ERROR_MEANINGS[DEVIATION]},
            "cables": cables, "modules": modules, "lost_frames": int(lost.sum()),
            "late_frames": int(late.sum()), "source": source, "duration_s": float(duration_s),
            "missing_cables": [c + 1 for c in range(n) if bands[c] is None]}


def velocity_analysis(data, judged: str | None = None) -> tuple[dict[str, Any], Any]:
    """The summary (the `--json` object) and phases of a VelocityInput; ``judged``: the
    error the phase keys hold and the bands judge (default the tracking error where the
    input has v_c, else the deviation from the plan)."""
    source = f"{data.source}: {data.path}"
    if judged == TRACKING_ERROR and data.v_command is None:
        raise InputError(f"--judge tracking: {data.path} holds no commanded velocity v_c "
                         f"({data.source}: currents, not v_c); its run log has it")
    if data.series is not None:
        summary = series_summary(list(data.series), data.lost, data.late, source,
                                 data.duration_s)
        phases = data.phases
    else:
        summary, phases = tracking_summary(
            data.time, data.v_desired, data.a_desired, data.v, data.limits, data.lost,
            data.late, source, data.v_command, data.compensation,
            TRACKING_ERROR if judged is None and data.v_command is not None
            else judged or DEVIATION)
    for entry, extra in zip(summary["cables"], data.cable_extra):
        entry.update(extra)
    # the loop's ticks (a run log's; None for a raw CAN log, which has no ticks)
    summary["ticks"] = data.ticks
    summary["skipped_ticks"], summary["late_ticks"] = data.skipped_ticks, data.late_ticks
    if data.alignment is not None:
        summary["alignment"] = data.alignment
    summary["notes"] = list(data.notes)
    return summary, phases


def judged_reference(data, summary: dict[str, Any]):
    """The velocity the judged error is measured against: v_c or v_d."""
    return data.v_command if summary["judged_error"] == TRACKING_ERROR else data.v_desired
