"""Profile files: plain CSV (readable by ``pandas.read_csv`` with no options) or Parquet with
the same columns, and a JSON sidecar with the same stem holding the planner, limits, rate,
case per cable and duration.

The CSV is written by pyarrow's CSV writer: every value is the shortest decimal that reads
back as the same double (at most 17 significant digits, exponent form for very small and
large values), so a profile round-trips exactly; the header is plain, without quotes.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cdmtool import interrupts
from cdmtool.errors import FileError, InputError
from cdmtool.model.parameters import motor_speed_limit
from cdmtool.io.files import (
    AtomicGroup,
    atomic_group,
    check_file_target,
    check_output_path,
    write_json,
)
from cdmtool.planning.profile import Profile

if TYPE_CHECKING:
    import pyarrow as pa

QUANTITIES = (
    ("position", "mm"),
    ("velocity", "mm_s"),
    ("acceleration", "mm_s2"),
    ("jerk", "mm_s3"),
)

#: the profile formats, by suffix (compared case-insensitively)
PROFILE_SUFFIXES = (".csv", ".parquet")

#: rows per batch given to the CSV writer: bounds the memory of the text; between two batches
#: a stop signal's note is acted on (:func:`cdmtool.interrupts.check`)
_ROWS_PER_BATCH = 1 << 16


def column(cable: int, quantity: str) -> str:
    """The CSV column of a cable's quantity, e.g. ``cable03_velocity_mm_s`` (cables from 1)."""
    unit = dict(QUANTITIES)[quantity]
    return f"cable{cable:02d}_{quantity}_{unit}"


def profile_columns(profile: Profile) -> dict[str, np.ndarray]:
    """``time_s`` then, per cable, position, velocity, acceleration, jerk (column → values)."""
    data = {"time_s": profile.time}
    for i in range(profile.n_cables):
        for quantity, _ in QUANTITIES:
            data[column(i + 1, quantity)] = getattr(profile, quantity)[:, i]
    return data


def profile_table(profile: Profile) -> pa.Table:
    """The profile as an Arrow table with the file's columns (the arrays shared, not copied,
    where they are contiguous; built from buffers, which keeps pyarrow from loading pandas:
    a quarter of a second)."""
    import pyarrow as pa

    def column_of(values: np.ndarray) -> pa.Array:
        values = np.ascontiguousarray(values, dtype=np.float64)
        return pa.Array.from_buffers(pa.float64(), len(values), [None, pa.py_buffer(values)])

    columns = profile_columns(profile)
    return pa.Table.from_arrays([column_of(v) for v in columns.values()], names=list(columns))


def profile_frame(profile: Profile):
    """The profile as a pandas DataFrame with the file's columns."""
    import pandas as pd

    return pd.DataFrame(profile_columns(profile))


def sidecar_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".json")


def check_profile_path(path: str | Path) -> Path:
    """``path`` if a profile and its sidecar can be written there (before planning)."""
    path = check_output_path(path, PROFILE_SUFFIXES, "profile output")
    check_file_target(sidecar_path(path))
    return path


def _csv_text(batch, options) -> bytes:
    import pyarrow as pa
    import pyarrow.csv as pcsv

    sink = pa.BufferOutputStream()
    pcsv.write_csv(batch, sink, write_options=options)
    return sink.getvalue().to_pybytes()


def write_csv(table: pa.Table, path: str, threads: int | None = None) -> None:
    """Plain CSV: a header without quotes, then the rows in batches (shortest round-trip
    decimals, see the module's docstring). Formatting the numbers is the cost: a profile of
    many batches is formatted by ``threads`` threads (default: one per core; pyarrow releases
    the GIL), the batches written in order."""
    import pyarrow.csv as pcsv

    options = pcsv.WriteOptions(include_header=False, quoting_style="none")
    batches = table.to_batches(max_chunksize=_ROWS_PER_BATCH)
    threads = min(threads or os.cpu_count() or 1, len(batches))
    with open(path, "wb") as f:
        f.write((",".join(table.column_names) + "\n").encode())
        if threads <= 1:
            for batch in batches:
                interrupts.check()
                f.write(_csv_text(batch, options))
            return
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(threads)
        try:
            for text in pool.map(_csv_text, batches, [options] * len(batches)):
                interrupts.check()
                f.write(text)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)  # Ctrl-C: no batch more


def write_parquet(table: pa.Table, path: str) -> None:
    """Parquet, each double column split by bytes and zstd-compressed (for smooth profiles a
    fifth of the plain size, and faster to write than snappy with dictionaries)."""
    import pyarrow.parquet as pq

    pq.write_table(table, path, use_dictionary=False, compression="zstd",
                   use_byte_stream_split=True)


