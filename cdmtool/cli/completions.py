"""Shell completion scripts for bash, zsh and fish, generated from the click app.

    python -m cdmtool.cli.completions [DIR]     # (re)writes DIR/ (default: completions/)

The scripts are click's: they call `cdmtool` back with _CDMTOOL_COMPLETE set, so they stay
right as commands change; a test fails when the files in completions/ are out of date.
"""

from __future__ import annotations

import sys
from pathlib import Path

from click.shell_completion import get_completion_class

from cdmtool.cli.main import cli

#: shell → file name under completions/
FILES = {"bash": "cdmtool.bash", "zsh": "_cdmtool", "fish": "cdmtool.fish"}


def render(shell: str) -> str:
    """The completion script for ``shell``."""
    cls = get_completion_class(shell)
    return cls(cli, {}, "cdmtool", "_CDMTOOL_COMPLETE").source()


def write_all(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for shell, name in FILES.items():
        path = folder / name
        path.write_text(render(shell), encoding="utf-8")
        paths.append(path)
    return paths


if __name__ == "__main__":
    for p in write_all(Path(sys.argv[1] if len(sys.argv) > 1 else "completions")):
        print(f"wrote {p}")
