"""Kinematic limits of a cable move (Eqs. 11–14) and the displacements it is asked for.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.errors import InputError
from cdmtool.params import check_finite, check_params, param


#: every limit and coefficient lies within [1e-9, 1e9] of its unit: beyond, the planner's
#: squares and products leave floating point (and no drive comes near)
LIMIT_RANGE = (1e-9, 1e9)


def _limit(default: float, unit: str, doc: str) -> float:
    return param(default, unit, doc, minimum=LIMIT_RANGE[0], maximum=LIMIT_RANGE[1])


@dataclasses.dataclass(frozen=True)
class MoveLimits:
    """Kinematic limits of one cable move (Eqs. 11–14); units at the cable (slider)."""

    v_max: float = _limit(6.0, "mm/s", "maximum cable velocity (v_max, Eq. 11); the RM2006 "
                            "with a 1 mm lead reaches about 6.9 mm/s at rated speed")
    a_max: float = _limit(20.0, "mm/s²", "maximum acceleration on the acceleration side (a_max)")
    j_max: float = _limit(200.0, "mm/s³", "maximum jerk on the acceleration side (j_max)")
    k_a: float = _limit(1.0, "", "deceleration coefficient K_a (Eq. 13): the deceleration "
                          "side is limited to a_max/K_a")
    k_j: float = _limit(1.0, "", "jerk coefficient K_j (Eq. 14): the deceleration side's jerk "
                          "is limited to j_max/K_j")

    def __post_init__(self) -> None:
        check_params(self)

    @property
    def a_dec(self) -> float:
        """Deceleration limit a_max/K_a (Eq. 13)."""
        return self.a_max / self.k_a

    @property
    def j_dec(self) -> float:
        """Deceleration-side jerk limit j_max/K_j (Eq. 14)."""
        return self.j_max / self.k_j

    @property
    def symmetric(self) -> bool:
        return self.k_a == 1.0 and self.k_j == 1.0


def displacement_array(displacement: object) -> np.ndarray:
    """Displacements as a float array of shape (n,), n ≥ 1, or :class:`InputError`; not yet
    checked to be finite (see :func:`check_displacements`)."""
    d = np.atleast_1d(np.asarray(displacement, dtype=float))
    if d.ndim != 1 or d.size == 0:
        raise InputError("give at least one displacement")
    return d


def check_displacements(d: np.ndarray) -> np.ndarray:
    """``d`` if every displacement is finite, else :class:`InputError` naming the first cable
    that is not."""
    return check_finite(d, lambda i: f"displacement of cable {i[0] + 1:02d}")


def as_displacements(displacement: object) -> np.ndarray:
    """Displacements as a finite float array of shape (n,), or :class:`InputError`."""
    d = displacement_array(displacement)
    check_displacements(d)
    return d
