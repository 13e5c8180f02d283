"""The problem interface (docking/nlp.py) and its solvers: the interior point and IPOPT with exact
Hessians (docking/casadi_ipopt.py) reach the same optimum; typed statuses; options per call;
unreachable requests; the plan CLI's exit codes and negative numbers."""

from __future__ import annotations

import numpy as np
import pytest

from docking.nlp import DockingNlp, SolverStatus
from docking.ocp import DockingOcp, OcpSettings, PlanStatus, SolveOptions
from docking.verify import simulate_plan
from models.frames import Pose2

START = np.array([0.0, 0.0, 0.15, 0.3])
PALLET = Pose2(5.5, 0.6, 0.1)


@pytest.fixture(scope="module")
def ocp20(spec):
    return DockingOcp(spec, OcpSettings(knots=20))


def _random_x(nlp: DockingNlp, seed: int) -> np.ndarray:
    x = np.random.default_rng(seed).normal(0.0, 0.3, nlp.n)
    x[nlp.kidx[:, 3]] += 0.6  # rolling forward
    x[nlp.tidx] = 0.7
    return x


def test_casadi_functions_equal_the_nlp_callbacks(ocp20):
    """g, its Jacobian and the Lagrangian Hessian of the CasADi build (CasADi's own AD) equal
    the interface's callbacks (compiled kernels, Hermite-Simpson chain rule) at random points."""
    import casadi as ca

    from docking.casadi_ipopt import casadi_functions

    nlp = ocp20.nlp
    x, _, _, g = casadi_functions(nlp)
    lam = ca.SX.sym("lam", nlp.m)
    fun = ca.Function("g", [x, lam], [g, ca.jacobian(g, x), ca.hessian(ca.dot(lam, g), x)[0]])
    for seed in range(2):
        xv = _random_x(nlp, seed)
        yv = np.random.default_rng(seed + 10).normal(size=nlp.m)
        g_ref, J_ref, H_ref = (np.array(ca.DM(v).full()) for v in fun(xv, yv))
        gv, jv, ev = nlp.constraints(xv, True)
        np.testing.assert_allclose(gv, g_ref.ravel(), atol=1e-9)
        J = np.zeros((nlp.m, nlp.n))
        np.add.at(J, (nlp.jac_rows, nlp.jac_cols), jv)
        np.testing.assert_allclose(J, J_ref, atol=1e-8 * max(1.0, np.abs(J_ref).max()))
        H = np.zeros((nlp.n, nlp.n))
        np.add.at(H, (nlp.hess_rows, nlp.hess_cols), nlp.lagrangian_hessian(ev, yv))
        scale = max(1.0, np.abs(H_ref).max())
        np.testing.assert_allclose(H, H_ref, atol=1e-6 * scale)


@pytest.mark.parametrize("knots", [20, 40])
def test_each_solver_of_the_interface_reaches_the_same_optimum(spec, knots):
    """Cold from the same kinematic guess: the interior point and IPOPT (exact Hessian) end at
    the same J and T, and both plans pass the checks and the open-loop simulation."""
    ocp = DockingOcp(spec, OcpSettings(knots=knots))
    plans = {m: ocp.solve(START, PALLET, warm_start=False,
                          options=SolveOptions(method=m, fallback=False))
             for m in ("ipm", "ipopt_exact")}
    for m, p in plans.items():
        assert p.success and p.solver == m, p.reason
        assert p.solver_status is SolverStatus.CONVERGED
        chk = simulate_plan(p, ocp.params)
        assert chk.position_error < 0.01 and np.degrees(chk.heading_error) < 0.2
    a, b = plans["ipm"], plans["ipopt_exact"]
    assert a.cost["J"] == pytest.approx(b.cost["J"], rel=1e-4)
    assert a.T == pytest.approx(b.T, rel=1e-3)
    # warm re-solves from each solver's own plan agree as well
    z1 = a.state_trajectory(ocp.params).value(0.1).ravel()[:11]
    warm = {}
    for m in ("ipm", "ipopt_exact"):
        ocp._last = plans[m]
        warm[m] = ocp.solve(z1, PALLET, options=SolveOptions(method=m, fallback=False))
        assert warm[m].success and warm[m].warm, warm[m].reason
    assert warm["ipm"].cost["J"] == pytest.approx(warm["ipopt_exact"].cost["J"], rel=1e-4)


