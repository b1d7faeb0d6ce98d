"""Closed-loop simulation: the impedance controller against the simulated arm, in simulated time.

:func:`simulate_run` rests the arm (with its load hung from the start, as in the paper) for
``settle_s``, plays the profile at the control rate, rests again, and returns every tick's values
(:class:`SimRun`); with ``log_path`` it writes the run log (MCAP: ticks, end points every
:data:`END_POINT_EVERY` ticks, events, the ``cdmtool`` metadata record, the profile and the
config as attachments). The plant is seen only through the hardware's readings
(:mod:`cdmtool.runtime.plant`), and each tick goes through :class:`~cdmtool.runtime.loop.
ClosedLoop`, the tick the motors on CAN use too.

Safety: however the run ends — done, a fault, an exception, Ctrl-C — the last command is zero
current to every motor (the screws self-lock), a ``stop`` event gives the reason, and the log
is closed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdmtool.control.controller import ImpedanceController
from cdmtool.errors import InputError
from cdmtool.io.config import Config
from cdmtool.model.parameters import N_CABLES
from cdmtool.model.poses import holding_slider_positions
from cdmtool.params import check_integer, check_nonnegative, check_number
from cdmtool.planning.profile import Profile
from cdmtool.runtime.loop import ClosedLoop
from cdmtool.runtime.plant import SimulatedArm
from cdmtool.runtime.session import (
    CONTROL_RATE_HZ,
    Tare,
    check_fault,
    open_run_log,
    resolve_desired_tension,
    run_metadata,
    safe_stop,
)

__all__ = ["CONTROL_RATE_HZ", "END_POINT_EVERY", "SATURATION_TICKS", "SimRun", "simulate_run"]

#: ticks between two end points in the run log
END_POINT_EVERY = 10
#: consecutive ticks at the current limit before a warning (0.1 s)
SATURATION_TICKS = 100


@dataclasses.dataclass(frozen=True)
class SimRun:
    """Every tick of a simulated run (the contract of issue 7; arrays (n,) or (n, 12))."""

    time: np.ndarray
    x_desired: np.ndarray
    v_desired: np.ndarray
    x_command: np.ndarray
    v_command: np.ndarray
    x: np.ndarray
    v: np.ndarray
    tension: np.ndarray
    tension_desired: np.ndarray
    tension_error: np.ndarray
    compensation: np.ndarray
    current: np.ndarray
    end_point: np.ndarray
    move_start: int
    move_end: int
    desired_source: str
    log_path: Path | None
    events: tuple[tuple[float, str, str], ...]
    #: the profile's desired acceleration per tick (mm/s², (n, 12)), for the phases
    a_desired: np.ndarray | None = None
    #: why the run ended: "done", or the fault / error that stopped it
    stop_reason: str = "done"


def _padded(values: np.ndarray, n_pre: int, n_post: int) -> np.ndarray:
    """A profile quantity (m, c) on the run's ticks, padded to 12 cables: held at its first
    row before the move and its last row after."""
    m, c = values.shape
    out = np.zeros((n_pre + m + n_post, N_CABLES))
    out[:n_pre, :c] = values[0]
    out[n_pre:n_pre + m, :c] = values
    out[n_pre + m:, :c] = values[-1]
    return out


def _check_inputs(profile: Profile, config: Config, load_g: float, settle_s: float) -> None:
    rate = profile.rate_hz
    if abs(rate - CONTROL_RATE_HZ) > 1e-9 * CONTROL_RATE_HZ:
        raise InputError(f"the profile is sampled at {rate:g} Hz; the controller runs at "
                         f"{CONTROL_RATE_HZ:g} Hz: plan it with --rate {CONTROL_RATE_HZ:g}")
    if profile.n_cables > N_CABLES:
        raise InputError(f"the profile has {profile.n_cables} cables, the arm {N_CABLES}")
    check_nonnegative("load", load_g, "g")
    check_number("settle time", settle_s, "s", minimum=0.0, maximum=3600.0)


def simulate_run(profile: Profile, config: Config, *, load_g: float = 0.0,
                 gravity: float = 9.81, impedance: bool | None = None,
                 desired_tension: str | float | Path = "auto",
                 from_joints: np.ndarray | None = None, seed: int = 0, settle_s: float = 0.5,
                 log_path: Path | None = None, profile_path: Path | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 check_stability: bool = True) -> SimRun:
    """Run the impedance controller against the simulated arm (see the module doc).

    ``desired_tension``: "auto" (model when the start pose is known, else tare), "model",
    "tare", a number (N, every cable) or the Path of an unloaded run log. ``from_joints``: the
    start pose (rad; the sliders hold it unloaded, the load then hangs on them); default
    straight with the sliders at 0. ``check_stability=False`` bypasses the K_d > k check.
    """
    _check_inputs(profile, config, load_g, settle_s)
    seed = check_integer("seed", seed, minimum=0)
    settings = config.control if impedance is None else \
        dataclasses.replace(config.control, impedance=bool(impedance))
    config = dataclasses.replace(config, control=settings)
    arm = config.arm
    period = 1.0 / CONTROL_RATE_HZ
    controller = ImpedanceController(settings, arm, period, check=check_stability)

    x0 = np.zeros(N_CABLES) if from_joints is None else \
        holding_slider_positions(arm, from_joints, gravity=gravity)
    n_pre = n_post = round(settle_s * CONTROL_RATE_HZ)
    x_desired = _padded(profile.position, n_pre, n_post) + x0
    v_desired = _padded(profile.velocity, n_pre, n_post)
    a_desired = _padded(profile.acceleration, n_pre, n_post)
    n = x_desired.shape[0]
    time = np.arange(n) * period
    move_start, move_end = n_pre, n_pre + profile.n_samples - 1

    source, f_desired = resolve_desired_tension(desired_tension, config, x_desired, time,
                                                move_start, period,
                                                pose_known=from_joints is not None,
                                                gravity=gravity)

    plant = SimulatedArm(arm, config.sim, period, load_g=load_g, gravity=gravity, seed=seed)
    plant.reset(x0)
    metadata = run_metadata(config, profile_path=profile_path, load_g=load_g, gravity=gravity,
                            source=source, seed=seed, settle_s=settle_s,
                            move_start_s=move_start * period, move_end_s=move_end * period,
                            simulated=True)
    # everything the run needs is allocated before the log is opened: from then on every
    # path ends in safe_stop, which closes it
    loop = ClosedLoop(controller, arm, n)
    end_point = np.zeros((n, 3))
    events: list[tuple[float, str, str]] = []
    writer = None
    if log_path is not None:
        writer = open_run_log(log_path, metadata, profile, profile_path)
        loop.writer = writer

    def send_zero() -> None:
        plant.send_zero(loop.zero_command())

    def event(t: float, kind: str, reason: str) -> None:
        events.append((t, kind, reason))
        if writer is not None:
            writer.event(t, kind, reason)

    max_current = min(settings.max_current, arm.motor.max_current)
    saturated = np.zeros(N_CABLES, dtype=np.int64)
    warned = np.zeros(N_CABLES, dtype=bool)
    tare = Tare(N_CABLES)
    last_tare = max(n_pre - 1, 0)
    stop_reason = "done"
    k = 0
    try:
        event(0.0, "start", f"simulated run: {n} ticks at {CONTROL_RATE_HZ:g} Hz, load "
                            f"{load_g:g} g, impedance {'on' if settings.impedance else 'off'}, "
                            f"F_d from {source}")
        readings = plant.measure()
        loop.start(readings.rotor_angle, readings.rotor_rpm, 0.0, x0)
        for k in range(n):
            t = k * period
            if k:
                readings = plant.measure()
            end_point[k] = plant.state.end_point
            if source == "tare" and k <= last_tare:
                f_desired[k] = tare.add(readings.tension)
                if k == last_tare:
                    f_desired[k + 1:] = f_desired[k]
                    event(t, "tare", f"F_d = mean of {k + 1} tension readings at rest: "
                          + ", ".join(f"{f:.2f}" for f in f_desired[k]) + " N")
            if writer is not None and k % END_POINT_EVERY == 0:
                writer.end_point(t, end_point[k])
            command = loop.tick(t, readings.rotor_angle, readings.rotor_rpm, readings.tension,
                                x_desired[k], v_desired[k], f_desired[k], a_desired[k])
            fault = check_fault(readings.tension, loop.x, arm)
            if fault:
                stop_reason = f"fault: {fault}"
                event(t, "fault", stop_reason)
                k += 1
                break
            current = loop.controller.output.current
            if saturated.any() or np.abs(current).max() >= max_current:
                at_limit = np.abs(current) >= max_current
                saturated = np.where(at_limit, saturated + 1, 0)
                newly = (saturated >= SATURATION_TICKS) & ~warned
                for c in np.flatnonzero(newly):
                    event(t, "warning", f"cable {c + 1:02d}: current at its {max_current:g} A "
                                        f"limit for {SATURATION_TICKS} ticks")
                warned |= newly
            plant.step(command)
            if progress is not None and k % 1000 == 0:
                progress(k, n)
        else:
            k = n
    except BaseException as e:
        stop_reason = f"error: {type(e).__name__}: {e}" if str(e) else \
            f"error: {type(e).__name__}"
        safe_stop(send_zero, event, k * period, stop_reason, writer)
        raise
    safe_stop(send_zero, event, min(k, n - 1) * period, stop_reason, writer)
    if progress is not None:
        progress(n, n)
    rec = loop.recording
    m = rec.count
    v = rec.values
    return SimRun(
        time=rec.time[:m].copy(), x_desired=v["x_desired"][:m], v_desired=v["v_desired"][:m],
        x_command=v["x_command"][:m], v_command=v["v_command"][:m], x=v["x"][:m], v=v["v"][:m],
        tension=v["tension"][:m], tension_desired=v["tension_desired"][:m],
        tension_error=v["tension_error"][:m], compensation=v["compensation"][:m],
        current=v["current"][:m], end_point=end_point[:m], move_start=move_start,
        move_end=move_end, desired_source=source,
        log_path=None if log_path is None else Path(log_path), events=tuple(events),
        a_desired=a_desired[:m], stop_reason=stop_reason)
