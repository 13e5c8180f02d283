"""IPOPT with exact Hessians (the one the casadi wheel bundles, MUMPS) as a solver of a
:class:`docking.nlp.DockingNlp`.

Which and why: the problem is rebuilt once on CasADi ``SX`` symbols from the *same* pieces the
NLP's numpy callbacks use: :func:`docking.dynamics.dynamics_components` and
:func:`~docking.dynamics.travel_rate` (scalar-generic, :mod:`docking.scalar` has a CasADi
namespace), :func:`docking.collocation.hs_midpoint` / :func:`~docking.collocation.hs_defect`, the
NLP's index maps, scales, bounds and cost pattern. CasADi then differentiates it (exact
Jacobian and Lagrangian Hessian in its compiled virtual machine) and IPOPT calls it without
Python in the loop. Driving IPOPT through the NLP's Python callbacks instead (``casadi.Callback``
or cyipopt) would cost a Python round trip per evaluation, the very overhead this peer is
meant to show the project's solver against; cyipopt would also need Debian's
coinor-libipopt, casadi ships its own. The cost coefficients (Q's values in the NLP's fixed
pattern, c) are parameters, the bounds arguments: nothing is rebuilt per solve.
"""

from __future__ import annotations

import hashlib
import time

import numpy as np

from docking.collocation import NZ, hs_defect, hs_midpoint
from docking.dynamics import NU, NX, PSI, R, U, X, Y, dynamics_components, travel_rate
from docking.keepout import PARAMS, slot_value
from docking.nlp import DockingNlp, NlpOutcome, SolverStatus
from docking.scalar import ops

_STATUS = {
    "Solve_Succeeded": SolverStatus.CONVERGED,
    "Solved_To_Acceptable_Level": SolverStatus.CONVERGED,
    "Maximum_Iterations_Exceeded": SolverStatus.ITERATION_LIMIT,
    "Maximum_CpuTime_Exceeded": SolverStatus.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": SolverStatus.TIME_LIMIT,
    "Infeasible_Problem_Detected": SolverStatus.INFEASIBLE,
    "Restoration_Failed": SolverStatus.LINE_SEARCH_FAILED,
    "Error_In_Step_Computation": SolverStatus.SINGULAR,
    "Invalid_Number_Detected": SolverStatus.NUMERICAL,
    "Search_Direction_Becomes_Too_Small": SolverStatus.STALLED,
}
# IPOPT options of a cold start: the first barrier parameter (IPOPT's mu_init, default 0.1).
# Measured on 30 random problems per N (bench ocp's, first kinematic guess): iterations at
# N = 20 / 40 / 80 from 26 / 26 / 28.5 (0.1) to 17 / 16 / 16.5 (1e-3), same successes
# Tried and not taken: the step of the constraint multipliers alpha_for_y "min-dual-infeas"
# (IPOPT's default "primal"). Default cold path (refine_first), CPU ms median / p90 / p99 and
# iterations sum, 40 held-out problems per N: N = 40 62 / 81 / 954, 828 it against primal's
# 71 / 249 / 819, 1190 it; N = 20 38 / 395 / 1320 against 41 / 351 / 708; plans at standstill
# of the closed loop (N = 30, 106 plans of bench docking seeds 0-59 and four more), modelled
# ms p99 368 against 214 (two plans of 100+ iterations more). Better medians, worse tails
COLD_OPTIONS = {"mu_init": 1e-3}
# IPOPT options of a warm start (the multipliers of the last solve, a small barrier parameter)
WARM_OPTIONS = {"warm_start_init_point": "yes", "mu_init": 1e-6,
                "warm_start_bound_push": 1e-6, "warm_start_bound_frac": 1e-6,
                "warm_start_slack_bound_push": 1e-6, "warm_start_slack_bound_frac": 1e-6,
                "warm_start_mult_bound_push": 1e-6}


