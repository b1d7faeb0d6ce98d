"""Keeping freed memory in the process (glibc's thresholds) and arrays faulted in before a loop."""

from __future__ import annotations

import ctypes
import platform

import numpy as np
import pytest

from fresh import run_fresh
from cdmtool.runtime import memory


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="glibc's mallopt")
def test_glibc_takes_the_thresholds_without_a_subprocess():
    """In a fresh process (the setting is once a process): glibc's allocator takes both
    thresholds, and no subprocess is run for it (ctypes.util.find_library runs ldconfig)."""
    code = ("import subprocess\n"
            "def refuse(*a, **k): raise AssertionError('a subprocess was started')\n"
            "subprocess.Popen.__init__ = refuse\n"
            "from cdmtool.runtime.memory import keep_freed_memory\n"
            "print(keep_freed_memory())\n")
    out = run_fresh(code)
    assert out.strip() == "True"


class _NoMallopt:
    def __init__(self, name):
        pass


def _no_process_symbols(name):   # Windows: CDLL(None) is refused
    raise TypeError("expected str, bytes or os.PathLike object, not NoneType")


@pytest.mark.parametrize("cdll", [_NoMallopt, _no_process_symbols])
def test_an_allocator_without_mallopt_is_left_as_it_is(monkeypatch, cdll):
    monkeypatch.setattr(ctypes, "CDLL", cdll)
    assert memory.keep_freed_memory.__wrapped__() is False


def test_touched_zeros_are_zeros_of_the_shape_and_type():
    array = memory.touched_zeros((3, 4), np.int64)
    assert array.shape == (3, 4) and array.dtype == np.int64 and not array.any()