def write_profile(profile: Profile, path: str | Path, metadata: dict[str, Any],
                  group: AtomicGroup | None = None) -> tuple[Path, Path]:
    """Write the profile (CSV or Parquet, by suffix) and its JSON sidecar as one group (or
    within ``group``, with other files); returns both paths."""
    path = check_profile_path(path)
    sidecar = sidecar_path(path)
    writer = write_parquet if path.suffix.lower() == ".parquet" else write_csv
    with atomic_group() if group is None else contextlib.nullcontext(group) as g:
        try:
            writer(profile_table(profile), g.temporary(path))
        except OSError as e:
            if isinstance(e, FileError):
                raise
            raise FileError(f"cannot write {path}: {e.strerror or e}") from None
        write_json(sidecar, metadata, g)
    return path, sidecar


def profile_metadata(profile: Profile, limits: Any, summary: dict[str, Any] | None = None
                     ) -> dict[str, Any]:
    """The sidecar's content: the planner, its limits, the rate and the profile's summary
    (``summary``: already made, with the move's ``pose`` when it came from one; a comparison
    is not part of it)."""
    from cdmtool import __version__
    from cdmtool.config import to_dict

    summary = {k: v for k, v in (profile.summary() if summary is None else summary).items()
               if k not in ("method", "comparison")}
    return {
        "cdmtool_version": __version__,
        "planner": profile.method,
        "limits": to_dict(limits),
        **summary,
    }


# --- reading (the profiles that `sim run` plays) -----------------------------------------------

_CABLE_COLUMN = re.compile(r"cable(\d{2})_(\w+)")
#: what follows ``cableNN_`` in a column's name
_SUFFIXES = tuple(f"{quantity}_{unit}" for quantity, unit in QUANTITIES)


def _read_table(path: Path) -> dict[str, np.ndarray]:
    """The file's columns as float arrays (null → NaN); FileError if it cannot be read,
    InputError if it is not a table of numbers."""
    import pyarrow as pa

    shown = str(path)
    if path.suffix.lower() not in PROFILE_SUFFIXES:
        raise InputError(f"cannot read {shown}: a profile must end in .csv or .parquet")
    if path.is_dir():
        raise FileError(f"cannot read {shown}: it is a folder")
    try:
        f = open(path, "rb")  # noqa: SIM115 (closed below; its errors are the file's)
    except OSError as e:
        raise FileError(f"cannot read {shown}: {e.strerror or e}") from None
    # read on this thread, starting none of pyarrow's: after a read through a Python file by
    # its thread pools, their teardown at the interpreter's exit aborted the process now and
    # then (SIGABRT, "terminate called without an active exception": 1-2 % of runs) when all
    # was done (apache/arrow#50482, #34314). So no threads for the columns (use_threads), and
    # a Parquet file read from its bytes, not by pyarrow's I/O thread
    try:
        with f:
            if path.suffix.lower() == ".parquet":
                import pyarrow.parquet as pq

                # not read_table: its dataset imports pandas
                table = pq.ParquetFile(pa.BufferReader(f.read())).read(use_threads=False)
            else:
                import pyarrow.csv as pcsv

                # pyarrow's CSV reader would swap in its own SIGINT handler for the read and
                # cancel it (ArrowCancelled, "received signal 2"): the file would read as "not
                # a profile". Left to ours, the signal is noted and acted on at the next safe
                # point, as everywhere else (cdmtool.interrupts).
                pa.enable_signal_handlers(False)
                table = pcsv.read_csv(f, read_options=pcsv.ReadOptions(use_threads=False))
    except (pa.ArrowException, OSError, ValueError) as e:
        raise InputError(f"cannot read {shown}: not a profile ({_first_line(e)})") from None
    names = table.column_names
    if len(names) == 1 and (sep := next((c for c in ";\t| " if c in names[0]), None)):
        shown_sep = {"\t": "tabs", " ": "spaces"}.get(sep, f"'{sep}'")
        raise InputError(f"{shown}: not comma-separated (its header is one column, "
                         f"{_clipped(names[0])}, with {shown_sep} in it): a profile's columns "
                         "are separated by commas")
    twice = [name for i, name in enumerate(names) if name in names[:i]]
    if twice:
        raise InputError(f"{shown}: column {twice[0]} appears more than once")
    columns = {}
    for name, values in zip(names, table.columns):
        if not (pa.types.is_floating(values.type) or pa.types.is_integer(values.type)
                or pa.types.is_null(values.type)):
            raise InputError(f"{shown}: column {_clipped(name)} holds {values.type}, not "
                             "numbers")
        columns[name] = _float_values(values)
    return columns


