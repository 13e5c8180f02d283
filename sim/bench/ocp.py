"""``rlpf-dock bench ocp``: the docking OCP's figures.

1. Figure 13 reproduced: two manoeuvres to a pallet about 4 m ahead (front face 4 m ahead of the
   fork tips) from two initial headings, T, s and J printed (PNG next to ``--out``).
2. Correctness: the returned profile integrated open loop by Drake's Simulator with the same
   model ends within 1 cm / 0.2 deg of the engagement pose; limits at and between the knots.
3. Speed and robustness at N = 20, 40, 80 over random docking problems (150 per N; 12 with
   ``--quick``): cold solve, warm re-solve after the truck moved 0.1 s along the plan and the
   pallet estimate moved by a few cm / tenths of a degree, and the next re-solve of that chain;
   the project's interior point beside its peer, IPOPT with exact Hessians on the same
   :class:`docking.nlp.DockingNlp`, interleaved problem by problem: CPU and wall medians and
   p99, iterations, ratios, equal optima, failures.
4. The interior point's KKT factorization (the banded LDL' of docking/kkt.py) beside its library
   peer, LAPACK's banded LU, on the same KKT matrices of cold solves: time ratio and agreement.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from docking.kkt import compare_factorizations
from docking.ocp import (
    MEASURED_COLD_METHOD,
    MEASURED_WARM_METHOD,
    DockingOcp,
    DockingPlan,
    OcpSettings,
    SolveOptions,
)
from docking.verify import simulate_plan
from models.frames import Pose2
from models.vehicle import load_vehicle

FIG13_AHEAD = 4.0  # m, pallet face ahead of the fork tips
FIG13_HEADINGS = (np.radians(20.0), np.radians(-20.0))


def _pct(a, q) -> float:
    return float(np.percentile(np.asarray(a, dtype=float), q)) if len(a) else float("nan")


def _table(title: str, header: list[str], rows: list[list]) -> None:
    print(f"\n{title}")
    cells = [header] + [[f"{c:.4g}" if isinstance(c, float) else str(c) for c in r]
                        for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    for j, r in enumerate(cells):
        print("  " + "  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
        if j == 0:
            print("  " + "  ".join("-" * w for w in widths))


def _random_problem(rng: np.random.Generator, tip_x: float) -> tuple[np.ndarray, Pose2]:
    start = np.array([0.0, 0.0, rng.uniform(-0.3, 0.3), rng.uniform(0.0, 1.0)])
    pal = Pose2(tip_x + rng.uniform(2.5, 5.0), rng.uniform(-1.0, 1.0), rng.uniform(-0.25, 0.25))
    return start, pal


def _moved(plan: DockingPlan, ocp: DockingOcp, rng: np.random.Generator,
           dt: float = 0.1) -> tuple[np.ndarray, Pose2]:
    # (the plan's numpy interpolation: building its Drake trajectory here would hand the
    # next warm start of that plan's program a cached one the other rows do not get)
    z = plan.states_at(np.array([dt]), ocp.params)[0]
    p = plan.pallet
    pal = Pose2(p.x + rng.normal(0, 0.03), p.y + rng.normal(0, 0.03),
                p.yaw + np.radians(rng.normal(0, 0.3)))
    return z, pal


PEER = "ipopt_exact"
SOLVERS = ("ipm", PEER)
ROWS = (*SOLVERS, "default")  # the solvers alone, and the default paths (OcpSettings())
KINDS = ("cold", "warm", "chain")


def _equal_optimum(a: DockingPlan, b: DockingPlan) -> bool:
    ja, jb = a.cost["J"], b.cost["J"]
    return abs(ja - jb) <= 1e-4 * (1.0 + abs(ja))


def _speed_at(spec, n: int, n_problems: int, seed: int, tip: float) -> dict:
    """Cold solves, warm re-solves and the next warm re-solve of both solvers and of the
    default paths (OcpSettings' defaults: cold IPOPT then the interior point as the
    alternate, warm the interior point then IPOPT warm as its fallback; no SNOPT),
    interleaved problem by problem; each warm-starts from its own plans."""
    ocps = {s: DockingOcp(spec, OcpSettings(knots=n, cold_method=s, warm_method=s,
                                            cold_alternate=False, warm_fallback=False))
            for s in SOLVERS}
    ocps["default"] = DockingOcp(spec, OcpSettings(knots=n))
    opts = {s: SolveOptions(fallback=False, time_limit=None, alternate=s == "default")
            for s in ROWS}
    for o in ocps.values():  # built before the timing (IPOPT's instances, the finer twins)
        o.prepare()
    res = {"records": {f"{k}/{s}": {"cpu": [], "wall": [], "it": [], "ev": [], "lin": [],
                                    "fail": 0} for k in KINDS for s in ROWS},
           "equal_optimum": {k: [0, 0] for k in KINDS},  # equal optima, both succeeded
           "cold_failures": {s: [] for s in ROWS},
           "cold_statuses": {s: {} for s in ROWS},
           "warm_fallbacks": {k: {} for k in KINDS[1:]}}
    prng = np.random.default_rng(seed)
    t_bench = time.perf_counter()
    for i in range(n_problems):
        st, pal = _random_problem(prng, tip)
        plans = {}
        for s in ROWS:
            plans[s] = p = ocps[s].solve(st, pal, warm_start=False, options=opts[s])
            _keep_plan(res["records"][f"cold/{s}"], p)
            res["cold_statuses"][s][p.status.value] = (
                res["cold_statuses"][s].get(p.status.value, 0) + 1)
            if not p.success:
                res["cold_failures"][s].append(
                    {"problem": i, "start": st.tolist(), "pallet": pal.as_dict(),
                     "status": p.status.value, "reason": p.reason[:300]})
        _count_equal(res["equal_optimum"]["cold"], plans)
        _warm_chain(ocps, opts, plans, res, np.random.default_rng([seed, i]))
    print(f"  (N = {n}: {time.perf_counter() - t_bench:.1f} s)", flush=True)
    return res


def _warm_chain(ocps: dict, opts: dict, plans: dict, res: dict, moves) -> None:
    """The warm re-solve and the next (chain) of every row after the cold plans, from the
    interior point's plan moved 0.1 s along (or the peer's when it failed); the default
    path's fallbacks to IPOPT counted by the interior point's typed outcome."""
    ref = plans["ipm"] if plans["ipm"].success else plans[PEER]
    for kind in ("warm", "chain"):
        if not ref.success:
            return
        z1, pal1 = _moved(ref, ocps["ipm"], moves)
        for s in ROWS:
            ocps[s]._last = plans[s] if plans[s].success else ref
            plans[s] = p = ocps[s].solve(z1, pal1, warm_start=True, options=opts[s])
            _keep_plan(res["records"][f"{kind}/{s}"], p)
            if p.fallback_status is not None:
                fb = res["warm_fallbacks"][kind]
                key = f"{p.fallback_status.value}/{p.fallback_solver_status}"
                fb[key] = fb.get(key, 0) + 1
        _count_equal(res["equal_optimum"][kind], plans)
        ref = plans["ipm"] if plans["ipm"].success else plans[PEER]


def _keep_plan(r: dict, plan: DockingPlan) -> None:
    if not plan.success:
        r["fail"] += 1
        return
    r["cpu"].append(plan.cpu_time)
    r["wall"].append(plan.solve_time)
    r["it"].append(float(plan.iterations or 0))
    r["ev"].append(plan.python_time)
    r["lin"].append(plan.linalg_time)


def _count_equal(acc: list, plans: dict) -> None:
    a, b = plans["ipm"], plans[PEER]
    if a.success and b.success:
        acc[1] += 1
        acc[0] += _equal_optimum(a, b)


def _speed_rows(n: int, res: dict) -> list[list]:
    rows = []
    for kind in KINDS:
        med = {}
        for s in (*SOLVERS, "default"):
            r = res["records"][f"{kind}/{s}"]
            cpu, wall = np.array(r["cpu"]) * 1e3, np.array(r["wall"]) * 1e3
            med[s] = (_pct(cpu, 50), _pct(wall, 50))
            eq = res["equal_optimum"][kind]
            rows.append([n, kind, s, f"{len(cpu)}/{len(cpu) + r['fail']}", _pct(cpu, 50),
                         _pct(cpu, 99), _pct(wall, 50), _pct(wall, 99), _pct(r["it"], 50),
                         _pct(np.array(r["ev"]) * 1e3, 50), _pct(np.array(r["lin"]) * 1e3, 50),
                         f"{eq[0]}/{eq[1]}"])
        for s in [x for x in med if x != PEER]:
            rows.append([n, kind, f"ratio {s}/peer", "", med[s][0] / med[PEER][0], "",
                         med[s][1] / med[PEER][1], "", "", "", "", ""])
    return rows


def main(quick: bool = False, seed: int = 0, out: str | None = None) -> int:
    spec = load_vehicle("reference-forklift")
    report: dict = {"vehicle": spec.name, "quick": quick, "seed": seed}
    ocp = DockingOcp(spec, OcpSettings(knots=40, cold_method=MEASURED_COLD_METHOD))
    ocp.prepare()  # IPOPT's instances and the finer twins built before any timed solve
    fig_plans = _figure13(spec, ocp, report, out)
    _correctness(spec, ocp, fig_plans, report, quick, seed)
    _speed(spec, report, quick, seed)
    _factorization_peer(spec, report, quick, seed)
    if out:
        Path(out).write_text(json.dumps(report, indent=2, default=str))
        print(f"wrote {out}")
    return 0


def _figure13(spec, ocp: DockingOcp, report: dict, out: str | None) -> list[DockingPlan]:
    """Figure 13: the two manoeuvres, T, s and the cost parts (PNG next to ``out``)."""
    pallet = Pose2(spec.forks.tip_x + FIG13_AHEAD, 0.0, 0.0)
    fig_plans, rows = [], []
    for psi0 in FIG13_HEADINGS:
        plan = ocp.solve([0.0, 0.0, psi0, 0.0], pallet, warm_start=False)
        fig_plans.append(plan)
        c = plan.cost
        rows.append([f"{np.degrees(psi0):+.0f}", plan.status.value, plan.T, plan.distance,
                     c.get("J", float("nan")), c.get("time", 0.0), c.get("distance", 0.0),
                     c.get("steer", 0.0), c.get("drive", 0.0), plan.solve_time * 1e3])
    _table(f"Figure 13: pallet X_VP = ({pallet.x:.2f}, 0, 0) (face {FIG13_AHEAD} m ahead of the "
           f"fork tips), start at rest, N = 40, cold {MEASURED_COLD_METHOD} (SNOPT fallback)",
           ["psi0 [deg]", "status", "T [s]", "s [m]", "J", "wT*T", "wS*s", "steer", "drive",
            "solve [ms]"], rows)
    report["figure13"] = [dict(zip(["psi0_deg", "status", "T", "s", "J", "J_time", "J_dist",
                                    "J_steer", "J_drive", "solve_ms"], r, strict=True))
                          for r in rows]
    if out and all(p.success for p in fig_plans):
        from docking.plot import plot_plans

        png = Path(out).with_suffix(".fig13.png")
        plot_plans(fig_plans, spec, ocp.params, png,
                   labels=[f"psi0 = {np.degrees(h):+.0f} deg" for h in FIG13_HEADINGS],
                   title="Figure 13: rear wheel (solid), front wheels (dashed)")
        print(f"  plot: {png}")
    return fig_plans


def _correctness(spec, ocp: DockingOcp, fig_plans: list, report: dict, quick: bool,
                 seed: int) -> None:
    """The returned inputs integrated open loop by Drake's Simulator."""
    rng = np.random.default_rng(seed)
    tip = spec.forks.tip_x
    checks = [("fig13 +20", fig_plans[0]), ("fig13 -20", fig_plans[1])]
    for i in range(3 if quick else 6):  # warm re-solves (interior point or its fallback)
        st, pal = _random_problem(rng, tip)
        p0 = ocp.solve(st, pal, warm_start=False)
        if p0.success:
            z1, pal1 = _moved(p0, ocp, rng)
            p1 = ocp.solve(z1, pal1, warm_start=True)
            checks.append((f"warm N=40 #{i} ({p1.solver})", p1))
    for n in (20, 40, 80):
        o = ocp if n == 40 else DockingOcp(spec, OcpSettings(knots=n))
        for i in range(1 if quick else 2):
            st, pal = _random_problem(rng, tip)
            checks.append((f"random N={n} #{i}", o.solve(st, pal, warm_start=False)))
    rows = []
    for name, plan in checks:
        if not plan.success:
            rows.append([name, plan.status.value, "-", "-", "-", "-"])
            continue
        chk = simulate_plan(plan, ocp.params)
        ok = chk.position_error <= 0.01 and np.degrees(chk.heading_error) <= 0.2
        rows.append([name, plan.status.value, chk.position_error * 1e3,
                     np.degrees(chk.heading_error), plan.max_violation,
                     "yes" if ok else "NO"])
    _table("Correctness: Simulator (RK3, accuracy 1e-5) integration of the returned inputs",
           ["case", "status", "end pos err [mm]", "end yaw err [deg]", "max limit excess",
            "within 1 cm/0.2 deg"], rows)
    report["correctness"] = rows


