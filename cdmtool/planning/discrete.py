"""Sampled convolution profiles: integer box lengths (Eq. 19) and the two generators.

In discrete time each box is a moving average of m samples, computed recursively (Eq. 10):
``y_n[k] = y_n[k−1] + (y_{n−1}[k] − y_{n−1}[k − m_n]) / m_n``. The moving average keeps the sum
of the samples, so the velocity samples sum to D exactly. Each m must be an integer: counts are
rounded up and the height is lowered until every limit holds, checked on the samples themselves
(acceleration and jerk as first and second differences of the velocity samples).

Sample 0 is the state at rest at t = 0; sample i holds the velocity over [i·t_s, (i+1)·t_s)
(the one meaning of a sample, :class:`~cdmtool.planning.profile.Profile`), position[i] =
t_s·Σ_{k≤i} velocity[k] is where that period ends, and acceleration and jerk are backward
differences. The
motion ends at the sample where the acceleration returns to zero; one more sample, entirely at
rest, closes the profile.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cdmtool.errors import InputError
from cdmtool.params import check_positive
from cdmtool.planning.continuous import Boxes
from cdmtool.planning.limits import MoveLimits

#: Largest profile the planner builds, in bytes of its arrays (the time column and four float64
#: columns per cable): 2 GiB. Beyond it a typo in --rate or a displacement in metres is far more
#: likely than a real need, and the profile, its temporaries and its file would not fit in memory.
MAX_PROFILE_BYTES = 2 * 1024 ** 3

#: The same limit in samples × cables (four float64 columns each).
MAX_PROFILE_VALUES = MAX_PROFILE_BYTES // 32


def profile_bytes(n_samples: int, n_cables: int) -> int:
    """Bytes of a profile's arrays: the time column and four float64 columns per cable."""
    return 8 * int(n_samples) * (4 * int(n_cables) + 1)


def check_profile_size(n_samples: float, n_cables: int,
                       hint: str = "lower --rate or check the displacements (they are in mm)"
                       ) -> None:
    """:class:`InputError` (exit 3) for a profile over :data:`MAX_PROFILE_BYTES`, with its
    estimated size and ``hint``; called before any array of the profile is allocated."""
    size = profile_bytes(n_samples, n_cables)
    if size > MAX_PROFILE_BYTES:
        cables = f"{n_cables} cable" + ("s" if n_cables != 1 else "")
        raise InputError(
            f"the profile would have {_count(n_samples)} samples for {cables}, about "
            f"{size / 2 ** 30:.3g} GiB of arrays (the limit is {MAX_PROFILE_BYTES / 2 ** 30:g} "
            f"GiB); {hint}")


@dataclasses.dataclass(frozen=True)
class BoxCounts(Boxes):
    """Box lengths in samples (integers ≥ 1), per cable (arrays of shape (n,))."""

    @classmethod
    def from_boxes(cls, boxes: Boxes, rate_hz: float, nearest: tuple[str, ...] = ()) -> BoxCounts:
        """Each box in whole samples (Eq. 19): rounded up (rounding down would raise a limit),
        except the extra box and those named in ``nearest``, rounded to the nearest sample.

        A box chosen to cancel a vibration frequency is rounded to the nearest sample, to keep
        its notch close to that frequency; the limits still hold, because the height is capped
        from the counts (:func:`realize`). The extra box only averages. A box longer than the
        largest profile is refused before it is counted (:func:`check_profile_size`).
        """
        def whole(name: str) -> np.ndarray:
            t = np.asarray(getattr(boxes, name), dtype=float) * rate_hz
            longest = float(np.max(t, initial=0.0))
            check_profile_size(longest + 2, t.size, f"a box would be {longest / rate_hz:.4g} s "
                               "long; check --suppress-hz, --kj, --ka and --rate")
            m = np.rint(t) if name in nearest or name == "extra" else np.ceil(t - 1e-9)
            return np.maximum(m, 1).astype(np.int64)

        return cls(*(whole(f.name) for f in dataclasses.fields(cls)))

    @property
    def tail(self) -> np.ndarray:
        """Samples from the start of the falling edge to the end of the profile."""
        return self.fall + self.extra

    def rising_edge(self, i: int) -> tuple[int, ...]:
        return tuple(int(m) for m in (self.accel_I[i], self.jerk_I[i], self.extra[i]))

    def falling_edge(self, i: int) -> tuple[int, ...]:
        return tuple(int(m) for m in (self.accel_II[i], self.jerk_II[i], self.extra[i]))