def _float_values(values: pa.ChunkedArray) -> np.ndarray:
    """A column of numbers (integer, floating or all null) as float64, null → NaN: read from
    the chunks' buffers (pyarrow's ``to_numpy`` imports pandas, half a second of a command's
    start-up)."""
    import pyarrow as pa

    n = len(values)
    if pa.types.is_null(values.type):
        return np.full(n, np.nan)
    kind = "f" if pa.types.is_floating(values.type) else \
        "i" if pa.types.is_signed_integer(values.type) else "u"
    dtype = np.dtype(f"<{kind}{values.type.bit_width // 8}")
    out = np.empty(n)
    at = 0
    for chunk in values.chunks:
        m, first = len(chunk), chunk.offset
        if m == 0:
            continue
        validity, data = chunk.buffers()[:2]
        part = out[at:at + m]
        part[:] = np.frombuffer(data, dtype=dtype, count=first + m)[first:]
        if chunk.null_count:
            bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), bitorder="little")
            part[bits[first:first + m] == 0] = np.nan
        at += m
    return out


def _clipped(text: str, most: int = 40) -> str:
    """Text from the file (a column's name, the reader's message) as an error shows it: what
    does not print, and bytes that are not UTF-8, as "?" (a binary file's bytes reach the
    terminal otherwise), cut after ``most`` characters."""
    text = "".join(c if c.isprintable() and c != "\ufffd" else "?" for c in text)
    return text if len(text) <= most else text[:most] + "…"


def _first_line(e: Exception) -> str:
    return _clipped(str(e).strip().splitlines()[0], 100) if str(e).strip() else \
        type(e).__name__


def _profile_cables(shown: str, names: list[str], max_cables: int) -> int:
    """The number of cables whose columns the file has: cables 01 … n, each with its four
    quantities, and nothing else beside ``time_s``."""
    if "time_s" not in names:
        raise InputError(f"{shown}: missing column time_s")
    cables = set()
    for name in names:
        match = _CABLE_COLUMN.fullmatch(name)
        known = match is not None and int(match[1]) > 0 and match[2] in _SUFFIXES
        if name != "time_s" and not known:
            raise InputError(f"{shown}: unknown column {_clipped(name)} (the columns are "
                             f"time_s and "
                             f"cableNN_position_mm, _velocity_mm_s, _acceleration_mm_s2, "
                             f"_jerk_mm_s3)")
        if known:
            cables.add(int(match[1]))
    if not cables:
        raise InputError(f"{shown}: no cable columns (cable01_position_mm, …)")
    n = max(cables)
    if n > max_cables:
        raise InputError(f"{shown}: has columns of cable {n:02d}; the arm has {max_cables} "
                         f"cables")
    for cable in range(1, n + 1):
        for quantity, _ in QUANTITIES:
            if column(cable, quantity) not in names:
                raise InputError(f"{shown}: missing column {column(cable, quantity)}")
    return n


def read_sidecar(path: str | Path) -> dict[str, Any]:
    """The JSON sidecar of the profile at ``path`` (``{}`` when there is none): FileError when
    it cannot be read, InputError when it is not a JSON object."""
    import json

    sidecar = sidecar_path(path)
    if not sidecar.exists():
        return {}
    try:
        value = json.loads(sidecar.read_text(encoding="utf-8"))
    except OSError as e:
        raise FileError(f"cannot read {sidecar}: {e.strerror or e}") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"{sidecar}: not JSON ({_first_line(e)})") from None
    if not isinstance(value, dict):
        raise InputError(f"{sidecar}: must hold a JSON object")
    return value


#: how far a time may be from i/rate, in periods (the writer's times are exact)
TIME_TOLERANCE = 1e-6
#: how far at rest a profile must start and end: mm/s, mm/s², mm/s³
REST_TOLERANCE = 1e-9
#: how far the acceleration may be from the velocity's difference, relative to its peak (the
#: controller feeds it forward: it must be the profile's)
ACCELERATION_TOLERANCE = 1e-6


