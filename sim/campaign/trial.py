"""One docking trial: the scenario of a seed, the closed loop (with faults), its record.

``rlpf-dock bench docking`` and ``rlpf-dock campaign`` both run trials through
:func:`run_docking` and describe them with :func:`bench_record` (:func:`run_trial`: a
campaign line). A worker process keeps its imports, vehicle and scanner files, compiled
kernels and built IPOPT instances (stateless between calls: :mod:`docking.casadi_ipopt`)
from one trial to the next (:func:`_vehicle`); the diagram itself holds the scene, the
finder's and the planner's state of a run, and is built per trial (0.06 s from a worker's
second trial on, measured in docs/campaigns.md): sharing those would make a trial depend on
the ones the worker ran before it (tests/test_trial_reuse.py runs a seed again after
another and compares the bytes).
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass, field

from sim.closed_loop.faults import FaultsConfig
from sim.closed_loop.outcome import FailureCause, Verdict

UNSAFE_CAUSES = (FailureCause.COLLISION, FailureCause.WRONG_PALLET, FailureCause.UNSAFE_REFUSAL)


@functools.lru_cache(maxsize=4)
def _vehicle(name: str):
    from models.vehicle import load_vehicle

    return load_vehicle(name)


def scenario_of(scenario: str, seed: int, spec):
    """(DockingScenario, its class name) of a campaign class's ``scenario`` and a seed."""
    from sim.closed_loop.scenario import bench_class, bench_scenario, docking_scenario

    if scenario.startswith("bench:") or scenario == "docking-bench":
        return bench_scenario(seed, spec), bench_class(seed)
    return docking_scenario(scenario, seed, spec), scenario


def run_docking(scenario: str, seed: int, *, param_error: float = 0.2, scanner: str = "s300",
                camera: bool = False, timeout: float = 0.0,
                faults: FaultsConfig | None = None):
    """Run one trial. Returns (scenario, its class, ClosedLoopResult, FaultPlan or None)."""
    from dataclasses import replace

    from sim.closed_loop.config import ControllerConfig, RunConfig
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
    from sim.closed_loop.faults import plan_faults, scene_changes

    spec = _vehicle("reference-forklift")
    sc, cls = scenario_of(scenario, seed, spec)
    ctrl = ControllerConfig()
    plan = None
    if faults is not None and faults.active():
        plan = plan_faults(faults, seed, ctrl.replan_period)
        sc = replace(sc, changes=scene_changes(faults, seed, sc.scene, sc.target))
    run = RunConfig(seed=seed, param_error=param_error, scanner=scanner, camera=camera)
    loop = build_closed_loop(sc, ctrl, run, faults=plan)
    res = run_closed_loop(loop, timeout=timeout or None)
    return sc, cls, res, plan


def bench_record(seed: int, cls: str, sc, res) -> dict:
    """The JSON-friendly figures of a finished trial (the bench's line; machine times under
    ``wall`` and ``cpu``: the rest reproduces)."""
    from docking.ocp import INTERFACE_METHODS
    from sim.closed_loop.config import ControllerConfig
    from sim.closed_loop.scenario import insertion_blocked

    s = res.summary()
    rs = [r for _, r in res.controller.results]
    cfg = ControllerConfig()  # (run_docking's)
    return {"seed": seed, "class": cls, "scenario": sc.description, "success": s["success"],
            # the world's verdict: the straight insertion to the true pallet is blocked, so
            # no docking is possible (a refusal is then the right answer)
            "insertion_blocked": insertion_blocked(sc, _vehicle("reference-forklift"),
                                                   cfg.standoff, cfg.heel_gap,
                                                   cfg.obstacle_margin),
            "verdict": s["verdict"], "cause": s["cause"], "refusal": s["refusal"],
            "line": s["line"], "contact": s["contact"], "reasons": s["reasons"],
            "lat_ins": s["lateral_at_insertion_mm"], "head_ins": s["heading_at_insertion_deg"],
            "lat_end": s["lateral_error_mm"], "head_end": s["heading_error_deg"],
            "dock_time": s["docked_time_s"], "sim_time": s["time_s"],
            "compute": [r["compute_time"] for r in rs], "cpu": [r["cpu_time"] for r in rs],
            "at_rest": [bool(r["at_rest"]) for r in rs], "warm": [bool(r["warm"]) for r in rs],
            "retry": [bool(r["retry"]) for r in rs],
            "nlp": [r["method"] not in ("", *INTERFACE_METHODS) for r in rs],  # SNOPT
            "plans": s["plans"], "backoffs": s["backoffs"], "replans": s["replans"],
            "failed": s["replans_failed"], "period_ms": s["replan_period_ms"],
            "events": s["deciding_events"][:40], "wall": s["machine"]["wall_time_s"]}


def crash_record(seed: int, cls: str, description: str, e: Exception) -> dict:
    """A trial that raised: a failed trial, reported with its error."""
    return {"seed": seed, "class": cls, "success": False, "verdict": str(Verdict.FAILED),
            "cause": "crash", "error": f"{type(e).__name__}: {e}", "scenario": description}


@dataclass
class TrialSpec:
    """One trial of a campaign (what a worker receives)."""

    key: str  # "<class>/<seed>"
    trial_class: str
    scenario: str
    seed: int
    scanner: str = "s300"
    camera: bool = False
    param_error: float = 0.2
    timeout: float = 0.0
    faults: FaultsConfig = field(default_factory=FaultsConfig)


def run_trial(t: TrialSpec) -> dict:
    """A campaign trial's record (one JSON line): key, class, seed, outcome (DOCKED /
    REFUSED / FAILED), cause or refusal, unsafe, errors at insertion (mm, deg) and at the
    end, simulated times (s), the faults injected, and the machine's ``wall_s``, ``cpu_s``."""
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        sc, cls, res, plan = run_docking(t.scenario, t.seed, param_error=t.param_error,
                                         scanner=t.scanner, camera=t.camera,
                                         timeout=t.timeout, faults=t.faults)
        r = bench_record(t.seed, cls, sc, res)
        faults = plan.as_dict() if plan is not None else None
        if sc.changes:
            faults = dict(faults or {}, scene_changes=[round(tc, 6) for tc, _ in sc.changes])
    except Exception as e:  # noqa: BLE001 -- a crash is a failed trial, reported
        r, faults = crash_record(t.seed, t.scenario, t.scenario, e), None
    keep = ("verdict", "cause", "refusal", "line", "contact", "lat_ins", "head_ins", "lat_end",
            "head_end", "dock_time", "sim_time", "backoffs", "replans", "failed", "events",
            "scenario", "error")
    out = {"key": t.key, "class": t.trial_class, "seed": t.seed,
           "scenario_class": r.get("class", ""), "outcome": r["verdict"],
           **{k: r[k] for k in keep if k in r}}
    out["unsafe"] = r["verdict"] == Verdict.FAILED and r.get("cause") in UNSAFE_CAUSES
    out["faults"] = faults
    out["wall_s"] = round(time.perf_counter() - w0, 3)
    out["cpu_s"] = round(time.process_time() - c0, 3)  # this worker's CPU time (the wall
    # time also counts the waits for a core on a shared machine)
    out["worker_pid"] = os.getpid()
    return out
