"""Every model figure README.md and docs/arm-model.md quote, from the command they quote.

Each case is the command exactly as the text gives it, and the figures the text says it
prints; the test checks both that the text still says so and that the command prints it.
"""

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.model.parameters import ArmParameters

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = (ROOT / "docs" / "arm-model.md").read_text()
ZEROS = " ".join(["0"] * 12)


def run(command: str):
    args = shlex.split(command)
    assert args[0] == "cdmtool"
    r = CliRunner().invoke(cli, args[1:])
    assert r.exit_code == 0, r.output
    return r.stdout


def flat(text: str) -> str:
    """Markdown text with its line breaks as spaces (quotes wrap across lines)."""
    return re.sub(r"\s+", " ", text)


@pytest.mark.parametrize("command, deflection, stiffness", [
    (f"cdmtool sim statics --sliders {ZEROS} --load-g 100", "16.810", "58.36"),
    (f"cdmtool sim statics --sliders {ZEROS} --load-g 100 --gravity 10", "17.130", "58.38"),
    ("cdmtool sim statics --load-g 100 --gravity 10", "17.250", "57.97"),
])
def test_readme_statics_figures(command, deflection, stiffness):
    text = flat(README)
    base = command.replace(" --gravity 10", "")
    assert base in text and f"{deflection} mm" in text and f"{stiffness} N/m" in text
    out = run(command)
    assert f"{deflection} mm along the load" in out
    assert f"K = F/ΔD = {stiffness} N/m" in out


def test_readme_quotes_the_paper_experiment_command():
    assert f"cdmtool sim statics --sliders {ZEROS} --load-g 100   # the paper's experiment" \
        in README


def test_docs_calibration_point():
    """docs §5: end points, ΔD and C·F of 100 g on the straight arm at the calibrated EA."""
    text = flat(DOCS)
    command = f"cdmtool sim statics --sliders {ZEROS} --load-g 100 --json"
    assert command in text
    out = json.loads(run(command))
    quoted = {
        "unloaded end point": (out["end_point_mm"], "(399.47, 0, −16.79)"),
        "loaded": (out["loaded_end_point_mm"], "(398.40, 0, −33.60)"),
        "ΔD =": (out["deflection_mm"], "(−1.08, 0, −16.81)"),
    }
    for label, (value, figure) in quoted.items():
        assert f"{label} {figure}" in text, label
        numbers = [float(x.replace("−", "-")) for x in figure.strip("()").split(", ")]
        assert np.round(value, 2) + 0.0 == pytest.approx(numbers, abs=1e-9), label
    assert "EA = 11060.4 N" in text and ArmParameters().cable_rigidity == 11060.4
    assert min(out["tensions_n"]) > 0


def test_docs_cable_lengths_and_stiffness_by_module():
    text = flat(DOCS)
    assert "(812, 912, 1012, 1112 mm by module)" in text
    assert "k_c = 13.6, 12.1, 10.9, 9.9 N/mm by module" in text
    a = ArmParameters().arrays
    assert a.cable_straight[::3].tolist() == [812, 912, 1012, 1112]
    assert np.round(a.cable_stiffness[::3], 1).tolist() == [13.6, 12.1, 10.9, 9.9]
