"""Reading the profiles that `sim run` plays (cdmtool.io.profiles.read_profile): what the
writer writes reads back as the same profile, and every bad file is refused with one message
that names the column, cable or row."""

import dataclasses
import os
import re
import signal
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fresh import run_fresh
from cdmtool.config import Config
from cdmtool.errors import FileError, InputError
from cdmtool.io.profiles import _read_table, read_profile, write_profile
from cdmtool.model.parameters import motor_speed_limit
from cdmtool.planning.discrete import derive
from cdmtool.planning.profile import Profile

PROFILES = Path(__file__).parent / "files" / "profiles"
ARM = Config().arm


def test_a_planned_profile_and_its_sidecar_read_back():
    profile, sidecar = read_profile(PROFILES / "small.csv", ARM)
    assert (profile.n_samples, profile.n_cables) == (202, 3)
    assert profile.method == "convolution" and profile.cases == ("short",) * 3
    assert profile.rate_hz == 1000.0 and sidecar["planner"] == "convolution"
    np.testing.assert_allclose(profile.displacement, [0.05, -0.03, 0.02], atol=1e-12)


def test_a_file_without_a_sidecar_reads_with_an_empty_one(tmp_path):
    path = tmp_path / "tiny.csv"
    path.write_bytes((PROFILES / "tiny.csv").read_bytes())
    profile, sidecar = read_profile(path, ARM)
    assert sidecar == {} and profile.method == "file" and profile.cases == ("file",)
    assert profile.velocity[:, 0].tolist() == [0, 1, 1, 0, 0, 0]


velocities = st.lists(st.floats(-8.0, 8.0, allow_nan=False), min_size=1, max_size=40)


@settings(max_examples=30)
@given(st.lists(velocities, min_size=1, max_size=12).map(
    lambda vs: [v + [0.0] * (max(map(len, vs)) - len(v)) for v in vs]), st.booleans())
def test_what_the_writer_writes_reads_back_exactly(tmp_path_factory, columns, parquet):
    """Any profile at rest at both ends, up to 12 cables, CSV or Parquet: the same doubles."""
    rest = np.zeros((1, len(columns)))
    v = np.vstack([rest, np.array(columns).T, rest, rest, rest])  # at rest at both ends
    position, acceleration, jerk = derive(v, 1e-3)
    profile = Profile("convolution", 1e-3, position, v, acceleration, jerk, position[-1],
                      ("short",) * v.shape[1], sample_rate_hz=1000.0)
    path = tmp_path_factory.mktemp("p") / ("p.parquet" if parquet else "p.csv")
    write_profile(profile, path, {"planner": "convolution"})
    back, sidecar = read_profile(path, ARM)
    for q in ("position", "velocity", "acceleration", "jerk"):
        assert np.array_equal(getattr(back, q), getattr(profile, q)), q
    assert sidecar == {"planner": "convolution"}


@pytest.mark.parametrize("name, words", [
    ("missing_column.csv", "missing column cable01_jerk_mm_s3"),
    ("unknown_column.csv", "unknown column cable01_torque_nm"),
    ("thirteen_cables.csv", "cable 13; the arm has 12 cables"),
    ("nan.csv", "cable01_velocity_mm_s at row 3 must be a finite number (got nan)"),
    ("empty_value.csv", "cable01_acceleration_mm_s2 at row 3 must be a finite number"),
    ("text.csv", "column cable01_velocity_mm_s holds string, not numbers"),
    # the header is shown cut, not all its columns
    ("semicolons.csv", "not comma-separated (its header is one column, "
                       "time_s;cable01_position_mm;cable01_veloc…, with ';' in it)"),
    ("not_at_zero.csv", "time_s must start at 0 (got 0.001 s at row 1)"),
    ("rate_500hz.csv", ("sampled at 500 Hz (time_s steps by 0.002 s); the controller runs "
                        "at 1000 Hz")),
    ("not_uniform.csv", "time_s is not uniform at row 4 (got 0.0031 s, expected 0.003 s)"),
    ("too_fast.csv", "cable 01 at row 2 moves at 9 mm/s; the motor reaches 8.285 mm/s"),
    ("not_at_rest.csv", "cable 01 does not start at rest: cable01_velocity_mm_s is 1 at row 1"),
    ("not_running_sum.csv", ("cable01_position_mm at row 5 is not the running sum of the "
                             "velocity (off by 0.0005 mm")),
])
def test_a_bad_profile_is_refused_naming_what_is_wrong(name, words):
    with pytest.raises(InputError) as e:
        read_profile(PROFILES / name, ARM)
    assert words in str(e.value) and str(e.value).startswith(str(PROFILES / name))
    assert "\n" not in str(e.value)


