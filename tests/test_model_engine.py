"""The kernels' two back-ends: the interpreter and numba run the same source to the same numbers."""


import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from strategies import ARM, joint_poses

from fresh import run_fresh
from cdmtool.errors import ModelError
from cdmtool import jit
from cdmtool.model import engine

PY, JIT = engine.interpreted(), engine.compiled()
P = ARM.kernel_arrays


@settings(max_examples=25)
@given(joint_poses(1.2), st.lists(st.floats(-20.0, 20.0), min_size=12, max_size=12))
def test_interpreted_and_compiled_kernels_agree(q, sliders):
    x = np.asarray(sliders)
    weight, force = np.asarray(ARM.link_masses) * 9.81, np.array([0.3, -0.2, -0.981])
    results = []
    for k in (PY, JIT):
        frames = np.empty((1, 9, 4, 4))
        k.dh_frames_batch(q[None], P, frames)
        lengths, jac = np.empty((1, 12)), np.empty((1, 12, 8))
        k.cables_batch(q[None], P, lengths, jac)
        tension, grad, hess = np.empty(12), np.empty(8), np.empty((8, 8))
        energy = k.potential_hessian(q, x, P, weight, force, 1e-6, tension, grad, hess)
        mass = np.empty((8, 8))
        k.mass_matrix(q, P, 0.1, mass)
        results.append((frames, lengths, jac, energy, tension, grad, hess, mass))
    for a, b in zip(*results):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_the_single_shot_commands_load_no_numba():
    code = ("import sys; from cdmtool.cli.main import cli\n"
            "for args in (['sim', 'fk', '--joints'] + ['0'] * 8, ['sim', 'statics', '--json'],\n"
            "             ['sim', 'ik', '--target', '380', '0', '60']):\n"
            "    try: cli.main(args, standalone_mode=False)\n"
            "    except SystemExit: pass\n"
            "assert 'numba' not in sys.modules, 'numba was loaded'\n")
    run_fresh(code)


def test_the_kernels_load_without_scipy_linalg_and_blas_still_works_after():
    # numba's first load imports scipy.linalg (0.1 s) only to learn whether np.correlate may
    # call BLAS: a stream's kernels and the plant (the emulated arm's: its sub-steps from the
    # fastest mode) load without it, and whatever needs it later still gets it
    code = ("import sys, numpy as np\n"
            "from cdmtool.model import engine\n"
            "from cdmtool.runtime import stream\n"
            "stream.load_kernels(); engine.warm_up()\n"
            "assert 'scipy.linalg' not in sys.modules, 'scipy.linalg was loaded'\n"
            "assert 'scipy.linalg.cython_blas' not in sys.modules, 'the block was left'\n"
            "import numba, scipy.linalg\n"
            "a = np.arange(9.0).reshape(3, 3)\n"
            "dot = numba.njit(lambda a, b: np.dot(a, b))\n"
            "correlate = numba.njit(lambda a, b: np.correlate(a, b, 'full'))\n"
            "assert np.allclose(dot(a, a), a @ a)\n"
            "assert np.allclose(correlate(a[0], a[1]), np.correlate(a[0], a[1], 'full'))\n"
            "assert np.allclose(scipy.linalg.solve(a + np.eye(3), a[0]),\n"
            "                   np.linalg.solve(a + np.eye(3), a[0]))\n")
    run_fresh(code)


def test_scipy_linalg_loaded_first_is_left_alone():
    code = ("import sys, scipy.linalg.cython_blas as blas\n"
            "from cdmtool.model import engine\n"
            "engine.warm_up()\n"
            "assert sys.modules['scipy.linalg.cython_blas'] is blas\n")
    run_fresh(code)


def test_a_non_finite_kernel_result_is_a_model_error():
    with pytest.raises(ModelError, match="non-finite cable tension"):
        engine.check_finite_result("cable tension", np.array([1.0, np.nan]))
    engine.check_finite_result("cable tension", np.ones(3), 2.0)


def test_warm_up_compiles_every_kernel_the_model_calls():
    """What ``make`` runs after installing (``python -m cdmtool.model.engine``)."""
    engine.warm_up()
    for name in ("dh_frames_batch", "cables_batch", "end_point_jacobian", "potential",
                 "potential_hessian", "mass_matrix", "simulate"):
        assert getattr(JIT, name).signatures, name


def test_the_mode_is_explicit_not_what_the_process_loaded_before():
    """numba loaded (this module compiled the kernels) does not make ``kernels()`` compiled:
    the mode does, set for a block and then back; a mode that is neither is refused."""
    assert jit.mode() == "interpreted" and engine.kernels() is PY
    with jit.using("compiled"):
        assert jit.mode() == "compiled" and engine.kernels() is JIT
        with jit.using("interpreted"):
            assert engine.kernels() is PY
        assert engine.kernels() is JIT
    assert jit.mode() == "interpreted" and engine.kernels() is PY
    with pytest.raises(ValueError, match="engine mode must be one of interpreted, compiled"):
        jit.use("numba")


def test_the_runs_solve_their_equilibria_compiled(monkeypatch):
    """What solves dozens of equilibria runs in the compiled mode (one pose, one equilibrium:
    interpreted): the kernels the model's statics are given in the calibration of EA (the
    runs themselves: the test below)."""
    from cdmtool.model import statics
    from cdmtool.model.parameters import ArmParameters

    seen = []
    real = statics.static_equilibrium

    def spy(*args, **kwargs):
        seen.append(engine.kernels() is JIT)
        return real(*args, **kwargs)

    monkeypatch.setattr(statics, "static_equilibrium", spy)
    statics.calibrate_cable_rigidity(ArmParameters())
    assert seen and all(seen)
    seen.clear()
    statics.static_equilibrium(ArmParameters(), np.zeros(12), 100.0)
    assert seen == [False]


class _Seen(Exception):
    """Raised by a spy once it has seen the mode: the run needs go no further."""


@pytest.mark.parametrize("module_name", ["simulate", "stream"])
def test_a_run_lays_out_its_ticks_in_the_compiled_mode(monkeypatch, module_name):
    """Inside `simulate_run` and `stream_run` (not only once their loop starts) the kernels
    are the compiled ones: a spy on the first thing each does with the profile sees the mode,
    and outside the run it is interpreted again."""
    from cdmtool.config import Config
    from cdmtool.planning.convolution import convolution_profile
    from cdmtool.runtime import simulate, stream

    module = {"simulate": simulate, "stream": stream}[module_name]
    seen = []

    def spy(*args, **kwargs):
        seen.append((jit.mode(), engine.kernels() is JIT))
        raise _Seen

    monkeypatch.setattr(module, "on_ticks", spy)
    config = Config()
    profile = convolution_profile(np.full(12, 1.0), config.planner.limits, 1000.0, "phase",
                                  None)
    with pytest.raises(_Seen):
        if module is simulate:
            simulate.simulate_run(profile, config, settle_s=0.01)
        else:   # it fails before the link is used: none is needed
            stream.stream_run(profile, config, link=None)
    assert seen == [("compiled", True)]
    assert jit.mode() == "interpreted" and engine.kernels() is PY
