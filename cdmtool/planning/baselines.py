"""The planners the convolution planner is compared against, returning the same Profile.

- ruckig: time-optimal jerk-limited trajectories (same limits; ruckig cannot give the
  deceleration side its own jerk, so K_j is ignored there and a note says so).
- the iterative Jacobian method the paper compares against (Fig. 5a): each cable's velocity is
  proportional to its remaining length error, clipped to v_max, so the velocity jumps at the
  start and the acceleration spikes.

Their samples mean what the convolution planner's do (:mod:`cdmtool.planning.discrete`):
sample 0 at rest at t = 0, sample i the mean velocity of the method's motion over
((i−1)·t_s, i·t_s] and its position at i·t_s (the running sum of the velocities), acceleration
and jerk backward differences, and samples at rest at the end until all three are zero. As
every profile's, sample i then holds over [i·t_s, (i+1)·t_s) (:class:`~cdmtool.planning.
profile.Profile`): played, the method's motion runs one period later.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import ruckig

from cdmtool.errors import InputError
from cdmtool.params import check_params, positive
from cdmtool.planning.continuous import case_names
from cdmtool.planning.discrete import check_profile_size, derive, sampling_period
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
    try:
        result = otg.calculate(ruckig_input(displacement, limits, sync, period is not None),
                               trajectory)
    except ruckig.RuckigError as e:  # its message: "[ruckig] error in step 1, dof: 0 input: …"
        why = str(e).strip().splitlines()[0].removeprefix("[ruckig] ").split(" input:")[0]
        raise InputError(f"ruckig could not plan this move ({why})") from None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise InputError(f"ruckig could not plan this move ({result.name})")
    return trajectory


def _displacement_basis(tau: np.ndarray) -> np.ndarray:
    """Rows [τ, τ²/2, τ³/6]: times (v, a, j) of a phase, the displacement after τ in it."""
    return np.column_stack((tau, tau ** 2 / 2, tau ** 3 / 6))


def _mean_velocity_basis(tau: np.ndarray, period: float) -> np.ndarray:
    """Rows [1, τ − h/2, τ²/2 − τ·h/2 + h²/6]: times (v, a, j), the mean velocity over
    (τ − h, τ] within one phase of constant jerk (h = period), with nothing to cancel."""
    return np.column_stack((np.ones(tau.size), tau - period / 2,
                            tau ** 2 / 2 - tau * period / 2 + period ** 2 / 6))


def ruckig_samples(trajectory: ruckig.Trajectory, target: np.ndarray, period: float,
                   n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions at t = i·period and mean velocities over ((i−1)·period, i·period] of a
    rest-to-rest trajectory, every sample at once, from its phases of constant jerk.

    This evaluates what ``Trajectory.at_time`` does: in phase k of a DoF (from its start t_k),
    p = p_k + v_k·τ + a_k·τ²/2 + j_k·τ³/6 with τ = t − t_k; after its last phase the DoF rests on
    its target. (A move from rest has no brake pre-trajectory.) The samples of a phase are a
    contiguous block, computed as one product of matrices; a sample whose interval is in one phase
    gets its mean velocity in closed form, one that straddles phases the difference of its
    positions, phase state and polynomial apart, so that a long move's position does not cancel
    digits. DoFs with the same phase times (all under phase synchronization) go together.
    """
    times = np.arange(n_samples) * period
    position = np.empty((n_samples, target.size))
    velocity = np.empty((n_samples, target.size))
    groups: dict[tuple[float, ...], list[int]] = {}
    for dof, phases in enumerate(trajectory.profiles[0]):
        groups.setdefault(tuple(phases.t), []).append(dof)
    for durations, dofs in groups.items():
        phases = [trajectory.profiles[0][dof] for dof in dofs]
        ends = np.cumsum(durations)  # ruckig's t_sum
        starts = np.concatenate(([0.0], ends))  # the last: at rest on the target
        # the first sample of each phase; at rest from the end on (a Discrete duration ends on
        # a sample, to rounding)
        rest = int(np.searchsorted(times, ends[-1] - 1e-9 * period))
        first = np.minimum(np.searchsorted(times, starts), rest)
        first[-1] = rest
        state = np.zeros((starts.size, 4, len(dofs)))  # (phase, p v a j, dof)
        for name, row in zip("pvaj", state.transpose(1, 0, 2)):
            row[:-1] = np.array([getattr(ph, name)[:len(durations)] for ph in phases]).T
        state[-1, 0] = target[dofs]
        together = len(dofs) == target.size  # write in place, else into a block of columns
        pos = position if together else np.empty((n_samples, len(dofs)))
        vel = velocity if together else np.empty((n_samples, len(dofs)))
        previous = None  # (phase, τ) of the sample before the current block
        for k in range(starts.size):
            lo = int(first[k])
            hi = int(first[k + 1]) if k + 1 < starts.size else n_samples
            if lo >= hi:
                continue
            tau = np.arange(hi - lo) * period + (times[lo] - starts[k])
            p, coefficients = state[k, 0], state[k, 1:]
            # einsum, not matmul: BLAS threads only wait on a shared machine
            np.einsum("ij,jk->ik", _displacement_basis(tau), coefficients, out=pos[lo:hi])
            pos[lo:hi] += p
            np.einsum("ij,jk->ik", _mean_velocity_basis(tau[1:], period), coefficients,
                      out=vel[lo + 1:hi])
            if previous is None:
                vel[lo] = 0.0
            else:
                k0, tau0 = previous
                moved = (_displacement_basis(tau[:1]) @ coefficients
                         - _displacement_basis(np.array([tau0])) @ state[k0, 1:])[0]
                vel[lo] = ((p - state[k0, 0]) + moved) / period
            previous = (k, tau[-1])
        if not together:
            position[:, dofs], velocity[:, dofs] = pos, vel
    return position, velocity


