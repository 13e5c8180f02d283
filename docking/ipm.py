"""Exact-Hessian primal-dual interior-point solver for the docking OCP.

Why hand-written: Drake's SNOPT and IPOPT interfaces take no Lagrangian Hessian (both run
quasi-Newton, SNOPT ~45 major iterations cold at ~7 ms of its own each on this problem). With
the exact second derivatives of :mod:`docking.collocation`, a Newton-type method needs a handful
of iterations warm and a few tens cold, each one sparse factorization (scipy's SuperLU) of the
banded KKT matrix. The algorithm is the one of IPOPT (Waechter and Biegler 2006) in a reduced
form: log barrier on the bounds, primal-dual Newton steps, fraction-to-the-boundary rule,
monotone barrier decrease; the inertia correction uses the inertia-free curvature test of Chiang
and Zavala (2016), because SuperLU gives no inertia; the globalization is an l1 merit line
search with one second-order correction instead of IPOPT's filter.

It solves the same program as :class:`docking.ocp.DockingOcp`, read from its Drake program at
each solve (same scaled decision vector x, bounds and costs):

    min  c'x + 1/2 x'Qx   s.t.  d(x) / sz = 0 (defects),  u r - s = 0,  lbx <= x <= ubx,
                                -a_lat <= s <= a_lat

with one slack s per lateral-acceleration row. Fixed variables (lbx = ubx: the measured start,
the engagement pose) are eliminated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sps
from scipy.linalg.lapack import dgbtrf, dgbtrs

from docking.collocation import NKV, NZ, HermiteSimpson
from docking.dynamics import R, U


@dataclass
class IpmOutcome:
    x: np.ndarray  # scaled decision vector of the Drake program
    converged: bool
    iterations: int
    eval_time: float  # s in defects, Jacobians and Hessians (numpy)
    linalg_time: float  # s in KKT assembly and sparse LU
    max_violation: float  # largest constraint violation (scaled rows)
    reason: str = ""
    restarted: bool = False  # started as a restart (see InteriorPointSolver.solve)

    @property
    def time_limited(self) -> bool:
        """Stopped by the time limit (its iterate and multipliers are kept to resume)."""
        return self.reason.startswith("time limit")


@dataclass
class _Warm:
    y: np.ndarray
    zl: np.ndarray
    zu: np.ndarray
    mu: float | None = None  # barrier parameter to resume with (None: warm_mu)


class InteriorPointSolver:
    """Built once from a :class:`docking.ocp.DockingOcp`; re-reads its bounds and costs."""

    def __init__(self, ocp, tol: float = 1e-6, max_iter: int = 60):
        self.ocp = ocp
        prog, N = ocp.prog, ocp.N
        self.N = N
        self.n = n = prog.num_vars()
        self.nv = n + N  # decision variables and slacks
        self.hs = HermiteSimpson(N, ocp.params)
        self.kidx = np.concatenate([ocp._zidx, ocp._widx], axis=1)  # (N+1, 14)
        self.tidx = int(ocp._tidx)
        self.scale = np.empty(n)
        self.scale[ocp._zidx] = ocp.sz
        self.scale[ocp._widx] = ocp.sw
        self.scale[self.tidx] = ocp.sT
        self.ksc = self.scale[self.kidx]
        self.row_scale = ocp.sz
        self.m_def = N * NZ
        self.m = self.m_def + N
        self.tol, self.max_iter = tol, max_iter
        # Jacobian pattern over (x, s): segment rows x (knot k, knot k+1, T); u r - s rows
        rr = np.arange(self.m_def).reshape(N, NZ)
        r_blk = np.broadcast_to(rr[:, :, None], (N, NZ, NKV))
        c0 = np.broadcast_to(self.kidx[:-1, None, :], (N, NZ, NKV))
        c1 = np.broadcast_to(self.kidx[1:, None, :], (N, NZ, NKV))
        lat = self.m_def + np.arange(N)
        self.jrows = np.concatenate([r_blk.ravel(), r_blk.ravel(), rr.ravel(), lat, lat, lat])
        self.jcols = np.concatenate([c0.ravel(), c1.ravel(), np.full(self.m_def, self.tidx),
                                     ocp._zidx[1:, U], ocp._zidx[1:, R], n + np.arange(N)])
        # Hessian pattern: knot blocks, (k, k+1) blocks both ways, T row and column, u-r pairs
        kk_r = np.broadcast_to(self.kidx[:, :, None], (N + 1, NKV, NKV))
        kk_c = np.broadcast_to(self.kidx[:, None, :], (N + 1, NKV, NKV))
        k1_r = np.broadcast_to(self.kidx[:-1, :, None], (N, NKV, NKV))
        k1_c = np.broadcast_to(self.kidx[1:, None, :], (N, NKV, NKV))
        kt = self.kidx.ravel()
        self.hrows = np.concatenate([kk_r.ravel(), k1_r.ravel(), k1_c.ravel(), kt,
                                     np.full(kt.size, self.tidx), [self.tidx],
                                     ocp._zidx[1:, U], ocp._zidx[1:, R]])
        self.hcols = np.concatenate([kk_c.ravel(), k1_c.ravel(), k1_r.ravel(),
                                     np.full(kt.size, self.tidx), kt, [self.tidx],
                                     ocp._zidx[1:, R], ocp._zidx[1:, U]])
        self.warm: _Warm | None = None
        self.last_outcome: IpmOutcome | None = None  # of the last solve
        self._pattern: tuple | None = None
        self._bindings: tuple | None = None
        self.warm_mu = 1e-7  # initial barrier parameter of a warm start
        self.warm_push = 1e-5  # relative push of a warm start into the bounds
        self.semi_warm_mu = 1e-6  # initial barrier parameter of a warm start without multipliers
        self.restart_mu = 1e-3  # initial barrier parameter and push of a restarted warm start
        self.restart_push = 1e-3
        self.jump_viol: float | None = 0.05  # initial scaled violation of a warm start above
        #   which it starts as a restart (None: never)
        self.curv_kappa = 1e-10  # curvature test: d_t'W d_t >= kappa |d_t|^2

    # --- problem data ---------------------------------------------------------------------------
    def _problem(self):
        """Cost (Q, c) over x and bounds over (x, s), from the Drake program as it is now (the
        bindings' variable indices are looked up once)."""
        prog, ocp, n = self.ocp.prog, self.ocp, self.n
        if self._bindings is None:
            idx = lambda b: np.array(prog.FindDecisionVariableIndices(b.variables()))  # noqa: E731
            self._bindings = ([(b, idx(b)) for b in prog.quadratic_costs()],
                              [(b, idx(b)) for b in prog.linear_costs()],
                              [(b, idx(b)) for b in (ocp.zbox, ocp.wbox, ocp.tbox)])
        quad, lin, boxes = self._bindings
        rr, cc, vv = [], [], []
        c = np.zeros(n)
        for cb, idx in quad:
            Q = cb.evaluator().Q()
            i, j = np.nonzero(Q)
            rr.append(idx[i])
            cc.append(idx[j])
            vv.append(Q[i, j])
            c[idx] += cb.evaluator().b()
        for cb, idx in lin:
            c[idx] += cb.evaluator().a()
        Q = sps.csr_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))),
                           shape=(n, n))
        lb, ub = np.full(self.nv, -np.inf), np.full(self.nv, np.inf)
        for b, idx in boxes:
            lb[idx] = b.evaluator().lower_bound()
            ub[idx] = b.evaluator().upper_bound()
        a_lat = ocp.spec.lateral_accel_max
        lb[n:], ub[n:] = -a_lat, a_lat
        return Q, c, lb, ub

    def _split(self, x: np.ndarray):
        kv = x[self.kidx] * self.ksc
        return kv[:, :NZ], kv[:, NZ:], float(x[self.tidx] * self.scale[self.tidx])

    def _constraints(self, v: np.ndarray, jac: bool):
        """C(v) (m,) and, with ``jac``, the Jacobian values in the fixed pattern."""
        z, w, T = self._split(v[:self.n])
        ev = self.hs.evaluate(z, w, T, jac)
        cv = np.r_[(ev["d"] / self.row_scale).ravel(), z[1:, U] * z[1:, R] - v[self.n:]]
        if not jac:
            return cv, None, ev
        rs = (1.0 / self.row_scale)[None, :, None]
        D0 = ev["D0"] * rs * self.ksc[:-1, None, :]
        D1 = ev["D1"] * rs * self.ksc[1:, None, :]
        DT = ev["DT"] / self.row_scale[None, :] * self.scale[self.tidx]
        su, sr = self.ocp.sz[U], self.ocp.sz[R]
        vals = np.concatenate([D0.ravel(), D1.ravel(), DT.ravel(), z[1:, R] * su,
                               z[1:, U] * sr, -np.ones(self.N)])
        return cv, vals, ev

    def _hessian_values(self, ev: dict, y: np.ndarray) -> np.ndarray:
        """Constraint part of the Lagrangian Hessian, values in the fixed pattern."""
        N = self.N
        lam_phys = y[:self.m_def].reshape(N, NZ) / self.row_scale[None, :]
        Hkk, Hk1, HkT, HTT = self.hs.lagrangian_hessian(ev, lam_phys)
        ks, sT = self.ksc, self.scale[self.tidx]
        Hkk = Hkk * ks[:, :, None] * ks[:, None, :]
        Hk1 = Hk1 * ks[:-1, :, None] * ks[1:, None, :]
        HkT = (HkT * ks * sT).ravel()
        lat = y[self.m_def:] * self.ocp.sz[U] * self.ocp.sz[R]
        return np.concatenate([Hkk.ravel(), Hk1.ravel(), Hk1.ravel(), HkT, HkT,
                               [HTT * sT * sT], lat, lat])

    # --- the solve ------------------------------------------------------------------------------
    def _stage_order(self, pos: np.ndarray, nf: int) -> np.ndarray:
        """KKT unknowns (free variables, then rows) in stage order: knot k's free variables, the
        slack and the rows of segment k, ..., T last. In this order the KKT matrix is banded
        (half-bandwidth ~ 3 knots' worth) except for T's row and column (the border)."""
        order: list[int] = []
        for k in range(self.N + 1):
            order += [int(pos[i]) for i in self.kidx[k] if pos[i] >= 0]
            if k < self.N:
                if pos[self.n + k] >= 0:
                    order.append(int(pos[self.n + k]))
                order += list(nf + k * NZ + np.arange(NZ)) + [nf + self.m_def + k]
        order.append(int(pos[self.tidx]))
        return np.array(order)

    def _kkt_pattern(self, fixed: np.ndarray, Qc) -> tuple:
        """Index maps of the KKT matrix on the free variables (fixed rows and columns drop out)
        and its banded factorization object; cached while the fixed set stays the same."""
        nf_all = self.nv
        free = np.flatnonzero(~fixed)
        nf, m = len(free), self.m
        pos = np.full(nf_all, -1)
        pos[free] = np.arange(nf)
        hr, hc = pos[self.hrows], pos[self.hcols]
        hmask = (hr >= 0) & (hc >= 0)
        jr, jc = self.jrows, pos[self.jcols]
        jmask = jc >= 0
        qr, qc = pos[Qc.row], pos[Qc.col]
        qmask = (qr >= 0) & (qc >= 0)
        k_rows = np.concatenate([hr[hmask], qr[qmask], np.arange(nf), nf + jr[jmask], jc[jmask],
                                 nf + np.arange(m)])
        k_cols = np.concatenate([hc[hmask], qc[qmask], np.arange(nf), jc[jmask], nf + jr[jmask],
                                 nf + np.arange(m)])
        kkt = BorderedBandedKkt(k_rows, k_cols, self._stage_order(pos, nf))
        return free, pos, hr, hc, hmask, jr, jc, jmask, qr, qc, qmask, kkt

    def solve(self, x0: np.ndarray, warm: bool = False, time_limit: float | None = None,
              max_iter: int | None = None, restart: bool = False) -> IpmOutcome:
        """Solve from x0 (scaled decision vector); ``warm`` starts with a small barrier
        parameter and the multipliers of the last converged solve (least-squares ones when
        there are none). ``restart``: a warm start that has failed once (typically the
        target jumped and the active bounds change: with a tiny barrier parameter the
        iterates jam against the old ones), again from x0 with a moderate barrier parameter
        and push and without the stored multipliers. ``time_limit`` is CPU time (s). Never
        raises for a numerical failure: see ``reason``."""
        t_start = time.process_time()  # the time limit is on CPU time, like SNOPT's
        n, nv, m = self.n, self.nv, self.m
        max_iter = self.max_iter if max_iter is None else max_iter
        Q, c, lb, ub = self._problem()
        fixed = lb == ub
        if fixed[self.tidx]:
            raise ValueError("the interior-point solver needs a free manoeuvre time T")
        Qc = Q.tocoo()
        key = (fixed.tobytes(), Qc.row.tobytes(), Qc.col.tobytes())
        if self._pattern is None or self._pattern[0] != key:
            self._pattern = (key, self._kkt_pattern(fixed, Qc))
        free, pos, hr, hc, hmask, jr, jc, jmask, qr, qc, qmask, kkt = self._pattern[1]
        nf = len(free)
        hasl = np.isfinite(lb[free])
        hasu = np.isfinite(ub[free])
        lbf, ubf = lb[free], ub[free]
        qvals = Qc.data[qmask]
        jrm, jcm = jr[jmask], jc[jmask]
        w_r, w_c = np.r_[hr[hmask], qr[qmask]], np.r_[hc[hmask], qc[qmask]]

        # initial point: x0 with the slacks at u r, pushed strictly inside the bounds
        use_warm = (warm and not restart and self.warm is not None
                    and self.warm.zl.shape == (nf,) and self.warm.y.shape == (m,))
        v = np.empty(nv)
        v[:n] = x0
        z0, _, _ = self._split(x0)
        v[n:] = z0[1:, U] * z0[1:, R]
        v = np.where(fixed, lb, v)
        resuming = use_warm and self.warm.mu is not None  # an unconverged iterate
        if warm and not restart and not resuming and self.jump_viol is not None:
            # a warm start far from feasible (the target or the start jumped): the active
            # bounds will change, which a tiny barrier parameter cannot follow (the steps are
            # cut to nothing by the fraction to the boundary): start as a restart
            cv_start, _, _ = self._constraints(v, False)
            restart = float(np.max(np.abs(cv_start))) > self.jump_viol
        use_warm = use_warm and not restart

        def _out(*args, **kw) -> IpmOutcome:
            self.last_outcome = IpmOutcome(*args, **kw, restarted=restart)
            return self.last_outcome

        # warm: the last solution's multipliers and a small barrier parameter; semi-warm (a
        # warm start without stored multipliers, e.g. after an NLP solve): a small barrier
        # parameter, bound multipliers mu / slack and least-squares constraint multipliers;
        # cold: IPOPT's defaults (mu = 0.1, z = 1, least-squares y)
        semi = warm and not use_warm
        push = (self.restart_push if restart else self.warm_push) if warm else 1e-2
        vf = v[free]
        width = np.where(hasl & hasu, ubf - lbf, np.inf)
        pl = np.minimum(push * np.maximum(1.0, np.abs(lbf)), 0.49 * width)
        pu = np.minimum(push * np.maximum(1.0, np.abs(ubf)), 0.49 * width)
        vf = np.where(hasl, np.maximum(vf, lbf + pl), vf)
        vf = np.where(hasu, np.minimum(vf, ubf - pu), vf)
        v[free] = vf
        mu = (self.warm_mu if use_warm and self.warm.mu is None else self.warm.mu if use_warm
              else self.restart_mu if restart else self.semi_warm_mu if semi else 0.1)
        y = None
        if use_warm:
            y = self.warm.y.copy()
            zl = np.where(hasl, np.maximum(self.warm.zl, 1e-2 * mu), 0.0)
            zu = np.where(hasu, np.maximum(self.warm.zu, 1e-2 * mu), 0.0)
        elif semi:
            zl = np.where(hasl, mu / np.where(hasl, vf - lbf, 1.0), 0.0)
            zu = np.where(hasu, mu / np.where(hasu, ubf - vf, 1.0), 0.0)
        else:
            zl = np.where(hasl, 1.0, 0.0)
            zu = np.where(hasu, 1.0, 0.0)

        def objective(vv: np.ndarray) -> float:
            x = vv[:n]
            return float(0.5 * x @ (Q @ x) + c @ x)

        def barrier(vf_: np.ndarray) -> float:
            """-sum log(slack): +inf on a bound (such a trial point is rejected)."""
            with np.errstate(divide="ignore", invalid="ignore"):
                val = float(-np.sum(np.log(vf_[hasl] - lbf[hasl]))
                            - np.sum(np.log(ubf[hasu] - vf_[hasu])))
            return val if np.isfinite(val) else np.inf

        def interior(vf_: np.ndarray, sl_: np.ndarray, su_: np.ndarray, tau_: float) -> bool:
            return bool(np.all(vf_[hasl] - lbf[hasl] >= (1.0 - tau_) * sl_[hasl])
                        and np.all(ubf[hasu] - vf_[hasu] >= (1.0 - tau_) * su_[hasu]))

        t_ev = t_lin = 0.0
        t0 = time.perf_counter()
        cv, jv, ev = self._constraints(v, True)
        t_ev += time.perf_counter() - t0
        if y is None:  # least-squares multipliers: min |grad f + J'y - zl + zu|, via [I J'; J 0]
            t0 = time.perf_counter()
            y = np.zeros(m)
            vals = np.concatenate([np.zeros(hmask.sum()), np.zeros(qmask.sum()), np.ones(nf),
                                   jv[jmask], jv[jmask], np.zeros(m)])
            if kkt.factor(vals):
                gx0 = (Q @ v[:n] + c)
                g0 = np.r_[gx0, np.zeros(nv - n)][free]
                sol = kkt.solve(np.r_[-(g0 - zl + zu), np.zeros(m)])
                if np.all(np.isfinite(sol)) and np.max(np.abs(sol[nf:])) <= 1e3:
                    y = sol[nf:]
            t_lin += time.perf_counter() - t0
        theta0 = float(np.sum(np.abs(cv)))
        theta_max = 1e4 * max(1.0, theta0)
        theta_min = 1e-4 * max(1.0, theta0)
        filt: list[tuple[float, float]] = []
        last_shift = 0.0
        short = 0
        it = 0
        for it in range(max_iter + 1):
            if time_limit is not None and time.process_time() - t_start > time_limit:
                # the iterate and its multipliers, to resume from (real-time iteration: the
                # next re-solve continues this one's work)
                self.warm = _Warm(y.copy(), zl.copy(), zu.copy(), mu)
                return _out(v[:n], False, it, t_ev, t_lin, float(np.max(np.abs(cv))),
                                  f"time limit of {time_limit:.3f} s reached")
            vf = v[free]
            sl = np.where(hasl, vf - lbf, 1.0)
            su = np.where(hasu, ubf - vf, 1.0)
            gx = np.zeros(nv)
            gx[:n] = Q @ v[:n] + c
            jvm = jv[jmask]
            Jty = np.bincount(jcm, weights=jvm * y[jrm], minlength=nf)  # J' y
            gf = gx[free]
            rd = gf + Jty - zl + zu
            viol = float(np.max(np.abs(cv)))
            s_d = max(100.0, (np.sum(np.abs(y)) + np.sum(zl) + np.sum(zu)) / (m + 2 * nf)) / 100
            comp = np.max(np.r_[np.where(hasl, sl * zl, 0.0), np.where(hasu, su * zu, 0.0)])
            err0 = max(float(np.max(np.abs(rd))) / s_d, viol, float(comp) / s_d)
            if err0 <= self.tol:
                self.warm = _Warm(y.copy(), zl.copy(), zu.copy())
                return _out(v[:n], True, it, t_ev, t_lin, viol, "converged")
            if it == max_iter:
                break
            # barrier update (possibly several times while the subproblem is solved)
            while mu > self.tol / 10.0:
                comp_mu = np.max(np.r_[np.where(hasl, np.abs(sl * zl - mu), 0.0),
                                       np.where(hasu, np.abs(su * zu - mu), 0.0)])
                err_mu = max(float(np.max(np.abs(rd))) / s_d, viol, float(comp_mu) / s_d)
                if err_mu > 10.0 * mu:
                    break
                mu = max(self.tol / 10.0, min(0.2 * mu, mu ** 1.5))
                filt = []
            tau = max(0.99, 1.0 - mu)
            # Newton step on the primal-dual system, bound multipliers eliminated
            t0 = time.perf_counter()
            hv = self._hessian_values(ev, y)
            t_ev += time.perf_counter() - t0
            t0 = time.perf_counter()
            sig = np.where(hasl, zl / sl, 0.0) + np.where(hasu, zu / su, 0.0)
            grad_b = gf + Jty - np.where(hasl, mu / sl, 0.0) + np.where(hasu, mu / su, 0.0)
            rhs = -np.r_[grad_b, cv]
            shift = 0.0
            w_vals = np.r_[hv[hmask], qvals]  # the Hessian entries, for the curvature test
            while True:
                vals = np.concatenate([w_vals, sig + shift, jvm, jvm, np.full(m, -1e-9)])
                if not kkt.factor(vals):
                    return _out(v[:n], False, it, t_ev, t_lin, viol,
                                      "singular KKT matrix")
                sol = kkt.solve(rhs)
                if not np.all(np.isfinite(sol)):
                    return _out(v[:n], False, it, t_ev, t_lin, viol, "non-finite step")
                dx = sol[:nf]
                # curvature along the tangential component d_t of the step (J d_t = 0, the
                # solution for the right-hand side (-grad, 0)): the normal component may see
                # negative curvature without harm (Chiang and Zavala 2016)
                dt = kkt.solve(np.r_[-grad_b, np.zeros(m)])[:nf]
                curv = (float(np.sum(w_vals * dt[w_r] * dt[w_c]))
                        + float(dt @ ((sig + shift) * dt)))
                if curv >= self.curv_kappa * float(dt @ dt) or float(dt @ dt) < 1e-24:
                    break
                # IPOPT's rule: start from a third of the last shift that worked, then x8
                shift = max(1e-4, last_shift / 3.0) if shift == 0.0 else 8.0 * shift
                if shift > 1e8:
                    return _out(v[:n], False, it, t_ev, t_lin, viol,
                                      "the KKT matrix could not be convexified")
            if shift > 0.0:
                last_shift = shift
            dy = sol[nf:]
            dzl = np.where(hasl, mu / sl - zl - zl / sl * dx, 0.0)
            dzu = np.where(hasu, mu / su - zu + zu / su * dx, 0.0)
            t_lin += time.perf_counter() - t0
            # fraction to the boundary
            with np.errstate(divide="ignore", invalid="ignore"):
                a_max = min(1.0, float(np.min(np.where(hasl & (dx < 0), -tau * sl / dx, np.inf))),
                            float(np.min(np.where(hasu & (dx > 0), tau * su / dx, np.inf))))
                az = min(1.0, float(np.min(np.where(dzl < 0, -tau * zl / dzl, np.inf))),
                         float(np.min(np.where(dzu < 0, -tau * zu / dzu, np.inf))))
            # filter line search on (theta = |c|_1, phi = barrier objective), one second-order
            # correction (Waechter and Biegler's algorithm, without the restoration phase)
            theta = float(np.sum(np.abs(cv)))
            phi = objective(v) + mu * barrier(vf)
            dphi = float(grad_b @ dx)
            alpha, accepted, f_type = a_max, False, False
            t0 = time.perf_counter()
            for ls in range(14):
                vt = v.copy()
                vt[free] = vf + alpha * dx
                cvt, _, _ = self._constraints(vt, False)
                trials = [(vt, cvt)]
                if ls == 0:
                    th_t = float(np.sum(np.abs(cvt)))
                    if th_t >= theta:  # second-order correction
                        s2 = kkt.solve(np.r_[np.zeros(nf), -cvt])
                        if np.all(np.isfinite(s2)):
                            vs = v.copy()
                            vs[free] = vf + alpha * dx + s2[:nf]
                            if interior(vs[free], sl, su, tau):
                                cvs, _, _ = self._constraints(vs, False)
                                trials.append((vs, cvs))
                for vt_, cvt_ in trials:
                    th_t = float(np.sum(np.abs(cvt_)))
                    ph_t = objective(vt_) + mu * barrier(vt_[free])
                    if not np.isfinite(ph_t) or th_t > theta_max:
                        continue
                    if any(th_t >= fth and ph_t >= fph for fth, fph in filt):
                        continue
                    switching = (theta <= theta_min and dphi < 0.0
                                 and alpha * (-dphi) ** 2.3 > theta ** 1.1)
                    if switching:
                        if ph_t <= phi + 1e-4 * alpha * dphi:
                            vt, cvt, accepted, f_type = vt_, cvt_, True, True
                            break
                    elif th_t <= (1.0 - 1e-5) * theta or ph_t <= phi - 1e-8 * theta:
                        vt, cvt, accepted = vt_, cvt_, True
                        break
                if accepted:
                    break
                alpha *= 0.5
                if alpha < 1e-9:
                    break
            t_ev += time.perf_counter() - t0
            if not accepted:
                return _out(v[:n], False, it, t_ev, t_lin, viol,
                                  "line search failed (the filter rejected every trial step)")
            if not f_type:
                filt.append(((1.0 - 1e-5) * theta, phi - 1e-8 * theta))
            short = short + 1 if alpha < 1e-3 else 0
            if short >= 5:  # stalled: IPOPT would enter its restoration phase, we give up
                return _out(v[:n], False, it, t_ev, t_lin, viol,
                                  "stalled (5 steps shorter than 1e-3 in a row)")
            v = vt
            y = y + alpha * dy
            zl = zl + az * dzl
            zu = zu + az * dzu
            # keep the bound multipliers within a factor of their primal-dual values
            sl = np.where(hasl, v[free] - lbf, 1.0)
            su = np.where(hasu, ubf - v[free], 1.0)
            zl = np.where(hasl, np.clip(zl, mu / (1e10 * sl), 1e10 * mu / sl), 0.0)
            zu = np.where(hasu, np.clip(zu, mu / (1e10 * su), 1e10 * mu / su), 0.0)
            t0 = time.perf_counter()
            cv, jv, ev = self._constraints(v, True)
            t_ev += time.perf_counter() - t0
        return _out(v[:n], False, it, t_ev, t_lin, float(np.max(np.abs(cv))),
                          f"no convergence in {max_iter} interior-point iterations")


