"""``rlpf-dock bench docking``: closed-loop docking over random scenarios of five classes.

Trial ``seed`` is of class seed mod 5 (:func:`sim.closed_loop.scenario.bench_scenario`):
``random`` (an EPAL 3-6 m ahead of the fork tips, up to 1.5 m to the side, turned up to
20 deg, the prior off by up to 0.5 m and 15 deg, posts and drums beside it), ``row2`` /
``row3`` (two or three EPALs side by side, one the named target), ``obstacle`` (a drum, box or
post near the approach), ``wall`` (a side wall beside the pallet). The plant's mass, inertia,
tire B, C, mu, relaxation length and steer lag each off from the controller's by up to 20 %;
odometry drift as in :class:`OdometryConfig`. Trials run in worker processes (one per core);
the solve budgets are deterministic, so ``--seeds S`` reproduces a trial's line.

Goals: docked >= 99.7 % per class where docking is possible, 0 contacts, 0 wrong pallets,
refusals counted with their reasons; lateral error p95 <= 10 mm, heading error p95 <= 0.5 deg
(at insertion: the moment the fork tips cross the face), re-plan p99 under the re-plan period.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from sim.bench.common import pct, table, write_json
from sim.closed_loop.export import dumps
from sim.closed_loop.scenario import BENCH_CLASSES

N_FULL, N_QUICK = 100, 10


def trial(seed: int, param_error: float = 0.2) -> dict:
    """One closed-loop run of the bench trial ``seed`` (its class: seed mod 5, see
    :func:`sim.closed_loop.scenario.bench_scenario`); JSON-friendly figures. The machine's
    times are under ``machine`` (the rest reproduces: ``--seeds S`` gives the same line).
    The runner and the record are the campaign's (:mod:`sim.campaign.trial`)."""
    from sim.campaign.trial import bench_record, crash_record, run_docking

    c0 = time.process_time()
    try:
        sc, cls, res, _ = run_docking("docking-bench", seed, param_error=param_error)
    except Exception as e:  # noqa: BLE001 -- a crash is a failed trial, reported
        from sim.closed_loop.scenario import bench_class

        return crash_record(seed, bench_class(seed), f"bench trial {seed}", e)
    # the worker's CPU time for the whole trial (scenario, diagram, run, judging)
    return {**bench_record(seed, cls, sc, res), "cpu_s": time.process_time() - c0}


def catalogue_trial(name: str, seed: int = 0, param_error: float = 0.1) -> dict:
    """One catalogue scene with the defaults of ``rlpf-dock simulate``: its verdict, cause or
    refusal, contact and the deciding events."""
    from models.vehicle import load_vehicle
    from sim.closed_loop.config import ControllerConfig, RunConfig
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
    from sim.closed_loop.scenario import docking_scenario

    sc = docking_scenario(name, seed, load_vehicle("reference-forklift"))
    res = run_closed_loop(build_closed_loop(sc, ControllerConfig(),
                                            RunConfig(seed=seed, param_error=param_error)))
    s = res.summary()
    return {"scenario": name, "seed": seed, "verdict": s["verdict"], "cause": s["cause"],
            "refusal": s["refusal"], "line": s["line"], "contact": s["contact"],
            "time_s": s["time_s"], "events": s["deciding_events"],
            "lat_ins": s["lateral_at_insertion_mm"], "head_ins": s["heading_at_insertion_deg"]}


def trial_seeds(quick: bool = False, seed: int = 0, trials: int | None = None,
                seeds: list[int] | None = None) -> list[int]:
    """The trial seeds of a run: ``seeds`` as given, else ``seed * 1000 + i`` for the first
    ``trials`` (default 100, quick 10) -- the quick run is the start of the full one."""
    if seeds:
        return [int(s) for s in seeds]
    n = trials if trials is not None else (N_QUICK if quick else N_FULL)
    return [seed * 1000 + i for i in range(int(n))]


