"""One validated schema per input: typed access to a parsed document with rules per field.

A loader wraps the parsed data (YAML or JSON) of one input in a :class:`Doc` and reads every
field through a :class:`Field`, stating its type and rule (finite, sign, range, length, allowed
keys). A value that breaks a rule raises the document's error class (a
:class:`models.errors.RlpfDockError`) naming the file, the line (YAML files and JSON Lines), the
field path, the value and the rule, e.g.::

    mine.yaml:12: noise.range_sigma = -0.01: must be a number >= 0 (m)

:func:`load_yaml` parses YAML with PyYAML's safe loader, with limits: nesting depth, number of
nodes after alias expansion (no "billion laughs"), no recursive aliases, no duplicate keys.
Why not ``yaml_load_typed`` or pydantic: Drake's loader reports neither the line nor the field
of a bad value (``could not convert string to float: 'a'``, an ``AssertionError`` for a scalar
where a mapping belongs) and accepts NaN and unbounded integers; pydantic is not a dependency,
and neither gives YAML line numbers. The rules here are a few lines each and are exercised by the
property tests in ``tests/test_bad_input_properties.py``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import yaml

from models.errors import ModelError, RlpfDockError

MAX_DEPTH = 32  # nesting of YAML/JSON collections
MAX_NODES = 200_000  # YAML nodes after alias expansion
_NUMBER = (int, float, np.integer, np.floating)


@dataclass
class Doc:
    """One input document: its name (file), a line per field path when known, the error class."""

    where: str
    error: type[RlpfDockError] = ModelError
    lines: dict[tuple, int] = field(default_factory=dict)
    line: int | None = None  # the line of every field (JSON Lines)

    def root(self, data) -> Field:
        return Field(data, (), self)

    def line_of(self, path: tuple) -> int | None:
        while True:
            if path in self.lines:
                return self.lines[path]
            if not path:
                return self.line
            path = path[:-1]


def path_name(path: Iterable) -> str:
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else str(k))
    return out


@dataclass(frozen=True)
class Field:
    """The value at ``path`` in a document, with typed, rule-checked accessors."""

    value: object
    path: tuple
    doc: Doc

    @property
    def name(self) -> str:
        return path_name(self.path)

    def fail(self, rule: str, value=None):
        d = self.doc
        raise d.error.at(d.where, self.name or None, self.value if value is None else value,
                         rule, d.line_of(self.path))

    # --- containers -------------------------------------------------------------------------
    def mapping(self, allowed: Iterable[str] | None = None) -> Field:
        """This field is a mapping with string keys, all among ``allowed`` (when given)."""
        if not isinstance(self.value, dict):
            self.fail(f"must be a mapping, not {_kind(self.value)}")
        if allowed is not None:
            allowed = set(allowed)
            extra = [k for k in self.value if str(k) not in allowed]
            if extra:
                Field(self.value[extra[0]], self.path + (str(extra[0]),), self.doc).fail(
                    f"unknown field (allowed: {', '.join(sorted(allowed))})", value=extra[0])
        return self

    def has(self, key: str) -> bool:
        return isinstance(self.value, dict) and key in self.value \
            and self.value[key] is not None

    def __getitem__(self, key: str) -> Field:
        """A required member of this mapping."""
        self.mapping()
        if key not in self.value:
            sub = Field(None, self.path + (key,), self.doc)
            d = self.doc
            raise d.error.at(d.where, sub.name, None, "missing field (required)",
                             d.line_of(self.path))
        return Field(self.value[key], self.path + (key,), self.doc)

    def get(self, key: str, default=None) -> Field:
        """An optional member (``default`` when absent or null)."""
        self.mapping()
        v = self.value.get(key)
        return Field(default if v is None else v, self.path + (key,), self.doc)

    def items(self) -> list[tuple[str, Field]]:
        self.mapping()
        return [(str(k), Field(v, self.path + (str(k),), self.doc))
                for k, v in self.value.items()]

    def seq(self, min_len: int = 0, max_len: int | None = None,
            length: int | None = None) -> list[Field]:
        """This field is a list; its members as Fields."""
        v = self.value
        if not isinstance(v, (list, tuple)):
            self.fail(f"must be a list, not {_kind(v)}")
        if length is not None and len(v) != length:
            self.fail(f"must be a list of {length} values, has {len(v)}")
        if len(v) < min_len:
            self.fail("must be a non-empty list" if min_len == 1
                      else f"must have at least {min_len} entries, has {len(v)}")
        if max_len is not None and len(v) > max_len:
            self.fail(f"must have at most {max_len} entries, has {len(v)}")
        return [Field(x, self.path + (i,), self.doc) for i, x in enumerate(v)]

    # --- scalars ----------------------------------------------------------------------------
    def num(self, gt=None, ge=None, lt=None, le=None, unit: str = "",
            finite: bool = True) -> float:
        """A real number (not a bool or a string), finite unless ``finite=False``, within the
        bounds given."""
        v = self.value
        if isinstance(v, bool) or not isinstance(v, _NUMBER):
            self.fail(f"must be a number{_u(unit)}, not {_kind(v)}")
        try:
            x = float(v)
        except OverflowError:
            self.fail(f"must be a finite number{_u(unit)}")
        if math.isnan(x) or (finite and math.isinf(x)):
            self.fail(f"must be a finite number{_u(unit)}, not "
                      f"{'NaN' if math.isnan(x) else 'infinite'}")
        for bound, ok, op in ((gt, lambda b: x > b, ">"), (ge, lambda b: x >= b, ">="),
                              (lt, lambda b: x < b, "<"), (le, lambda b: x <= b, "<=")):
            if bound is not None and not ok(bound):
                self.fail(f"must be a number {op} {bound:g}{_u(unit)}")
        return x

    def int(self, ge=None, le=None) -> int:
        v = self.value
        if isinstance(v, (float, np.floating)) and math.isfinite(v) and v == round(v):
            v = round(v)  # 640.0 is an integer written as a float
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            self.fail(f"must be an integer, not {_kind(v)}")
        if (ge is not None and v < ge) or (le is not None and v > le):
            self.fail(f"must be an integer in [{ge}, {le}]")
        return int(v)

    def str(self, max_len: int = 1000, choices: Iterable[str] | None = None) -> str:
        v = self.value
        if not isinstance(v, str):
            self.fail(f"must be a text, not {_kind(v)}")
        if len(v) > max_len:
            self.fail(f"must be at most {max_len} characters, has {len(v)}")
        if choices is not None and v not in set(choices):
            self.fail(f"must be one of {', '.join(choices)}")
        return v

    def text(self, max_len: int = 10_000) -> str:
        """Free text (description, source): a string or a number written as one."""
        if isinstance(self.value, _NUMBER) and not isinstance(self.value, bool):
            return str(self.value)
        return self.str(max_len)

    def finite_tree(self) -> Field:
        """Free-form data (e.g. ``meta``): every number in it must be finite."""
        stack = [self]
        while stack:
            f = stack.pop()
            v = f.value
            if isinstance(v, float) and not math.isfinite(v):
                f.fail("must be a finite number (JSON has no NaN or infinity)")
            if isinstance(v, dict):
                stack += [Field(x, f.path + (str(k),), f.doc) for k, x in v.items()]
            elif isinstance(v, (list, tuple)):
                stack += [Field(x, f.path + (i,), f.doc) for i, x in enumerate(v)]
        return self

    def vec(self, n: int, **rules) -> tuple[float, ...]:
        """A list of exactly ``n`` numbers, each obeying ``rules`` (as :meth:`num`)."""
        return tuple(f.num(**rules) for f in self.seq(length=n))


def _u(unit: str) -> str:
    return f" ({unit})" if unit else ""


def _kind(v) -> str:
    if v is None:
        return "empty (null)"
    if isinstance(v, str):
        return f"the text {v[:40]!r}"
    return {dict: "a mapping", list: "a list", tuple: "a list", bool: f"the boolean {v}"}.get(
        type(v), f"a {type(v).__name__}")


# ----------------------------------------------------------------------------- YAML ----------
def load_yaml(text: str, where: str, error: type[RlpfDockError] = ModelError
              ) -> tuple[object, dict[tuple, int]]:
    """Safely parse one YAML document: (data, line of each field path). Rejects documents
    nested deeper than MAX_DEPTH, recursive aliases, more than MAX_NODES nodes after alias
    expansion and duplicate keys, with ``error`` naming the line."""
    _check_events(text, where, error)
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as e:
        raise _yaml_error(e, where, error) from e
    if node is None:
        return None, {}
    lines = _node_lines(node, where, error)
    loader = yaml.SafeLoader("")
    try:
        return loader.construct_document(node), lines
    except yaml.YAMLError as e:
        raise _yaml_error(e, where, error) from e
    finally:
        loader.dispose()


def _yaml_error(e: yaml.YAMLError, where: str, error) -> RlpfDockError:
    mark = getattr(e, "problem_mark", None)
    line = f":{mark.line + 1}" if mark is not None else ""
    problem = getattr(e, "problem", None) or str(e).splitlines()[0]
    return error(f"{where}{line}: not valid YAML: {problem}")


def _check_events(text: str, where: str, error) -> None:
    """Depth and size limits on the event stream (PyYAML's composer recurses per level)."""
    depth = count = docs = 0
    try:
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > MAX_DEPTH:
                    raise error(f"{where}:{ev.start_mark.line + 1}: YAML nested deeper than "
                                f"{MAX_DEPTH} levels")
            elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
            elif isinstance(ev, yaml.DocumentStartEvent):
                docs += 1
                if docs > 1:
                    raise error(f"{where}:{ev.start_mark.line + 1}: more than one YAML document")
            count += 1
            if count > MAX_NODES:
                raise error(f"{where}: more than {MAX_NODES} YAML nodes")
    except yaml.YAMLError as e:
        raise _yaml_error(e, where, error) from e


def _node_lines(root: yaml.Node, where: str, error) -> dict[tuple, int]:
    """Line of each field path, walking the node graph without recursion; aliases are
    expanded (counted against MAX_NODES), recursive ones and duplicate keys rejected."""
    lines: dict[tuple, int] = {}
    stack = [(root, (), frozenset())]
    count = 0
    while stack:
        node, path, above = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise error(f"{where}: more than {MAX_NODES} YAML nodes after expanding aliases")
        line = node.start_mark.line + 1
        lines.setdefault(path, line)
        if id(node) in above:
            raise error(f"{where}:{line}: {path_name(path) or 'document'}: a YAML alias refers "
                        "to an enclosing node (recursive structure)")
        inner = above | {id(node)}
        if isinstance(node, yaml.MappingNode):
            seen: set = set()
            for k, v in node.value:
                key = k.value if isinstance(k, yaml.ScalarNode) else None
                if key is not None and key != "<<":
                    if key in seen:
                        raise error(f"{where}:{k.start_mark.line + 1}: "
                                    f"{path_name(path + (key,))}: duplicate key")
                    seen.add(key)
                stack.append((v, path + (key,) if key not in (None, "<<") else path, inner))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, path + (i,), inner) for i, v in enumerate(node.value))
    return lines