class BorderedBandedKkt:
    """LU of a sparse matrix that is banded in a given order except for its last row and
    column (the border): LAPACK's banded LU (gbtrf/gbtrs, partial pivoting) of the band and a
    Schur complement for the border. Built once per sparsity pattern (entries given as COO
    rows/cols; duplicates are summed); :meth:`factor` takes the values."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, order: np.ndarray):
        size = len(order)
        inv = np.empty(size, dtype=int)
        inv[order] = np.arange(size)
        r, c = inv[rows], inv[cols]
        b = size - 1
        self.size = size
        self.in_band = (r < b) & (c < b)
        self.in_col = (r < b) & (c == b)  # border column
        self.in_row = (r == b) & (c < b)  # border row
        self.in_corner = (r == b) & (c == b)
        rb, cb = r[self.in_band], c[self.in_band]
        self.kl = int(np.max(rb - cb)) if rb.size else 0
        self.ku = int(np.max(cb - rb)) if rb.size else 0
        nrow = 2 * self.kl + self.ku + 1  # gbtrf storage with room for the fill of pivoting
        self.shape = (nrow, b)
        self.band_flat = (self.kl + self.ku + rb - cb) * b + cb
        self.col_idx, self.row_idx = r[self.in_col], c[self.in_row]
        self.order = order
        self.inv = inv

    def factor(self, vals: np.ndarray) -> bool:
        b = self.size - 1
        ab = np.bincount(self.band_flat, weights=vals[self.in_band],
                         minlength=self.shape[0] * b).reshape(self.shape)
        self.lub, self.piv, info = dgbtrf(ab, self.kl, self.ku)
        if info != 0:
            return False
        self.bcol = np.bincount(self.col_idx, weights=vals[self.in_col], minlength=b)
        self.brow = np.bincount(self.row_idx, weights=vals[self.in_row], minlength=b)
        corner = float(np.sum(vals[self.in_corner]))
        self.x2 = self._band_solve(self.bcol)
        self.schur = corner - float(self.brow @ self.x2)
        return self.schur != 0.0 and bool(np.isfinite(self.schur))

    def _band_solve(self, rhs: np.ndarray) -> np.ndarray:
        x, info = dgbtrs(self.lub, self.kl, self.ku, rhs, self.piv)
        return x

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solution in the caller's (unordered) indexing."""
        rp = rhs[self.order]
        x1 = self._band_solve(rp[:-1])
        xb = (rp[-1] - float(self.brow @ x1)) / self.schur
        out_p = np.r_[x1 - self.x2 * xb, xb]
        out = np.empty_like(out_p)
        out[self.order] = out_p
        return out


__all__ = ["InteriorPointSolver", "IpmOutcome"]