@pytest.mark.parametrize("method", ["ipm", "ipopt_exact"])
def test_statuses_are_typed(ocp20, method):
    """An iteration budget is ITERATION_LIMIT (plan and solver status, both str enums that
    still compare equal to the old strings); a zero real-time limit is TIME_LIMIT."""
    p = ocp20.solve(START, PALLET, warm_start=False,
                    options=SolveOptions(method=method, max_iter=2, fallback=False))
    assert p.status is PlanStatus.ITERATION_LIMIT and p.status == "iteration_limit"
    assert p.solver_status is SolverStatus.ITERATION_LIMIT
    # the budget is per attempt (each kinematic guess; without a fallback no other solver)
    assert 0 < p.iterations <= 2 * len(ocp20.settings.cold_guess_speeds)
    p = ocp20.solve(START, PALLET, warm_start=False,
                    options=SolveOptions(method=method, time_limit=0.0, fallback=False))
    assert p.status is PlanStatus.TIME_LIMIT and not p.success
    assert p.solver_status is SolverStatus.TIME_LIMIT


def test_options_per_call_do_not_change_the_ocp(ocp20):
    before = (ocp20.settings, ocp20.ipm_time_limit, ocp20.nlp_fallback)
    p = ocp20.solve(START, PALLET, warm_start=False, options=SolveOptions(method="ipm"))
    assert p.success and p.solver == "ipm"
    assert (ocp20.settings, ocp20.ipm_time_limit, ocp20.nlp_fallback) == before
    with pytest.raises(ValueError, match="method"):
        ocp20.solve(START, PALLET, options=SolveOptions(method="newton"))


def test_unreachable_request_says_unreachable(spec):
    """Near the edge of reachability (1.1 m ahead, 0.8 m to the side) the plan is
    UNREACHABLE naming the binding limit, never a hint to use more knots."""
    ocp = DockingOcp(spec, OcpSettings(knots=40))
    p = ocp.solve([0, 0, 0, 0], Pose2(4.0, 0.8, 0.17), warm_start=False)
    assert p.status is PlanStatus.UNREACHABLE and not p.success
    assert "turn radius" in p.reason and "knots" not in p.reason
    assert "snopt" not in p.solver  # no quasi-Newton fallback that runs for seconds


def test_cli_plan_errors_exit_2_and_negative_numbers_parse(tmp_path, capsys):
    from sim.cli import main

    out = tmp_path / "u.csv"
    assert main(["plan", "--pallet", "4.0,0.8,0.17", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unreachable" in err and "Traceback" not in err
    assert not out.exists()
    for argv in (["--pallet", "-3,0,0"], ["--pallet=-3,0,0"]):  # pallet behind: exit 2
        assert main(["plan", *argv, "--out", str(out)]) == 2
        assert "pallet_behind" in capsys.readouterr().err
    assert main(["plan", "--pallet", "6.8,-0.4,0.1", "--from", "-0.5,-0.2,-0.05,0", "--knots",
                 "20", "--no-verify", "--out", str(out)]) == 0
    assert out.is_file()


@pytest.mark.parametrize("method", ["ipopt_exact", "ipm"])
def test_figure13_is_unchanged(spec, method):
    """The paper's Figure 13 manoeuvre (pallet face 4 m ahead of the fork tips, start at rest
    at +-20 deg, N = 40) with either solver: T 4.239 s, s 4.461 m, J 2.029."""
    ocp = DockingOcp(spec, OcpSettings(knots=40))
    pallet = Pose2(spec.forks.tip_x + 4.0, 0.0, 0.0)
    for psi0 in (20.0, -20.0):
        p = ocp.solve([0.0, 0.0, np.radians(psi0), 0.0], pallet, warm_start=False,
                      options=SolveOptions(method=method, fallback=False))
        assert p.success, p.reason
        assert (round(p.T, 3), round(p.distance, 3), round(p.cost["J"], 3)) == (
            4.239, 4.461, 2.029)


def test_a_failed_cold_plan_is_tried_with_the_other_solver(spec):
    """From rest to a pallet 1.3 m ahead and 0.6 m aside the interior point does not converge
    from any kinematic guess (its status: unreachable); with ``alternate`` IPOPT (exact
    Hessian) gets the same guesses and plans; without it (a budgeted call) the failure
    stands. (Pose2(4.8, 0.9, 0.2), used before, is solved by the interior point since its
    LDL' with IPOPT's inertia correction.)"""
    ocp = DockingOcp(spec, OcpSettings(knots=40))
    pal = Pose2(4.2, 0.6, 0.0)
    alone = ocp.solve([0, 0, 0, 0], pal, warm_start=False,
                      options=SolveOptions(method="ipm", fallback=False))
    assert not alone.success and alone.solver == "ipm"
    p = ocp.solve([0, 0, 0, 0], pal, warm_start=False,
                  options=SolveOptions(method="ipm", fallback=False, alternate=True))
    assert p.success and p.solver == "ipopt_exact", p.reason
    assert "after ipm" in p.reason and p.iterations > alone.iterations
    assert p.cpu_time > alone.cpu_time  # both solvers' times
