"""Writing files crash-safely, the project's one convention for it: write to ``NAME.<unique>.tmp``, flush and
fsync, then rename over ``NAME``. A reader never sees a half-written file; a kill leaves at most a ``.tmp``.
The temporary name is the writer's own, so processes that write the same file at once (the Dask workers of a
benchmark run building one image cache) never rename each other's half-written file."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from .errors import McLocError


def temp_beside(path: Path) -> Path:
    """``NAME.<unique>.tmp`` beside ``path``: this writer's own, whatever process or machine writes it too."""
    return path.with_name(f"{path.name}.{uuid.uuid4().hex[:12]}.tmp")


@contextlib.contextmanager
def atomic_open(path: Path | str, mode: str = "w", **kw: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    tmp = temp_beside(path)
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
def file_lock(path: Path | str, busy: Exception | None = None) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the file ``path`` (created if missing; released when the process ends, even
    by a kill): wait for another holder to let go, or raise ``busy`` at once if one is given."""
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if busy is None else fcntl.LOCK_NB))
        except BlockingIOError:
            raise busy from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@contextlib.contextmanager
def folder_lock(folder: Path | str, who: str, name: str = ".lock", shown: Path | str | None = None) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (a :func:`file_lock` on ``folder/name``) or raise :class:`FolderBusy`:
    "another ``who`` is writing into ``folder``"."""
    with file_lock(Path(folder) / name, FolderBusy(f"another {who} is writing into {shown or folder}")):
        yield


def not_a_file(path: Path | str, what: str = "file") -> str | None:
    """Why ``path`` cannot be read as a ``what``: "does not exist", "is a folder, not a ``what``", "is not a
    regular file"; None when it is a regular file."""
    path = Path(path)
    if path.is_file():
        return None
    if path.is_dir():
        return f"is a folder, not a {what}"
    return "is not a regular file" if path.exists() else "does not exist"


class OutputError(McLocError):
    """An output path that cannot be written as asked."""


def check_output_file(path: Path | str, suffix: str | None = None) -> Path:
    """``path`` as an output file: with ``suffix`` (e.g. ``.png``) when given, not a folder, not a device or other
    non-regular file (a rename over it would replace it). Raises :class:`OutputError` naming the problem."""
    path = Path(path)
    if suffix and path.suffix.lower() != suffix:
        raise OutputError(f"--out {path}: the file must end in {suffix} (it is written as {suffix[1:].upper()})")
    if path.is_dir():
        raise OutputError(f"--out {path} is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise OutputError(f"--out {path} is not a regular file")
    return path


def save_figure(fig: Any, path: Path | str) -> Path:
    """Write a matplotlib figure as PNG to ``path`` crash-safely (checked by :func:`check_output_file`)."""
    import io

    path = check_output_file(path, ".png")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, "wb") as f:
            f.write(buf.getvalue())
    except OSError as e:
        raise OutputError(f"--out {path}: cannot write ({e.strerror or e})") from None
    return path


def make_folder(path: Path | str, error: type[McLocError] = OutputError, flag: str = "--out") -> Path:
    """Create the output folder ``path`` (and its parents) or raise ``error`` saying why: it is a file, it cannot
    be created, or it is not writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise error(f"{flag} {path} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise error(f"{flag} {path}: cannot create the folder ({e.strerror or e})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise error(f"{flag} {path} is not writable")
    return path
