"""Export of an executed closed-loop run for a vehicle controller: a CSV (one ``name[unit]``
header row, one row per log sample) and a JSON sidecar (``<stem>.json``) that says what every
column is, or one JSON document with both (``--format json``). :func:`read_run` reads either
back and checks the format and its version.

The sidecar states the frames (W world, O odometry = W at the start, V vehicle at the
rear-wheel centre), where the truck started, the sign of the steer angle, the time base,
which columns are setpoints to send, commands, or measured / estimated values, the integer
codes with their names, the vehicle parameters the plans assumed, the outcome and the
controller config. Nothing machine-dependent (no wall or CPU times, no creation date) and no
NaN is written: the same scenario and seed give the same bytes.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, is_dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from docking.dynamics import DELTA, PSI, U, X, Y
from docking.profile import ProfileFormatError, check_writable, sidecar_path
from sim.closed_loop.controller import PHASES

EXEC_FORMAT = "rlpf-dock executed run"
EXEC_FORMAT_VERSION = 2  # 1: docking.profile's sidecar (no frames, codes as floats)

# name, unit, kind, meaning
EXEC_COLUMNS = (
    ("t", "s", "time", "simulated time since the start of the run (time base)"),
    ("delta", "rad", "setpoint", "steer-angle setpoint (delta > 0: the rear wheel turned to "
     "the left, which turns the truck to the right when driving forward)"),
    ("v_delta", "rad/s", "setpoint", "steer-rate setpoint"),
    ("u", "m/s", "setpoint", "forward-speed setpoint of the rear-wheel centre (< 0: reverse)"),
    ("v_delta_cmd", "rad/s", "command", "steer-rate command sent to the steering actuator"),
    ("fx", "N", "command", "drive-force command (< 0: braking or reverse drive)"),
    ("delta_meas", "rad", "measured", "steer-angle encoder"),
    ("u_meas", "m/s", "measured", "wheel-speed odometry"),
    ("x", "m", "estimate", "x of the rear-wheel centre in O (odometry)"),
    ("y", "m", "estimate", "y of the rear-wheel centre in O (odometry)"),
    ("psi", "rad", "estimate", "yaw of V in O, counter-clockwise from O's x axis"),
    ("plan_id", "-", "code", "integer: the plan being tracked (0: none yet)"),
    ("phase", "-", "code", "integer: the controller phase (see codes.phase)"),
)
INTEGER_COLUMNS = ("plan_id", "phase")


def executed_columns(result) -> dict[str, np.ndarray]:
    """The executed run of a :class:`ClosedLoopResult` as columns on its log grid."""
    n = min(len(result.t), len(result.setpoints), len(result.estimates), len(result.commands))
    sp, est, cmd = result.setpoints[:n], result.estimates[:n], result.commands[:n]
    return {"t": result.t[:n], "delta": sp[:, 0], "v_delta": sp[:, 1], "u": sp[:, 2],
            "v_delta_cmd": cmd[:, 0], "fx": cmd[:, 1], "delta_meas": est[:, DELTA],
            "u_meas": est[:, U], "x": est[:, X], "y": est[:, Y], "psi": est[:, PSI],
            "plan_id": np.rint(sp[:, 3]).astype(int), "phase": np.rint(sp[:, 4]).astype(int)}


def run_metadata(result, loop, config: dict | None = None) -> dict:
    """The sidecar's content for a run (``loop``: its ClosedLoop)."""
    cols = executed_columns(result)
    t = cols["t"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    sc = loop.scenario
    X0 = sc.X_WV0
    summary = {k: v for k, v in result.summary().items() if k != "machine"}
    return {
        "format": EXEC_FORMAT, "version": EXEC_FORMAT_VERSION,
        "rows": int(len(t)),
        "time_base": {"column": "t", "unit": "s", "dt": dt,
                      "meaning": "simulated time since the start of the run; one row per "
                                 "log sample (the controller ticks at 50 Hz and holds its "
                                 "setpoints between ticks)"},
        "frames": {
            "W": "world (the scene): x, y on the floor, z up",
            "O": "odometry frame: fixed to the floor, equal to W at the start of the run; the "
                 "truck's pose estimate (x, y, psi) is in O and drifts from the truth",
            "V": "vehicle: origin at the rear-wheel centre (the reference point of x, y, psi,"
                 " u), x towards the forks, y left",
            "start_X_OV": {"x": X0.x, "y": X0.y, "psi": X0.yaw,
                           "meaning": "where the truck started, in O (= W at the start)"},
            "axes": "x forward, y left, yaw counter-clockwise (right-handed, z up)",
        },
        "reference_point": "rear-wheel centre (origin of V): the steered rear wheel's "
                           "contact point",
        "sign_conventions": {
            "delta": "> 0: rear wheel turned to the left, the truck turns to the right "
                     "driving forward (yaw rate = -u tan(delta) / wheelbase)",
            "u": "> 0 forward (forks first), < 0 reverse",
            "fx": "> 0 drives forward",
            "psi": "counter-clockwise"},
        "columns": [{"name": n, "unit": u, "kind": k, "meaning": m}
                    for n, u, k, m in EXEC_COLUMNS],
        "kinds": {"setpoint": "what to send to the truck's low-level controllers",
                  "command": "what this simulation's tracking controller sent",
                  "measured": "sensor values (with their noise)",
                  "estimate": "the controller's state estimate",
                  "code": "integers, names in codes", "time": "the time base"},
        "codes": {"phase": {str(i): str(p) for i, p in enumerate(PHASES)},
                  "plan_id": "0: no plan yet; n: the n-th accepted plan"},
        "vehicle": {"name": loop.spec.name, "plan_params": asdict(loop.ctrl_params),
                    "meaning": "the parameters the plans and the controller assumed (the "
                               "simulated plant's may differ: param_error)"},
        "scenario": sc.description,
        "outcome": summary,
        "config": config or {},
    }


def write_run(result, loop, path: str | Path, *, fmt: str = "csv", force: bool = False,
              config: dict | None = None) -> list[Path]:
    """Write the executed run: ``csv`` (CSV + sidecar) or ``json`` (one document with the
    columns as arrays). Returns the paths written."""
    path = Path(path)
    meta = run_metadata(result, loop, config)
    cols = executed_columns(result)
    if fmt == "json":
        check_writable([path], force)
        doc = {**meta, "data": {n: _plain(cols[n]) for n, *_ in EXEC_COLUMNS}}
        path.write_text(dumps(doc) + "\n")
        return [path]
    meta_path = sidecar_path(path)
    check_writable([path, meta_path], force)
    _write_csv(path, cols)
    meta_path.write_text(dumps({**meta, "csv": path.name}) + "\n")
    return [path, meta_path]


def _write_csv(path: Path, cols: dict) -> None:
    with path.open("w", newline="") as fh:
        wr = csv.writer(fh, lineterminator="\n")
        wr.writerow([f"{n}[{u}]" for n, u, *_ in EXEC_COLUMNS])
        n_rows = len(cols["t"])
        for i in range(n_rows):
            wr.writerow([str(int(cols[n][i])) if n in INTEGER_COLUMNS
                         else repr(float(cols[n][i])) for n, *_ in EXEC_COLUMNS])


def _plain(o):
    """JSON-ready values: NaN / inf become None, numpy and enums plain Python."""
    if isinstance(o, Enum):
        return o.value
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, np.generic):
        return _plain(o.item())
    if is_dataclass(o) and not isinstance(o, type):
        return _plain(asdict(o))
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, (str, int, float, bool)) or o is None:
        return o
    return str(o)


