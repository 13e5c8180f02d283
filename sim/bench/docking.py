"""``rlpf-dock bench docking``: closed-loop docking over random scenarios.

Each trial (:func:`sim.closed_loop.scenario.random_docking_scenario`): an EPAL 3-6 m ahead of
the fork tips, up to 1.5 m to the side, turned up to 20 deg; the controller's initial pallet
estimate off by up to 0.5 m and 15 deg; the plant's mass, inertia, tire B, C, mu, relaxation
length and steer lag each off from the controller's by up to 20 %; odometry drift as in
:class:`OdometryConfig`. Trials run in worker processes (one per core).

Goals: success >= 99 %, lateral error p95 <= 10 mm, heading error p95 <= 0.5 deg (at
insertion: the moment the fork tips cross the face), re-plan p99 under the re-plan period.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from sim.bench.common import pct, table, write_json

N_FULL, N_QUICK = 100, 10


def trial(seed: int, param_error: float = 0.2) -> dict:
    """One closed-loop run; JSON-friendly figures."""
    from models.vehicle import load_vehicle
    from sim.closed_loop.config import ControllerConfig, RunConfig
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
    from sim.closed_loop.scenario import random_docking_scenario

    spec = load_vehicle("reference-forklift")
    sc = random_docking_scenario(seed, spec)
    try:
        loop = build_closed_loop(sc, ControllerConfig(),
                                 RunConfig(seed=seed, param_error=param_error))
        res = run_closed_loop(loop)
    except Exception as e:  # noqa: BLE001 -- a crash is a failed trial, reported
        return {"seed": seed, "success": False, "error": f"{type(e).__name__}: {e}",
                "scenario": sc.description}
    s = res.summary()
    solves = [r["solve_time"] for _, r in res.controller.results]
    cpu = [r.get("cpu_time", float("nan")) for _, r in res.controller.results]
    warm = [bool(r.get("warm", False)) for _, r in res.controller.results]
    rest = [bool(r.get("at_rest", False)) for _, r in res.controller.results]
    nlp = [("snopt" in r.get("method", "") or "ipopt" in r.get("method", ""))
           for _, r in res.controller.results]
    return {"seed": seed, "scenario": sc.description, "success": s["success"],
            "reasons": s["reasons"], "lat_ins": s["lateral_at_insertion_mm"],
            "head_ins": s["heading_at_insertion_deg"], "lat_end": s["lateral_error_mm"],
            "head_end": s["heading_error_deg"], "dock_time": s["docked_time_s"],
            "sim_time": s["time_s"], "wall": s["wall_time_s"], "solves": solves, "cpu": cpu,
            "warm": warm, "at_rest": rest, "nlp": nlp,
            "over_budget": sum(r["status"] == "over_budget" for _, r in res.controller.results),
            "backoffs": s.get("backoffs", 0),
            "replans": s["replans"], "failed": s["replans_failed"],
            "period_ms": s["replan_period_ms"], "cause": s.get("cause", ""),
            "events": s["events"][:40]}


def trial_seeds(quick: bool = False, seed: int = 0, trials: int | None = None,
                seeds: list[int] | None = None) -> list[int]:
    """The trial seeds of a run: ``seeds`` as given, else ``seed * 1000 + i`` for the first
    ``trials`` (default 100, quick 10) -- the quick run is the start of the full one."""
    if seeds:
        return [int(s) for s in seeds]
    n = trials if trials is not None else (N_QUICK if quick else N_FULL)
    return [seed * 1000 + i for i in range(int(n))]


def trial_line(r: dict) -> str:
    """One line per finished trial: seed, outcome, errors at insertion, times, and for a
    failure its reasons and the controller's cause."""
    head = f"seed {r['seed']}: {'docked' if r['success'] else 'FAILED'}"
    if "lat_ins" not in r:
        return f"{head} (crash: {r.get('error', '')})"
    txt = (f"{head}, {r['lat_ins']:+.1f} mm / {r['head_ins']:+.2f} deg at insertion, "
           f"{r['sim_time']:.1f} s sim in {r['wall']:.1f} s, re-plans {r['replans']} "
           f"({r['failed']} failed, {r.get('over_budget', 0)} over budget, max "
           f"{1e3 * max(r['solves'], default=0.0):.0f} ms), back-offs {r.get('backoffs', 0)}")
    if not r["success"]:
        txt += f" -- {'; '.join(r['reasons'])}; cause: {r.get('cause', '?')}"
    return txt


def main(quick: bool = False, seed: int = 0, out: str | None = None,
         trials: int | None = None, seeds: list[int] | None = None) -> int:
    seeds = trial_seeds(quick, seed, trials, seeds)
    n = len(seeds)
    workers = max(1, min(os.cpu_count() or 1, n))
    print(f"closed-loop docking: {n} random scenarios (seeds {_seed_text(seeds)}), "
          f"{workers} worker(s)", flush=True)
    t0 = time.perf_counter()
    rows = []
    partial = open(f"{out}.partial.jsonl", "w") if out else None
    with ProcessPoolExecutor(workers) as ex:
        futures = [ex.submit(trial, sd) for sd in seeds]
        for f in as_completed(futures):
            r = f.result()
            rows.append(r)
            print(f"  [{len(rows):3d}/{n}] {trial_line(r)}", flush=True)
            if partial is not None:
                partial.write(json.dumps(r, default=float) + "\n")
                partial.flush()
    if partial is not None:
        partial.close()
    rows.sort(key=lambda r: r["seed"])
    report(rows, n, time.perf_counter() - t0, workers, out)
    return 0