def ruckig_profile(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
                   sync: str = "phase") -> Profile:
    """ruckig's time-optimal profile (Discrete duration) sampled at ``rate_hz`` with the
    convolution planner's column semantics (docs/planner.md, "Sampled profiles"): its exact position at
    each sample instant, the mean velocity over each sample, and backward differences."""
    d = as_displacements(displacement)
    period = sampling_period(rate_hz)
    continuous = ruckig_trajectory(d, limits, sync).duration
    trajectory = ruckig_trajectory(d, limits, sync, period)
    # the last sample in motion ends the trajectory; 3 more bring velocity, acceleration
    # and jerk (backward differences) to rest
    n = math.ceil(trajectory.duration / period - 1e-9) + 4
    check_profile_size(n, d.size)
    position, velocity = ruckig_samples(trajectory, d, period, n)
    _, acceleration, jerk = derive(velocity, period)
    details = {"sync": sync, "discrete_duration_s": trajectory.duration}
    if limits.k_j != 1.0:
        details["notes"] = ["ruckig has one jerk limit per DoF: K_j is ignored, both sides use j_max"]
    return Profile("ruckig", period, position, velocity, acceleration, jerk, d,
                   case_names(d, limits), continuous_duration=continuous, details=details,
                   sample_rate_hz=rate_hz)


@dataclasses.dataclass(frozen=True)
class JacobianSettings:
    """The iterative Jacobian baseline (the paper's Fig. 5a)."""

    gain: float = positive(2.0, "1/s", "velocity per unit of remaining length error")
    tolerance: float = positive(0.001, "mm", "a cable stops once its error is below this")
    max_duration: float = positive(600.0, "s", "give up if the cables have not converged by then")

    def __post_init__(self) -> None:
        check_params(self)


def _decay_steps(start: float, tolerance: float, ratio: float) -> float:
    """Steps of e ← ratio·e from ``start`` until e < ``tolerance`` (inf if it never gets there),
    to a step (the caller counts exactly)."""
    if start < tolerance:
        return 0.0
    if ratio <= 0.0:
        return 1.0
    if ratio >= 1.0:
        return math.inf
    return math.floor(math.log(tolerance / start) / math.log(ratio)) + 1.0