def _speed(spec, report: dict, quick: bool, seed: int) -> None:
    """The project's interior point and its peer, IPOPT with exact Hessians, per N."""
    n_problems = 12 if quick else 150
    rows, speed = [], {}
    for n in (20, 40, 80):
        speed[n] = _speed_at(spec, n, n_problems, seed + n, spec.forks.tip_x)
        rows += _speed_rows(n, speed[n])
    _table(f"Speed: {n_problems} random docking problems per N, one thread, interleaved (warm = "
           "re-solve after 0.1 s along the plan, pallet moved ~3 cm / 0.3 deg; chain = the "
           "next one)", ["N", "kind", "solver", "ok", "CPU med [ms]", "CPU p99", "wall med",
                         "wall p99", "iter med", "eval med", "linalg med", "equal opt"], rows)
    print(f"  ipm: the project's exact-Hessian interior point (docking/ipm.py); {PEER}: IPOPT\n"
          "  3.14 with exact Hessians (casadi's, MUMPS) on the same DockingNlp (CasADi SX of\n"
          "  the same equations: docking/casadi_ipopt.py). Same problems, guesses (cold: the\n"
          "  kinematic guesses at 100/50/30 % speed in turn, an inaccurate plan refined on 2N,\n"
          "  then 4N; still inaccurate: cold on 2N), warm chains, checks; no fallback.\n"
          "  default: a third program with OcpSettings' defaults on the same problems: cold\n"
          f"  {MEASURED_COLD_METHOD} then the other solver when it fails, no SNOPT; warm\n"
          f"  {MEASURED_WARM_METHOD} from its own plans (after a cold plan of the other solver\n"
          "  from its multipliers), then IPOPT warm when it fails within the call's budget\n"
          "  (ipm and ipopt_exact rows: that solver alone). ratio = ipm (or default) / peer,\n"
          "  medians; equal opt = both succeeded and |J_a - J_b| <= 1e-4 (1 + |J|); failures =\n"
          "  not a checked plan (statuses in the JSON). CPU =\n"
          "  this process's CPU time, up to the checked plan. Machine load during the run: "
          f"{os.getloadavg()[0]:.1f} (1-min average, {os.cpu_count()} cores)")
    verdicts = _verdicts(speed)
    _table("Goals (issue 12): the default paths (cold: "
           f"{MEASURED_COLD_METHOD}, then the other solver; warm: {MEASURED_WARM_METHOD}) "
           "against the peer, CPU", ["goal", "measured", "verdict"], verdicts)
    _table("Warm re-plans of the interior point that fell back to IPOPT warm (their outcome; the "
           "default rows count the fallback's result)", ["N", "kind", "ipm outcome", "count"],
           _fallback_rows(speed))
    report["speed"] = speed
    report["speed_table"] = rows
    report["verdicts"] = verdicts


