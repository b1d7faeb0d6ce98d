"""The configuration: TOML in, validated parameter dataclasses out, and back to TOML.

The built-in defaults are the lab's prototype (the dataclasses' defaults). A config file only
needs the keys it changes; an unknown key is an error that names it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import inspect
import json
import math
import re
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from cdmtool.control.settings import ControlSettings
from cdmtool.drives.busmap import BusSettings
from cdmtool.drives.c610 import COMMAND_LOSS_MODES
from cdmtool.errors import ConfigError, FileError, InputError
from cdmtool.model.parameters import N_CABLES, ArmParameters
from cdmtool.params import check_integer, check_params, iter_params, param, positive, spec_of
from cdmtool.config.stream import StreamSettings
from cdmtool.planning.baselines import JacobianSettings
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.sync import SYNC_MODES


@dataclasses.dataclass(frozen=True)
class PlannerSettings:
    """Defaults of ``cdmtool plan`` (each can be overridden per command or per job)."""

    rate_hz: float = positive(1000.0, "Hz", "sample rate of planned profiles (the C610 loop runs at 1 kHz)")
    sync: str = param("phase", "", "how the cables of one move are synchronized: phase (same phase "
                      "times, scaled heights), time (same end time) or none", choices=SYNC_MODES)
    limits: MoveLimits = dataclasses.field(default_factory=MoveLimits)
    jacobian: JacobianSettings = dataclasses.field(default_factory=JacobianSettings)

    def __post_init__(self) -> None:
        check_params(self)



@dataclasses.dataclass(frozen=True)
class SimSettings:
    """The simulated arm as the controller sees it: the hardware's readings (``cdmtool sim run``)."""

    tension_noise: float = param(0.05, "N", "standard deviation of the tension sensors' noise "
                                 "(Gaussian, seeded)", minimum=0.0)
    tension_resolution: float = param(0.01, "N", "resolution the tension sensors report in "
                                      "(0 = exact)", minimum=0.0)
    tension_offset: tuple[float, ...] = param(
        (0.0,) * N_CABLES, "N", "what each emulated tension sensor reads beyond the cable's "
        "tension (its zero's offset), cables 1–12; `cdmtool analyze calibrate` identifies it "
        "from run logs", minimum=-100.0, maximum=100.0, length=N_CABLES)
    delay_ticks: int = param(1, "", "control ticks from a measurement to the command computed "
                             "from it reaching the motors", minimum=0, maximum=100)
    on_command_loss: str = param("keep", "", "what an emulated C610 does when commands stop: "
                                 "keep the last current (what the hardware may do: the unsafe "
                                 "case) or zero it", choices=COMMAND_LOSS_MODES)

    def __post_init__(self) -> None:
        check_integer("sim.delay_ticks", self.delay_ticks, minimum=0)
        check_params(self, "sim.")


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything cdmtool can be configured with; ``cdmtool config show`` prints it."""

    planner: PlannerSettings = dataclasses.field(default_factory=PlannerSettings)
    arm: ArmParameters = dataclasses.field(default_factory=ArmParameters)
    control: ControlSettings = dataclasses.field(default_factory=ControlSettings)
    sim: SimSettings = dataclasses.field(default_factory=SimSettings)
    bus: BusSettings = dataclasses.field(default_factory=BusSettings)
    stream: StreamSettings = dataclasses.field(default_factory=StreamSettings)

    def __post_init__(self) -> None:
        # the limits of one section against another's: a run whose slack threshold is above
        # the tension it may reach could never run, and would say so only at its first tick
        if self.stream.slack_tension >= self.arm.max_tension:
            raise ConfigError(f"stream.slack_tension {self.stream.slack_tension:g} N must be "
                              f"below arm.max_tension {self.arm.max_tension:g} N")


def _suggest(key: str, known: list[str]) -> str:
    close = difflib.get_close_matches(key, known, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _coerce(name: str, value: Any, default: Any, error: type[Exception]) -> Any:
    """A TOML value converted to the type of the parameter's default."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    elif isinstance(default, tuple) and isinstance(value, list):
        item = default[0] if default else 0.0
        return tuple(_coerce(f"{name}[{i}]", x, item, error) for i, x in enumerate(value))
    kind = type(default).__name__ if not isinstance(default, tuple) else "list"
    kind = {"float": "a number", "int": "an integer", "str": "a string", "bool": "a boolean",
            "list": "a list"}.get(kind, f"a {kind}")
    raise error(f"{name} must be {kind} (got {value!r})")


