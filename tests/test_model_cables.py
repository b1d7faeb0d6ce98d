"""The cable model: lengths, Jacobian, virtual work, symmetry and the joint ↔ cable ↔ motor maps."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import ARM, joint_poses

from cdmtool.errors import InputError, ModelError
from cdmtool.model import cables, drive
from cdmtool.model.parameters import ArmParameters, MotorParameters

E, R, L = ARM.disc_offset, ARM.hole_radius, ARM.link_length


def rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def crossing_length(u: int, phi: float, qa: float, qb: float, e=E, r=R) -> float:
    """Hole-to-hole distance across universal joint u (1..4) from the documented frames:
    link u relative to link u − 1 turns by Rz(θa)·Ry(−θb) (yaw-pitch, u odd) or
    Ry(−θa)·Rz(θb) (pitch-yaw, u even)."""
    rot = rz(qa) @ ry(-qb) if u % 2 else ry(-qa) @ rz(qb)
    ring = np.array([0.0, r * math.cos(phi), r * math.sin(phi)])
    return float(np.linalg.norm(rot @ (ring + [e, 0, 0]) - (ring - [e, 0, 0])))


@settings(max_examples=30)
@given(joint_poses(1.2))
def test_lengths_are_the_sums_of_exact_hole_distances(q):
    lengths = cables.cable_lengths(q, ARM)
    phi = np.radians(ARM.hole_angles_deg)
    for c in range(12):
        m = c // 3 + 1
        expected = ARM.routing_length + (m - 1) * (L - 2 * E) + sum(
            crossing_length(u, phi[c], q[2 * u - 2], q[2 * u - 1]) for u in range(1, m + 1))
        assert lengths[c] == pytest.approx(expected, abs=1e-9)


def test_straight_lengths():
    straight = cables.cable_lengths(np.zeros(8), ARM)
    m = np.repeat([1, 2, 3, 4], 3)
    np.testing.assert_allclose(straight, ARM.routing_length + (m - 1) * L + 2 * E, atol=1e-12)
    np.testing.assert_array_equal(straight, cables.straight_cable_lengths(ARM))
    np.testing.assert_allclose(cables.cable_stiffness(ARM), ARM.cable_rigidity / straight)


@settings(max_examples=40)
@given(joint_poses())
def test_jacobian_equals_central_differences(q):
    jac = cables.cable_jacobian(q, ARM)
    h = 1e-6
    for j in range(8):
        dq = np.zeros(8)
        dq[j] = h
        fd = (cables.cable_lengths(q + dq, ARM) - cables.cable_lengths(q - dq, ARM)) / (2 * h)
        np.testing.assert_allclose(jac[:, j], fd, atol=2e-6)
    # a cable does not depend on the joints beyond its module
    for c in range(12):
        assert not jac[c, 2 * (c // 3 + 1):].any()


@settings(max_examples=25)
@given(joint_poses(), st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12))
def test_virtual_work_cable_torques_are_minus_jt_t(q, slider):
    """τ = −Jᵀ·T equals −∂E/∂q of the cables' elastic energy E = Σ max(0, T)²/(2k)."""
    x = np.asarray(slider)
    k = cables.cable_stiffness(ARM)
    l0 = cables.straight_cable_lengths(ARM)

    def elastic(qq):
        t = np.maximum(ARM.pretension + k * (cables.cable_lengths(qq, ARM) - l0 + x), 0.0)
        return float(np.sum(t * t / (2 * k)))

    h = 1e-6
    fd = np.array([(elastic(q + h * np.eye(8)[j]) - elastic(q - h * np.eye(8)[j])) / (2 * h)
                   for j in range(8)])
    torque = cables.cable_joint_torques(q, x, ARM)
    np.testing.assert_allclose(torque, -fd, atol=1e-4 * max(1.0, np.abs(fd).max()))
    tension = cables.cable_tensions(q, x, ARM)
    np.testing.assert_allclose(torque, -cables.cable_jacobian(q, ARM).T @ tension, atol=1e-9)