@dataclasses.dataclass(frozen=True)
class SampledPlan:
    """A sampled move of n cables: the counts of Eq. 19 and each cable's height.

    Cable c's velocity is ``height[c]·(C_I[k] − C_II[k − rectangle[c]])`` where C is the
    cumulative of the moving-average kernel of the edge's boxes (:func:`edge_cdf`), k the
    sample. Times are sample counts over ``rate_hz`` (so that 1884 samples at 1 kHz are 1.884 s).
    """

    displacement: np.ndarray
    height: np.ndarray
    rectangle: np.ndarray
    counts: BoxCounts
    rate_hz: float
    n_samples: int
    limits: MoveLimits

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def n_cables(self) -> int:
        return int(self.displacement.size)

    @property
    def cable_samples(self) -> np.ndarray:
        """Samples each cable is in motion, counting sample 0 (afterwards it is at rest)."""
        moving = self.displacement != 0
        return np.where(moving, self.rectangle + self.counts.tail, 1)

    @property
    def duration(self) -> float:
        """Time of the last sample in motion (the profile has one more sample, at rest)."""
        return max(self.n_samples - 2, 0) / self.rate_hz


def _height_cap(counts: BoxCounts, limits: MoveLimits, period: float) -> np.ndarray:
    """The largest height whose samples respect every limit with these counts.

    A two-box kernel peaks at 1/max(m_a, m_j) and changes by at most 1/(m_a·m_j) per sample,
    so the acceleration is ≤ h/(t_s·max(m_a, m_j)) and the jerk ≤ h/(t_s²·m_a·m_j) — provided
    the edges do not overlap, which :func:`realize` ensures. The extra box only averages.
    """
    c = counts
    return np.minimum.reduce([
        np.full(c.accel_I.shape, limits.v_max),
        limits.a_max * period * np.maximum(c.accel_I, c.jerk_I),
        limits.j_max * period ** 2 * c.accel_I * c.jerk_I,
        limits.a_dec * period * np.maximum(c.accel_II, c.jerk_II),
        limits.j_dec * period ** 2 * c.accel_II * c.jerk_II,
    ])


def min_rectangle(displacement: np.ndarray, counts: BoxCounts, limits: MoveLimits,
                  rate_hz: float) -> np.ndarray:
    """The shortest rectangle (in samples) for each cable with these counts.

    The rectangle must cover the rising edge's two boxes (m0 ≥ m_aI + m_jI, so that no two jerk
    pulses overlap) and be long enough that the height stays under the cap:
    Σ v·t_s = h·t_s·(m0 + (m_aII + m_jII − m_aI − m_jI)/2) = D.
    """
    period = 1.0 / rate_hz
    cap = _height_cap(counts, limits, period)
    offset = 0.5 * (counts.fall - counts.rise)
    with np.errstate(divide="ignore"):  # a resting cable has no cap, and needs no rectangle
        needed = np.where(displacement != 0, np.abs(displacement) / (period * cap), 0.0)
    needed = np.ceil(needed - offset - 1e-9)
    check_profile_size(float(np.max(needed, initial=0.0)) + 2, displacement.size)
    return np.maximum(counts.rise, needed).astype(np.int64)


def realize(displacement: np.ndarray, counts: BoxCounts, limits: MoveLimits, rate_hz: float,
            rectangle: np.ndarray | None = None, n_samples: int | None = None) -> SampledPlan:
    """A sampled plan with these counts: each rectangle as short as allowed unless given.

    ``n_samples`` forces the profile length (time synchronization): each cable's rectangle is
    stretched so that all end together. The height follows from the sum (Eq. 10). A profile
    over :data:`MAX_PROFILE_BYTES` is refused here, before any of its arrays exists.
    """
    d = np.asarray(displacement, dtype=float)
    shortest = min_rectangle(d, counts, limits, rate_hz)
    m0 = shortest if rectangle is None else np.asarray(rectangle, dtype=np.int64)
    if np.any(m0 < shortest):
        raise ValueError("rectangle shorter than the limits allow")
    moving = d != 0
    if n_samples is not None:
        m0 = np.where(moving, n_samples - 1 - counts.tail, m0)
        if np.any((m0 < shortest) & moving):
            raise ValueError("n_samples too short for these counts")
    total = int(np.max(np.where(moving, m0 + counts.tail, 1))) + 1
    if n_samples is not None:
        total = max(total, n_samples)
    check_profile_size(total, d.size)
    if np.any(counts.accel_I * counts.jerk_I * counts.extra > 2 ** 53) \
            or np.any(counts.accel_II * counts.jerk_II * counts.extra > 2 ** 53):
        raise InputError("the profile's boxes are too long at this rate; lower --rate")
    s = m0 + 0.5 * (counts.fall - counts.rise)
    height = np.where(moving, d * rate_hz / s, 0.0)
    return SampledPlan(d, height, m0, counts, rate_hz, total, limits)


