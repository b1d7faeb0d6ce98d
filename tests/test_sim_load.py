"""The load experiment (Fig. 10): cdmtool.model.experiments and `cdmtool sim load`."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings, strategies as st

from cdmtool.cli.main import cli
from cdmtool.control.design import impedance_design
from cdmtool.control.settings import ControlSettings
from cdmtool.errors import InputError
from cdmtool.model.experiments import (
    compensated_cable_stiffness,
    impedance_end_stiffness,
    impedance_for_stiffening,
    largest_load,
    load_case,
    pull_in_current,
)
from cdmtool.model.parameters import ArmParameters
from cdmtool.model.poses import holding_slider_positions
from cdmtool.model.statics import end_stiffness, static_equilibrium

ARM = ArmParameters()
K = ARM.arrays.cable_stiffness
STRAIGHT = np.zeros(8)
HELD = holding_slider_positions(ARM, STRAIGHT)
K_D = impedance_design(ControlSettings(), ARM).stiffness


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


@settings(max_examples=50, deadline=None)
@given(st.floats(1.01, 100.0))
def test_the_compensation_stiffens_each_cable_by_beta(beta):
    kd = impedance_for_stiffening(K, beta)
    assert compensated_cable_stiffness(K, kd) == pytest.approx(beta * K, rel=1e-9)


def test_k_d_at_or_below_the_cable_stiffness_is_refused_naming_the_cable():
    kd = K * 2.0
    kd[6] = K[6]
    with pytest.raises(InputError, match=r"cable 07: K_d = .* must exceed .* k = EA/ℓ = 10\.93"):
        compensated_cable_stiffness(K, kd)


def test_without_compensation_the_deflection_is_the_plain_arms():
    plain = end_stiffness(ARM, HELD, 100.0, q_start=STRAIGHT)
    weak = impedance_end_stiffness(ARM, HELD, K * 1e9, 100.0, q_start=STRAIGHT)
    assert weak.stiffness.deflection_along_load_mm == pytest.approx(
        plain.deflection_along_load_mm, rel=1e-6)


def test_the_compensated_equilibrium_is_the_real_arms_at_the_compensated_sliders():
    # e = ΔF/K_d at rest: the arm itself, at sliders X + e, rests where the stiffened model
    # says, with the tensions F_d + K_d·e
    found = impedance_end_stiffness(ARM, HELD, K_D, 100.0, q_start=STRAIGHT)
    unloaded = static_equilibrium(ARM, HELD, 0.0, q_start=STRAIGHT)
    assert np.allclose(found.stiffness.unloaded.joints, unloaded.joints, atol=1e-9)
    real = static_equilibrium(ARM, found.slider_positions_mm, 100.0,
                              q_start=found.stiffness.loaded.joints)
    assert np.allclose(real.joints, found.stiffness.loaded.joints, atol=1e-8)
    assert np.allclose(real.tensions, unloaded.tensions + K_D * found.compensation_mm, atol=1e-6)
    # and it is far stiffer than the plain arm's 16.9 mm
    assert 1.5 < found.stiffness.deflection_along_load_mm < 2.3


def test_margins_are_the_distances_to_each_limit():
    case = load_case(ARM, HELD, 100.0, q_start=STRAIGHT)
    t = case.stiffness.loaded.tensions
    assert case.margins["tension"] == pytest.approx(ARM.max_tension - t.max())
    assert case.margins["joints"] == pytest.approx(
        35.0 - np.degrees(np.abs(case.stiffness.loaded.joints)).max())
    assert case.margins["slider_travel"] == pytest.approx(25.0 - np.abs(HELD).max())
    assert case.margins["current"] == pytest.approx(10.0 - pull_in_current(ARM, t.max()))
    assert case.holds and not case.violations


def test_pull_in_current_matches_the_dynamics_3100_n_at_10_a():
    # the dynamics' docstring: 10 A pull in up to ≈ 3100 N with the defaults
    assert pull_in_current(ARM, 3100.0) == pytest.approx(10.0, rel=0.02)
    assert pull_in_current(ARM, 0.0) == pytest.approx(0.03 / 0.18)


def test_the_model_arm_holds_200_g_and_gives_way_at_300_g():
    assert load_case(ARM, HELD, 200.0, q_start=STRAIGHT).holds
    case = load_case(ARM, HELD, 300.0, q_start=STRAIGHT)
    assert not case.holds and case.margins["joints"] < 0
    assert any("beyond its limit" in v for v in case.violations)


def test_the_largest_load_is_held_and_one_gram_more_is_not():
    for kd in (None, K_D):
        best = largest_load(ARM, HELD, q_start=STRAIGHT, impedance_stiffness=kd)
        assert load_case(ARM, HELD, best, q_start=STRAIGHT, impedance_stiffness=kd).holds
        assert not load_case(ARM, HELD, best + 1.0, q_start=STRAIGHT,
                             impedance_stiffness=kd).holds


def test_sim_load_json_reports_every_load_and_the_largest_beside_the_papers():
    r = run("sim", "load", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert [c["load_g"] for c in out["loads"]] == [100, 200, 300, 500]
    first = out["loads"][0]
    assert first["force_n"] == pytest.approx(0.981)
    assert first["deflection_along_load_mm"] == pytest.approx(16.92, abs=0.01)
    assert first["impedance"]["deflection_along_load_mm"] < 2.3
    assert set(first["margins"]) == {"tension", "joints", "slider_travel", "current"}
    assert [c["holds"] for c in out["loads"]] == [True, True, False, False]
    assert out["loads"][2]["slack_cables"] == [2, 4]
    assert out["paper_limit_load_g"] == 500
    assert 200 < out["largest_load_g"] < 300
    assert out["largest_load_impedance_g"] > out["paper_limit_load_g"]


def test_sim_load_prints_the_table_and_the_limit_load():
    r = run("sim", "load", "--loads-g", "100, 300")
    assert r.exit_code == 0, r.output
    assert "largest load held within the limits: 291 g without impedance control" in r.stdout
    assert "the paper's limit load: 500 g" in r.stdout
    assert "300 g: a joint rests" in r.stderr


@pytest.mark.parametrize("loads,code,message", [
    ("100,-5", 3, "--loads-g must be > 0 g (got -5)"),
    ("0", 3, "--loads-g must be > 0 g (got 0)"),
    ("nan", 3, "--loads-g"),
    ("1 2", 2, "is not a number"),
    ("100,,200", 2, "field 2"),
])
def test_bad_loads_are_refused_before_any_work(loads, code, message):
    r = run("sim", "load", "--loads-g", loads)
    assert r.exit_code == code and message in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: ")


def test_a_load_without_any_equilibrium_is_reported_as_not_held_not_an_abort():
    r = run("sim", "load", "--loads-g", "100,1e30", "--json")
    assert r.exit_code == 0, r.output
    huge = json.loads(r.stdout)["loads"][1]
    assert huge["holds"] is False and "no static equilibrium" in huge["violations"][0]
    assert huge["force_n"] == pytest.approx(9.81e27)
    r = run("sim", "load", "--loads-g", "1e30")
    assert r.exit_code == 0 and "1e+30 g: no static equilibrium" in r.stderr


def test_plot_draws_fig_10_and_a_bad_figure_name_is_refused_before_any_work(tmp_path):
    r = run("sim", "load", "--loads-g", "100,300", "--plot", tmp_path / "fig10.png", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["figure"] == str(tmp_path / "fig10.png")
    assert (tmp_path / "fig10.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig10.png"]  # no temporaries
    r = run("sim", "load", "--plot", tmp_path / "fig10.txt")
    assert r.exit_code == 3 and r.stderr.startswith("error: ") and "fig10.txt" in r.stderr
    assert r.stdout == ""
