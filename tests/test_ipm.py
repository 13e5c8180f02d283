"""The Hermite-Simpson derivatives and the exact-Hessian interior-point solver (docking/ipm.py)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sps
import scipy.sparse.linalg as spla

from docking import ipm, kkt
from docking.collocation import NKV, NZ, HermiteSimpson
from docking.dynamics import VehicleParams
from docking.ipm import BorderedBandedKkt, InteriorPointSolver
from docking.ocp import DockingOcp, OcpSettings
from docking.verify import simulate_plan
from models.frames import Pose2

START = np.array([0.0, 0.0, 0.15, 0.3])
PALLET = Pose2(5.5, 0.6, 0.1)


def _random_knots(rng, n):
    z = rng.normal(0.0, 0.3, (n + 1, NZ))
    z[:, 3] += 0.6  # rolling forward
    z[:, 6:9] *= 2000.0  # tire forces in N
    w = rng.normal(0.0, 0.2, (n + 1, 2))
    w[:, 1] *= 1000.0
    return z, w


def _pack(z, w, T):
    return np.r_[np.concatenate([z, w], axis=1).ravel(), T]


def test_lagrangian_hessian_matches_differences_of_the_exact_gradient(spec):
    """Chain-rule Hessian of sum lam' d against central differences of the (exact, Jet)
    gradient, over all knot variables and T, in physical units."""
    p = VehicleParams.from_spec(spec)
    N = 5
    hs = HermiteSimpson(N, p)
    rng = np.random.default_rng(3)
    z, w = _random_knots(rng, N)
    T = 7.0
    lam = rng.normal(0.0, 1.0, (N, NZ))
    scale = np.r_[np.tile(np.r_[1, 1, 1, 1, .3, .3, 2e3, 2e3, 2e3, 1, 1, 1, 1, 1e3], N + 1), 1.0]

    def unpack(x):
        k = x[:-1].reshape(N + 1, NKV)
        return k[:, :NZ], k[:, NZ:], x[-1]

    def grad(x):
        ev = hs.evaluate(*unpack(x))
        g = np.zeros_like(x)
        G = g[:-1].reshape(N + 1, NKV)
        G[:-1] += np.einsum("ki,kij->kj", lam, ev["D0"])
        G[1:] += np.einsum("ki,kij->kj", lam, ev["D1"])
        g[-1] = np.sum(lam * ev["DT"])
        return g

    x = _pack(z, w, T)
    n = x.size
    # the Jacobian blocks against differences of the defects
    g = grad(x)
    L = lambda xx: float(np.sum(lam * hs.evaluate(*unpack(xx), jac=False)["d"]))  # noqa: E731
    gfd = np.array([(L(x + e) - L(x - e)) / (2 * e[i])
                    for i, e in enumerate(np.diag(1e-6 * scale))])
    assert np.max(np.abs(g - gfd)) < 1e-6 * np.max(np.abs(g))
    Hfd = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1e-5 * scale[i]
        Hfd[:, i] = (grad(x + e) - grad(x - e)) / (2 * e[i])
    Hkk, Hk1, HkT, HTT = hs.lagrangian_hessian(hs.evaluate(z, w, T), lam)
    H = np.zeros((n, n))
    for k in range(N + 1):
        sl = slice(k * NKV, (k + 1) * NKV)
        H[sl, sl] = Hkk[k]
        H[sl, -1] = H[-1, sl] = HkT[k]
        if k < N:
            s1 = slice((k + 1) * NKV, (k + 2) * NKV)
            H[sl, s1] = Hk1[k]
            H[s1, sl] = Hk1[k].T
    H[-1, -1] = HTT
    S = np.diag(scale)  # compare in scaled units, where all entries are comparable
    err = np.abs(S @ (H - Hfd) @ S)
    assert np.max(err) < 1e-4 * np.max(np.abs(S @ Hfd @ S))


def test_bordered_banded_kkt_solves_like_a_sparse_lu():
    rng = np.random.default_rng(0)
    size, bw = 60, 4
    A = np.zeros((size, size))
    for i in range(size - 1):
        for j in range(max(0, i - bw), min(size - 1, i + bw + 1)):
            A[i, j] = rng.normal()
    A[-1, :] = rng.normal(size=size)  # the border: dense last row and column
    A[:, -1] = rng.normal(size=size)
    A += 5.0 * np.eye(size)
    perm = rng.permutation(size - 1)  # given in a shuffled indexing, with its banded order
    order = np.r_[perm, size - 1]
    M = np.zeros_like(A)
    M[np.ix_(order, order)] = A
    r, c = np.nonzero(M)
    kkt = BorderedBandedKkt(r, c, order)
    assert kkt.factor(M[r, c])
    b = rng.normal(size=size)
    x = kkt.solve(b)
    x_ref = spla.spsolve(sps.csc_matrix(M), b)
    assert np.allclose(x, x_ref, atol=1e-9)


@pytest.mark.parametrize("knots", [20, 40])
def test_interior_point_reaches_snopt_optimum(spec, knots):
    """Cold solves of the same program by SNOPT and by the interior point agree (a local
    optimum found by two independent methods); the interior point's plan passes all checks."""
    nlp = DockingOcp(spec, OcpSettings(knots=knots, cold_method="nlp"))
    ref = nlp.solve(START, PALLET, warm_start=False)
    assert ref.success and ref.solver == "snopt"
    ocp = DockingOcp(spec, OcpSettings(knots=knots, cold_method="ipm"))
    ocp.nlp_fallback = False
    plan = ocp.solve(START, PALLET, warm_start=False)
    assert plan.success, plan.reason
    assert plan.solver == "ipm"
    assert plan.cost["J"] == pytest.approx(ref.cost["J"], rel=2e-3)
    assert plan.T == pytest.approx(ref.T, rel=5e-3)
    chk = simulate_plan(plan, ocp.params)
    assert chk.position_error < 0.01 and np.degrees(chk.heading_error) < 0.2


