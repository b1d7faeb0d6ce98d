"""The compiled loop of ``simulate_run`` against the per-tick objects it stands for.

The reference below drives :class:`ClosedLoop` (the tick ``stream`` calls once per 1 ms) and
:class:`SimulatedArm` one tick at a time, as ``simulate_run`` did before its ticks ran in
compiled chunks: both must give the same run, tick for tick, fault for fault.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cdmtool.control.controller import ImpedanceController
from cdmtool.config import Config
from cdmtool.model.parameters import N_CABLES
from cdmtool.model.poses import holding_slider_positions, pose_move
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.methods import MoveRequest, profile_by_method
from cdmtool.runlog.reader import read_run_log
from cdmtool.runtime.loop import ClosedLoop
from cdmtool.runtime.plant import SimulatedArm
from cdmtool.runtime.faults import RunLimits, limit_fault
from cdmtool.runtime.session import CONTROL_RATE_HZ, Tare, resolve_desired_tension
from cdmtool.runtime.simulate import SATURATION_TICKS, simulate_run

CONFIG = Config()
PERIOD = 1.0 / CONTROL_RATE_HZ


def _move(*displacements: float):
    return convolution_profile(np.array(displacements), CONFIG.planner.limits, 1000.0, "phase",
                               None)


def _padded(values: np.ndarray, n: int) -> np.ndarray:
    m, c = values.shape
    out = np.zeros((2 * n + m, N_CABLES))
    out[:n, :c], out[n:n + m, :c], out[n + m:, :c] = values[0], values, values[-1]
    return out


def per_tick_run(profile, config, *, load_g=0.0, seed=0, settle_s=0.5, from_joints=None,
                 desired_tension="auto"):
    """simulate_run's loop one tick at a time, through the objects' per-tick methods."""
    arm, settings = config.arm, config.control
    x0 = np.zeros(N_CABLES) if from_joints is None else \
        holding_slider_positions(arm, from_joints)
    n_pre = round(settle_s * CONTROL_RATE_HZ)
    x_d = _padded(profile.position, n_pre) + x0
    v_d, a_d = _padded(profile.velocity, n_pre), _padded(profile.acceleration, n_pre)
    n = x_d.shape[0]
    source, f_d = resolve_desired_tension(desired_tension, config, x_d, np.arange(n) * PERIOD,
                                          n_pre, PERIOD, pose_known=from_joints is not None)
    plant = SimulatedArm(arm, config.sim, PERIOD, load_g=load_g, seed=seed)
    plant.reset(x0)
    loop = ClosedLoop(ImpedanceController(settings, arm, PERIOD), arm, n)
    tare, events, end_point = Tare(), [], np.zeros((n, 3))
    max_current = min(settings.max_current, arm.motor.max_current)
    saturated, warned = np.zeros(N_CABLES, dtype=np.int64), np.zeros(N_CABLES, dtype=bool)
    readings = plant.measure()
    loop.start(readings.rotor_angle, readings.rotor_rpm, 0.0, x0)
    for k in range(n):
        t = k * PERIOD
        if k:
            readings = plant.measure()
        end_point[k] = plant.state.end_point
        if source == "tare" and k < n_pre:
            f_d[k] = tare.add(readings.tension)
            if k == n_pre - 1:
                f_d[k + 1:] = f_d[k]
                events.append((t, "tare"))
        command = loop.tick(t, readings.rotor_angle, readings.rotor_rpm, readings.tension,
                            x_d[k], v_d[k], f_d[k], a_d[k])
        fault = limit_fault(RunLimits.of(config), readings.tension, loop.x, loop.v,
                            readings.current_counts, joints=plant.state.joints)
        if fault:
            events.append((t, "fault"))
            break
        at_limit = np.abs(loop.controller.output.current) >= max_current
        saturated = np.where(at_limit, saturated + 1, 0)
        newly = (saturated >= SATURATION_TICKS) & ~warned
        events += [(t, "warning")] * int(newly.sum())
        warned |= newly
        plant.step(command)
    return loop.recording, end_point, events, plant


def _compare(fast, recording, end_point, events):
    m = recording.count
    assert len(fast.time) == m
    v = recording.values
    for name in ("x", "v", "x_command", "v_command", "tension", "tension_desired",
                 "tension_error", "compensation", "current"):
        np.testing.assert_allclose(getattr(fast, name), v[name][:m], rtol=0, atol=1e-12,
                                   err_msg=name)
    # the same int16 commands: the currents quantize alike
    np.testing.assert_array_equal(np.rint(fast.current * 1000),
                                  np.rint(v["current"][:m] * 1000))
    np.testing.assert_allclose(fast.end_point, end_point[:m], rtol=0, atol=1e-12)
    got = [(t, kind) for t, kind, _ in fast.events if kind not in ("start", "stop")]
    assert got == events


def test_the_compiled_loop_gives_the_per_tick_run_loaded_with_impedance_and_noise():
    profile = _move(2.0, -1.0, -1.0, 0.5, -0.25, -0.25)
    fast = simulate_run(profile, CONFIG, load_g=100, seed=4, settle_s=0.4)
    ref = per_tick_run(profile, CONFIG, load_g=100, seed=4, settle_s=0.4)
    assert fast.desired_source == "tare" and CONFIG.sim.tension_noise > 0
    assert np.abs(fast.compensation).max() > 0.01         # the impedance did work
    _compare(fast, *ref[:3])


def test_the_compiled_loop_gives_the_per_tick_run_from_a_pose_with_the_models_f_d():
    demo = pose_move(CONFIG.arm, np.radians([0, 12, 0, 0, 0, 10, 8, 0]))
    profile = profile_by_method("convolution", MoveRequest(demo.displacements * 0.3,
                                                           CONFIG.planner.limits))
    kw = {"load_g": 50, "seed": 2, "settle_s": 0.2, "from_joints": demo.from_joints}
    fast = simulate_run(profile, CONFIG, **kw)
    assert fast.desired_source == "model"
    _compare(fast, *per_tick_run(profile, CONFIG, **kw)[:3])


def test_saturation_warnings_come_at_the_same_ticks():
    low = dataclasses.replace(CONFIG, control=dataclasses.replace(CONFIG.control,
                                                                  max_current=0.3))
    profile = _move(3.0, -1.5, -1.5)
    fast = simulate_run(profile, low, settle_s=0.2)
    ref = per_tick_run(profile, low, settle_s=0.2)
    assert any(kind == "warning" for _, kind, _ in fast.events)
    _compare(fast, *ref[:3])


@pytest.mark.parametrize("limit", [{"max_tension": 35.0}, {"slider_travel": 2.0}],
                         ids=["tension", "travel"])
def test_a_fault_inside_a_chunk_stops_at_its_own_tick(tmp_path, monkeypatch, limit):
    """The run stops at the tick the fault is seen (not at the chunk's end), with zero current
    to every motor, a fault and a stop event, and the log closed."""
    low = dataclasses.replace(CONFIG, arm=dataclasses.replace(CONFIG.arm, **limit))
    profile = _move(3.0, -1.5, -1.5)
    made: list[SimulatedArm] = []
    original = SimulatedArm.__init__

    def keep(self, *a, **kw):
        original(self, *a, **kw)
        made.append(self)

    monkeypatch.setattr(SimulatedArm, "__init__", keep)
    fast = simulate_run(profile, low, log_path=tmp_path / "f.mcap")
    monkeypatch.undo()
    recording, end_point, events, _ = per_tick_run(profile, low)
    m = recording.count
    assert fast.stop_reason.startswith("fault") and events[-1][1] == "fault"
    assert m % 1000 not in (0, 1)                  # inside a chunk, not at its edge
    _compare(fast, recording, end_point, events)
    plant = made[-1]
    assert not plant.last_sent.any() and not plant.applied_current.any()
    assert not plant.pending.any()
    log = read_run_log(tmp_path / "f.mcap")
    assert log.complete and len(log.ticks) == m
    assert log.events["kind"].tolist()[-2:] == ["fault", "stop"]
    assert log.events["time_s"].iloc[-2] == pytest.approx((m - 1) * PERIOD)


def test_the_noise_keeps_its_seed_drawn_a_chunk_at_a_time():
    a = np.random.default_rng(9)
    b = np.random.default_rng(9)
    one = np.array([a.standard_normal(N_CABLES) for _ in range(1000)])
    block = np.zeros((1000, N_CABLES))
    b.standard_normal(out=block)
    np.testing.assert_array_equal(one, block)


def test_a_model_error_inside_the_compiled_loop_ends_safely(tmp_path, monkeypatch):
    """The dynamics stop being finite in the second chunk's first tick (a load of 1e300 g hung
    between chunks): a ModelError, the ticks up to it logged, zero current, the log closed."""
    from cdmtool.errors import ModelError
    from cdmtool.runtime import simulate

    made: list[SimulatedArm] = []
    run = simulate._Chunks.run

    def overload(self, k0, k1):
        made.append(self.plant)
        if k0 == 1:
            self.plant.dynamics.set_load(1e300)
        return run(self, k0, k1)

    monkeypatch.setattr(simulate._Chunks, "run", overload)
    path = tmp_path / "m.mcap"
    with pytest.raises(ModelError, match="stopped being finite in period 1 of 1"):
        simulate_run(_move(1.0), CONFIG, log_path=path)
    plant = made[-1]
    assert not plant.last_sent.any() and not plant.applied_current.any()
    assert np.isfinite(plant.dynamics.kernel_args[0]).all()   # the state before it, kept
    log = read_run_log(path)
    assert log.complete and len(log.ticks) == 2
    stop = log.events.iloc[-1]
    assert stop["kind"] == "stop" and "ModelError" in stop["reason"]
    assert stop["time_s"] == pytest.approx(PERIOD)


def test_a_kernel_calling_another_files_kernels_is_recompiled_when_that_file_changes(
        tmp_path):
    """numba keys a cache on the kernel's own file: jit.compiled_module drops it when a
    file whose kernels it calls changes (or a stale callee would run)."""
    import subprocess
    import sys
    import textwrap

    package = tmp_path / "fakepkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "kernels.py").write_text("def base(x):\n    return x + 1.0\n")
    (package / "user.py").write_text(textwrap.dedent("""\
        from fakepkg.kernels import base
        KERNELS = ("twice",)

        def twice(x):
            return 2.0 * base(x)
        """))
    script = ("import sys; sys.path.insert(0, sys.argv[1]); import fakepkg.user as u; "
              "from cdmtool import jit; print(jit.compiled_module(u).twice(1.0))")

    def result() -> str:
        out = subprocess.run([sys.executable, "-c", script, str(tmp_path)], check=True,
                             capture_output=True, text=True)
        return out.stdout.strip()

    assert result() == "4.0"
    assert result() == "4.0"   # from the cache
    (package / "kernels.py").write_text("def base(x):\n    return x + 10.0\n")
    assert result() == "22.0"
