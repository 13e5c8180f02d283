"""The results file of a campaign: JSON Lines, a header line then one line per trial.

Each trial's line is appended with a single ``write`` on a file opened with ``O_APPEND`` and
synced (``fsync``) before the next: a finished trial is never lost, and an interrupted write
can only leave a *torn last line* (no newline). Reading drops that line (with a note);
resuming cuts it off the file first. Any other bad line is an error naming file and line.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from models.errors import RlpfDockError

FORMAT = 1


class ResultsError(RlpfDockError, ValueError):
    """A results file that is not a campaign's, or a bad line in it (file:line)."""


@dataclass
class Results:
    """What a results file holds."""

    header: dict
    rows: list[dict] = field(default_factory=list)
    torn: int = 0  # bytes of a torn last line (dropped)
    good_size: int = 0  # bytes up to the end of the last complete line


def read_results(path: str | Path) -> Results:
    """The header and trial rows of a results file (a torn last line dropped)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ResultsError(f"{path}: no such results file") from None
    end = data.rfind(b"\n") + 1
    lines = data[:end].split(b"\n")[:-1]
    if not lines:
        raise ResultsError(f"{path}: empty (not a campaign's results: no header line)")
    rows, header = [], None
    for i, raw in enumerate(lines, start=1):
        try:
            obj = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ResultsError(f"{path}:{i}: not a JSON line ({e.msg if hasattr(e, 'msg') else e})"
                               ) from None
        if i == 1:
            if not isinstance(obj, dict) or obj.get("format") != FORMAT or "campaign" not in obj:
                raise ResultsError(f"{path}:1: not a campaign results header (format "
                                   f"{FORMAT}): {raw[:80]!r}")
            header = obj
        elif not isinstance(obj, dict) or "key" not in obj:
            raise ResultsError(f"{path}:{i}: a trial line must be an object with a 'key'")
        else:
            rows.append(obj)
    return Results(header, rows, len(data) - end, end)


class ResultsWriter:
    """Appends trial lines to a results file (one ``write`` + ``fsync`` each)."""

    def __init__(self, path: str | Path, fd: int):
        self.path, self._fd = Path(path), fd

    @classmethod
    def create(cls, path: str | Path, header: dict, force: bool = False) -> ResultsWriter:
        """A new results file with its header; an existing one only with ``force``."""
        path = Path(path)
        if path.exists() and not force:
            raise ResultsError(f"{path} exists: --resume to continue that campaign, --force "
                               f"to start it again (its results are then lost)")
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        w = cls(path, fd)
        w.append(dict(header, format=FORMAT))
        return w

    @classmethod
    def resume(cls, path: str | Path, header: dict) -> tuple[ResultsWriter, Results]:
        """Open a campaign's results to continue it: the header must be this campaign's;
        a torn last line is cut off. Returns the writer and what was there."""
        path = Path(path)
        res = read_results(path)
        mine = dict(header, format=FORMAT)
        if res.header != json.loads(json.dumps(mine)):
            raise ResultsError(f"{path}: the results of another campaign (its header differs "
                               f"from this campaign file's): not resumed")
        if res.torn:
            os.truncate(path, res.good_size)
        return cls(path, os.open(path, os.O_WRONLY | os.O_APPEND)), res

    def append(self, row: dict) -> None:
        from sim.closed_loop.export import dumps

        line = (dumps(row, indent=None) + "\n").encode()  # strict JSON: NaN as null
        n = os.write(self._fd, line)
        if n != len(line):  # (a full disk) -- never leave a half line silently
            raise OSError(28, "short write", str(self.path))
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> ResultsWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
