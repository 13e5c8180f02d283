"""Laser scans in the sensor_msgs/LaserScan convention, and their JSON file format.

Beam i points at ``angle_min + i * angle_increment`` (rad, counter-clockwise from x_L) in the
laser frame L (x forward, y left). Ranges are in m. Following REP 117, a beam with no return is
``+inf``; in JSON files it is written ``null`` (JSON has no inf or NaN). A valid beam has a
finite range in [range_min, range_max]; other beams (NaN, inf, out of limits) are dropped from
the points and counted. Negative ranges are not a measurement and make the scan invalid.

File format: one scan per ``.json`` file, an object with the fields ``angle_min``,
``angle_increment`` (> 0), ``range_min``, ``range_max``, ``ranges`` (numbers or null) and
optionally ``angle_max``, ``intensities`` (same length as ranges), ``stamp`` (s),
``frame_id``, ``time_increment``, ``scan_time``, ``meta``; ``.jsonl`` files hold one such
object per line. Every number must be finite; a bad file raises InvalidScanError naming the file
(and the line of a ``.jsonl``), the field, the value and the rule. Limits: MAX_SCAN_BYTES per
``.json`` file and per ``.jsonl`` line, MAX_BEAMS beams.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models.errors import InvalidScanError
from models.files import MB, read_bounded, write_atomic
from models.schema import Doc, Field

REQUIRED = ("angle_min", "angle_increment", "range_min", "range_max", "ranges")
OPTIONAL = ("angle_max", "intensities", "stamp", "frame_id", "time_increment", "scan_time",
            "meta")
MAX_SCAN_BYTES = 16 * MB  # one .json scan file, or one line of a .jsonl
MAX_BEAMS = 100_000
_SCALARS = {  # field: rule of LaserScan and of scan files
    "angle_min": {"ge": -4 * math.pi, "le": 4 * math.pi, "unit": "rad"},
    "angle_increment": {"gt": 0.0, "le": math.pi, "unit": "rad, counter-clockwise"},
    "range_min": {"ge": 0.0, "unit": "m"},
    "range_max": {"unit": "m"},
    "stamp": {"unit": "s"},
    "time_increment": {"ge": 0.0, "unit": "s"},
    "scan_time": {"ge": 0.0, "unit": "s"},
}


@dataclass(frozen=True)
class LaserScan:
    """One 2D laser scan (sensor_msgs/LaserScan fields; SI units)."""

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    intensities: np.ndarray | None = None
    stamp: float = 0.0
    frame_id: str = "laser"
    time_increment: float = 0.0
    scan_time: float = 0.0
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        f = Doc("LaserScan", InvalidScanError).root(self.__dict__)
        for k, rule in _SCALARS.items():
            if k == "range_max":
                rule = {"gt": self.range_min, "unit": "m, above range_min"}
            object.__setattr__(self, k, f[k].num(**rule))
        f["frame_id"].str(200)
        f["meta"].mapping()
        try:
            r = np.array(self.ranges, dtype=float)
        except (TypeError, ValueError, OverflowError):
            f["ranges"].fail("must be a 1D array of ranges (m)", value=type(self.ranges))
        if r.ndim != 1 or not 0 < r.size <= MAX_BEAMS:
            f["ranges"].fail(f"must be a non-empty 1D array of at most {MAX_BEAMS} ranges",
                             value=f"shape {r.shape}")
        if (r.size - 1) * self.angle_increment > 2 * np.pi + 1e-9:
            f["ranges"].fail(f"{r.size} beams of {self.angle_increment} rad span more than a "
                             "full turn", value=f"{r.size} beams")
        with np.errstate(invalid="ignore"):
            neg = np.flatnonzero(r < 0)
        if neg.size:
            i = int(neg[0])
            Field(r[i], ("ranges", i), f.doc).fail("negative range: ranges must be >= 0")
        r.setflags(write=False)
        object.__setattr__(self, "ranges", r)
        if self.intensities is not None:
            try:
                it = np.array(self.intensities, dtype=float)
            except (TypeError, ValueError, OverflowError):
                f["intensities"].fail("must be an array of numbers",
                                      value=type(self.intensities))
            if it.shape != r.shape:
                f["intensities"].fail(f"intensities has {it.size} values but ranges has "
                                      f"{r.size}", value=f"shape {it.shape}")
            if not np.all(np.isfinite(it)):
                i = int(np.flatnonzero(~np.isfinite(it))[0])
                Field(it[i], ("intensities", i), f.doc).fail("must be a finite number")
            it.setflags(write=False)
            object.__setattr__(self, "intensities", it)

    # ---------------------------------------------------------------- geometry -------------
    @property
    def num_beams(self) -> int:
        return int(self.ranges.size)

    @property
    def angle_max(self) -> float:
        return self.angle_min + (self.num_beams - 1) * self.angle_increment

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.num_beams)

    def valid_mask(self) -> np.ndarray:
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """p_LQ (n, 2) of the valid beams (m, laser frame L) and their beam indices."""
        idx = np.flatnonzero(self.valid_mask())
        a = self.angle_min + self.angle_increment * idx
        r = self.ranges[idx]
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1), idx

    def counts(self) -> dict[str, int]:
        """How many beams are valid, no-return (inf), NaN, or outside the range limits."""
        r = self.ranges
        nan = np.isnan(r)
        inf = np.isinf(r)
        fin = ~nan & ~inf
        out = fin & ((r < self.range_min) | (r > self.range_max))
        return {"beams": int(r.size), "valid": int(self.valid_mask().sum()),
                "no_return": int(inf.sum()), "nan": int(nan.sum()), "out_of_limits": int(out.sum())}

    # ---------------------------------------------------------------- construction ----------
    @staticmethod
    def from_spec(spec, ranges: np.ndarray, stamp: float = 0.0, frame_id: str = "laser",
                  meta: dict | None = None) -> LaserScan:
        """A scan of a models.scanner.ScannerSpec with these ranges."""
        r = np.asarray(ranges, dtype=float)
        if r.shape != (spec.num_beams,):
            raise InvalidScanError(
                f"{spec.name} has {spec.num_beams} beams but {r.size} ranges were given")
        return LaserScan(spec.angle_min, spec.angle_increment, spec.range_min, spec.range_max,
                         r, None, stamp, frame_id, 0.0, spec.scan_period, meta or {})

    def to_dict(self) -> dict:
        d = {
            "angle_min": self.angle_min, "angle_max": self.angle_max,
            "angle_increment": self.angle_increment, "range_min": self.range_min,
            "range_max": self.range_max, "time_increment": self.time_increment,
            "scan_time": self.scan_time, "stamp": self.stamp, "frame_id": self.frame_id,
            "ranges": [float(v) if np.isfinite(v) else None for v in self.ranges],
        }
        if self.intensities is not None:
            d["intensities"] = [float(v) for v in self.intensities]
        if self.meta:
            d["meta"] = self.meta
        return d

    @staticmethod
    def from_dict(d: dict, where: str = "scan", line: int | None = None) -> LaserScan:
        """A scan from the mapping of a scan file (``where`` names the file, ``line`` the line
        of a ``.jsonl``); InvalidScanError naming the field, the value and the rule."""
        f = Doc(where, InvalidScanError, line=line).root(d).mapping(REQUIRED + OPTIONAL)
        for k in REQUIRED:
            f[k]  # noqa: B018 - a missing field is named first
        raw = f["ranges"].seq(min_len=1, max_len=MAX_BEAMS)
        for b in raw:
            if b.value is not None and (isinstance(b.value, bool)
                                        or not isinstance(b.value, (int, float))):
                b.fail("not a number (a range in m, or null for no return)")
        ranges = np.array([np.inf if b.value is None else b.num(unit="m") for b in raw])
        if np.any(ranges < 0):
            raw[int(np.flatnonzero(ranges < 0)[0])].fail(
                "negative range: ranges must be >= 0 (m), or null for no return")
        inten = None
        if f.has("intensities"):
            inten = np.array([b.num() for b in f["intensities"].seq(max_len=MAX_BEAMS)])
        sc = {k: (f[k] if k in REQUIRED else f.get(k, 0.0)).num(**_SCALARS[k])
              for k in _SCALARS if k != "range_max"}
        sc["range_max"] = f["range_max"].num(gt=sc["range_min"], unit="m, above range_min")
        try:
            scan = LaserScan(**sc, ranges=ranges, intensities=inten,
                             frame_id=f.get("frame_id", "laser").str(200),
                             meta=f.get("meta", {}).mapping().finite_tree().value)
        except InvalidScanError as e:  # a cross-field rule of LaserScan: name this file
            raise InvalidScanError.at(where, e.field, e.value, e.rule, line) from e
        if f.has("angle_max"):
            a_max = f["angle_max"].num(unit="rad")
            if abs(a_max - scan.angle_max) > 0.5 * scan.angle_increment:
                f["angle_max"].fail(
                    f"angle_max does not match angle_min + (n-1)*angle_increment = "
                    f"{scan.angle_max:.6f} for {scan.num_beams} ranges")
        return scan


def _parse(text: str | bytes, where: str) -> dict:
    try:
        return json.loads(text)  # NaN, Infinity and 1e999 are rejected by the schema
    except json.JSONDecodeError as e:
        raise InvalidScanError(f"{where}: not valid JSON: {e}") from e
    except UnicodeDecodeError as e:
        raise InvalidScanError(f"{where}: not UTF-8 text: {e}") from e
    except (ValueError, RecursionError) as e:  # an integer of > 4300 digits, deep nesting
        raise InvalidScanError(f"{where}: not a valid scan: {str(e)[:200]}") from e


def read_scans(path: str | Path, skip_bad: bool = False,
               bad: list[InvalidScanError] | None = None) -> Iterator[LaserScan]:
    """Scans from a ``.json`` file (one) or a ``.jsonl`` file (one per non-empty line, read line
    by line). With ``skip_bad``, bad lines of a ``.jsonl`` are appended to ``bad`` (their errors
    name file and line) and skipped; otherwise the first one raises."""
    path = Path(path)
    if path.suffix != ".jsonl":
        data = read_bounded(path, MAX_SCAN_BYTES, "scan file", InvalidScanError)
        yield LaserScan.from_dict(_parse(data, str(path)), str(path))
        return
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below, also when the caller stops
    except OSError as e:
        raise InvalidScanError(f"cannot read scan file {path}: {e.strerror or e}") from e
    with f:
        for n, line in enumerate(_lines(f, path), 1):
            if not line.strip():
                continue
            try:
                scan = LaserScan.from_dict(_parse(line, f"{path}:{n}"), str(path), line=n)
            except InvalidScanError as e:
                if not skip_bad:
                    raise
                if bad is not None:
                    bad.append(e)
                continue
            yield scan


def _lines(f, path: Path) -> Iterator[bytes]:
    n = 0
    while True:
        try:
            line = f.readline(MAX_SCAN_BYTES + 1)
        except OSError as e:
            raise InvalidScanError(f"cannot read scan file {path}: {e.strerror or e}") from e
        n += 1
        if not line:
            return
        if len(line) > MAX_SCAN_BYTES:
            raise InvalidScanError(f"{path}:{n}: line longer than the limit of "
                                   f"{MAX_SCAN_BYTES / MB:g} MB")
        yield line


def read_scan(path: str | Path) -> LaserScan:
    scans = list(read_scans(path))
    if len(scans) != 1:
        raise InvalidScanError(f"{path}: expected one scan, found {len(scans)}")
    return scans[0]


def write_scan(scan: LaserScan, path: str | Path, overwrite: bool = False) -> None:
    """Write one scan as JSON (atomically); refuses to replace an existing file unless
    overwrite."""
    write_atomic(path, json.dumps(scan.to_dict(), allow_nan=False), overwrite)