def build(cls: type, data: dict[str, Any], prefix: str = "", error: type[Exception] = ConfigError,
          base: Any = None) -> Any:
    """An instance of the parameter dataclass ``cls`` from a (nested) mapping.

    Keys missing from ``data`` keep the value in ``base`` (the defaults if not given); an
    unknown key, a value of the wrong type or a value out of range raises ``error`` naming
    the dotted key.
    """
    base = cls() if base is None else base
    fields = {f.name: f for f in dataclasses.fields(cls)}
    changes = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in fields:
            raise error(f"unknown key '{name}'{_suggest(key, list(fields))}")
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            if not isinstance(value, dict):
                raise error(f"{name} must be a table of keys (got {value!r})")
            changes[key] = build(type(current), value, name + ".", error, current)
        else:
            changes[key] = _coerce(name, value, current, error)
    try:
        return dataclasses.replace(base, **changes)
    except InputError as e:
        message = str(e)
        raise error(message if message.startswith(prefix) else prefix + message) from None


def load_config(path: str | Path | None, base: Config | None = None) -> Config:
    """The built-in defaults (or ``base``), updated by the TOML file at ``path`` (if any)."""
    if path is None:
        return Config() if base is None else base
    data = read_toml(path, "config", unreadable=ConfigError, malformed=ConfigError)
    try:
        return build(Config, data, base=base)
    except ConfigError as e:
        raise ConfigError(f"config {path}: {e}") from None


@contextlib.contextmanager
def renamed(names: dict[str, str]) -> Iterator[None]:
    """Re-raise an InputError whose message starts with a parameter's name (as the planner
    calls it, e.g. ``rate``) under the name the user wrote (``--rate``, ``rate_hz``)."""
    try:
        yield
    except InputError as e:
        message = str(e)
        for name, written in names.items():
            if message.startswith((name + " ", name + "[")):
                raise InputError(written + message[len(name):]) from None
        raise


def full_config_keys(message: str) -> str:
    """``message`` with each partial dotted key of the config (``jacobian.max_duration``, as the
    planner names its settings) spelt as a config file needs it
    (``planner.jacobian.max_duration``)."""
    full = {}
    for key, _, _ in iter_params(Config()):
        parts = key.split(".")
        for i in range(1, len(parts) - 1):
            full.setdefault(".".join(parts[i:]), key)
    pattern = re.compile(r"(?<![\w.])(" + "|".join(map(re.escape, sorted(full, key=len,
                                                                          reverse=True)))
                         + r")(?!\w|\.\w)")
    return pattern.sub(lambda m: full[m.group(1)], message)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else
                                                           ("inf" if value > 0 else "-inf"))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(x) for x in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def mapping_toml(values: dict[str, Any], table: str = "") -> str:
    """A nested mapping (tables as dicts; lists and tuples as arrays) as TOML, each table
    after its own keys."""
    lines, nested = [], []
    for key, value in values.items():
        if isinstance(value, dict):
            nested.append((key, value))
        else:
            array = tuple(value) if isinstance(value, list) else value
            lines.append(f"{key} = {_toml_value(array)}")
    parts = ["\n".join(([f"[{table}]"] if table else []) + lines)] if lines else []
    parts += [mapping_toml(value, f"{table}.{key}" if table else key) for key, value in nested]
    return "\n\n".join(p for p in parts if p)


def to_toml(obj: Any, table: str = "") -> str:
    """A parameter dataclass as documented TOML (a comment with unit and meaning per key)."""
    lines: list[str] = []
    nested = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            nested.append((f.name, value))
            continue
        spec = spec_of(f)
        if spec is not None:
            unit = f" [{spec.unit}]" if spec.unit else ""
            lines.append(f"# {spec.doc}{unit}")
        lines.append(f"{f.name} = {_toml_value(value)}")
    header = ""
    if table and lines:
        doc = (inspect.getdoc(type(obj)) or "").replace("``", "`")
        header = "".join(f"# {line}".rstrip() + "\n" for line in doc.splitlines())
        header += f"[{table}]\n"
    text = header + "\n".join(lines)
    parts = [text] if lines else []
    for name, value in nested:
        parts.append(to_toml(value, f"{table}.{name}" if table else name))
    return "\n\n".join(parts)


def to_dict(obj: Any) -> dict[str, Any]:
    """A parameter dataclass as plain JSON-ready values (tuples become lists)."""
    def plain(x: Any) -> Any:
        if dataclasses.is_dataclass(x):
            return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, tuple):
            return [plain(v) for v in x]
        return x

    return plain(obj)


def read_toml(path: str | Path, what: str, unreadable: type[Exception] = FileError,
              malformed: type[Exception] = InputError) -> dict[str, Any]:
    """A TOML file as a mapping, or one of the given errors naming the file."""
    if not str(path).strip():
        raise unreadable(f"the {what} path is empty")
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise unreadable(f"cannot read {what} {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise malformed(f"{what} {path} is not a TOML text file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise malformed(f"{what} {path} is not valid TOML: {e}") from None
