"""`cdmtool sim` and `plan move --to-joints/--to-point` end to end through click's CliRunner."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.model.cables import cable_jacobian
from cdmtool.model.kinematics import end_point
from cdmtool.model.parameters import ArmParameters

ARM = ArmParameters()
STRAIGHT = ["0"] * 8
BENT = ["10", "20", "0", "-15", "0", "5", "0", "0"]


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def run_json(*args):
    r = run(*args, "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_fk_of_the_straight_arm_is_4L_along_x():
    out = run_json("sim", "fk", "--joints", *STRAIGHT)
    assert out["end_point_mm"] == pytest.approx([4 * ARM.link_length, 0, 0])
    assert len(out["frames"]) == 9
    assert out["frames"][2]["origin_mm"] == pytest.approx([ARM.link_length, 0, 0])


def test_fk_agrees_with_the_model_in_degrees():
    out = run_json("sim", "fk", "--joints", *BENT)
    q = np.radians([float(x) for x in BENT])
    assert out["end_point_mm"] == pytest.approx(end_point(q, ARM).tolist())
    table = run("sim", "fk", "--joints", *BENT)
    assert table.exit_code == 0 and table.stdout.startswith("end point: (")


def test_cables_reports_lengths_changes_and_the_jacobian_per_radian():
    out = run_json("sim", "cables", "--joints", *BENT)
    assert len(out["cable_lengths_mm"]) == 12 and len(out["length_change_mm"]) == 12
    jac = np.array(out["jacobian_mm_per_rad"])
    assert jac.shape == (12, 8)
    assert np.allclose(jac, cable_jacobian(np.radians([float(x) for x in BENT]), ARM))
    straight = run_json("sim", "cables", "--joints", *STRAIGHT)
    assert straight["length_change_mm"] == pytest.approx([0.0] * 12, abs=1e-9)


def test_ik_reaches_the_target_and_gives_cable_displacements():
    target = [380.0, 20.0, 60.0]
    out = run_json("sim", "ik", "--target", *target)
    assert out["end_point_mm"] == pytest.approx(target, abs=1e-4)
    q = np.radians(out["joints_deg"])
    assert end_point(q, ARM) == pytest.approx(target, abs=1e-4)
    assert len(out["cable_displacements_mm"]) == 12 and out["slider_map"] == "static"


def test_statics_of_the_paper_experiment():
    """100 g at the end of the straight arm at F = 1 N: 17.13 mm and 58.38 N/m, 1.9 % below the
    paper's 59.49 N/m (the links weigh 2 % more at g = 10 too; EA is calibrated at 9.81)."""
    out = run_json("sim", "statics", "--sliders", *(["0"] * 12), "--load-g", "100",
                   "--gravity", "10")
    assert out["force_n"] == pytest.approx([0, 0, -1.0])
    assert out["deflection_along_load_mm"] == pytest.approx(17.130, abs=5e-4)
    assert out["stiffness_n_m"] == pytest.approx(58.38, abs=5e-3)
    assert out["stiffness_n_m"] == pytest.approx(59.49 * (1 - 0.019), rel=1e-3)
    assert out["stiffness_n_m"] == pytest.approx(1000 / out["deflection_along_load_mm"])
    assert np.array(out["deflection_mm"])[2] < 0  # the end goes down
    assert len(out["tensions_n"]) == 12 and min(out["tensions_n"]) > 0
    assert out["slack_cables"] == [] and out["warnings"] == []
    k = np.array(out["cartesian_stiffness_n_m"])
    assert k.shape == (3, 3) and np.allclose(k, k.T, rtol=1e-6, atol=1e-6 * np.abs(k).max())


def test_statics_holds_a_bent_pose_then_loads_it():
    out = run_json("sim", "statics", "--joints", "0", "15", "0", "0", "0", "10", "0", "0",
                   "--load-g", "50")
    assert out["joints_deg"] == pytest.approx([0, 15, 0, 0, 0, 10, 0, 0], abs=1e-6)
    assert out["deflection_along_load_mm"] > 0


