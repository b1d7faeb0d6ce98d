"""Safe writing (cdmtool.io.files): output paths checked before any work, groups of files
written all or none, SIGTERM cleaned up like Ctrl-C."""

import contextlib
import os
import re
import signal
from pathlib import Path

import pytest

from cdmtool import interrupts
from cdmtool.errors import FileError, InputError
from cdmtool.io.files import (
    StagingDir,
    atomic_group,
    check_output_dir,
    check_output_path,
    write_text,
)

CSV = (".csv", ".parquet")


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith(".part"))


@pytest.mark.parametrize("name,message", [
    ("", "needs a file name ending in .csv or .parquet (got no name)"),
    (".", "needs a file name"),
    (".csv", "has no name before its suffix"),
    ("sub/.CSV", "has no name before its suffix"),
    ("p.txt", "must end in .csv or .parquet"),
    ("p", "must end in .csv or .parquet"),
    ("p.csv/", "names a folder"),
])
def test_bad_names_are_input_errors(name, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match=re.escape(message)):
        check_output_path(name, CSV, "profile output")
    assert list(tmp_path.iterdir()) == []


def test_a_suffix_in_capitals_is_that_format(tmp_path):
    assert check_output_path(tmp_path / "p.CSV", CSV) == tmp_path / "p.CSV"


def test_a_folder_is_not_a_file(tmp_path):
    (tmp_path / "p.csv").mkdir()
    with pytest.raises(FileError, match="it is a folder"):
        check_output_path(tmp_path / "p.csv", CSV)


def test_a_parent_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileError, match="is not a folder"):
        check_output_path(tmp_path / "file" / "sub" / "p.csv", CSV)


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc")
def test_a_virtual_file_system_is_refused_before_any_work():
    with pytest.raises(FileError, match="no file can be created in /proc"):
        check_output_path("/proc/p.csv", CSV)
    with pytest.raises(FileError, match="/proc"):
        check_output_dir("/proc/out")


def test_the_check_leaves_nothing_behind(tmp_path):
    check_output_path(tmp_path / "new" / "deeper" / "p.csv", CSV)
    check_output_dir(tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_an_empty_output_folder_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="is empty"):
        check_output_dir("")


def test_a_group_is_written_all_or_none(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "a.json"
    write_text(a, "old a")
    write_text(b, "old b")
    with pytest.raises(RuntimeError), atomic_group() as group:
        write_text(a, "new a", group)
        write_text(b, "new b", group)
        raise RuntimeError("the figure failed")
    assert (a.read_text(), b.read_text()) == ("old a", "old b")
    assert leftovers(tmp_path) == []
    with atomic_group() as group:
        write_text(a, "new a", group)
        write_text(b, "new b", group)
    assert (a.read_text(), b.read_text()) == ("new a", "new b")
    assert leftovers(tmp_path) == []


def test_a_failed_group_removes_the_folders_it_made(tmp_path):
    (tmp_path / "kept").mkdir()
    with pytest.raises(KeyboardInterrupt), atomic_group() as group:
        write_text(tmp_path / "kept" / "new" / "deeper" / "p.csv", "half", group)
        write_text(tmp_path / "other" / "p.json", "half", group)
        raise KeyboardInterrupt
    assert [p.name for p in tmp_path.rglob("*")] == ["kept"]


def test_a_folder_in_the_way_of_one_file_keeps_the_others_old(tmp_path):
    """The defect: `-o dir/p.csv` with dir/p.json a folder replaced p.csv, then failed."""
    a = tmp_path / "p.csv"
    write_text(a, "old")
    with pytest.raises(FileError, match="p.json"), atomic_group() as group:
        write_text(a, "new", group)
        (tmp_path / "p.json").mkdir()  # appears while the group is written
        write_text(tmp_path / "p.json", "{}", group)
    assert a.read_text() == "old"
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_while_writing_removes_the_temporaries_and_names_itself(tmp_path,
                                                                               signum):
    """The handler only notes it; the group acts on the note before its renames."""
    target = tmp_path / "p.csv"
    target.write_text("old")
    with interrupts.noting(), pytest.raises(interrupts.Interrupted) as stopped, \
            atomic_group() as group:
        write_text(target, "half", group)
        os.kill(os.getpid(), signum)
        write_text(tmp_path / "q.csv", "half", group)   # not cut: noted, not raised
    assert str(stopped.value) == f"interrupted by {signal.Signals(signum).name}"
    assert [p.name for p in tmp_path.iterdir()] == ["p.csv"] and target.read_text() == "old"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored


def test_a_stop_signal_noted_before_a_write_stops_it_before_any_file(tmp_path):
    with interrupts.noting(), pytest.raises(interrupts.Interrupted):
        signal.raise_signal(signal.SIGTERM)
        write_text(tmp_path / "p.csv", "x")
    assert list(tmp_path.iterdir()) == []


def test_a_staging_folder_publishes_or_leaves_no_trace(tmp_path):
    staging = StagingDir(tmp_path / "new" / "out")
    (staging.path / "a.csv").write_text("a")
    (staging.path / "b.csv").write_text("b")
    staging.publish(["a.csv"])
    staging.discard()
    assert sorted(p.name for p in (tmp_path / "new" / "out").iterdir()) == ["a.csv"]
    nothing = StagingDir(tmp_path / "other" / "out")
    (nothing.path / "a.csv").write_text("a")
    nothing.discard()
    assert not (tmp_path / "other").exists()


@pytest.mark.parametrize("noting", [True, False], ids=["cdmtool's handlers", "Python's own"])
def test_held_holds_a_stop_signal_whichever_thread_receives_it(noting):
    """What the safe stop and the log's close rely on: Ctrl-C inside the block is acted on
    after it, even with other threads running (a mask would hold it for one only) — with the
    note-only handlers of cdmtool's process, and with Python's own (cdmtool as a library)."""
    import threading

    stop = threading.Event()
    others = [threading.Thread(target=stop.wait) for _ in range(3)]
    for t in others:
        t.start()
    finished = False
    try:
        with interrupts.noting() if noting else contextlib.nullcontext(), \
                pytest.raises(KeyboardInterrupt):
            with interrupts.held():
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(1000):    # bytecodes, between which a handler would run
                    interrupts.check()
                    os.sched_yield()
                finished = True
            interrupts.check()
    finally:
        stop.set()
        for t in others:
            t.join()
    assert finished
