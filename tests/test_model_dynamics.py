"""Dynamics of the arm and its 12 drives: holding, settling onto the statics, motor model."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import ARM

from cdmtool.errors import InputError, ModelError
from cdmtool.model import drive, kernels, poses, statics
from cdmtool.model import engine
from cdmtool.model.dynamics import ArmDynamics, largest_generalized_eigenvalue
from cdmtool.model.parameters import GRAVITY_M_S2
from cdmtool.model.kinematics import end_point

ZERO = np.zeros(12)
BENT = np.radians([8, 12, -8, 4, 6, -10, 8, 4])


def test_zero_current_holds_the_sliders_and_settles_on_the_static_equilibrium():
    """Released from a pose off equilibrium, the self-locking drives hold the cables and the
    links settle where the statics say (same slider positions)."""
    x = poses.holding_slider_positions(ARM, BENT)
    sim = ArmDynamics(ARM)
    sim.reset(q=np.zeros(8), slider_positions=x)
    record = sim.run(np.zeros((6000, 12)))
    np.testing.assert_allclose(record.slider_positions, np.tile(x, (6000, 1)), rtol=0, atol=1e-12)
    state = sim.state
    expected = statics.static_equilibrium(ARM, x, q_start=BENT)
    np.testing.assert_allclose(state.joints, expected.joints, atol=1e-6)
    np.testing.assert_allclose(state.joints, BENT, atol=1e-6)
    np.testing.assert_allclose(state.tensions, expected.tensions, atol=1e-4)
    np.testing.assert_allclose(state.end_point, end_point(state.joints, ARM), atol=1e-9)
    assert np.max(np.abs(state.joint_velocities)) < 1e-5
    assert not np.any(state.motor_speeds)
    # it moved on the way: the start was not the equilibrium
    assert np.max(np.abs(record.joints[0] - BENT)) > 1e-3


def test_hanging_100g_deflects_the_simulated_arm_as_the_statics_do():
    sim = ArmDynamics(ARM)
    before = sim.state
    sim.set_load(100.0)
    sim.run(np.zeros((10000, 12)))  # the soft, overdamped S-shaped modes creep for seconds
    after = sim.state
    stiff = statics.end_stiffness(ARM, ZERO, load_g=100.0)
    np.testing.assert_allclose(after.end_point - before.end_point, stiff.deflection_mm, atol=1e-4)
    assert not after.slider_positions.any()


def test_pd_on_the_sliders_reaches_the_planned_cable_positions():
    """Position loop in the host: i = s·(kp·(X_d − X) − kd·Ẋ); the links follow the statics."""
    target = poses.holding_slider_positions(ARM, BENT)
    sim = ArmDynamics(ARM)
    state = sim.state
    signs = np.asarray(ARM.motor.direction)
    for _ in range(4000):
        current = signs * (20.0 * (target - state.slider_positions) - 2.0 * state.slider_velocities)
        state = sim.step(current)
    np.testing.assert_allclose(state.slider_positions, target, atol=0.02)
    expected = statics.static_equilibrium(ARM, state.slider_positions, q_start=state.joints)
    np.testing.assert_allclose(state.joints, expected.joints, atol=1e-4)
    np.testing.assert_allclose(state.joints, BENT, atol=0.01)
    assert np.all(np.abs(state.currents) <= ARM.motor.max_current)


def test_step_run_and_the_interpreted_kernel_agree():
    """step() per period, run() in one call (compiled), and the same kernel source run by the
    interpreter (engine's other back-end) give the same trajectory."""
    currents = np.random.default_rng(3).uniform(-3.0, 3.0, (50, 12))
    a, b = ArmDynamics(ARM), ArmDynamics(ARM)
    start = b._state.copy()
    for row in currents:
        last = a.step(row)
    record = b.run(currents)
    np.testing.assert_array_equal(record.joints[-1], last.joints)
    np.testing.assert_array_equal(record.slider_positions[-1], last.slider_positions)
    np.testing.assert_array_equal(record.tensions[-1], last.tensions)
    assert record.time[-1] == pytest.approx(last.time) == pytest.approx(0.05)
    # the interpreter runs the kernel's Python source
    state, out = start.copy(), np.zeros(2 * 12 + 3)
    interpreted = np.empty((50, 8 + 24))
    assert kernels.simulate(state, currents, ARM.kernel_arrays, b._loads, 0.001, b.substeps,
                            interpreted, out, kernels.simulate_work(8, 12)) == -1
    np.testing.assert_allclose(interpreted[:, :8], record.joints, rtol=0, atol=1e-12)
    np.testing.assert_allclose(interpreted[:, 8:20], record.slider_positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(interpreted[:, 20:], record.tensions, rtol=1e-12, atol=1e-9)
    assert np.ptp(record.slider_positions, axis=0).min() > 1e-4  # every motor moved


#: sliders 1–3 pulled in 20 mm: cable 01 carries over 400 N (457 N)
PULLED = np.array([20.0] * 3 + [0.0] * 9)


def test_zero_current_holds_a_400N_cable_for_10_s():
    """The self-locking screw's friction grows with the load (μ·r_s·T): at zero current a
    cable at 400 N does not back-drive its screw (a constant 0.03 N·m let it creep 0.25 mm
    in 3 s from 303 N)."""
    sim = ArmDynamics(ARM)
    start = sim.reset(slider_positions=PULLED)
    assert start.tensions[0] > 400.0
    record = sim.run(np.zeros((10000, 12)))
    assert np.max(np.abs(record.slider_positions - PULLED)) < 1e-3  # mm: less than 1 µm
    assert record.tensions[:, 0].min() > 400.0
    assert not sim.state.motor_speeds.any()


@pytest.mark.parametrize("amps", [10.0, -10.0])
def test_10A_still_drives_a_400N_cable_either_way(amps):
    """Driving needs K_t·i > τ_c + T·(μ·r_s ± l_s/2π): 10 A (1.8 N·m) move a 400 N cable at the
    speed the friction leaves, ω = (K_t·i ∓ τ_c ∓ μ·r_s·T − T·l_s/2π)/b."""
    m = ARM.motor
    sim = ArmDynamics(ARM)
    sim.reset(slider_positions=PULLED)
    current = np.zeros(12)
    current[0] = amps
    for _ in range(300):
        state = sim.step(current)
    tension = state.tensions[0]
    assert tension > 400.0
    sign = math.copysign(1.0, amps)
    drive_torque = m.torque_constant * amps - tension * m.lead * 1e-3 / (2 * math.pi)
    friction = m.coulomb_friction + m.screw_friction * m.screw_radius * 1e-3 * tension
    omega = (drive_torque - sign * friction) / m.viscous_friction
    assert state.motor_speeds[0] == pytest.approx(omega, rel=2e-3)
    assert sign * (state.slider_positions[0] - PULLED[0]) > 1.0


def test_full_current_reaches_the_no_load_speed_and_is_clamped():
    """10 A against viscous + Coulomb friction: ω = (K_t·i − τ_c)/b ≈ 500 rpm at the output."""
    sim = ArmDynamics(ARM)
    current = np.zeros(12)
    current[11] = -100.0  # pays cable 12 out
    for _ in range(600):
        state = sim.step(current)
    m = ARM.motor
    assert state.currents[11] == -m.max_current
    cable_load = state.tensions[11] * m.lead * 1e-3 / (2 * math.pi)  # N·m at the output
    screw = m.screw_friction * m.screw_radius * 1e-3 * state.tensions[11]
    omega = -(m.torque_constant * m.max_current - m.coulomb_friction - screw + cable_load) \
        / m.viscous_friction
    assert state.motor_speeds[11] == pytest.approx(omega, rel=1e-3)
    assert state.rotor_speed_rpm[11] == pytest.approx(omega * 36 * 60 / (2 * math.pi), rel=1e-3)
    assert abs(omega) * 60 / (2 * math.pi) == pytest.approx(500, rel=0.02)
    assert state.slider_velocities[11] == pytest.approx(omega / (2 * math.pi) * m.lead, rel=1e-3)
    assert state.slider_positions[11] < -4.0
    assert not state.slider_positions[:11].any()  # the others hold at zero current


def test_rotor_readings_match_the_unwrapped_counts():
    sim = ArmDynamics(ARM)
    state = sim.step(np.linspace(-2.0, 2.0, 12))
    for _ in range(200):
        state = sim.step(np.linspace(-2.0, 2.0, 12))
    counts = drive.slider_to_counts(state.slider_positions, ARM)
    assert np.all((state.rotor_angle_counts >= 0) & (state.rotor_angle_counts <= 8191))
    wrapped = np.mod(counts, 8192)
    close = np.minimum(np.abs(state.rotor_angle_counts - np.floor(wrapped)),
                       8192 - np.abs(state.rotor_angle_counts - np.floor(wrapped)))
    assert np.all(close <= 1)


def test_automatic_substeps_follow_the_cable_stiffness():
    import dataclasses
    assert ArmDynamics(ARM).substeps == 1
    stiff = dataclasses.replace(ARM, cable_rigidity=100 * ARM.cable_rigidity)
    sim = ArmDynamics(stiff)
    assert sim.substeps > 1
    sim.reset(q=np.zeros(8))
    record = sim.run(np.zeros((300, 12)))
    assert np.all(np.isfinite(record.joints)) and np.max(np.abs(record.joints)) < 0.5


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1e-6, 1e6), st.floats(1e-3, 1e3))
def test_the_fastest_mode_is_scipys_generalized_eigenvalue(seed, k_scale, m_scale):
    # the sub-steps rest on the largest ω² of K·v = ω²·M·v: numpy's Cholesky reduction gives
    # scipy.linalg.eigh's (LAPACK sygv's) eigenvalue, for stiffnesses of either sign
    from scipy.linalg import eigh

    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, 8, 8))
    stiffness = k_scale * (a + a.T)
    mass = m_scale * (b @ b.T + 0.1 * np.eye(8))
    values = eigh(stiffness, mass, eigvals_only=True)
    assert largest_generalized_eigenvalue(stiffness, mass) == pytest.approx(
        values[-1], rel=1e-9, abs=1e-12 * np.abs(values).max())


