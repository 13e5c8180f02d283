"""``rlpf-dock bench ocp``: the docking OCP's figures.

1. Figure 13 reproduced: two manoeuvres to a pallet about 4 m ahead (front face 4 m ahead of the
   fork tips) from two initial headings, T, s and J printed (PNG next to ``--out``).
2. Correctness: the returned profile integrated open loop by Drake's Simulator with the same
   model ends within 1 cm / 0.2 deg of the engagement pose; limits at and between the knots.
3. Speed at N = 20, 40, 80 over random docking problems: cold solve and warm re-solve after the
   truck moved 0.1 s along the plan and the pallet estimate moved by a few cm / tenths of a
   degree; median and p99 for SNOPT and for the exact-Hessian interior point, split into the
   numpy evaluation, the KKT linear algebra and the rest.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from docking.dynamics import NX
from docking.ocp import DockingOcp, DockingPlan, OcpSettings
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
    z = plan.state_trajectory(ocp.params).value(dt).ravel()[:NX]
    p = plan.pallet
    pal = Pose2(p.x + rng.normal(0, 0.03), p.y + rng.normal(0, 0.03),
                p.yaw + np.radians(rng.normal(0, 0.3)))
    return z, pal


def main(quick: bool = False, seed: int = 0, out: str | None = None) -> int:
    spec = load_vehicle("reference-forklift")
    report: dict = {"vehicle": spec.name, "quick": quick, "seed": seed}
    tip = spec.forks.tip_x
    # 1. Figure 13 -----------------------------------------------------------------------------
    ocp = DockingOcp(spec, OcpSettings(knots=40))
    pallet = Pose2(tip + FIG13_AHEAD, 0.0, 0.0)
    fig_plans, rows = [], []
    for psi0 in FIG13_HEADINGS:
        plan = ocp.solve([0.0, 0.0, psi0, 0.0], pallet, warm_start=False)
        fig_plans.append(plan)
        c = plan.cost
        rows.append([f"{np.degrees(psi0):+.0f}", plan.status.value, plan.T, plan.distance,
                     c.get("J", float("nan")), c.get("time", 0.0), c.get("distance", 0.0),
                     c.get("steer", 0.0), c.get("drive", 0.0), plan.solve_time * 1e3])
    _table(f"Figure 13: pallet X_VP = ({pallet.x:.2f}, 0, 0) (face {FIG13_AHEAD} m ahead of the "
           "fork tips), start at rest, N = 40, default solver (interior point, SNOPT "
           "fallback)",
           ["psi0 [deg]", "status", "T [s]", "s [m]", "J", "wT*T", "wS*s", "steer", "drive",
            "solve [ms]"], rows)
    report["figure13"] = [dict(zip(["psi0_deg", "status", "T", "s", "J", "J_time", "J_dist",
                                    "J_steer", "J_drive", "solve_ms"], r, strict=True))
                          for r in rows]
    if out:
        from docking.plot import plot_plans

        png = Path(out).with_suffix(".fig13.png")
        if all(p.success for p in fig_plans):
            plot_plans(fig_plans, spec, ocp.params, png,
                       labels=[f"psi0 = {np.degrees(h):+.0f} deg" for h in FIG13_HEADINGS],
                       title="Figure 13: rear wheel (solid), front wheels (dashed)")
            print(f"  plot: {png}")
    # 2. correctness ---------------------------------------------------------------------------
    rng = np.random.default_rng(seed)
    rows = []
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
    # 3. speed ---------------------------------------------------------------------------------
    n_problems = 12 if quick else 50
    rows, speed = [], {}
    kinds = ("cold_snopt", "cold_ipm", "cold_default", "warm_snopt", "warm_ipm",
             "warm_ipm_chain")
    for n in (20, 40, 80):
        o = DockingOcp(spec, OcpSettings(knots=n, cold_method="nlp"))  # cold SNOPT, warm ipm
        oi = DockingOcp(spec, OcpSettings(knots=n, cold_method="ipm"))
        oi.nlp_fallback = False  # the interior point alone, cold
        rec: dict[str, dict[str, list]] = {k: {"t": [], "cpu": [], "ev": [], "lin": [],
                                               "it": []} for k in kinds}
        fails = {k: 0 for k in kinds}
        fallbacks = 0
        prng = np.random.default_rng(seed + n)
        t_bench = time.perf_counter()

        def keep(kind: str, plan: DockingPlan, it=None, rec=rec, fails=fails) -> None:
            if not plan.success:
                fails[kind] += 1
                return
            r = rec[kind]
            r["t"].append(plan.solve_time)
            r["cpu"].append(plan.cpu_time)
            r["ev"].append(plan.python_time)
            r["lin"].append(plan.linalg_time)
            if it is None:
                it = plan.iterations if plan.iterations is not None else float("nan")
            r["it"].append(float(it))

        for _ in range(n_problems):
            st, pal = _random_problem(prng, tip)
            pi = oi.solve(st, pal, warm_start=False)
            keep("cold_ipm", pi)
            plan = o.solve(st, pal, warm_start=False)
            keep("cold_snopt", plan, it=o.n_evals / len(o.defect_bindings))
            # the default cold solve: the interior point, SNOPT when it fails (same problem)
            if pi.success:
                keep("cold_default", pi)
            elif plan.success:
                rec["cold_default"]["t"].append(pi.solve_time + plan.solve_time)
                rec["cold_default"]["cpu"].append(pi.cpu_time + plan.cpu_time)
                rec["cold_default"]["ev"].append(pi.python_time + plan.python_time)
                rec["cold_default"]["lin"].append(float("nan"))
                rec["cold_default"]["it"].append(float("nan"))
            else:
                fails["cold_default"] += 1
            if not plan.success:
                continue
            z1, pal1 = _moved(plan, o, prng)
            # the same warm re-solve with SNOPT alone, for comparison
            o.settings = replace(o.settings, warm_method="nlp")
            p_nlp = o.solve(z1, pal1, warm_start=True)
            o.settings = replace(o.settings, warm_method="ipm")
            keep("warm_snopt", p_nlp, it=o.n_evals / len(o.defect_bindings))
            o._last = plan
            o.forget_multipliers()
            plan2 = o.solve(z1, pal1, warm_start=True)  # after SNOPT: no multipliers stored
            fallbacks += plan2.solver != "ipm"
            keep("warm_ipm", plan2)
            if plan2.success:  # the next re-solve of the receding horizon: fully warm
                z2, pal2 = _moved(plan2, o, prng)
                plan3 = o.solve(z2, pal2, warm_start=True)
                fallbacks += plan3.solver != "ipm"
                keep("warm_ipm_chain", plan3)
        speed[n] = {k: {q: [float(v) for v in vals] for q, vals in r.items()}
                    for k, r in rec.items()}
        speed[n]["fails"] = fails
        speed[n]["ipm_fallbacks_to_snopt"] = fallbacks
        for kind in kinds:
            r = rec[kind]
            t = np.array(r["t"]) * 1e3
            cpu = np.array(r["cpu"]) * 1e3
            ev = np.array(r["ev"]) * 1e3
            lin = np.array(r["lin"]) * 1e3
            rows.append([n, kind, f"{len(t)}/{len(t) + fails[kind]}", _pct(t, 50), _pct(t, 99),
                         _pct(cpu, 50), _pct(cpu, 99), _pct(ev, 50),
                         _pct(lin, 50) if np.isfinite(lin).any() else "-",
                         _pct(t - ev - np.nan_to_num(lin), 50), _pct(r["it"], 50)])
        print(f"  (N = {n}: {time.perf_counter() - t_bench:.1f} s; interior-point warm "
              f"re-solves that fell back to SNOPT: {fallbacks})", flush=True)
    _table(f"Speed: {n_problems} random docking problems per N, one thread (warm = re-solve "
           "after 0.1 s along the plan, pallet moved ~3 cm / 0.3 deg)",
           ["N", "solve", "ok", "wall med [ms]", "wall p99", "CPU med [ms]", "CPU p99",
            "python med", "KKT linalg med", "rest med", "iter med"], rows)
    print("  cold_snopt: SNOPT from the kinematic guess; cold_ipm: the exact-Hessian interior\n"
          "  point alone from the same guess, then (if it fails) from slower kinematic guesses\n"
          "  (failures counted, no SNOPT fallback); cold_default: the\n"
          "  default, the interior point then SNOPT when it fails (sum of both times);\n"
          "  warm_snopt: SNOPT from the warm start; warm_ipm: the interior point after a SNOPT\n"
          "  plan (no stored multipliers; SNOPT fallback counted in the time);\n"
          "  warm_ipm_chain: the next re-solve, with the interior point's own multipliers")
    print("  python = defect/Jacobian/Hessian evaluation in numpy (for SNOPT: its Python\n"
          "  callbacks); KKT linalg = assembly and banded LU; rest = the remainder of the wall\n"
          "  time (SNOPT + Drake's wrapper, or the interior point's own vector bookkeeping,\n"
          "  and for both the checks of the plan: limits between the knots, accuracy)")
    print("  iterations: interior-point iterations, or SNOPT function evaluations; CPU = this\n"
          "  process's CPU time during the solve (its time on a dedicated core); the other\n"
          "  columns are wall times. Machine load during the run: "
          f"{os.getloadavg()[0]:.1f} (1-min average, {os.cpu_count()} cores)")
    print("  goals at N = 40: cold <= 150 ms, warm <= 20 ms (median)")
    report["speed"] = speed
    report["speed_table"] = rows
    if out:
        Path(out).write_text(json.dumps(report, indent=2, default=str))
        print(f"wrote {out}")
    return 0
