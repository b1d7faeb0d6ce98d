"""``[stream]``: the safety limits and timing of a run on the motors (``cdmtool stream``)."""

from __future__ import annotations

import dataclasses

from cdmtool.params import check_params, param, positive

#: how the loop waits for its next deadline (:func:`cdmtool.runtime.realtime.resolve_pacing`)
PACINGS = ("auto", "spin", "sleep")


@dataclasses.dataclass(frozen=True)
class StreamSettings:
    """What stops a run (each ends with zero current to every motor) and how it is paced."""

    feedback_timeout_s: float = positive(0.010, "s", "longest time without a feedback frame "
                                         "from any motor before the run stops", maximum=1.0)
    slack_tension: float = param(2.0, "N", "a measured tension below this is a slack cable: "
                                 "the run stops", minimum=0.0)
    max_speed_factor: float = positive(1.2, "", "the run stops when a slider moves faster "
                                       "than this times the motor's speed limit (8.29 mm/s "
                                       "with the defaults; below 1 for a cautious run)",
                                       maximum=10.0)
    max_reported_current: float = positive(10.5, "A", "the run stops when a C610 reports a "
                                           "torque current above this (the C610 takes at most "
                                           "10 A; the reading is logged, never controlled on)",
                                           maximum=100.0)
    watchdog_s: float = positive(0.020, "s", "the watchdog (a thread outside the loop) sends "
                                 "zero current when no tick has finished for this long (a "
                                 "stalled loop)", maximum=1.0)
    tare_s: float = param(0.5, "s", "time at rest, zero current, before the move: the tare "
                          "of F_d = tare, and the check that every motor and sensor answers",
                          minimum=0.05, maximum=60.0)
    preflight_timeout_s: float = positive(1.0, "s", "how long pre-flight waits for every "
                                          "motor's feedback and every cable's tension",
                                          maximum=60.0)
    settle_s: float = param(0.5, "s", "time the loop holds the start before the move (the "
                            "impedance settles under the load, as in `sim run`) and the end "
                            "after it", minimum=0.0, maximum=3600.0)
    phase_probe_s: float = param(0.2, "s", "how long pre-flight watches the feedback "
                                 "arrive, to put the ticks just after it where it arrives at "
                                 "a common phase of the period (0: not watched)",
                                 minimum=0.0, maximum=10.0)
    deadline_miss_warn_rate: float = param(0.001, "", "a run that misses more than this "
                                           "fraction of its deadlines (0.001: 0.1 %) ends with "
                                           "a warning; the run itself is not stopped (the "
                                           "watchdog and the feedback timeout do that)",
                                           minimum=0.0, maximum=1.0)
    start_tolerance: float = param(10.0, "N", "pre-flight refuses the run when a cable's "
                                   "tension at rest differs by more than this from the model's "
                                   "at the profile's start (the arm is not where the profile "
                                   "starts: the C610s report no absolute slider position); "
                                   "a 100 g load the host is not told of shifts them by up "
                                   "to 7 N", minimum=0.0)
    listen_s: float = param(0.1, "s", "pre-flight listens at least this long, before any "
                            "current, for command frames (0x200, 0x1FF) that another host "
                            "sends: any such frame refuses the run", minimum=0.0, maximum=10.0)
    pacing: str = param("auto", "", "how the loop waits for its next tick: spin (busy-wait on "
                        "a core of its own: on time on a virtual machine, costs that core), "
                        "sleep (SCHED_FIFO and a short spin: one core, or a real-time kernel), "
                        "or auto (spin where the process may use two cores or more)",
                        choices=PACINGS)

    def __post_init__(self) -> None:
        check_params(self, "stream.")


#: the limits a run on the emulated arm (``stream --sim``) takes where the config does not set
#: them (configs/emulated-arm.toml holds the same values). The emulated arm is a Python process
#: on a shared machine: on a 2-core VM it is now and then held 50–130 ms, which the hardware's
#: 10 ms feedback timeout sees, rightly, as lost feedback; the stream's own process is held
#: 65–135 ms now and then, which the 20 ms watchdog sees as a stalled loop. C610s on a real bus
#: do not pause: the defaults above, for the motors, are unchanged.
EMULATED_ARM_LIMITS = {"feedback_timeout_s": 0.2, "watchdog_s": 0.2}


def with_emulated_arm_limits(settings: StreamSettings) -> StreamSettings:
    """``settings`` with :data:`EMULATED_ARM_LIMITS` (the base a ``--sim`` run's config is
    applied on)."""
    return dataclasses.replace(settings, **EMULATED_ARM_LIMITS)
