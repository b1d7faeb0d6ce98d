"""The report of `cdmtool analyze report`: each log's part (read, analysed and drawn in a
worker process: :func:`analyse_for_report`), the stiffness between the logs of one profile,
and the page and its JSON summary. The analysis is :mod:`cdmtool.analysis` (pure); the page's
builders are :mod:`cdmtool.io.report`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cdmtool.analysis.trajectories import STATIONARY_RULE, stiffness_results
from cdmtool.analysis.velocity import velocity_analysis
from cdmtool.io.analysis_inputs import (
    is_raw_log_file,
    load_velocity,
    read_velocity_run_log,
    run_log_trajectory,
    run_log_velocity,
)


def counts_text(s: dict[str, Any]) -> str:
    """A velocity summary's span and counts in one line (the definitions:
    :mod:`cdmtool.analysis.velocity`)."""
    if s.get("ticks") is not None:
        span = (f"{s['ticks']:,} ticks over {s['duration_s']:.3f} s: {s['skipped_ticks']} "
                f"skipped, {s['late_ticks']} late")
    else:
        span = f"{s['duration_s']:.3f} s of frames"
    frames = ("no CAN frames" if s["lost_frames"] is None else
              f"feedback frames lost {s['lost_frames']}, late {s['late_frames']}")
    return f"{span}; {frames}; source: {s['source']}"


def alignment_text(a: dict[str, Any]) -> str:
    """A raw log's alignment (its summary's ``alignment``) in one line."""
    fit = "-" if a["fit"] is None else f"{a['fit']:.3f}"
    return (f"profile's time 0 at {a['offset_s']:+.4f} s from the log's first frame "
            f"({a['method']}); fit: RMS {a['rms_mm_s']:.4f} mm/s against the profile's "
            f"{a['moving_rms_mm_s']:.4f} mm/s over {a['moving_frames']} frames (ratio {fit}"
            f"{', POOR' if a['poor'] else ''})")


def analyse_for_report(path: str, config, raw_options: tuple = (None, None, None)
                       ) -> dict[str, Any]:
    """One log's part of a report (run in a worker process): its metadata, its velocity
    analysis and Fig. 9 as PNG, its end-point trajectory; ``error`` instead of what could not
    be read or analysed. ``raw_options``: (profile, offset, bus channels) for raw CAN logs."""
    from cdmtool.errors import CdmError
    from cdmtool.io.loop_figures import velocity_figure
    from cdmtool.io.report import figure_png

    out: dict[str, Any] = {"path": path, "metadata": {}, "velocity": None, "figure": None,
                           "trajectory": None, "error": None}
    try:
        log = Path(path)
        run = None
        if is_raw_log_file(log):
            data = load_velocity(log, config, *raw_options)
        else:   # read once: the velocities and the end point
            run = read_velocity_run_log(log, config)
            data = run_log_velocity(run, config)
        out["metadata"] = data.metadata
        summary, phases = velocity_analysis(data)
        out["velocity"] = summary
        out["figure"] = figure_png(velocity_figure(data, phases, summary))
        if run is not None:
            try:
                out["trajectory"] = run_log_trajectory(run)
            except CdmError:
                pass  # no end point: no stiffness for this log
    except CdmError as e:
        out["error"] = str(e)
    return out


def _number(metadata: dict[str, str], key: str) -> float | None:
    try:
        return float(metadata[key])
    except (KeyError, ValueError):
        return None


def report_stiffness(parts: list[dict[str, Any]]
                     ) -> tuple[list[tuple[dict[str, Any], bytes | None]], list[str]]:
    """Stiffness between the logs of a report, where it applies: each loaded run (metadata
    load_g > 0) against the unloaded run (load_g = 0) of the same profile (profile_sha256),
    F = load_g·g of the loaded run's metadata. One (summary, Fig. 11 PNG) per unloaded run
    that has loaded ones, and the loaded runs without an unloaded one of their profile."""
    from cdmtool.errors import CdmError
    from cdmtool.io.experiment_figures import stiffness_figure
    from cdmtool.io.report import figure_png
    from cdmtool.model.parameters import GRAVITY_M_S2

    analysed = [p for p in parts if p["error"] is None]
    usable = [p for p in analysed if p["trajectory"] is not None]
    refs = [p for p in usable if _number(p["metadata"], "load_g") == 0.0]
    loaded = [p for p in usable if (_number(p["metadata"], "load_g") or 0.0) > 0.0]
    # a loaded run without an end-point trajectory (a run on the arm) has no stiffness either
    loaded_all = [p for p in analysed if (_number(p["metadata"], "load_g") or 0.0) > 0.0]
    groups, matched = [], set()
    for ref in refs:
        sha = ref["metadata"].get("profile_sha256")
        same = [p for p in loaded if sha and p["path"] not in matched
                and p["metadata"].get("profile_sha256") == sha]
        if not same:
            continue
        matched |= {p["path"] for p in same}
        entries, figures_input, results = [], [], []
        force = None
        for p in same:
            f = _number(p["metadata"], "load_g") * 1e-3 * \
                (_number(p["metadata"], "gravity") or GRAVITY_M_S2)
            try:
                (_, t, r), = stiffness_results(ref["trajectory"],
                                               [(p["path"], *p["trajectory"])], f, None)
            except CdmError as e:
                entries.append({"loaded": p["path"], "error": str(e)})
                continue
            force = f if force is None else force
            impedance = {"true": "on", "false": "off"}.get(p["metadata"].get("impedance", ""),
                                                          "?")
            label = f"{Path(p['path']).name} (impedance {impedance})"
            results.append((label, t, r))
            figures_input.append((label, *p["trajectory"]))
            entries.append({"loaded": p["path"], "delta_d_mm": r.final_error_mm, "force_n": f,
                            "stiffness_n_m": r.stiffness_n_m,
                            "stationary_from_s": r.stationary_from_s})
        summary = {"reference": ref["path"], "stationary": STATIONARY_RULE, "loaded": entries}
        png = None
        if results:
            png = figure_png(stiffness_figure((Path(ref["path"]).name, *ref["trajectory"]),
                                              figures_input, results, force))
        groups.append((summary, png))
    return groups, [p["path"] for p in loaded_all if p["path"] not in matched]


def _velocity_html(part: dict[str, Any]) -> list[str]:
    from cdmtool.analysis.tracking import ERROR_NAMES, MOVING_PHASES
    from cdmtool.io.report import BAND_COLUMNS, band_rows, image, paragraph, table

    s = part["velocity"]
    judged = ERROR_NAMES[s["judged_error"]]
    out = [paragraph(counts_text(s))]
    if "alignment" in s:
        out.append(paragraph(alignment_text(s["alignment"]),
                             "note" if s["alignment"]["poor"] else ""))
    out += [paragraph(meaning) for meaning in s.get("errors", {}).values()]
    out += [paragraph(f"note: {n}", "note") for n in s.get("notes", [])]
    out.append(image(part["figure"], f"Fig. 9 of {Path(part['path']).name}"))
    from cdmtool.analysis.tracking import PAPER_BANDS_MM_S

    def outside(entry):
        return any(entry[p]["samples"] and max(-entry[p]["min_mm_s"], entry[p]["max_mm_s"])
                   > PAPER_BANDS_MM_S[p] for p in MOVING_PHASES)

    counted = [("lost", "lost", "d"), ("late", "late", "d")] \
        if s["lost_frames"] is not None else []   # a log with CAN frames to count
    out.append(table(band_rows(s["cables"], "cable", {"lost": "lost_frames",
                                                       "late": "late_frames"}),
                     [("cable", "cable", "02d"), *BAND_COLUMNS, *counted],
                     f"{judged} [mm/s] per cable (shaded: outside the paper's bands, "
                     "±0.03 accelerating and decelerating, ±0.01 at constant velocity)",
                     [outside(c) for c in s["cables"]]))
    out.append(table(band_rows(s["modules"], "module"), [("module", "module", "d"),
                                                         *BAND_COLUMNS],
                     f"{judged} [mm/s] per module", [outside(m) for m in s["modules"]]))
    other = [k for k, v in s.get("errors", {}).items() if k != s["judged_error"]]
    for key in other:   # the error not judged, beside it
        view = [{"cable": c["cable"], **c[key]} for c in s["cables"]]
        out.append(table(band_rows(view, "cable"), [("cable", "cable", "02d"), *BAND_COLUMNS],
                         f"{ERROR_NAMES[key]} [mm/s] per cable (not judged)"))
    return out


def report_document(parts: list[dict[str, Any]], stiffness, unmatched: list[str]) -> str:
    """The page: the stiffness groups of :func:`report_stiffness`, then each log."""
    from cdmtool.io.report import heading, image, metadata_list, page, paragraph, table

    body = [paragraph(f"{len(parts)} log{'s' if len(parts) != 1 else ''}: "
                      + ", ".join(Path(p["path"]).name for p in parts))]
    if stiffness or unmatched:
        body.append(heading("Stiffness (Fig. 11, Eq. 38)", 2, "stiffness"))
    for summary, png in stiffness:
        body.append(paragraph(f"reference: {summary['reference']}; {summary['stationary']}"))
        if png is not None:
            body.append(image(png, "Fig. 11: trajectories and errors"))
        body.append(table(summary["loaded"],
                          [("loaded", "loaded", ""), ("delta_d_mm", "ΔD [mm]", ".3f"),
                           ("force_n", "F [N]", ".4g"), ("stiffness_n_m", "K [N/m]", ".2f"),
                           ("stationary_from_s", "stationary from [s]", ".3f"),
                           ("error", "error", "")], "stiffness of each loaded run"))
    without_trajectory = {p["path"] for p in parts if p["trajectory"] is None}
    for path in unmatched:
        why = "it holds no end-point trajectory (on the arm nothing measures the end point)" \
            if path in without_trajectory else "no unloaded log of its profile (metadata " \
            "load_g = 0, the same profile_sha256) in the report"
        body.append(paragraph(f"no stiffness for {path}: {why}", "note"))
    for i, part in enumerate(parts, start=1):
        body.append(heading(f"{Path(part['path']).name}", 2, f"log{i}"))
        if part["error"] is not None:
            body.append(paragraph(f"not analysed: {part['error']}", "error"))
            continue
        body.append(heading("Velocity tracking (Fig. 9)", 3))
        body += _velocity_html(part)
        if part["metadata"]:
            body.append(heading("Metadata", 3))
            body.append(metadata_list(part["metadata"]))
    return page("cdmtool report", body)


def report_summary(parts, stiffness, unmatched: list[str]) -> dict[str, Any]:
    return {"logs": [{"path": p["path"], "error": p["error"], "velocity": p["velocity"],
                      "metadata": {k: v for k, v in p["metadata"].items() if k != "config"}}
                     for p in parts],
            "stiffness": [summary for summary, _ in stiffness],
            "stiffness_unmatched": unmatched}
