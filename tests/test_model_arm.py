"""The arm's parameters, frames and forward kinematics (Table 1, Eqs. 1–2)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from strategies import ARM, joint_poses

from cdmtool.errors import InputError
from cdmtool.model.kinematics import (
    check_joints,
    end_point,
    forward_kinematics,
    link_frames,
)
from cdmtool.model.parameters import DH_ALPHA, JOINT_KINDS, MotorParameters
from cdmtool.params import iter_params

L = ARM.link_length


def eq1(theta: float, a: float, alpha: float, d: float) -> np.ndarray:
    """Eq. 1 written out, independent of the kernels."""
    ct, st_, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st_ * ca, st_ * sa, a * ct],
                     [st_, ct * ca, -ct * sa, a * st_],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def test_straight_arm_lies_along_x_with_its_end_at_4L():
    frames = forward_kinematics(np.zeros(8), ARM)
    assert frames.shape == (9, 4, 4)
    np.testing.assert_allclose(end_point(np.zeros(8), ARM), [4 * L, 0, 0], atol=1e-12)
    # universal joint u's centre is the origin of frame 2(u−1), on the x axis every L
    for u in range(4):
        np.testing.assert_allclose(frames[2 * u, :3, 3], [u * L, 0, 0], atol=1e-12)
        np.testing.assert_allclose(frames[2 * u + 1, :3, 3], [u * L, 0, 0], atol=1e-12)


def test_dh_table_and_link_frames_parallel_to_the_base_when_straight():
    assert np.degrees(DH_ALPHA).round(9).tolist() == [90, 0, -90, 0, 90, 0, -90, 0]
    frames = forward_kinematics(np.zeros(8), ARM)
    # D-H frames 2 and 6 are turned 90° about x, 0, 4 and 8 are parallel to the base
    rx90 = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    for f, rot in ((0, np.eye(3)), (2, rx90), (4, np.eye(3)), (6, rx90), (8, np.eye(3))):
        np.testing.assert_allclose(frames[f, :3, :3], rot, atol=1e-12)
    for rot in link_frames(np.zeros(8), ARM)[:, :3, :3]:
        np.testing.assert_allclose(rot, np.eye(3), atol=1e-12)


@settings(max_examples=25)
@given(joint_poses(1.5))
def test_kinematics_is_the_product_of_eq1(q):
    expected = np.eye(4)
    frames = forward_kinematics(q, ARM)
    for i in range(8):
        expected = expected @ eq1(q[i], (0.0, L)[i % 2], DH_ALPHA[i], 0.0)
        np.testing.assert_allclose(frames[i + 1], expected, atol=1e-9)


def test_yaw_pitch_pitch_yaw_order():
    """At θ = 0 a yaw joint turns the arm about +z (end moves in y), a pitch about −y (end
    rises for positive angles)."""
    assert JOINT_KINDS == ("yaw", "pitch", "pitch", "yaw", "yaw", "pitch", "pitch", "yaw")
    frames = forward_kinematics(np.zeros(8), ARM)
    for i, kind in enumerate(JOINT_KINDS):
        axis = frames[i, :3, 2]
        np.testing.assert_allclose(axis, [0, 0, 1] if kind == "yaw" else [0, -1, 0], atol=1e-12)
        q = np.zeros(8)
        q[i] = 0.1
        p = end_point(q, ARM)
        lever = 4 * L - (i // 2) * L
        moved = 1 if kind == "yaw" else 2
        assert p[moved] == pytest.approx(lever * math.sin(0.1))
        assert p[3 - moved] == pytest.approx(0.0, abs=1e-12)


def test_link_frames_follow_the_links():
    q = np.array([0.2, -0.3, 0.1, 0.4, -0.2, 0.3, 0.25, -0.1])
    dh = forward_kinematics(q, ARM)
    links = link_frames(q, ARM)
    for u in range(1, 5):
        # same origin as D-H frame 2u and the same x axis (the link's axis)
        np.testing.assert_allclose(links[u, :3, 3], dh[2 * u, :3, 3], atol=1e-12)
        np.testing.assert_allclose(links[u, :3, 0], dh[2 * u, :3, 0], atol=1e-12)
        # the link runs L back along x to the centre of its universal joint
        np.testing.assert_allclose(links[u, :3, 3] - L * links[u, :3, 0], dh[2 * u - 2, :3, 3],
                                   atol=1e-9)


def test_batches_answer_in_kind():
    qs = np.array([np.zeros(8), np.full(8, 0.1), np.full(8, -0.2)])
    frames = forward_kinematics(qs, ARM)
    assert frames.shape == (3, 9, 4, 4)
    for k in range(3):
        np.testing.assert_allclose(frames[k], forward_kinematics(qs[k], ARM))
    assert end_point(qs, ARM).shape == (3, 3)


@pytest.mark.parametrize("q, message", [
    (np.zeros(7), "give 8 joint angles"),
    (np.zeros(9), "give 8 joint angles"),
    ([0, 0, float("nan"), 0, 0, 0, 0, 0], "joint 3 angle must be finite"),
    (np.radians([0, 0, 95, 0, 0, 0, 0, 0]), "joint 3 angle 95° is outside its limits ±35°"),
    (np.radians([0, 0, 0, 0, 0, 0, 0, -46]), "joint 8 angle -46°"),
])
def test_check_joints_names_the_bad_joint(q, message):
    with pytest.raises(InputError, match=message):
        check_joints(q, ARM)


def test_check_joints_accepts_the_limits_themselves():
    assert check_joints(ARM.joint_limits, ARM).shape == (8,)
    with pytest.raises(InputError, match="joint 1 angle must be finite"):
        forward_kinematics([float("inf")] + [0] * 7, ARM)


@pytest.mark.parametrize("change, message", [
    ({"link_length": 0.0}, "arm.link_length must be > 0 mm"),
    ({"link_length": -5.0}, "arm.link_length"),
    ({"hole_radius": 0.0}, "arm.hole_radius"),
    ({"disc_offset": 60.0}, "arm.disc_offset 60 mm must be less than half"),
    ({"link_masses": (0.08, 0.0, 0.08, 0.08)}, r"arm.link_masses\[1\] must be > 0 kg"),
    ({"link_masses": (0.08,) * 3}, "arm.link_masses must have 4 values"),
    ({"cable_rigidity": 0.0}, "arm.cable_rigidity must be > 0 N"),
    ({"cable_rigidity": float("nan")}, "arm.cable_rigidity must be finite"),
    ({"pretension": -1.0}, "arm.pretension"),
    ({"joint_limits_deg": (35.0,) * 7 + (0.0,)}, r"arm.joint_limits_deg\[7\]"),
    ({"link_com": (50.0, 50.0, 150.0, 50.0)}, r"arm.link_com\[2\] 150 mm lies beyond the link"),
    ({"hole_angles_deg": (90.0,) * 12}, "cables 01 and 02 share the hole at 90°"),
    ({"joint_limits_deg": (35.0,) * 6 + (60.0, 35.0)},
     r"universal joint 4 \(joints 7, 8\) bends up to 65.8° .* meet at .* = 53.1°"),
])
def test_bad_arm_parameters_raise_input_error(change, message):
    with pytest.raises(InputError, match=message):
        dataclasses.replace(ARM, **change)


@pytest.mark.parametrize("change, message", [
    ({"lead": 0.0}, "arm.motor.lead must be > 0 mm/rev"),
    ({"gear_ratio": -36.0}, "arm.motor.gear_ratio"),
    ({"direction": (1.0,) * 11 + (0.5,)}, r"direction\[11\] \(cable 12\) must be \+1 or −1"),
    ({"max_current": 0.0}, "arm.motor.max_current"),
])
def test_bad_motor_parameters_raise_input_error(change, message):
    with pytest.raises(InputError, match=message):
        dataclasses.replace(MotorParameters(), **change)


def test_every_parameter_documents_unit_and_meaning():
    for name, value, spec in iter_params(ARM, "arm."):
        assert spec is not None, name
        assert len(spec.doc) > 20, name
        dimensionless = ("arm.motor.gear_ratio", "arm.motor.direction", "arm.motor.screw_friction",
                         "arm.cable_rigidity_rel_uncertainty", "arm.cable_rigidity_scale")
        if isinstance(value, (int, float, tuple)) and name not in dimensionless:
            assert spec.unit, name
    assert ARM.motor.counts_per_mm == 294_912
    assert ARM.hole_angles_deg == (90, 210, 330, 120, 240, 0, 150, 270, 30, 180, 300, 60)
