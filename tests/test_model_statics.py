"""Static equilibrium, slack cables and end stiffness (Section 5.3, Eq. 38)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import ARM, joint_poses

from cdmtool.errors import InputError, ModelError
from cdmtool.model import cables, poses, statics
from cdmtool.model.kinematics import end_point, link_frames

ZERO = np.zeros(12)
sliders = st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12).map(np.asarray)


def test_calibration_100g_deflects_the_straight_arm_16_81_mm():
    """Section 5.3: 100 g at the end of the horizontal arm, error 16.81 mm."""
    result = statics.end_stiffness(ARM, ZERO, load_g=100.0, gravity=9.81)
    # EA is calibrated (to 0.1 N) so that the model gives the paper's figure
    assert result.deflection_along_load_mm == pytest.approx(16.81, abs=5e-4)
    # the deflection is (almost) straight down, and Eq. 38 with F = 0.981 N
    assert result.deflection_mm[2] == pytest.approx(-16.81, abs=5e-3)
    assert result.stiffness_n_per_m == pytest.approx(0.981 / 0.01681, rel=1e-4)
    assert result.unloaded.within_limits and not result.unloaded.slack.any()
    assert not result.loaded.slack.any() and not result.loaded.warnings


def test_the_default_rigidity_is_the_calibrated_one():
    calibrated = statics.calibrate_cable_rigidity(dataclasses.replace(ARM, cable_rigidity=5000.0))
    assert calibrated.cable_rigidity == pytest.approx(ARM.cable_rigidity, rel=1e-3)
    stiffer = statics.calibrate_cable_rigidity(ARM, deflection_mm=8.0)
    assert stiffer.cable_rigidity > 2 * ARM.cable_rigidity


def test_weightless_straight_arm_rests_straight_at_the_pretension():
    result = statics.static_equilibrium(ARM, ZERO, gravity=0.0)
    np.testing.assert_allclose(result.joints, 0.0, atol=1e-12)
    np.testing.assert_allclose(result.tensions, ARM.pretension, atol=1e-9)
    np.testing.assert_allclose(result.end_point, [4 * ARM.link_length, 0, 0], atol=1e-9)
    assert result.converged and result.iterations == 0


@settings(max_examples=20)
@given(joint_poses(0.8), sliders, st.floats(0.0, 200.0))
def test_gradient_is_the_derivative_of_the_potential(q, x, load):
    energy, grad = statics.potential_energy(ARM, q, x, load_g=load)
    h = 1e-6
    fd = [(statics.potential_energy(ARM, q + h * e, x, load_g=load)[0]
           - statics.potential_energy(ARM, q - h * e, x, load_g=load)[0]) / (2 * h)
          for e in np.eye(8)]
    np.testing.assert_allclose(grad, fd, atol=1e-4 * max(1.0, np.abs(fd).max()))
    # gravity's part: the weights of links and load times the heights of their points
    e0, _ = statics.potential_energy(ARM, q, x, gravity=0.0)
    assert energy - e0 == pytest.approx(_weight_energy(q, load), rel=1e-9, abs=1e-9)


def _weight_energy(q, load_g):
    """Σ m g z of the links' centres of mass and the load, from the link frames (N·mm)."""
    frames = link_frames(q, ARM)
    g = 9.81
    energy = 0.0
    for u in range(4):
        com = frames[u + 1] @ np.array([ARM.link_com[u] - ARM.link_length, 0, 0, 1])
        energy += ARM.link_masses[u] * g * com[2]
    return energy + load_g * 1e-3 * g * end_point(q, ARM)[2]


@settings(max_examples=15)
@given(joint_poses(0.6), st.floats(0.0, 150.0))
def test_equilibrium_balances_every_joint(q, load):
    x = cables.slider_positions(q, ARM)
    result = statics.static_equilibrium(ARM, x, load_g=load)
    assert result.converged and result.residual <= 1e-6
    _, grad = statics.potential_energy(ARM, result.joints, x, load_g=load)
    assert np.max(np.abs(grad)) <= 1e-6
    np.testing.assert_allclose(result.tensions, cables.cable_tensions(result.joints, x, ARM))
    np.testing.assert_allclose(result.end_point, end_point(result.joints, ARM), atol=1e-9)
    assert np.all(np.linalg.eigvalsh(result.joint_stiffness) > 0)


BENT = np.radians([10, 15, -10, 5, 8, -12, 10, 5])


@settings(max_examples=15)
@given(joint_poses(0.5), st.floats(0.0, 100.0))
def test_holding_sliders_put_the_equilibrium_on_the_pose(q, load):
    x = poses.holding_slider_positions(ARM, q, load_g=load)
    result = statics.static_equilibrium(ARM, x, load_g=load, q_start=q)
    np.testing.assert_allclose(result.joints, q, atol=1e-9)
    assert result.iterations == 0 and not result.slack.any()
    # the kinematic map keeps every tension at the pretension instead, and the arm moves off q
    rigid = statics.static_equilibrium(ARM, cables.slider_positions(q, ARM), load_g=load,
                                       q_start=q)
    assert load == 0 and np.allclose(q, 0) or np.max(np.abs(rigid.joints - q)) > 1e-6


def test_holding_needs_tensions_the_drives_can_give():
    with pytest.raises(ModelError, match=r"cannot hold this pose with every tension within "
                                         r"2–495 N \(cable \d\d would need"):
        poses.holding_slider_positions(ARM, np.zeros(8), load_g=20000.0)
    # a heavy load is held by raising the internal tension, never above the drives' limit
    x = poses.holding_slider_positions(ARM, np.zeros(8), load_g=500.0)
    tensions = cables.cable_tensions(np.zeros(8), x, ARM)
    assert tensions.min() >= 2.0 - 1e-9 and tensions.max() <= ARM.max_tension


