"""The closed loop on the simulated arm: readings, the tick, F_d, the bands, safety, stability, logs."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cdmtool import interrupts
from cdmtool.analysis.tracking import (
    ACCELERATION,
    CONSTANT,
    DECELERATION,
    REST,
    band_violations,
    motion_phases,
    velocity_error_bands,
)
from cdmtool.control.controller import ImpedanceController
from cdmtool.control.desired import log_tensions, model_tensions
from cdmtool.control.design import impedance_design
from cdmtool.control.settings import ControlSettings
from cdmtool.errors import InputError
from cdmtool.config import Config, SimSettings, build
from cdmtool.io.jobs import load_job
from cdmtool.model.poses import pose_move
from cdmtool.model.statics import static_equilibrium
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.methods import MoveRequest, profile_by_method
from cdmtool.runlog.reader import read_run_log
from cdmtool.runtime.loop import ClosedLoop
from cdmtool.runtime.plant import SimulatedArm
from cdmtool.runtime.simulate import simulate_run

CONFIG = Config()
ARM = CONFIG.arm
PROFILES = Path(__file__).parent.parent / "profiles"
#: Section 5.2's bands (mm/s): acceleration and deceleration, constant velocity
ACCEL_BAND, CONSTANT_BAND = 0.03, 0.01
#: 1 rpm of rotor speed in mm/s of cable (lead 1 mm, gear 36): the measurement's resolution
MM_S_PER_RPM = 1.0 / 2160.0

LIMITS = CONFIG.planner.limits


def _move(*displacements: float):
    return convolution_profile(np.array(displacements), CONFIG.planner.limits, 1000.0, "phase",
                               None)


# -- the plant, through the hardware's readings ------------------------------------------------

def test_the_plant_gives_only_what_the_hardware_gives():
    plant = SimulatedArm(ARM, SimSettings(), load_g=0.0, seed=3)
    r = plant.measure()
    assert r.rotor_angle.dtype.kind == "i" and r.rotor_rpm.dtype.kind == "i"
    assert r.current_counts.dtype.kind == "i"
    assert ((0 <= r.rotor_angle) & (r.rotor_angle <= 8191)).all()
    # the sensors' resolution (0.01 N) and noise (0.05 N std) around the model's tensions
    np.testing.assert_allclose(r.tension / 0.01, np.rint(r.tension / 0.01), atol=1e-9)
    truth = plant.state.tensions
    samples = np.array([plant.measure().tension.copy() for _ in range(2000)])
    assert np.std(samples - truth, axis=0) == pytest.approx(np.full(12, 0.05), rel=0.1)
    # seeded: the same seed reads the same noise
    again = SimulatedArm(ARM, SimSettings(), seed=3).measure().tension
    np.testing.assert_array_equal(again, SimulatedArm(ARM, SimSettings(), seed=3).measure().tension)


def test_a_command_reaches_the_motors_one_tick_after_it_is_sent():
    plant = SimulatedArm(ARM, SimSettings(tension_noise=0.0), seed=0)
    command = np.zeros(12, dtype=np.int16)
    command[0] = 2000  # 2 A
    plant.step(command)
    assert plant.applied_current[0] == 0.0        # still the one in flight (zero)
    plant.step(np.zeros(12, dtype=np.int16))
    assert plant.applied_current[0] == 2.0        # now the 2 A sent a tick ago
    assert plant.measure().current_counts[0] == 2000
    no_delay = SimulatedArm(ARM, SimSettings(delay_ticks=0), seed=0)
    no_delay.step(command)
    assert no_delay.applied_current[0] == 2.0


@pytest.mark.parametrize("mode,expected", [("keep", 3.0), ("zero", 0.0)])
def test_when_commands_stop_the_emulated_c610_keeps_or_zeroes_the_current(mode, expected):
    plant = SimulatedArm(ARM, SimSettings(delay_ticks=0, on_command_loss=mode), seed=0)
    plant.step(np.full(12, 3000, dtype=np.int16))
    for _ in range(5):
        plant.step(None)
    np.testing.assert_array_equal(plant.applied_current, expected)


# -- one tick, by hand ---------------------------------------------------------------------------

def test_the_tick_turns_counts_and_rpm_into_x_and_v_with_the_direction_sign():
    direction = (1,) * 11 + (-1,)
    arm = dataclasses.replace(ARM, motor=dataclasses.replace(ARM.motor, direction=direction))
    ctl = ImpedanceController(ControlSettings(impedance=False), arm)
    loop = ClosedLoop(ctl, arm, 10)
    start = np.full(12, 2.0)                    # mm: 2 × 294,912 counts from X = 0
    counts = np.rint(np.asarray(direction) * 2.0 * 294912).astype(np.int64)
    loop.start(np.mod(counts, 8192), np.zeros(12), 0.0, start)
    rpm = np.full(12, 2160)                     # 2160 rpm of rotor = 1 mm/s of cable
    # one tick later the rotor has turned 2160/60·8192·0.001 = 294.9 counts
    moved = counts + np.rint(np.asarray(direction) * 2160 / 60 * 8192 * 1e-3 * 0.5).astype(int)
    zeros = np.zeros(12)
    command = loop.tick(0.001, np.mod(moved, 8192), np.asarray(direction) * rpm, zeros, start,
                        zeros, zeros)
    np.testing.assert_allclose(loop.v, 1.0)
    np.testing.assert_allclose(loop.x, 2.0 + 0.5 * 2160 / 60 * 8192 * 1e-3 / 294912, atol=2e-6)
    assert command.dtype == np.int16
    rec = loop.recording
    assert rec.count == 1 and rec.values["x"][0, 11] == pytest.approx(loop.x[11])


def test_a_motor_not_measured_since_the_last_tick_holds_its_feedback_part():
    """A motor whose feedback frame did not come since the tick before (the link's ``fresh``
    0) was not measured again: its velocity loop holds its feedback part (only the
    feed-forward follows the command) instead of acting on the same stale X again."""
    ctl = ImpedanceController(ControlSettings(impedance=False), ARM)
    loop = ClosedLoop(ctl, ARM, 10)
    zeros, tension = np.zeros(12), np.full(12, 20.0)
    loop.start(zeros, zeros, 0.0, zeros)
    loop.tick(0.001, zeros, zeros, tension, zeros, zeros, tension)
    assert loop.measured.all()
    before = loop.recording.values["current"][0].copy()
    fresh = np.ones(12, dtype=np.int64)
    fresh[0] = 0                                # cable 1's motor sent no frame since
    x_desired = np.full(12, 0.05)               # the command moves on: 0.05 mm ahead
    loop.tick(0.002, zeros, zeros, tension, x_desired, zeros, tension, measured=fresh)
    assert loop.measured.tolist() == [False] + [True] * 11
    current = loop.recording.values["current"][1]
    assert current[0] == pytest.approx(before[0], abs=1e-12)   # at rest: the feed-forward is
    assert abs(current[1] - before[1]) > 5.0                   # the same; a measured cable acts
    assert ctl.velocity_loop.integral[0] == 0.0


@pytest.mark.parametrize("told", [True, False])
def test_readings_held_up_mid_move_wind_the_current_up_only_when_taken_as_new(told):
    """The plant stepped tick by tick through the move; for 40 ticks of it the loop gets the
    readings it had (frames held up on the way) while the plant moves on the currents it is
    sent. Told they are not new (``measured``, the stream's link ``fresh``), every velocity
    loop holds its feedback part: the current stays near the move's own and the cables are on
    the command as soon as readings come again. Taken as new, the loop acts on the same stale
    X and v tick after tick: the current winds up to its limit and the cables overshoot."""
    move = _move(*[0.6, -0.3, -0.3] * 4)
    n_pre, n = 50, 50 + move.n_samples + 50
    held_up = range(n_pre + 150, n_pre + 190)
    controller = ImpedanceController(CONFIG.control, ARM)
    loop = ClosedLoop(controller, ARM, n)
    plant = SimulatedArm(ARM, dataclasses.replace(CONFIG.sim, tension_noise=0.0))
    r = plant.measure()
    loop.start(r.rotor_angle, r.rotor_rpm, 0.0, np.zeros(12))
    f_desired = r.tension.copy()
    x_d = np.vstack([np.zeros((n_pre, 12)), move.position, np.tile(move.position[-1], (50, 1))])
    v_d = np.vstack([np.zeros((n_pre, 12)), move.velocity, np.zeros((50, 12))])
    a_d = np.vstack([np.zeros((n_pre, 12)), move.acceleration, np.zeros((50, 12))])
    not_new = np.zeros(12, dtype=np.int64)
    for k in range(n):
        t = (k + 1) * 1e-3
        r = plant.measure()
        if k not in held_up:   # held up: the readings the loop had
            held = (r.rotor_angle.copy(), r.rotor_rpm.copy(), r.tension.copy(), np.full(12, t))
        angle, rpm, tension, frame_time = held
        plant.step(loop.tick(t, angle, rpm, tension, x_d[k], v_d[k], f_desired, a_d[k],
                             frame_time=frame_time,
                             measured=not_new if (told and k in held_up) else None))
    rec = loop.recording.values
    current = np.abs(rec["current"])
    after = slice(held_up.stop + 10, held_up.stop + 50)
    off = np.abs(rec["x_command"][after] - rec["x"][after]).max()
    if told:
        assert current.max() < 0.6 * CONFIG.control.max_current, current.max()
        assert off < 0.01, off
    else:
        assert current[held_up].max() == CONFIG.control.max_current
        assert off > 0.03, off


# -- F_d ---------------------------------------------------------------------------------------

def test_the_model_source_is_the_unloaded_static_tensions_along_the_move():
    x = np.linspace(0, 1, 50)[:, None] * np.r_[1.5, -0.75, -0.75, np.zeros(9)]
    f = model_tensions(ARM, x)
    for row in (0, 20, 49):
        exact = static_equilibrium(ARM, x[row]).tensions
        np.testing.assert_allclose(f[row], exact, atol=0.02)   # 11 points, interpolated


def test_a_log_of_another_length_or_cable_count_is_refused():
    t = np.arange(100) * 1e-3
    with pytest.raises(InputError, match="has 3 cables, the arm 12"):
        log_tensions(t, np.zeros((100, 3)), 0.0, t, 0.0, 12)
    with pytest.raises(InputError, match="covers 0.099 s"):
        log_tensions(t, np.zeros((100, 12)), 0.0, np.arange(200) * 1e-3, 0.0, 12)


@pytest.fixture(scope="module")
def unloaded_log(tmp_path_factory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("logs") / "unloaded.mcap"
    profile = _move(1.0, -0.5, -0.5)
    run = simulate_run(profile, CONFIG, impedance=False, log_path=path, profile_path=None,
                       settle_s=0.3)
    return path, profile, run


def test_the_log_holds_the_metadata_and_attachments(unloaded_log):
    path, _, run = unloaded_log
    log = read_run_log(path)
    assert log.complete
    meta = log.metadata
    for key in ("version", "git_commit", "config", "profile_path", "profile_sha256", "load_g",
                "impedance", "inertia", "damping", "stiffness", "tick_period_s",
                "desired_tension"):
        assert key in meta, key
    assert meta["impedance"] == "false" and meta["desired_tension"] == "tare"
    assert float(meta["tick_period_s"]) == 1e-3
    assert build(Config, tomllib.loads(meta["config"])).arm == ARM
    assert set(log.attachments) == {"profile.csv", "config.toml"}
    import hashlib
    assert hashlib.sha256(log.attachments["profile.csv"]).hexdigest() == meta["profile_sha256"]
    assert len(log.ticks) == len(run.time)
    assert len(log.end_point) == math.ceil(len(run.time) / 10)
    kinds = log.events["kind"].tolist()
    assert kinds[0] == "start" and "tare" in kinds and kinds[-1] == "stop"
    assert log.events["reason"].iloc[-1] == "done"
    np.testing.assert_allclose(log.ticks["cable01_x_mm"], run.x[:, 0])


def test_a_log_of_another_arm_or_a_loaded_log_is_refused_as_f_d(unloaded_log, tmp_path):
    path, profile, _ = unloaded_log
    other = dataclasses.replace(CONFIG, arm=dataclasses.replace(ARM, pretension=25.0))
    with pytest.raises(InputError, match="is of another arm"):
        simulate_run(profile, other, desired_tension=path, settle_s=0.3)
    with pytest.raises(InputError, match="covers"):
        simulate_run(profile, CONFIG, desired_tension=path, settle_s=0.5)
    loaded = tmp_path / "loaded.mcap"
    simulate_run(profile, CONFIG, impedance=False, load_g=50, log_path=loaded, settle_s=0.3)
    with pytest.raises(InputError, match="loaded run"):
        simulate_run(profile, CONFIG, desired_tension=loaded, settle_s=0.3)


def test_a_log_of_another_profile_is_refused_as_f_d(unloaded_log):
    """Its tensions are another move's: the same arm and no load are not enough."""
    path, profile, _ = unloaded_log
    with pytest.raises(InputError, match="is of another profile"):
        simulate_run(_move(0.5, -0.25, -0.25), CONFIG, desired_tension=path, settle_s=0.3)
    # the profile it was run with is taken (planned anew: the same bytes, the same SHA-256)
    run = simulate_run(_move(1.0, -0.5, -0.5), CONFIG, desired_tension=path, settle_s=0.3)
    assert run.desired_source == "log"


def _rest_run(load_g: float, **kw):
    """The straight arm at rest for 4 s (a move of nothing), the load on from the start."""
    return simulate_run(_move(0.0), CONFIG, load_g=load_g, settle_s=2.0, **kw)


def test_a_tare_with_the_load_on_hides_the_load_the_model_does_not():
    # the paper hangs the load before the move: a tare then measures the loaded tensions
    unloaded = _rest_run(0.0, impedance=False, desired_tension="model")
    off = _rest_run(100.0, impedance=False, desired_tension="model")
    tare = _rest_run(100.0, desired_tension="tare")
    model = _rest_run(100.0, desired_tension="model")
    z0 = unloaded.end_point[-1, 2]
    error_off = abs(off.end_point[-1, 2] - z0)
    error_tare = abs(tare.end_point[-1, 2] - z0)
    error_model = abs(model.end_point[-1, 2] - z0)
    assert error_off == pytest.approx(16.81, rel=0.02)        # the calibration, in closed loop
    assert error_tare == pytest.approx(error_off, rel=0.02)   # the tare hid the load
    assert np.abs(tare.compensation[-1]).max() < 0.01
    assert error_model == pytest.approx(1.96, rel=0.15)       # the paper's 1.96 mm
    assert ("tare" in [k for _, k, _ in tare.events]) and tare.desired_source == "tare"


# -- the paper's bands -------------------------------------------------------------------------

def _example_moves():
    moves = []
    for job in sorted(PROFILES.glob("*.toml")):
        for move in load_job(job, CONFIG):
            start = None if move.pose is None else move.pose.from_joints
            moves.append(pytest.param(move.method, move.request, start,
                                      id=f"{job.stem}/{move.name}"))
    demo = pose_move(ARM, np.radians([0, 12, 0, 0, 0, 10, 8, 0]))
    moves.append(pytest.param("convolution", MoveRequest(demo.displacements,
                                                         CONFIG.planner.limits),
                              demo.from_joints, id="demo-pose"))
    return moves


@pytest.mark.parametrize("method,request_,start", _example_moves())
def test_every_example_move_tracks_within_the_papers_bands(method, request_, start, tmp_path):
    """Unloaded, F_d the tensions of an unloaded run (another seed's noise): impedance on, and
    the unloaded run itself, impedance off (Section 5.2's experiment has none: it precedes
    the impedance control of Section 5.3)."""
    profile = profile_by_method(method, request_)
    base = tmp_path / "unloaded.mcap"
    off = simulate_run(profile, CONFIG, impedance=False, from_joints=start, log_path=base,
                       seed=7)
    if request_.displacements.size < 6 and np.abs(request_.displacements).max() > 3.0:
        # a long pull of module 1's cables alone bends the arm until cable 05 goes slack:
        # `stream` stops such a move, and so does `sim run` now (issue 16 §4)
        assert off.stop_reason.startswith("fault: cable 05 slack"), off.stop_reason
        return
    assert off.stop_reason == "done", off.stop_reason
    run = simulate_run(profile, CONFIG, impedance=True, from_joints=start,
                       desired_tension=base, seed=1)
    assert run.stop_reason == "done", run.stop_reason
    for each in (run, off):
        phase = motion_phases(each.v_desired, each.a_desired, LIMITS)
        error = np.abs(each.v - each.v_desired)
        assert error[phase == ACCELERATION].max() <= ACCEL_BAND
        assert error[phase == DECELERATION].max() <= ACCEL_BAND
        if (phase == CONSTANT).any():
            assert error[phase == CONSTANT].max() <= CONSTANT_BAND
        assert band_violations(velocity_error_bands(each.time, each.v_desired, each.v,
                                                    phase)) == []
        # the measurement is integer rpm: every measured velocity is a multiple of 1/2160 mm/s
        np.testing.assert_allclose(each.v / MM_S_PER_RPM, np.rint(each.v / MM_S_PER_RPM),
                                   atol=1e-6)


# -- safety ------------------------------------------------------------------------------------

@pytest.fixture
def plants(monkeypatch) -> list[SimulatedArm]:
    """Every SimulatedArm a run makes, so that a test can read what it was sent last."""
    made: list[SimulatedArm] = []
    original = SimulatedArm.__init__

    def keep(self, *a, **kw):
        original(self, *a, **kw)
        made.append(self)

    monkeypatch.setattr(SimulatedArm, "__init__", keep)
    return made


def test_every_failure_ends_with_zero_current_a_stop_event_and_the_log_closed(tmp_path, plants):

    def interrupt(done, total):
        if done >= 1000:
            raise KeyboardInterrupt

    path = tmp_path / "cut.mcap"
    with pytest.raises(KeyboardInterrupt):
        simulate_run(_move(3.0, -1.5, -1.5), CONFIG, log_path=path, progress=interrupt)
    plant = plants[-1]
    assert not plant.last_sent.any() and not plant.applied_current.any()
    assert all(not c.any() for c in plant._pending)   # nothing else in flight
    log = read_run_log(path)
    assert log.complete                               # closed, not cut
    stop = log.events.iloc[-1]
    assert stop["kind"] == "stop" and stop["reason"] == "error: KeyboardInterrupt"
    assert 0.99 <= stop["time_s"] <= 1.01


def test_ctrl_c_while_the_log_opens_ends_in_the_safe_stop(tmp_path, plants,
                                                          ctrl_c_as_the_log_opens):
    """A real SIGINT in the middle of opening the log: the log is closed with its stop event,
    not left cut (what a SIGTERM just after `sim run` created its log did)."""
    path = tmp_path / "r.mcap"
    with pytest.raises(KeyboardInterrupt):
        simulate_run(_move(3.0, -1.5, -1.5), CONFIG, log_path=path)
    assert not plants[-1].last_sent.any()
    interrupts.NOTE.clear()   # the run acted on it; reading its log is a safe point too
    log = read_run_log(path)
    assert log.complete
    assert log.events.iloc[-1]["kind"] == "stop"
    assert log.events.iloc[-1]["reason"] == ctrl_c_as_the_log_opens


# -- stability ---------------------------------------------------------------------------------

def test_an_unstable_k_d_is_refused_naming_the_cable_and_its_k():
    unstable = dataclasses.replace(CONFIG, control=dataclasses.replace(
        CONFIG.control, stiffness=(13.0,) + tuple(impedance_design(CONFIG.control, CONFIG.arm).stiffness[1:])))
    with pytest.raises(InputError, match=r"cable 01: K_d = 13 N/mm must exceed .* 13\.62"):
        simulate_run(_move(0.0), unstable, load_g=100)


def test_with_the_check_bypassed_the_arm_diverges():
    """K_d = k/2 (B_d = 1 to make it quick): the compensation is positive feedback on tension
    with a loop gain above one, so e and the tensions grow until a slider leaves its travel.
    (On the model the slider sees a little less than EA/ℓ, the arm giving way, so K_d just
    below k diverges only slowly: the check is on the safe side.)"""
    k = ARM.arrays.cable_stiffness
    unstable = dataclasses.replace(CONFIG, control=dataclasses.replace(
        CONFIG.control, stiffness=tuple(0.5 * k), inertia=(1.0,) * 12, damping=(1.0,) * 12))
    # the tensions grow on some cables and fall on others until one goes slack: the run
    # stops there (stream's check, issue 16 §4), before any slider leaves its travel
    run = simulate_run(_move(0.0), unstable, load_g=100, settle_s=5.0, check_stability=False,
                       desired_tension="model")
    stable = _rest_run(100.0, desired_tension="model")
    assert np.abs(stable.compensation[-1]).max() < 2.0     # the stable loop settles
    assert run.stop_reason.startswith("fault: cable ") and "slack" in run.stop_reason
    assert [k for _, k, _ in run.events][-2:] == ["fault", "stop"]
    assert len(run.time) < 10_000                          # stopped before the end
    assert np.abs(run.compensation[-1]).max() > 3 * np.abs(stable.compensation[-1]).max()
    assert stable.tension.min() > 2 * CONFIG.stream.slack_tension     # the stable one holds


# -- bad input, refused before the run -------------------------------------------------------------

def test_bad_input_is_refused_before_the_run():
    with pytest.raises(InputError, match="sampled at 500 Hz; the controller runs at 1000 Hz"):
        simulate_run(convolution_profile(np.array([1.0]), CONFIG.planner.limits, 500.0, "phase",
                                         None), CONFIG)
    with pytest.raises(InputError, match="load must be ≥ 0 g"):
        simulate_run(_move(1.0), CONFIG, load_g=-1)
    with pytest.raises(InputError, match="desired tension must be model, tare"):
        simulate_run(_move(1.0), CONFIG, desired_tension="loaded")
    with pytest.raises(InputError, match="desired tension must be ≥ 0 N"):
        simulate_run(_move(1.0), CONFIG, desired_tension=-5.0)
    with pytest.raises(InputError, match="desired tension must be ≤ 495 N"):
        simulate_run(_move(1.0), CONFIG, desired_tension=1e9)


def test_with_the_static_maps_f_d_the_unloaded_arm_compensates_during_a_move():
    """What the README says: the dynamic tensions of a move differ from the static map's, so
    F_d = model makes the unloaded arm compensate and leave the bands (F_d from a log does not)."""
    demo = pose_move(ARM, np.radians([0, 12, 0, 0, 0, 10, 8, 0]))
    profile = profile_by_method("convolution", MoveRequest(demo.displacements,
                                                           CONFIG.planner.limits))
    run = simulate_run(profile, CONFIG, from_joints=demo.from_joints, desired_tension="model")
    moving = motion_phases(run.v_desired, run.a_desired, LIMITS) != REST
    assert np.abs(run.v - run.v_desired)[moving].max() > ACCEL_BAND
    assert np.abs(run.tension_error).max() > 1.0   # N, during the move


def test_a_profile_path_that_cannot_be_read_is_a_file_error_not_a_traceback(tmp_path):
    from cdmtool.errors import FileError

    with pytest.raises(FileError, match="cannot read profile"):
        simulate_run(_move(1.0), CONFIG, log_path=tmp_path / "r.mcap",
                     profile_path=tmp_path / "gone.csv")
    assert not (tmp_path / "r.mcap").exists()   # refused before the log was opened


@pytest.mark.parametrize("failure", ["exception", "fault"])
def test_an_exception_or_a_fault_mid_run_also_ends_with_zero_current(tmp_path, monkeypatch,
                                                                     plants, failure):
    """The other failure paths of the safe state (Ctrl-C is tested above): a bug raising inside
    the tick, and a fault (a cable above arm.max_tension) stopping the run."""
    path = tmp_path / f"{failure}.mcap"
    if failure == "exception":
        from cdmtool.runtime import simulate

        calls = {"n": 0}
        run = simulate._Chunks.run

        def failing(self, *args):
            # the ticks run a chunk at a time in compiled code: the third chunk raises
            calls["n"] += 1
            if calls["n"] == 3:
                raise RuntimeError("a bug in the tick")
            return run(self, *args)

        monkeypatch.setattr(simulate._Chunks, "run", failing)
        with pytest.raises(RuntimeError):
            simulate_run(_move(3.0, -1.5, -1.5), CONFIG, log_path=path)
    else:
        low = dataclasses.replace(CONFIG, arm=dataclasses.replace(CONFIG.arm, max_tension=21.0))
        run = simulate_run(_move(3.0, -1.5, -1.5), low, log_path=path)
        assert run.stop_reason.startswith("fault")
    plant = plants[-1]
    assert not plant.last_sent.any() and not plant.applied_current.any()
    assert all(not c.any() for c in plant._pending)
    log = read_run_log(path)
    assert log.complete
    stop = log.events.iloc[-1]
    assert stop["kind"] == "stop"
    assert ("RuntimeError" in stop["reason"]) if failure == "exception" else \
        stop["reason"].startswith("fault")