def _jacobian_steps(error: float, v_max: float, settings: JacobianSettings, period: float,
                    ramp: np.ndarray) -> tuple[int, np.ndarray] | None:
    """One cable of the recursion x_{k+1} = x_k + clip(g·(D − x_k), ±v_max)·t_s in closed form,
    for an initial error ``error`` ≥ 0: how many steps it runs at v_max, then the errors before
    each step of the geometric decay e_{k+j} = e_k·(1 − g·t_s)^j and the error after the last.

    ``ramp`` holds x_k while at v_max, summed step by step as the recursion does (k·v·t_s would
    round differently), so that the decisions fall on the same samples. None if the error
    never decays below the tolerance.
    """
    g, tol = settings.gain, settings.tolerance

    def at_vmax(k: int) -> bool:
        e = error - ramp[k]
        return bool(e >= tol and g * e >= v_max)

    # ramp is increasing: the last step at v_max is found by bisection, then checked exactly
    clipped = int(np.searchsorted(ramp, error - max(tol, v_max / g), side="right"))
    clipped = min(clipped, ramp.size - 1)
    while clipped > 0 and not at_vmax(clipped - 1):
        clipped -= 1
    while at_vmax(clipped):
        clipped += 1
    start = error - ramp[clipped]
    ratio = 1.0 - g * period
    steps = _decay_steps(start, tol, ratio)
    if steps == math.inf:
        return None
    decay = start * ratio ** np.arange(int(steps) + 3)
    return clipped, decay[:int(np.count_nonzero(decay >= tol)) + 1]


def jacobian_profile(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
                     settings: JacobianSettings = JacobianSettings()) -> Profile:
    """The iterative Jacobian method: v = clip(gain·(D − X), ±v_max) every sample, until the
    error is below the tolerance; computed in closed form per cable (:func:`_jacobian_steps`).

    Only v_max of the limits applies: the method knows no acceleration or jerk.
    """
    d = as_displacements(displacement)
    period = sampling_period(rate_hz)
    g, v_max = settings.gain, limits.v_max
    if g * period > 1.0:
        raise InputError(f"jacobian gain {g:g}/s is too high for {rate_hz:g} Hz: "
                         f"gain × period must be ≤ 1")
    in_time = int(settings.max_duration / period)
    not_converged = InputError(f"the jacobian baseline did not converge within "
                               f"{settings.max_duration:g} s (raise jacobian.max_duration or "
                               "the gain)")
    # an estimate first (v_max while the error is above v_max/g, then the decay from there),
    # so that a move it cannot finish or hold allocates nothing
    largest = float(np.abs(d).max())
    running = max(0.0, (largest - v_max / g) / (v_max * period))
    estimate = running + _decay_steps(min(largest, v_max / g), settings.tolerance, 1.0 - g * period)
    if estimate > in_time + 4:
        raise not_converged
    check_profile_size(math.floor(estimate), d.size)
    ramp = np.concatenate(([0.0], np.cumsum(np.full(math.ceil(running) + 3, v_max * period))))
    steps = [_jacobian_steps(abs(x), v_max, settings, period, ramp) for x in d]
    if any(s is None for s in steps):
        raise not_converged
    total = max(clipped + decay.size - 1 for clipped, decay in steps)
    if total > in_time:
        raise not_converged
    # sample 0 at rest, the moving samples, then 3 to rest: zero velocity, acceleration, jerk
    n = total + 4
    check_profile_size(n, d.size)
    velocity = np.zeros((d.size, n))  # a row per cable while filling, contiguous
    position = np.zeros((d.size, n))
    for i, (clipped, decay) in enumerate(steps):
        sign = math.copysign(1.0, d[i])
        end = clipped + decay.size  # the first sample after the move
        velocity[i, 1:clipped + 1] = sign * v_max
        position[i, 1:clipped + 1] = sign * ramp[1:clipped + 1]
        np.multiply(decay[:-1], sign * g, out=velocity[i, clipped + 1:end])
        np.subtract(abs(d[i]), decay[1:], out=position[i, clipped + 1:end])
        position[i, clipped + 1:end] *= sign
        position[i, end:] = position[i, end - 1]
    velocity, position = np.ascontiguousarray(velocity.T), np.ascontiguousarray(position.T)
    _, acceleration, jerk = derive(velocity, period)
    return Profile("jacobian", period, position, velocity, acceleration, jerk, d,
                   case_names(d, limits), details={"gain_per_s": g,
                                                   "tolerance_mm": settings.tolerance},
                   sample_rate_hz=rate_hz)