def _seed_text(seeds: list[int]) -> str:
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}..{seeds[-1]}"
    return ",".join(str(s) for s in seeds)


def report(rows: list[dict], n: int, wall: float, workers: int, out: str | None) -> None:
    """Print the tables of a set of trial rows (and write them as JSON to ``out``)."""
    ok = [r for r in rows if r["success"]]
    fails = [r for r in rows if not r["success"]]
    li = np.abs([r["lat_ins"] for r in rows if "lat_ins" in r and np.isfinite(r["lat_ins"])])
    hi = np.abs([r["head_ins"] for r in rows if "head_ins" in r and np.isfinite(r["head_ins"])])
    le = np.abs([r["lat_end"] for r in rows if "lat_end" in r])
    he = np.abs([r["head_end"] for r in rows if "head_end" in r])
    dock = [r["dock_time"] for r in ok if r["dock_time"] is not None]
    solves = np.array([s for r in rows for s in r.get("solves", [])]) * 1e3
    cpu = np.array([s for r in rows for s in r.get("cpu", [])], dtype=float) * 1e3

    def flags(key: str) -> np.ndarray:
        """One per-re-plan flag of all rows (False where an older row lacks it)."""
        return np.array([f for r in rows for f in r.get(key, [False] * len(r.get("cpu", [])))],
                        dtype=bool)

    is_warm, is_nlp, at_rest = flags("warm"), flags("nlp"), flags("at_rest")
    fin = np.isfinite(cpu)
    moving = fin & ~at_rest
    cpu_mov, cpu_warm = cpu[moving], cpu[moving & is_warm]
    cpu_retry, cpu_rest = cpu[moving & ~is_warm], cpu[fin & at_rest]
    cpu = cpu[fin]
    over = sum(r.get("over_budget", 0) for r in rows)
    period = rows[0].get("period_ms", 100.0) if rows else 100.0
    sim_t = sum(r.get("sim_time", 0.0) for r in rows)
    run_wall = sum(r.get("wall", 0.0) for r in rows)
    rate = 100.0 * len(ok) / max(n, 1)
    table("Closed-loop docking: outcome", ["trials", "docked", "success %", "goal"],
          [[n, len(ok), rate, ">= 99 %"]])
    table("Errors (absolute)", ["quantity", "median", "p95", "max", "goal p95"], [
        ["lateral at insertion (mm)", pct(li, 50), pct(li, 95), pct(li, 100), "<= 10"],
        ["heading at insertion (deg)", pct(hi, 50), pct(hi, 95), pct(hi, 100), "<= 0.5"],
        ["lateral final (mm)", pct(le, 50), pct(le, 95), pct(le, 100), ""],
        ["heading final (deg)", pct(he, 50), pct(he, 95), pct(he, 100), ""]])
    table("Time", ["quantity", "median", "p95", "p99", "max"], [
        [label] + [pct(x, q) for q in (50, 95, 99, 100)] for label, x in [
            ("time to dock (s)", dock), ("plan wall time, all (ms)", solves),
            ("plan CPU time, all (ms)", cpu),
            (f"  re-plans while moving ({len(cpu_mov)})", cpu_mov),
            (f"    warm re-solves ({len(cpu_warm)})", cpu_warm),
            (f"    cold retries ({len(cpu_retry)})", cpu_retry),
            (f"  plans at standstill ({len(cpu_rest)})", cpu_rest)]],
        note=f"re-plan period {period:.0f} ms (goal: the p99 of the re-plans while moving "
             f"below it; a plan at standstill -- the first, or after a back-off -- holds the "
             f"truck still until it is solved); "
             f"{len(solves)} re-plans ({int(np.sum(is_nlp))} of them handed to SNOPT after "
             f"the interior point failed), {over} discarded over the solve budget "
             f"(judged on CPU time: the wall time also counts waits for a shared core). "
             f"Simulated {sim_t:.0f} s in {run_wall:.0f} s of "
             f"worker wall time: {sim_t / max(run_wall, 1e-9):.2f}x real time per core "
             f"({wall:.0f} s elapsed with {workers} workers)")
    if fails:
        table("Failures", ["seed", "scenario", "why", "cause"],
              [[r["seed"], r.get("scenario", ""),
                "; ".join(r.get("reasons", [])) or r.get("error", ""), r.get("cause", "")]
               for r in fails],
              note="reproduce one: rlpf-dock bench docking --seeds "
                   + ",".join(str(r["seed"]) for r in fails[:10])
                   + "; or rlpf-dock simulate --scenario docking-random --seed S "
                     "--param-error 0.2")
    write_json(out, {"trials": rows, "success_rate": rate, "elapsed_s": wall})


def report_partial(path: str) -> None:
    """Tables of the trials finished so far (``<out>.partial.jsonl`` of a running bench)."""
    with open(path) as fh:
        rows = [json.loads(line) for line in fh if line.strip()]
    report(sorted(rows, key=lambda r: r["seed"]), len(rows), float("nan"), 0, None)


if __name__ == "__main__":
    import sys

    report_partial(sys.argv[1])
