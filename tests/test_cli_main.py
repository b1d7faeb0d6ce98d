"""The `cdmtool` group: version, help, config, error formatting, `python -m cdmtool`."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

import cdmtool
from cdmtool.cli.main import cli
from cdmtool.config import Config, build

FILES = Path(__file__).parent / "files" / "config"


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def test_version_and_help():
    r = run("--version")
    assert r.exit_code == 0 and cdmtool.__version__ in r.stdout
    r = run("--help")
    assert r.exit_code == 0
    assert "plan" in r.stdout and "config" in r.stdout and "Exit codes" in r.stdout


def test_python_dash_m_runs_the_same_cli():
    out = subprocess.run([sys.executable, "-m", "cdmtool", "--version"], capture_output=True,
                         text=True, check=True)
    assert cdmtool.__version__ in out.stdout



@pytest.mark.parametrize("how", [["-m", "cdmtool"], ["-c", "from cdmtool.cli import entry; entry()"]])
def test_a_ctrl_c_while_the_cli_imports_is_exit_130_before_any_command(tmp_path, how):
    """The handlers are in from the process's first statement: a SIGINT while the CLI's
    modules import (here: as cdmtool.cli.main starts importing) is noted, and the process
    ends with 130 before the command begins — no traceback, never death by the signal."""
    target = tmp_path / "p.csv"
    out = _with_site(tmp_path, "import importlib.abc, os, signal, sys\n"
                     "class Interrupt(importlib.abc.MetaPathFinder):\n"
                     "    def find_spec(self, name, path=None, target=None):\n"
                     "        if name == 'cdmtool.cli.main':\n"
                     "            sys.meta_path.remove(self)\n"
                     "            os.kill(os.getpid(), signal.SIGINT)\n"
                     "        return None\n"
                     "sys.meta_path.insert(0, Interrupt())\n",
                     *how, "plan", "move", "-d", "1", "-o", str(target))
    assert out.returncode == 130, out.stderr
    assert out.stderr.strip().splitlines()[-1] == "error: interrupted by SIGINT"
    assert "Traceback" not in out.stderr and not target.exists()


def _with_site(tmp_path, sitecustomize: str, *args: str) -> subprocess.CompletedProcess:
    """``python ARGS…`` with ``sitecustomize`` run first (in the tests' folder)."""
    import os

    (tmp_path / "sitecustomize.py").write_text(sitecustomize)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env)


def test_a_ctrl_c_inside_generated_code_is_noted_and_acted_on_at_the_next_safe_point(tmp_path):
    """A Ctrl-C that lands while Python runs generated code (exec of a string: a lazy import's
    dataclasses, numba's cache loading through ctypes) raises nothing there: the handler only
    notes it. `plan move -o` acts on it before it writes (exit 130, the signal named, no file,
    never death by SIGINT under `python -m`); `config show`, which has no safe point, had
    finished: its own result, and a note."""
    site = ("import cdmtool.cli.common as common\n"
            "original = common.App.__init__\n"
            "def interrupted(self, *args, **kwargs):\n"
            "    exec('import os, signal; os.kill(os.getpid(), signal.SIGINT); x = 1')\n"
            "    original(self, *args, **kwargs)\n"
            "common.App.__init__ = interrupted\n")
    target = tmp_path / "p.csv"
    out = _with_site(tmp_path, site, "-m", "cdmtool", "plan", "move", "-d", "1", "-o",
                     str(target))
    assert out.stderr.splitlines()[-1] == "error: interrupted by SIGINT", out.stderr
    assert out.returncode == 130 and "Traceback" not in out.stderr
    assert not target.exists() and not list(tmp_path.glob(".p.csv*"))
    out = _with_site(tmp_path, site, "-m", "cdmtool", "config", "show")
    assert out.returncode == 0 and "[arm]" in out.stdout
    assert out.stderr.splitlines()[-1].startswith(
        "note: SIGINT came after the command's last safe point")


def test_config_show_prints_documented_toml_that_loads_back():
    r = run("config", "show")
    assert r.exit_code == 0
    assert build(Config, tomllib.loads(r.stdout)) == Config()
    assert "# maximum cable velocity" in r.stdout


def test_config_show_json_reflects_the_config_file():
    r = run("--config", FILES / "lab.toml", "config", "show", "--json")
    data = json.loads(r.stdout)
    assert data["planner"]["limits"]["v_max"] == 4.0 and data["planner"]["rate_hz"] == 500.0


def test_config_from_the_environment():
    r = run("config", "show", "--json", env={"CDMTOOL_CONFIG": str(FILES / "lab.toml")})
    assert json.loads(r.stdout)["planner"]["rate_hz"] == 500.0


