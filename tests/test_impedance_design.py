"""K_d from the stiffening β and the model's k, the margin, M_d and B_d from a settling time
(cdmtool.control.design), and where the tool shows and enforces them."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from cdmtool.cli.main import cli
from cdmtool.control.design import (
    impedance_design,
    inertia_and_damping,
    tension_loop_poles,
)
from cdmtool.control.settings import ControlSettings
from cdmtool.errors import InputError
from cdmtool.model.parameters import ArmParameters

ARM = ArmParameters()
K = ARM.arrays.cable_stiffness


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def test_k_d_is_k_beta_over_beta_minus_1_of_the_arm_in_use():
    for rigidity in (ARM.cable_rigidity, 1.2 * ARM.cable_rigidity):
        arm = dataclasses.replace(ARM, cable_rigidity=rigidity)
        design = impedance_design(ControlSettings(stiffening=8.58), arm)
        k = arm.arrays.cable_stiffness
        np.testing.assert_allclose(design.stiffness, k * 8.58 / 7.58, rtol=1e-12)
        np.testing.assert_allclose(design.cable_stiffening, 8.58, rtol=1e-12)
        np.testing.assert_allclose(design.margin, 1 / 7.58, rtol=1e-12)  # 13.2 %
        design.check()


def test_an_explicit_k_d_wins_and_is_checked_like_a_derived_one():
    explicit = tuple(float(x) for x in 1.5 * K)
    design = impedance_design(ControlSettings(stiffness=explicit), ARM)
    assert design.stiffening is None and np.array_equal(design.stiffness, explicit)
    np.testing.assert_allclose(design.margin, 0.5)
    low = impedance_design(ControlSettings(stiffness=tuple(1.02 * K)), ARM)
    with pytest.raises(InputError, match=r"cable 01: .* margin K_d/k − 1 is 2 % .* below "
                                         r"control.min_margin = 5 %: raise its "
                                         r"control.stiffness to at least 14.3 N/mm"):
        low.check()
    impedance_design(ControlSettings(stiffness=tuple(1.02 * K), min_margin=0.01), ARM).check()


def test_a_margin_below_the_minimum_is_refused_with_the_largest_beta_that_passes():
    with pytest.raises(InputError, match=r"lower control.stiffening to at most 21") as e:
        impedance_design(ControlSettings(stiffening=30.0), ARM).check()
    assert "margin K_d/k − 1 is 3.45 %" in str(e.value)
    impedance_design(ControlSettings(stiffening=21.0), ARM).check()


@given(u=st.floats(0.0, 0.5), m=st.floats(0.01, 1.0))
@settings(max_examples=50, deadline=None)
def test_the_suggested_beta_passes_at_k_times_1_plus_u_and_a_larger_one_does_not(u, m):
    ratio = (1 + m) * (1 + u)
    beta = ratio / (ratio - 1)
    arm = dataclasses.replace(ARM, cable_rigidity_rel_uncertainty=(u,) * 12)
    impedance_design(ControlSettings(stiffening=beta * (1 - 1e-9), min_margin=m), arm).check()
    with pytest.raises(InputError):
        impedance_design(ControlSettings(stiffening=beta * 1.001 + 1e-6, min_margin=m),
                         arm).check()


def test_the_uncertainty_of_a_calibrated_k_is_taken_into_account():
    # the paper's β leaves 13.2 %: a k known to ±10 % leaves 2.9 % at k·1.1, below 5 %
    arm = dataclasses.replace(ARM, cable_rigidity_rel_uncertainty=(0.0,) * 11 + (0.1,))
    design = impedance_design(ControlSettings(), arm)
    assert design.margin_at_uncertainty[11] == pytest.approx(8.58 / 7.58 / 1.1 - 1)
    with pytest.raises(InputError, match=r"cable 12: .* at k·\(1 \+ 0.1\) = 10.94 N/mm"):
        design.check()


@given(t_s=st.floats(0.05, 100.0), zeta=st.floats(0.05, 20.0),
       k=st.floats(1e-2, 1e3), margin=st.floats(1e-3, 10.0))
@settings(max_examples=300, deadline=None)
def test_m_d_and_b_d_give_the_requested_settling_time_and_damping_ratio(t_s, zeta, k, margin):
    kd = k * (1 + margin)
    m, b = inertia_and_damping(np.array([kd]), np.array([kd - k]), t_s, zeta)
    assert m[0] > 0 and b[0] > 0
    # ζ with the arm free: M s² + B s + K_d
    assert b[0] / (2 * np.sqrt(kd * m[0])) == pytest.approx(zeta, rel=1e-9)
    held = tension_loop_poles(m, b, [kd - k])[0]
    free = tension_loop_poles(m, b, [kd])[0]
    assert (held.real < 0).all() and (free.real < 0).all()
    # the held loop's slow root decays at 4/t_s (the 2 % rule); the free loop is faster
    assert -held[0].real == pytest.approx(4.0 / t_s, rel=1e-6)
    assert -free[0].real >= -held[0].real * (1 - 1e-9)
    assert abs(m[0] * held[0] ** 2 + b[0] * held[0] + kd - k) <= 1e-8 * kd


def test_the_default_tension_loop_settles_in_20_s_with_the_same_roots_on_every_cable():
    for rigidity in (ARM.cable_rigidity, 1.2 * ARM.cable_rigidity):
        arm = dataclasses.replace(ARM, cable_rigidity=rigidity)
        design = impedance_design(ControlSettings(), arm)
        np.testing.assert_allclose(design.settling_time, 20.0, rtol=1e-6)
        np.testing.assert_allclose(design.poles[:, 0].real, -0.2, rtol=1e-6)
        np.testing.assert_allclose(design.poles[:, 1].real, -6.458, rtol=1e-3)
        assert not design.poles.imag.any()
        np.testing.assert_allclose(design.free_damping_ratio, 1.0, rtol=1e-9)
        # the admittance's own frequency, the same on every cable, below the link modes
        np.testing.assert_allclose(np.sqrt(design.stiffness / design.inertia), 3.329, rtol=1e-3)
    default = impedance_design(ControlSettings(), ARM)
    assert default.inertia.min() == pytest.approx(1.016, abs=1e-3)
    assert default.inertia.max() == pytest.approx(1.391, abs=1e-3)


def test_the_old_m_d_b_d_were_slow_as_the_issue_says():
    # M_d = 1, B_d = 8 (the former defaults): slowest root −0.17…−0.23 1/s, not "≈ 2 s"
    old = impedance_design(ControlSettings(inertia=(1.0,) * 12, damping=(8.0,) * 12), ARM)
    slow = old.poles[:, 0].real
    assert -0.235 < slow.min() < -0.225 and -0.17 < slow.max() < -0.16
    assert old.settling_time.max() > 20.0


def test_inertia_without_damping_is_refused():
    with pytest.raises(InputError, match="control.inertia is given but control.damping is not"):
        impedance_design(ControlSettings(inertia=(1.0,) * 12), ARM)


def test_config_show_lists_the_new_keys_and_an_empty_list_reads_back(tmp_path):
    r = run("config", "show")
    assert r.exit_code == 0, r.output
    for line in ("stiffening = 8.58", "min_margin = 0.05", "stiffness = []",
                 "settling_time_s = 20.0", "damping_ratio = 1.0",
                 "cable_rigidity_rel_uncertainty = [0.0"):
        assert line in r.stdout
    path = tmp_path / "c.toml"
    path.write_text(r.stdout, encoding="utf-8")
    again = run("--config", path, "config", "show").stdout
    assert again.split("\n", 1)[1] == r.stdout.split("\n", 1)[1]  # but the heading's file


@pytest.mark.parametrize("toml,message", [
    ("[control]\nstiffening = 1.0\n", "control.stiffening must be > 1"),
    ("[control]\nmin_margin = -0.1\n", "control.min_margin must be ≥ 0"),
    ("[control]\nsettling_time_s = 0\n", "control.settling_time_s must be > 0 s"),
    ("[control]\nstiffness = [15.0]\n", "control.stiffness must have 12 values"),
    ("[arm]\ncable_rigidity_rel_uncertainty = [2.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n",
     "arm.cable_rigidity_rel_uncertainty[0] must be ≤ 1"),
])
def test_bad_keys_are_config_errors_naming_the_key(tmp_path, toml, message):
    path = tmp_path / "c.toml"
    path.write_text(toml, encoding="utf-8")
    r = run("--config", path, "config", "show")
    assert r.exit_code == 4 and message in r.stderr, r.output


def test_sim_run_refuses_a_margin_below_the_minimum_before_running(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[control]\nstiffening = 40.0\n", encoding="utf-8")
    r = run("--config", path, "sim", "run", "--to-joints", 0, 5, 0, 0, 0, 0, 0, 0,
            "-o", tmp_path / "r.mcap")
    assert r.exit_code == 3, r.output
    assert r.stderr.startswith("error: cable ") and "control.min_margin" in r.stderr
    assert not (tmp_path / "r.mcap").exists()
    # impedance off needs no margin
    r = run("--config", path, "sim", "run", "--to-joints", 0, 1, 0, 0, 0, 0, 0, 0,
            "--no-impedance", "-o", tmp_path / "off.mcap", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["impedance_design"] is None


def test_sim_run_shows_the_margin_and_logs_it(tmp_path):
    from cdmtool.runlog.reader import read_run_log

    r = run("sim", "run", "--to-joints", 0, 1, 0, 0, 0, 0, 0, 0, "-o", tmp_path / "r.mcap",
            "--json")
    assert r.exit_code == 0, r.output
    assert "impedance: K_d = k·β/(β − 1), β = 8.58; margin K_d/k − 1 = 13.2 %" in r.stderr
    assert ("poles of M_d s² + B_d s + (K_d − k) -0.2 and -6.46 1/s (2 % settling 20 s); "
            "damping ratio 1 with the arm free") in r.stderr
    design = json.loads(r.stdout)["impedance_design"]
    assert design["stiffening"] == 8.58 and design["margin"] == pytest.approx([1 / 7.58] * 12)
    meta = read_run_log(tmp_path / "r.mcap").metadata
    assert meta["stiffening"] == "8.58" and meta["min_margin"] == "0.05"
    assert json.loads(meta["margin"]) == pytest.approx([1 / 7.58] * 12)
    np.testing.assert_allclose(json.loads(meta["stiffness"]), K * 8.58 / 7.58)
    np.testing.assert_allclose(json.loads(meta["cable_stiffness"]), K)


@pytest.fixture(scope="module")
def stiffer_cables(tmp_path_factory):
    """`cdmtool sim stiffness` on an arm whose only change is EA + 20 %."""
    folder = tmp_path_factory.mktemp("stiffer")
    path = folder / "stiffer.toml"
    path.write_text(f"[arm]\ncable_rigidity = {1.2 * ARM.cable_rigidity}\n", encoding="utf-8")
    r = run("--config", path, "sim", "stiffness", "-o", folder / "out", "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_with_only_the_rigidity_raised_sim_stiffness_runs_and_stiffens_by_about_beta(
        stiffer_cables):
    out = stiffer_cables
    ratio = out["error_1_mm"] / out["error_2_mm"]
    # K_d followed k: each cable is still 8.58× stiffer; the arm (links' weight, the
    # pretension's softening not stiffened) 9.1× as with the default arm
    assert ratio == pytest.approx(8.58, rel=0.10)
    assert out["impedance"]["stiffness_n_mm"] == pytest.approx(
        list(1.2 * K * 8.58 / 7.58), rel=1e-9)
    # a stiffer arm deflects less: ≈ 1/1.2 of the default's 16.9 mm
    assert 13.0 < out["error_1_mm"] < 15.0
