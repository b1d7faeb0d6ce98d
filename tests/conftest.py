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


@pytest.fixture
def ctrl_c_as_the_log_opens(monkeypatch):
    """A real SIGINT (Ctrl-C) just after the run log's file and its writer process exist, while
    the run is still opening it."""
    from cdmtool.runlog.writer import RunLogWriter

    original = RunLogWriter.open

    def open_then_interrupted(self):
        opened = original(self)
        signal.raise_signal(signal.SIGINT)
        return opened

    monkeypatch.setattr(RunLogWriter, "open", open_then_interrupted)
