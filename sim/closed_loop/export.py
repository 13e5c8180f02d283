"""Export of the executed steer profile in the CSV + JSON-sidecar format of
:mod:`docking.profile` (header row of ``name[unit]`` columns, ``<stem>.json`` beside it).

Columns: t[s], delta[rad] (steer-angle setpoint), v_delta[rad/s] (steer-rate setpoint),
v_delta_cmd[rad/s] (command sent), u[m/s] (speed setpoint), fx[N] (drive-force command),
x[m], y[m], psi[rad] (the controller's pose estimate in O), plan_id[-], phase[-] (0 approach,
1 insert, 2 stop, 3 backoff, 4 done). ``docking.profile.read_profile`` reads it back.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from docking.dynamics import PSI, X, Y
from docking.profile import (
    FORMAT_VERSION,
    check_writable,
    sidecar_path,
    write_columns_csv,
    write_sidecar,
)
from docking.profile import json_default as profile_json_default
from sim.closed_loop.controller import PHASES

EXEC_COLUMNS = (("t", "s"), ("delta", "rad"), ("v_delta", "rad/s"), ("v_delta_cmd", "rad/s"),
                ("u", "m/s"), ("fx", "N"), ("x", "m"), ("y", "m"), ("psi", "rad"),
                ("plan_id", "-"), ("phase", "-"))


def executed_columns(result) -> dict[str, np.ndarray]:
    """The executed profile of a :class:`ClosedLoopResult` as columns on its log grid."""
    n = min(len(result.t), len(result.setpoints), len(result.estimates), len(result.commands))
    sp, est, cmd = result.setpoints[:n], result.estimates[:n], result.commands[:n]
    return {"t": result.t[:n], "delta": sp[:, 0], "v_delta": sp[:, 1], "v_delta_cmd": cmd[:, 0],
            "u": sp[:, 2], "fx": cmd[:, 1], "x": est[:, X], "y": est[:, Y], "psi": est[:, PSI],
            "plan_id": sp[:, 3], "phase": sp[:, 4]}


def write_executed_profile(result, csv_path: str | Path, *, force: bool = False,
                           extra: dict | None = None) -> tuple[Path, Path]:
    """Write the executed profile CSV and its JSON sidecar; returns both paths."""
    csv_path = Path(csv_path)
    meta_path = sidecar_path(csv_path)
    check_writable([csv_path, meta_path], force)
    cols = executed_columns(result)
    write_columns_csv(csv_path, EXEC_COLUMNS, cols)
    dt = float(np.median(np.diff(cols["t"]))) if len(cols["t"]) > 1 else 0.0
    meta = {
        "format": "rlpf-dock executed steer profile", "version": FORMAT_VERSION,
        "csv": csv_path.name, "dt": dt, "rows": int(len(cols["t"])),
        "columns": [{"name": n, "unit": u} for n, u in EXEC_COLUMNS],
        "phases": list(PHASES),
        "frame": "O: the odometry frame (the vehicle frame at the start), x forward, y left",
        "summary": result.summary(),
    }
    write_sidecar(meta_path, meta, extra, default=json_default)
    return csv_path, meta_path


def json_default(o):
    """JSON for numpy values (docking.profile.json_default), dataclasses, else their text."""
    if hasattr(o, "__dataclass_fields__"):
        return asdict(o)
    try:
        return profile_json_default(o)
    except TypeError:
        return str(o)
