"""Code run in a fresh interpreter: what a process imports, or sets once a process, is seen
only there."""

from __future__ import annotations

import subprocess
import sys


def run_fresh(code: str, timeout: float = 300.0) -> str:
    """Run ``code`` with ``python -c`` in a fresh interpreter; its standard output. The test
    fails with the code's standard error when it exits non-zero."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout
