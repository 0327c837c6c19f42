"""Writing files crash-safely, the project's one convention for it: write to ``NAME.tmp``, flush and fsync,
then rename over ``NAME``. A reader never sees a half-written file; a kill leaves at most a ``.tmp``."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from .errors import McLocError


@contextlib.contextmanager
def atomic_open(path: Path | str, mode: str = "w", **kw: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, mode, **kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path | str, text: str) -> None:
    with atomic_open(path) as f:
        f.write(text)


class FolderBusy(McLocError):
    """Another process holds the folder's lock."""


@contextlib.contextmanager
def folder_lock(folder: Path | str, who: str, name: str = ".lock", shown: Path | str | None = None) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (a ``flock`` on ``folder/name``, released when the process ends,
    even by a kill) or raise :class:`FolderBusy`: "another ``who`` is writing into ``folder``"."""
    import fcntl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    f = open(folder / name, "w")  # noqa: SIM115 - held for the block
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise FolderBusy(f"another {who} is writing into {shown or folder}") from None
    try:
        yield
    finally:
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()