@pytest.mark.parametrize("q", [np.zeros(8), BENT])
def test_small_load_deflection_matches_the_linear_compliance(q):
    """Held exactly straight (gravity balanced by the tensions) or bent."""
    x = poses.holding_slider_positions(ARM, q)
    result = statics.end_stiffness(ARM, x, load_g=5.0, q_start=q)
    np.testing.assert_allclose(result.unloaded.joints, q, atol=1e-9)
    predicted = result.linear_deflection_mm
    assert np.linalg.norm(result.deflection_mm - predicted) <= 0.03 * np.linalg.norm(predicted)
    # a sideways push too
    push = statics.end_stiffness(ARM, x, load_g=0.0, end_force_n=[0.0, 0.05, 0.0], q_start=q)
    assert np.linalg.norm(push.deflection_mm - push.linear_deflection_mm) \
        <= 0.03 * np.linalg.norm(push.linear_deflection_mm)
    if not q.any():  # straight: the end cannot move along the arm to first order
        with pytest.raises(ModelError, match="Cartesian stiffness is infinite"):
            statics.cartesian_stiffness(result.unloaded, ARM)
        return
    kx = statics.cartesian_stiffness(result.unloaded, ARM)
    np.testing.assert_allclose(kx @ result.compliance_mm_per_n, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(kx, kx.T, rtol=1e-6, atol=1e-6)
    assert np.all(np.linalg.eigvalsh(kx) > 0)


def test_a_heavy_load_slackens_cables_and_leaves_the_limits():
    """500 g was the prototype's limit load: here it slackens cables and bends past ±35°."""
    result = statics.static_equilibrium(ARM, ZERO, load_g=500.0)
    assert result.converged
    assert result.slack.any() and result.slack_cables
    assert np.all(result.tensions[result.slack] == 0.0)
    assert np.all(result.tensions[~result.slack] > 0.0)
    assert result.outside_limits and not result.within_limits
    assert any("outside its limits" in w for w in result.warnings)


def test_paying_out_a_cable_makes_it_slack():
    x = np.zeros(12)
    x[0] = -50.0  # cable 01's slider lets out far more than the arm can take up
    result = statics.static_equilibrium(ARM, x)
    assert 1 in result.slack_cables
    assert result.tensions[0] == 0.0


def test_no_equilibrium_within_the_iterations_raises_or_reports():
    far = np.radians([30, -30, 30, -30, 30, -30, 30, -30])
    with pytest.raises(ModelError, match="no static equilibrium found .* N·mm of joint torque "
                                         "left unbalanced after 1 iterations"):
        statics.static_equilibrium(ARM, ZERO, load_g=100.0, q_start=far, max_iterations=1)
    result = statics.static_equilibrium(ARM, ZERO, load_g=100.0, q_start=far, max_iterations=1,
                                        strict=False)
    assert not result.converged and result.residual > 1e-6


@pytest.mark.parametrize("kwargs, message", [
    ({"slider_positions": np.zeros(11)}, "give 12 slider position values"),
    ({"slider_positions": [math.nan] + [0.0] * 11}, "slider position of cable 01 must be finite"),
    ({"load_g": -1.0}, "load must be ≥ 0 g"),
    ({"load_g": math.inf}, "load must be finite"),
    ({"gravity": math.nan}, "gravity must be finite"),
    ({"end_force_n": [0.0, 1.0]}, "end force must have 3 coordinates"),
    ({"q_start": np.zeros(5)}, "give 8 joint angles"),
])
def test_bad_statics_input_raises_input_error(kwargs, message):
    args = {"slider_positions": ZERO, **kwargs}
    with pytest.raises(InputError, match=message):
        statics.static_equilibrium(ARM, **args)


def test_end_stiffness_needs_a_force():
    with pytest.raises(InputError, match="the load must exert a force"):
        statics.end_stiffness(ARM, ZERO, load_g=0.0)


def test_a_load_too_small_to_measure_is_refused_not_infinitely_stiff():
    """1e-9 g deflected the end by rounding noise and reported K = inf."""
    with pytest.raises(InputError, match="too small to measure"):
        statics.end_stiffness(ARM, ZERO, load_g=1e-9)
    tiny = statics.end_stiffness(ARM, ZERO, load_g=0.01)  # 0.1 mN: still measured, and linear
    assert tiny.stiffness_n_per_m == pytest.approx(
        1000 * 0.01e-3 * 9.81 / tiny.linear_deflection_mm[2] * -1, rel=0.05)


@pytest.mark.parametrize("factor", [500.0, 1000.0, 1e4])
def test_very_stiff_cables_still_find_their_equilibrium(factor):
    """An absolute 1e-6 N·mm was below the rounding noise of the torques of stiff cables
    ("no static equilibrium found ... 1.32e-06 N·mm left" at 1000× EA)."""
    stiff = dataclasses.replace(ARM, cable_rigidity=factor * ARM.cable_rigidity)
    result = statics.static_equilibrium(stiff, ZERO)
    assert result.converged and result.residual <= statics.torque_noise(stiff)
    assert -16.79 / factor < result.end_point[2] < 0.0  # the links sag about 1/EA as much


def test_a_singular_joint_stiffness_is_a_model_error_not_a_linalg_error():
    import types
    free = types.SimpleNamespace(joints=np.zeros(8), joint_stiffness=np.zeros((8, 8)))
    with pytest.raises(ModelError, match="the joint stiffness is singular"):
        statics.cartesian_compliance(free, ARM)
