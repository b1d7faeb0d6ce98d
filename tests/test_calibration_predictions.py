"""Predictions, not fits (issue 17 §3): calibrate on one experiment — the unloaded and 100 g pair
of `sim run`, impedance off — on an emulated arm with a hidden config (tests/test_calibration.py's
TRUTH), then predict what it was not fitted to: 200 g and 300 g, a bent pose, the load
experiment's limit and the stiffness experiment's two runs, the impedance run included. The table of predicted against "measured" (the
hidden arm's own) in docs/calibration.md is the one this test makes, from the commands it
quotes; ``CDMTOOL_WRITE_DOCS=1`` writes it there, otherwise the test checks it is there."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.control.settings import PAPER_STIFFENING
from cdmtool.config import load_config
from cdmtool.model.experiments import impedance_for_stiffening
from test_calibration import TRUTH, toml_of

DOC = Path(__file__).parent.parent / "docs" / "calibration.md"
BEGIN, END = "<!-- predictions: tests/test_calibration_predictions.py -->", "<!-- end -->"
#: the calibration experiment's move (the stiffness experiment's bend: pitch joints 2 and 6)
BEND = ["0", "4", "0", "0", "0", "4", "0", "0"]
#: the bent pose predicted (the demo's bend)
POSE = ["0", "12", "0", "0", "0", "10", "8", "0"]
#: the stiffness experiment's move, planned within the hidden arm's drives: its friction ×2
#: leaves them 4.07 mm/s (motor_speed_limit), below the default v_max of 6 mm/s [mm/s]
STIFFNESS_V_MAX = 3.5
#: its rests: that arm's loaded runs come to rest later than the experiment's 3 s allow [s]
STIFFNESS_SETTLE_S = 6


def cdm(*args) -> dict:
    r = CliRunner().invoke(cli, [str(a) for a in args] + ["--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def _config(flag: list, *args) -> dict:
    return cdm(*flag, *args)


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("predictions")
    truth, host = tmp / "truth.toml", tmp / "host.toml"
    truth.write_text(toml_of(TRUTH))
    host.write_text(toml_of({"control": {"impedance": False}}))
    logs = [tmp / "unloaded.mcap", tmp / "loaded.mcap"]
    for load, log in zip((0, 100), logs):
        cdm("--config", host, "sim", "run", "--to-joints", *BEND, "--load-g", load,
            "--settle-s", 3, "--plant-config", truth, "-o", log)
    overlay = tmp / "calibrated.toml"
    cdm("analyze", "calibrate", *logs, "-o", overlay)
    # impedance with K_d = k·β/(β − 1) of the host's own k (β the default's): the default's
    # for the default, the calibrated for the calibrated and for the hidden arm it runs on
    impedance = {}
    for name, path, model in (("default", None, None), ("calibrated", overlay, overlay),
                              ("measured", truth, overlay)):
        k = load_config(model).arm.arrays.cable_stiffness
        kd = impedance_for_stiffening(k, PAPER_STIFFENING)
        text = "" if path is None else path.read_text()
        impedance[name] = tmp / f"{name}-impedance.toml"
        impedance[name].write_text(text + "\n" + toml_of(
            {"control": {"stiffness": [round(float(x), 4) for x in kd]}}))
    configs = {"default": [], "calibrated": ["--config", overlay], "measured": ["--config", truth]}

    def statics(flag: list, load: float, *pose) -> float:
        """The deflection, or NaN where `sim statics` refuses: the arm does not hold it."""
        r = CliRunner().invoke(cli, [str(a) for a in [*flag, "sim", "statics", "--load-g", load,
                                                      *pose, "--json"]])
        if r.exit_code == 3 and "more than the arm can hold" in r.output:
            return float("nan")
        assert r.exit_code == 0, r.output
        return json.loads(r.stdout)["deflection_along_load_mm"]

    rows = []
    for load in (100, 200, 300):
        rows.append((f"deflection, straight, {load} g [mm]",
                     f"sim statics --load-g {load}",
                     {n: statics(f, load) for n, f in configs.items()}))
    # the host holds the pose with its own model's sliders; the hidden arm gets those sliders
    sliders = {n: [f"{x:.6f}" for x in _config(f, "sim", "statics", "--joints", *POSE)[
        "slider_positions_mm"]] for n, f in configs.items() if n != "measured"}
    rows.append(("deflection, bent 0 12 0 0 0 10 8 0, 100 g [mm]",
                 "sim statics --load-g 100 --sliders X (X: the host's static map of the pose)",
                 {"default": statics(configs["default"], 100, "--sliders", *sliders["default"]),
                  "calibrated": statics(configs["calibrated"], 100, "--sliders",
                                        *sliders["calibrated"]),
                  "measured": statics(configs["measured"], 100, "--sliders",
                                      *sliders["calibrated"])}))
    rows.append(("largest load held, straight, no impedance [g]", "sim load",
                 {n: cdm("--config", impedance[n], "sim", "load")["largest_load_g"]
                  for n in configs}))
    # the stiffness experiment (Fig. 11), its impedance run included: the host's controller
    # with K_d from its own model's k (control.stiffening), on its own model (default,
    # calibrated) and on the hidden arm
    stiffness = {}
    for name, base, plant in (("default", None, None), ("calibrated", overlay, None),
                              ("measured", overlay, truth)):
        config = tmp / f"{name}-stiffness.toml"
        config.write_text(("" if base is None else base.read_text()) + "\n" + toml_of(
            {"planner": {"limits": {"v_max": STIFFNESS_V_MAX}}}))
        stiffness[name] = cdm("--config", config, "sim", "stiffness", "--settle-s",
                              STIFFNESS_SETTLE_S, "-o", tmp / f"{name}-fig11",
                              *(["--plant-config", plant] if plant else []))
    command = (f"sim stiffness --settle-s {STIFFNESS_SETTLE_S} "
               f"(planner.limits.v_max = {STIFFNESS_V_MAX:g})")
    rows.append(("stiffness experiment, error 1 (100 g, no impedance) [mm]", command,
                 {n: s["error_1_mm"] for n, s in stiffness.items()}))
    rows.append(("stiffness experiment, error 2 (100 g, impedance) [mm]", command,
                 {n: s["error_2_mm"] for n, s in stiffness.items()}))
    return rows


def markdown(rows) -> str:
    lines = ["| quantity | command | default config | calibrated | measured (hidden arm) "
             "| calibrated − measured |", "|---|---|---|---|---|---|"]
    for what, command, v in rows:
        miss = 100.0 * (v["calibrated"] - v["measured"]) / v["measured"]
        shown = {k: "not held" if x != x else f"{x:.2f}" for k, x in v.items()}
        lines.append(f"| {what} | `{command}` | {shown['default']} | {shown['calibrated']} | "
                     f"{shown['measured']} | {miss:+.1f} % |")
    return "\n".join(lines)


@pytest.mark.slow
def test_the_calibration_predicts_what_it_was_not_fitted_to(table):
    for what, _, v in table:
        tolerance = 0.05 if "load held" in what else 0.03
        assert abs(v["calibrated"] - v["measured"]) <= tolerance * abs(v["measured"]), what
    straight = table[0][2]
    assert abs(straight["default"] - straight["measured"]) > 0.15 * straight["measured"]
    impedance = table[-1][2]   # the impedance run: the default's K_d and EA are off too
    assert abs(impedance["default"] - impedance["measured"]) > 0.1 * impedance["measured"]


@pytest.mark.slow
def test_the_docs_hold_this_table(table):
    text = markdown(table)
    doc = DOC.read_text(encoding="utf-8")
    pattern = re.compile(re.escape(BEGIN) + r"\n(?:.*?\n)?" + re.escape(END), re.S)
    assert pattern.search(doc), f"{DOC} has no {BEGIN} … {END} block"
    block = f"{BEGIN}\n{text}\n{END}"
    if os.environ.get("CDMTOOL_WRITE_DOCS") == "1":
        DOC.write_text(pattern.sub(lambda _: block, doc), encoding="utf-8")
        doc = DOC.read_text(encoding="utf-8")
    assert block in doc, "docs/calibration.md's table differs: rerun with CDMTOOL_WRITE_DOCS=1"
    np.testing.assert_array_equal([len(r[2]) for r in table], [3] * len(table))