# goals of issue 12 at GOAL_N (CPU ms, ratios to the peer's median) and at every N (failures)
GOAL_N = 40
GOAL_WARM_RATIO, GOAL_WARM_MEDIAN_MS = 0.5, 6.0
GOAL_COLD_RATIO, GOAL_COLD_MEDIAN_MS, GOAL_COLD_P99_MS = 1.0, 40.0, 150.0


def _verdicts(speed: dict) -> list[list]:
    """[goal, measured, PASS / FAIL] of the default cold and warm paths."""
    def cpu(n: int, key: str) -> np.ndarray:
        return np.array(speed[n]["records"][key]["cpu"]) * 1e3

    warm, cold = cpu(GOAL_N, "warm/default"), cpu(GOAL_N, "cold/default")
    peer_w, peer_c = _pct(cpu(GOAL_N, f"warm/{PEER}"), 50), _pct(cpu(GOAL_N, f"cold/{PEER}"), 50)
    checks = [
        (f"N = {GOAL_N} warm median <= {GOAL_WARM_RATIO}x the peer's", _pct(warm, 50) / peer_w,
         GOAL_WARM_RATIO),
        (f"N = {GOAL_N} warm median <= {GOAL_WARM_MEDIAN_MS:g} ms", _pct(warm, 50),
         GOAL_WARM_MEDIAN_MS),
        (f"N = {GOAL_N} cold median <= {GOAL_COLD_RATIO}x the peer's", _pct(cold, 50) / peer_c,
         GOAL_COLD_RATIO),
        (f"N = {GOAL_N} cold median <= {GOAL_COLD_MEDIAN_MS:g} ms", _pct(cold, 50),
         GOAL_COLD_MEDIAN_MS),
        (f"N = {GOAL_N} cold p99 <= {GOAL_COLD_P99_MS:g} ms", _pct(cold, 99), GOAL_COLD_P99_MS),
    ]
    rows = [[name, f"{v:.3g}", "PASS" if v <= goal else "FAIL"] for name, v, goal in checks]
    for n, res in speed.items():
        for kind in ("cold", "warm"):
            fails = res["records"][f"{kind}/default"]["fail"]
            total = fails + len(res["records"][f"{kind}/default"]["cpu"])
            rows.append([f"N = {n} {kind} failures = 0", f"{fails}/{total}",
                         "PASS" if fails == 0 else "FAIL"])
    return rows


