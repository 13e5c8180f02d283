"""The problem interface between the docking OCP and its solvers (like acados' AcadosOcp).

:class:`DockingNlp` is the scaled nonlinear program of :class:`docking.ocp.DockingOcp`, read from
its Drake ``MathematicalProgram`` (the one formulation: same variables, bounds and costs):

    min  1/2 x'Qx + c'x + q0   s.t.  lbg <= g(x) <= ubg,  lbx <= x <= ubx

with x the program's decision vector (scaled to order one), g = (Hermite-Simpson defects / sz
(N x 12 rows, lbg = ubg = 0), u r at knots 1..N (N rows, |u r| <= a_lat), and with keep-out
slots K > 0 the slots' clearances at knots 1..N (N x K rows, :mod:`docking.keepout`, >= 0
when active, unbounded when empty)). It gives the
sparsity patterns, g with its Jacobian values and the Lagrangian Hessian of the constraints
(exact, from :mod:`docking.collocation`), and the stage structure (which knot every variable
and row belongs to; the manoeuvre time T belongs to none) a structure-exploiting solver needs.
Solvers (:mod:`docking.ipm`, :mod:`docking.casadi_ipopt`) see only this object; bounds and cost
coefficients are read at each call, so a solve sees the program as :meth:`DockingOcp.solve`
has just set it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import scipy.sparse as sps

from docking.collocation import NKV, NZ, HermiteSimpson
from docking.dynamics import PSI, R, U, X, Y
from docking.keepout import slot_values, slot_values_only

BORDER = -1  # stage of a variable coupled to every stage (the manoeuvre time T)


class SolverStatus(StrEnum):
    """Outcome of one solve of a :class:`DockingNlp` by any of its solvers."""

    CONVERGED = "converged"
    ITERATION_LIMIT = "iteration_limit"
    TIME_LIMIT = "time_limit"  # real-time mode only: the iterate is kept to resume
    INFEASIBLE = "infeasible"  # converged to a point of local infeasibility
    LINE_SEARCH_FAILED = "line_search_failed"
    STALLED = "stalled"
    SINGULAR = "singular"  # KKT matrix singular or not convexifiable
    NUMERICAL = "numerical"  # non-finite step or function values
    FAILED = "failed"  # any other failure the solver reports (see the reason)


@dataclass
class NlpOutcome:
    """What a solver of a :class:`DockingNlp` returns (never raises for a numerical failure)."""

    x: np.ndarray  # scaled decision vector
    status: SolverStatus
    iterations: int
    eval_time: float  # s in the NLP's functions (wall)
    linalg_time: float  # s in the solver's KKT assembly and factorization (nan: unknown)
    max_violation: float  # largest violation of g's bounds (scaled rows)
    reason: str = ""
    restarted: bool = False  # started as a restart of a warm start
    extra: dict = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status is SolverStatus.CONVERGED

    @property
    def time_limited(self) -> bool:
        """Stopped by the time limit (its iterate and multipliers are kept to resume)."""
        return self.status is SolverStatus.TIME_LIMIT


@dataclass(frozen=True)
class NlpCost:
    """1/2 x'Qx + c'x + q0: Q (n x n, CSR, symmetric; its pattern is ``DockingNlp.q_rows/
    q_cols`` in that order in ``q_vals``), c (n,), q0."""

    Q: sps.csr_matrix
    q_vals: np.ndarray
    c: np.ndarray
    q0: float


class DockingNlp:
    """The scaled NLP of a :class:`docking.ocp.DockingOcp` (built once with it)."""

    def __init__(self, ocp):
        prog, N = ocp.prog, ocp.N
        self.N = N
        self.n = prog.num_vars()
        self.params = ocp.params
        self.a_lat = ocp.spec.lateral_accel_max
        self.hs = HermiteSimpson(N, ocp.params)
        idx = lambda v: np.array(prog.FindDecisionVariableIndices(v))  # noqa: E731
        zidx = idx(ocp.Zv.ravel()).reshape(N + 1, NZ)
        widx = idx(ocp.Wv.ravel()).reshape(N + 1, -1)
        self.kidx = np.concatenate([zidx, widx], axis=1)  # (N+1, 14): z (12), w (2) of knot k
        self.tidx = int(prog.FindDecisionVariableIndex(ocp.Tv[0]))
        self.scale = np.empty(self.n)  # physical = x * scale
        self.scale[zidx] = ocp.sz
        self.scale[widx] = ocp.sw
        self.scale[self.tidx] = ocp.sT
        self.ksc = self.scale[self.kidx]
        self.row_scale = np.asarray(ocp.sz, dtype=float)  # defect rows: d / sz
        self.m_def = N * NZ
        self._ocp = ocp  # (the keep-out slots' parameters and activity, set per solve)
        self.slots = int(ocp.settings.keepout_slots)
        self.m_ko = N * self.slots
        self.m = self.m_def + N + self.m_ko
        self._pose_idx = zidx[1:, [X, Y, PSI]]  # (N, 3) knots 1..N
        self._pose_sc = ocp.sz[[X, Y, PSI]]
        self._u_idx, self._r_idx = zidx[1:, U], zidx[1:, R]
        self._su, self._sr = float(ocp.sz[U]), float(ocp.sz[R])
        self.var_stage = np.full(self.n, BORDER)
        self.var_stage[self.kidx] = np.arange(N + 1)[:, None]
        self.row_stage = np.r_[np.repeat(np.arange(N), NZ), np.arange(N),
                               np.repeat(np.arange(N), self.slots)]
        self._jacobian_pattern()
        self._hessian_pattern()
        self._boxes = [(b, idx(b.variables())) for b in (ocp.zbox, ocp.wbox, ocp.tbox)]
        self._quad = [(b, idx(b.variables())) for b in prog.quadratic_costs()]
        self._lin = [(b, idx(b.variables())) for b in prog.linear_costs()]
        self._cost_pattern()

    # --- sparsity -------------------------------------------------------------------------------
    def _jacobian_pattern(self) -> None:
        """dg/dx: segment rows x (knot k, knot k+1, T); u r rows x (u, r of knot k+1)."""
        N = self.N
        rr = np.arange(self.m_def).reshape(N, NZ)
        r_blk = np.broadcast_to(rr[:, :, None], (N, NZ, NKV))
        c0 = np.broadcast_to(self.kidx[:-1, None, :], (N, NZ, NKV))
        c1 = np.broadcast_to(self.kidx[1:, None, :], (N, NZ, NKV))
        lat = self.m_def + np.arange(N)
        ko = self.m_def + N + np.arange(self.m_ko)  # keep-out rows x (x, y, psi) of their knot
        ko_r = np.repeat(ko, 3)
        ko_c = np.repeat(self._pose_idx, self.slots, axis=0).ravel()
        self.jac_rows = np.concatenate([r_blk.ravel(), r_blk.ravel(), rr.ravel(), lat, lat,
                                        ko_r])
        self.jac_cols = np.concatenate([c0.ravel(), c1.ravel(), np.full(self.m_def, self.tidx),
                                        self._u_idx, self._r_idx, ko_c])

    def _hessian_pattern(self) -> None:
        """Lagrangian Hessian of g (both triangles): knot blocks, (k, k+1) blocks both ways,
        T's row and column, the u-r pairs of the lateral rows."""
        N, kidx, t = self.N, self.kidx, self.tidx
        kk_r = np.broadcast_to(kidx[:, :, None], (N + 1, NKV, NKV))
        kk_c = np.broadcast_to(kidx[:, None, :], (N + 1, NKV, NKV))
        k1_r = np.broadcast_to(kidx[:-1, :, None], (N, NKV, NKV))
        k1_c = np.broadcast_to(kidx[1:, None, :], (N, NKV, NKV))
        kt = kidx.ravel()
        pi = self._pose_idx  # the keep-out rows' (x, y, psi) blocks of knots 1..N
        pr = np.broadcast_to(pi[:, :, None], (N, 3, 3)).ravel() if self.slots else pi[:0, 0]
        pc = np.broadcast_to(pi[:, None, :], (N, 3, 3)).ravel() if self.slots else pi[:0, 0]
        self.hess_rows = np.concatenate([kk_r.ravel(), k1_r.ravel(), k1_c.ravel(), kt,
                                         np.full(kt.size, t), [t], self._u_idx, self._r_idx,
                                         pr])
        self.hess_cols = np.concatenate([kk_c.ravel(), k1_c.ravel(), k1_r.ravel(),
                                         np.full(kt.size, t), kt, [t], self._r_idx, self._u_idx,
                                         pc])

    def _cost_pattern(self) -> None:
        """Q's fixed pattern: the structural nonzeros of every quadratic cost at construction
        and the diagonals (the soft terminal cost is zero while the terminal pose is hard)."""
        rows, cols = [], []
        for b, idx in self._quad:
            Q = b.evaluator().Q()
            mask = (Q != 0) | np.eye(len(idx), dtype=bool)
            i, j = np.nonzero(mask)
            rows.append(idx[i])
            cols.append(idx[j])
        pairs = np.unique(np.stack([np.concatenate(rows), np.concatenate(cols)]), axis=1)
        self.q_rows, self.q_cols = pairs[0], pairs[1]
        self._q_key = self.q_rows * self.n + self.q_cols

    # --- data of the program as it is now -------------------------------------------------------
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """lbx, ubx (n,) (lbx = ubx: a fixed variable, e.g. the measured start)."""
        lb, ub = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        for b, idx in self._boxes:
            lb[idx] = b.evaluator().lower_bound()
            ub[idx] = b.evaluator().upper_bound()
        return lb, ub

    def constraint_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg (m,): the defects equal 0, |u r| <= a_lat, active keep-out slots >= 0."""
        lb = np.r_[np.zeros(self.m_def), np.full(self.N, -self.a_lat)]
        ub = -lb
        if self.m_ko:
            act = self._ocp.keepout_active.ravel()
            lb = np.r_[lb, np.where(act, 0.0, -np.inf)]
            ub = np.r_[ub, np.full(self.m_ko, np.inf)]
        return lb, ub

    def keepout_params(self) -> np.ndarray:
        """The keep-out slots' parameters (N, K, 4: dx, cx, cy, rho) as the program has them."""
        return self._ocp.keepout_params

    def cost(self) -> NlpCost:
        """The cost as the program's quadratic and linear costs are now."""
        c = np.zeros(self.n)
        q0 = 0.0
        keys, vals = [], []
        for b, idx in self._quad:
            e = b.evaluator()
            Q = e.Q()
            i, j = np.nonzero(Q)
            keys.append(idx[i] * self.n + idx[j])
            vals.append(Q[i, j])
            c[idx] += e.b()
            q0 += float(e.c())
        for b, idx in self._lin:
            c[idx] += b.evaluator().a()
            q0 += float(b.evaluator().b())
        keys_a, vals_a = np.concatenate(keys), np.concatenate(vals)
        pos = np.searchsorted(self._q_key, keys_a)
        if np.any(pos >= len(self._q_key)) or np.any(self._q_key[np.minimum(
                pos, len(self._q_key) - 1)] != keys_a):
            raise ValueError("a quadratic cost has an entry outside the fixed Q pattern")
        q_vals = np.bincount(pos, weights=vals_a, minlength=len(self._q_key))
        Q = sps.csr_matrix((q_vals, (self.q_rows, self.q_cols)), shape=(self.n, self.n))
        return NlpCost(Q, q_vals, c, q0)

    # --- functions ------------------------------------------------------------------------------
    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Physical knot states z (N+1, 12), inputs w (N+1, 2) and T (s) of x."""
        kv = x[self.kidx] * self.ksc
        return kv[:, :NZ], kv[:, NZ:], float(x[self.tidx] * self.scale[self.tidx])

    def constraints(self, x: np.ndarray, jac: bool = False):
        """g(x) (m,) and, with ``jac``, the Jacobian values in (jac_rows, jac_cols) and the
        evaluation (to pass to :meth:`lagrangian_hessian`); else (g, None, None)."""
        z, w, T = self.split(x)
        ev = self.hs.evaluate(z, w, T, jac)
        g = np.concatenate([(ev["d"] / self.row_scale).ravel(), z[1:, U] * z[1:, R]])
        if self.m_ko:
            pose = z[1:, [X, Y, PSI]][:, None, :]
            if jac:
                gk, gradk, Hk = slot_values(pose, self._ocp.keepout_params)
                ev["keepout"] = (gradk, Hk)
            else:  # (trial points of a line search: the values only)
                gk = slot_values_only(pose, self._ocp.keepout_params)
            g = np.r_[g, gk.ravel()]
        if not jac:
            return g, None, None
        rs = (1.0 / self.row_scale)[None, :, None]
        D0 = ev["D0"] * rs * self.ksc[:-1, None, :]
        D1 = ev["D1"] * rs * self.ksc[1:, None, :]
        DT = ev["DT"] / self.row_scale[None, :] * self.scale[self.tidx]
        vals = np.concatenate([D0.ravel(), D1.ravel(), DT.ravel(), z[1:, R] * self._su,
                               z[1:, U] * self._sr])
        if self.m_ko:
            vals = np.r_[vals, (ev["keepout"][0] * self._pose_sc).ravel()]
        return g, vals, ev

    def lagrangian_hessian(self, ev: dict, y: np.ndarray) -> np.ndarray:
        """Hessian of y'g at the evaluated point, values in (hess_rows, hess_cols)."""
        N = self.N
        lam_phys = y[:self.m_def].reshape(N, NZ) / self.row_scale[None, :]
        Hkk, Hk1, HkT, HTT = self.hs.lagrangian_hessian(ev, lam_phys)
        ks, sT = self.ksc, self.scale[self.tidx]
        Hkk = Hkk * ks[:, :, None] * ks[:, None, :]
        Hk1 = Hk1 * ks[:-1, :, None] * ks[1:, None, :]
        HkT = (HkT * ks * sT).ravel()
        lat = y[self.m_def:self.m_def + N] * self._su * self._sr
        parts = [Hkk.ravel(), Hk1.ravel(), Hk1.ravel(), HkT, HkT, [HTT * sT * sT], lat, lat]
        if self.m_ko:
            yk = y[self.m_def + N:].reshape(N, self.slots)
            sc = self._pose_sc
            parts.append((np.einsum("ks,ksij->kij", yk, ev["keepout"][1])
                          * np.outer(sc, sc)[None]).ravel())
        return np.concatenate(parts)

    # --- warm starts ----------------------------------------------------------------------------
    @staticmethod
    def _interp_rows(V: np.ndarray, pos: np.ndarray, at: np.ndarray) -> np.ndarray:
        """Rows of V (len(pos), k) at the fractional positions ``at`` (linear, clipped)."""
        at = np.clip(at, pos[0], pos[-1])
        i = np.clip(np.searchsorted(pos, at, side="right") - 1, 0, len(pos) - 2)
        f = ((at - pos[i]) / (pos[i + 1] - pos[i]))[:, None]
        return V[i] * (1.0 - f) + V[i + 1] * f

    def shift_x(self, v: np.ndarray, q: np.ndarray) -> np.ndarray:
        """A vector over the variables (e.g. bound multipliers) re-sampled at the fractional
        old knot positions q (N+1,) of a shifted warm start: knot k's entries from position
        q_k of the old knots (linear); T's entry kept."""
        out = np.array(v, dtype=float)
        out[self.kidx] = self._interp_rows(out[self.kidx], np.arange(self.N + 1.0), q)
        return out

    def shift_g(self, y: np.ndarray, q: np.ndarray) -> np.ndarray:
        """A vector over the rows (constraint multipliers) re-sampled like :meth:`shift_x`:
        segment k's defect rows from the old segments at the midpoint of q_k and q_k+1, the
        u r row of knot k+1 from position q_k+1."""
        N = self.N
        out = np.array(y, dtype=float)
        D = out[:self.m_def].reshape(N, -1)
        out[:self.m_def] = self._interp_rows(D, np.arange(N) + 0.5,
                                             0.5 * (q[:-1] + q[1:])).ravel()
        lat = slice(self.m_def, self.m_def + N)
        out[lat] = self._interp_rows(out[lat, None], np.arange(1.0, N + 1), q[1:])[:, 0]
        out[self.m_def + N:] = 0.0  # keep-out slots are chosen anew for every solve
        return out

    def objective(self, x: np.ndarray, cost: NlpCost) -> float:
        return float(0.5 * x @ (cost.Q @ x) + cost.c @ x + cost.q0)


__all__ = ["BORDER", "DockingNlp", "NlpCost", "NlpOutcome", "SolverStatus"]