@pytest.mark.skipif(not kkt.ENABLED, reason="numba kernels disabled: the LU only")
def test_both_kkt_factorizations_reach_the_same_optimum(spec):
    """The banded LDL' with IPOPT's inertia correction (the default) and LAPACK's banded LU
    with the curvature test (without numba) reach the same optimum on a fixed problem, and the
    LDL' path needs no more iterations."""
    ocp = DockingOcp(spec, OcpSettings(knots=20, cold_method="ipm", cold_alternate=False))
    ocp.nlp_fallback = False
    solver = ocp.interface_solver("ipm")
    assert (solver.kkt_method, solver.inertia_rule) == (ipm.KKT_LDL, ipm.INERTIA_IPOPT)
    plan = ocp.solve(START, PALLET, warm_start=False)
    solver.kkt_method, solver.inertia_rule = ipm.KKT_LU, ipm.INERTIA_CURVATURE
    solver._pattern = None  # the KKT pattern is built again, with the LU
    plan_lu = ocp.solve(START, PALLET, warm_start=False)
    assert isinstance(solver._pattern[0].kkt, BorderedBandedKkt)
    assert plan.success and plan_lu.success
    assert plan.cost["J"] == pytest.approx(plan_lu.cost["J"], rel=1e-5)
    assert plan.iterations <= plan_lu.iterations


def test_interior_point_warm_chain_stays_fast_and_valid(spec):
    """Receding horizon: five re-solves, each 0.1 s further along and with the pallet estimate
    moved by ~2 cm / 0.2 deg, warm-started: all converge in few iterations and are valid."""
    ocp = DockingOcp(spec, OcpSettings(knots=30))
    plan = ocp.solve(START, PALLET, warm_start=False)
    assert plan.success
    rng = np.random.default_rng(5)
    for _ in range(5):
        z = plan.state_trajectory(ocp.params).value(0.1).ravel()[:11]
        pal = Pose2(plan.pallet.x + rng.normal(0, 0.02), plan.pallet.y + rng.normal(0, 0.02),
                    plan.pallet.yaw + np.radians(rng.normal(0, 0.2)))
        plan = ocp.solve(z, pal)
        assert plan.success and plan.solver == "ipm", plan.reason
        assert plan.iterations <= 15
        assert plan.max_violation <= 1e-3
        chk = simulate_plan(plan, ocp.params)
        assert chk.position_error < 0.01 and np.degrees(chk.heading_error) < 0.2


def test_interior_point_time_limit_gives_a_reason(spec):
    ocp = DockingOcp(spec, OcpSettings(knots=20))
    solver = InteriorPointSolver(ocp)
    ocp.solve(START, PALLET, warm_start=False)  # sets the bounds of this problem
    x0 = np.zeros(ocp.prog.num_vars())
    out = solver.solve(x0, time_limit=0.0)
    assert not out.converged and "time limit" in out.reason
    ocp.ipm_time_limit, ocp.nlp_fallback = 0.0, False
    ocp2 = DockingOcp(spec, OcpSettings(knots=20, cold_method="ipm"))
    ocp2.ipm_time_limit, ocp2.nlp_fallback = 0.0, False
    plan = ocp2.solve(START, PALLET, warm_start=False)
    assert not plan.success and "time limit" in plan.reason