def edge_cdf(boxes: tuple[int, ...]) -> np.ndarray:
    """Cumulative of the moving-average kernel of these boxes, from 0 to exactly 1 (Eq. 10).

    Element k is the fraction of the edge done after k samples. Each box is a running sum of m
    samples, y[k] = S[k] − S[k − m] with S the cumulative sum (Eq. 10 multiplied through by m):
    O(Σm) integer work, exact because every sum stays below Πm ≤ 2⁵³ (:func:`realize`).
    """
    boxes = tuple(int(m) for m in boxes if m > 1)
    kernel = np.zeros(sum(boxes) - len(boxes) + 1, dtype=np.int64)
    kernel[0] = 1
    for m in boxes:
        np.cumsum(kernel, out=kernel)
        kernel[m:] -= kernel[:-m].copy()
    cdf = np.empty(kernel.size + 1)
    cdf[0] = 0.0
    np.cumsum(kernel, out=kernel)
    np.divide(kernel, kernel[-1], out=cdf[1:])
    return cdf


def unit_velocity(rise: np.ndarray, fall: np.ndarray, rectangle: int,
                  samples: np.ndarray) -> np.ndarray:
    """Velocity of unit height at these samples: C_I[k] − C_II[k − m0], each cdf held at its
    ends (Eqs. 10, 19). The one formula both generators evaluate, so their samples agree."""
    return rise[np.minimum(samples, rise.size - 1)] \
        - fall[np.clip(samples - rectangle, 0, fall.size - 1)]


def offline_samples(plan: SampledPlan) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Offline generator: position, velocity, acceleration and jerk, each (n_samples, n_cables).

    Cables that share counts and rectangle (every cable under phase synchronization) share
    one unit-height shape, derived once and scaled by each cable's height.
    """
    n, c = plan.n_samples, plan.n_cables
    check_profile_size(n, c)
    k = np.arange(n)
    out = None
    for (rising, falling, m0), cables in edge_groups(plan).items():
        height = plan.height[cables]
        if not height.any():
            continue
        velocity = unit_velocity(edge_cdf(rising), edge_cdf(falling), m0, k)
        position, acceleration, jerk = derive(velocity, plan.period)
        scaled = [scale_unit(unit[:, None], height)
                  for unit in (position, velocity, acceleration, jerk)]
        if len(cables) == c:
            return tuple(scaled)
        if out is None:
            out = tuple(np.zeros((n, c)) for _ in range(4))
        for array, part in zip(out, scaled):
            array[:, cables] = part
    return out if out is not None else tuple(np.zeros((n, c)) for _ in range(4))


def scale_unit(unit: np.ndarray, height: np.ndarray, out: np.ndarray | None = None
               ) -> np.ndarray:
    """unit × height (broadcast), with +0.0 for zero: a negative height would give −0.0,
    printed "-0". The one scaling both generators apply, so that their samples agree."""
    out = np.multiply(unit, height, out=out)
    out += 0.0
    return out


def edge_groups(plan: SampledPlan) -> dict[tuple, list[int]]:
    """Cables by (rising edge's boxes, falling edge's boxes, rectangle): cables in one group
    share their unit-height shape."""
    groups: dict[tuple, list[int]] = {}
    for i in range(plan.n_cables):
        key = (plan.counts.rising_edge(i), plan.counts.falling_edge(i), int(plan.rectangle[i]))
        groups.setdefault(key, []).append(i)
    return groups


def derive(velocity: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, acceleration and jerk of velocity samples (sample 0 at rest)."""
    position = np.cumsum(velocity, axis=0) * period
    acceleration = np.diff(velocity, axis=0, prepend=0.0) / period
    jerk = np.diff(acceleration, axis=0, prepend=0.0) / period
    return position, acceleration, jerk


def _count(n: float) -> str:
    """A sample count for a message: with thousands separators, or in powers of ten when huge."""
    return f"{int(n):,}" if n < 1e12 else f"{n:.3g}"


def sampling_period(rate_hz: float, limits: MoveLimits | None = None) -> float:
    """The sampling period of a rate (finite, > 0 Hz) that resolves the jerk phase of the
    limits, if given: a_max/j_max (each side) must span ≥ one sample."""
    period = 1.0 / check_positive("rate", rate_hz, "Hz")
    if limits is None:
        return period
    shortest = min(limits.a_max / limits.j_max, limits.a_dec / limits.j_dec)
    if shortest < period * (1 - 1e-9):
        need = math.ceil(1.0 / shortest)
        raise InputError(
            f"a rate of {1 / period:g} Hz is too low for the limits: the jerk phase "
            f"a_max/j_max = {shortest:g} s is shorter than one sample ({period:g} s); "
            f"use a rate of at least {need:g} Hz or a lower j_max")
    return period

