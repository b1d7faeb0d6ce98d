"""Which implementation of :mod:`cdmtool.model.kernels` runs: interpreted or compiled.

The kernels are written once, as plain Python over scalars and arrays. Run by the interpreter
they cost no start-up at all and are fast enough for single-shot work (a pose's frames in
~0.1 ms, a static equilibrium in ~0.1 s); compiled by numba the same code runs ~100× faster,
which the 1 kHz dynamics (≤ 20 µs a step) and long batches need, but loading numba and its
cache costs ~0.7 s a process (and compiling, on a fresh checkout, several seconds: ``make``
warms the cache after installing, see :func:`warm_up`).

:func:`kernels` answers the implementation of the process's mode, which is explicit:
``"interpreted"`` unless set, ``"compiled"`` within :func:`using` (or after :func:`use`) —
never whatever the process happened to load before. The work that steps the dynamics or
solves dozens of equilibria runs in :func:`compiled_mode` (``sim run``, ``stream``, the
calibrations and experiments); a single pose or equilibrium stays interpreted.
:func:`compiled` compiles (or loads from the on-disk cache) on first use. Both give the same
numbers to rounding (tests/test_model_engine.py). :func:`check_finite_result` turns a
non-finite kernel result (e.g. from extreme parameters) into a :class:`ModelError`.

:func:`compiled_module` compiles the kernels of the layers above the same way (the
controller's, :mod:`cdmtool.control.kernels`; the unwrapper's; the plant's readings; the
simulation's chunk of ticks, :mod:`cdmtool.runtime.loop`), each calling the compiled kernels it
imports. numba keys a cached kernel on its own file only, so a kernel that calls another file's
would keep that file's old code: the files it calls are stamped beside its cache and a changed
stamp drops the cache.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import types
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from cdmtool.errors import ModelError
from cdmtool.model import kernels as _source

_compiled: types.SimpleNamespace | None = None
_interpreted: types.SimpleNamespace | None = None
#: what :func:`kernels` answers: the interpreted or the compiled kernels
MODES = ("interpreted", "compiled")
_mode = "interpreted"
_modules: dict[str, types.SimpleNamespace] = {}


def _kernel_names() -> list[str]:
    return [name for name, f in vars(_source).items()
            if isinstance(f, types.FunctionType) and f.__module__ == _source.__name__]


def compiled() -> types.SimpleNamespace:
    """The kernels compiled by numba (cached next to kernels.py); loads numba on first use."""
    global _compiled
    if _compiled is None:
        import numba

        # each kernel re-bound to a namespace in which its callees are the compiled ones, so
        # that nopython code calls nopython code; the code objects (and so numba's cache
        # entries, keyed on kernels.py) are the source's own
        namespace: dict[str, Any] = dict(vars(_source))
        names = _kernel_names()
        for name in names:
            f = getattr(_source, name)
            clone = types.FunctionType(f.__code__, namespace, name, f.__defaults__, f.__closure__)
            clone.__qualname__, clone.__doc__ = f.__qualname__, f.__doc__
            namespace[name] = numba.njit(cache=True, nogil=True)(clone)
        _compiled = types.SimpleNamespace(**{name: namespace[name] for name in names})
    return _compiled


def _kernel_module_names(module: types.ModuleType) -> list[str]:
    """The kernels of a module: those its ``KERNELS`` tuple names, else all its functions."""
    names = getattr(module, "KERNELS", None)
    if names is not None:
        return list(names)
    return [name for name, f in vars(module).items()
            if isinstance(f, types.FunctionType) and f.__module__ == module.__name__]


def _is_kernel_module(name: str) -> bool:
    module = sys.modules.get(name)
    return module is not None and (name == _source.__name__ or
                                   (hasattr(module, "KERNELS") or name.endswith(".kernels")))


def _source_files(module: types.ModuleType, seen: dict[str, types.ModuleType]) -> None:
    """Every kernel module ``module``'s kernels call, transitively, into ``seen``."""
    for f in vars(module).values():
        if isinstance(f, types.FunctionType) and f.__module__ != module.__name__ and \
                f.__module__ not in seen and _is_kernel_module(f.__module__):
            seen[f.__module__] = sys.modules[f.__module__]
            _source_files(sys.modules[f.__module__], seen)