def dumps(doc, indent: int | None = 1) -> str:
    """Strict JSON (no NaN tokens: they are null) of ``doc``."""
    return json.dumps(_plain(doc), indent=indent, allow_nan=False)


def read_run(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """(columns by name, metadata) of an exported run, CSV (with its sidecar) or JSON;
    ProfileFormatError when it is not one or its version is not this reader's."""
    path = Path(path)
    if not path.is_file():
        raise ProfileFormatError(f"exported run not found: {path}")
    if path.suffix == ".json":
        meta = _load_json(path)
        _check_version(path, meta)
        data = meta.pop("data", None)
        if not isinstance(data, dict):
            raise ProfileFormatError(f"{path}: no 'data' section")
        cols = {k: np.array([np.nan if v is None else v for v in vals], dtype=float)
                for k, vals in data.items()}
    else:
        meta_path = sidecar_path(path)
        if not meta_path.is_file():
            raise ProfileFormatError(f"{path}: its sidecar {meta_path.name} is missing")
        meta = _load_json(meta_path)
        _check_version(meta_path, meta)
        cols = _read_csv(path)
    names = [c["name"] for c in meta.get("columns", [])]
    if sorted(names) != sorted(cols):
        raise ProfileFormatError(f"{path}: columns {sorted(cols)} do not match the "
                                 f"sidecar's {sorted(names)}")
    for n in INTEGER_COLUMNS:
        if n in cols:
            cols[n] = cols[n].astype(int)
    return cols, meta


def _load_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ProfileFormatError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(doc, dict):
        raise ProfileFormatError(f"{path}: not a JSON object")
    return doc


def _check_version(path: Path, meta: dict) -> None:
    if meta.get("format") != EXEC_FORMAT:
        raise ProfileFormatError(f"{path}: format {meta.get('format')!r}, expected "
                                 f"{EXEC_FORMAT!r}")
    if meta.get("version") != EXEC_FORMAT_VERSION:
        raise ProfileFormatError(f"{path}: version {meta.get('version')!r}; this reader "
                                 f"reads version {EXEC_FORMAT_VERSION}")


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ProfileFormatError(f"{path}: empty file")
    names = []
    for h in rows[0]:
        if not (h.endswith("]") and "[" in h):
            raise ProfileFormatError(f"{path}: line 1: header {h!r} is not name[unit]")
        names.append(h[:h.index("[")])
    out = np.zeros((len(rows) - 1, len(names)))
    for i, r in enumerate(rows[1:]):
        if len(r) != len(names):
            raise ProfileFormatError(f"{path}: line {i + 2}: {len(r)} values, "
                                     f"{len(names)} columns")
        try:
            out[i] = [float(v) for v in r]
        except ValueError as e:
            raise ProfileFormatError(f"{path}: line {i + 2}: {e}") from None
    return {n: out[:, k] for k, n in enumerate(names)}


def convert_run(src: str | Path, dst: str | Path, *, fmt: str = "csv",
                force: bool = False) -> tuple[str, list[Path]]:
    """Re-write an exported run (read and checked by :func:`read_run`) as ``fmt``; returns
    (its verdict line, the paths written)."""
    cols, meta = read_run(src)
    meta.pop("csv", None)
    dst = Path(dst)
    if fmt == "json":
        check_writable([dst], force)
        doc = {**meta, "data": {n: _plain(cols[n]) for n, *_ in EXEC_COLUMNS}}
        dst.write_text(dumps(doc) + "\n")
        paths = [dst]
    else:
        meta_path = sidecar_path(dst)
        check_writable([dst, meta_path], force)
        _write_csv(dst, cols)
        meta_path.write_text(dumps({**meta, "csv": dst.name}) + "\n")
        paths = [dst, meta_path]
    return str(meta.get("outcome", {}).get("line", "")), paths
