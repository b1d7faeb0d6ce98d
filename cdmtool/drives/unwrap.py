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

import numpy as np

COUNTS_PER_TURN = 8192


class RotorUnwrapper:
    """Unwrapped rotor counts of n motors from successive feedback frames.

    ``period`` is the nominal feedback period (s); frames arriving later than 1.5 periods after
    the previous one count the missing frames in ``lost_frames``.
    """

    def __init__(self, n: int, period: float = 1e-3):
        self.period = float(period)
        self.counts = np.zeros(n, dtype=np.int64)
        self.lost_frames = np.zeros(n, dtype=np.int64)
        self._time = np.full(n, np.nan)
        self._rpm = np.zeros(n)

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
        last = self._time[motor]
        if not np.isfinite(last):
            self.counts[motor] = angle
        else:
            dt = time_s - last
            missed = int(round(dt / self.period)) - 1
            if missed > 0:
                self.lost_frames[motor] += missed
            # trapezoid of the two speeds: the rotor accelerates between the frames
            advance = 0.5 * (self._rpm[motor] + rpm) / 60.0 * COUNTS_PER_TURN * dt
            predicted = int(self.counts[motor]) + advance
            turns = round((predicted - angle) / COUNTS_PER_TURN)
            self.counts[motor] = angle + COUNTS_PER_TURN * turns
        self._time[motor] = time_s
        self._rpm[motor] = rpm
        return int(self.counts[motor])

    def update_all(self, angle: np.ndarray, rpm: np.ndarray, time_s: float | np.ndarray
                   ) -> np.ndarray:
        """A frame of every motor at once (e.g. the emulated arm's tick); returns the counts."""
        angle = np.asarray(angle, dtype=np.int64)
        rpm = np.asarray(rpm, dtype=float)
        t = np.broadcast_to(np.asarray(time_s, dtype=float), self._time.shape)
        fresh = ~np.isfinite(self._time)
        dt = np.where(fresh, 0.0, t - np.where(fresh, 0.0, self._time))
        missed = np.rint(dt / self.period).astype(np.int64) - 1
        self.lost_frames += np.where(fresh, 0, np.maximum(missed, 0))
        predicted = self.counts + 0.5 * (self._rpm + rpm) / 60.0 * COUNTS_PER_TURN * dt
        turns = np.rint((predicted - angle) / COUNTS_PER_TURN).astype(np.int64)
        self.counts[:] = np.where(fresh, angle, angle + COUNTS_PER_TURN * turns)
        self._time[:] = t
        self._rpm[:] = rpm
        return self.counts