@pytest.mark.parametrize("stiff", [1, 100])
def test_the_arms_fastest_mode_is_scipys_at_its_poses(stiff):
    import dataclasses

    from scipy.linalg import eigh

    arm = dataclasses.replace(ARM, cable_rigidity=stiff * ARM.cable_rigidity)
    k = engine.compiled()
    weight = np.asarray(arm.link_masses) * GRAVITY_M_S2
    force = np.array([0.3, -0.2, -0.981])
    for q in np.radians([[0] * 8, [0, 12, 0, 0, 0, 10, 8, 0], [20, -15, 10, 5, -10, 20, 0, 5]]):
        tension, grad, hess, mass = np.empty(12), np.empty(8), np.empty((8, 8)), np.empty((8, 8))
        k.potential_hessian(q, np.zeros(12), arm.kernel_arrays, weight, force, 1e-6, tension,
                            grad, hess)
        k.mass_matrix(q, arm.kernel_arrays, 0.1, mass)
        assert largest_generalized_eigenvalue(1000.0 * hess, mass) == pytest.approx(
            eigh(1000.0 * hess, mass, eigvals_only=True)[-1], rel=1e-9)


@pytest.mark.parametrize("call, message", [
    (lambda sim: sim.step(np.zeros(11)), "give 12 motor current values"),
    (lambda sim: sim.step([math.nan] + [0.0] * 11), "motor current of cable 01 must be finite"),
    (lambda sim: sim.step(np.zeros((2, 12))), "one motor current per cable"),
    (lambda sim: sim.reset(q=np.zeros(3)), "give 8 joint angles"),
    (lambda sim: sim.reset(slider_positions=np.zeros(13)), "give 12 slider position values"),
    (lambda sim: sim.set_load(-5.0), "load must be ≥ 0 g"),
    (lambda sim: sim.reset(slider_positions=[0.0] * 4 + [30.0] + [0.0] * 7),
     "cable 05 is 30 mm, beyond the slider travel ±25 mm"),
])
def test_bad_dynamics_input_raises_input_error(call, message):
    with pytest.raises(InputError, match=message):
        call(ArmDynamics(ARM))


