"""``rlpf-dock bench fuzz [--cases N]``: a seeded adversarial campaign over every input class.

Each input class has a hypothesis strategy of *cases*: a valid document (a shipped model file, a
simulated scan, a scene) with one mutation - a field removed or replaced by a value that breaks
the rule the README / the schema states (NaN, inf, a text, a list, a bool, a huge integer, a
wrong sign, an unknown field), or a structural attack on the file (deep nesting, recursive or
exponential YAML aliases, duplicate keys, bytes that are not UTF-8, a decompression bomb). The
oracle is this module's own table of documented rules, not the loaders'. Every case is run
through the loader and classified: accepted, rejected with a typed
:class:`models.errors.RlpfDockError` (naming the mutated field where it has one), or escaped as
another exception; a case that breaks a rule and is accepted is *silently accepted*.

The same strategies drive the property tests (``tests/test_bad_input_properties.py``), with few
examples and a fixed seed; this bench runs them longer and prints the table.
"""

from __future__ import annotations

import copy
import io
import json
import math
import os
import re
import resource
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from models.errors import RlpfDockError
from models.loader import DATA_DIR

BAD_NUMBERS = (math.nan, math.inf, -math.inf, "a", "1.5", [], {}, True, 10**400, [1.0, 2.0])


@dataclass(frozen=True)
class Case:
    """One generated input: what was done, the payload, whether it must be rejected (True),
    accepted (False) or either (None), and the field its error must name."""

    kind: str
    payload: object
    invalid: bool | None
    field: str | None = None


@dataclass
class Outcome:
    case: Case
    status: str  # "accepted", "rejected", "uncaught", "overwritten" (an output lost)
    message: str = ""

    @property
    def silently_accepted(self) -> bool:
        return self.status == "accepted" and self.case.invalid is True

    @property
    def field_missing(self) -> bool:
        """Rejected, but the message does not name the mutated field."""
        f = self.case.field
        if self.status != "rejected" or f is None:
            return False
        return f not in self.message and re.sub(r"(\[\d+\])+$", "", f) not in self.message


# ----------------------------------------------------------------------- documents ----------
def leaves(d, path=()) -> list[tuple]:
    """Paths of the numeric leaves of a nested dict/list."""
    if isinstance(d, dict):
        return [p for k, v in d.items() for p in leaves(v, path + (k,))]
    if isinstance(d, list):
        return [p for i, v in enumerate(d) for p in leaves(v, path + (i,))]
    return [path] if isinstance(d, (int, float)) and not isinstance(d, bool) else []


def name_of(path: tuple) -> str:
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else str(k))
    return out


def put(d, path: tuple, value):
    d = copy.deepcopy(d)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return d


def delete(d, path: tuple):
    d = copy.deepcopy(d)
    node = d
    for k in path[:-1]:
        node = node[k]
    del node[path[-1]]
    return d


def matches(path: tuple, patterns: tuple[str, ...], elements: bool = True) -> bool:
    """``path`` is one of ``patterns`` ('[*]' for any index), or (``elements``) inside one of
    them (a list's members, a mapping's fields)."""
    n = re.sub(r"\[\d+\]", "[*]", name_of(path))
    return any(n == p or (elements and n.startswith((p + "[", p + "."))) for p in patterns)


@dataclass(frozen=True)
class Rules:
    """The documented rules of one schema: required fields, fields that must be > 0 / >= 0,
    integer fields, text fields with a fixed set of values."""

    required: tuple[str, ...]
    positive: tuple[str, ...] = ()
    nonneg: tuple[str, ...] = ()
    integers: tuple[str, ...] = ()
    choices: tuple[str, ...] = ()
    strict: bool = True  # unknown fields are errors
    free: tuple[str, ...] = ()  # free-form fields (any JSON value but NaN / infinity)


