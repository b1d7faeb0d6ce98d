"""The planners the convolution planner is compared against, returning the same Profile.

- ruckig: time-optimal jerk-limited trajectories (same limits; ruckig cannot give the
  deceleration side its own jerk, so K_j is ignored there and a note says so).
- the iterative Jacobian method the paper compares against (Fig. 5a): each cable's velocity is
  proportional to its remaining length error, clipped to v_max, so the velocity jumps at the
  start and the acceleration spikes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import ruckig

from cdmtool.errors import InputError
from cdmtool.params import check_params, positive
from cdmtool.planning.continuous import case_names
from cdmtool.planning.discrete import MAX_PROFILE_VALUES, derive, sampling_period
from cdmtool.planning.limits import MoveLimits, as_displacements
from cdmtool.planning.profile import Profile
from cdmtool.planning.sync import check_sync

_RUCKIG_SYNC = {
    "phase": ruckig.Synchronization.Phase,
    "time": ruckig.Synchronization.Time,
    "none": ruckig.Synchronization.No,
}


def ruckig_input(displacement: np.ndarray, limits: MoveLimits, sync: str = "phase",
                 discrete: bool = False) -> ruckig.InputParameter:
    """ruckig's input for rest-to-rest moves under our limits.

    ruckig has one jerk limit per DoF; the deceleration limit a_max/K_a goes to
    min_acceleration or max_acceleration depending on the move's direction.
    """
    check_sync(sync)
    n = displacement.size
    inp = ruckig.InputParameter(n)
    inp.current_position = [0.0] * n
    inp.target_position = [float(x) for x in displacement]
    inp.max_velocity = [limits.v_max] * n
    inp.max_acceleration = [limits.a_max if x >= 0 else limits.a_dec for x in displacement]
    inp.min_acceleration = [-limits.a_dec if x >= 0 else -limits.a_max for x in displacement]
    inp.max_jerk = [limits.j_max] * n
    inp.synchronization = _RUCKIG_SYNC[sync]
    if discrete:
        inp.duration_discretization = ruckig.DurationDiscretization.Discrete
    return inp


def ruckig_trajectory(displacement: np.ndarray, limits: MoveLimits, sync: str = "phase",
                      period: float | None = None) -> ruckig.Trajectory:
    """ruckig's trajectory; with a period, its duration is a whole number of periods."""
    n = displacement.size
    otg = ruckig.Ruckig(n) if period is None else ruckig.Ruckig(n, period)
    trajectory = ruckig.Trajectory(n)
    result = otg.calculate(ruckig_input(displacement, limits, sync, period is not None),
                           trajectory)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise InputError(f"ruckig could not plan this move ({result.name})")
    return trajectory


def ruckig_profile(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
                   sync: str = "phase") -> Profile:
    """ruckig's time-optimal profile (Discrete duration) sampled at ``rate_hz``."""
    d = as_displacements(displacement)
    period = sampling_period(rate_hz)
    continuous = ruckig_trajectory(d, limits, sync).duration
    trajectory = ruckig_trajectory(d, limits, sync, period)
    n = math.ceil(trajectory.duration / period - 1e-9) + 2
    if n * d.size > MAX_PROFILE_VALUES:
        raise InputError(f"the profile would have {n:,} samples; lower --rate")
    # at and after its end the trajectory is at rest on the target
    position = np.tile(d, (n, 1))
    velocity = np.zeros((n, d.size))
    acceleration = np.zeros((n, d.size))
    for i in range(n):
        if i * period >= trajectory.duration:
            break
        position[i], velocity[i], acceleration[i] = trajectory.at_time(i * period)
    jerk = np.diff(acceleration, axis=0, prepend=0.0) / period
    details = {"sync": sync, "discrete_duration_s": trajectory.duration}
    if limits.k_j != 1.0:
        details["notes"] = ["ruckig has one jerk limit per DoF: K_j is ignored, both sides use j_max"]
    return Profile("ruckig", period, position, velocity, acceleration, jerk, d,
                   case_names(d, limits), continuous_duration=continuous, details=details)


@dataclasses.dataclass(frozen=True)
class JacobianSettings:
    """The iterative Jacobian baseline (the paper's Fig. 5a)."""

    gain: float = positive(2.0, "1/s", "velocity per unit of remaining length error")
    tolerance: float = positive(0.001, "mm", "a cable stops once its error is below this")
    max_duration: float = positive(600.0, "s", "give up if the cables have not converged by then")

    def __post_init__(self) -> None:
        check_params(self)


def jacobian_profile(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
                     settings: JacobianSettings = JacobianSettings()) -> Profile:
    """The iterative Jacobian method: v = clip(gain·(D − X), ±v_max) every sample.

    Only v_max of the limits applies: the method knows no acceleration or jerk.
    """
    d = as_displacements(displacement)
    period = sampling_period(rate_hz)
    if settings.gain * period > 1.0:
        raise InputError(f"jacobian gain {settings.gain:g}/s is too high for {rate_hz:g} Hz: "
                         f"gain × period must be ≤ 1")
    limit = int(settings.max_duration / period)
    position = [np.zeros(d.size)]
    velocity = [np.zeros(d.size)]
    x = np.zeros(d.size)
    while True:
        error = d - x
        active = np.abs(error) >= settings.tolerance
        if not active.any():
            break
        if len(velocity) > limit:
            raise InputError(f"the jacobian baseline did not converge within "
                             f"{settings.max_duration:g} s (raise jacobian.max_duration or the gain)")
        v = np.where(active, np.clip(settings.gain * error, -limits.v_max, limits.v_max), 0.0)
        x = x + v * period
        position.append(x)
        velocity.append(v)
    # to rest: zero velocity, then zero acceleration, then zero jerk
    position += [x, x, x]
    velocity += [np.zeros(d.size)] * 3
    vel = np.array(velocity)
    _, acceleration, jerk = derive(vel, period)
    return Profile("jacobian", period, np.array(position), vel, acceleration, jerk, d,
                   case_names(d, limits), details={"gain_per_s": settings.gain,
                            "tolerance_mm": settings.tolerance})
