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


def claim_figure(path: Path | str, flag: str = "--out") -> Path:
    """:func:`claim_output` for a PNG figure: a new file, or one that mcloc wrote (its Software text chunk)."""
    return claim_output(path, is_mcloc_png, "a figure that mcloc wrote", flag, ".png")


def save_figure(fig: Any, path: Path | str) -> Path:
    """Write a matplotlib figure as PNG to ``path`` crash-safely, tagged as mcloc's (checked by
    :func:`claim_figure`)."""
    import io

    path = claim_figure(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": PNG_SOFTWARE})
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
    probe = temp_beside(path / ".mcloc-probe")
    try:  # os.access says yes to root even on a read-only mount
        probe.open("x").close()
        probe.unlink()
    except OSError as e:
        raise error(f"{flag} {path} is not writable ({e.strerror or e})") from None
    return path


# ---- the one rule for output paths ------------------------------------------------------------------------

PNG_SOFTWARE = "mcloc"  # the PNG "Software" text chunk of every figure mcloc writes: how it knows its own


def is_mcloc_png(path: Path | str) -> bool:
    """Whether ``path`` is a PNG that mcloc wrote (:func:`save_figure` tags it), read from its first chunks only."""
    import struct

    try:
        with open(path, "rb") as f:
            if f.read(8) != b"\x89PNG\r\n\x1a\n":
                return False
            for _ in range(64):  # text chunks come before the image data
                head = f.read(8)
                if len(head) < 8:
                    return False
                n, kind = struct.unpack(">I4s", head)
                if kind == b"IDAT" or n > 1 << 16:
                    return False
                body = f.read(n + 4)[:n]
                if kind == b"tEXt" and body.partition(b"\0")[::2] == (b"Software", PNG_SOFTWARE.encode()):
                    return True
    except OSError:
        return False
    return False


def claim_output(path: Path | str, owned: Any, what: str, flag: str = "--out", suffix: str | None = None) -> Path:
    """The one rule for a file a command writes: it creates ``path``, or replaces a file it made before, which
    ``owned(path)`` recognizes by name or header. Anything else (a dataset file, a manifest, a checkpoint, a
    partial log, another command's output) is refused with :class:`OutputError` and left as it is. Also
    refused: the wrong ``suffix``, a folder, a device, a folder that cannot be created or written. Call it
    before any long work; the folder it needs exists when it returns."""
    path = check_output_file(path, suffix)
    if path.exists() or path.is_symlink():
        if not path.is_file() or not owned(path):
            raise OutputError(f"{flag} {path} exists and is not {what}; it is left as it is: remove it or "
                              "choose another name")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise OutputError(f"{flag} {path}: {parent} is a file, not a folder")
    make_folder(parent, flag=f"{flag} {path}: the folder")
    return path


# ---- bounded reads ------------------------------------------------------------------------------------------

JSON_LIMIT = 64 << 20   # bytes: the largest JSON file (results, manifest, config, log) any command reads


class InputError(McLocError):
    """An input file that cannot be read as asked: too large, too deeply nested, not JSON."""


def read_bounded(path: Path | str, limit: int = JSON_LIMIT, what: str = "file") -> bytes:
    """At most ``limit`` bytes of ``path``; a larger file (or an endless device such as /dev/zero) is refused."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as e:
        raise InputError(f"{what} {path} cannot be read ({e.strerror or e})") from None
    if len(data) > limit:
        raise InputError(f"{what} {path} is larger than {limit >> 20} MiB; it is not a file this command reads")
    return data


def loads_bounded(text: str, where: str, **kw: Any) -> Any:
    """``json.loads(text)``, where nesting deeper than the interpreter's recursion limit is refused as input, not a
    crash; :class:`InputError` names ``where`` for any failure."""
    import json

    try:
        return json.loads(text, **kw)
    except RecursionError:
        raise InputError(f"{where}: JSON nested too deeply to be a file this command reads") from None
    except ValueError as e:
        raise InputError(f"{where}: not valid JSON ({e})") from None


def read_json(path: Path | str, what: str = "file", limit: int = JSON_LIMIT, **kw: Any) -> Any:
    """A JSON file read with the size and nesting limits; :class:`InputError` says what is wrong with it."""
    data = read_bounded(path, limit, what)
    try:
        text = data.decode()
    except UnicodeDecodeError:
        raise InputError(f"{what} {path}: not a text file (not UTF-8)") from None
    return loads_bounded(text, f"{what} {path}", **kw)