def document_cases(base: dict, rules: Rules) -> st.SearchStrategy[Case]:
    """Cases from one valid document: itself, and one mutation of it."""
    paths = [p for p in leaves(base) if not matches(p, rules.free)]
    required = [p for p in _all_paths(base) if matches(p, rules.required, False)]
    optional = [p for p in _all_paths(base) if not matches(p, rules.required) and p
                and not isinstance(p[-1], int)]
    signed = [p for p in paths if matches(p, rules.positive + rules.nonneg)]
    ints = [p for p in paths if matches(p, rules.integers)]
    choice = [p for p in _all_paths(base) if matches(p, rules.choices)]

    def bad_number(p, v):
        return Case(f"number -> {_short(v)}", put(base, p, v), True, name_of(p))

    def bad_sign(p, v):
        must = matches(p, rules.positive) or v < 0
        return Case(f"sign -> {v}", put(base, p, v), True if must else None, name_of(p))

    out = [st.just(Case("valid", base, False))]
    if paths:
        out.append(st.builds(bad_number, st.sampled_from(paths), st.sampled_from(BAD_NUMBERS)))
    if signed:
        out.append(st.builds(bad_sign, st.sampled_from(signed),
                             st.sampled_from((0, 0.0, -1, -1e-9, -1e300))))
    if ints:
        out.append(st.builds(lambda p: Case("integer -> 2.5", put(base, p, 2.5), True,
                                            name_of(p)), st.sampled_from(ints)))
    if required:
        out.append(st.builds(lambda p: Case("required removed", delete(base, p), True,
                                            name_of(p)), st.sampled_from(required)))
    if optional:
        out.append(st.builds(lambda p: Case("optional removed", delete(base, p), None),
                             st.sampled_from(optional)))
    if choice:
        out.append(st.builds(lambda p: Case("choice -> 'x'", put(base, p, "no-such"), True,
                                            name_of(p)), st.sampled_from(choice)))
    if rules.strict:
        out.append(st.just(Case("unknown field", {**base, "no_such_field": 1}, True,
                                "no_such_field")))
    out.append(st.builds(lambda p, v: Case(f"container -> {_short(v)}", put(base, p, v), True,
                                           name_of(p)),
                         st.sampled_from([p for p in required if len(p) == 1] or [("x",)]),
                         st.sampled_from((None, [[[]]], {"a": {}}))))
    return st.one_of(*out)


def _all_paths(d, path=()) -> list[tuple]:
    out = [path]
    if isinstance(d, dict):
        out += [p for k, v in d.items() for p in _all_paths(v, path + (k,))]
    elif isinstance(d, list):
        out += [p for i, v in enumerate(d) for p in _all_paths(v, path + (i,))]
    return out


def _short(v) -> str:
    s = repr(v)
    return s if len(s) < 20 else s[:16] + "..."


# ----------------------------------------------------------------------- YAML files ---------
YAML_ATTACKS = {  # text: every one must be rejected
    "deep nesting": "a: " + "[" * 3000 + "]" * 3000 + "\n",
    "recursive alias": "name: &a [*a]\n",
    "exponential aliases": "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)),
    "duplicate key": None,  # the document with its first key repeated
    "not UTF-8": b"name: \xff\xfe\n",
    "empty": "",
    "a list": "- 1\n- 2\n",
    "two documents": None,
    "python tag": "name: !!python/object/apply:os.system [echo hi]\n",
    "unclosed": "name: [1, 2\n",
}


def yaml_cases(base: dict, rules: Rules) -> st.SearchStrategy[Case]:
    """Document mutations written as YAML, and structural attacks on the text."""
    text = yaml.safe_dump(base, sort_keys=False)
    first = next(iter(base))
    attacks = dict(YAML_ATTACKS)
    attacks["duplicate key"] = text + yaml.safe_dump({first: base[first]})
    attacks["two documents"] = text + "---\n" + text
    docs = document_cases(base, rules).map(
        lambda c: Case(c.kind, yaml.safe_dump(c.payload, sort_keys=False), c.invalid, c.field))
    return st.one_of(docs, st.sampled_from(sorted(attacks)).map(
        lambda k: Case(f"yaml: {k}", attacks[k], True)))


def _write(tmp: Path, name: str, payload) -> Path:
    p = tmp / name
    p.write_bytes(payload if isinstance(payload, bytes) else str(payload).encode())
    return p


def _yaml_loader(kind: str, load: Callable[[str], object]):
    def run(case: Case, tmp: Path):
        return load(str(_write(tmp, f"{kind}.yaml", case.payload)))
    return run


# ----------------------------------------------------------------------- input classes ------
def _shipped(kind: str, stem: str) -> dict:
    return yaml.safe_load((DATA_DIR / kind / f"{stem}.yaml").read_text())


