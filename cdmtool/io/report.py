"""The HTML page of `cdmtool analyze report`: one self-contained file — styles inline,
figures as embedded PNG data URIs, tables, the runs' metadata — that opens in a browser with
no network (it names no external URL at all), and its JSON summary beside it.

Builders return HTML fragments (strings, every text escaped); :func:`page` joins them.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cdmtool.analysis.tracking import MOVING_PHASES

#: the files `analyze report` writes into its folder
REPORT_HTML = "report.html"
REPORT_JSON = "report.json"

_STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 78em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; }
h3 { font-size: 1.05em; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f0f0f0; }
tr.bad td { background: #fde8e8; }
img { max-width: 100%; height: auto; display: block; margin: 0.6em 0; }
.note { color: #8a4b00; } .error { color: #b00020; font-weight: bold; }
pre { background: #f7f7f7; padding: 0.6em; overflow-x: auto; font-size: 0.8em; }
"""


def figure_png(fig, dpi: int = 100) -> bytes:
    """A matplotlib figure as PNG bytes (the figure is closed)."""
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return buffer.getvalue()


def image(png: bytes, alt: str) -> str:
    """An <img> holding ``png`` as a data URI."""
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _cell(value: Any, fmt: str) -> tuple[str, bool]:
    if value is None:
        return "–", False
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (format(value, fmt) if fmt else str(value)), True
    return str(value), False


def table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, str]],
          caption: str = "", bad: Sequence[bool] = ()) -> str:
    """Rows as an HTML table; columns (key, header, number format); rows flagged in ``bad``
    are shaded."""
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h, _ in columns)
    body = []
    for i, row in enumerate(rows):
        cells = []
        for key, _, fmt in columns:
            text, number = _cell(row.get(key), fmt)
            cls = ' class="n"' if number else ""
            cells.append(f"<td{cls}>{html.escape(text)}</td>")
        flag = ' class="bad"' if i < len(bad) and bad[i] else ""
        body.append(f"<tr{flag}>{''.join(cells)}</tr>")
    cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def paragraph(text: str, kind: str = "") -> str:
    cls = f' class="{kind}"' if kind else ""
    return f"<p{cls}>{html.escape(text)}</p>"


def heading(text: str, level: int = 2, anchor: str = "") -> str:
    ident = f' id="{html.escape(anchor)}"' if anchor else ""
    return f"<h{level}{ident}>{html.escape(text)}</h{level}>"


def metadata_list(metadata: dict[str, str], long_after: int = 120) -> str:
    """The run's metadata as a key/value table; long values (the config) folded in a
    <details> block."""
    rows = []
    for key in sorted(metadata):
        value = str(metadata[key])
        if len(value) > long_after or "\n" in value:
            cell = (f"<details><summary>{len(value.splitlines())} lines</summary>"
                    f"<pre>{html.escape(value)}</pre></details>")
        else:
            cell = html.escape(value)
        rows.append(f"<tr><th>{html.escape(key)}</th><td>{cell}</td></tr>")
    return f"<table class=\"meta\"><tbody>{''.join(rows)}</tbody></table>"


def page(title: str, parts: Sequence[str]) -> str:
    """The whole HTML document: ``title`` and the fragments ``parts`` in order."""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>"
            f"<h1>{html.escape(title)}</h1>" + "\n".join(parts) + "</body></html>\n")


def write_report(folder: Path, document: str, summary: dict[str, Any]) -> tuple[Path, Path]:
    """``report.html`` and ``report.json`` in ``folder``, written as one."""
    from cdmtool.io.files import atomic_group, write_json, write_text

    targets = (folder / REPORT_HTML, folder / REPORT_JSON)
    with atomic_group() as group:
        write_text(targets[0], document, group)
        write_json(targets[1], summary, group)
    return targets


# --- the band tables (Section 5.2) as rows, for the page and the text (cli.band_tables) ---

#: a phase's short name in a column header
PHASE_SHORT = {"acceleration": "acc", "constant": "const", "deceleration": "dec"}
#: the band columns: key ``phase.stat``, header, number format
BAND_COLUMNS = [(f"{p}.{k}", f"{PHASE_SHORT[p]} {k}", fmt) for p in MOVING_PHASES
                for k, fmt in (("min", "+.4f"), ("max", "+.4f"), ("rms", ".4f"))]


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
