"""Job files of `plan batch` (fixtures in tests/files/jobs/)."""

from pathlib import Path

import numpy as np
import pytest

from cdmtool.config import Config
from cdmtool.errors import FileError, InputError
from cdmtool.io.jobs import load_job

FILES = Path(__file__).parent / "files" / "jobs"
CONFIG = Config()
SETTINGS = CONFIG.planner


def test_moves_take_defaults_then_the_config():
    jobs = load_job(FILES / "good.toml", CONFIG)
    assert [j.name for j in jobs] == ["one-cable", "three-cables"]
    one, three = jobs
    assert one.request.limits.v_max == 5.0
    assert one.request.limits.a_max == SETTINGS.limits.a_max
    assert one.request.rate_hz == 500.0 and three.request.rate_hz == 500.0
    assert np.array_equal(three.request.displacements, [2.0, -1.0, -1.0])
    assert three.request.sync == "time" and three.compare == ("ruckig", "jacobian")


@pytest.mark.parametrize("name,error,message", [
    ("unknown_key.toml", InputError, "unknown key 'vmax'"),
    ("not_toml.toml", InputError, "is not valid TOML"),
    ("bad_value.toml", InputError, "move 2 ('negative-jerk'): j_max must be ≥ 1e-09"),
    ("duplicate_names.toml", InputError, "'same' is used twice"),
    ("low_rate.toml", InputError, "too low for the limits"),
    ("missing.toml", FileError, "cannot read job file"),
])
def test_bad_jobs_are_refused_with_the_move_named(name, error, message):
    with pytest.raises(error) as err:
        load_job(FILES / name, CONFIG)
    assert message in str(err.value)


@pytest.mark.parametrize("entry,message", [
    ({"displacements": [1.0]}, "name must be a word"),
    ({"name": "a b", "displacements": [1.0]}, "name must be a word"),
    ({"name": "x"}, "give one of displacements, to_joints_deg and to_point_mm"),
    ({"name": "x", "displacements": []}, "displacements must be a list"),
    ({"name": "x", "displacements": ["1"]}, "displacements must be a number"),
    ({"name": "x", "displacements": [1.0], "method": "magic"}, "unknown method"),
    ({"name": "x", "displacements": [1.0], "sync": "sometimes"}, "sync must be one of"),
    ({"name": "x", "displacements": [1.0], "suppress_hz": 0}, "suppress_hz must be"),
    ({"name": "x", "displacements": [1.0], "rate_hz": "fast"}, "('x'): rate_hz must be a number"),
    ({"name": "x", "displacements": [1.0], "rate_hz": 0}, "('x'): rate_hz must be > 0 Hz"),
])
def test_bad_move_entries(tmp_path, entry, message):
    import json

    lines = ["[[move]]"] + [f"{k} = {json.dumps(v)}" for k, v in entry.items()]
    path = tmp_path / "job.toml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=None) as err:
        load_job(path, CONFIG)
    assert message in str(err.value)


def test_a_job_without_moves_is_refused(tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("[defaults]\nrate_hz = 100.0\n")
    with pytest.raises(InputError, match="at least one"):
        load_job(path, CONFIG)


def test_moves_can_be_poses_of_the_arm():
    from cdmtool.model.poses import slider_travel

    jobs = load_job(FILES / "poses.toml", CONFIG)
    bend, reach = jobs
    q = np.radians([0, 20, 0, 0, 0, 15, 0, 0])
    assert np.allclose(bend.request.displacements, slider_travel(CONFIG.arm, q, None, "kinematic"))
    assert bend.pose.mapping == "kinematic"
    assert reach.pose.target.tolist() == [380.0, 0.0, 60.0]
    assert reach.request.displacements.size == 12


@pytest.mark.parametrize("entry,message", [
    ({"name": "x", "displacements": [1.0], "to_joints_deg": [0] * 8},
     ("give one of displacements, to_joints_deg and to_point_mm (got displacements and "
      "to_joints_deg)")),
    ({"name": "x", "to_joints_deg": [0] * 8, "to_point_mm": [1, 2, 3]},
     "(got to_joints_deg and to_point_mm)"),
    ({"name": "x", "to_joints_deg": [0] * 7}, "to_joints_deg must be a list of 8 numbers"),
    ({"name": "x", "to_joints_deg": [0, 0, 0, 90, 0, 0, 0, 0]}, "joint 4 angle 90° is outside"),
    ({"name": "x", "to_joints_deg": [0] * 8, "slider_map": "magic"}, "slider map must be one of"),
])
def test_bad_pose_moves(tmp_path, entry, message):
    import json

    lines = ["[[move]]"] + [f"{k} = {json.dumps(v)}" for k, v in entry.items()]
    path = tmp_path / "job.toml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as err:
        load_job(path, CONFIG)
    assert message in str(err.value) and "move 1 ('x')" in str(err.value)


def test_an_unreachable_point_is_a_model_error(tmp_path):
    from cdmtool.errors import ModelError

    path = tmp_path / "job.toml"
    path.write_text('[[move]]\nname = "far"\nto_point_mm = [900, 0, 0]\n')
    with pytest.raises(ModelError, match="move 1 \\('far'\\): target"):
        load_job(path, CONFIG)


def _job(tmp_path, text):
    path = tmp_path / "job.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("entry,message", [
    ({"displacements": [1.0] * 13}, "displacements: 13 values given, the arm has 12 cables"),
    ({"displacements": [0.0, 30.0]}, ("displacement of cable 02 is 30 mm, beyond the slider "
                                      "travel ±25 mm (arm.slider_travel)")),
    ({"displacements": [1.0], "gravity": 3.0}, "gravity applies to a move given as a pose"),
    ({"displacements": [1.0], "slider_map": "static"}, "slider_map applies to a move given as"),
    ({"displacements": [1.0], "from_joints_deg": [0] * 8}, "from_joints_deg applies to a move"),
    ({"to_joints_deg": [0] * 8, "slider_map": "kinematic", "gravity": 3.0},
     "gravity applies to the static slider map only, not to slider_map kinematic"),
    ({"displacements": [1.0], "method": "ruckig", "compare": ["ruckig"]},
     "compare lists ruckig, which is already the method"),
    ({"displacements": [1.0], "method": "jacobian", "a_max": 3.0},
     "a_max does not apply to the jacobian method"),
    ({"to_joints_deg": [0] * 8, "gravity": "high"}, "gravity must be a number"),
    ({"to_joints_deg": [0] * 8, "gravity": -1.0}, "gravity must be ≥ 0"),
])
def test_moves_that_the_arm_or_the_planner_cannot_take(tmp_path, entry, message):
    import json

    lines = ["[[move]]", 'name = "x"'] + [f"{k} = {json.dumps(v)}" for k, v in entry.items()]
    with pytest.raises(InputError) as err:
        load_job(_job(tmp_path, "\n".join(lines) + "\n"), CONFIG)
    assert message in str(err.value) and "move 1 ('x')" in str(err.value)


