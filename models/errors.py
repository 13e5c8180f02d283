"""Typed exceptions shared by every package of RLPF-Dock.

Every error that a user's input can cause derives from :class:`RlpfDockError`; the CLI prints its
message and exits with status 2. An error about one value of an input (built with
:meth:`RlpfDockError.at`) also carries, as attributes, the ``file`` (or input name), the ``line``
(YAML / JSON Lines, when known), the ``field`` (a path such as ``noise.range_sigma`` or
``ranges[12]``), the ``value`` and the ``rule`` it breaks.
"""

from __future__ import annotations

from pathlib import Path


class RlpfDockError(Exception):
    """Base class of the errors caused by bad input, bad data files or infeasible requests."""

    file: str | None = None
    line: int | None = None
    field: str | None = None
    value: object = None
    rule: str | None = None

    @classmethod
    def at(cls, file, field: str | None, value, rule: str, line: int | None = None):
        """An error naming where (file[:line]), the field, the value and the rule broken."""
        loc = f"{file}:{line}" if line else str(file)
        what = f"{field} = {show_value(value)}" if field else show_value(value)
        err = cls(f"{loc}: {what}: {rule}")
        err.file, err.line, err.field, err.value, err.rule = str(file), line, field, value, rule
        return err


def show_value(v, limit: int = 60) -> str:
    """A short repr of a user's value for an error message."""
    try:
        s = repr(v)
    except Exception:  # noqa: BLE001 - a value whose repr fails is still reported
        s = f"<{type(v).__name__}>"
    return s if len(s) <= limit else s[: limit - 4] + " ..."


class ModelError(RlpfDockError):
    """A model data file is missing, unknown or malformed."""


class UnknownModelError(ModelError, KeyError):
    """A pallet, scanner, camera, vehicle or scenario name that does not exist."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class InvalidScanError(RlpfDockError, ValueError):
    """A laser scan that violates the LaserScan conventions (lengths, NaN, increments...)."""


class InvalidImageError(RlpfDockError, ValueError):
    """A camera image that is missing, unreadable or of the wrong shape."""


class ScenarioError(RlpfDockError, ValueError):
    """A scenario file or scenario parameters that are malformed."""


class OutputExistsError(RlpfDockError, FileExistsError):
    """An output file exists and the user did not ask to replace it."""


class OutputError(RlpfDockError, OSError):
    """An output file cannot be written (missing directory, a directory, read-only, disk full)."""


def refuse_overwrite(path, force: bool = False) -> None:
    """Raise OutputExistsError if ``path`` exists and ``force`` is not set; OutputError if it
    cannot be an output file at all (a directory, or in a directory that does not exist)."""
    if not str(path) or "\0" in str(path):
        raise OutputError(f"not a file name: {str(path)!r}")
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{path} is a directory, not an output file")
    if p.exists() and not force:
        raise OutputExistsError(f"{path} exists; refusing to overwrite it (use --force)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"cannot write {path}: directory {parent} does not exist")
