"""Why a closed-loop run must stop at this tick — one definition for ``sim run`` and ``stream``.

A run on the motors (:mod:`cdmtool.runtime.stream`) and a simulated run
(:mod:`cdmtool.runtime.simulate`, inside the compiled chunk of :func:`cdmtool.runtime.loop.
run_ticks`) check every tick with the same kernel, :func:`within_limits`, against the same
:class:`RunLimits` (``arm.*`` and ``[stream]``), and a tick that is not within them is named by
the same :func:`limit_fault`, so that ``sim run`` stops where ``stream`` would, with the same
reason. The checks, in the order a fault is named:

1. feedback and tension received within ``stream.feedback_timeout_s`` (always, in simulation);
2. no tension above ``arm.max_tension``, no slider beyond ``±arm.slider_travel``;
3. no cable slack: no tension below ``stream.slack_tension``;
4. no reported torque current beyond ``stream.max_reported_current``;
5. no slider faster than ``stream.max_speed_factor`` × the motor's speed
   (:func:`~cdmtool.model.parameters.motor_speed_limit`);
6. no joint beyond ``arm.joint_limits_deg`` — where the joints are known: the simulated arm's
   (the real arm measures no joint angle; there a joint at its stop shows as a tension or a
   slack cable, which 2–3 catch).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from cdmtool.control.velocity import C610_COUNTS_PER_A
from cdmtool.model.parameters import motor_speed_limit

#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("within_limits",)
#: the order of :attr:`RunLimits.bounds`
TIMEOUT, MAX_TENSION, SLACK_TENSION, TRAVEL, SPEED, MAX_CURRENT = range(6)


@dataclasses.dataclass(frozen=True)
class RunLimits:
    """The limits a run stops on (see the module doc); currents in C610 counts."""

    feedback_timeout_s: float
    max_tension: float
    slack_tension: float
    slider_travel: float
    speed_limit: float
    max_current_counts: float
    #: rad, one per joint
    joint_limits: np.ndarray

    @classmethod
    def of(cls, config, settings=None) -> RunLimits:
        """The limits of ``config`` (``arm`` and ``settings``, default ``config.stream``)."""
        settings = config.stream if settings is None else settings
        arm = config.arm
        return cls(settings.feedback_timeout_s, float(arm.max_tension),
                   settings.slack_tension, float(arm.slider_travel),
                   settings.max_speed_factor * motor_speed_limit(arm.motor),
                   settings.max_reported_current * C610_COUNTS_PER_A,
                   np.asarray(arm.joint_limits, dtype=float))

    @property
    def bounds(self) -> np.ndarray:
        """The scalar limits as :func:`within_limits` takes them (TIMEOUT, MAX_TENSION, …)."""
        return np.array([self.feedback_timeout_s, self.max_tension, self.slack_tension,
                         self.slider_travel, self.speed_limit, self.max_current_counts])


#: what a feedback timeout means, and the setting to change, in the stop reason
FEEDBACK_CAUSE = ("the ESC stopped answering or its frames were lost on the bus — or, where "
                  "the machine is shared, this process or the emulated arm was held that long "
                  "(then raise stream.feedback_timeout_s: 0.2 s with --sim)")

def within_limits(received_at, tension_received_at, tension, x, v, current, now, bounds,
                  joints, joint_limits) -> bool:
    """Whether every cable is within ``bounds`` (:attr:`RunLimits.bounds`) at ``now`` (kernel):
    feedback and tension received within the timeout, slack ≤ tension ≤ max, |x| ≤ travel,
    |v| ≤ speed, |current| ≤ max current, and every joint of ``joints`` (none: not known)
    within ±``joint_limits``. A NaN (never received) is not within."""
    timeout, max_tension, slack = bounds[TIMEOUT], bounds[MAX_TENSION], bounds[SLACK_TENSION]
    travel, speed, max_current = bounds[TRAVEL], bounds[SPEED], bounds[MAX_CURRENT]
    for c in range(tension.shape[0]):
        if not (now - received_at[c] <= timeout and now - tension_received_at[c] <= timeout
                and slack <= tension[c] <= max_tension and abs(x[c]) <= travel
                and abs(v[c]) <= speed and abs(current[c]) <= max_current):
            return False
    for j in range(joints.shape[0]):
        if not abs(joints[j]) <= joint_limits[j]:
            return False
    return True


#: no joint known (a run on the motors)
NO_JOINTS = np.zeros(0)


def _cable(c: int) -> str:
    return f"cable {c + 1:02d}"


def limit_fault(limits: RunLimits, tension: np.ndarray, x: np.ndarray, v: np.ndarray,
                current: np.ndarray, *, received_at: np.ndarray | None = None,
                tension_received_at: np.ndarray | None = None, now: float = 0.0,
                joints: np.ndarray = NO_JOINTS,
                describe: Callable[[int], str] = _cable, within=within_limits) -> str:
    """Why the run must stop now, or "" (see the module doc for the order). The common case —
    all within limits — is one pass of ``within`` (:func:`within_limits`, compiled where the
    caller passes it so); the message is made only when a check fails. ``received_at`` and
    ``tension_received_at``: when each motor's feedback and each cable's tension came (the
    clock of ``now``; default: just now, as in simulation); ``describe(c)``: how a motor is
    named in a feedback fault."""
    fresh = None
    if received_at is None or tension_received_at is None:
        fresh = np.full(tension.shape[0], now)
    received_at = fresh if received_at is None else received_at
    tension_received_at = fresh if tension_received_at is None else tension_received_at
    if within(received_at, tension_received_at, tension, x, v, current, now, limits.bounds,
              joints, limits.joint_limits):
        return ""
    timeout = limits.feedback_timeout_s
    age = np.where(np.isfinite(received_at), now - received_at, np.inf)
    if age.max() > timeout:
        c = int(np.argmax(age))
        return (f"feedback lost from {describe(c)} for {age[c] * 1e3:.1f} ms (limit "
                f"stream.feedback_timeout_s = {timeout * 1e3:g} ms): " + FEEDBACK_CAUSE)
    age = np.where(np.isfinite(tension_received_at), now - tension_received_at, np.inf)
    if age.max() > timeout:
        c = int(np.argmax(age))
        return (f"tension of cable {c + 1:02d} not received for {age[c] * 1e3:.1f} ms (limit "
                f"stream.feedback_timeout_s = {timeout * 1e3:g} ms): "
                + FEEDBACK_CAUSE.replace("the ESC", "the sensor"))
    if tension.max() > limits.max_tension:
        c = int(np.argmax(tension))
        return (f"cable {c + 1:02d} tension {tension[c]:.1f} N above arm.max_tension "
                f"{limits.max_tension:g} N")
    if max(x.max(), -x.min()) > limits.slider_travel:
        c = int(np.argmax(np.abs(x)))
        return (f"cable {c + 1:02d} slider at {x[c]:.2f} mm, beyond arm.slider_travel "
                f"±{limits.slider_travel:g} mm")
    if not tension.min() >= limits.slack_tension:
        c = int(np.nanargmin(tension)) if np.isfinite(tension).any() else 0
        return (f"cable {c + 1:02d} slack: tension {tension[c]:.2f} N below "
                f"stream.slack_tension {limits.slack_tension:g} N")
    reported = np.abs(current)
    if reported.max() > limits.max_current_counts:
        c = int(np.argmax(reported))
        return (f"{describe(c)} reports {current[c] / C610_COUNTS_PER_A:+.2f} A, beyond "
                f"stream.max_reported_current {limits.max_current_counts / C610_COUNTS_PER_A:g} A")
    fastest = np.abs(v)
    if fastest.max() > limits.speed_limit:
        c = int(np.argmax(fastest))
        return (f"cable {c + 1:02d} slider at {v[c]:+.2f} mm/s, beyond "
                f"{limits.speed_limit:.2f} mm/s (stream.max_speed_factor × the motor's limit)")
    if joints.size:
        beyond = np.abs(joints) - limits.joint_limits[:joints.size]
        j = int(np.argmax(beyond))
        if not beyond[j] <= 0.0:
            return (f"joint {j + 1} at {math.degrees(joints[j]):+.1f}°, beyond "
                    f"arm.joint_limits_deg ±{math.degrees(limits.joint_limits[j]):g}°")
    # the compiled check said "not within" and no limit above says why: a reading that is not
    # a number (every comparison with NaN is false), never a run that goes on
    readings = np.concatenate([tension, x, v, current, joints]).astype(float)
    finite = np.isfinite(readings)
    if finite.all():
        return ""
    bad = int(np.flatnonzero(~finite)[0])
    names = ("tension", "slider position", "slider speed", "reported current", "joint angle")
    sizes = np.cumsum([tension.size, x.size, v.size, current.size, joints.size])
    kind = int(np.searchsorted(sizes, bad, side="right"))
    index = bad - (int(sizes[kind - 1]) if kind else 0)
    what = f"joint {index + 1}" if kind == 4 else f"cable {index + 1:02d}"
    return f"{what}: its {names[kind]} is not a number ({readings[bad]})"
