"""The sliders' travel: every slider stays within ±arm.slider_travel of X = 0."""

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st
from strategies import ARM

from cdmtool.errors import InputError
from cdmtool.model.parameters import ArmParameters, check_slider_travel
from cdmtool.model.poses import pose_move

ROOT = Path(__file__).resolve().parents[1]


def test_travel_is_positive_and_refuses_zero():
    assert ARM.slider_travel > 0
    with pytest.raises(InputError, match="arm.slider_travel"):
        ArmParameters(slider_travel=0.0)


@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=12))
def test_positions_within_travel_pass_unchanged(u):
    x = np.asarray(u) * ARM.slider_travel
    np.testing.assert_array_equal(check_slider_travel(x, ARM), x)


@pytest.mark.parametrize("x, cable", [([100.0], "01"), ([0.0, 0.0, -25.001], "03"),
                                      ([[0.0] * 12, [0.0] * 11 + [30.0]], "12")])
def test_beyond_travel_names_the_cable_value_and_travel(x, cable):
    with pytest.raises(InputError) as err:
        check_slider_travel(x, ARM)
    message = str(err.value)
    assert f"cable {cable}" in message and "±25 mm" in message
    assert re.search(r"is -?\d", message)


def test_nan_and_too_many_cables_are_refused():
    with pytest.raises(InputError, match="cable 02 must be finite"):
        check_slider_travel([0.0, float("nan")], ARM)
    with pytest.raises(InputError, match="13 values"):
        check_slider_travel(np.zeros(13), ARM)


def test_example_jobs_and_demo_stay_within_the_default_travel():
    """The displacements of profiles/*.toml and the Makefile's demo are within the travel."""
    texts = [p.read_text() for p in sorted((ROOT / "profiles").glob("*.toml"))]
    numbers = []
    for text in texts:
        for block in re.findall(r"displacements\s*=\s*\[([^\]]*)\]", text):
            numbers += [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", block)]
    demo = re.findall(r"plan move -d ([-\d.,]+)", (ROOT / "Makefile").read_text())
    numbers += [float(v) for d in demo for v in d.split(",")]
    assert numbers and max(abs(v) for v in numbers) <= ARM.slider_travel


@pytest.mark.parametrize("mapping", ["static", "kinematic"])
def test_a_pose_the_sliders_cannot_reach_is_refused(mapping):
    """Both ends of a pose move are slider positions: each must be within the travel, not only
    their difference (joints at ±35° need 26–37 mm)."""
    far = np.radians([0, 35, 35, 0, 0, 35, 35, 0])
    with pytest.raises(InputError, match=r"at the target pose, the slider displacement of cable "
                                         r"\d\d is .* beyond the slider travel ±25 mm"):
        pose_move(ARM, to_joints=far, mapping=mapping)
    with pytest.raises(InputError, match="at the start pose"):
        pose_move(ARM, to_joints=far * 0.9, from_joints=far, mapping=mapping)
    near = pose_move(ARM, to_joints=far * 0.5, mapping=mapping)
    assert np.abs(near.displacements).max() < ARM.slider_travel
