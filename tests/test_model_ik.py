"""Inverse kinematics of the redundant arm."""

import numpy as np
import pytest
from hypothesis import given, settings
from strategies import ARM, joint_poses

from cdmtool.errors import InputError, ModelError
from cdmtool.model.ik import inverse_kinematics
from cdmtool.model.kinematics import end_point, forward_kinematics


@settings(max_examples=40)
@given(joint_poses())
def test_ik_round_trips_forward_kinematics(q):
    target = end_point(q, ARM)
    result = inverse_kinematics(target, ARM)
    assert np.all(np.abs(result.joints) <= ARM.joint_limits)
    np.testing.assert_allclose(end_point(result.joints, ARM), target, atol=1e-3)
    np.testing.assert_allclose(result.end_point, end_point(result.joints, ARM), atol=1e-9)
    assert result.residual <= 1e-3
    assert result.iterations >= 0


@settings(max_examples=15)
@given(joint_poses(0.8), joint_poses(0.3))
def test_ik_from_a_start_stays_near_it(q, dq):
    """The null-space pull keeps a nearby start's shape: a small end move needs small joints."""
    start = q
    target = end_point(np.clip(q + 0.05 * dq, -ARM.joint_limits, ARM.joint_limits), ARM)
    result = inverse_kinematics(target, ARM, q_start=start)
    np.testing.assert_allclose(result.end_point, target, atol=1e-3)
    assert np.max(np.abs(result.joints - start)) < 0.2


@pytest.mark.parametrize("x", [399.0, 390.0, 380.0, 350.0])
def test_targets_on_the_straight_line_escape_the_singular_start(x):
    """From the straight arm the end cannot move along x to first order (the Jacobian's x row
    is zero there): the solver must still bend the arm to pull the end in."""
    result = inverse_kinematics([x, 0.0, 0.0], ARM)
    assert result.iterations >= 1
    assert result.residual <= 1e-6
    np.testing.assert_allclose(end_point(result.joints, ARM), [x, 0.0, 0.0], atol=1e-6)
    assert np.all(np.abs(result.joints) <= ARM.joint_limits)
    assert np.max(np.abs(result.joints)) > np.radians(1.0)


def test_an_axis_target_short_of_the_reach_needs_an_s_shaped_arm():
    """An end pulled in on the arm's own axis: the arm leaves the axis and comes back to it, so
    it must bend one way and then the other (the turns of consecutive links change sign)."""
    result = inverse_kinematics([380.0, 0.0, 0.0], ARM)
    centres = forward_kinematics(result.joints, ARM)[[0, 2, 4, 6, 8], :3, 3]
    assert np.max(np.linalg.norm(centres[1:4, 1:], axis=1)) > 10.0  # mm off the axis
    links = np.diff(centres, axis=0)
    turns = np.cross(links[:-1], links[1:])
    assert min(float(turns[u] @ turns[u + 1]) for u in range(2)) < 0.0


def test_straight_target_is_the_straight_arm():
    result = inverse_kinematics([4 * ARM.link_length, 0.0, 0.0], ARM)
    np.testing.assert_allclose(result.joints, 0.0, atol=1e-12)
    assert result.iterations == 0


@pytest.mark.parametrize("target, message", [
    ([401.0, 0.0, 0.0], r"is 401.0 mm from the base, beyond the arm's reach of 400 mm"),
    ([0.0, 300.0, 300.0], r"424.3 mm from the base"),
    ([-100.0, 0.0, 0.0], r"not reachable within the joint limits: the closest end point found "
                         r"is .* mm away"),
    ([50.0, 0.0, 0.0], r"not reachable within the joint limits"),
])
def test_unreachable_targets_raise_model_error(target, message):
    with pytest.raises(ModelError, match=message):
        inverse_kinematics(target, ARM)


@pytest.mark.parametrize("target, q_start, message", [
    ([1.0, 2.0], None, "target must have 3 coordinates"),
    ([1.0, float("nan"), 2.0], None, "target coordinate y must be finite"),
    ([300.0, 0.0, 0.0], np.zeros(7), "give 8 joint angles"),
    ([300.0, 0.0, 0.0], np.radians([0, 0, 0, 80, 0, 0, 0, 0]), "joint 4 angle 80°"),
])
def test_bad_ik_input_raises_input_error(target, q_start, message):
    with pytest.raises(InputError, match=message):
        inverse_kinematics(target, ARM, q_start)