def test_the_speed_limit_is_the_motors_no_load_speed():
    """500 rpm no-load at the output with a 1 mm lead is 8.33 mm/s; the modelled M2006
    (10 A against its friction) reaches 497 rpm: 8.29 mm/s. A faster motor allows more."""
    assert motor_speed_limit(ARM.motor) == pytest.approx(8.2854, abs=1e-4)
    assert motor_speed_limit(ARM.motor) * 60 == pytest.approx(500, rel=0.01)
    faster = dataclasses.replace(ARM, motor=dataclasses.replace(ARM.motor, lead=2.0))
    profile, _ = read_profile(PROFILES / "too_fast.csv", faster)
    assert profile.velocity.max() == 9


def test_a_profile_that_does_not_end_at_rest_is_refused(tmp_path):
    lines = (PROFILES / "tiny.csv").read_text().splitlines()[:-2]
    (tmp_path / "p.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="does not end at rest: cable01_acceleration_mm_s2 "
                                         "is -1000 at row 4"):
        read_profile(tmp_path / "p.csv", ARM)


def test_a_column_given_twice_is_refused_not_read_as_its_last_copy(tmp_path):
    lines = (PROFILES / "tiny.csv").read_text().splitlines()
    rows = [lines[0] + ",cable01_velocity_mm_s"] + [line + ",7" for line in lines[1:]]
    (tmp_path / "p.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(InputError, match="column cable01_velocity_mm_s appears more than once"):
        read_profile(tmp_path / "p.csv", ARM)


def test_an_acceleration_that_is_not_the_velocitys_is_refused(tmp_path):
    """The controller feeds the acceleration forward: a file whose acceleration column is
    zero ran with no feed-forward, and every sample in motion was a 'constant' phase."""
    lines = (PROFILES / "small.csv").read_text().splitlines()
    header = lines[0].split(",")
    zeroed = [i for i, name in enumerate(header) if name.endswith("_acceleration_mm_s2")]
    rows = [",".join("0" if i in zeroed else x for i, x in enumerate(line.split(",")))
            for line in lines[1:]]
    (tmp_path / "p.csv").write_text("\n".join([lines[0], *rows]) + "\n")
    with pytest.raises(InputError, match=r"cable01_acceleration_mm_s2 at row 2 is not the "
                                         r"velocity's difference \(got 0 mm/s², expected"):
        read_profile(tmp_path / "p.csv", ARM)


def test_an_acceleration_rounded_to_nine_digits_is_the_velocitys(tmp_path):
    profile, _ = read_profile(PROFILES / "small.csv", ARM)
    lines = (PROFILES / "small.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [",".join(f"{float(x):.9g}" if "acceleration" in header[i] else x
                     for i, x in enumerate(line.split(","))) for line in lines[1:]]
    (tmp_path / "p.csv").write_text("\n".join([lines[0], *rows]) + "\n")
    rounded, _ = read_profile(tmp_path / "p.csv", ARM)
    np.testing.assert_allclose(rounded.acceleration, profile.acceleration, rtol=1e-8)


