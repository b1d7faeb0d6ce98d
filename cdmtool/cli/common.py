"""What every subcommand shares: the application object, option bundles, output helpers."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from typing import Any

import click


@dataclasses.dataclass
class App:
    """State shared by the subcommands: the --config file, loaded on first use, and --debug."""

    config_path: str | None = None
    debug: bool = False
    _config: Any = None

    @property
    def config(self):
        if self._config is None:
            from cdmtool.config import load_config

            self._config = load_config(self.config_path)
        return self._config

    def use_base(self, base) -> None:
        """From now on the config is the --config file applied on ``base`` instead of the
        built-in defaults (``stream --sim``: the emulated arm's limits)."""
        from cdmtool.config import load_config

        self._config = load_config(self.config_path, base=base)


pass_app = click.make_pass_decorator(App, ensure=True)


class OnceOnly:
    """A click command mixin: an option that takes a value may be given once. click would keep
    the last of ``--vmax 3 --vmax 4`` silently; here it is a usage error. Options declared
    ``multiple`` (``-d``, ``--compare``) are merged instead, and repeated flags are harmless."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        try:
            _, _, order = self.make_parser(ctx).parse_args(args=list(args))
            seen: set[str | None] = set()
            for param in order:
                if not isinstance(param, click.Option) or param.multiple or param.count \
                        or param.is_flag:
                    continue
                if param.name in seen:
                    raise click.UsageError(f"{'/'.join(param.opts)} is given more than once "
                                           "(give it once)", ctx=ctx)
                seen.add(param.name)
            return super().parse_args(ctx, args)
        except click.UsageError as e:
            # click's parser raises some errors (an option short of its nargs values) with no
            # context, and the CLI prints the usage line only of an error that has one
            if e.ctx is None:
                e.ctx = ctx
            raise


class OnceOnlyCommand(OnceOnly, click.Command):
    """A command whose options that take a value may be given once (:class:`OnceOnly`)."""


class OnceOnlyGroup(OnceOnly, click.Group):
    """A command group whose own options and whose commands' options (declared with
    ``@group.command``) may be given once (:class:`OnceOnly`)."""

    command_class = OnceOnlyCommand


def named_as_options(names: dict[str, str]):
    """Re-raise InputErrors whose message starts with a parameter name under its option name."""
    from cdmtool.config import renamed

    return renamed(names)


def emit_json(obj: Any) -> None:
    from cdmtool.io.files import jsonable

    click.echo(json.dumps(jsonable(obj), indent=2, ensure_ascii=False))


def _cell(value: Any, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, (int, float)) and not isinstance(value, bool) and fmt:
        return format(value, fmt)
    return str(value)


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, str]]) -> str:
    """Rows as an aligned text table; columns are (key, header, number format)."""
    cells = [[header for _, header, _ in columns]]
    cells += [[_cell(row.get(key), fmt) for key, _, fmt in columns] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in
                       enumerate(zip(r, widths))).rstrip() for r in cells]
    return "\n".join(lines)


def note(message: str) -> None:
    """A progress or result message for the person at the shell (stderr, not the data)."""
    click.echo(message, err=True)


def stderr_is_terminal() -> bool:
    import sys

    return sys.stderr.isatty()


def progress_bar(length: int, label: str):
    """A progress bar on stderr when it is a terminal, else None: in a script or a log file a
    bar is only a stray line before the output (and before an error's one line)."""
    import sys

    if not stderr_is_terminal():
        return None
    return click.progressbar(length=length, label=label, file=sys.stderr, show_eta=True)


def _start_worker(pids, initializer) -> None:
    """A pool worker's start: its process ID into a free slot of ``pids``, then
    ``initializer`` (module level, so that a spawned worker can import it)."""
    import os

    with pids.get_lock():
        free = next((i for i in range(len(pids)) if pids[i] == 0), None)
        if free is not None:
            pids[free] = os.getpid()
    if initializer is not None:
        initializer()


class WorkerPool:
    """A ProcessPoolExecutor (``executor``) whose workers can be stopped at once: each writes
    its process ID into a shared array as it starts (the executor has no public way to stop
    them before Python 3.14's ``terminate_workers``)."""

    def __init__(self, workers: int, context, initializer=None) -> None:
        from concurrent.futures import ProcessPoolExecutor

        self.pids = context.Array("i", workers)
        self.executor = ProcessPoolExecutor(workers, mp_context=context,
                                            initializer=_start_worker,
                                            initargs=(self.pids, initializer))

    def stop(self, signum: int | None = None) -> None:
        """Send ``signum`` (default SIGTERM) to every worker that started."""
        import contextlib
        import os
        import signal

        with self.pids.get_lock():
            running = [pid for pid in self.pids if pid]
        for pid in running:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM if signum is None else signum)