def casadi_functions(nlp: DockingNlp):
    """(x, p, f, g) CasADi SX: decision vector, parameters (Q values, c, the keep-out slots'
    parameters), cost, g(x)."""
    import casadi as ca

    N, n = nlp.N, nlp.n
    x = ca.SX.sym("x", n)
    q = ca.SX.sym("q", len(nlp.q_rows))
    c = ca.SX.sym("c", n)
    y = ca.SX.sym("y", NX + NU)
    comps = dynamics_components([y[i] for i in range(NX)], [y[NX + i] for i in range(NU)],
                                nlp.params)
    comps.append(travel_rate([y[i] for i in range(NX)], nlp.params))
    fdyn = ca.Function("f", [y], [ca.vertcat(*comps)])
    kv = ca.reshape(x[nlp.kidx.ravel().tolist()], nlp.kidx.shape[1], N + 1)
    kv = kv * ca.DM(nlp.ksc.T)  # (14, N+1), physical
    Z, W = kv[:NZ, :], kv[NZ:, :]
    T = x[nlp.tidx] * float(nlp.scale[nlp.tidx])
    h = 1.0 / N
    fmap = fdyn.map(N + 1)
    F = fmap(ca.vertcat(Z[:NX, :], W))
    Zc = hs_midpoint(Z[:, :-1], Z[:, 1:], F[:, :-1], F[:, 1:], T * h / 8.0)
    Wc = 0.5 * (W[:, :-1] + W[:, 1:])
    Fc = fdyn.map(N)(ca.vertcat(Zc[:NX, :], Wc))
    D = hs_defect(Z[:, :-1], Z[:, 1:], F[:, :-1], Fc, F[:, 1:], T * h / 6.0)
    D = D / ca.repmat(ca.DM(nlp.row_scale), 1, N)
    lat = (Z[U, 1:] * Z[R, 1:]).T
    ko = ca.SX.sym("ko", nlp.m_ko * PARAMS)
    g = ca.vertcat(ca.vec(D), lat)
    if nlp.m_ko:  # slot j of knot 1 + j // K, its parameters in column j
        P = ca.reshape(ko, PARAMS, nlp.m_ko)
        at = [1 + j // nlp.slots for j in range(nlp.m_ko)]
        gk = slot_value(Z[X, at], Z[Y, at], Z[PSI, at], P[0, :], P[1, :], P[2, :], P[3, :],
                        ops(Z))
        g = ca.vertcat(g, gk.T)
    qr, qc = nlp.q_rows.tolist(), nlp.q_cols.tolist()
    f = 0.5 * ca.dot(q, x[qr] * x[qc]) + ca.dot(c, x)
    return x, ca.vertcat(q, c, ko), f, g


# IPOPT instances built in this process, keyed by a hash of the problem's serialized CasADi
# graph (x, p) -> (f, g) and the IPOPT options: CasADi derives the Hessian at construction
# (~0.5 s per instance), and a closed-loop trial builds the same two (cold, warm) as the last.
# A solver call keeps nothing between calls but the stats read right after it.
_BUILT: dict = {}
_BUILT_MAX = 16


class CasadiIpopt:
    """IPOPT (exact Hessian, MUMPS) on a :class:`DockingNlp`; same call as the interior point's
    :meth:`docking.ipm.InteriorPointSolver.solve`."""

    name = "ipopt_exact"

    def __init__(self, nlp: DockingNlp, tol: float = 1e-6, max_iter: int = 100,
                 options: dict | None = None):
        self.nlp = nlp
        self.tol, self.max_iter = tol, max_iter
        self.options = dict(options or {})
        self._funcs = casadi_functions(nlp)
        self._solvers: dict = {}
        self._graph: str | None = None  # hash of the serialized problem graph (_BUILT's key)
        self.warm: tuple[np.ndarray, np.ndarray] | None = None  # lam_x, lam_g of the last solve
        self.last_outcome: NlpOutcome | None = None

    def _solver(self, warm: bool, max_iter: int, time_limit: float | None):
        import casadi as ca

        key = (warm, max_iter, time_limit)
        if key not in self._solvers:
            x, p, f, g = self._funcs
            ip = {"tol": self.tol, "constr_viol_tol": self.tol, "max_iter": int(max_iter),
                  "print_level": 0, "sb": "yes", "linear_solver": "mumps"}
            if time_limit is not None:
                ip["max_cpu_time"] = max(float(time_limit), 1e-6)
            ip.update(WARM_OPTIONS if warm else COLD_OPTIONS)
            ip.update(self.options)
            if self._graph is None:
                fn = ca.Function("nlp", [x, p], [f, g])
                self._graph = hashlib.sha256(fn.serialize().encode()).hexdigest()
            built = (self._graph, repr(sorted(ip.items())))
            if built not in _BUILT:
                if len(_BUILT) >= _BUILT_MAX:
                    _BUILT.pop(next(iter(_BUILT)))
                _BUILT[built] = ca.nlpsol("docking", "ipopt", {"x": x, "p": p, "f": f, "g": g},
                                          {"ipopt": ip, "print_time": False,
                                           "error_on_fail": False})
            self._solvers[key] = _BUILT[built]
        return self._solvers[key]

    def prebuild(self, cold_max_iter: int, warm_max_iter: int) -> None:
        """Build the cold and warm IPOPT instances of these budgets now (CasADi derives the
        Hessian at construction: ~0.5-2 s) rather than in the first solve; and the cold one of
        the warm budget (a refinement's solve from the coarse plan, without multipliers)."""
        self._solver(False, int(cold_max_iter), None)
        self._solver(True, int(warm_max_iter), None)
        self._solver(False, int(warm_max_iter), None)

    def export_multipliers(self) -> tuple[np.ndarray, np.ndarray] | None:
        """lam_x (n,), lam_g (m,) of the last converged solve (None: none stored)."""
        return None if self.warm is None else (self.warm[0].copy(), self.warm[1].copy())

    def import_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray) -> None:
        """Another solver's multipliers (IPOPT's convention) for the next warm start."""
        self.warm = (np.array(lam_x, dtype=float), np.array(lam_g, dtype=float))

    def shift_warm(self, q: np.ndarray) -> None:
        """Re-sample the stored multipliers at the fractional old knot positions q (N+1,) of
        a shifted warm start (:meth:`docking.nlp.DockingNlp.shift_x` / ``shift_g``)."""
        if self.warm is not None:
            self.warm = (self.nlp.shift_x(self.warm[0], q), self.nlp.shift_g(self.warm[1], q))

    def solve(self, x0: np.ndarray, warm: bool = False, time_limit: float | None = None,
              max_iter: int | None = None, restart: bool = False) -> NlpOutcome:
        """Solve from x0 (scaled); ``warm`` (and not ``restart``) with the last solve's
        multipliers. ``time_limit`` (CPU s, IPOPT's max_cpu_time) is the real-time mode."""
        nlp = self.nlp
        max_iter = self.max_iter if max_iter is None else int(max_iter)
        use_warm = warm and not restart and self.warm is not None
        solver = self._solver(use_warm, max_iter, time_limit)
        cost = nlp.cost()
        lbx, ubx = nlp.bounds()
        lbg, ubg = nlp.constraint_bounds()
        args = {"x0": np.clip(x0, lbx, ubx),
                "p": np.r_[cost.q_vals, cost.c, nlp.keepout_params().ravel()],
                "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if use_warm:
            args["lam_x0"], args["lam_g0"] = self.warm
        t0 = time.perf_counter()
        sol = solver(**args)
        wall = time.perf_counter() - t0
        st = solver.stats()
        x = np.array(sol["x"]).ravel()
        g = np.array(sol["g"]).ravel()
        viol = float(np.max(np.maximum(lbg - g, g - ubg), initial=0.0))
        ret = str(st.get("return_status", "unknown"))
        status = _STATUS.get(ret, SolverStatus.FAILED)
        if status is SolverStatus.CONVERGED or status is SolverStatus.TIME_LIMIT:
            self.warm = (np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel())
        ev = sum(float(v) for k, v in st.items() if k.startswith("t_wall_nlp"))
        self.last_outcome = NlpOutcome(
            x, status, int(st.get("iter_count", 0)), ev, wall - ev, viol,
            f"IPOPT (exact Hessian): {ret}", restarted=restart and warm)
        return self.last_outcome


__all__ = ["COLD_OPTIONS", "CasadiIpopt", "WARM_OPTIONS", "casadi_functions"]
