"""Exact-Hessian primal-dual interior-point solver of a :class:`docking.nlp.DockingNlp`.

The algorithm is IPOPT's (Waechter and Biegler 2006, "On the implementation of an
interior-point filter line-search algorithm for large-scale nonlinear programming", Math.
Program. 106) in a reduced form: log barrier on the bounds, primal-dual Newton steps on the
KKT system with the bound multipliers eliminated, fraction-to-the-boundary rule, monotone
(Fiacco-McCormick) barrier decrease, and the filter line search on (theta = |c|_1, phi =
barrier objective) with the switching condition, the Armijo test and one second-order
correction; no restoration phase (a stall is reported instead). The KKT matrix, in stage
order, is banded except for the manoeuvre time's row and column; it is factored by the banded
LDL' of :class:`docking.kkt.BandLdlKkt` (numba; T's pivot is the Schur complement), whose
inertia drives IPOPT's inertia correction (Section 3.1). Without numba it is LAPACK's banded LU
(:class:`docking.kkt.BorderedBandedKkt`, the peer ``bench ocp`` compares it with), which gives
no inertia: then the inertia-free curvature test of Chiang and Zavala (2016) is used.

It solves, with one slack s per inequality row of g (lbg < ubg),

    min  1/2 x'Qx + c'x   s.t.  g_eq(x) - lbg_eq = 0,  g_in(x) - s = 0,
                                lbx <= x <= ubx,  lbg_in <= s <= ubg_in;

fixed variables (lbx = ubx: the measured start, the engagement pose) are eliminated. Its
only view of the problem is the :class:`~docking.nlp.DockingNlp` interface. The constants
below carry the paper's names (Section 2 and 3; IPOPT's defaults unless noted).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from docking import kkt as _kkt
from docking.kkt import BandLdlKkt, BorderedBandedKkt
from docking.nlp import BORDER, DockingNlp, NlpOutcome, SolverStatus

IpmStatus = SolverStatus  # the interior point's outcomes (shared by the NLP's solvers)
IpmOutcome = NlpOutcome

# --- Waechter and Biegler (2006) ---------------------------------------------------------------
KAPPA_EPS = 10.0  # barrier subproblem solved when E_mu <= kappa_eps mu (eq. 7)
KAPPA_MU = 0.2  # barrier update mu+ = max(eps/10, min(kappa_mu mu, mu^theta_mu)) (eq. 7)
THETA_MU = 1.5
TAU_MIN = 0.99  # fraction to the boundary: tau = max(tau_min, 1 - mu) (eq. 8)
S_MAX = 100.0  # scaling of the optimality error: s_d = max(s_max, mean |multiplier|) / s_max
KAPPA_SIGMA = 1e10  # bound multipliers kept within [mu / (kappa_sigma s), kappa_sigma mu / s]
GAMMA_THETA = 1e-5  # filter envelope (eq. 18)
GAMMA_PHI = 1e-8
DELTA_SWITCH = 1.0  # switching condition alpha (-grad phi'd)^s_phi > delta theta^s_theta
S_THETA = 1.1
S_PHI = 2.3
ETA_PHI = 1e-4  # Armijo condition on phi (eq. 20)
THETA_MAX_FACT = 1e4  # theta_max = 1e4 max(1, theta_0)
THETA_MIN_FACT = 1e-4  # theta_min = 1e-4 max(1, theta_0)
KAPPA_1 = 1e-2  # initial push into the bounds (bound_push and bound_frac, Section 3.6)
MU_INIT = 0.1  # IPOPT's default initial barrier parameter
# initial barrier parameter of a cold start here (as the peer's cold mu_init, docking/
# casadi_ipopt.py COLD_OPTIONS). Measured with the LDL' and IPOPT's inertia correction, 30
# held-out random problems per N (bench ocp's generator, seeds 1000 + N), cold iterations median
# N = 20 / 40 / 80: 24 / 27 / 29 (0.1) -> 16 / 15 / 17, CPU ms 45 / 67 / 127 -> 28 / 40 / 71,
# same successes (30/30 each), equal optima with IPOPT 25 / 25 / 28 -> 27 / 28 / 30 of 30
MU_INIT_COLD = 1e-3
# inertia correction (Section 3.1): delta_w from max(delta_w_min, kappa_w^- last) on, x kappa_w^+
DELTA_W_0 = 1e-4  # first trial (IPOPT's first_hessian_perturbation)
KAPPA_W_MINUS = 1.0 / 3.0
KAPPA_W_PLUS = 8.0
DELTA_W_MAX = 1e8  # (IPOPT: 1e20) give up beyond this shift
DELTA_W_MIN = 1e-20  # smallest shift after a last one (IC-2)
DELTA_C = 1e-9  # constant regularization of the constraint block (IPOPT: only when singular)
KAPPA_W_PLUS_BAR = 100.0  # delta_w x this when there was no last shift (IC-4)
DELTA_C_BAR = 1e-8  # a singular KKT matrix: delta_c = delta_c_bar mu^kappa_c (IC-1)
KAPPA_C = 0.25
# KKT factorizations (docking/kkt.py): the banded LDL' with its inertia (numba), or LAPACK's
# banded LU with partial pivoting (no inertia: the curvature test); the default is the
# faster, measured by bench ocp (compare_factorizations)
KKT_LDL, KKT_LU = "ldl", "lu"
# inertia corrections: IPOPT's (Sec. 3.1: the inertia of the factorization) or the
# inertia-free curvature test of Chiang and Zavala (2016)
INERTIA_IPOPT, INERTIA_CURVATURE = "inertia", "curvature"
# line search (not in the paper: this implementation's limits)
LS_MAX_TRIALS = 14  # step halvings per iteration
ALPHA_MIN = 1e-9
STALL_ALPHA = 1e-3  # a step shorter than this ...
STALL_STEPS = 5  # ... this many times in a row: stalled (IPOPT would restore feasibility)
# Chiang and Zavala (2016): curvature along the tangential step d_t'W d_t >= kappa |d_t|^2
CURV_KAPPA = 1e-10
MULT_LS_MAX = 1e3  # least-squares constraint multipliers larger than this are dropped (y = 0)


@dataclass
class _Warm:
    y: np.ndarray
    zl: np.ndarray
    zu: np.ndarray
    mu: float | None = None  # barrier parameter to resume with (None: warm_mu)


@dataclass
class _Problem:
    """One solve's data on the free variables (x then slacks) and rows."""

    lb: np.ndarray  # bounds of all variables (x, s)
    ub: np.ndarray
    fixed: np.ndarray
    free: np.ndarray
    hasl: np.ndarray  # on the free variables
    hasu: np.ndarray
    lbf: np.ndarray
    ubf: np.ndarray
    Q: object  # CSR
    c: np.ndarray
    qvals: np.ndarray
    pat: _Pattern