def mirror_index(arm, phi_map):
    """For each cable, the cable of the same module at the mirrored hole angle (or None)."""
    angles = [a % 360 for a in arm.hole_angles_deg]
    out = []
    for c, a in enumerate(angles):
        target = phi_map(a) % 360
        same = [d for d in range(12) if d // 3 == c // 3 and abs(angles[d] - target) < 1e-9]
        out.append(same[0] if same else None)
    return out


YAW = np.array([1, 0, 0, 1, 1, 0, 0, 1], dtype=bool)


@pytest.mark.parametrize("plane", ["y", "z"])
@settings(max_examples=20)
@given(q=joint_poses())
def test_mirrored_poses_give_mirrored_lengths(plane, q):
    """Mirroring y (yaw angles negated) maps hole φ to 180° − φ; mirroring z (pitch angles
    negated) maps φ to −φ. Cables whose mirror hole is in their own module swap lengths."""
    if plane == "y":
        q_mirror, phi_map = np.where(YAW, -q, q), (lambda a: 180 - a)
    else:
        q_mirror, phi_map = np.where(YAW, q, -q), (lambda a: -a)
    # the default arm has modules 1, 3 symmetric in y and 2, 4 in z; this one the others
    other = dataclasses.replace(ARM, hole_angles_deg=(
        (0, 120, 240, 90, 210, 330, 60, 180, 300, 30, 150, 270) if plane == "y" else
        (0, 120, 240, 90, 210, 330, 180, 300, 60, 30, 150, 270)))
    for arm in (ARM, other):
        index = mirror_index(arm, phi_map)
        a = cables.cable_lengths(q, arm)
        b = cables.cable_lengths(q_mirror, arm)
        pairs = [(c, d) for c, d in enumerate(index) if d is not None]
        assert pairs
        for c, d in pairs:
            assert b[c] == pytest.approx(a[d], abs=1e-9)
    # module 1 of the default arm is symmetric in y, module 2 in z
    assert mirror_index(ARM, lambda a: 180 - a)[:3] == [0, 2, 1]
    assert mirror_index(ARM, lambda a: -a)[3:6] == [4, 3, 5]


def test_symmetric_arm_has_equal_lengths_for_symmetric_holes():
    # a pure pitch up: the two lower cables of module 1 (210°, 330°) stay equal
    q = np.zeros(8)
    q[1] = 0.4
    lengths = cables.cable_lengths(q, ARM)
    assert lengths[1] == pytest.approx(lengths[2], abs=1e-12)
    assert lengths[0] < cables.straight_cable_lengths(ARM)[0] < lengths[1]


@settings(max_examples=25)
@given(joint_poses(), joint_poses())
def test_displacements_keep_pretension_and_compose(q, q_from):
    x = cables.slider_positions(q, ARM)
    np.testing.assert_allclose(cables.cable_tensions(q, x, ARM), ARM.pretension, atol=1e-9)
    np.testing.assert_allclose(cables.cable_displacements(q, ARM, q_from),
                               x - cables.slider_positions(q_from, ARM), atol=1e-12)
    np.testing.assert_allclose(cables.cable_displacements(np.zeros(8), ARM), 0.0, atol=1e-12)


def test_batches_of_poses():
    qs = np.array([np.zeros(8), np.full(8, 0.2), np.full(8, -0.3)])
    lengths, jac = cables.cable_lengths_and_jacobian(qs, ARM)
    assert lengths.shape == (3, 12) and jac.shape == (3, 12, 8)
    for k in range(3):
        np.testing.assert_allclose(lengths[k], cables.cable_lengths(qs[k], ARM))
        np.testing.assert_allclose(jac[k], cables.cable_jacobian(qs[k], ARM))
    assert cables.cable_displacements(qs, ARM).shape == (3, 12)


def test_motor_maps_eq35_and_counts():
    signs = (1.0, -1.0) * 6
    arm = dataclasses.replace(ARM, motor=MotorParameters(direction=signs))
    x = np.linspace(-5, 6, 12)
    theta = drive.slider_to_motor_angle(x, arm)
    np.testing.assert_allclose(theta, np.asarray(signs) * 2 * math.pi * x / 1.0)
    np.testing.assert_allclose(drive.motor_angle_to_slider(theta, arm), x, atol=1e-12)
    counts = drive.slider_to_counts(x, arm)
    np.testing.assert_allclose(counts, np.asarray(signs) * 294_912 * x)
    np.testing.assert_allclose(drive.counts_to_slider(counts, arm), x, atol=1e-12)
    # one output revolution is 36 rotor revolutions of 8192 counts: 1 mm with a 1 mm lead
    one = np.zeros(12)
    one[0] = 1.0
    assert drive.slider_to_counts(one, arm)[0] == 8192 * 36
    rpm = drive.slider_velocity_to_rotor_rpm(np.full(12, 6.9), arm)
    np.testing.assert_allclose(np.abs(rpm), 6.9 * 60 * 36)
    np.testing.assert_allclose(drive.rotor_rpm_to_slider_velocity(rpm, arm), 6.9)
    rotor = drive.motor_angle_to_rotor_counts(np.full(12, 2 * math.pi / 36 * 0.25), arm)
    assert (rotor == 2048).all()
    assert (drive.motor_angle_to_rotor_counts(np.full(12, -1e-9), arm) == 8191).all()


@settings(max_examples=15)
@given(joint_poses())
def test_joint_to_cable_to_motor_and_back(q):
    theta = drive.joints_to_motor_angles(q, ARM)
    np.testing.assert_allclose(drive.motor_angles_to_joints(theta, ARM), q, atol=1e-7)
    lengths = cables.cable_lengths(q, ARM)
    np.testing.assert_allclose(cables.joints_from_cable_lengths(lengths, ARM), q, atol=1e-7)
    x = cables.slider_positions(q, ARM)
    np.testing.assert_allclose(cables.joints_from_slider_positions(x, ARM), q, atol=1e-7)


def test_inconsistent_cable_lengths_raise_model_error():
    lengths = cables.cable_lengths(np.full(8, 0.1), ARM)
    lengths[6] += 2.0
    with pytest.raises(ModelError, match=r"off by .* mm RMS \(cable 07"):
        cables.joints_from_cable_lengths(lengths, ARM)


@pytest.mark.parametrize("call, message", [
    (lambda: cables.cable_lengths(np.zeros(6), ARM), "give 8 joint angles"),
    (lambda: cables.cable_lengths([0.0] * 7 + [math.nan], ARM), "joint 8 angle must be finite"),
    (lambda: cables.slider_positions(np.radians([0, 50, 0, 0, 0, 0, 0, 0]), ARM),
     "joint 2 angle 50° is outside its limits ±35°"),
    (lambda: cables.cable_displacements(np.zeros(8), ARM, np.radians([0] * 5 + [-60, 0, 0])),
     "joint 6 angle -60°"),
    (lambda: drive.slider_to_motor_angle(np.zeros(11), ARM), "give 12 slider position values"),
    (lambda: drive.slider_to_counts([0.0] * 4 + [math.inf] + [0.0] * 7, ARM),
     "slider position of cable 05 must be finite"),
    (lambda: cables.cable_tensions(np.zeros(8), np.zeros((2, 12)), ARM), "one set of 12"),
])
def test_bad_input_names_the_value(call, message):
    with pytest.raises(InputError, match=message):
        call()


def test_custom_hole_angles_move_the_holes():
    arm = ArmParameters(hole_angles_deg=tuple(float(a) for a in range(0, 360, 30)))
    jac = cables.cable_jacobian(np.zeros(8), arm)
    # cable 1 at 0° (the +y side) shortens when joint 1 yaws toward +y, pitch does not move it
    assert jac[0, 0] == pytest.approx(-arm.hole_radius)
    assert jac[0, 1] == pytest.approx(0.0, abs=1e-12)
