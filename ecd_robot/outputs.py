"""Output paths, checked before the work, and results that outlive a late write failure.

Every command that writes goes through `output_file` or `output_dir` before it starts: an
evaluation or an episode that runs for minutes must not end in a traceback because `--out` was
a directory, lay under a file or could not be written. The checks write nothing (a command
refused later, for another reason, leaves no empty directory behind); the writers create the
directories they need when they write.

`replace_atomically` writes a file whole or not at all, through a temporary file of its own
(two processes writing one cache file, as a sweep's runs of one seed do, each replace it whole).

`write_text_safely` covers what a check cannot foresee (the disk fills, the directory is removed
meanwhile): the text goes to a rescue file in the temporary directory, and the error names it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from ecd_robot.errors import ConfigError


class OutputPathError(ConfigError):
    """An output path that cannot be written as asked."""


def output_file(path: Path | str, what: str = "--out", suffix: str | None = None) -> Path:
    """`path` as a file to be written: not a directory, in a directory that exists and is
    writable or can be created, ending in `suffix` where the writer needs one."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path} is a directory; give a file path")
    if suffix is not None and path.suffix != suffix:
        raise OutputPathError(f"{what} {path} must end in {suffix}")
    _usable_directory(path.parent, what, path, create=False)
    return path


def output_dir(path: Path | str, what: str = "--out", create: bool = False) -> Path:
    """`path` as a directory to write into: not a file, writable or creatable; made now only
    with `create`."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {path} is a file; give a directory")
    _usable_directory(path, what, path, create)
    return path


def _usable_directory(directory: Path, what: str, path: Path, create: bool) -> None:
    existing = directory
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise OutputPathError(f"{what} {path} lies under {existing}, which is a file")
    try:
        if create:
            directory.mkdir(parents=True, exist_ok=True)
        # Permission bits say little (root ignores them; a read-only mount does not show in
        # them): creating a file is the test that holds.
        with tempfile.TemporaryFile(dir=directory if create else existing):
            pass
    except OSError as exc:
        raise OutputPathError(
            f"{what} {path} cannot be written: {directory} ({exc.strerror or exc})"
        ) from exc


def write_text_safely(path: Path, text: str, what: str = "results") -> Path:
    """Write `text` to `path`; if that fails, keep it in a rescue file and say where."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path
    except OSError as exc:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        rescue = Path(tempfile.gettempdir()) / f"ecd-rescued-{stamp}-{path.name or 'output'}"
        rescue.write_text(text)
        raise OutputPathError(
            f"could not write {what} to {path} ({exc.strerror or exc}); they are saved in {rescue}"
        ) from exc


def replace_atomically(path: Path, write: Callable[[Path], None]) -> None:
    """Have `write` fill a temporary file beside `path`, then move it onto `path` in one step:
    a reader sees the old file or the new one, never half of one. The temporary name is unique
    to this call (a fixed `path.partial` let a second writer's file be moved away mid-write and
    its own move then fail) and ends in `path`'s suffix (numpy's savez appends `.npz` to a name
    without it); the writer creates it, so the file gets the usual permissions."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.partial{path.suffix}")
    try:
        write(tmp)
        tmp.replace(path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