SCANNER = Rules(required=("name", "angle_min", "angle_increment", "num_beams", "scan_rate_hz",
                          "range_min", "range_max"),
                positive=("angle_increment", "scan_rate_hz", "range_max", "num_beams"),
                nonneg=("range_min", "beam_divergence", "noise.range_sigma",
                        "noise.quantization", "noise.mixed_pixel_prob", "noise.dropout_prob",
                        "noise.mixed_pixel_min_gap"),
                integers=("num_beams",))
CAMERA = Rules(required=("name", "resolution", "intrinsics", "X_LC", "intrinsics.fx",
                         "intrinsics.fy", "intrinsics.cx", "intrinsics.cy", "X_LC.xyz",
                         "X_LC.rpy"),
               positive=("resolution", "intrinsics.fx", "intrinsics.fy", "intrinsics.cx",
                         "intrinsics.cy", "frame_rate_hz"),
               nonneg=("noise.read_sigma", "noise.shot_gain", "noise.vignetting",
                       "noise.psf_sigma"),
               integers=("resolution",))
VEHICLE = Rules(required=("name", "mass", "yaw_inertia", "com_x", "com_height", "wheelbase",
                          "front_track", "forks", "body_outline", "steer", "longitudinal",
                          "tires", "forks.heel_x", "forks.length", "forks.width",
                          "forks.thickness", "forks.spacing", "steer.delta_max",
                          "steer.rate_max", "steer.tau", "longitudinal.speed_max",
                          "longitudinal.docking_speed_max", "longitudinal.accel_max",
                          "longitudinal.decel_max", "longitudinal.lateral_accel_max",
                          "tires.B", "tires.C", "tires.mu", "tires.E",
                          "tires.relaxation_length"),
                positive=("mass", "yaw_inertia", "com_x", "com_height", "wheelbase",
                          "front_track", "forks", "steer", "longitudinal", "tires.B",
                          "tires.C", "tires.mu", "tires.relaxation_length"))
PALLET = Rules(required=("name", "blocks", "faces", "blocks[*].center", "blocks[*].size",
                         "blocks[*].z", "boards[*].center", "boards[*].size", "boards[*].z",
                         "faces.800.X_BP", "faces.1200.X_BP"),
               positive=("blocks[*].size", "boards[*].size", "body"),
               nonneg=("blocks[*].z", "boards[*].z", "appearance.color_rgb"))
SCENE = Rules(required=("name", "pallets[*].model", "pallets[*].X_WP", "obstacles[*].kind",
                        "obstacles[*].solids", "obstacles[*].solids[*].shape",
                        "obstacles[*].solids[*].X_WS", "obstacles[*].solids[*].size"),
              positive=("laser_height", "obstacles[*].solids[*].size"),
              nonneg=("seed", "obstacles[*].solids[*].color_rgb"),
              integers=("seed",),
              choices=("lighting", "obstacles[*].kind", "obstacles[*].solids[*].shape"))
SCAN = Rules(required=("angle_min", "angle_increment", "range_min", "range_max", "ranges"),
             positive=("angle_increment", "range_max"),
             nonneg=("range_min", "ranges", "time_increment", "scan_time"), free=("meta",))


def scan_base() -> dict:
    rng = np.random.default_rng(0)
    r = [round(float(v), 3) for v in rng.uniform(0.5, 8.0, 24)]
    r[5] = None
    return {"angle_min": -1.0, "angle_max": -1.0 + 23 * 0.02, "angle_increment": 0.02,
            "range_min": 0.1, "range_max": 30.0, "ranges": r, "intensities": [1.0] * 24,
            "stamp": 12.5, "frame_id": "laser", "time_increment": 0.0, "scan_time": 0.08,
            "meta": {"seed": 1}}


def scene_base() -> dict:
    from sim.scenarios import build_scenario

    d = build_scenario("single-pallet", 0).to_dict()
    d["obstacles"] = d["obstacles"][:2]
    return json.loads(json.dumps(d))


def _json_text(c: Case) -> Case:
    """A document case as JSON text (inf/NaN become the tokens JSON has no place for, huge
    integers their digits, 1e999 a number that overflows a float)."""
    p = c.payload
    text = json.dumps(p, allow_nan=True) if not isinstance(p, (str, bytes)) else p
    return Case(c.kind, text, c.invalid, c.field)


