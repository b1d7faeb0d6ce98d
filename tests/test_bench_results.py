"""bench/RESULTS.md is written by the bench scripts: each replaces its own section only."""

import datetime
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import timing  # noqa: E402

WHEN = datetime.datetime(2026, 12, 20, 16, 0)


def _section(name, output):
    return timing.section(name, output, ["--quick"], WHEN, "2 cores")


def test_a_section_holds_the_run_the_machine_and_what_the_script_printed():
    text = _section("bench_model", "step 9.0 µs\n")
    assert text.startswith("<!-- begin bench_model -->\n") and \
        text.endswith("<!-- end bench_model -->\n")
    assert "`bench/bench_model.py --quick`, 2026-12-20 16:00 UTC (2 cores)" in text
    assert "```\nstep 9.0 µs\n```" in text


def test_replacing_a_section_keeps_the_others_and_the_text_around_them():
    doc = timing.replace_section("", "bench_sim", _section("bench_sim", "old sim"))
    assert doc.startswith(timing.PREAMBLE)
    doc = timing.replace_section(doc, "bench_model", _section("bench_model", "model"))
    doc = timing.replace_section(doc, "bench_startup", _section("bench_startup", "startup"))
    assert doc.index("bench_model") < doc.index("bench_sim") < doc.index("bench_startup")
    doc += "\na note after the sections\n"
    new = timing.replace_section(doc, "bench_sim", _section("bench_sim", "new sim"))
    assert "old sim" not in new and new.count("new sim") == 1
    assert new.replace("new sim", "old sim") == doc
    assert timing.replace_section(new, "bench_sim", _section("bench_sim", "new sim")) == new


def test_record_results_writes_what_main_printed_and_nothing_when_it_fails(tmp_path,
                                                                          monkeypatch, capsys):
    monkeypatch.setattr(timing, "RESULTS", tmp_path / "RESULTS.md")
    monkeypatch.setattr(sys, "argv", ["bench_x.py", "--quick"])

    def main():
        print("figure 1.5 ms")

    assert timing.record_results(main) is None
    assert "figure 1.5 ms" in capsys.readouterr().out     # still printed
    text = (tmp_path / "RESULTS.md").read_text()
    assert "<!-- begin test_bench_results -->" in text and "figure 1.5 ms" in text
    assert "--quick" in text and "cores" in text

    def failing():
        print("half a table")
        return 1

    assert timing.record_results(failing) == 1
    assert "half a table" not in (tmp_path / "RESULTS.md").read_text()

    def raising():
        print("half a table")
        raise RuntimeError("bench broke")

    with pytest.raises(RuntimeError):
        timing.record_results(raising)
    assert "half a table" not in (tmp_path / "RESULTS.md").read_text()


def test_the_commit_is_dirty_only_when_code_differs_not_the_results(tmp_path, monkeypatch):
    import subprocess

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    (tmp_path / "bench").mkdir()
    results = tmp_path / "bench" / "RESULTS.md"
    results.write_text("figures\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    monkeypatch.setattr(timing, "RESULTS", results)
    clean = timing._revision()
    assert clean.startswith(", commit ") and not clean.endswith("-dirty")
    results.write_text("figures of an earlier bench of this sitting\n")
    assert timing._revision() == clean
    (tmp_path / "code.py").write_text("x = 2\n")
    assert timing._revision() == clean + "-dirty"