def test_gravity_changes_the_static_map_of_a_pose():
    from cdmtool.model.poses import slider_travel

    text = '[[move]]\nname = "g{0}"\nto_joints_deg = [0, 20, 0, 0, 0, 0, 0, 0]\ngravity = {0}\n'
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "job.toml"
        path.write_text(text.format(3.0) + text.format(9.81))
        low, normal = load_job(path, CONFIG)
    q = np.radians([0, 20, 0, 0, 0, 0, 0, 0])
    assert np.allclose(low.request.displacements, slider_travel(CONFIG.arm, q, None, "static", 3.0))
    assert not np.allclose(low.request.displacements, normal.request.displacements)


def test_defaults_apply_to_the_moves_they_concern(tmp_path):
    """A default pose key or limit does not make a displacement or Jacobian move an error."""
    jobs = load_job(_job(tmp_path, """
[defaults]
slider_map = "kinematic"
gravity = 9.81
a_max = 10.0
compare = ["ruckig"]
displacements = [2.0]

[[move]]
name = "cables"
method = "ruckig"

[[move]]
name = "pose"
to_joints_deg = [0, 5, 0, 0, 0, 0, 0, 0]

[[move]]
name = "baseline"
displacements = [1.0]
method = "jacobian"
"""), CONFIG)
    cables, pose, baseline = jobs
    assert cables.compare == () and cables.request.displacements.tolist() == [2.0]
    assert pose.pose.mapping == "kinematic" and pose.compare == ("ruckig",)
    assert baseline.compare == ("ruckig",) and baseline.request.limits.a_max == 10.0


@pytest.mark.parametrize("names,message", [
    (["summary"], "move 'summary' would write summary.csv, as the batch does"),
    (["SUMMARY"], "move 'SUMMARY' would write SUMMARY.csv, as the batch does"),
    (["Bend", "bend"], "move 'bend' would write bend.csv, as move 'Bend' does"),
    (["x", "y", "x"], "move name 'x' is used twice"),
    (["run", "RUN"], "move 'RUN' would write RUN.csv, as move 'run' does"),
])
def test_move_names_must_not_collide_with_each_other_or_the_batch(tmp_path, names, message):
    text = "".join(f'[[move]]\nname = "{n}"\ndisplacements = [1.0]\n' for n in names)
    with pytest.raises(InputError) as err:
        load_job(_job(tmp_path, text), CONFIG)
    assert message in str(err.value)


def test_names_that_only_look_alike_are_fine(tmp_path):
    text = "".join(f'[[move]]\nname = "{n}"\ndisplacements = [1.0]\n'
                   for n in ("summary-1", "a", "a.b", "a_b", "summary.csv"))
    assert len(load_job(_job(tmp_path, text), CONFIG)) == 5


def test_a_pose_beyond_the_travel_is_refused(tmp_path):
    from cdmtool.errors import CdmError

    path = _job(tmp_path, '[[move]]\nname = "x"\nto_joints_deg = [0, 35, 35, 0, 0, 35, 35, 0]\n')
    with pytest.raises(CdmError) as err:
        load_job(path, CONFIG)
    message = str(err.value)
    assert "move 1 ('x')" in message and "cable 12" in message
    assert "beyond the slider travel ±25 mm" in message