JSON_ATTACKS = {"deep nesting": "[" * 100_000 + "]" * 100_000, "not UTF-8": b'{"a": "\xff"}',
                "empty": "", "a list": "[1, 2]", "huge number": '{"angle_min": 1e999}',
                "NaN token": '{"angle_min": NaN}', "unclosed": '{"ranges": [1, 2'}


def json_cases(base: dict, rules: Rules) -> st.SearchStrategy[Case]:
    return st.one_of(document_cases(base, rules).map(_json_text),
                     st.sampled_from(sorted(JSON_ATTACKS)).map(
                         lambda k: Case(f"json: {k}", JSON_ATTACKS[k], True)))


def _scan_json(case: Case, tmp: Path):
    from rlpf.laserscan import read_scan

    return read_scan(_write(tmp, "scan.json", case.payload))


def jsonl_cases(base: dict) -> st.SearchStrategy[Case]:
    """Three good lines and one bad one (the error must name the file and the bad line)."""
    good = json.dumps(base)

    def build(c: Case, where: int) -> Case:
        body = c.payload.decode("latin-1") if isinstance(c.payload, bytes) else c.payload
        if c.invalid is not True or not body.strip():
            return Case(c.kind, "\n".join([good] * 3) + "\n", False)
        lines = [good] * 3
        lines.insert(where, body.replace("\n", " "))
        return Case(f"jsonl: {c.kind}", "\n".join(lines) + "\n", True, f":{where + 1}")

    return st.builds(build, json_cases(base, SCAN), st.integers(0, 3))


def _scan_jsonl(case: Case, tmp: Path):
    from rlpf.laserscan import read_scans

    return list(read_scans(_write(tmp, "scans.jsonl", case.payload)))


def laserscan_cases() -> st.SearchStrategy[Case]:
    """Keyword arguments of LaserScan (the Python API)."""
    base = {"angle_min": -1.0, "angle_increment": 0.02, "range_min": 0.1, "range_max": 30.0,
            "ranges": np.linspace(1.0, 5.0, 24), "stamp": 0.0, "time_increment": 0.0,
            "scan_time": 0.1}
    scalars = [k for k in base if k != "ranges"]
    bad_ranges = [np.zeros((3, 4)), np.zeros(0), "abc", [1.0, "x"], np.full(24, -1.0),
                  np.arange(400_000.0), None, {"a": 1}]

    def scalar(k, v):
        return Case(f"{k} -> {_short(v)}", {**base, k: v}, True, k)

    signed = st.builds(lambda k, v: Case(f"{k} -> {v}", {**base, k: v}, True, k),
                       st.sampled_from(["angle_increment", "range_min", "time_increment",
                                        "scan_time"]), st.just(-1.0))
    return st.one_of(
        st.just(Case("valid", base, False)),
        st.builds(scalar, st.sampled_from(scalars),
                  st.sampled_from((math.nan, math.inf, -math.inf, "a", None, [1.0]))),
        signed,
        st.builds(lambda r: Case("ranges", {**base, "ranges": r}, True, "ranges"),
                  st.sampled_from(bad_ranges)),
        st.builds(lambda r: Case("intensities", {**base, "intensities": r}, True,
                                 "intensities"),
                  st.sampled_from([np.ones(3), np.full(24, np.nan), "x"])),
        st.just(Case("range_max <= range_min", {**base, "range_min": 5.0, "range_max": 5.0},
                     True, "range_max")),
        st.just(Case("frame_id", {**base, "frame_id": 3}, True, "frame_id")))


def _laserscan(case: Case, tmp: Path):
    from rlpf.laserscan import LaserScan

    return LaserScan(**case.payload)


def _png(w: int, h: int, channels: int = 3, depth=np.uint8) -> bytes:
    import cv2

    img = np.zeros((h, w, channels) if channels > 1 else (h, w), depth)
    return cv2.imencode(".png", img)[1].tobytes()


