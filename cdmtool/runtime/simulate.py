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
import hashlib
import subprocess
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np

import cdmtool
from cdmtool.control.controller import ImpedanceController
from cdmtool.control.desired import constant_tensions, log_tensions, model_tensions
from cdmtool.errors import ConfigError, FileError, InputError
from cdmtool.io.config import Config, build, to_toml
from cdmtool.model.parameters import N_CABLES
from cdmtool.model.poses import holding_slider_positions
from cdmtool.params import check_integer, check_nonnegative, check_number
from cdmtool.planning.profile import Profile
from cdmtool.runtime.loop import ClosedLoop
from cdmtool.runtime.plant import SimulatedArm

#: the control rate (Hz): the C610s report and take commands at 1 kHz
CONTROL_RATE_HZ = 1000.0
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


def _git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(cdmtool.__file__).parent,
                             capture_output=True, text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def _profile_csv(profile: Profile) -> bytes:
    from cdmtool.io.profiles import profile_table, write_csv

    with tempfile.TemporaryDirectory(prefix="cdmtool-") as d:
        path = Path(d) / "profile.csv"
        write_csv(profile_table(profile), str(path), threads=1)
        return path.read_bytes()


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


def _read_desired_log(path: Path, config: Config):
    from cdmtool.runlog.reader import read_run_log, tick_column

    log = read_run_log(path)
    if log.n_cables != N_CABLES:
        raise InputError(f"desired-tension log {path} has {log.n_cables} cables, the arm "
                         f"{N_CABLES}")
    try:
        logged = build(Config, tomllib.loads(log.metadata.get("config", ""))).arm
    except (tomllib.TOMLDecodeError, ConfigError):
        raise InputError(f"desired-tension log {path} does not say which arm it ran on "
                         "(no config in its metadata)") from None
    if logged != config.arm:
        raise InputError(f"desired-tension log {path} is of another arm (its [arm] differs "
                         "from the config's)")
    try:
        load = float(log.metadata["load_g"])
    except (KeyError, ValueError):
        raise InputError(f"desired-tension log {path} does not say its load (no load_g in its "
                         "metadata): F_d must be the tensions of an unloaded run") from None
    if load != 0.0:
        raise InputError(f"desired-tension log {path} is of a loaded run ({load:g} g): F_d "
                         "must be the unloaded tensions")
    time = log.ticks["time_s"].to_numpy()
    # the unloaded run's tensions as its controller saw them: filtered, F_d + ΔF
    tension = np.stack([log.ticks[tick_column(c + 1, "tension_desired_n")].to_numpy()
                        + log.ticks[tick_column(c + 1, "tension_error_n")].to_numpy()
                        for c in range(N_CABLES)], axis=1)
    return time, tension, float(log.metadata.get("move_start_s", "0"))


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

    if isinstance(desired_tension, str) and desired_tension == "auto":
        desired_tension = "model" if from_joints is not None else "tare"
    if isinstance(desired_tension, Path):
        source = "log"
        lt, lf, ls = _read_desired_log(desired_tension, config)
        f_desired = log_tensions(lt, lf, ls, time, move_start * period, N_CABLES)
    elif isinstance(desired_tension, str):
        if desired_tension not in ("model", "tare"):
            raise InputError(f"the desired tension must be model, tare, a number in N or a run "
                             f"log (got {desired_tension!r})")
        source = desired_tension
        f_desired = model_tensions(arm, x_desired, gravity) if source == "model" else \
            np.zeros((n, N_CABLES))
    else:
        source = "constant"
        f_desired = constant_tensions(desired_tension, n, N_CABLES)

    plant = SimulatedArm(arm, config.sim, period, load_g=load_g, gravity=gravity, seed=seed)
    plant.reset(x0)
    metadata = {
        "version": cdmtool.__version__, "git_commit": _git_commit(), "config": to_toml(config),
        "profile_path": str(profile_path or ""), "load_g": repr(float(load_g)),
        "gravity": repr(float(gravity)), "impedance": str(settings.impedance).lower(),
        "inertia": repr(list(settings.inertia)), "damping": repr(list(settings.damping)),
        "stiffness": repr(list(settings.stiffness)), "tick_period_s": repr(period),
        "desired_tension": source, "seed": str(seed), "settle_s": repr(float(settle_s)),
        "move_start_s": repr(move_start * period), "move_end_s": repr(move_end * period),
        "simulated": "true",
    }
    # everything the run needs is allocated before the log is opened: from then on every
    # path ends in _stop, which closes it
    loop = ClosedLoop(controller, arm, n)
    end_point = np.zeros((n, 3))
    events: list[tuple[float, str, str]] = []
    writer = None
    if log_path is not None:
        from cdmtool.runlog.writer import RunLogWriter

        try:
            profile_bytes = Path(profile_path).read_bytes() if profile_path else \
                _profile_csv(profile)
        except OSError as e:
            raise FileError(f"cannot read profile {profile_path} to attach it to the run log: "
                            f"{e.strerror or e}") from None
        metadata["profile_sha256"] = hashlib.sha256(profile_bytes).hexdigest()
        name = Path(profile_path).name if profile_path else "profile.csv"
        media = "application/vnd.apache.parquet" if name.lower().endswith(".parquet") else \
            "text/csv"
        writer = RunLogWriter(log_path, N_CABLES, metadata=metadata, attachments=(
            (name, media, profile_bytes),
            ("config.toml", "application/toml", metadata["config"].encode())))
        writer.open()
        loop.writer = writer

    def event(t: float, kind: str, reason: str) -> None:
        events.append((t, kind, reason))
        if writer is not None:
            writer.event(t, kind, reason)

    max_current = min(settings.max_current, arm.motor.max_current)
    saturated = np.zeros(N_CABLES, dtype=np.int64)
    warned = np.zeros(N_CABLES, dtype=bool)
    tare_sum = np.zeros(N_CABLES)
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
                tare_sum += readings.tension
                f_desired[k] = tare_sum / (k + 1)
                if k == last_tare:
                    f_desired[k + 1:] = f_desired[k]
                    event(t, "tare", f"F_d = mean of {k + 1} tension readings at rest: "
                          + ", ".join(f"{f:.2f}" for f in f_desired[k]) + " N")
            if writer is not None and k % END_POINT_EVERY == 0:
                writer.end_point(t, end_point[k])
            command = loop.tick(t, readings.rotor_angle, readings.rotor_rpm, readings.tension,
                                x_desired[k], v_desired[k], f_desired[k], a_desired[k])
            fault = _fault(readings.tension, loop.x, arm)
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
        _stop(plant, loop, event, k * period, stop_reason, writer)
        raise
    _stop(plant, loop, event, min(k, n - 1) * period, stop_reason, writer)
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


def _fault(tension: np.ndarray, x: np.ndarray, arm) -> str:
    """Why the run must stop now (a tension above the drives' limit, a slider beyond its
    travel), or ""."""
    if tension.max() > arm.max_tension:
        c = int(np.argmax(tension))
        return (f"cable {c + 1:02d} tension {tension[c]:.1f} N above arm.max_tension "
                f"{arm.max_tension:g} N")
    if max(x.max(), -x.min()) > arm.slider_travel:
        c = int(np.argmax(np.abs(x)))
        return (f"cable {c + 1:02d} slider at {x[c]:.2f} mm, beyond arm.slider_travel "
                f"±{arm.slider_travel:g} mm")
    return ""


def _stop(plant: SimulatedArm, loop: ClosedLoop, event, t: float, reason: str, writer) -> None:
    """The safe end of every run: zero current to every motor, a stop event, the log closed."""
    try:
        try:
            plant.send_zero(loop.zero_command())
        finally:
            event(t, "stop", reason)
    finally:
        if writer is not None:
            writer.close()