def test_warm_start_far_from_feasible_is_restarted(spec):
    """A warm start far from feasible (here the start's tire forces 1.5 kN off the plan's: a
    transient the old solution knows nothing of) starts as a restart (larger barrier
    parameter, no stored multipliers) and converges to the optimum SNOPT finds cold; a start
    on the plan is an ordinary warm start."""
    from docking.dynamics import FYFR, FYR

    ocp = DockingOcp(spec, OcpSettings(knots=30))
    ocp.nlp_fallback = False
    plan = ocp.solve(START, PALLET, warm_start=False)
    assert plan.success
    z = plan.state_trajectory(ocp.params).value(0.5).ravel()[:11]
    on_plan = ocp.solve(z, PALLET)
    assert on_plan.success and not ocp._ipm.last_outcome.restarted
    ocp._last = plan
    z[FYR] += 1500.0
    z[FYFR] -= 750.0
    p = ocp.solve(z, PALLET)
    assert ocp._ipm.last_outcome.restarted
    assert p.success and p.solver == "ipm", p.reason
    cold = DockingOcp(spec, OcpSettings(knots=30, cold_method="nlp")).solve(
        z, PALLET, warm_start=False)
    assert cold.success
    assert p.cost["J"] == pytest.approx(cold.cost["J"], rel=5e-3)


def test_time_limited_warm_solve_is_resumed(spec):
    """Real-time iteration: a warm re-solve stopped by its time limit leaves its iterate,
    multipliers and barrier parameter; the next re-solve continues from them (no restart) and
    converges to what an unhurried solve finds."""
    from docking.dynamics import FYFR, FYR

    ocp = DockingOcp(spec, OcpSettings(knots=30))
    ocp.nlp_fallback = False
    plan = ocp.solve(START, PALLET, warm_start=False)
    z = plan.state_trajectory(ocp.params).value(0.5).ravel()[:11]
    z[FYR] += 1500.0  # far from the old solution: a solve of 10+ iterations
    z[FYFR] -= 750.0
    ocp.ipm_time_limit = 0.004
    first = ocp.solve(z, PALLET)
    assert not first.success and "time limit" in first.reason
    assert ocp._ipm.warm.mu is not None and ocp._resume is not None
    ocp.ipm_time_limit = None
    nxt = ocp.solve(z, PALLET)
    assert nxt.success and not ocp._ipm.last_outcome.restarted, nxt.reason
    assert ocp._resume is None
    ref = DockingOcp(spec, OcpSettings(knots=30, cold_method="nlp")).solve(
        z, PALLET, warm_start=False)
    assert nxt.cost["J"] == pytest.approx(ref.cost["J"], rel=5e-3)


@pytest.mark.skipif(not kkt.ENABLED, reason="numba kernels disabled: the LU only")
def test_kkt_order_pivots_rows_without_bounds(spec):
    """Keep-out slots without an obstacle are rows whose slack has no bounds (no barrier term,
    a zero diagonal): in the stage order the LDL' pivots such a slack after its row, so a
    KKT matrix of the right inertia (W = I on x, 0 on the slacks, positive definite on the
    null space of J) factors at delta_w = 0 with inertia (free variables, rows)."""
    ocp = DockingOcp(spec, OcpSettings(knots=10, keepout_slots=2, cold_method="ipm"))
    ocp.nlp_fallback = False
    assert ocp.solve(START, PALLET, warm_start=False).success
    solver = ocp.interface_solver("ipm")
    prob = solver._problem()
    free_slack = (prob.free >= solver.n) & ~prob.hasl & ~prob.hasu
    assert np.count_nonzero(free_slack) == 10 * 2  # every slot's row is unbounded
    v = np.where(prob.fixed, prob.lb, 0.1)  # any point: its Jacobian is what matters
    _, jv, _ = solver._constraints(v, True)
    pat = prob.pat
    sig = np.where(free_slack, 0.0, 1.0)
    kin = (pat, np.zeros(len(solver.nlp.hess_rows)), np.zeros_like(prob.qvals), sig, jv)
    assert solver._factor_kkt(kin, 0.0, ipm.DELTA_C)
    assert (pat.kkt.inertia.pos, pat.kkt.inertia.neg) == (pat.nf, solver.m)