def test_a_bad_current_leaves_the_state_alone():
    sim = ArmDynamics(ARM)
    sim.step(np.full(12, 0.5))
    before = sim.state
    with pytest.raises(InputError, match="motor current of cable 07 must be finite"):
        sim.step([0.5] * 6 + [math.inf] + [0.5] * 5)
    after = sim.state
    assert after.time == before.time
    np.testing.assert_array_equal(after.joints, before.joints)
    np.testing.assert_array_equal(after.motor_angles, before.motor_angles)


@pytest.mark.parametrize("kwargs, message", [
    ({"dt": 0.0}, "dt must be > 0 s"),
    ({"dt": math.inf}, "dt must be finite"),
    ({"substeps": 0}, "substeps must be an integer ≥ 1"),
    ({"substeps": 10**9}, "substeps must be ≤ 10000"),
    ({"dt": 1e6}, "dt must be ≤ 1 s"),
    ({"gravity": -9.81}, "gravity must be ≥ 0"),
])
def test_bad_dynamics_settings_raise_input_error(kwargs, message):
    with pytest.raises(InputError, match=message):
        ArmDynamics(ARM, **kwargs)


def test_a_state_that_stops_being_finite_is_a_model_error_and_is_restored():
    """A load of 1e300 g overflows the integration: ModelError, never a NaN in the state."""
    sim = ArmDynamics(ARM)
    sim.run(np.full((10, 12), 0.5))
    before = sim.state
    sim.set_load(1e300)
    with pytest.raises(ModelError, match="stopped being finite in period 1 of 50"):
        sim.run(np.zeros((50, 12)))
    after = sim.state
    assert after.time == before.time
    np.testing.assert_array_equal(after.joints, before.joints)
    np.testing.assert_array_equal(after.motor_angles, before.motor_angles)
    np.testing.assert_array_equal(after.tensions, before.tensions)
    np.testing.assert_array_equal(after.end_point, before.end_point)
    sim.set_load(0.0)
    assert np.all(np.isfinite(sim.run(np.zeros((5, 12))).joints))


