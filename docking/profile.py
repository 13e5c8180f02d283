"""Steer-profile export: CSV on a uniform time grid with a units header, plus a JSON sidecar.

The CSV has one header row of ``name[unit]`` columns and one row per time step:

    t[s], delta[rad], v_delta[rad/s], v_delta_cmd[rad/s], u[m/s], fx[N], x[m], y[m], psi[rad]

``delta`` and ``v_delta`` are the steer angle and steer-rate setpoints (the planned states, cubic
Hermite between knots), ``v_delta_cmd`` the optimal steer-rate command and ``fx`` the drive force
(first-order hold, exactly as optimized), ``u`` the planned forward speed, x, y, psi the planned
rear-wheel pose in the plan's frame R. The sidecar ``<stem>.json`` holds the vehicle parameters,
the pallet pose, T, J and its terms, the solver, status and solve time.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from docking.dynamics import DELTA, FX, PSI, VDCMD, VDELTA, U, VehicleParams, X, Y
from docking.ocp import DockingPlan, plan_summary
from models.errors import OutputError, OutputExistsError, RlpfDockError
from models.vehicle import VehicleSpec

COLUMNS = (("t", "s"), ("delta", "rad"), ("v_delta", "rad/s"), ("v_delta_cmd", "rad/s"),
           ("u", "m/s"), ("fx", "N"), ("x", "m"), ("y", "m"), ("psi", "rad"))
FORMAT_VERSION = 1


class ProfileFormatError(RlpfDockError, ValueError):
    """A steer-profile CSV or sidecar that does not follow the format."""


def sample_plan(plan: DockingPlan, params: VehicleParams,
                dt: float = 0.02) -> dict[str, np.ndarray]:
    """The plan on a uniform grid t = 0, dt, ..., T (the last step may be shorter)."""
    if not plan.success:
        raise RlpfDockError(f"cannot sample a failed plan ({plan.status.value}: {plan.reason})")
    if not dt > 0:
        raise RlpfDockError(f"dt must be > 0, got {dt}")
    n = int(np.floor(plan.T / dt + 1e-9))
    t = np.r_[np.arange(n + 1) * dt, [] if abs(n * dt - plan.T) < 1e-9 else [plan.T]]
    zt, wt = plan.state_trajectory(params), plan.input_trajectory()
    z = np.stack([zt.value(ti).ravel() for ti in t])
    w = np.stack([wt.value(ti).ravel() for ti in t])
    return {"t": t, "delta": z[:, DELTA], "v_delta": z[:, VDELTA], "v_delta_cmd": w[:, VDCMD],
            "u": z[:, U], "fx": w[:, FX], "x": z[:, X], "y": z[:, Y], "psi": z[:, PSI]}


def sidecar_path(csv_path: str | Path) -> Path:
    return Path(csv_path).with_suffix(".json")


def check_writable(paths: list[Path], force: bool) -> None:
    """Refuse to overwrite existing files unless ``force``, and two outputs of one command
    that are the same file (``--out plan.json``: the CSV and its sidecar, which is the CSV's
    name with .json, would overwrite each other, whatever ``force``)."""
    seen: dict[Path, Path] = {}
    for p in paths:
        key = Path(p).resolve()
        if key in seen:
            raise OutputError(f"{p}: two outputs of this command would be the same file "
                              f"({seen[key]} and {p}; a profile's sidecar is its name with "
                              f".json): choose another name")
        seen[key] = Path(p)
    for p in paths:
        if p.exists() and not force:
            raise OutputExistsError(f"{p} exists; use --force to overwrite")
        if not p.parent.exists():
            raise RlpfDockError(f"output directory {p.parent} does not exist")


def write_profile(plan: DockingPlan, spec: VehicleSpec, params: VehicleParams,
                  csv_path: str | Path, *, dt: float = 0.02, force: bool = False,
                  extra: dict | None = None) -> tuple[Path, Path]:
    """Write the CSV profile and its JSON sidecar; returns both paths."""
    csv_path = Path(csv_path)
    meta_path = sidecar_path(csv_path)
    check_writable([csv_path, meta_path], force)
    cols = sample_plan(plan, params, dt)
    write_columns_csv(csv_path, COLUMNS, cols)
    meta = {
        "format": "rlpf-dock steer profile", "version": FORMAT_VERSION,
        "csv": csv_path.name, "dt": dt, "rows": len(cols["t"]),
        "columns": [{"name": n, "unit": u} for n, u in COLUMNS],
        "frame": "R: the vehicle frame at the start pose unless --from moved the start; "
                 "x forward, y left, yaw counter-clockwise",
        "vehicle": spec.as_dict(), "model_params": params.as_dict(),
        "plan": plan_summary(plan), "knots": {
            "t": plan.t.tolist(), "delta": plan.z[:, DELTA].tolist(),
            "v_delta_cmd": plan.w[:, VDCMD].tolist(), "u": plan.z[:, U].tolist(),
            "fx": plan.w[:, FX].tolist()},
    }
    write_sidecar(meta_path, meta, extra)
    return csv_path, meta_path


def write_columns_csv(csv_path: Path, columns, cols: dict) -> None:
    """CSV with a ``name[unit]`` header for ``columns`` ((name, unit) pairs) and one row per
    sample of the arrays in ``cols``, written at full precision."""
    with csv_path.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow([f"{n}[{u}]" for n, u in columns])
        data = np.stack([cols[n] for n, _ in columns], axis=1)
        for row in data:
            wr.writerow([repr(float(v)) for v in row])


def write_sidecar(meta_path: Path, meta: dict, extra: dict | None = None,
                  default=None) -> None:
    """The JSON sidecar: ``meta`` plus the creation time (UTC) and ``extra``; numpy values
    through ``default`` (:func:`json_default` when None)."""
    meta = {**meta, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if extra:
        meta.update(extra)
    meta_path.write_text(json.dumps(meta, indent=2, default=default or json_default))


def json_default(o):
    """JSON for numpy arrays and scalars (TypeError for anything else)."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o)}")


def read_profile(csv_path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Read a profile CSV (and its sidecar when present): (columns by name, metadata)."""
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise ProfileFormatError(f"profile not found: {csv_path}")
    with csv_path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ProfileFormatError(f"{csv_path}: empty file")
    names = []
    for h in rows[0]:
        if not (h.endswith("]") and "[" in h):
            raise ProfileFormatError(f"{csv_path}: header {h!r} is not name[unit]")
        names.append(h[:h.index("[")])
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=float)
    except ValueError as e:
        raise ProfileFormatError(f"{csv_path}: non-numeric value: {e}") from e
    if data.ndim != 2 or data.shape[1] != len(names):
        raise ProfileFormatError(f"{csv_path}: rows do not match the header")
    cols = {n: data[:, i] for i, n in enumerate(names)}
    meta_path = sidecar_path(csv_path)
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    return cols, meta
