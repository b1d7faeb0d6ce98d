"""The planners by name, behind one request type (used by ``plan move`` and ``plan batch``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.errors import InputError
from cdmtool.planning.baselines import (
    JacobianSettings,
    jacobian_profile,
    ruckig_profile,
)
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.discrete import sampling_period
from cdmtool.planning.limits import MoveLimits, as_displacements
from cdmtool.planning.profile import Profile
from cdmtool.planning.shaping import check_suppress_hz
from cdmtool.planning.sync import check_sync

METHODS = ("convolution", "ruckig", "jacobian")


@dataclasses.dataclass(frozen=True)
class MoveRequest:
    """One move to plan: signed displacements (mm, one per cable) and how to plan them."""

    displacements: np.ndarray
    limits: MoveLimits
    rate_hz: float = 1000.0
    sync: str = "phase"
    suppress_hz: float | None = None
    jacobian: JacobianSettings = JacobianSettings()

    def __post_init__(self) -> None:
        object.__setattr__(self, "displacements", as_displacements(self.displacements))
        sampling_period(self.rate_hz, self.limits)
        check_sync(self.sync)
        if self.suppress_hz is not None:
            check_suppress_hz(self.suppress_hz, self.rate_hz)


def check_methods(method: str, compare: tuple[str, ...] = ()) -> None:
    for name in (method, *compare):
        if name not in METHODS:
            raise InputError(f"unknown method {name!r} (choose from {', '.join(METHODS)})")


def profile_by_method(method: str, request: MoveRequest) -> Profile:
    """The profile of ``request`` by ``method`` (convolution, ruckig or jacobian)."""
    check_methods(method)
    if method == "convolution":
        return convolution_profile(request.displacements, request.limits, request.rate_hz,
                            request.sync, request.suppress_hz)
    if request.suppress_hz is not None and method != "convolution":
        raise InputError("vibration suppression (--suppress-hz) applies to the convolution "
                         f"planner only, not to {method}")
    if method == "ruckig":
        return ruckig_profile(request.displacements, request.limits, request.rate_hz,
                              request.sync)
    return jacobian_profile(request.displacements, request.limits, request.rate_hz,
                            request.jacobian)


def plan_with_comparison(method: str, compare: tuple[str, ...], request: MoveRequest
                     ) -> tuple[Profile, dict[str, Profile]]:
    """The main profile and one per compared method (vibration suppression only on ours)."""
    check_methods(method, compare)
    main = profile_by_method(method, request)
    plain = dataclasses.replace(request, suppress_hz=None)
    others = {name: profile_by_method(name, request if name == "convolution" else plain)
              for name in compare if name != method}
    return main, others
