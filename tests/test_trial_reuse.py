"""A worker's trials do not depend on the trials it ran before: the process keeps imports,
compiled kernels and built IPOPT instances (docking.casadi_ipopt's cache), never a run's
state; the same seed run again after another seed gives identical bytes."""

from __future__ import annotations

import json

import docking.casadi_ipopt as casadi_ipopt
from sim.campaign.trial import bench_record, run_docking
from sim.closed_loop.export import dumps

HORIZON = 2.5  # s simulated: the first plan from rest, re-plans while moving, scans


def _bytes(seed: int) -> tuple[bytes, str]:
    sc, cls, res, _ = run_docking("bench:random", seed, timeout=HORIZON)
    s = res.summary()
    s.pop("machine")
    rec = bench_record(seed, cls, sc, res)
    for k in ("wall", "cpu"):
        rec.pop(k)
    logs = b"".join(a.tobytes() for a in (res.t, res.states, res.estimates, res.setpoints,
                                          res.commands))
    return logs, dumps({"summary": s, "record": rec}, indent=None)


def test_same_seed_after_another_seed_gives_identical_bytes():
    casadi_ipopt._BUILT.clear()  # the first run builds its IPOPT instances, the later reuse
    first = _bytes(3)
    built = len(casadi_ipopt._BUILT)
    assert built >= 1
    other = _bytes(4)
    again = _bytes(3)
    assert len(casadi_ipopt._BUILT) == built  # reused, not rebuilt
    assert first[0] == again[0] and first[1] == again[1]
    assert first[0] != other[0]
    doc = json.loads(first[1])
    assert doc["summary"]["replans"] >= 2 and doc["summary"]["scans"] >= 25