def _png_bomb(w: int, h: int) -> bytes:
    """A valid PNG header claiming w x h px with a tiny (truncated) body."""
    import struct
    import zlib

    def chunk(t: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + t + data + struct.pack(
            ">I", zlib.crc32(t + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    body = zlib.compress(b"\0" * 10_000, 9)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(
        b"IEND", b"")


def image_cases() -> st.SearchStrategy[Case]:
    good = _png(64, 48)
    return st.one_of(
        st.sampled_from([Case("valid png", good, False),
                         Case("grey png", _png(64, 48, 1), False),
                         Case("16-bit png", _png(32, 32, 3, np.uint16), False),
                         Case("rgba png", _png(32, 32, 4), False),
                         Case("empty", b"", True),
                         Case("text", b"hello, not an image\n", True),
                         Case("bomb 60000x60000", _png_bomb(60000, 60000), True),
                         Case("bomb 20000x20000", _png_bomb(20000, 20000), True),
                         Case("zero width", _png_bomb(0, 10), True)]),
        st.builds(lambda n: Case(f"truncated at {n}", good[:n], True),
                  st.integers(1, len(good) - 1)),
        st.builds(lambda b: Case("random bytes", b, True), st.binary(min_size=1, max_size=400)),
        st.builds(lambda i, b: Case("flipped byte", good[:i] + bytes([b]) + good[i + 1:],
                                    None), st.integers(0, len(good) - 1), st.integers(0, 255)))


def _image(case: Case, tmp: Path):
    from rlpf.image_io import read_image

    return read_image(_write(tmp, "image.png", case.payload))


def _scene(case: Case, tmp: Path):
    from sim.world import Scene

    return Scene.load(_write(tmp, "scene.json", case.payload))


@dataclass(frozen=True)
class InputClass:
    name: str
    cases: Callable[[], st.SearchStrategy[Case]]
    run: Callable[[Case, Path], object]


def input_classes() -> dict[str, InputClass]:
    from models.camera import load_camera
    from models.pallet import load_pallet
    from models.scanner import load_scanner
    from models.vehicle import load_vehicle

    sb = scan_base()
    return {c.name: c for c in [
        InputClass("scan JSON", lambda: json_cases(sb, SCAN), _scan_json),
        InputClass("scan JSONL", lambda: jsonl_cases(sb), _scan_jsonl),
        InputClass("LaserScan API", laserscan_cases, _laserscan),
        InputClass("images", image_cases, _image),
        InputClass("pallet YAML", lambda: yaml_cases(_shipped("pallets", "epal"), PALLET),
                   _yaml_loader("pallet", lambda p: load_pallet(p + ":800"))),
        InputClass("scanner YAML", lambda: yaml_cases(_shipped("scanners", "sick-s300"),
                                                      SCANNER),
                   _yaml_loader("scanner", load_scanner)),
        InputClass("vehicle YAML", lambda: yaml_cases(
            _shipped("vehicles", "reference-forklift"), VEHICLE),
            _yaml_loader("vehicle", load_vehicle)),
        InputClass("camera YAML", lambda: yaml_cases(_shipped("cameras", "default-640x480"),
                                                     CAMERA),
                   _yaml_loader("camera", load_camera)),
        InputClass("scene JSON", lambda: json_cases(scene_base(), SCENE), _scene),
    ]}


def run_case(cls: InputClass, case: Case, tmp: Path) -> Outcome:
    """Run one case through its loader and classify the outcome."""
    try:
        result = cls.run(case, tmp)
    except RlpfDockError as e:
        return Outcome(case, "rejected", str(e))
    except Exception as e:  # noqa: BLE001 - what the campaign measures
        return Outcome(case, "uncaught", f"{type(e).__name__}: {str(e)[:200]}")
    return result if isinstance(result, Outcome) else Outcome(case, "accepted")


def campaign(cls: InputClass, cases: int, seed_: int, tmp: Path) -> list[Outcome]:
    """``cases`` generated cases of one class (hypothesis, derandomized by ``seed_``)."""
    out: list[Outcome] = []

    @seed(seed_)
    @settings(max_examples=cases, database=None, deadline=None, derandomize=False,
              suppress_health_check=list(HealthCheck), phases=("generate",))
    @given(cls.cases())
    def one(case: Case) -> None:
        out.append(run_case(cls, case, tmp))

    one()
    return out


# ----------------------------------------------------------------------- CLI ---------------
def cli_campaign(tmp: Path) -> list[Outcome]:
    """Outputs: existing files are never overwritten without --force, unwritable places are a
    clean exit 2, bad arguments exit 2 with a message; nothing escapes main()."""
    import contextlib

    from sim.cli import main

    existing = tmp / "exists.json"
    ro = tmp / "ro"
    ro.mkdir(exist_ok=True)
    ro.chmod(0o555)
    out = []
    argvs = [
        (["scan", "--out", str(existing)], True), (["scan", "--out", str(tmp / "nodir/x.json")],
                                                   True),
        (["scan", "--out", str(tmp)], True), (["scan", "--out", str(ro / "x.json")], True),
        (["scan", "--out", str(tmp / "a.json"), "--png", str(existing)], True),
        (["scenario", "show", "single-pallet", "--out", str(existing)], True),
        (["render", "--out", str(existing)], True),
        (["bench", "docking", "--quick", "--out", str(existing)], True),
        (["bench", "docking", "--quick", "--trials", "0"], True),
        (["bench", "fuzz", "--cases", "-1"], True),
        (["bench", "docking", "--seeds", "a,b"], True),
        ([], True), (["--help"], False), (["nope"], True), (["scan"], True),
        (["scan", "--seed", "x", "--out", "y"], True), (["scan", "--sensor", str(existing),
                                                        "--out", str(tmp / "b.json")], True),
        (["scan", "--scenario", "nope", "--out", str(tmp / "c.json")], True),
        (["render", "--scenario", str(existing), "--out", str(tmp / "d.png")], True),
        (["render", "--camera", "/dev/null.yaml", "--out", str(tmp / "e.png")], True),
    ]
    if os.geteuid() == 0:  # root writes into read-only directories
        argvs = [a for a in argvs if str(ro) not in " ".join(a[0])]
    for argv, invalid in argvs:
        existing.write_text('{"keep": true}')
        err = io.StringIO()
        case = Case(" ".join(argv)[:60] or "(no arguments)", argv, invalid)
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main(list(argv))
        except SystemExit as e:  # argparse's own exit: what a shell sees (status 2, message)
            code = e.code if isinstance(e.code, int) else 2
        except Exception as e:  # noqa: BLE001
            out.append(Outcome(case, "uncaught", f"{type(e).__name__}: {e}"))
            continue
        kept = existing.read_text() == '{"keep": true}'
        half = [p.name for p in tmp.glob("*.tmp")] + [p.name for p in tmp.glob(".*.tmp")]
        if not kept or half:
            out.append(Outcome(case, "overwritten", f"output overwritten or left half: {half}"))
        elif invalid and (code != 2 or not err.getvalue().strip()):
            out.append(Outcome(case, "accepted", f"exit {code}, stderr {err.getvalue()!r}"))
        else:
            out.append(Outcome(case, "rejected" if code else "accepted", err.getvalue()))
    ro.chmod(0o755)
    return out


VALID = {"scenario": ("single-pallet", "two-pallets", "random:single"),
         "sensor": ("s300", "nanoscan3"), "seed": ("0", "7", str(2**63 - 1))}
BAD = {"scenario": ("nope", "random:nope", "", "../x", "single-pallet\n"),
       "sensor": ("lms9", "", "/dev/null.yaml", "EXISTING"), "seed": ("-1", "x", "1e3", "")}
OUTS = ("new", "new", "existing", "missing dir", "directory", "empty")


def cli_cases() -> st.SearchStrategy[Case]:
    """argv of the cheap commands (scenario show, scan, render with a bad argument) from pools
    of valid and invalid values; whether it must fail is decided from the pools."""
    def arg(key: str):
        return st.one_of(st.sampled_from(VALID[key]).map(lambda v: (v, True)),
                         st.sampled_from(BAD[key]).map(lambda v: (v, False)))

    def build(cmd, scen, sensor, seed_, out, force, png):
        argv = {"show": ["scenario", "show", scen[0]], "scan": ["scan", "--scenario", scen[0],
                                                                "--sensor", sensor[0]],
                "render": ["render", "--scenario", scen[0], "--no-shadows"]}[cmd]
        argv += ["--seed", seed_[0], "--out", out]
        ok = scen[1] and seed_[1] and (sensor[1] or cmd != "scan") and \
            out in ("new",) + (("existing",) if force else ())
        if cmd == "scan" and png is not None:
            argv += ["--png", png]
            ok = ok and png in ("new",) + (("existing",) if force else ()) and (
                png == "new" or png != out)
        if cmd == "render" and ok:  # a full render is slow: keep render cases invalid
            argv[-1], ok = "directory", False
        argv += ["--force"] if force else []
        return Case(" ".join(argv)[:70], argv, not ok)

    return st.builds(build, st.sampled_from(("show", "scan", "scan", "render")),
                     arg("scenario"), arg("sensor"), arg("seed"), st.sampled_from(OUTS),
                     st.booleans(), st.one_of(st.none(), st.sampled_from(OUTS)))


def run_cli_case(case: Case, tmp: Path) -> Outcome:
    """Run ``rlpf-dock`` in-process on the case's argv (the symbolic paths made real) and
    classify: an exception escaping main, an output overwritten without --force or left half
    written, an invalid argv that exits 0 or without a message, a valid one that fails."""
    import contextlib
    import uuid

    from sim.cli import main

    existing = tmp / "existing.json"
    existing.write_text('{"keep": true}')
    paths = {"new": None, "existing": str(existing), "missing dir": str(tmp / "no/x.json"),
             "directory": str(tmp), "empty": "", "EXISTING": str(existing)}
    argv = []
    for a in case.payload:
        if a == "new":
            a = str(tmp / f"out-{uuid.uuid4().hex[:8]}.json")
        argv.append(paths[a] if a in paths else a)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 2
    except Exception as e:  # noqa: BLE001 - what the campaign measures
        return Outcome(case, "uncaught", f"{type(e).__name__}: {str(e)[:200]}")
    half = [p.name for p in tmp.glob(".*.tmp")]
    if (existing.read_bytes() != b'{"keep": true}' and "--force" not in argv) or half:
        return Outcome(case, "overwritten", f"exit {code}; half files {half}")
    if code == 0:
        return Outcome(case, "accepted", err.getvalue())
    if not err.getvalue().strip() or code != 2:
        return Outcome(case, "uncaught", f"exit {code} with stderr {err.getvalue()!r}")
    return Outcome(case, "rejected", err.getvalue())


def summarize(name: str, outcomes: list[Outcome]) -> list:
    n = len(outcomes)
    unc = sum(o.status == "uncaught" for o in outcomes)
    sil = sum(o.silently_accepted for o in outcomes)
    rej = sum(o.status == "rejected" for o in outcomes)
    valid_rejected = sum(o.status == "rejected" and o.case.invalid is False for o in outcomes)
    no_field = sum(o.field_missing for o in outcomes)
    kinds = len({o.case.kind for o in outcomes})
    lost = sum(o.status == "overwritten" for o in outcomes)
    return [name, n, kinds, unc, sil, lost, rej, valid_rejected, no_field]


def main(quick: bool = False, seed: int = 0, out: str | None = None,
         cases: int | None = None) -> int:
    from sim.bench.common import table, write_json

    n = cases if cases is not None else (300 if quick else 2000)
    classes = input_classes()
    per = max(1, n // len(classes))
    rows, failures = [], []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for cls in classes.values():
            res = campaign(cls, per, seed, tmp)
            rows.append(summarize(cls.name, res))
            failures += [(cls.name, o) for o in res
                         if o.status == "uncaught" or o.silently_accepted or o.field_missing]
        res = cli_campaign(tmp)
        clis = InputClass("CLI argv", cli_cases, run_cli_case)
        res += campaign(clis, max(20, per // 4), seed, tmp)
        rows.append(summarize("CLI argv / outputs", res))
        failures += [("CLI", o) for o in res
                     if o.status in ("uncaught", "overwritten") or o.silently_accepted]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    total = ["total"] + [sum(r[i] for r in rows) for i in range(1, len(rows[0]))]
    table(f"bench fuzz: {total[1]} cases, seed {seed} ({time.perf_counter() - t0:.0f} s)",
          ["input class", "tried", "kinds", "uncaught", "silently accepted",
           "outputs lost", "rejected", "valid rejected", "error without field"], rows + [total],
          note=f"peak memory of the whole run (max RSS): {peak_mb:.0f} MB (limit 500 MB)")
    for name, o in failures[:60]:
        print(f"  {name}: {o.status}: {o.case.kind} (field {o.case.field}): {o.message}")
    write_json(out, {"rows": rows, "total": total, "peak_rss_mb": peak_mb,
                     "failures": [(n_, o.case.kind, o.status, o.message)
                                  for n_, o in failures]})
    ok = not failures and peak_mb < 500
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1
