"""The velocity-error band tables (Section 5.2) that `sim run` and `analyze velocity` print:
per cable and per module, min, max and RMS of the error in each phase."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cdmtool.analysis.tracking import MOVING_PHASES
from cdmtool.cli.common import format_table

_SHORT = {"acceleration": "acc", "constant": "const", "deceleration": "dec"}
#: the band columns: key ``phase.stat``, header, number format
BAND_COLUMNS = [(f"{p}.{k}", f"{_SHORT[p]} {k}", fmt) for p in MOVING_PHASES
                for k, fmt in (("min", "+.4f"), ("max", "+.4f"), ("rms", ".4f"))]
#: the line above the tables
BANDS_HEADING = ("velocity error [mm/s] per phase (the paper's bands: ±0.03 accelerating and "
                 "decelerating, ±0.01 at constant velocity)")


def band_rows(entries: Sequence[dict[str, Any]], key: str,
              extra: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """One table row per cable or module (``key``): its ``key``, the phases' min, max and RMS
    and the ``extra`` fields (row key → entry key)."""
    rows = []
    for e in entries:
        row = {key: e[key], **{k: e.get(field) for k, field in (extra or {}).items()}}
        for p in MOVING_PHASES:
            for k in ("min", "max", "rms"):
                row[f"{p}.{k}"] = e[p][f"{k}_mm_s"]
        rows.append(row)
    return rows


def band_tables(summary: dict[str, Any], cable_extra: Sequence[tuple[str, str, str, str]] = ()
                ) -> str:
    """The cable table and the module table of a summary with ``cables`` and ``modules``
    (:func:`cdmtool.analysis.tracking.velocity_error_bands`), a blank line between;
    ``cable_extra``: more cable columns (row key, entry key, header, format)."""
    extra = {key: field for key, field, _, _ in cable_extra}
    cables = format_table(band_rows(summary["cables"], "cable", extra),
                          [("cable", "cable", "02d"), *BAND_COLUMNS,
                           *((key, header, fmt) for key, _, header, fmt in cable_extra)])
    modules = format_table(band_rows(summary["modules"], "module"),
                           [("module", "module", "d"), *BAND_COLUMNS])
    return f"{cables}\n\n{modules}"