@dataclass
class _Pattern:
    """KKT index maps on the free variables (fixed rows and columns dropped) and the banded
    factorization object; cached while the fixed set stays the same."""

    key: tuple
    nf: int
    hmask: np.ndarray  # Hessian entries of free pairs
    w_r: np.ndarray  # rows / cols (free indexing) of the Hessian and Q entries kept
    w_c: np.ndarray
    jmask: np.ndarray  # Jacobian entries of free columns
    jr: np.ndarray  # their rows
    jc: np.ndarray  # their free columns
    jidx: np.ndarray  # their positions in the Jacobian values
    kkt: BandLdlKkt | BorderedBandedKkt


@dataclass
class _Iterate:
    v: np.ndarray  # all variables (x, s); fixed ones at their value
    y: np.ndarray  # constraint multipliers (m,)
    zl: np.ndarray  # bound multipliers (free variables)
    zu: np.ndarray
    mu: float
    cv: np.ndarray  # c(v) (m,)
    jv: np.ndarray  # Jacobian values (full pattern)
    ev: dict  # the NLP's evaluation at v (for the Hessian)


class _Stop(Exception):  # noqa: N818
    """Ends a solve with an outcome (status, reason)."""

    def __init__(self, status: SolverStatus, reason: str):
        super().__init__(reason)
        self.status, self.reason = status, reason


