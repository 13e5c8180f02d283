"""Shifted warm starts: the stored multipliers are re-sampled at the shifted knots' old times
(DockingNlp.shift_x / shift_g, the solvers' shift_warm), as the primal guess is."""

from __future__ import annotations

import numpy as np
import pytest

from docking.ocp import DockingOcp, OcpSettings
from models.frames import Pose2


@pytest.fixture(scope="module")
def ocp(spec):
    return DockingOcp(spec, OcpSettings(knots=20))


def test_shift_is_identity_on_the_knots_and_moves_by_whole_knots(ocp):
    nlp, N = ocp.nlp, ocp.N
    rng = np.random.default_rng(0)
    v, y = rng.normal(size=nlp.n), rng.normal(size=nlp.m)
    same = np.arange(N + 1.0)
    np.testing.assert_allclose(nlp.shift_x(v, same), v, rtol=0, atol=1e-15)
    np.testing.assert_allclose(nlp.shift_g(y, same), y, rtol=0, atol=1e-15)
    one = np.minimum(np.arange(N + 1.0) + 1.0, N)  # every knot from its successor
    sx = nlp.shift_x(v, one)
    np.testing.assert_array_equal(sx[nlp.kidx[:-1]], v[nlp.kidx[1:]])
    np.testing.assert_array_equal(sx[nlp.kidx[-1]], v[nlp.kidx[-1]])
    assert sx[nlp.tidx] == v[nlp.tidx]
    sg = nlp.shift_g(y, one)
    D, Ds = y[:nlp.m_def].reshape(N, -1), sg[:nlp.m_def].reshape(N, -1)
    np.testing.assert_allclose(Ds[:-1], D[1:], atol=1e-15)
    np.testing.assert_allclose(sg[nlp.m_def:-1], y[nlp.m_def + 1:], atol=1e-15)
    half = nlp.shift_x(v, np.r_[np.arange(N) + 0.5, N])  # halfway: the mean of neighbours
    np.testing.assert_allclose(half[nlp.kidx[:-1]], 0.5 * (v[nlp.kidx[:-1]] + v[nlp.kidx[1:]]))


def test_solvers_shift_their_multipliers_and_keep_them_positive(ocp):
    plan = ocp.solve([0.0, 0.0, 0.1, 0.3], Pose2(5.5, 0.5, 0.05), warm_start=False)
    assert plan.success
    ipopt, ipm = ocp.interface_solver("ipopt_exact"), ocp.interface_solver("ipm")
    z1 = plan.states_at(np.array([0.1]), ocp.params)[0]
    warm = ocp.solve(z1, Pose2(5.51, 0.5, 0.05), warm_start=True)
    assert warm.success and warm.warm and ipm.warm is not None and ipopt.warm is not None
    q = np.linspace(0.4, ocp.N, ocp.N + 1)
    zl, zu, y = ipm.warm.zl.copy(), ipm.warm.zu.copy(), ipm.warm.y.copy()
    ipm.shift_warm(q)
    assert ipm.warm.zl.shape == zl.shape and ipm.warm.zu.shape == zu.shape
    assert np.all(ipm.warm.zl >= 0) and np.all(ipm.warm.zu >= 0)
    assert not np.array_equal(ipm.warm.y, y)
    np.testing.assert_allclose(ipm.warm.y, ocp.nlp.shift_g(y, q))
    lam_x, lam_g = ipopt.warm
    ipopt.shift_warm(q)
    np.testing.assert_allclose(ipopt.warm[0], ocp.nlp.shift_x(lam_x, q))
    np.testing.assert_allclose(ipopt.warm[1], ocp.nlp.shift_g(lam_g, q))


def test_interior_point_warm_starts_from_the_cold_ipopt_plans_multipliers(spec):
    """The default paths: a cold IPOPT plan, then warm interior-point re-plans; the interior
    point starts from IPOPT's multipliers of that plan (not from an older plan's)."""
    ocp = DockingOcp(spec, OcpSettings(knots=20, cold_method="ipopt_exact", warm_method="ipm",
                                       shift_multipliers=False))
    ipm, ipopt = ocp.interface_solver("ipm"), ocp.interface_solver("ipopt_exact")
    other = ocp.solve([0.0, 0.0, -0.2, 0.0], Pose2(4.8, -0.7, -0.2), warm_start=False)
    ocp.solve(other.states_at(np.array([0.1]), ocp.params)[0], Pose2(4.8, -0.7, -0.2))
    stale = ipm.export_multipliers()  # the interior point's, of an unrelated problem
    assert stale is not None
    plan = ocp.solve([0.0, 0.0, 0.1, 0.3], Pose2(5.5, 0.5, 0.05), warm_start=False)
    assert plan.success and plan.solver == "ipopt_exact"
    lam_x, lam_g = ipopt.export_multipliers()
    ocp._sync_multipliers(plan)
    got_x, got_g = ipm.export_multipliers()
    np.testing.assert_array_equal(got_g, lam_g)
    free = ipm._last_free[ipm._last_free < ocp.nlp.n]
    np.testing.assert_allclose(got_x[free], lam_x[free], rtol=0, atol=1e-15)
    assert not np.allclose(got_g, stale[1])
    # the IPOPT multipliers split into the interior point's bound multipliers, >= 0
    assert np.all(ipm.warm.zl >= 0) and np.all(ipm.warm.zu >= 0)
    warm = ocp.solve(plan.states_at(np.array([0.1]), ocp.params)[0], Pose2(5.51, 0.5, 0.05))
    assert warm.success and warm.solver == "ipm" and warm.iterations <= 12