def test_a_single_row_is_not_a_profile(tmp_path):
    lines = (PROFILES / "tiny.csv").read_text().splitlines()[:2]
    (tmp_path / "p.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="needs at least 2 rows"):
        read_profile(tmp_path / "p.csv", ARM)


def test_a_missing_or_unreadable_file_is_a_file_error(tmp_path):
    with pytest.raises(FileError) as e:
        read_profile(tmp_path / "nothing.csv", ARM)
    assert str(e.value) == f"cannot read {tmp_path / 'nothing.csv'}: No such file or directory"
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(FileError, match="it is a folder"):
        read_profile(tmp_path / "dir.csv", ARM)
    if os.geteuid() != 0:
        locked = tmp_path / "locked.csv"
        locked.write_bytes((PROFILES / "tiny.csv").read_bytes())
        locked.chmod(0)
        with pytest.raises(FileError):
            read_profile(locked, ARM)


def test_a_file_that_is_not_a_table_is_an_input_error(tmp_path):
    (tmp_path / "p.parquet").write_text("not parquet")
    with pytest.raises(InputError, match="p.parquet: not a profile|cannot read .*not a profile"):
        read_profile(tmp_path / "p.parquet", ARM)
    (tmp_path / "p.txt").write_text("x")
    with pytest.raises(InputError, match="must end in .csv or .parquet"):
        read_profile(tmp_path / "p.txt", ARM)


@pytest.mark.parametrize("text, words", [
    ("", "not a profile (Empty CSV file)"),
    ("time_s,cable01_position_mm\n0,0\n1,2,3\n", "Expected 2 columns, got 3"),
])
def test_a_csv_that_does_not_parse_is_an_input_error(tmp_path, text, words):
    (tmp_path / "p.csv").write_text(text)
    with pytest.raises(InputError, match=re.escape(words)):
        read_profile(tmp_path / "p.csv", ARM)


def test_a_binary_file_named_csv_is_a_short_printable_error(tmp_path):
    """Its bytes are not echoed to the terminal: what does not print shows as "?"."""
    (tmp_path / "p.csv").write_bytes(b"a,b\n" + bytes(range(256)) * 8)
    with pytest.raises(InputError, match="cannot read .*p.csv: not a profile") as e:
        read_profile(tmp_path / "p.csv", ARM)
    message = str(e.value)
    assert message.isprintable() and "\ufffd" not in message and len(message) < 200


def test_a_bad_sidecar_is_refused(tmp_path):
    (tmp_path / "p.csv").write_bytes((PROFILES / "tiny.csv").read_bytes())
    (tmp_path / "p.json").write_text("{not json")
    with pytest.raises(InputError, match=r"p.json: not JSON"):
        read_profile(tmp_path / "p.csv", ARM)
    (tmp_path / "p.json").write_text("[1]")
    with pytest.raises(InputError, match="must hold a JSON object"):
        read_profile(tmp_path / "p.csv", ARM)


def test_another_controller_rate_reads_its_own_files():
    with pytest.raises(InputError, match="sampled at 1000 Hz.*runs at 500 Hz"):
        read_profile(PROFILES / "tiny.csv", ARM, rate_hz=500.0)
    with pytest.raises(InputError, match="sampled at 500 Hz") as e:
        read_profile(PROFILES / "rate_500hz.csv", ARM)
    assert "running sum" not in str(e.value)  # the rate is named first, not its symptoms


def test_a_stop_signal_while_a_csv_is_read_is_noted_not_turned_into_a_bad_file(tmp_path):
    """A Ctrl-C that lands inside the CSV reader (a compiled read) is left to cdmtool's handler,
    which notes it: the file reads in full and the command acts on the signal at its next safe
    point. The file is a FIFO, so the signal comes while the reader provably waits for the rest
    of it: the first chunk is bigger than the pipe holds, so its write returns only once the
    reader has taken in part of it."""
    from cdmtool import interrupts
    from cdmtool.io.profiles import profile_frame

    profile, _ = read_profile(PROFILES / "small.csv", ARM)
    text = profile_frame(profile).to_csv(index=False).encode()
    text = text + b"\n".join(text.splitlines()[1:] * 400) + b"\n"   # rows well over 64 KiB
    fifo = tmp_path / "move.csv"
    os.mkfifo(fifo)
    half = len(text) // 2
    assert half > 2 * 65536

    def writer():
        with open(fifo, "wb") as pipe:
            pipe.write(text[:half])
            pipe.flush()
            os.kill(os.getpid(), signal.SIGINT)
            pipe.write(text[half:])

    with interrupts.noting() as note:
        thread = threading.Thread(target=writer)
        thread.start()
        try:
            columns = _read_table(fifo)
        finally:
            thread.join()
        assert note.signal_name == "SIGINT"
    assert len(next(iter(columns.values()))) == len(text.splitlines()) - 1


_NUMBER_TYPES = ["float64", "float32", "float16", "int8", "int16", "int32", "int64", "uint8",
                 "uint16", "uint32", "uint64"]


@given(st.sampled_from(_NUMBER_TYPES), st.lists(st.lists(
    st.one_of(st.none(), st.integers(0, 100)), max_size=40), max_size=4), st.data())
@settings(max_examples=200)
def test_a_column_reads_as_pyarrows_own_conversion(type_name, chunks, data):
    """The columns are read from pyarrow's buffers, not its to_numpy (which imports pandas):
    the same floats, null → NaN, for every number type, chunked and sliced."""
    import pyarrow as pa

    from cdmtool.io.profiles import _float_values

    arrow_type = getattr(pa, type_name)()
    parts = []
    for values in chunks:
        array = pa.array(values, type=pa.int64()).cast(arrow_type)
        parts.append(array.slice(data.draw(st.integers(0, len(values)))))
    column = pa.chunked_array(parts, type=arrow_type)
    expected = column.to_numpy(zero_copy_only=False).astype(np.float64)
    assert np.array_equal(_float_values(column), expected, equal_nan=True)
    nulls = pa.chunked_array([pa.nulls(len(v)) for v in chunks], type=pa.null())
    assert np.isnan(_float_values(nulls)).all() and len(_float_values(nulls)) == len(nulls)


def _read_both_in_a_process(tmp_path, setup: str, check: str, after: str = "") -> None:
    """A fresh Python that runs ``setup``, reads a CSV and a Parquet profile, running
    ``check`` after each read and ``after`` at the end (lines of code); it must exit 0."""

    profile, sidecar = read_profile(PROFILES / "small.csv", ARM)
    parquet, _ = write_profile(profile, tmp_path / "small.parquet", sidecar)
    code = (setup + "from cdmtool.config import Config\n"
            "from cdmtool.io.profiles import read_profile\n"
            "arm = Config().arm\n"
            f"for path in ({str(PROFILES / 'small.csv')!r}, {str(parquet)!r}):\n"
            "    read_profile(path, arm)\n"
            f"    {check}\n" + after)
    run_fresh(code)


def test_reading_a_profile_loads_no_pandas(tmp_path):
    """pandas costs a command that plays a profile half a second of its start (stream's first
    tick among them): reading one, CSV or Parquet, does not import it."""
    _read_both_in_a_process(tmp_path, "import sys\n", "pass",
                            "assert 'pandas' not in sys.modules, 'pandas was imported'\n")


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_reading_a_profile_starts_no_thread(tmp_path):
    """pyarrow's thread pools, once a read has used them through a Python file, aborted 1–2 %
    of the processes at their exit (SIGABRT, "terminate called without an active exception")
    after all was done: a profile, CSV or Parquet, is read on the caller's thread alone."""
    _read_both_in_a_process(
        tmp_path, "import os\nimport pyarrow.csv, pyarrow.parquet\n"
        "threads = lambda: len(os.listdir('/proc/self/task'))\nbefore = threads()\n",
        "assert threads() == before, (path, before, threads())")
