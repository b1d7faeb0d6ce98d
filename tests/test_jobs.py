"""Job files of `plan batch` (fixtures in tests/files/jobs/)."""

from pathlib import Path

import numpy as np
import pytest

from cdmtool.errors import FileError, InputError
from cdmtool.io.config import Config
from cdmtool.io.jobs import load_job

FILES = Path(__file__).parent / "files" / "jobs"
SETTINGS = Config().planner


def test_moves_take_defaults_then_the_config():
    jobs = load_job(FILES / "good.toml", SETTINGS)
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
        load_job(FILES / name, SETTINGS)
    assert message in str(err.value)


@pytest.mark.parametrize("entry,message", [
    ({"displacements": [1.0]}, "name must be a word"),
    ({"name": "a b", "displacements": [1.0]}, "name must be a word"),
    ({"name": "x"}, "displacements must be a list"),
    ({"name": "x", "displacements": ["1"]}, "displacements must be a finite number"),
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
        load_job(path, SETTINGS)
    assert message in str(err.value)


def test_a_job_without_moves_is_refused(tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("[defaults]\nrate_hz = 100.0\n")
    with pytest.raises(InputError, match="at least one"):
        load_job(path, SETTINGS)
