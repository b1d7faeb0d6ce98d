"""The arm's variable stiffness: `cdmtool sim stiffness-map` and cdmtool.model.stiffness_map —
the map, cross-checked against finite differences of the statics, and its inverse, the internal
tension that sets a stiffness, played as a profile."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.config import Config
from cdmtool.errors import InputError
from cdmtool.model.cables import cable_lengths_and_jacobian
from cdmtool.model.experiments import arm_with_tensions
from cdmtool.model.parameters import ArmParameters
from cdmtool.model.statics import static_equilibrium
from cdmtool.model.stiffness_map import (
    cable_stiffness_under_impedance,
    held_tensions,
    internal_tension_for_stiffness,
    stiffness_at,
    stiffness_map,
    tension_null_space,
)

ARM = ArmParameters()
BENT = np.radians([0, 10, 0, 0, 0, 10, 0, 0])
TWISTED = np.radians([10, -8, 5, 0, -6, 12, 0, 4])
DOWN = np.array([0.0, 0.0, -1.0])


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def finite_difference(arm, q, tensions, beta, d, delta=0.02):
    """2δ over the end's motion along d between end forces +δ·d and −δ·d (N/mm): the statics'
    own equilibria, solved from q, on the arm at rest under the compensation."""
    stiff_arm, sliders = arm_with_tensions(arm, q, tensions,
                                           cable_stiffness_under_impedance(arm, beta))
    ends = [static_equilibrium(stiff_arm, sliders, 0.0, end_force_n=s * delta * d, q_start=q,
                               tolerance=1e-9).end_point for s in (1.0, -1.0)]
    return 2.0 * delta / float((ends[0] - ends[1]) @ d)


@pytest.mark.parametrize("q", [np.zeros(8), BENT, TWISTED], ids=["straight", "bent", "twisted"])
@pytest.mark.parametrize("beta", [1.0, 8.58])
@pytest.mark.parametrize("d", [DOWN, np.array([0.0, 1.0, 0.0]), np.ones(3) / np.sqrt(3)],
                         ids=["down", "side", "diagonal"])
def test_the_map_agrees_with_finite_differences_of_the_statics_within_1_percent(q, beta, d):
    _, tensions = held_tensions(ARM, q, 9.81)
    point = stiffness_at(ARM, q, tensions, beta, d)
    assert point.along_direction_n_per_mm == pytest.approx(
        finite_difference(ARM, q, tensions, beta, d), rel=0.01)
    # and with internal tension added (the inverse's points)
    null = tension_null_space(ARM, q)
    # +8 N on every cable, as far as the null space holds it (more buckles the straight arm
    # without impedance), and a mixed part
    z = null.T @ np.full(12, 8.0) + 0.25 * tensions.min() * np.array([1.0, -1.0, 1.0, -1.0])
    more = tensions + null @ z
    assert more.min() > 0
    tensioned = stiffness_at(ARM, q, more, beta, d)
    assert tensioned.stable
    assert tensioned.along_direction_n_per_mm == pytest.approx(
        finite_difference(ARM, q, more, beta, d), rel=0.01)


def test_the_map_agrees_with_sim_statics_small_load():
    # `sim statics --joints Q --load-g 2`: K = F/ΔD along the load, the held pose
    r = run("sim", "statics", "--joints", 0, 10, 0, 0, 0, 10, 0, 0, "--load-g", 2, "--json")
    assert r.exit_code == 0, r.output
    statics = json.loads(r.stdout)["stiffness_n_m"]
    m = run("sim", "stiffness-map", "--pose", 0, 10, 0, 0, 0, 10, 0, 0, "--pretensions-n", 20,
            "--stiffening", 1, "--json")
    assert m.exit_code == 0, m.output
    point, = json.loads(m.stdout)["points"]
    assert point["along_direction_n_m"] == pytest.approx(statics, rel=0.01)


def test_internal_tension_exerts_no_torque_and_keeps_the_arm_where_it_is():
    null = tension_null_space(ARM, TWISTED)
    jac = cable_lengths_and_jacobian(TWISTED, ARM)[1]
    assert null.shape == (12, 4)
    np.testing.assert_allclose(jac.T @ null, 0.0, atol=1e-12)
    np.testing.assert_allclose(null.T @ null, np.eye(4), atol=1e-12)
    sliders, tensions = held_tensions(ARM, TWISTED, 9.81)
    z = np.array([4.0, -2.0, 1.0, 3.0])  # N (a stable arm: much more buckles this pose)
    assert (tensions + null @ z).min() > 0
    moved = sliders + null @ z / ARM.arrays.cable_stiffness
    rest = static_equilibrium(ARM, moved, q_start=TWISTED)
    np.testing.assert_allclose(rest.joints, TWISTED, atol=1e-7)


def test_impedance_stiffens_and_pretension_softens_the_straight_arm():
    out = json.loads(run("sim", "stiffness-map", "--pose", *[0] * 8, "--pretensions-n",
                         "5,20,40", "--stiffening", "1,8.58", "--json").stdout)
    points = {(p["pretension_n"], p["stiffening"]): p for p in out["points"]}
    off = [points[(t, 1.0)] for t in (5.0, 20.0)]
    assert off[0]["along_direction_n_m"] > off[1]["along_direction_n_m"]  # tension softens
    # 40 N buckles the model's arm without impedance, not with it
    assert not points[(40.0, 1.0)]["holds"] and "buckles" in points[(40.0, 1.0)]["reason"]
    assert points[(40.0, 8.58)]["holds"]
    ratio = points[(20.0, 8.58)]["along_direction_n_m"] / points[(20.0, 1.0)]["along_direction_n_m"]
    assert 8.0 < ratio < 10.0  # about β (the links' weight and the softening not stiffened)
    # along the straight arm the end cannot move to first order: an infinite principal value
    assert points[(20.0, 1.0)]["eigenvalues_n_m"][2] is None


@pytest.mark.parametrize("target", [40.0, 64.0])
def test_the_inverse_reaches_the_target_within_the_limits(target):
    found = internal_tension_for_stiffness(ARM, BENT, target / 1e3, DOWN)
    assert 1e3 * found.stiffness == pytest.approx(target, rel=1e-6)
    assert found.tensions.min() >= 2.0 - 1e-9 and found.tensions.max() <= ARM.max_tension
    assert np.abs(found.base_sliders + found.slider_moves).max() <= ARM.slider_travel
    # the statics at the moved sliders, by finite differences, give the target (1 %)
    assert 1e3 * finite_difference(ARM, BENT, found.tensions, 1.0, DOWN) == pytest.approx(
        target, rel=0.01)
    lo, hi = found.reachable
    assert lo < 1e-3 * target < hi


def test_out_of_reach_is_exit_3_with_the_reachable_range(tmp_path):
    r = run("sim", "stiffness-map", "--pose", 0, 10, 0, 0, 0, 10, 0, 0, "--stiffening", 1,
            "--target-n-m", 400, "--profile", tmp_path / "p.csv")
    assert r.exit_code == 3, r.output
    assert r.stderr.startswith("error: a stiffness of 400 N/m along (0, 0, -1) is out of "
                               "reach at this pose: ")
    assert "N/m is reachable with internal tension (now 61.92 N/m)" in r.stderr
    assert not (tmp_path / "p.csv").exists()
    with pytest.raises(InputError, match="out of reach"):
        internal_tension_for_stiffness(ARM, BENT, 1e-4, DOWN)  # softer than buckling allows


@pytest.mark.parametrize("args,code,message", [
    (("--profile", "x.csv"), 2, "--profile and --min-tension apply only with --target-n-m"),
    (("--min-tension", 50), 2, "--profile and --min-tension apply only with --target-n-m"),
    (("--target-n-m", 40, "--pretensions-n", 10), 2, "apply to the map"),
    (("--target-n-m", 40, "--stiffening", "1,2"), 2, "one --stiffening value"),
    (("--direction", 0, 0, 0), 3, "the direction must not be zero"),
    (("--stiffening", 0.5), 3, "--stiffening must be ≥ 1"),
    (("--pretensions-n", -1), 3, "--pretensions-n must be ≥ 0"),
    (("--pose", 0, 50, 0, 0, 0, 0, 0, 0), 3, "joint 2"),
    (("--target-n-m", 0), 3, "--target-n-m must be > 0"),
    (("--target-n-m", 40, "--min-tension", 0), 3, "--min-tension must be > 0"),
])
def test_bad_input_is_refused(tmp_path, args, code, message):
    r = run("sim", "stiffness-map", *args, "--gravity", 9.81)
    assert r.exit_code == code, r.output
    assert message in r.output


def test_the_map_writes_its_json_and_figure(tmp_path):
    r = run("sim", "stiffness-map", "--pose", *[0] * 8, "--pose", 0, 5, 0, 0, 0, 5, 0, 0,
            "--pretensions-n", "10,40", "-o", tmp_path / "m")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["stiffness-map.json",
                                                                  "stiffness-map.png"]
    out = json.loads((tmp_path / "m" / "stiffness-map.json").read_text(encoding="utf-8"))
    assert len(out["points"]) == 2 * 2 * 2 and out["stiffenings"] == [1.0, 8.58]
    assert (tmp_path / "m" / "stiffness-map.png").read_bytes()[:4] == b"\x89PNG"
    assert "not held (pose 1 at 40 N, pose 2 at 40 N)" in r.stderr
    assert "pose 2: 0 5 0 0 0 5 0 0 deg" in r.stdout


def test_the_profile_moves_the_sliders_at_rest_and_the_closed_loop_keeps_the_arm_still(
        tmp_path):
    """The user's workflow: ask for a stiffness, get a profile, play it (here on the
    simulated closed loop, as `stream` would on the arm): the end stays put while the
    tensions rise to the set ones."""
    from cdmtool.io.profiles import read_profile
    from cdmtool.runtime.simulate import simulate_run

    path = tmp_path / "set.csv"
    r = run("sim", "stiffness-map", "--pose", 0, 10, 0, 0, 0, 10, 0, 0, "--stiffening", 1,
            "--target-n-m", 45, "--profile", path, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["stiffness_n_m"] == pytest.approx(45.0, rel=1e-6)
    profile, sidecar = read_profile(path, ARM, 1000.0)
    assert sidecar["pose"]["from_joints_deg"] == sidecar["pose"]["to_joints_deg"] == \
        pytest.approx([0, 10, 0, 0, 0, 10, 0, 0])
    moves = np.asarray(out["slider_moves_mm"])
    np.testing.assert_allclose(profile.position[-1], moves, atol=1e-9)
    # phase sync: every sample is the same fraction of every cable's move (in the null space)
    fraction = profile.position[:, 0] / moves[0]
    np.testing.assert_allclose(profile.position, fraction[:, None] * moves, atol=1e-9)
    config = Config()
    sim = simulate_run(profile, config, impedance=False, from_joints=BENT, seed=0)
    assert sim.stop_reason == "done"
    start = sim.end_point[0]
    assert np.abs(sim.end_point - start).max() < 0.05  # mm: the arm does not move
    np.testing.assert_allclose(sim.tension[-1], out["tensions_n"], atol=1.0)


def test_a_config_with_k_d_per_cable_is_not_mapped_as_another_beta(tmp_path):
    """control.stiffness gives K_d per cable: the map, which takes one β, says so instead of
    showing the stiffness of control.stiffening's controller; --stiffening maps it."""
    config = tmp_path / "kd.toml"
    config.write_text("[control]\nstiffness = [" + ", ".join(["30.0"] * 12) + "]\n")
    r = run("--config", config, "sim", "stiffness-map", "--json")
    assert r.exit_code == 3 and "control.stiffness gives K_d per cable" in r.output, r.output
    assert run("--config", config, "sim", "stiffness-map", "--stiffening", 2, "--json"
               ).exit_code == 0


def test_the_map_stops_at_its_checkpoints():
    """stiffness_map calls its checkpoint before each pose and pretension (`sim
    stiffness-map` passes the stop signal's safe point)."""
    calls = []

    def checkpoint():
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        stiffness_map(ARM, np.zeros((2, 8)), [20.0, 30.0], [1.0], checkpoint=checkpoint)
    assert len(calls) == 3
