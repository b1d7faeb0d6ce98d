"""Job files of `plan batch` (fixtures in tests/files/jobs/)."""

from pathlib import Path

import numpy as np
import pytest

from cdmtool.errors import FileError, InputError
from cdmtool.io.config import Config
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
    ("bad_value.toml", InputError, "move 2 ('negative-jerk'): j_max must be > 0"),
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
    ({"name": "x"}, "displacements must be a list"),
    ({"name": "x", "displacements": ["1"]}, "displacements must be a number"),
    ({"name": "x", "displacements": [1.0], "method": "magic"}, "unknown method"),
    ({"name": "x", "displacements": [1.0], "sync": "sometimes"}, "sync must be one of"),
    ({"name": "x", "displacements": [1.0], "suppress_hz": 0}, "suppress_hz must be"),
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
    ({"name": "x", "displacements": [1.0], "to_joints_deg": [0] * 8}, "not both"),
    ({"name": "x", "to_joints_deg": [0] * 8, "to_point_mm": [1, 2, 3]}, "one of to_joints_deg"),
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
