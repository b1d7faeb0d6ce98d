"""Writing output files safely, and the plain JSON values every output uses.

- :func:`check_output_path` refuses a bad output name *before* any work is done: an empty
  name, a bare suffix (``.csv``), a wrong suffix, a folder, or a place where no file can be
  created (a read-only folder, ``/proc``, a parent that is a file).
- :func:`atomic_group` writes several files as one: every file goes to a temporary
  ``.NAME.XXXX.part`` beside its target first, and only when all are complete are they renamed
  into place (with Ctrl-C and SIGTERM held back for the renames). A failure, Ctrl-C or SIGTERM
  leaves the old files or the new ones, never a mix, and no temporary behind: a stop signal
  noted before the group starts or while it writes is acted on before the renames
  (:func:`cdmtool.interrupts.check`), one noted during them after.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from cdmtool import interrupts
from cdmtool.errors import FileError, InputError

_UMASK = os.umask(0)
os.umask(_UMASK)

def _reason(e: OSError) -> str:
    return e.strerror or str(e)


def nearest_existing(path: Path) -> Path:
    """The closest ancestor of ``path`` (or ``path`` itself) that exists."""
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_can_create_in(folder: Path, shown: Path | str) -> None:
    """FileError unless a file can be created in ``folder`` or in the folders it would need.

    Tried for real (a probe file, removed at once): permission bits say nothing for root, and
    nothing about read-only or virtual file systems such as /proc.
    """
    base = nearest_existing(folder)
    if not base.is_dir():
        raise FileError(f"cannot write {shown}: {base} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".cdmtool-probe.", suffix=".part", dir=base)
    except OSError as e:
        raise FileError(f"cannot write {shown}: no file can be created in {base} "
                        f"({_reason(e)})") from None
    os.close(fd)
    _discard(probe)


def check_output_path(path: str | Path, suffixes: Sequence[str], what: str = "output",
                      verb: str = "write") -> Path:
    """``path`` as a Path if a file of one of ``suffixes`` can be written there, checked before
    any work is done; InputError for a bad name, FileError for a place that cannot be written.

    Suffixes compare case-insensitively (``p.CSV`` is a CSV file).
    """
    raw = str(path)
    path = Path(path)
    wanted = " or ".join(suffixes) if len(suffixes) <= 2 else "one of " + ", ".join(suffixes)
    if raw.strip() == "" or path.name in ("", ".", ".."):
        got = "no name" if raw.strip() in ("", ".") else repr(raw)  # click turns '' into '.'
        raise InputError(f"the {what} needs a file name ending in {wanted} (got {got})")
    if raw.endswith(("/", os.sep)):
        raise InputError(f"cannot {verb} {raw}: the {what} names a folder; give a file name "
                         f"ending in {wanted}")
    if path.name.lower() in suffixes:  # ".csv": a hidden file with no suffix
        raise InputError(f"cannot {verb} {raw}: the {what} has no name before its suffix "
                         f"(e.g. name{path.name})")
    if path.suffix.lower() not in suffixes:
        raise InputError(f"cannot {verb} {raw}: the {what} must end in {wanted}")
    check_file_target(path)
    return path


def check_file_target(path: Path) -> None:
    """FileError if ``path`` is a folder or no file can be created where it points."""
    if path.is_dir():
        raise FileError(f"cannot write {path}: it is a folder")
    check_can_create_in(path.parent, path)


def refuse_existing(paths: Iterable[str | Path], force: bool = False) -> None:
    """FileError (exit 5) naming the first of ``paths`` that is a folder (no file can replace
    it), or that already exists unless ``force``; InputError for ``force`` with no paths (an
    option that does not apply: nothing is written).

    No command replaces a file silently: a run log, a capture or a report is the record of a
    run. Checked before any work is done, as the other output checks are."""
    paths = [Path(p) for p in paths]
    if force and not paths:
        raise InputError("--force applies only with an output to replace (the options that "
                         "write files: -o, --plot…); none is given")
    refuse_folders(paths)
    if force:
        return
    for path in paths:
        if path.exists() or path.is_symlink():
            raise FileError(f"{path} already exists; give --force to replace it, or choose "
                            "another name")


def check_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """``path`` as a Path if files can be written into it (it may not exist yet)."""
    raw = str(path)
    if raw.strip() == "":
        raise InputError(f"the {what} is empty: give a folder ('.' for the current one)")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise FileError(f"cannot write into {path}: it is not a folder")
    check_can_create_in(path, path)
    return path


def _discard(tmp: str | Path) -> None:
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def make_folders(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; the folders created, deepest first."""
    created = []
    missing = Path(os.path.abspath(folder))
    while not missing.exists() and missing != missing.parent:
        created.append(missing)
        missing = missing.parent
    folder.mkdir(parents=True, exist_ok=True)
    return created


def remove_if_empty(folders: Sequence[Path]) -> None:
    """Remove these folders (deepest first) where they are empty: the ones a failed write
    created."""
    for folder in folders:
        with contextlib.suppress(OSError):
            folder.rmdir()


