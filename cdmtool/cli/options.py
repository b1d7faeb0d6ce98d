"""The click options and parameter types that several subcommands share."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import click
import numpy as np

from cdmtool.cli.common import OnceOnlyCommand  # noqa: F401  (re-exported for the commands)
from cdmtool.model.parameters import GRAVITY_M_S2
from cdmtool.planning.sync import SYNC_MODES

JOINTS = "Q1 … Q8"


def joints_option(name: str = "--joints", help: str = "The 8 joint angles in degrees.",
                  required: bool = False) -> Callable:
    return click.option(name, nargs=8, type=float, metavar=JOINTS, required=required, help=help)


def gravity_option(f: Callable) -> Callable:
    return click.option("--gravity", type=float, default=GRAVITY_M_S2, show_default=True,
                        metavar="M_S2",
                        help="Gravitational acceleration [m/s²] along −z. The paper's stiffness "
                             "figures take F = 1 N for 100 g, i.e. --gravity 10.")(f)


def map_option(f: Callable) -> Callable:
    from cdmtool.model.parameters import SLIDER_MAPS

    return click.option("--map", "mapping", type=click.Choice(SLIDER_MAPS), default="static",
                        show_default=True,
                        help="How poses become slider positions: static holds each pose in "
                             "equilibrium under the arm's weight; kinematic keeps every cable "
                             "at its pretension, l(0) − l(q), and lets the pretension bend the "
                             "arm further.")(f)


def radians(degrees: tuple[float, ...] | None) -> np.ndarray | None:
    return None if degrees is None else np.radians(np.asarray(degrees, dtype=float))


def limit_options(f: Callable) -> Callable:
    """--vmax --amax --jmax --ka --kj --rate --sync --suppress-hz; defaults from the config."""
    options = [
        click.option("--vmax", type=float, metavar="MM_S", help="Maximum cable velocity [mm/s]."),
        click.option("--amax", type=float, metavar="MM_S2", help="Maximum acceleration [mm/s²]."),
        click.option("--jmax", type=float, metavar="MM_S3", help="Maximum jerk [mm/s³]."),
        click.option("--ka", type=float, metavar="K",
                     help="Deceleration coefficient K_a: deceleration ≤ amax/K_a (Eq. 13)."),
        click.option("--kj", type=float, metavar="K",
                     help="Jerk coefficient K_j: deceleration-side jerk ≤ jmax/K_j (Eq. 14)."),
        click.option("--rate", type=float, metavar="HZ", help="Sample rate [Hz] (default 1000)."),
        click.option("--sync", type=click.Choice(SYNC_MODES),
                     help="phase: same phase times (straight line in cable space; default); "
                          "time: same end time; none: each cable time-optimal."),
        click.option("--suppress-hz", type=float, metavar="HZ",
                     help="Shape the boxes so the profile's spectrum is zero at this "
                          "frequency (a vibration mode of the arm)."),
    ]
    for option in reversed(options):
        f = option(f)
    return f


#: a decimal number as typed (ASCII digits, optional exponent), or inf/nan for the range checks
_NUMBER = re.compile(r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity|nan)",
                     re.IGNORECASE | re.ASCII)
#: a name as typed: letters, digits, '_' and '-'
_NAME = re.compile(r"[A-Za-z0-9_-]+", re.ASCII)


def split_fields(text: str, pattern: re.Pattern, what: str) -> list[str]:
    """The comma-separated fields of ``text``, spaces around each allowed; ValueError naming the
    first field that is empty or does not match ``pattern`` entirely."""
    fields = [f.strip() for f in text.split(",")]
    for i, field in enumerate(fields, start=1):
        if not field:
            raise ValueError(f"field {i} of {text!r} is empty")
        if not pattern.fullmatch(field):
            which = f"field {i} of {text!r}, {field!r}," if len(fields) > 1 else repr(field)
            minus = " (type the minus sign as '-')" if "\u2212" in field else ""
            raise ValueError(f"{which} is not {what}{minus}")
    return fields


class FloatList(click.ParamType):
    """A comma-separated list of numbers, e.g. ``10,-5,2.5`` (spaces allowed around each)."""

    name = "X[,X…]"

    def convert(self, value: Any, param: Any, ctx: Any) -> tuple[float, ...]:
        if isinstance(value, tuple):
            return value
        try:
            return tuple(float(x) for x in split_fields(str(value), _NUMBER, "a number"))
        except ValueError as e:
            self.fail(f"{e} (give numbers separated by commas, e.g. 10,-5,2.5)", param, ctx)


class NameList(click.ParamType):
    """A comma-separated list of names out of ``choices`` (spaces allowed around each)."""

    name = "NAME[,NAME…]"

    def __init__(self, choices: Sequence[str]):
        self.choices = tuple(choices)

    def convert(self, value: Any, param: Any, ctx: Any) -> tuple[str, ...]:
        if isinstance(value, tuple):
            return value
        try:
            names = tuple(split_fields(str(value), _NAME, "a name"))
        except ValueError as e:
            self.fail(f"{e} (give names separated by commas, e.g. "
                      f"{','.join(self.choices[:2])})", param, ctx)
        for n in names:
            if n not in self.choices:
                self.fail(f"{n!r} is not one of {', '.join(self.choices)}", param, ctx)
        return names

    def shell_complete(self, ctx: Any, param: Any, incomplete: str) -> list:
        from click.shell_completion import CompletionItem

        head, _, last = incomplete.rpartition(",")
        prefix = head + "," if head else ""
        return [CompletionItem(prefix + c) for c in self.choices if c.startswith(last)]


class InputPath(click.ParamType):
    """A file to read, as a Path; an empty argument is a usage error, not the folder '.'
    (reading a folder or a missing file is left to the reader: a file error naming it)."""

    name = "FILE"

    def convert(self, value: Any, param: Any, ctx: Any) -> Path:
        if isinstance(value, Path):
            return value
        if not str(value).strip():
            self.fail("the path is empty", param, ctx)
        return Path(value)

    def shell_complete(self, ctx: Any, param: Any, incomplete: str) -> list:
        from click.shell_completion import CompletionItem

        return [CompletionItem(incomplete, type="file")]


def force_option(f: Callable) -> Callable:
    """``--force``: replace output files that already exist (without it they are an error,
    exit 5, and nothing is written)."""
    return click.option("--force", "overwrite", is_flag=True,
                        help="Replace output files that already exist (default: an existing "
                             "file is an error, exit 5, and nothing is written).")(f)


def plant_config_option(f: Callable) -> Callable:
    return click.option("--plant-config", type=InputPath(), metavar="TRUTH.toml",
                        help="The arm the simulated plant is (its [arm] and [sim] sections), "
                             "unknown to the host, which runs with --config: a hidden \"real\" "
                             "arm to calibrate against (docs/calibration.md).")(f)


def plant_config(path: Path | None):
    """The config of --plant-config (None: the plant is the host's own config)."""
    if path is None:
        return None
    from cdmtool.config import load_config

    return load_config(path)


def json_option(f: Callable) -> Callable:
    return click.option("--json", "as_json", is_flag=True,
                        help="Print one JSON object on stdout instead of a table "
                             "(fields in docs/commands.md).")(f)


def one_target(candidates: tuple[tuple[str, object], ...], missing: str) -> str:
    """The name of the one candidate (name, value) given — a move's -d, --to-joints,
    --to-point or PROFILE — else :class:`InputError`: ``missing`` when none is, or naming
    those given together."""
    from cdmtool.errors import InputError

    given = [name for name, value in candidates if value]
    if len(given) > 1:
        names = ", ".join(name for name, _ in candidates)
        raise InputError(f"give one of {names} (got {' and '.join(given)})")
    if not given:
        raise InputError(missing)
    return given[0]
