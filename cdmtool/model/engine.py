"""The arm model's kernels (:mod:`cdmtool.model.kernels`), interpreted or compiled
(:mod:`cdmtool.jit`).

Run by the interpreter they cost no start-up at all and are fast enough for single-shot work
(a pose's frames in ~0.1 ms, a static equilibrium in ~0.1 s); compiled by numba the same code
runs ~100× faster, which the 1 kHz dynamics (≤ 20 µs a step) and long batches need, but
loading numba and its cache costs ~0.7 s a process (and compiling, on a fresh checkout,
several seconds: ``make`` warms the cache after installing, see :func:`warm_up`).

:func:`kernels` answers the implementation of the process's mode (:func:`cdmtool.jit.mode`),
which is explicit: interpreted unless a block runs compiled (:func:`cdmtool.jit.using`,
:func:`cdmtool.jit.compiled_mode` on ``sim run``'s and ``stream``'s runs, the calibrations
and experiments) — never whatever the process happened to load before. Both give the same
numbers to rounding (tests/test_model_engine.py). :func:`check_finite_result` turns a
non-finite kernel result (e.g. from extreme parameters) into a :class:`ModelError`.
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np

from cdmtool import jit
from cdmtool.errors import ModelError
from cdmtool.model import kernels as _source


def compiled() -> types.SimpleNamespace:
    """The kernels compiled by numba (cached next to kernels.py); loads numba on first use."""
    return jit.compiled_module(_source)


def interpreted() -> types.SimpleNamespace:
    """The kernels run by the interpreter (no numba)."""
    return jit.interpreted_module(_source)


def kernels() -> Any:
    """The kernels of the process's mode (:func:`cdmtool.jit.mode`): interpreted, or
    compiled."""
    return jit.of_mode(_source)


def check_finite_result(what: str, *arrays: Any) -> None:
    """Raise :class:`ModelError` if any value of ``arrays`` (a kernel's result) is not finite."""
    for a in arrays:
        if not np.all(np.isfinite(a)):
            raise ModelError(f"the arm model gave a non-finite {what}: the [arm] parameters "
                             f"(or the values given) are beyond what it can compute")


def warm_up() -> None:
    """Compile every entry point of the kernels with the types the model calls them with, so
    that numba's on-disk cache is complete (``make`` runs this after installing)."""
    from cdmtool.model.dynamics import ArmDynamics
    from cdmtool.model.parameters import N_CABLES, N_JOINTS, ArmParameters

    k = compiled()
    arm = ArmParameters()
    p = arm.kernel_arrays
    q = np.zeros(N_JOINTS)
    k.dh_frames_batch(np.zeros((1, N_JOINTS)), p, np.empty((1, N_JOINTS + 1, 4, 4)))
    k.cables_batch(np.zeros((1, N_JOINTS)), p, np.empty((1, N_CABLES)),
                   np.empty((1, N_CABLES, N_JOINTS)))
    k.end_point_jacobian(q, p, np.empty(3), np.empty((3, N_JOINTS)))
    weight, force = np.zeros(len(arm.link_masses)), np.zeros(3)
    k.potential(q, np.zeros(N_CABLES), p, weight, force, np.empty(N_CABLES), np.empty(N_JOINTS))
    ArmDynamics(arm).run(np.zeros((2, N_CABLES)))  # potential_hessian, mass_matrix, simulate


if __name__ == "__main__":
    warm_up()