def read_profile(path: str | Path, arm: Any, rate_hz: float = 1000.0,
                 sidecar: dict[str, Any] | None = None) -> tuple[Profile, dict[str, Any]]:
    """A profile file (CSV or Parquet, the columns docs/log-formats.md lists) and its sidecar
    (``{}`` when there is none; ``sidecar``: the one :func:`read_sidecar` read already),
    checked for the controller before any run.

    Refused with an :class:`InputError` naming the column, cable or row (rows count from 1
    after the header): a missing or unknown column, more cables than the arm has, a value that
    is not finite, times that do not start at 0 or are not spaced 1/``rate_hz`` (a file
    sampled at another rate says its rate), a speed above the motor's
    (:func:`motor_speed_limit`), a position that is not the running sum of the velocity
    X(n) = T·Σ_{k≤n} v(k) (Eq. 19) to within one encoder count, an acceleration that is not
    the velocity's difference (v(n) − v(n−1))/T to 1e-6 of its peak (the controller feeds it
    forward), a start or an end not at rest. The jerk column is read, not used.
    A missing or unreadable file is a :class:`FileError`.
    """
    path = Path(path)
    shown = str(path)
    columns = _read_table(path)
    n_cables = _profile_cables(shown, list(columns), len(arm.motor.direction))
    time = columns["time_s"]
    if time.size < 2:
        raise InputError(f"{shown}: needs at least 2 rows (got {time.size})")
    names = ["time_s"] + [column(c, q) for c in range(1, n_cables + 1) for q, _ in QUANTITIES]
    for name in names:
        bad = np.flatnonzero(~np.isfinite(columns[name]))
        if bad.size:
            raise InputError(f"{shown}: {name} at row {bad[0] + 1} must be a finite number "
                             f"(got {columns[name][bad[0]]})")
    period = 1.0 / rate_hz
    tolerance = TIME_TOLERANCE * period
    if abs(time[0]) > tolerance:
        raise InputError(f"{shown}: time_s must start at 0 (got {time[0]:g} s at row 1)")
    step = time[1] - time[0]
    if abs(step - period) > tolerance:
        raise InputError(f"{shown}: sampled at {1 / step:g} Hz (time_s steps by {step:g} s); "
                         f"the controller runs at {rate_hz:g} Hz")
    off = np.flatnonzero(np.abs(time - np.arange(time.size) * period) > tolerance)
    if off.size:
        i = off[0]
        raise InputError(f"{shown}: time_s is not uniform at row {i + 1} (got {time[i]:.9g} s, "
                         f"expected {i * period:.9g} s)")

    def quantity(q: str) -> np.ndarray:
        return np.column_stack([columns[column(c, q)] for c in range(1, n_cables + 1)])

    position, velocity = quantity("position"), quantity("velocity")
    acceleration, jerk = quantity("acceleration"), quantity("jerk")
    v_limit = motor_speed_limit(arm.motor)
    fast = np.abs(velocity) > v_limit
    if fast.any():
        i, c = (int(k) for k in np.argwhere(fast)[0])
        raise InputError(f"{shown}: cable {c + 1:02d} at row {i + 1} moves at "
                         f"{velocity[i, c]:g} mm/s; the motor reaches {v_limit:.3f} mm/s "
                         f"(its no-load speed)")
    for row, where in ((0, "start"), (time.size - 1, "end")):
        for name, values in (("velocity", velocity), ("acceleration", acceleration),
                             ("jerk", jerk)):
            moving = np.flatnonzero(np.abs(values[row]) > REST_TOLERANCE)
            if moving.size:
                c = moving[0]
                raise InputError(f"{shown}: cable {c + 1:02d} does not {where} at rest: "
                                 f"{column(c + 1, name)} is {values[row, c]:g} at row {row + 1}")
    one_count = 1.0 / arm.motor.counts_per_mm
    drift = np.abs(position - np.cumsum(velocity, axis=0) * period)
    if (drift > one_count).any():
        i, c = (int(k) for k in np.argwhere(drift > one_count)[0])
        raise InputError(f"{shown}: {column(c + 1, 'position')} at row {i + 1} is not the "
                         f"running sum of the velocity (off by {drift[i, c]:.3g} mm; "
                         f"X(n) = T·Σ v(k), Eq. 19)")
    derived = np.diff(velocity, axis=0, prepend=0.0) / period
    off = np.abs(acceleration - derived) > ACCELERATION_TOLERANCE * max(1.0, np.abs(derived).max())
    if off.any():
        i, c = (int(k) for k in np.argwhere(off)[0])
        raise InputError(f"{shown}: {column(c + 1, 'acceleration')} at row {i + 1} is not the "
                         f"velocity's difference (got {acceleration[i, c]:g} mm/s², expected "
                         f"{derived[i, c]:g}: a(n) = (v(n) − v(n−1))/T)")
    sidecar = read_sidecar(path) if sidecar is None else sidecar
    cases = tuple(str(c.get("case", "file")) for c in sidecar.get("cables", ())
                  if isinstance(c, dict))
    if len(cases) != n_cables:
        cases = ("file",) * n_cables
    profile = Profile(str(sidecar.get("planner", "file")), period, position, velocity,
                      acceleration, jerk, position[-1].copy(), cases, sample_rate_hz=rate_hz)
    return profile, sidecar