def refuse_folders(targets: Sequence[Path]) -> None:
    """FileError if one of the files to be written is a folder."""
    for target in targets:
        if target.is_dir():
            raise FileError(f"cannot write {target}: it is a folder")


def replace_all(moves: Sequence[tuple[str | Path, Path]]) -> None:
    """Rename each (source, target) pair, all of them with Ctrl-C and SIGTERM held back."""
    with interrupts.held():
        refuse_folders([target for _, target in moves])  # the one way a rename fails
        try:
            for source, target in moves:
                os.replace(source, target)
        except OSError as e:
            raise FileError(f"cannot write {target}: {_reason(e)}") from None


class AtomicGroup:
    """Files written as one: :meth:`temporary` gives the path to write each one to; the group
    renames them all into place at the end of :func:`atomic_group`, or removes them all."""

    def __init__(self) -> None:
        self._pending: list[tuple[str, Path]] = []
        self._created: list[Path] = []

    def temporary(self, path: str | Path) -> str:
        """A new empty temporary file beside ``path`` (parents created) to write it to."""
        path = Path(path)
        if any(target == path for _, target in self._pending):
            raise InputError(f"{path} is written twice")
        try:
            self._created += make_folders(path.parent)
            if path.is_dir():
                raise IsADirectoryError(21, "it is a folder")
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        except OSError as e:
            raise FileError(f"cannot write {path}: {_reason(e)}") from None
        os.close(fd)
        self._pending.append((tmp, path))
        os.chmod(tmp, 0o666 & ~_UMASK)
        return tmp

    @contextlib.contextmanager
    def open(self, path: str | Path, mode: str = "w") -> Iterator[IO]:
        """``path``'s temporary, open for writing (text in UTF-8 unless mode has 'b')."""
        tmp = self.temporary(path)
        try:
            with open(tmp, mode, encoding=None if "b" in mode else "utf-8") as f:
                yield f
        except OSError as e:
            raise FileError(f"cannot write {path}: {_reason(e)}") from None

    def commit(self) -> None:
        replace_all(self._pending)
        self._pending.clear()

    def discard(self) -> None:
        """Remove the temporaries, and the folders made for them if they stayed empty."""
        for tmp, _ in self._pending:
            _discard(tmp)
        self._pending.clear()
        remove_if_empty(sorted(self._created, key=lambda p: len(p.parts), reverse=True))


@contextlib.contextmanager
def atomic_group() -> Iterator[AtomicGroup]:
    """Write several files as one (see :class:`AtomicGroup`); a stop signal noted before it
    starts or while it writes ends it before the renames (:class:`~cdmtool.interrupts.
    Interrupted`), its temporaries removed."""
    interrupts.check()
    group = AtomicGroup()
    try:
        yield group
        interrupts.check()
        group.commit()
    except OSError as e:
        group.discard()
        if isinstance(e, FileError):
            raise
        raise FileError(f"cannot write: {_reason(e)}") from None
    except BaseException:
        group.discard()
        raise


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: str = "w") -> Iterator[IO]:
    """Open ``path`` for writing through a temporary file that replaces it only on success."""
    with atomic_group() as group, group.open(path, mode) as f:
        yield f


def write_text(path: str | Path, text: str, group: AtomicGroup | None = None) -> Path:
    """Write ``text`` to ``path`` (within ``group`` if given, else on its own)."""
    with contextlib.nullcontext(group) if group is not None else atomic_group() as g, \
            g.open(path) as f:
        f.write(text)
    return Path(path)


class StagingDir:
    """A hidden temporary folder inside ``folder`` (created with its parents if missing) where
    many files are written before any is visible: :meth:`publish` moves the finished ones into
    ``folder`` together, :meth:`discard` removes the rest, and the folders it created if they
    stayed empty."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self._created: list[Path] = []
        try:
            self._created = make_folders(self.folder)
            self.path = Path(tempfile.mkdtemp(prefix=".cdmtool-batch.", suffix=".part",
                                              dir=self.folder))
        except OSError as e:
            remove_if_empty(self._created)
            raise FileError(f"cannot write into {self.folder}: {_reason(e)}") from None

    def publish(self, names: Sequence[str]) -> list[Path]:
        """Move the files ``names`` (relative to the staging folder) into the folder, with
        Ctrl-C and SIGTERM held back until all are moved."""
        targets = [self.folder / name for name in names]
        replace_all([(self.path / name, target) for name, target in zip(names, targets)])
        return targets

    def discard(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
        remove_if_empty(self._created)


def jsonable(value: Any) -> Any:
    """Plain JSON values: numpy scalars and arrays converted, NaN and ±inf as null."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | Path, value: Any, group: AtomicGroup | None = None) -> Path:
    return write_text(path, json.dumps(jsonable(value), indent=2, ensure_ascii=False) + "\n",
                      group)
