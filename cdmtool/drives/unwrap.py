"""Multi-turn unwrapping of the C610's rotor angle, robust to lost frames (Eq. 35).

The C610 reports the rotor angle within one rotor turn, 0…8191. At full speed the rotor turns
about 0.3 rev per 1 ms frame, so after one lost frame the angle has moved 0.6 rev and a plain
"nearest of ±4096 counts" unwrap aliases. Here each frame's turn count comes from where the
rotor speed (rpm, reported in the same frame) and the time since the previous frame put it:
the unwrapped count is the one congruent to the reported angle modulo 8192 that is nearest to
``previous + rpm/60·8192·Δt``. That holds while the speed's error over Δt is below half a turn,
i.e. for many lost frames at any speed the C610 reaches. 8192 counts per rotor turn (not 8191).

Vectorized over motors; integer counts (int64) so that nothing drifts however long the run.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from cdmtool import jit

COUNTS_PER_TURN = 8192
#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("unwrap_motor", "unwrap_all")


def unwrap_motor(counts, last_time, last_rpm, lost, motor, angle, rpm, time_s, period):
    """One feedback frame of one motor (kernel): the unwrapped count congruent to ``angle``
    nearest to where the trapezoid of the two rpm since the last frame puts the rotor; the
    first frame after a reset (``last_time`` NaN) is taken as it is. Updates the arrays."""
    last = last_time[motor]
    if not math.isfinite(last):
        counts[motor] = angle
    else:
        dt = time_s - last
        missed = np.int64(np.rint(dt / period)) - 1
        if missed > 0:
            lost[motor] += missed
        # trapezoid of the two speeds: the rotor accelerates between the frames
        predicted = counts[motor] + 0.5 * (last_rpm[motor] + rpm) / 60.0 * COUNTS_PER_TURN * dt
        turns = np.int64(np.rint((predicted - angle) / COUNTS_PER_TURN))
        counts[motor] = angle + COUNTS_PER_TURN * turns
    last_time[motor] = time_s
    last_rpm[motor] = rpm


def unwrap_all(counts, last_time, last_rpm, lost, angle, rpm, time_s, period):
    """A frame of every motor at once (kernel), each at its own time ``time_s[m]``."""
    for m in range(counts.shape[0]):
        unwrap_motor(counts, last_time, last_rpm, lost, m, angle[m], rpm[m], time_s[m], period)


def _kernels():
    return jit.compiled_module(sys.modules[__name__])


class RotorUnwrapper:
    """Unwrapped rotor counts of n motors from successive feedback frames.

    ``period`` is the nominal feedback period (s); frames arriving later than 1.5 periods after
    the previous one count the missing frames in ``lost_frames``.
    """

    def __init__(self, n: int, period: float = 1e-3):
        self.period = float(period)
        # the state in two arrays (counts, lost frames; last frame time, last rpm), so that a
        # kernel that unwraps too (ArmLink's receive) takes two arguments, not four
        self.ints = np.zeros((2, n), dtype=np.int64)
        self.floats = np.zeros((2, n))
        self.counts, self.lost_frames = self.ints
        self._time, self._rpm = self.floats
        self._time[:] = np.nan
        self._times = np.zeros(n)
        k = _kernels()
        self._one, self._all = k.unwrap_motor, k.unwrap_all

    @property
    def state(self) -> tuple:
        """The kernels' state: counts, each motor's last frame time and rpm, lost frames."""
        return self.counts, self._time, self._rpm, self.lost_frames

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
        self.lost_frames[:] = 0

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
