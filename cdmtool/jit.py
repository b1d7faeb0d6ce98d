"""Running the kernels: interpreted, or compiled by numba — the one place that loads numba.

The kernels of cdmtool (the arm model's, :mod:`cdmtool.model.kernels`; the controller's; the
planner's; the codecs'; the closed loop's chunk of ticks) are written once, as plain Python
over scalars and arrays in the subset numba compiles. :func:`compiled_module` compiles a
module's kernels (or loads them from numba's on-disk cache); :func:`interpreted_module` gives
the same functions run by the interpreter, with no start-up cost.

Where code may take either (the arm model's single poses and equilibria,
:func:`cdmtool.model.engine.kernels`), the process's **mode** says which, explicitly:
``"interpreted"`` unless a block runs in :func:`using` ``("compiled")`` or a function is
decorated :func:`compiled_mode` — never whatever the process happened to load before.

numba keys a cached kernel on its own file only, so a kernel that calls another file's would
keep that file's old code: the files it calls are stamped beside its cache and a changed stamp
drops the cache (:func:`_drop_stale_cache`).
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

#: the modes: which kernels the code that may take either runs
MODES = ("interpreted", "compiled")
_mode = "interpreted"
_compiled: dict[str, types.SimpleNamespace] = {}
_interpreted: dict[str, types.SimpleNamespace] = {}


def _kernel_module_names(module: types.ModuleType) -> list[str]:
    """The kernels of a module: those its ``KERNELS`` tuple names, else all its functions."""
    names = getattr(module, "KERNELS", None)
    if names is not None:
        return list(names)
    return [name for name, f in vars(module).items()
            if isinstance(f, types.FunctionType) and f.__module__ == module.__name__]


def _is_kernel_module(name: str) -> bool:
    module = sys.modules.get(name)
    return module is not None and (hasattr(module, "KERNELS") or name.endswith(".kernels"))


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


#: what numba's first compile imports only to learn whether ``np.correlate`` may call BLAS
_BLAS_PROBE = "scipy.linalg.cython_blas"


@functools.cache
def _numba() -> types.ModuleType:
    """numba, loaded once a process, its NumPy implementations without scipy.linalg.

    numba's first compile (or cache load) imports its NumPy implementations, and one of them
    imports scipy.linalg (0.1–0.15 s, a sixth of numba's start-up) to learn whether the inner
    products of ``np.correlate`` and ``np.convolve`` may call BLAS. No kernel of cdmtool calls
    BLAS: that module is imported while the import of scipy's BLAS fails (a ``None`` in
    :data:`sys.modules`, the import system's documented way), so those two use numba's own
    loop. Every other BLAS user (``np.dot`` of matrices, ``np.linalg``) imports it itself when
    compiled, and the block is gone by then. When scipy.linalg is loaded already, nothing is
    held back. (The block is process-wide while that module is imported: another thread's
    import of scipy.linalg then would fail. No thread of cdmtool's imports scipy.)"""
    import numba

    if _BLAS_PROBE not in sys.modules:
        sys.modules[_BLAS_PROBE] = None   # type: ignore[assignment]
        try:
            from numba.np import arraymath  # noqa: F401
        finally:
            if sys.modules.get(_BLAS_PROBE, 0) is None:
                del sys.modules[_BLAS_PROBE]
    return numba


def compiled_module(module: types.ModuleType) -> types.SimpleNamespace:
    """The kernels of ``module`` (``module.KERNELS``, or all the functions of a ``kernels``
    module) compiled by numba, once a process: cached next to the module, each kernel
    re-bound to a namespace in which its callees of other kernel modules are their compiled
    versions, so that nopython code calls nopython code (the code objects, and so numba's
    cache entries, are the source's own). numba's error model is the module's
    ``ERROR_MODEL`` ("numpy": no check of the divisors), else "python". Loads numba on first
    use."""
    found = _compiled.get(module.__name__)
    if found is not None:
        return found
    numba = _numba()

    _drop_stale_cache(module)
    namespace: dict[str, Any] = dict(vars(module))
    for key, f in vars(module).items():
        if isinstance(f, types.FunctionType) and f.__module__ != module.__name__ and \
                _is_kernel_module(f.__module__):
            namespace[key] = getattr(compiled_module(sys.modules[f.__module__]), f.__name__)
    names = _kernel_module_names(module)
    # numba's error model: "python" (a zero divisor raises) unless the module says "numpy"
    error_model = getattr(module, "ERROR_MODEL", "python")
    for name in names:
        f = getattr(module, name)
        clone = types.FunctionType(f.__code__, namespace, name, f.__defaults__, f.__closure__)
        clone.__qualname__, clone.__doc__ = f.__qualname__, f.__doc__
        namespace[name] = numba.njit(cache=True, nogil=True, error_model=error_model)(clone)
    found = types.SimpleNamespace(**{name: namespace[name] for name in names})
    _compiled[module.__name__] = found
    return found


def _quiet(f: Any) -> Any:
    """``f`` with numpy's floating-point warnings off: an overflow in the interpreted kernels
    shows as a non-finite result (:func:`check_finite_result`), as in the compiled ones."""
    @functools.wraps(f)
    def call(*args: Any) -> Any:
        with np.errstate(all="ignore"):
            return f(*args)
    return call


def interpreted_module(module: types.ModuleType) -> types.SimpleNamespace:
    """The kernels of ``module`` (as :func:`compiled_module` names them) run by the
    interpreter, numpy's floating-point warnings off (an overflow shows as a non-finite
    result, as in the compiled kernels)."""
    found = _interpreted.get(module.__name__)
    if found is None:
        found = types.SimpleNamespace(**{name: _quiet(getattr(module, name))
                                         for name in _kernel_module_names(module)})
        _interpreted[module.__name__] = found
    return found


def of_mode(module: types.ModuleType) -> types.SimpleNamespace:
    """The kernels of ``module`` in the process's mode (:func:`mode`): compiled, or
    interpreted."""
    return compiled_module(module) if _mode == "compiled" else interpreted_module(module)


def mode() -> str:
    """The process's mode: which kernels :func:`kernels` answers (one of :data:`MODES`)."""
    return _mode


def use(new_mode: str) -> None:
    """Set the process's mode (:data:`MODES`)."""
    global _mode
    if new_mode not in MODES:
        raise ValueError(f"engine mode must be one of {', '.join(MODES)}, not {new_mode!r}")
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
