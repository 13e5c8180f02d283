"""Finding and reading the YAML data files under ``models/data``."""

from __future__ import annotations

import functools
from pathlib import Path

from models.errors import ModelError, UnknownModelError
from models.files import MB, decode_text, read_bounded
from models.schema import Doc, Field, load_yaml

DATA_DIR = Path(__file__).resolve().parent / "data"
MAX_MODEL_BYTES = 1 * MB  # a model YAML file (the shipped ones are < 5 kB)


class YamlMapping(dict):
    """The top-level mapping of a YAML file, with its file name and the line of each field."""

    where: str = ""
    lines: dict = {}


def read_yaml(path: str | Path) -> dict:
    """Read one YAML mapping (safe loading, size and nesting limits); ModelError naming the file
    (and line) when it is not one."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model file not found: {path}")
    text = decode_text(read_bounded(path, MAX_MODEL_BYTES, "model file", ModelError), path,
                       "model file", ModelError)
    data, lines = load_yaml(text, str(path), ModelError)
    if not isinstance(data, dict):
        raise ModelError(f"{path}: expected a YAML mapping at the top level")
    out = YamlMapping(data)
    out.where, out.lines = str(path), lines
    return out


def model_doc(d, where: str) -> Field:
    """The root Field of a model mapping (a :class:`YamlMapping` keeps its file and lines)."""
    lines = getattr(d, "lines", None) or {}
    return Doc(getattr(d, "where", "") or where, ModelError, lines).root(d)


def catalogue(kind: str) -> dict[str, Path]:
    """Names (and aliases) of the shipped models of one kind ('pallets', 'scanners', ...).
    Read again only when a file of that kind changes (its names and modification times)."""
    files = sorted((DATA_DIR / kind).glob("*.yaml"))
    stamp = tuple((p.name, p.stat().st_mtime_ns) for p in files)
    return dict(_catalogue(kind, stamp))


@functools.lru_cache(maxsize=64)
def _catalogue(kind: str, stamp: tuple) -> tuple[tuple[str, Path], ...]:
    out: dict[str, Path] = {}
    for name, _ in stamp:
        p = DATA_DIR / kind / name
        out[p.stem] = p
        try:
            aliases = read_yaml(p).get("aliases", []) or []
        except ModelError:
            aliases = []
        for a in aliases if isinstance(aliases, list) else []:
            out[str(a)] = p
    return tuple(out.items())


def resolve(kind: str, name: str) -> Path:
    """Path of a model given by shipped name, alias, or path to a user's YAML file."""
    if not isinstance(name, str) or not name:
        raise UnknownModelError(f"a {kind[:-1]} name must be a non-empty text, got {name!r}")
    if name.endswith((".yaml", ".yml")) or "/" in name:
        p = Path(name)
        if not p.is_file():
            raise UnknownModelError(f"{kind[:-1]} file not found: {name}")
        return p
    cat = catalogue(kind)
    if name not in cat:
        raise UnknownModelError(
            f"unknown {kind[:-1]} {name!r}; known: {', '.join(sorted(cat))}"
        )
    return cat[name]


def require(d: dict, key: str, where: str):
    if not isinstance(d, dict):
        raise ModelError(f"{where}: expected a mapping with the field {key!r}, got {d!r}")
    if key not in d:
        raise ModelError(f"{where}: missing field {key!r}")
    return d[key]
