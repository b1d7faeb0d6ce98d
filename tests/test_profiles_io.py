"""Profile files (cdmtool.io.profiles): plain CSV and Parquet with the same columns, values
that read back as the same doubles, and no temporary left by SIGTERM mid-write."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
from hypothesis import given, strategies as st
from hypothesis.extra.numpy import arrays

from cdmtool.io.profiles import profile_columns, write_profile
from cdmtool.planning.profile import Profile

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


def profile_of(values: np.ndarray) -> Profile:
    """A profile whose four quantities hold ``values`` (n_samples, n_cables)."""
    return Profile("convolution", 1e-3, values, values[::-1].copy(), -values, values * 0.5,
                   values[-1], ("long",) * values.shape[1])


@given(arrays(np.float64, st.tuples(st.integers(1, 30), st.integers(1, 3)), elements=finite))
def test_csv_reads_back_as_the_same_doubles(tmp_path_factory, values):
    """pandas.read_csv with no options gives every double back exactly (%.15g did not)."""
    path = tmp_path_factory.mktemp("p") / "p.csv"
    profile = profile_of(values)
    write_profile(profile, path, {})
    frame = pd.read_csv(path)
    expected = profile_columns(profile)
    assert list(frame.columns) == list(expected)
    for name, column in expected.items():
        assert np.array_equal(frame[name].to_numpy(dtype=float), column), name


def test_the_header_is_plain_and_the_columns_documented(tmp_path):
    path = tmp_path / "p.csv"
    write_profile(profile_of(np.array([[0.0, 0.0], [0.1, -2.5]])), path, {"planner": "x"})
    header, first, second = path.read_text().splitlines()
    assert header == ",".join(["time_s"] + [
        f"cable{c:02d}_{q}" for c in (1, 2)
        for q in ("position_mm", "velocity_mm_s", "acceleration_mm_s2", "jerk_mm_s3")])
    assert second.split(",")[:3] == ["0.001", "0.1", "0"]
    assert json.loads((tmp_path / "p.json").read_text()) == {"planner": "x"}


def test_parquet_holds_the_same_columns(tmp_path):
    values = np.random.default_rng(3).normal(size=(50, 3))
    profile = profile_of(values)
    write_profile(profile, tmp_path / "p.parquet", {})
    frame = pd.read_parquet(tmp_path / "p.parquet")
    expected = profile_columns(profile)
    assert list(frame.columns) == list(expected)
    assert all(np.array_equal(frame[k].to_numpy(), v) for k, v in expected.items())
    assert (tmp_path / "p.json").exists()


def test_a_suffix_in_capitals_writes_that_format_and_a_json_sidecar(tmp_path):
    write_profile(profile_of(np.ones((3, 1))), tmp_path / "p.CSV", {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.CSV", "p.json"]
    assert len(pd.read_csv(tmp_path / "p.CSV")) == 3


def test_sigterm_during_a_big_write_leaves_no_part_file(tmp_path):
    """A real process killed mid-write: exit 130, no .part file, no half profile (the defect
    left a 360 MB .part file)."""
    out = tmp_path / "p.csv"
    # 12 cables at 0.02 mm/s over 25 mm: 1250 s, 1.25 million rows of 49 columns (~700 MB)
    command = [sys.executable, "-m", "cdmtool", "plan", "move", "-d", ",".join(["25"] * 12),
               "--vmax", "0.02", "-o", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
    deadline = time.monotonic() + 120
    part = None
    while time.monotonic() < deadline and process.poll() is None:
        # the profile's own part file (.p.csv.XXXX.part), not the writability probe's, which
        # comes and goes at once (seen: gone between the listing and its stat)
        part = next((p for p in tmp_path.iterdir()
                     if p.name.startswith(f".{out.name}.") and p.name.endswith(".part")), None)
        if part is not None and part.stat().st_size > 1_000_000:
            break
        time.sleep(0.01)
    assert part is not None and process.poll() is None, "the write ended before the signal"
    os.kill(process.pid, signal.SIGTERM)
    stderr = process.communicate(timeout=60)[1]
    assert process.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "error: interrupted by SIGTERM"
    assert list(tmp_path.iterdir()) == []
