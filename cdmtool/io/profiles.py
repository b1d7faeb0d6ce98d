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
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cdmtool.errors import FileError
from cdmtool.io.files import AtomicGroup, atomic_group, check_file_target, check_output_path, \
    write_json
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

#: rows per batch given to the CSV writer: bounds the memory of the text, and lets Ctrl-C and
#: SIGTERM through between batches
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
                f.write(_csv_text(batch, options))
            return
        from concurrent.futures import ThreadPoolExecutor

        pool = ThreadPoolExecutor(threads)
        try:
            for text in pool.map(_csv_text, batches, [options] * len(batches)):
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
    from cdmtool.io.config import to_dict

    summary = {k: v for k, v in (profile.summary() if summary is None else summary).items()
               if k not in ("method", "comparison")}
    return {
        "cdmtool_version": __version__,
        "planner": profile.method,
        "limits": to_dict(limits),
        **summary,
    }