def _fallback_rows(speed: dict) -> list[list]:
    """[N, kind, typed outcome of the interior point (plan status / solver status), count] of
    the warm re-plans that fell back to IPOPT."""
    rows = []
    for n, res in speed.items():
        for kind, counts in res.get("warm_fallbacks", {}).items():
            for outcome, c in sorted(counts.items()):
                rows.append([n, kind, outcome, c])
    return rows or [["-", "-", "none", 0]]


def _factorization_peer(spec, report: dict, quick: bool, seed: int) -> None:
    """The interior point's KKT factorization (docking/kkt.py: banded LDL' with inertia,
    numba) beside its library peer, LAPACK's banded LU, on the KKT matrices of cold solves
    (2 problems per N; 4 without ``--quick``)."""
    rows = []
    for n in (20, 40, 80):
        ocp = DockingOcp(spec, OcpSettings(knots=n, cold_method="ipm", cold_alternate=False))
        solver = ocp.interface_solver("ipm")
        solver.kkt_log = []
        rng = np.random.default_rng([seed, n])
        for _ in range(2 if quick else 4):
            st, pal = _random_problem(rng, spec.forks.tip_x)
            ocp.solve(st, pal, warm_start=False, options=SolveOptions(fallback=False,
                                                                      alternate=False))
        cmp = compare_factorizations(solver.kkt_log, seed=seed)
        solver.kkt_log = None
        rows.append([n, cmp["matrices"], cmp["ldl_s"] * 1e3, cmp["lu_s"] * 1e3, cmp["ratio"],
                     cmp["max_rel_diff"], cmp["ldl_refused"]])
    _table("KKT factorization + solve on the same matrices (cold solves' KKT systems): banded "
           "LDL' (numba) vs LAPACK banded LU (dgbtrf/dgbtrs), best of 3, medians",
           ["N", "matrices", "LDL' [ms]", "LU [ms]", "ratio LDL'/LU", "max rel diff",
            "LDL' refused"], rows)
    report["factorization_peer"] = rows
