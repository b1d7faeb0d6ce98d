"""The online profile generator of the 1 kHz loop: one sample per call (Eqs. 10, 19).
"""

from __future__ import annotations

import numpy as np

from cdmtool.planning.discrete import SampledPlan


class OnlineProfileGenerator:
    """Online generator: one sample per call, O(1) work per cable (Eqs. 10 and 19).

    Every edge of every cable is a lane: a unit step (at sample 0 for the rising edge, at the
    rectangle's end for the falling edge) passed through its cascade of recursive moving
    averages; a cable's velocity is its height times (rising lane − falling lane). A stage
    reads its input m samples back from a ring buffer. Each stage runs Eq. 10 multiplied
    through by its m, ``Y_n[k] = Y_n[k−1] + Y_{n−1}[k] − Y_{n−1}[k − m_n]``, on integers, and
    the division by the product of the m's comes last: the recursion is exact, so the samples
    are the offline generator's to the last bit however long the move. This is what the 1 kHz
    loop calls.
    """

    def __init__(self, plan: SampledPlan):
        n = plan.n_cables
        c = plan.counts
        self.plan = plan
        self.period = plan.period
        self._height = np.where(plan.displacement != 0, plan.height, 0.0)
        self._start = np.concatenate([np.zeros(n, dtype=np.int64), plan.rectangle])
        stages = [np.concatenate([c.accel_I, c.accel_II]),
                  np.concatenate([c.jerk_I, c.jerk_II]),
                  np.concatenate([c.extra, c.extra])]
        self._scale = np.prod(stages, axis=0)
        # a one-sample moving average is the identity: leave such stages out
        stages = [stages[0]] + [m for m in stages[1:] if np.any(m > 1)]
        self._end = self._start + stages[0]
        self._delay = stages[1:]
        self._rings = [np.zeros((2 * n, int(m.max())), dtype=np.int64) for m in stages[1:]]
        self._lanes = np.arange(2 * n)
        self._n = n
        self.reset()

    def reset(self) -> None:
        """Back to sample 0 (at rest)."""
        n = self._n
        self.index = 0
        self._y = [np.zeros(2 * n, dtype=np.int64) for _ in range(len(self._rings) + 1)]
        for ring in self._rings:
            ring[:] = 0
        self._travel = np.zeros(n)
        self.position = np.zeros(n)
        self.velocity = np.zeros(n)
        self.acceleration = np.zeros(n)
        self.jerk = np.zeros(n)

    @property
    def done(self) -> bool:
        return self.index >= self.plan.n_samples - 1

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance one sample; returns (position, velocity, acceleration, jerk) per cable."""
        self.index += 1
        k = self.index - 1  # the recursion's sample index
        y = self._y
        # first stage: the input is a unit step, so its delayed value needs no memory
        y[0] = y[0] + ((k >= self._start) & (k < self._end))
        for s, ring in enumerate(self._rings):
            size = ring.shape[1]
            old = ring[self._lanes, (k - self._delay[s]) % size]
            ring[:, k % size] = y[s]
            y[s + 1] = y[s + 1] + (y[s] - old)
        edge = y[-1] / self._scale
        v = self._height * (edge[: self._n] - edge[self._n:])
        a = (v - self.velocity) / self.period
        self.jerk = (a - self.acceleration) / self.period
        self.acceleration = a
        self.velocity = v
        self._travel = self._travel + v
        self.position = self._travel * self.period
        return self.position, self.velocity, self.acceleration, self.jerk
