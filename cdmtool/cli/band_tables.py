"""The velocity-error band tables (Section 5.2) that `sim run` and `analyze velocity` print:
per cable and per module, min, max and RMS of the error in each phase."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cdmtool.analysis.tracking import (
    DEVIATION,
    ERROR_NAMES,
    MOVING_PHASES,
    TRACKING_ERROR,
)
from cdmtool.cli.common import format_table
from cdmtool.io.report import BAND_COLUMNS, PHASE_SHORT, band_rows

#: the paper's bands, as the headings say them
PAPER_BANDS_TEXT = "±0.03 accelerating and decelerating, ±0.01 at constant velocity"


def bands_heading(summary: dict[str, Any]) -> str:
    """The line above the tables: which error they hold (the summary's ``judged_error``)."""
    judged = summary.get("judged_error", TRACKING_ERROR)
    return (f"{ERROR_NAMES[judged]} [mm/s] per phase, judged against the paper's bands "
            f"({PAPER_BANDS_TEXT})")


def other_error_table(summary: dict[str, Any]) -> str:
    """Per cable the error that is not judged — its largest |value| per phase — and the
    compensation impedance added (largest |ė|, |e| over the moving phases), with a heading
    line; "" when the summary has no other error and no compensation."""
    judged = summary.get("judged_error", TRACKING_ERROR)
    other = DEVIATION if judged == TRACKING_ERROR else TRACKING_ERROR
    cables = summary["cables"]
    has_other = any(c.get(other) for c in cables)
    has_compensation = any(c.get("compensation") for c in cables)
    if not has_other:
        return ""
    rows, columns = [], [("cable", "cable", "02d")]
    columns += [(p, f"{PHASE_SHORT[p]} max|·|", ".4f") for p in MOVING_PHASES]
    if has_compensation:
        columns += [("rate", "max |ė| [mm/s]", ".4f"), ("e", "max |e| [mm]", ".4f")]
    for c in cables:
        row: dict[str, Any] = {"cable": c["cable"]}
        for p in MOVING_PHASES:
            s = c[other][p]
            row[p] = None if not s["samples"] else max(-s["min_mm_s"], s["max_mm_s"])
        comp = c.get("compensation") or {}
        rates = [v["rate_max_abs_mm_s"] for v in comp.values()
                 if v["rate_max_abs_mm_s"] is not None]
        es = [v["max_abs_mm"] for v in comp.values() if v["max_abs_mm"] is not None]
        row["rate"] = max(rates) if rates else None
        row["e"] = max(es) if es else None
        rows.append(row)
    heading = f"{ERROR_NAMES[other]} [mm/s], its largest |value| per phase"
    if has_compensation:
        heading += ", and the compensation impedance added (ė = v_c − v_d, e)"
    return f"{heading}\n{format_table(rows, columns)}"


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
