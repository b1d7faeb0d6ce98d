"""Multi-turn unwrapping of the C610's rotor angle, robust to lost frames (Eq. 35).

The C610 reports the rotor angle within one rotor turn, 0…8191. At full speed the rotor turns
about 0.3 rev per 1 ms frame, so after one lost frame the angle has moved 0.6 rev and a plain
"nearest of ±4096 counts" unwrap aliases. Here each frame's turn count comes from where the
rotor speed (rpm, reported in the same frame) and the time since the previous frame put it:
the unwrapped count is the one congruent to the reported angle modulo 8192 that is nearest to
``previous + rpm/60·8192·Δt``. That holds while the speed's error over Δt is below half a turn,
i.e. for many lost frames at any speed the C610 reaches. 8192 counts per rotor turn (not 8191).

It takes the frames' times to be when they were on the bus (a C610 sends one a period). A
frame of other values less than a quarter period (``analysis.velocity.DUPLICATE_WITHIN``, the
window of a frame logged twice) after its motor's previous one cannot be:
its time is when the host read it (docs/can-bus.md, "Frame timestamps"), and after a hold
the first such frame is taken to have turned for the whole gap. Such *crowded* frames are
counted, so that a run says its unwrapped positions may have slipped.

Vectorized over motors; integer counts (int64) so that nothing drifts however long the run.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from cdmtool import jit
from cdmtool.analysis.velocity import DUPLICATE_WITHIN

COUNTS_PER_TURN = 8192
#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("unwrap_motor", "unwrap_all")


def unwrap_motor(counts, last_time, last_rpm, frames, motor, angle, rpm, time_s, period):
    """One feedback frame of one motor (kernel): the unwrapped count congruent to ``angle``
    nearest to where the trapezoid of the two rpm since the last frame puts the rotor; the
    first frame after a reset (``last_time`` NaN) is taken as it is. Updates the arrays;
    ``frames``: the lost (row 0) and crowded (row 1) frames counted (the module doc)."""
    last = last_time[motor]
    if not math.isfinite(last):
        counts[motor] = angle
    else:
        dt = time_s - last
        missed = np.int64(np.rint(dt / period)) - 1
        if missed > 0:
            frames[0, motor] += missed
        elif dt < DUPLICATE_WITHIN * period and (   # crowded (the module doc)
                angle != counts[motor] % COUNTS_PER_TURN or rpm != last_rpm[motor]):
            frames[1, motor] += 1
        # trapezoid of the two speeds: the rotor accelerates between the frames
        predicted = counts[motor] + 0.5 * (last_rpm[motor] + rpm) / 60.0 * COUNTS_PER_TURN * dt
        turns = np.int64(np.rint((predicted - angle) / COUNTS_PER_TURN))
        counts[motor] = angle + COUNTS_PER_TURN * turns
    last_time[motor] = time_s
    last_rpm[motor] = rpm


def unwrap_all(counts, last_time, last_rpm, frames, angle, rpm, time_s, period):
    """A frame of every motor at once (kernel), each at its own time ``time_s[m]``."""
    for m in range(counts.shape[0]):
        unwrap_motor(counts, last_time, last_rpm, frames, m, angle[m], rpm[m], time_s[m],
                     period)


def _kernels():
    return jit.compiled_module(sys.modules[__name__])


class RotorUnwrapper:
    """Unwrapped rotor counts of n motors from successive feedback frames.

    ``period`` is the nominal feedback period (s); frames arriving later than 1.5 periods after
    the previous one count the missing frames in ``lost_frames``; frames of other values
    less than a quarter period after it, in ``crowded_frames`` (the module doc).
    """

    def __init__(self, n: int, period: float = 1e-3):
        self.period = float(period)
        # the state in two arrays (counts, lost and crowded frames; last frame time, last
        # rpm), so that a kernel that unwraps too (ArmLink's receive) takes two arguments
        self.ints = np.zeros((3, n), dtype=np.int64)
        self.floats = np.zeros((2, n))
        self.counts, self.lost_frames, self.crowded_frames = self.ints
        self.frame_counts = self.ints[1:]
        self._time, self._rpm = self.floats
        self._time[:] = np.nan
        self._times = np.zeros(n)
        k = _kernels()
        self._one, self._all = k.unwrap_motor, k.unwrap_all

    @property
    def state(self) -> tuple:
        """The kernels' state: counts, each motor's last frame time and rpm, the lost and
        crowded frames."""
        return self.counts, self._time, self._rpm, self.frame_counts

    @property
    def started(self) -> np.ndarray:
        return np.isfinite(self._time)

    def reset(self, angle: np.ndarray, time_s: np.ndarray | float, rpm: np.ndarray | None = None,
              turns: np.ndarray | None = None) -> None:
        """Start from frames at ``time_s``: counts = angle + 8192·turns (default turn 0)."""
        angle = np.asarray(angle, dtype=np.int64)
        self.counts[:] = angle + COUNTS_PER_TURN * (0 if turns is None else np.asarray(turns))
        self._time[:] = time_s
        self._rpm[:] = 0.0 if rpm is None else rpm
        self.frame_counts[:] = 0

    def update(self, motor: int, angle: int, rpm: int, time_s: float) -> int:
        """One feedback frame of one motor; returns its unwrapped count."""
        self._one(*self.state, int(motor), int(angle), float(rpm), float(time_s), self.period)
        return int(self.counts[motor])

    def update_all(self, angle: np.ndarray, rpm: np.ndarray, time_s: float | np.ndarray
                   ) -> np.ndarray:
        """A frame of every motor at once (e.g. the emulated arm's tick); returns the counts.
        ``time_s``: one time for all, or each motor's frame time."""
        if np.ndim(time_s) == 0:
            self._times[:] = time_s
            times = self._times
        else:
            times = np.ascontiguousarray(time_s, dtype=float)
        self._all(*self.state, np.ascontiguousarray(angle, dtype=np.int64),
                  np.ascontiguousarray(rpm, dtype=float), times, self.period)
        return self.counts
