"""Every model figure docs/commands.md and docs/arm-model.md quote, from the command they quote.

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
COMMANDS = (ROOT / "docs" / "commands.md").read_text()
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
def test_commands_doc_statics_figures(command, deflection, stiffness):
    text = flat(COMMANDS)
    base = command.replace(" --gravity 10", "")
    assert base in text and f"{deflection} mm" in text and f"{stiffness} N/m" in text
    out = run(command)
    assert f"{deflection} mm along the load" in out
    assert f"K = F/ΔD = {stiffness} N/m" in out


def test_commands_doc_quotes_the_paper_experiment_command():
    assert f"cdmtool sim statics --sliders {ZEROS} --load-g 100   # the paper's experiment" \
        in COMMANDS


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


# figures of the model that docs/arm-model.md (and docs/commands.md) quote from its functions

def _docs_has(*phrases):
    text = flat(DOCS)
    for phrase in phrases:
        assert phrase in text, phrase


def test_docs_geometry_figures_at_the_calibration_point():
    from cdmtool.model import statics

    _docs_has("softest joint-space stiffness eigenvalue is 317 N·mm/rad²",
              "the tensions stay within 8.5–42 N with 100 g",
              "cables first go slack between 200 g and 300 g",
              "the linear prediction C·F = (−0.72, 0, −16.87) mm")
    arm, zero = ArmParameters(), np.zeros(12)
    unloaded = statics.static_equilibrium(arm, zero)
    assert round(float(np.linalg.eigvalsh(unloaded.joint_stiffness)[0])) == 317
    loaded = statics.end_stiffness(arm, zero, 100.0)
    assert round(loaded.loaded.tensions.min(), 1) == 8.5
    assert round(loaded.loaded.tensions.max()) == 42
    assert np.round(loaded.linear_deflection_mm, 2) + 0.0 == pytest.approx([-0.72, 0, -16.87])
    assert not statics.static_equilibrium(arm, zero, 200.0).slack.any()
    assert statics.static_equilibrium(arm, zero, 300.0).slack.any()


def test_kinematic_sliders_let_a_bent_arm_bend_further():
    """docs/commands.md and docs/arm-model.md §4: 18–103 % (median 50 %) for 40 random poses
    within half the limits."""
    from cdmtool.model import statics
    from cdmtool.model.cables import slider_positions

    assert "settles further bent, by 18–103 % of its bend" in flat(COMMANDS)
    _docs_has("|q_rest − q|/|q| is 18–103 % (median 50 %) for 40 random poses within half the "
              "limits (seed 0), without gravity")
    arm = ArmParameters()
    rng = np.random.default_rng(0)
    ratios = []
    for _ in range(40):
        q = rng.uniform(-0.5, 0.5, 8) * arm.joint_limits
        rest = statics.static_equilibrium(arm, slider_positions(q, arm), gravity=0.0,
                                          q_start=q).joints
        ratios.append(np.linalg.norm(rest - q) / np.linalg.norm(q))
    assert [round(100 * f(ratios)) for f in (np.min, np.max, np.median)] == [18, 103, 50]


def test_docs_dynamics_figures():
    import math

    from scipy.linalg import eigh

    from cdmtool.model import engine, statics
    from cdmtool.model.dynamics import ArmDynamics

    _docs_has("the default arm's modes are 4.3–29 Hz unloaded (2.9–23 Hz with 100 g)",
              "after hanging 100 g the end is within 0.1 mm of its new equilibrium after 5 s and "
              "within 1 µm after 8 s",
              "10 A (1.8 N·m) pull a cable in up to ≈ 3100 N",
              "the lowest pair of link modes is lightly damped (ζ ≈ 0.10), the next pair nearly "
              "critically (ζ ≈ 0.86), the higher ones are overdamped (ζ > 4)")
    arm, zero = ArmParameters(), np.zeros(12)
    kernels = engine.compiled()
    for load, (low, high) in ((0.0, (4.3, 29)), (100.0, (2.9, 23))):
        sim = ArmDynamics(arm, load_g=load)
        q = sim.state.joints
        hess, mass = np.empty((8, 8)), np.empty((8, 8))
        kernels.potential_hessian(q, zero, arm.kernel_arrays, sim._loads[:4], sim._loads[4:-1],
                                  1e-6, np.empty(12), np.empty(8), hess)
        kernels.mass_matrix(q, arm.kernel_arrays, sim._loads[-1], mass)
        omega_sq, modes = eigh(1000.0 * hess, mass)
        hz = np.sqrt(omega_sq) / (2 * math.pi)
        assert (round(hz.min(), 1), round(hz.max())) == (low, high)
        assert sim.substeps == 1
        if load:  # damping ratios ζ = φᵀDφ / (2ω·φᵀMφ) of the modes
            damping = 1000.0 * np.diag(arm.joint_damping)
            zeta = [modes[:, i] @ damping @ modes[:, i]
                    / (2 * math.sqrt(omega_sq[i]) * (modes[:, i] @ mass @ modes[:, i]))
                    for i in range(8)]
            assert [round(z, 2) for z in zeta[:2]] == [0.10, 0.10]
            assert all(abs(z - 0.86) < 0.01 for z in zeta[2:4])
            assert min(zeta[4:]) > 4
    sim = ArmDynamics(arm)
    sim.set_load(100.0)
    final = statics.end_stiffness(arm, zero, 100.0).loaded.end_point
    sim.run(np.zeros((5000, 12)))
    assert np.linalg.norm(sim.state.end_point - final) < 0.1
    sim.run(np.zeros((3000, 12)))
    assert np.linalg.norm(sim.state.end_point - final) < 1e-3
    assert "a 400 N cable moves less than 1 µm in 10 s, while 10 A still pull one in up to " \
        "≈ 3100 N" in flat(COMMANDS)  # the 400 N: test_zero_current_holds_a_400N_cable_for_10_s
    m = arm.motor
    pull = (m.torque_constant * m.max_current - m.coulomb_friction) / (
        m.screw_friction * m.screw_radius * 1e-3 + m.lead * 1e-3 / (2 * math.pi))
    assert round(pull, -2) == 3100 and m.torque_constant * m.max_current == pytest.approx(1.8)


def test_commands_doc_travel_and_smallest_load():
    from cdmtool.model.poses import holding_slider_positions

    text = flat(COMMANDS)
    assert "all eight joints at 35° would need 37 mm" in text
    assert "about 1 µN (0.1 mg) on the straight arm" in text
    arm = ArmParameters()
    x = holding_slider_positions(arm, np.radians([35.0] * 8))
    assert round(float(np.abs(x).max())) == 37
    r = CliRunner().invoke(cli, ["sim", "statics", "--load-g", "1e-9"])
    assert r.exit_code == 3
    smallest = float(re.search(r"give a larger load \(≥ ([0-9.e+-]+) N\)", r.stderr).group(1))
    assert round(smallest * 1e6) == 1 and round(smallest / 9.81e-3 * 1e3, 1) == 0.1  # µN, mg
