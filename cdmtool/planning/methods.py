"""The planners by name, behind one request type (used by ``plan move`` and ``plan batch``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping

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
    jacobian: JacobianSettings = dataclasses.field(default_factory=JacobianSettings)
    #: the drive's fastest slider speed (mm/s: the motor's, :func:`cdmtool.model.parameters.
    #: motor_speed_limit`); a profile faster than it is refused at plan time, as `sim run`
    #: and `stream` would refuse it
    drive_speed_limit: float = math.inf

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


def check_drive_speed(profile: Profile, speed_limit: float) -> None:
    """Every sample of ``profile`` within the drive's fastest slider speed (mm/s), else an
    :class:`InputError` naming the cable, its peak and the limit (the profile file would be
    refused by `sim run` and `stream`)."""
    peaks = np.abs(profile.velocity).max(axis=0) if profile.n_samples else np.zeros(0)
    over = np.flatnonzero(peaks > speed_limit)
    if over.size:
        c = int(over[np.argmax(peaks[over])])
        raise InputError(f"cable {c + 1:02d} would move at {peaks[c]:.4g} mm/s, beyond the "
                         f"motor's {speed_limit:.4g} mm/s (its no-load speed, from arm.motor): "
                         f"lower v_max (--vmax, or planner.limits.v_max in the config) to "
                         f"at most "
                         f"{math.floor(speed_limit * 1000) / 1000:g} mm/s")


def profile_by_method(method: str, request: MoveRequest) -> Profile:
    """The profile of ``request`` by ``method`` (convolution, ruckig or jacobian), checked
    against the drive's speed (:func:`check_drive_speed`)."""
    profile = _plan(method, request)
    check_drive_speed(profile, request.drive_speed_limit)
    return profile


def _plan(method: str, request: MoveRequest) -> Profile:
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


@dataclasses.dataclass(frozen=True)
class Comparison(Mapping[str, Profile]):
    """The compared methods' outcomes in the order asked: a profile, or why the method could not
    plan the move (the Jacobian baseline not converging in time, say). As a mapping it holds
    the planned profiles only."""

    outcomes: dict[str, Profile | str] = dataclasses.field(default_factory=dict)

    @property
    def failures(self) -> dict[str, str]:
        """Method → the error message of each compared method that failed."""
        return {name: o for name, o in self.outcomes.items() if isinstance(o, str)}

    def _profiles(self) -> dict[str, Profile]:
        return {name: o for name, o in self.outcomes.items() if isinstance(o, Profile)}

    def __getitem__(self, name: str) -> Profile:
        return self._profiles()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._profiles())

    def __len__(self) -> int:
        return len(self._profiles())


def plan_with_comparison(method: str, compare: tuple[str, ...], request: MoveRequest
                         ) -> tuple[Profile, Comparison]:
    """The main profile and the compared methods' (vibration suppression only on ours).

    A compared method that cannot plan the move is reported in the comparison and does not
    stop the others; the main method failing is an error.
    """
    check_methods(method, compare)
    main = profile_by_method(method, request)
    plain = dataclasses.replace(request, suppress_hz=None)
    outcomes: dict[str, Profile | str] = {}
    for name in compare:
        if name == method or name in outcomes:
            continue
        try:
            outcomes[name] = profile_by_method(name, request if name == "convolution" else plain)
        except InputError as e:
            outcomes[name] = str(e)
    return main, Comparison(outcomes)
