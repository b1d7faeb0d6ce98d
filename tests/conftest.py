import os
import signal

import matplotlib
import pytest
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

# Property tests run on a shared, noisy machine: no deadlines; examples are seeded per test.
settings.register_profile("cdmtool", deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "cdmtool"))


@pytest.fixture(params=["noted", "raised"])
def ctrl_c_as_the_log_opens(request, monkeypatch):
    """A real SIGINT (Ctrl-C) just after the run log's file and its writer process exist, while
    the run is still opening it: noted by cdmtool's handlers (its process), or raised by
    Python's own (cdmtool as a library). The stop reason the log must end with. A noted one
    stays noted (the process is stopping): a test that reads the log after the run clears it
    (``interrupts.NOTE.clear()``), or the reading's first safe point stops too."""
    from cdmtool import interrupts
    from cdmtool.runlog.writer import RunLogWriter

    original = RunLogWriter.open

    def open_then_interrupted(self):
        opened = original(self)
        signal.raise_signal(signal.SIGINT)
        return opened

    monkeypatch.setattr(RunLogWriter, "open", open_then_interrupted)
    if request.param == "raised":
        yield "error: KeyboardInterrupt"
        return
    with interrupts.noting():
        yield "interrupted by SIGINT"


def pytest_configure(config):
    # slow tests run in the suite like the others (``-m "not slow"`` leaves them out)
    config.addinivalue_line("markers", "slow: takes more than 30 s (runs in the suite)")
    config.addinivalue_line("markers", "sweep: the stop-signal sweep across real runs "
                                       "(tests/test_signal_sweep.py, about 1.5 min)")