class InteriorPointSolver:
    """Built once from a :class:`docking.nlp.DockingNlp` (or an object with ``.nlp``, e.g.
    the :class:`docking.ocp.DockingOcp`); re-reads its bounds and costs at each solve."""

    def __init__(self, nlp: DockingNlp, tol: float = 1e-6, max_iter: int = 60):
        nlp = getattr(nlp, "nlp", nlp)
        self.nlp = nlp
        n, m = nlp.n, nlp.m
        self.n, self.m = n, m
        lbg, ubg = nlp.constraint_bounds()
        self.ineq = np.flatnonzero(lbg < ubg)  # rows with a slack
        self.eq = np.flatnonzero(lbg == ubg)
        self._lbg_eq = lbg[self.eq]
        self.nv = n + len(self.ineq)
        self.tol, self.max_iter = tol, max_iter
        ns = len(self.ineq)
        self.jrows = np.concatenate([nlp.jac_rows, self.ineq])
        self.jcols = np.concatenate([nlp.jac_cols, n + np.arange(ns)])
        self._minus_ones = -np.ones(ns)  # d(g_in - s)/ds
        self._stage_lists()
        self.warm: _Warm | None = None
        self.last_outcome: NlpOutcome | None = None
        self._pattern: tuple[_Pattern, np.ndarray] | None = None  # and the mask of Q's entries
        self.cold_mu = MU_INIT_COLD  # initial barrier parameter of a cold start
        self.warm_mu = 1e-7  # initial barrier parameter of a warm start
        self.warm_push = 1e-5  # relative push of a warm start into the bounds
        # initial barrier parameter of a warm start without multipliers (a refinement's, from
        # the coarse plan): 1e-3, as IPOPT starts without them (COLD_OPTIONS). At 1e-6 the
        # closed loop's first plan of bench seed 64 (N = 30 -> 60) did not converge in 60
        # iterations, and the plan took 279 (the third guess); at 1e-4 81, at 1e-3 61
        self.semi_warm_mu = 1e-3
        self.restart_mu = 1e-3  # initial barrier parameter and push of a restarted warm start
        self.restart_push = 1e-3
        self.jump_viol: float | None = 0.05  # initial scaled violation of a warm start above
        #   which it starts as a restart (None: never)
        self.curv_kappa = CURV_KAPPA
        self.kkt_method = KKT_LDL if _kkt.ENABLED else KKT_LU
        self.inertia_rule = INERTIA_IPOPT
        self.kkt_log: list | None = None  # a list: every factored KKT matrix appended (the
        #   factorization object and its values), for the factorization benchmark
        if self.kkt_method == KKT_LDL:
            _kkt.warm_up()  # numba's compiled kernels loaded before the first (timed) solve

    def _stage_lists(self) -> None:
        """The variables of every stage, and the border."""
        nlp = self.nlp
        slack_stage = nlp.row_stage[self.ineq]
        var_stage = np.r_[nlp.var_stage, slack_stage]
        n_st = int(np.max(nlp.row_stage)) + 2
        self._st_vars = [np.flatnonzero(var_stage[:self.n] == k) for k in range(n_st)]
        self._border = np.flatnonzero(var_stage == BORDER)
        if len(self._border) != 1:
            raise ValueError("the interior point needs exactly one border variable (T)")

    def _row_spans(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First and last stage of the free variables in every row (the border and slacks
        not counted; -1 for none)."""
        nlp = self.nlp
        keep = pos[nlp.jac_cols] >= 0
        keep &= nlp.var_stage[nlp.jac_cols] != BORDER
        r, st = nlp.jac_rows[keep], nlp.var_stage[nlp.jac_cols[keep]]
        lo = np.full(self.m, np.iinfo(np.int64).max)
        hi = np.full(self.m, -1)
        np.minimum.at(lo, r, st)
        np.maximum.at(hi, r, st)
        return np.where(hi < 0, -1, lo), hi

    def _stage_order(self, pos: np.ndarray, nf: int) -> np.ndarray:
        """KKT unknowns (free variables, then rows) in stage order, T last: the KKT matrix is
        banded (half-bandwidth ~ 3 knots' worth) except for T's row and column. The LDL'
        pivots without pivoting, so every row follows free variables it can pivot on (else
        its pivot would be -delta_c): stage k's free variables, then the rows whose free
        variables are all in stage k (the u r rows of knot k) each with its slack after it,
        then the rows from stage k to k+1 (the defects, which pivot on the knot's states:
        d defect / dz ~ I) when stage k has at least as many free variables as they are; else
        (the fixed start) after the next stage's variables. A slack after its row pivots on
        the row even when it has no bounds (no barrier term); a row without free variables
        (at the fixed engagement pose) and its slack are a 2 x 2 block of their own."""
        lo, hi = self._row_spans(pos)
        slack_of = np.full(self.m, -1)
        slack_of[self.ineq] = pos[self.n + np.arange(len(self.ineq))]
        parts, late = [], []

        def put_rows(rows):
            for r in rows:
                parts.extend([nf + r] if slack_of[r] < 0 else [nf + r, slack_of[r]])

        for k, vs in enumerate(self._st_vars):
            pv = pos[vs]
            pv = pv[pv >= 0]
            parts.extend(pv)
            put_rows(late)
            put_rows(np.flatnonzero((lo == k) & (hi == k)))
            span = np.flatnonzero((lo == k) & (hi > k))
            late = [] if len(pv) >= len(span) else list(span)
            if not late:
                put_rows(span)
        put_rows(late)
        put_rows(np.flatnonzero(hi < 0))
        parts.extend(pos[self._border])
        order = np.asarray(parts, dtype=int)
        if len(order) != nf + self.m or len(np.unique(order)) != len(order):
            raise ValueError("the KKT stage order does not cover every unknown once")
        return order

    def _kkt_pattern(self, fixed: np.ndarray, Qc, key: tuple) -> tuple[_Pattern, np.ndarray]:
        """Index maps of the KKT matrix [W + Sigma, J'; J, -delta_c] on the free variables."""
        nlp, m = self.nlp, self.m
        free = np.flatnonzero(~fixed)
        nf = len(free)
        pos = np.full(self.nv, -1)
        pos[free] = np.arange(nf)
        hr, hc = pos[nlp.hess_rows], pos[nlp.hess_cols]
        hmask = (hr >= 0) & (hc >= 0)
        jr, jc = self.jrows, pos[self.jcols]
        jmask = jc >= 0
        qr, qc = pos[Qc.row], pos[Qc.col]
        qmask = (qr >= 0) & (qc >= 0)
        w_r, w_c = np.r_[hr[hmask], qr[qmask]], np.r_[hc[hmask], qc[qmask]]
        k_rows = np.concatenate([w_r, np.arange(nf), nf + jr[jmask], jc[jmask],
                                 nf + np.arange(m)])
        k_cols = np.concatenate([w_c, np.arange(nf), jc[jmask], nf + jr[jmask],
                                 nf + np.arange(m)])
        order = self._stage_order(pos, nf)
        jidx = np.flatnonzero(jmask)
        # where each entry's value lives: (Hessian values, Q values, diagonal, Jacobian
        # values, -delta_c), see _kkt_sources
        nq = int(np.count_nonzero(qmask))
        part = np.repeat(np.arange(5), [np.count_nonzero(hmask), nq, nf, 2 * len(jidx), m])
        idx = np.concatenate([np.flatnonzero(hmask), np.arange(nq), np.arange(nf), jidx, jidx,
                              np.arange(m)])
        kkt = (BandLdlKkt(k_rows, k_cols, order, sources=(part, idx))
               if self.kkt_method == KKT_LDL else BorderedBandedKkt(k_rows, k_cols, order))
        return _Pattern(key, nf, hmask, w_r, w_c, jmask, jr[jmask], jc[jmask], jidx,
                        kkt), qmask

    # --- problem data ---------------------------------------------------------------------------
    def _problem(self) -> _Problem:
        """Cost and bounds over (x, s) from the NLP as it is now; the KKT pattern (cached)."""
        nlp = self.nlp
        cost = nlp.cost()
        lbx, ubx = nlp.bounds()
        lbg, ubg = nlp.constraint_bounds()
        lb = np.r_[lbx, lbg[self.ineq]]
        ub = np.r_[ubx, ubg[self.ineq]]
        fixed = lb == ub
        if np.any(fixed[self._border]):
            raise ValueError("the interior-point solver needs a free manoeuvre time T")
        Qc = cost.Q.tocoo()
        key = (fixed.tobytes(), Qc.row.tobytes(), Qc.col.tobytes())
        if self._pattern is None or self._pattern[0].key != key:
            self._pattern = self._kkt_pattern(fixed, Qc, key)
        pat, qmask = self._pattern
        free = np.flatnonzero(~fixed)
        lbf, ubf = lb[free], ub[free]
        return _Problem(lb, ub, fixed, free, np.isfinite(lbf), np.isfinite(ubf), lbf, ubf,
                        cost.Q, cost.c, Qc.data[qmask], pat)

    def _constraints(self, v: np.ndarray, jac: bool):
        """c(v) (m,): g_eq - lbg_eq and g_in - s; with ``jac`` the Jacobian values."""
        nlp, n = self.nlp, self.n
        g, vals, ev = nlp.constraints(v[:n], jac)
        cv = g.copy()
        cv[self.eq] -= self._lbg_eq
        cv[self.ineq] -= v[n:]
        if not jac:
            return cv, None, None
        return cv, np.concatenate([vals, self._minus_ones]), ev

    def _objective(self, prob: _Problem, v: np.ndarray) -> float:
        x = v[:self.n]
        return float(0.5 * x @ (prob.Q @ x) + prob.c @ x)

    def _barrier(self, prob: _Problem, vf: np.ndarray) -> float:
        """-sum log(slack): +inf on a bound (such a trial point is rejected)."""
        hl, hu = prob.hasl, prob.hasu
        with np.errstate(divide="ignore", invalid="ignore"):
            val = float(-np.sum(np.log(vf[hl] - prob.lbf[hl]))
                        - np.sum(np.log(prob.ubf[hu] - vf[hu])))
        return val if np.isfinite(val) else np.inf

    # --- the solve ------------------------------------------------------------------------------
    def solve(self, x0: np.ndarray, warm: bool = False, time_limit: float | None = None,
              max_iter: int | None = None, restart: bool = False) -> NlpOutcome:
        """Solve from x0 (scaled decision vector); ``warm`` starts with a small barrier
        parameter and the multipliers of the last converged solve (least-squares ones when
        there are none). ``restart``: a warm start that has failed once (typically the
        target jumped and the active bounds change: with a tiny barrier parameter the
        iterates jam against the old ones), again from x0 with a moderate barrier parameter
        and push and without the stored multipliers. ``time_limit`` (CPU s) is the real-time
        mode; without it the result depends on the inputs only. Never raises for a
        numerical failure: see ``status`` and ``reason``."""
        t_start = time.process_time()
        max_iter = self.max_iter if max_iter is None else max_iter
        prob = self._problem()
        self._last_free = prob.free
        self._times = [0.0, 0.0]  # eval, linalg (s)
        it_ = self._initial_point(prob, x0, warm, restart)
        restart = self._restarted
        k = 0
        try:
            for k in range(max_iter + 1):
                if time_limit is not None and time.process_time() - t_start > time_limit:
                    # the iterate and its multipliers, to resume from (real-time iteration:
                    # the next re-solve continues this one's work)
                    self.warm = _Warm(it_.y.copy(), it_.zl.copy(), it_.zu.copy(), it_.mu)
                    raise _Stop(SolverStatus.TIME_LIMIT,
                                f"time limit of {time_limit:.3f} s reached")
                res = self._residuals(prob, it_)
                if res["err0"] <= self.tol:
                    self.warm = _Warm(it_.y.copy(), it_.zl.copy(), it_.zu.copy())
                    return self._outcome(it_, SolverStatus.CONVERGED, k, "converged", restart)
                if k == max_iter:
                    break
                self._update_barrier(prob, it_, res)
                step = self._newton_step(prob, it_, res)
                self._line_search(prob, it_, step)
        except _Stop as stop:
            return self._outcome(it_, stop.status, k, stop.reason, restart)
        return self._outcome(it_, SolverStatus.ITERATION_LIMIT, k,
                             f"no convergence in {max_iter} interior-point iterations", restart)

    def export_multipliers(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The stored multipliers in the NLP's convention (IPOPT's: grad f + J'lam_g + lam_x
        = 0): lam_x (n,) = zu - zl on the free variables (0 on fixed ones), lam_g = y."""
        free = getattr(self, "_last_free", None)
        if self.warm is None or free is None or self.warm.zl.shape != free.shape:
            return None
        full = np.zeros(self.nv)
        full[free] = self.warm.zu - self.warm.zl
        return full[:self.n], self.warm.y.copy()

    def import_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray) -> None:
        """Store another solver's multipliers (IPOPT's convention, see
        :meth:`export_multipliers`) for the next warm start, on the free set of the NLP's
        bounds as they are now: zl = max(-lam_x, 0), zu = max(lam_x, 0); a slack's from its
        row's multiplier (d/ds of y'(g - s): zu_s - zl_s = y)."""
        nlp = self.nlp
        lbx, ubx = nlp.bounds()
        lbg, ubg = nlp.constraint_bounds()
        free = np.flatnonzero(np.r_[lbx, lbg[self.ineq]] != np.r_[ubx, ubg[self.ineq]])
        full = np.r_[np.asarray(lam_x, dtype=float), np.asarray(lam_g, dtype=float)[self.ineq]]
        self.warm = _Warm(np.array(lam_g, dtype=float), np.maximum(-full, 0.0)[free],
                          np.maximum(full, 0.0)[free])
        self._last_free = free

    def shift_warm(self, q: np.ndarray) -> None:
        """Re-sample the stored multipliers at the fractional old knot positions q (N+1,) of a
        shifted warm start (:meth:`docking.nlp.DockingNlp.shift_x` / ``shift_g``): a bound
        that was active at the old time of a knot is active where that time now is."""
        free = getattr(self, "_last_free", None)
        if self.warm is None or free is None or self.warm.zl.shape != free.shape:
            return
        nlp, n = self.nlp, self.n
        out = []
        for zv in (self.warm.zl, self.warm.zu):
            full = np.zeros(self.nv)
            full[free] = zv
            full[:n] = nlp.shift_x(full[:n], q)
            lat = np.zeros(nlp.m)
            lat[self.ineq] = full[n:]
            full[n:] = nlp.shift_g(lat, q)[self.ineq]
            out.append(full[free])
        self.warm = _Warm(nlp.shift_g(self.warm.y, q), out[0], out[1], self.warm.mu)

    def _outcome(self, it_: _Iterate, status: SolverStatus, k: int, reason: str,
                 restart: bool) -> NlpOutcome:
        self.last_outcome = NlpOutcome(it_.v[:self.n], status, k, self._times[0],
                                       self._times[1], float(np.max(np.abs(it_.cv))), reason,
                                       restarted=restart)
        return self.last_outcome

    def _eval(self, v: np.ndarray, jac: bool):
        t0 = time.perf_counter()
        out = self._constraints(v, jac)
        self._times[0] += time.perf_counter() - t0
        return out

    # --- initial point (Section 3.6) ------------------------------------------------------------
    def _initial_point(self, prob: _Problem, x0: np.ndarray, warm: bool,
                       restart: bool) -> _Iterate:
        """x0 with the slacks at g_in(x0), pushed strictly inside the bounds; multipliers and
        barrier parameter of a warm start (the last solution's), a semi-warm one (a warm
        start without stored multipliers, e.g. after an NLP solve: mu / slack and
        least-squares y), a restart or a cold start (IPOPT's defaults: mu = 0.1, z = 1,
        least-squares y). Sets ``_restarted``."""
        n, nf = self.n, prob.pat.nf
        use_warm = (warm and not restart and self.warm is not None
                    and self.warm.zl.shape == (nf,) and self.warm.y.shape == (self.m,))
        v = np.zeros(self.nv)
        v[:n] = x0
        v = np.where(prob.fixed, prob.lb, v)  # (the slacks are never fixed)
        t0 = time.perf_counter()
        g0, _, _ = self.nlp.constraints(v[:n], False)
        self._times[0] += time.perf_counter() - t0
        v[n:] = g0[self.ineq]  # so c(v) = (g_eq - lbg_eq, 0)
        resuming = use_warm and self.warm.mu is not None  # an unconverged iterate
        if warm and not restart and not resuming and self.jump_viol is not None:
            # a warm start far from feasible (the target or the start jumped): the active
            # bounds will change, which a tiny barrier parameter cannot follow (the steps are
            # cut to nothing by the fraction to the boundary): start as a restart
            viol0 = float(np.max(np.abs(g0[self.eq] - self._lbg_eq), initial=0.0))
            restart = viol0 > self.jump_viol
        self._restarted = restart
        use_warm = use_warm and not restart
        semi = warm and not use_warm
        push = (self.restart_push if restart else self.warm_push) if warm else KAPPA_1
        vf = self._push_inside(prob, v[prob.free], push)
        v[prob.free] = vf
        mu = (self.warm.mu if resuming and not restart else self.warm_mu if use_warm
              else self.restart_mu if restart else self.semi_warm_mu if semi else self.cold_mu)
        hasl, hasu = prob.hasl, prob.hasu
        y = None
        if use_warm:
            y = self.warm.y.copy()
            zl = np.where(hasl, np.maximum(self.warm.zl, 1e-2 * mu), 0.0)
            zu = np.where(hasu, np.maximum(self.warm.zu, 1e-2 * mu), 0.0)
        elif semi:
            zl = np.where(hasl, mu / np.where(hasl, vf - prob.lbf, 1.0), 0.0)
            zu = np.where(hasu, mu / np.where(hasu, prob.ubf - vf, 1.0), 0.0)
        else:
            zl = np.where(hasl, 1.0, 0.0)
            zu = np.where(hasu, 1.0, 0.0)
        cv, jv, ev = self._eval(v, True)
        if y is None:
            y = self._least_squares_multipliers(prob, v, jv, zl, zu)
        it_ = _Iterate(v, y, zl, zu, mu, cv, jv, ev)
        theta0 = float(np.sum(np.abs(cv)))
        self._theta_max = THETA_MAX_FACT * max(1.0, theta0)
        self._theta_min = THETA_MIN_FACT * max(1.0, theta0)
        self._filter: list[tuple[float, float]] = []
        self._last_shift = 0.0
        self._short = 0
        return it_

    @staticmethod
    def _push_inside(prob: _Problem, vf: np.ndarray, push: float) -> np.ndarray:
        lbf, ubf = prob.lbf, prob.ubf
        width = np.where(prob.hasl & prob.hasu, ubf - lbf, np.inf)
        pl = np.minimum(push * np.maximum(1.0, np.abs(lbf)), 0.49 * width)
        pu = np.minimum(push * np.maximum(1.0, np.abs(ubf)), 0.49 * width)
        with np.errstate(invalid="ignore"):  # (-inf + inf where a side has no bound)
            vf = np.where(prob.hasl, np.maximum(vf, lbf + pl), vf)
            return np.where(prob.hasu, np.minimum(vf, ubf - pu), vf)

    def _least_squares_multipliers(self, prob: _Problem, v, jv, zl, zu) -> np.ndarray:
        """y of min |grad f + J'y - zl + zu| via [I J'; J 0] (0 if not well defined)."""
        t0 = time.perf_counter()
        pat, nf, m = prob.pat, prob.pat.nf, self.m
        y = np.zeros(m)
        delta_c = 0.0 if pat.kkt.inertia is None else DELTA_C  # the LDL' pivots on -delta_c
        vals = np.concatenate([np.zeros(len(pat.w_r)), np.ones(nf), jv[pat.jmask],
                               jv[pat.jmask], np.full(m, -delta_c)])
        if pat.kkt.factor(vals):
            g0 = self._gradient(prob, v)[prob.free]
            sol = pat.kkt.solve(np.r_[-(g0 - zl + zu), np.zeros(m)],
                                refine=pat.kkt.inertia is not None)
            if np.all(np.isfinite(sol)) and np.max(np.abs(sol[nf:])) <= MULT_LS_MAX:
                y = sol[nf:]
        self._times[1] += time.perf_counter() - t0
        return y

    def _gradient(self, prob: _Problem, v: np.ndarray) -> np.ndarray:
        gx = np.zeros(self.nv)
        gx[:self.n] = prob.Q @ v[:self.n] + prob.c
        return gx

    # --- optimality error and barrier update (Section 2.1) --------------------------------------
    def _residuals(self, prob: _Problem, it_: _Iterate) -> dict:
        """Slacks to the bounds, the dual residual and the scaled optimality error E_0."""
        pat, vf = prob.pat, it_.v[prob.free]
        sl = np.where(prob.hasl, vf - prob.lbf, 1.0)
        su = np.where(prob.hasu, prob.ubf - vf, 1.0)
        Jty = np.empty(pat.nf)
        _kkt.jt_times(it_.jv, pat.jidx, pat.jr, pat.jc, it_.y, Jty)
        gf = self._gradient(prob, it_.v)[prob.free]
        rd = gf + Jty - it_.zl + it_.zu
        viol = float(np.max(np.abs(it_.cv)))
        s_d = max(S_MAX, (np.sum(np.abs(it_.y)) + np.sum(it_.zl) + np.sum(it_.zu))
                  / (self.m + 2 * pat.nf)) / S_MAX
        comp = np.max(np.concatenate([np.where(prob.hasl, sl * it_.zl, 0.0),
                                      np.where(prob.hasu, su * it_.zu, 0.0)]))
        err0 = max(float(np.max(np.abs(rd))) / s_d, viol, float(comp) / s_d)
        return {"sl": sl, "su": su, "Jty": Jty, "gf": gf, "rd": rd, "viol": viol,
                "s_d": s_d, "err0": err0}

    def _update_barrier(self, prob: _Problem, it_: _Iterate, res: dict) -> None:
        """Monotone decrease of mu while E_mu <= kappa_eps mu (possibly several times); a
        new mu resets the filter."""
        sl, su, s_d = res["sl"], res["su"], res["s_d"]
        while it_.mu > self.tol / 10.0:
            comp_mu = np.max(np.concatenate([
                np.where(prob.hasl, np.abs(sl * it_.zl - it_.mu), 0.0),
                np.where(prob.hasu, np.abs(su * it_.zu - it_.mu), 0.0)]))
            err_mu = max(float(np.max(np.abs(res["rd"]))) / s_d, res["viol"],
                         float(comp_mu) / s_d)
            if err_mu > KAPPA_EPS * it_.mu:
                break
            it_.mu = max(self.tol / 10.0, min(KAPPA_MU * it_.mu, it_.mu ** THETA_MU))
            self._filter = []

    # --- Newton step with the inertia correction (Section 3.1) ----------------------------------
    def _newton_step(self, prob: _Problem, it_: _Iterate, res: dict) -> dict:
        """The primal-dual step (dx, dy, dzl, dzu) and its step bounds; W regularized by
        delta_w (the inertia correction, :meth:`_factor_with_inertia_correction`)."""
        nf, mu = prob.pat.nf, it_.mu
        sl, su = res["sl"], res["su"]
        t0 = time.perf_counter()
        hv = self.nlp.lagrangian_hessian(it_.ev, it_.y)
        self._times[0] += time.perf_counter() - t0
        t0 = time.perf_counter()
        sig = np.where(prob.hasl, it_.zl / sl, 0.0) + np.where(prob.hasu, it_.zu / su, 0.0)
        grad_b = (res["gf"] + res["Jty"] - np.where(prob.hasl, mu / sl, 0.0)
                  + np.where(prob.hasu, mu / su, 0.0))
        sol = self._factor_with_inertia_correction(prob, hv, sig, it_.jv, grad_b,
                                                   np.concatenate([-grad_b, -it_.cv]), mu)
        dx = sol[:nf]
        dzl = np.where(prob.hasl, mu / sl - it_.zl - it_.zl / sl * dx, 0.0)
        dzu = np.where(prob.hasu, mu / su - it_.zu + it_.zu / su * dx, 0.0)
        self._times[1] += time.perf_counter() - t0
        tau = max(TAU_MIN, 1.0 - mu)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            a_max = min(1.0,
                        float(np.min(np.where(prob.hasl & (dx < 0), -tau * sl / dx, np.inf))),
                        float(np.min(np.where(prob.hasu & (dx > 0), tau * su / dx, np.inf))))
            az = min(1.0, float(np.min(np.where(dzl < 0, -tau * it_.zl / dzl, np.inf))),
                     float(np.min(np.where(dzu < 0, -tau * it_.zu / dzu, np.inf))))
        return {"dx": dx, "dy": sol[nf:], "dzl": dzl, "dzu": dzu, "a_max": a_max, "az": az,
                "tau": tau, "grad_b": grad_b, "sl": sl, "su": su}

    def _factor_with_inertia_correction(self, prob: _Problem, hv, sig, jv, grad_b, rhs,
                                        mu: float) -> np.ndarray:
        """The solution of [W + Sigma + delta_w I, J'; J, -delta_c I] sol = rhs (W from the
        Hessian values hv and Q, J from the Jacobian values jv) with delta_w (and delta_c)
        from IPOPT's inertia correction when the factorization gives the inertia and
        ``inertia_rule`` is INERTIA_IPOPT, else from the curvature test."""
        kin = (prob.pat, hv, prob.qvals, sig, jv)
        if self.inertia_rule == INERTIA_IPOPT and prob.pat.kkt.inertia is not None:
            return self._factor_ipopt(kin, rhs, mu)
        return self._factor_curvature(kin, grad_b, rhs)

    def _kkt_sources(self, kin, shift: float, delta_c: float) -> tuple:
        """The arrays the KKT values live in (the order of _kkt_pattern's ``part``)."""
        pat, hv, qvals, sig, jv = kin
        return (hv, qvals, sig + shift, jv, np.full(self.m, -delta_c))

    def _kkt_values(self, kin, shift: float, delta_c: float) -> np.ndarray:
        """The KKT matrix's COO values (the order of _kkt_pattern's k_rows / k_cols)."""
        pat, hv, qvals, sig, jv = kin
        jvm = jv[pat.jmask]
        return np.concatenate([hv[pat.hmask], qvals, sig + shift, jvm, jvm,
                               np.full(self.m, -delta_c)])

    def _factor_kkt(self, kin, shift: float, delta_c: float) -> bool:
        """Factor the KKT matrix of kin with delta_w = shift and delta_c (the LDL' straight
        from the arrays the values are in); logged in ``kkt_log`` if that is a list."""
        kkt = kin[0].kkt
        if isinstance(kkt, BandLdlKkt):
            srcs = self._kkt_sources(kin, shift, delta_c)
            if self.kkt_log is not None:
                self.kkt_log.append((kkt, kkt.values_of(srcs)))
            return kkt.factor_sources(srcs)
        vals = self._kkt_values(kin, shift, delta_c)
        if self.kkt_log is not None:
            self.kkt_log.append((kkt, vals))
        return kkt.factor(vals)

    def _next_shift(self, shift: float) -> float:
        """delta_w of the next trial (IC-2 .. IC-4): the first from the last shift (delta_w_0
        without one), then x kappa_w^+ (x kappa_w^+bar without a last shift)."""
        if shift == 0.0:
            return (DELTA_W_0 if self._last_shift == 0.0
                    else max(DELTA_W_MIN, KAPPA_W_MINUS * self._last_shift))
        return shift * (KAPPA_W_PLUS_BAR if self._last_shift == 0.0 else KAPPA_W_PLUS)

    def _factor_ipopt(self, kin, rhs, mu: float) -> np.ndarray:
        """Waechter and Biegler (2006) Sec. 3.1: the first trial with delta_w = 0; until the
        inertia is (nf, m, 0), raise delta_w; a singular matrix (a zero pivot, or a solve
        that iterative refinement cannot make accurate) also sets delta_c =
        delta_c_bar mu^kappa_c."""
        nf, m, kkt = kin[0].nf, self.m, kin[0].kkt
        shift, delta_c = 0.0, DELTA_C
        while True:
            ok = self._factor_kkt(kin, shift, delta_c)
            if ok and kkt.inertia.pos == nf and kkt.inertia.neg == m:
                sol = kkt.solve(rhs, refine=True)
                if np.all(np.isfinite(sol)):
                    break
                ok = False
            if not ok:
                delta_c = max(delta_c, DELTA_C_BAR * mu ** KAPPA_C)
            shift = self._next_shift(shift)
            if shift > DELTA_W_MAX:
                raise _Stop(SolverStatus.SINGULAR, "the KKT matrix could not be corrected")
        if shift > 0.0:
            self._last_shift = shift
        return sol

    def _factor_curvature(self, kin, grad_b, rhs) -> np.ndarray:
        """Factor and solve for ``rhs``, raising delta_w (first delta_w_0 or kappa_w^- x the
        last, then x kappa_w^+) until the curvature along the tangential step d_t (J d_t = 0,
        the solution for (-grad, 0)) is positive: the normal component may see negative
        curvature without harm (Chiang and Zavala 2016)."""
        pat, hv, qvals, sig, _ = kin
        nf, m, kkt = pat.nf, self.m, pat.kkt
        w_vals = np.concatenate([hv[pat.hmask], qvals])  # the Hessian entries, for the test
        refine = kkt.inertia is not None  # the LDL' (static pivots) is refined
        shift = 0.0
        while True:
            if not self._factor_kkt(kin, shift, DELTA_C):
                raise _Stop(SolverStatus.SINGULAR, "singular KKT matrix")
            sol = kkt.solve(rhs, refine=refine)
            if not np.all(np.isfinite(sol)):
                raise _Stop(SolverStatus.NUMERICAL, "non-finite step")
            dt = kkt.solve(np.concatenate([-grad_b, np.zeros(m)]))[:nf]
            curv = (float(np.sum(w_vals * dt[pat.w_r] * dt[pat.w_c]))
                    + float(dt @ ((sig + shift) * dt)))
            if curv >= self.curv_kappa * float(dt @ dt) or float(dt @ dt) < 1e-24:
                break
            shift = (max(DELTA_W_0, KAPPA_W_MINUS * self._last_shift) if shift == 0.0
                     else KAPPA_W_PLUS * shift)
            if shift > DELTA_W_MAX:
                raise _Stop(SolverStatus.SINGULAR, "the KKT matrix could not be convexified")
        if shift > 0.0:
            self._last_shift = shift
        return sol

    # --- filter line search (Section 2.3) -------------------------------------------------------
    def _line_search(self, prob: _Problem, it_: _Iterate, step: dict) -> None:
        """Backtracking from the fraction-to-the-boundary step on the filter of (theta, phi),
        one second-order correction at the first trial; updates the iterate in place."""
        dx, alpha = step["dx"], step["a_max"]
        vf = it_.v[prob.free]
        theta = float(np.sum(np.abs(it_.cv)))
        phi = self._objective(prob, it_.v) + it_.mu * self._barrier(prob, vf)
        dphi = float(step["grad_b"] @ dx)
        t0 = time.perf_counter()
        accepted = None
        for ls in range(LS_MAX_TRIALS):
            for vt, cvt in self._trial_points(prob, it_, step, alpha, ls == 0, theta):
                f_type = self._acceptable(prob, it_, vt, cvt, alpha, theta, phi, dphi)
                if f_type is not None:
                    accepted = (vt, cvt, f_type)
                    break
            if accepted is not None:
                break
            alpha *= 0.5
            if alpha < ALPHA_MIN:
                break
        self._times[0] += time.perf_counter() - t0
        if accepted is None:
            raise _Stop(SolverStatus.LINE_SEARCH_FAILED,
                        "line search failed (the filter rejected every trial step)")
        vt, cvt, f_type = accepted
        if not f_type:
            self._filter.append(((1.0 - GAMMA_THETA) * theta, phi - GAMMA_PHI * theta))
        self._short = self._short + 1 if alpha < STALL_ALPHA else 0
        if self._short >= STALL_STEPS:  # IPOPT would enter its restoration phase
            raise _Stop(SolverStatus.STALLED,
                        f"stalled ({STALL_STEPS} steps shorter than {STALL_ALPHA:g} in a row)")
        self._accept(prob, it_, step, vt, alpha)

    def _trial_points(self, prob: _Problem, it_: _Iterate, step: dict, alpha: float,
                      first: bool, theta: float):
        """The trial point at alpha and, at the first trial when it does not reduce theta,
        the second-order correction of it (if it stays interior)."""
        vf, dx = it_.v[prob.free], step["dx"]
        vt = it_.v.copy()
        vt[prob.free] = vf + alpha * dx
        cvt, _, _ = self._constraints(vt, False)
        yield vt, cvt
        if not first or float(np.sum(np.abs(cvt))) < theta:
            return
        s2 = prob.pat.kkt.solve(np.concatenate([np.zeros(prob.pat.nf), -cvt]))
        if not np.all(np.isfinite(s2)):
            return
        vs = it_.v.copy()
        vs[prob.free] = vf + alpha * dx + s2[:prob.pat.nf]
        if self._interior(prob, vs[prob.free], step["sl"], step["su"], step["tau"]):
            cvs, _, _ = self._constraints(vs, False)
            yield vs, cvs

    @staticmethod
    def _interior(prob: _Problem, vf, sl, su, tau) -> bool:
        hl, hu = prob.hasl, prob.hasu
        return bool(np.all(vf[hl] - prob.lbf[hl] >= (1.0 - tau) * sl[hl])
                    and np.all(prob.ubf[hu] - vf[hu] >= (1.0 - tau) * su[hu]))

    def _acceptable(self, prob: _Problem, it_: _Iterate, vt, cvt, alpha, theta, phi,
                    dphi) -> bool | None:
        """None: rejected; True: accepted as an f-type step (switching condition and Armijo);
        False: accepted by sufficient decrease of theta or phi (the filter grows)."""
        th_t = float(np.sum(np.abs(cvt)))
        ph_t = self._objective(prob, vt) + it_.mu * self._barrier(prob, vt[prob.free])
        if not np.isfinite(ph_t) or th_t > self._theta_max:
            return None
        if any(th_t >= fth and ph_t >= fph for fth, fph in self._filter):
            return None
        switching = (theta <= self._theta_min and dphi < 0.0
                     and alpha * (-dphi) ** S_PHI > DELTA_SWITCH * theta ** S_THETA)
        if switching:
            return True if ph_t <= phi + ETA_PHI * alpha * dphi else None
        if th_t <= (1.0 - GAMMA_THETA) * theta or ph_t <= phi - GAMMA_PHI * theta:
            return False
        return None

    def _accept(self, prob: _Problem, it_: _Iterate, step: dict, vt: np.ndarray,
                alpha: float) -> None:
        """Take the step: primal and y by alpha, bound multipliers by their own step, kept
        within kappa_sigma of their primal-dual values; re-evaluate with the Jacobian."""
        mu = it_.mu
        it_.v = vt
        it_.y = it_.y + alpha * step["dy"]
        zl = it_.zl + step["az"] * step["dzl"]
        zu = it_.zu + step["az"] * step["dzu"]
        vf = vt[prob.free]
        sl = np.where(prob.hasl, vf - prob.lbf, 1.0)
        su = np.where(prob.hasu, prob.ubf - vf, 1.0)
        it_.zl = np.where(prob.hasl, np.clip(zl, mu / (KAPPA_SIGMA * sl), KAPPA_SIGMA * mu / sl),
                          0.0)
        it_.zu = np.where(prob.hasu, np.clip(zu, mu / (KAPPA_SIGMA * su), KAPPA_SIGMA * mu / su),
                          0.0)
        it_.cv, it_.jv, it_.ev = self._eval(vt, True)


__all__ = ["BorderedBandedKkt", "InteriorPointSolver", "IpmOutcome", "IpmStatus"]