def test_a_heavy_load_reports_slack_cables():
    """290 g, just below the largest load the straight arm holds (291 g; 400 g folds it, exit
    3), slackens a cable on the top of the arm."""
    r = run("sim", "statics", "--load-g", "290", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["slack_cables"], "290 g slackens cables on the top of the arm"
    assert any("slack" in w for w in out["warnings"])
    table = run("sim", "statics", "--load-g", "290")
    assert "slack" in table.stdout and "warning: cable" in table.stderr


@pytest.mark.parametrize("args,code,message", [
    (["sim", "fk", "--joints", "1", "2", "3"], 2, "requires 8 arguments"),
    (["sim", "fk", "--joints", "nan", *STRAIGHT[1:]], 3, "joint 1 angle must be finite"),
    (["sim", "fk", "--joints", "0", "0", "0", "90", *STRAIGHT[4:]], 3,
     "joint 4 angle 90° is outside its limits"),
    (["sim", "cables", "--joints", *STRAIGHT[:7], "inf"], 3, "joint 8 angle must be finite"),
    (["sim", "ik", "--target", "900", "0", "0"], 6, "beyond the arm's reach of 400 mm"),
    (["sim", "ik", "--target", "nan", "0", "0"], 3, "coordinate x must be finite"),
    (["sim", "ik", "--target", "1e308", "0", "0"], 6,
     "target (1e+308, 0.0, 0.0) mm is 1e+308 mm from the base, beyond the arm's reach"),
    (["sim", "ik", "--target", "380", "0", "60", "--map", "kinematic", "--gravity", "5"], 3,
     "--gravity applies only to --map static"),
    (["sim", "statics", "--load-g", "1e300"], 6, "no static equilibrium found"),
    (["sim", "statics", "--load-g", "-5"], 3, "load must be ≥ 0 g"),
    (["sim", "statics", "--gravity", "nan"], 3, "gravity must be finite"),
    (["sim", "statics", "--load-g", "0"], 3, "the load must exert a force"),
    (["sim", "statics", "--load-g", "1e-9"], 3, "the load is too small to measure"),
    (["sim", "statics", "--sliders", *(["0"] * 11), "26"], 3,
     "slider position of cable 12 is 26 mm, beyond the slider travel ±25 mm"),
    (["sim", "statics", "--joints", *STRAIGHT, "--sliders", *(["0"] * 12)], 3, "not both"),
    (["plan", "move", "-d", "1", "--to-joints", *STRAIGHT], 3, "give one of"),
    (["plan", "move", "--to-point", "0", "0", "500"], 6, "beyond the arm's reach"),
    (["plan", "move", "--to-joints", "0", "35", "35", "0", "0", "35", "35", "0"], 3,
     "at the target pose, the slider displacement of cable 12 is 26.4962 mm, beyond the slider "
     "travel ±25 mm (arm.slider_travel)"),
    (["plan", "move", "--from-joints", "0", "35", "35", "0", "0", "35", "35", "0",
      "--to-joints", *STRAIGHT], 3, "at the start pose, the slider displacement of cable 12"),
])
@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_bad_input_is_one_line_and_an_exit_code(args, code, message):
    r = run(*args)
    assert r.exit_code == code, r.output
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and message in last
    if code != 2:  # nothing but the error: no usage, no numpy warnings
        assert r.stderr.strip() == last


@pytest.mark.parametrize("key,value,message", [
    ("link_length", "0", "arm.link_length must be > 0"),
    ("link_masses", "[0.05, -1, 0.05, 0.05]", "arm.link_masses[1] must be > 0"),
    ("cable_rigidity", "-3", "arm.cable_rigidity must be > 0"),
    ("hole_radius", "nan", "arm.hole_radius must be finite"),
    # 1e305 mm links gave cable lengths that had lost their digits (a wrong number, exit 0)
    ("link_length", "1e305", "arm.link_length must be ≤ 10000 mm"),
    ("routing_length", "1e300", "arm.routing_length must be ≤ 100000 mm"),
    # zeros that left the mass matrix singular (a LinAlgError, exit 1, or a NaN)
    ("link_inertia", "[0, 0, 0, 0]", "arm.link_inertia[0] must be > 0"),
    ("link_com", "[50, 0, 50, 50]", "arm.link_com[1] must be > 0"),
    ("joint_damping", "[50, 50, 50, 50, 50, 50, 50, 0]", "arm.joint_damping[7] must be > 0"),
])
def test_bad_arm_config_is_a_config_error(tmp_path, key, value, message):
    path = tmp_path / "arm.toml"
    path.write_text(f"[arm]\n{key} = {value}\n")
    r = run("--config", path, "sim", "fk", "--joints", *STRAIGHT)
    assert r.exit_code == 4, r.output
    assert message in r.stderr


def test_a_non_finite_model_result_is_exit_6_not_a_nan(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text("[arm]\nlink_masses = [1e306, 1e306, 1e306, 1e306]\n")
    r = run("--config", path, "sim", "statics", "--json")
    assert r.exit_code == 6, r.output
    assert r.stdout == "" and r.stderr.startswith("error: the arm model gave a non-finite")
    assert len(r.stderr.strip().splitlines()) == 1


def test_plan_to_joints_uses_the_model_for_the_12_cables(tmp_path):
    out = run_json("plan", "move", "--to-joints", "0", "20", "0", "0", "0", "15", "0", "0",
                   "-o", tmp_path / "bend.csv")
    assert len(out["cables"]) == 12
    pose = out["pose"]
    assert pose["to_joints_deg"] == pytest.approx([0, 20, 0, 0, 0, 15, 0, 0])
    assert pose["slider_map"] == "static"
    # the top cable of module 1 is pulled in to lift the arm
    assert out["cables"][0]["displacement_mm"] > 0
    assert all(abs(c["final_position_error_mm"]) < 1e-9 for c in out["cables"])


def test_plan_between_poses_is_the_difference_of_the_maps():
    a = ["0", "10", "0", "0", "0", "0", "0", "0"]
    b = ["0", "20", "0", "0", "0", "0", "0", "0"]
    ab = run_json("plan", "move", "--from-joints", *a, "--to-joints", *b, "--map", "kinematic")
    oa = run_json("plan", "move", "--to-joints", *a, "--map", "kinematic")
    ob = run_json("plan", "move", "--to-joints", *b, "--map", "kinematic")
    d = lambda out: np.array([c["displacement_mm"] for c in out["cables"]])  # noqa: E731
    assert np.allclose(d(ab), d(ob) - d(oa), atol=1e-12)


def test_plan_to_point_solves_ik_first():
    out = run_json("plan", "move", "--to-point", "390", "0", "50")
    q = np.radians(out["pose"]["to_joints_deg"])
    assert end_point(q, ARM) == pytest.approx([390, 0, 50], abs=1e-4)
    assert out["pose"]["target_mm"] == [390.0, 0.0, 50.0]
    assert not math.isnan(out["duration_s"])


@pytest.mark.parametrize("args", [
    ["fk", "--joints", *"12345678", "--joints", *"00000000"],
    ["statics", "--load-g", "100", "--load-g", "200"],
])
def test_a_sim_option_given_twice_is_refused_not_the_last_kept(args):
    r = run("sim", *args)
    assert r.exit_code == 2
    assert "is given more than once" in r.stderr.strip().splitlines()[-1]


def test_statics_refuses_a_load_the_model_cannot_hold_with_exit_3():
    """`sim statics --load-g 1e6` printed K with exit 0 after warning that the cable model does
    not hold at the pose the load bends the arm to: such a load is an input error now (exit 3,
    one line, no K), and a load it holds still gives K."""
    r = CliRunner().invoke(cli, ["sim", "statics", "--load-g", "1e6"])
    assert r.exit_code == 3, r.output
    assert r.stderr.startswith("error: --load-g 1e+06 g is more than the arm can hold in the "
                               "model: ")
    assert "the cable model does not hold there" in r.stderr and "stiffness K" not in r.stdout
    ok = CliRunner().invoke(cli, ["sim", "statics", "--load-g", "100"])
    assert ok.exit_code == 0 and "stiffness K = F/ΔD" in ok.stdout