def test_parameters_beyond_what_the_model_computes_are_a_model_error():
    import dataclasses
    with pytest.raises(ModelError, match="non-finite"):
        ArmDynamics(dataclasses.replace(ARM, link_inertia=(1e308,) * 4))


def test_cables_too_stiff_to_integrate_are_a_model_error_not_a_hang():
    import dataclasses
    with pytest.raises(ModelError, match="needs 12626 sub-steps per period of 1 s"):
        ArmDynamics(dataclasses.replace(ARM, cable_rigidity=800 * ARM.cable_rigidity), dt=1.0)


def _advanced_afresh(sim: ArmDynamics, currents: np.ndarray) -> np.ndarray:
    """The record of ``currents`` from ``sim``'s state, by the compiled kernel with new work
    arrays (so nothing kept from an earlier call), on copies."""
    from cdmtool.model import engine

    state, out = sim._state.copy(), sim._out.copy()
    record = np.empty((len(currents), 8 + 24))
    assert engine.compiled().simulate(state, currents, ARM.kernel_arrays, sim._loads.copy(),
                                      sim.dt, sim.substeps, record, out,
                                      kernels.simulate_work(8, 12)) == -1
    return record


@pytest.mark.parametrize("substeps", [1, 3])
def test_the_potential_kept_between_calls_is_the_one_of_the_state_it_steps_from(substeps):
    """Each call takes its first step's potential from the last call's end: after plain steps,
    a new load, a failed call (state restored), a reset and a state moved from outside, the
    next periods are bit for bit those of a kernel that keeps nothing."""
    rng = np.random.default_rng(5)
    sim = ArmDynamics(ARM, substeps=substeps)
    currents = rng.uniform(-3.0, 3.0, (4, 12))

    def same_as_afresh():
        expected = _advanced_afresh(sim, currents)
        np.testing.assert_array_equal(sim.run(currents).joints, expected[:, :8])
        np.testing.assert_array_equal(sim.state.tensions, expected[-1, 20:])

    same_as_afresh()                  # the potential kept from the call before
    sim.set_load(200.0)               # the weights and end force the key holds
    same_as_afresh()
    sim.set_load(1e300)               # a call that fails, its state restored
    with pytest.raises(ModelError):
        sim.run(np.zeros((3, 12)))
    sim.set_load(0.0)
    same_as_afresh()
    sim.reset(np.full(8, 0.02))
    same_as_afresh()
    sim._state[:8] += 1e-3            # moved by someone else: the key's q differs
    same_as_afresh()