def test_a_bad_config_is_one_line_and_exit_4():
    for name in ("unknown_key.toml", "bad_value.toml", "not_toml.toml", "missing.toml"):
        r = run("--config", FILES / name, "config", "show")
        assert r.exit_code == 4, name
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and "config" in lines[0]
        assert r.stdout == ""


def test_an_unknown_command_is_a_usage_error():
    r = run("plna")
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines()[-1].startswith("error: No such command 'plna'")


def test_ctrl_c_is_exit_130(monkeypatch):
    import cdmtool.planning.methods as planners

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(planners, "plan_with_comparison", interrupted)
    r = run("plan", "move", "-d", "1")
    assert r.exit_code == 130 and r.stderr.strip() == "error: interrupted"


def test_planning_without_outputs_loads_no_heavy_module():
    """`plan move` and `config show` start fast: no numba, matplotlib or pandas unless needed."""
    code = ("import sys; from click.testing import CliRunner; from cdmtool.cli.main import cli; "
            "r = CliRunner().invoke(cli, ['plan', 'move', '-d', '1', '--json']); "
            "r2 = CliRunner().invoke(cli, ['config', 'show']); assert r.exit_code == r2.exit_code == 0; "
            "print(sorted({'numba', 'matplotlib', 'pandas', 'scipy.optimize'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_group_alone_prints_its_help_not_an_error():
    for args in ([], ["plan"], ["config"], ["sim"]):
        r = run(*args)
        assert r.exit_code == 2, args
        assert "error:" not in r.stderr and r.stderr.startswith("Usage: ")
        assert "Commands:" in r.stderr


def test_a_config_path_that_is_a_directory_or_empty_is_a_config_error(tmp_path):
    for path, message in ((tmp_path, "Is a directory"), ("", "the config path is empty")):
        r = run("--config", path, "config", "show")
        assert r.exit_code == 4, r.output
        assert r.stderr.startswith("error: ") and message in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_a_wrong_type_in_the_config_reads_as_english(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[arm.motor]\nencoder_counts = 8192.5\n")
    r = run("--config", config, "config", "show")
    assert r.exit_code == 4 and "arm.motor.encoder_counts must be an integer (got 8192.5)" in r.stderr


CLOSED_PIPE = """
import os, sys
from cdmtool.cli.main import cli
r, w = os.pipe()
os.close(r)                      # the reader is gone before anything is written
os.dup2(w, 1)
sys.stdout = os.fdopen(1, "w")
cli.main(sys.argv[1:], prog_name="cdmtool")
"""


@pytest.mark.parametrize("args", [["config", "show"], ["plan", "move", "-d", "1,2,3", "--json"],
                                  ["--help"]])
def test_a_closed_pipe_is_not_an_error(args):
    """`cdmtool … | head -1`: exit 0 and nothing on stderr, however early the reader leaves."""
    out = subprocess.run([sys.executable, "-c", CLOSED_PIPE, *args], capture_output=True,
                         text=True, check=False)
    assert (out.returncode, out.stderr) == (0, "")


def test_head_of_config_show_exits_0():
    for _ in range(5):
        out = subprocess.run(f"{sys.executable} -m cdmtool config show | head -1; "
                             "exit ${PIPESTATUS[0]}", shell=True, executable="/bin/bash",
                             capture_output=True, text=True, check=False)
        assert out.returncode == 0 and out.stderr == ""
        assert out.stdout.startswith("# cdmtool configuration")


def test_a_global_option_given_twice_is_refused():
    r = run("--config", FILES / "lab.toml", "--config", FILES / "missing.toml", "config", "show")
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines()[-1] == "error: --config is given more than once (give it once)"


def test_help_lists_every_exit_code():
    from cdmtool.errors import EXIT_CODES

    text = " ".join(run("--help").output.split())
    listed = text.split("Exit codes: ", 1)[1]
    for code in EXIT_CODES:
        assert f" {code} " in f" {listed}", f"--help does not list exit code {code}"
    assert "1 a band of analyze --max-error-… exceeded (or a bug)" in listed


@pytest.mark.parametrize("args", [
    ("sim", "fk", "--joints", "1", "2", "3"),
    ("stream", "--to-joints", "1"),
    ("analyze", "stiffness", "--at"),
])
def test_an_option_short_of_its_values_shows_the_usage_line(args):
    r = run(*args)
    assert r.exit_code == 2
    lines = r.stderr.splitlines()
    assert lines[0].startswith("Usage: ") and f" {args[0]} " in lines[0]
    assert lines[-1].startswith("error: ")