def _drop_stale_cache(module: types.ModuleType) -> None:
    """numba keys a cached kernel on its own file only: one that calls the kernels of other
    files keeps their old code when they change. So the files a module's kernels call are
    stamped beside its cache, and its cache entries are dropped when a stamp differs."""
    deps: dict[str, types.ModuleType] = {}
    _source_files(module, deps)
    if not deps:
        return
    path = Path(module.__file__)
    cache = path.parent / "__pycache__"
    stamp = "\n".join(f"{m.__name__} {os.stat(m.__file__).st_mtime_ns} "
                      f"{os.stat(m.__file__).st_size}" for m in sorted(deps.values(),
                                                                      key=lambda m: m.__name__))
    stamp_file = cache / f"{path.stem}.kernel-deps"
    try:
        if stamp_file.read_text() == stamp:
            return
    except OSError:
        pass
    for entry in cache.glob(f"{path.stem}.*.nb[ic]"):
        with contextlib.suppress(OSError):
            entry.unlink()
    with contextlib.suppress(OSError):
        cache.mkdir(exist_ok=True)
        stamp_file.write_text(stamp)


def compiled_module(module: types.ModuleType) -> types.SimpleNamespace:
    """The kernels of another module (``module.KERNELS``, or all the functions of a
    ``kernels`` module) compiled by numba as :func:`compiled` compiles the arm model's: cached
    next to the module, each kernel calling the compiled kernels of the modules it calls
    (the model's, or another module's compiled here). Loads numba on first use."""
    if module.__name__ == _source.__name__:
        return compiled()
    found = _modules.get(module.__name__)
    if found is not None:
        return found
    import numba

    _drop_stale_cache(module)
    namespace: dict[str, Any] = dict(vars(module))
    for key, f in vars(module).items():
        if isinstance(f, types.FunctionType) and f.__module__ != module.__name__ and \
                _is_kernel_module(f.__module__):
            namespace[key] = getattr(compiled_module(sys.modules[f.__module__]), f.__name__)
    names = _kernel_module_names(module)
    for name in names:
        f = getattr(module, name)
        clone = types.FunctionType(f.__code__, namespace, name, f.__defaults__, f.__closure__)
        clone.__qualname__, clone.__doc__ = f.__qualname__, f.__doc__
        namespace[name] = numba.njit(cache=True, nogil=True)(clone)
    found = types.SimpleNamespace(**{name: namespace[name] for name in names})
    _modules[module.__name__] = found
    return found


def _quiet(f: Any) -> Any:
    """``f`` with numpy's floating-point warnings off: an overflow in the interpreted kernels
    shows as a non-finite result (:func:`check_finite_result`), as in the compiled ones."""
    @functools.wraps(f)
    def call(*args: Any) -> Any:
        with np.errstate(all="ignore"):
            return f(*args)
    return call


def interpreted() -> types.SimpleNamespace:
    """The kernels run by the interpreter (no numba)."""
    global _interpreted
    if _interpreted is None:
        _interpreted = types.SimpleNamespace(**{name: _quiet(getattr(_source, name))
                                                for name in _kernel_names()})
    return _interpreted


def mode() -> str:
    """The process's mode: which kernels :func:`kernels` answers (one of :data:`MODES`)."""
    return _mode


def use(new_mode: str) -> None:
    """Set the process's mode (:data:`MODES`; "compiled" loads numba now)."""
    global _mode
    if new_mode not in MODES:
        raise ValueError(f"engine mode must be one of {', '.join(MODES)}, not {new_mode!r}")
    if new_mode == "compiled":
        compiled()
    _mode = new_mode


@contextlib.contextmanager
def using(new_mode: str) -> Iterator[None]:
    """The process's mode set to ``new_mode`` for the block, then back to what it was."""
    before = _mode
    use(new_mode)
    try:
        yield
    finally:
        use(before)


def compiled_mode(f: Callable[..., Any]) -> Callable[..., Any]:
    """``f`` run in the compiled mode (:func:`using`): work worth loading numba for."""
    @functools.wraps(f)
    def call(*args: Any, **kwargs: Any) -> Any:
        with using("compiled"):
            return f(*args, **kwargs)
    return call


def kernels() -> Any:
    """The kernels of the process's mode (:func:`mode`): interpreted, or compiled."""
    return compiled() if _mode == "compiled" else interpreted()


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
