"""The project's exceptions and their exit codes, in one place.

Every error a user can cause is a :class:`CdmError`; the CLI prints ``error: <message>`` and
exits with the class's ``exit_code``. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class CdmError(Exception):
    """Root of every error a user can cause."""

    exit_code = 1


class InputError(CdmError, ValueError):
    """A value given on the command line or in a job file is invalid (NaN, ≤ 0, unknown key…)."""

    exit_code = 3


class UnknownChannel(InputError):
    """A raw log's frames on a channel the bus map does not name; the command that reads it
    adds the option that names the channels (``--channels``, ``--bus-channel``)."""

    def with_option(self, option: str) -> UnknownChannel:
        return UnknownChannel(f"{self} ({option})")


class ConfigError(CdmError):
    """The configuration file cannot be read, is not TOML, or holds an unknown or bad key."""

    exit_code = 4


class FileError(CdmError, OSError):
    """A file cannot be read or written."""

    exit_code = 5


class ModelError(CdmError):
    """The arm model cannot do what was asked (target out of reach, no equilibrium)."""

    exit_code = 6


class BusError(CdmError):
    """A CAN bus cannot be opened or fails (unknown interface, no such channel, send error,
    bus-off, a port in use), or a motor does not answer."""

    exit_code = 7


class SafetyStop(CdmError):
    """A run was stopped by a safety check (a fault, lost feedback, a limit, the watchdog,
    a bus error during the run): zero current was sent to every motor."""

    exit_code = 8


#: Exit codes as documented in docs/exit-codes.md (kept here so the docs test can compare).
EXIT_CODES: dict[int, str] = {
    0: "success",
    1: "a band of `analyze velocity --max-error-accel/--max-error-constant` exceeded, or a "
       "motor without feedback; otherwise an internal error (a bug: please report it with the "
       "output of --debug)",
    2: "usage error: unknown option, missing argument, wrong type on the command line",
    InputError.exit_code: "invalid input: a value or a job file is out of range, not finite or malformed",
    ConfigError.exit_code: "configuration error: the --config file is unreadable, not TOML, or has an unknown or bad key",
    FileError.exit_code: "file error: an input cannot be read or an output cannot be written",
    ModelError.exit_code: "model error: the arm cannot reach the target or has no equilibrium",
    BusError.exit_code: "CAN bus error: a bus cannot be opened (unknown interface, no such channel, port in use) or a motor does not answer",
    SafetyStop.exit_code: "safety stop: a run was stopped by a fault, lost feedback, a limit or the watchdog; zero current was sent to every motor",
    130: "interrupted (Ctrl-C or SIGTERM); files already written are kept, none is half written",
}

#: The same codes in a word or two each, for ``cdmtool --help``.
EXIT_CODE_WORDS: dict[int, str] = {
    0: "ok", 1: "a band of analyze --max-error-… exceeded (or a bug)", 2: "usage",
    InputError.exit_code: "invalid input", ConfigError.exit_code: "config",
    FileError.exit_code: "file", ModelError.exit_code: "model", BusError.exit_code: "CAN bus",
    SafetyStop.exit_code: "safety stop", 130: "interrupted",
}
