"""No command replaces a file that is already there unless told to (--force): run logs,
captures, reports and profiles are the record of a run. Without --force an existing output is
exit 5 naming it, checked before any work, and every file stays as it was; with --force the
command writes as usual."""

from pathlib import Path

import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli

ROOT = Path(__file__).resolve().parents[1]
STREAM_LOG = ROOT / "logs" / "example-stream.mcap"
CAPTURE = Path(__file__).parent / "files" / "can" / "run.log"
OLD = "an earlier file\n"


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _trajectory(path: Path, dz: float) -> Path:
    rows = ["time_s,x_mm,y_mm,z_mm"] + [f"{i * 0.01:.2f},400,0,{-dz if i > 50 else 0.0}"
                                        for i in range(101)]
    path.write_text("\n".join(rows) + "\n")
    return path


def _stiffness_args(tmp: Path) -> list:
    return ["analyze", "stiffness", "--reference", _trajectory(tmp / "ref.csv", 0.0),
            "--loaded", _trajectory(tmp / "loaded.csv", 10.0), "--force-n", "1"]


#: (the command, given a temporary folder, the existing file it must not replace)
CASES = {
    "plan move -o": (lambda t: ["plan", "move", "-d", "1", "-o", t / "p.csv"], "p.json"),
    "plan move --plot": (lambda t: ["plan", "move", "-d", "1", "--plot", t / "f.png"],
                         "f.png"),
    "log import -o": (lambda t: ["log", "import", CAPTURE, "-o", t / "run.mcap"], "run.mcap"),
    "log export --candump": (lambda t: ["log", "export", STREAM_LOG, "--candump",
                                        t / "run.log"], "run.log"),
    "log export -o": (lambda t: ["log", "export", STREAM_LOG, "-o", t], "tick.csv"),
    "analyze velocity -o": (lambda t: ["analyze", "velocity", STREAM_LOG, "-o", t],
                            "velocity.json"),
    "analyze stiffness -o": (lambda t: [*_stiffness_args(t), "-o", t], "fig11.png"),
    "analyze report -o": (lambda t: ["analyze", "report", STREAM_LOG, "-j", "1", "-o", t],
                          "report.html"),
    "sim stiffness-map -o": (lambda t: ["sim", "stiffness-map", "--pose", *[0] * 8,
                                        "--pretensions-n", 20, "--stiffening", 1, "-o", t],
                             "stiffness-map.png"),
    "sim stiffness-map --profile": (lambda t: ["sim", "stiffness-map", "--stiffening", 1,
                                               "--target-n-m", 55, "--profile", t / "s.csv"],
                                    "s.json"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_an_existing_output_is_refused_and_kept_unless_forced(case, tmp_path):
    args, existing = CASES[case]
    target = tmp_path / existing
    target.write_text(OLD)
    command = args(tmp_path)   # (which may write its own inputs first)
    before = sorted(p.name for p in tmp_path.iterdir())
    r = run(*command)
    assert r.exit_code == 5, r.output
    assert r.stderr.strip().splitlines()[-1] == (
        f"error: {target} already exists; give --force to replace it, or choose another name")
    assert target.read_text() == OLD
    assert sorted(p.name for p in tmp_path.iterdir()) == before   # nothing else written
    r = run(*command, "--force")
    assert r.exit_code in (0, 1), r.output    # 1: analyze's own verdict on the bands, if any
    assert target.read_bytes() != OLD.encode()


#: the commands whose outputs are optional, without any of them
NO_OUTPUT = {
    "plan move": ["plan", "move", "-d", "1"],
    "analyze velocity": ["analyze", "velocity", STREAM_LOG],
    "analyze calibrate": ["analyze", "calibrate", STREAM_LOG],
    "sim stiffness-map": ["sim", "stiffness-map", "--pose", *[0] * 8, "--pretensions-n", 20,
                          "--stiffening", 1],
    "sim stiffness-map --target-n-m": ["sim", "stiffness-map", "--stiffening", 1,
                                       "--target-n-m", 55],
}


@pytest.mark.parametrize("case", list(NO_OUTPUT))
def test_force_without_an_output_is_refused(case, tmp_path, monkeypatch):
    """--force with nothing to write does not apply: exit 3, before any work."""
    monkeypatch.chdir(tmp_path)
    r = run(*NO_OUTPUT[case], "--force")
    assert r.exit_code == 3, r.output
    assert r.stderr.strip().splitlines()[-1] == (
        "error: --force applies only with an output to replace (the options that write "
        "files: -o, --plot…); none is given")
    assert list(tmp_path.iterdir()) == []
