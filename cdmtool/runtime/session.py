"""What every closed-loop run shares, simulated (``sim run``) or on the motors (``stream``).

* :func:`resolve_desired_tension` — F_d of the impedance loop from its source ("auto", "model",
  "tare", a constant in N or an unloaded run's log), checked before the run;
* :func:`run_config` — the profile fit for the 1 kHz loop, and the config with ``--impedance``
  applied;
* :class:`Tare` — the mean of the tension readings at rest before the move (F_d = "tare");
* :func:`run_metadata` and :func:`open_run_log` — the run log's ``cdmtool`` metadata record and
  its attachments (the profile with its SHA-256, the config);
* :func:`safe_stop` — a run's safe end: zero current to every motor (the lead screws
  self-lock), a ``stop`` event, the log closed (why a run must stop: :mod:`cdmtool.runtime.
  faults`); :func:`stop_reason` — the reason of a run ended by an exception (a stop signal
  names itself).

No clock here and no loop: the callers tick.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import subprocess
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np

import cdmtool
from cdmtool import interrupts
from cdmtool.config import Config, build, to_toml
from cdmtool.control.design import impedance_design
from cdmtool.control.desired import constant_tensions, log_tensions, model_tensions
from cdmtool.errors import BusError, ConfigError, FileError, InputError, SafetyStop
from cdmtool.model.parameters import GRAVITY_M_S2, N_CABLES
from cdmtool.planning.profile import Profile

#: the control rate (Hz): the C610s report and take commands at 1 kHz
CONTROL_RATE_HZ = 1000.0


def run_config(profile: Profile, config: Config, impedance: bool | None) -> Config:
    """Check that ``profile`` can be played by the loop (sampled at the control rate, at most
    the arm's cables; InputError else) and return ``config`` with ``impedance`` (None: the
    config's ``control.impedance``)."""
    rate = profile.rate_hz
    if abs(rate - CONTROL_RATE_HZ) > 1e-9 * CONTROL_RATE_HZ:
        raise InputError(f"the profile is sampled at {rate:g} Hz; the controller runs at "
                         f"{CONTROL_RATE_HZ:g} Hz: plan it with --rate {CONTROL_RATE_HZ:g}")
    if profile.n_cables > N_CABLES:
        raise InputError(f"the profile has {profile.n_cables} cables, the arm {N_CABLES}")
    if impedance is None:
        return config
    return dataclasses.replace(config, control=dataclasses.replace(config.control,
                                                                   impedance=bool(impedance)))


class Tare:
    """The mean of the tension readings at rest (N, per cable): ``add`` one tick's readings,
    ``value`` the mean so far (F_d = "tare": the arm unloaded, or the tare hides the load)."""

    def __init__(self, n_cables: int = N_CABLES):
        self.total = np.zeros(n_cables)
        #: [the number of readings added] (an array: a compiled loop adds to it in place)
        self.counts = np.zeros(1, dtype=np.int64)

    @property
    def count(self) -> int:
        return int(self.counts[0])

    def add(self, tension: np.ndarray) -> np.ndarray:
        """Add one tick's readings; returns the mean so far (a new array)."""
        self.total += tension
        self.counts[0] += 1
        return self.value

    @property
    def value(self) -> np.ndarray:
        """The mean of the readings added (zeros before the first)."""
        return self.total / max(self.count, 1)


def on_ticks(values: np.ndarray, n_pre: int, n_post: int) -> np.ndarray:
    """A profile quantity (m, c) on a run's ticks, padded to 12 cables: held at its first row
    for the ``n_pre`` ticks before the move and at its last for the ``n_post`` after (a
    simulated run and a run on the motors alike)."""
    m, c = values.shape
    out = np.zeros((n_pre + m + n_post, N_CABLES))
    out[:n_pre, :c] = values[0]
    out[n_pre:n_pre + m, :c] = values
    out[n_pre + m:, :c] = values[-1]
    return out


def read_desired_log(path: Path, config: Config, profile_sha256: str | None = None
                     ) -> tuple[np.ndarray, np.ndarray, float]:
    """An unloaded run log's tick times (s), the tensions its controller saw (filtered,
    F_d + ΔF; N, (m, 12)) and its move's start (s). Refuses a log of another arm, of a loaded
    run, one that does not say its load, and, given the SHA-256 of this run's profile, a log
    of another profile (its tensions belong to another move)."""
    from cdmtool.runlog.reader import read_run_log

    log = read_run_log(path, ("tension_desired_n", "tension_error_n"))
    logged_sha = log.metadata.get("profile_sha256", "")
    if profile_sha256 is not None and logged_sha != profile_sha256:
        which = f"profile_sha256 {logged_sha[:12]}…" if logged_sha else "no profile_sha256"
        raise InputError(f"desired-tension log {path} is of another profile ({which}, this "
                         f"run's {profile_sha256[:12]}…): F_d must be the tensions of an "
                         "unloaded run of the same move")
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
    tension = log.cable_values("tension_desired_n") + log.cable_values("tension_error_n")
    return time, tension, float(log.metadata.get("move_start_s", "0"))


def resolve_desired_tension(spec: str | float | Path, config: Config, x_desired: np.ndarray,
                            time: np.ndarray, move_start_tick: int, period: float, *,
                            pose_known: bool, gravity: float = GRAVITY_M_S2,
                            attachment: Callable[[], ProfileAttachment] | None = None
                            ) -> tuple[str, np.ndarray]:
    """F_d's source and its values per tick (N, (n, 12)) for desired sliders ``x_desired``
    (mm, (n, 12)) at tick times ``time`` (s), the move starting at tick ``move_start_tick``.

    ``spec``: "auto" ("model" when the start pose is known, else "tare"), "model" (the unloaded
    static map along the move), "tare" (zeros here: the loop fills the rows before the move
    with a :class:`Tare`'s mean and the rest with the last), a number (N, every cable) or the
    Path of an unloaded run log (:func:`read_desired_log`; of the same profile, when
    ``attachment()`` gives the run's, the one its own log attaches: made once for both).
    Raises :class:`InputError`.
    """
    n = x_desired.shape[0]
    if isinstance(spec, str) and spec == "auto":
        spec = "model" if pose_known else "tare"
    if isinstance(spec, Path):
        sha = None if attachment is None else attachment().sha256
        lt, lf, ls = read_desired_log(spec, config, sha)
        return "log", log_tensions(lt, lf, ls, time, move_start_tick * period, N_CABLES)
    if isinstance(spec, str):
        if spec not in ("model", "tare"):
            raise InputError(f"the desired tension must be model, tare, a number in N or a run "
                             f"log (got {spec!r})")
        if spec == "model":
            return spec, model_tensions(config.arm, x_desired, gravity)
        return spec, np.zeros((n, N_CABLES))
    # a desired tension the drives cannot hold would only drive the arm into a fault
    from cdmtool.params import check_number

    check_number("desired tension", spec, "N", minimum=0.0, maximum=config.arm.max_tension)
    return "constant", constant_tensions(spec, n, N_CABLES)


@functools.cache
def git_commit() -> str:
    """The commit cdmtool's source is at ("" outside a git checkout): a ``git`` subprocess,
    once a process (a stream asks before its lead, where a subprocess would take its time)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(cdmtool.__file__).parent,
                             capture_output=True, text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def impedance_metadata(design) -> dict[str, str]:
    """The impedance's record in a run log's metadata: M_d, B_d, K_d and k per cable, β (empty
    for an explicit K_d), the margin K_d/k − 1 per cable, at k·(1 + u) and its minimum, and
    the tension loop's slowest root per cable (1/s)."""
    def cables(a) -> str:
        return repr([float(x) for x in a])

    return {
        "inertia": cables(design.inertia), "damping": cables(design.damping),
        "stiffness": cables(design.stiffness), "cable_stiffness": cables(design.cable_stiffness),
        "stiffening": "" if design.stiffening is None else repr(design.stiffening),
        "margin": cables(design.margin),
        "margin_at_uncertainty": cables(design.margin_at_uncertainty),
        "min_margin": repr(design.min_margin),
        "slowest_pole": cables(design.poles[:, 0].real),
    }


def run_metadata(config: Config, *, profile_path: Path | None, load_g: float, gravity: float,
                 source: str, seed: int, settle_s: float, move_start_s: float,
                 move_end_s: float, simulated: bool, move_start_tick: int | None = None,
                 **extra: str) -> dict[str, str]:
    """The run log's ``cdmtool`` metadata record: version, git commit, the effective config
    (TOML), the profile's path, load, impedance and its per-cable M_d, B_d, K_d with β and the
    margin (:func:`impedance_metadata`), the tick period, F_d's source, ... (all strings;
    ``extra`` added as given)."""
    settings = config.control
    metadata = {
        "version": cdmtool.__version__, "git_commit": git_commit(), "config": to_toml(config),
        "profile_path": str(profile_path or ""), "load_g": repr(float(load_g)),
        "gravity": repr(float(gravity)), "impedance": str(settings.impedance).lower(),
        **impedance_metadata(impedance_design(settings, config.arm)),
        "tick_period_s": repr(1.0 / CONTROL_RATE_HZ),
        "desired_tension": source, "seed": str(seed), "settle_s": repr(float(settle_s)),
        "move_start_s": repr(move_start_s), "move_end_s": repr(move_end_s),
        # the logged tick that plays the profile's first sample: the k-th tick after it plays
        # sample k (on the motors the ticks' times have the loop's jitter; the index does not)
        "move_start_tick": "" if move_start_tick is None else str(int(move_start_tick)),
        "simulated": str(bool(simulated)).lower(),
    }
    metadata.update(extra)
    return metadata


def _profile_csv(profile: Profile) -> bytes:
    from cdmtool.io.profiles import profile_table, write_csv

    with tempfile.TemporaryDirectory(prefix="cdmtool-") as d:
        path = Path(d) / "profile.csv"
        write_csv(profile_table(profile), str(path), threads=1)
        return path.read_bytes()


def profile_bytes(profile: Profile, profile_path: Path | None) -> bytes:
    """The bytes a run log attaches as its profile, and hashes as ``profile_sha256``: the
    profile's file as it is, or the profile as CSV. :class:`FileError` if the file cannot be
    read."""
    try:
        return Path(profile_path).read_bytes() if profile_path else _profile_csv(profile)
    except OSError as e:
        raise FileError(f"cannot read profile {profile_path} to attach it to the run log: "
                        f"{e.strerror or e}") from None


@dataclasses.dataclass(frozen=True)
class ProfileAttachment:
    """The profile as a run log attaches it: file name, media type, bytes and their SHA-256."""

    name: str
    media_type: str
    data: bytes
    sha256: str

    @staticmethod
    def once(profile: Profile, profile_path: Path | None) -> Callable[[], ProfileAttachment]:
        """:meth:`of`, made on the first call only: for a run whose log and F_d log (its
        profile's SHA-256) both need it, or neither."""
        return functools.cache(lambda: ProfileAttachment.of(profile, profile_path))

    @classmethod
    def of(cls, profile: Profile, profile_path: Path | None) -> ProfileAttachment:
        """The profile's file as it is, or the profile as CSV (:func:`profile_bytes`; made
        before a run's clock starts: a long profile planned in memory takes a good part of a
        second to format). :class:`FileError` if the file cannot be read."""
        data = profile_bytes(profile, profile_path)
        name = Path(profile_path).name if profile_path else "profile.csv"
        media = "application/vnd.apache.parquet" if name.lower().endswith(".parquet") else \
            "text/csv"
        return cls(name, media, data, hashlib.sha256(data).hexdigest())


def run_log_writer():
    """:class:`~cdmtool.runlog.writer.RunLogWriter`, imported on first use (the commands that
    write no log do not import it, nor multiprocessing with it); ``stream`` calls this before
    its clock is fixed, so that no import is left for the lead before its tare."""
    from cdmtool.runlog.writer import RunLogWriter

    return RunLogWriter


def open_run_log(log_path: Path, metadata: dict[str, str], profile: ProfileAttachment,
                 start_ns: int | None = None, sender_thread: bool = True,
                 in_process: bool = False):
    """Open the run log (a :class:`~cdmtool.runlog.writer.RunLogWriter`, open) with
    ``metadata`` plus the profile's SHA-256, the profile and the config as attachments;
    ``start_ns``: the wall-clock time of the log's time 0 (default now); ``sender_thread``
    False: the caller pumps it; ``in_process``: written by a thread of this process, not a
    writer process."""
    metadata = dict(metadata, profile_sha256=profile.sha256)
    RunLogWriter = run_log_writer()
    writer = RunLogWriter(log_path, N_CABLES, metadata=metadata, attachments=(
        (profile.name, profile.media_type, profile.data),
        ("config.toml", "application/toml", metadata["config"].encode())), start_ns=start_ns,
        sender_thread=sender_thread, in_process=in_process)
    writer.open()
    return writer


def safe_stop(send_zero: Callable[[], object], event: Callable[[float, str, str], object],
              t: float, reason: str, writer) -> None:
    """The safe end of every run: ``send_zero()`` (zero current to every motor), a ``stop``
    event at ``t`` with ``reason``, and the log (``writer``, or None) closed — each even if the
    one before it raised, and none cut short by Ctrl-C or SIGTERM (held until they are done)."""
    with interrupts.held():
        try:
            try:
                send_zero()
            finally:
                event(t, "stop", reason)
        finally:
            if writer is not None:
                writer.close()


def stop_reason(error: BaseException) -> str:
    """The ``stop`` event's reason of a run ended by ``error``: "interrupted by SIGTERM" (a
    stop signal acted on at a safe point), a safety stop's own reason, "bus error: …", else
    "error: TYPE: message"."""
    if isinstance(error, (interrupts.Interrupted, SafetyStop)):
        return str(error)
    if isinstance(error, BusError):
        return f"bus error: {error}"
    return f"error: {type(error).__name__}: {error}" if str(error) else \
        f"error: {type(error).__name__}"