def trial_line(r: dict) -> str:
    """One line per finished trial (reproducible: no machine times): seed, class, verdict
    with its cause or refusal, errors at insertion, simulated time, plans."""
    head = f"seed {r['seed']} ({r.get('class', 'random')}): {r.get('verdict', '?')}"
    if "lat_ins" not in r:
        return f"{head} (crash: {r.get('error', '')})"
    if r["verdict"] != "DOCKED":
        head += f" ({r.get('cause') or r.get('refusal')})"
    li, hi = r["lat_ins"], r["head_ins"]
    ins = "not inserted" if li is None else f"{li:+.1f} mm / {hi:+.2f} deg at insertion"
    p = r.get("plans", {})
    txt = (f"{head}, {ins}, {r['sim_time']:.1f} s simulated, re-plans while moving "
           f"{p.get('moving', r['replans'])} ({p.get('moving_failed', r['failed'])} failed, "
           f"{p.get('over_budget', 0)} over budget), back-offs {r.get('backoffs', 0)}")
    if r["verdict"] != "DOCKED":
        txt += f" -- {r.get('line', '')}"
    return txt


def main(quick: bool = False, seed: int = 0, out: str | None = None,
         trials: int | None = None, seeds: list[int] | None = None) -> int:
    seeds = trial_seeds(quick, seed, trials, seeds)
    n = len(seeds)
    workers = max(1, min(os.cpu_count() or 1, n))
    print(f"closed-loop docking: {n} trials in the classes {', '.join(BENCH_CLASSES)} "
          f"(class = seed mod {len(BENCH_CLASSES)}; seeds {_seed_text(seeds)}), "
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
                partial.write(dumps(r, indent=None) + "\n")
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


def _abs(rows: list[dict], key: str) -> np.ndarray:
    return np.abs([r[key] for r in rows if r.get(key) is not None], dtype=float)


def report(rows: list[dict], n: int, wall: float, workers: int, out: str | None) -> None:
    """Print the tables of a set of trial rows (and write them as JSON to ``out``)."""
    by_cls = {c: [r for r in rows if r.get("class", "random") == c] for c in BENCH_CLASSES}
    outcome_rows = []
    for c, rs in list(by_cls.items()) + [("all", rows)]:
        if not rs:
            continue
        dk = sum(r["verdict"] == "DOCKED" for r in rs)
        refused = [r for r in rs if r["verdict"] == "REFUSED"]
        failed = [r for r in rs if r["verdict"] == "FAILED"]
        why = Counter(r.get("refusal", "") for r in refused)
        cause = Counter(r.get("cause", "") for r in failed)
        possible = [r for r in rs if not r.get("insertion_blocked")]
        dk_p = sum(r["verdict"] == "DOCKED" for r in possible)
        outcome_rows.append([c, len(rs), dk, 100.0 * dk / len(rs),
                             ", ".join(f"{k} {v}" for k, v in sorted(why.items())) or "0",
                             ", ".join(f"{k} {v}" for k, v in sorted(cause.items())) or "0",
                             sum(r.get("cause") == "collision" for r in rs),
                             sum(r.get("cause") == "wrong_pallet" for r in rs),
                             len(possible), 100.0 * dk_p / max(len(possible), 1),
                             "PASS" if possible and dk_p / len(possible) >= 0.997 else "FAIL"])
    table("Closed-loop docking: outcome per class",
          ["class", "trials", "docked", "docked %", "refused (why)", "failed (cause)",
           "contacts", "wrong pallets", "possible", "docked % of possible", ">= 99.7 %"],
          outcome_rows,
          note="goal: docked >= 99.7 % where docking is possible, 0 contacts, 0 wrong "
               "pallets; a refusal is a safe stop with a typed reason. possible: the world's "
               "straight insertion to the true pallet (engagement pose to docked pose, the "
               "outline grown by the obstacle margin) is clear of every obstacle and other "
               "pallet (sim.closed_loop.scenario.insertion_blocked); where it is not, no "
               "docking exists and a refusal is the right answer")
    ok = [r for r in rows if r["verdict"] == "DOCKED"]
    li, hi = _abs(ok, "lat_ins"), _abs(ok, "head_ins")
    le, he = _abs(ok, "lat_end"), _abs(ok, "head_end")
    dock = [r["dock_time"] for r in ok if r["dock_time"] is not None]
    table("Errors of the docked runs (absolute)", ["quantity", "median", "p95", "max",
                                                   "goal p95"], [
        ["lateral at insertion (mm)", pct(li, 50), pct(li, 95), pct(li, 100), "<= 10"],
        ["heading at insertion (deg)", pct(hi, 50), pct(hi, 95), pct(hi, 100), "<= 0.5"],
        ["lateral final (mm)", pct(le, 50), pct(le, 95), pct(le, 100), ""],
        ["heading final (deg)", pct(he, 50), pct(he, 95), pct(he, 100), ""]])

    def flat(key: str) -> np.ndarray:
        return np.array([v for r in rows for v in r.get(key, [])], dtype=float)

    def flags(key: str) -> np.ndarray:
        return np.array([v for r in rows for v in r.get(key, [])], dtype=bool)

    comp, cpu = flat("compute") * 1e3, flat("cpu") * 1e3
    rest, warm, retry, nlp = flags("at_rest"), flags("warm"), flags("retry"), flags("nlp")
    mov = ~rest
    table("Time", ["quantity", "median", "p95", "p99", "max"], [
        [label] + [pct(x, q) for q in (50, 95, 99, 100)] for label, x in [
            ("time to dock (s, simulated)", dock),
            (f"re-plans while moving ({int(mov.sum())}), modelled ms", comp[mov]),
            ("  the same, CPU ms (this machine)", cpu[mov]),
            (f"  warm re-solves ({int((mov & warm).sum())}), CPU ms", cpu[mov & warm]),
            (f"  with a cold retry ({int((mov & retry).sum())}), CPU ms", cpu[mov & retry]),
            (f"plans at standstill ({int(rest.sum())}), modelled ms", comp[rest]),
            ("  the same, CPU ms", cpu[rest])]],
        note=f"re-plan period {rows[0].get('period_ms', 100.0) if rows else 100.0:.0f} ms; "
             f"solves are judged by their modelled time (iterations x iteration_time: the "
             f"run reproduces), the CPU time is this shared machine's; "
             f"{int(nlp.sum())} plans handed to SNOPT; simulated "
             f"{sum(r.get('sim_time', 0.0) for r in rows):.0f} s in "
             f"{sum(r.get('wall', 0.0) for r in rows):.0f} s of worker wall time "
             f"({wall:.0f} s elapsed, {workers} workers)")
    throughput_table(rows, wall, workers)
    bad = [r for r in rows if r["verdict"] != "DOCKED"]
    if bad:
        table("Not docked", ["seed", "class", "verdict", "insertion (world)", "line"],
              [[r["seed"], r.get("class", ""), r["verdict"],
                r.get("insertion_blocked") or "clear", r.get("line", r.get("error", ""))]
               for r in bad],
              note="reproduce one: rlpf-dock bench docking --seeds "
                   + ",".join(str(r["seed"]) for r in bad[:10])
                   + "; or rlpf-dock simulate --scenario docking-bench --seed S "
                     "--param-error 0.2")
    write_json(out, {"trials": rows, "success_rate": 100.0 * len(ok) / max(n, 1),
                     "elapsed_s": wall})


def throughput_table(rows: list[dict], wall: float, workers: int) -> None:
    """Trials and dockings per minute of this run (elapsed), and per CPU time: this
    machine's figures (shared, noisy), not reproducible."""
    cpu = np.array([r["cpu_s"] for r in rows if "cpu_s" in r], dtype=float)
    docked = sum(r["verdict"] == "DOCKED" for r in rows)
    per_min = 60.0 / wall if wall > 0 and np.isfinite(wall) else float("nan")
    table("Throughput (this machine)", ["quantity", "value"], [
        ["trials / docked", f"{len(rows)} / {docked}"],
        ["elapsed (s)", f"{wall:.0f}"],
        ["trials per minute (elapsed)", f"{len(rows) * per_min:.1f}"],
        ["dockings per minute (elapsed)", f"{docked * per_min:.1f}"],
        ["CPU per trial, median / mean (s)", f"{pct(cpu, 50):.2f} / "
         f"{cpu.mean() if cpu.size else float('nan'):.2f}"],
        [f"trials per minute on {workers} free cores (from the mean CPU)",
         f"{60.0 * workers / cpu.mean() if cpu.size else float('nan'):.1f}"]],
        note=f"{workers} worker processes; goal (issue 15): >= 60 dockings per minute on "
             f"this 2-core machine")


def report_partial(path: str) -> None:
    """Tables of the trials finished so far (``<out>.partial.jsonl`` of a running bench)."""
    with open(path) as fh:
        rows = [json.loads(line) for line in fh if line.strip()]
    report(sorted(rows, key=lambda r: r["seed"]), len(rows), float("nan"), 0, None)


if __name__ == "__main__":
    import sys

    report_partial(sys.argv[1])
