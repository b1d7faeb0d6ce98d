"""The shell completion scripts in completions/ are generated from the click app."""

from pathlib import Path

import pytest
from click.testing import CliRunner

from cdmtool.cli.completions import FILES, render
from cdmtool.cli.main import cli

FOLDER = Path(__file__).parent.parent / "completions"


@pytest.mark.parametrize("shell", sorted(FILES))
def test_completion_scripts_are_up_to_date(shell):
    path = FOLDER / FILES[shell]
    assert path.read_text(encoding="utf-8") == render(shell), (
        f"{path} is out of date: run `make completions`")


def test_completion_answers_subcommands_and_options(monkeypatch):
    runner = CliRunner()
    env = {"_CDMTOOL_COMPLETE": "bash_complete", "COMP_WORDS": "cdmtool plan mo", "COMP_CWORD": "2"}
    result = runner.invoke(cli, [], env=env, prog_name="cdmtool")
    assert "plain,move" in result.output
    env["COMP_WORDS"], env["COMP_CWORD"] = "cdmtool plan move --compare ruckig,j", "4"
    result = runner.invoke(cli, [], env=env, prog_name="cdmtool")
    assert "plain,ruckig,jacobian" in result.output
