"""Reading inputs with a size limit and writing outputs atomically.

Every file the user gives is read through :func:`read_bounded` (a clear error instead of reading
``/dev/zero`` until memory runs out) and every output through :func:`write_atomic` (a temporary
file in the same directory, then a rename: a failure, e.g. a full disk, never leaves a half file
and never destroys the file it was to replace).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from models.errors import OutputError, RlpfDockError, refuse_overwrite

MB = 1 << 20


def read_bounded(path, limit: int, what: str, error: type[RlpfDockError] = RlpfDockError
                 ) -> bytes:
    """The bytes of the file ``path`` (at most ``limit`` bytes, else ``error``), for a ``what``
    (e.g. 'scan file'). Missing files, directories and unreadable files raise ``error`` too."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            data = f.read(limit + 1)
    except IsADirectoryError as e:
        raise error(f"{what} {p} is a directory") from e
    except OSError as e:
        raise error(f"cannot read {what} {p}: {e.strerror or e}") from e
    if len(data) > limit:
        raise error(f"{what} {p} is larger than the limit of {limit / MB:g} MB")
    return data


def decode_text(data: bytes, path, what: str, error: type[RlpfDockError] = RlpfDockError
                ) -> str:
    """UTF-8 text of ``data`` read from ``path``; ``error`` naming the line of a bad byte."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise error(f"{path}:{line}: {what} is not UTF-8 text (byte {data[e.start]:#04x} at "
                    f"offset {e.start})") from e


def write_atomic(path, data: bytes | str, force: bool = False) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename; refuses to replace an
    existing file unless ``force`` (OutputExistsError), OutputError if it cannot be written.
    An existing device or pipe (``/dev/stdout``, with ``force``) is written in place."""
    refuse_overwrite(path, force)
    p = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    if p.exists() and not p.is_file():  # a device or a pipe (/dev/stdout): never renamed over
        try:
            with open(p, "wb") as f:
                f.write(raw)
        except OSError as e:
            raise OutputError(f"cannot write {path}: {e.strerror or e}") from e
        return
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent or ".")
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, p)
        tmp = None
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror or e}") from e
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def check_writable(path, force: bool = False) -> None:
    """Before a long computation: the output ``path`` can be created (or replaced with
    ``force``) - its directory exists and is writable."""
    refuse_overwrite(path, force)
    parent = Path(path).parent
    if not os.access(parent if str(parent) else ".", os.W_OK):
        raise OutputError(f"cannot write {path}: directory {parent} is not writable")
