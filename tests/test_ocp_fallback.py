"""A warm re-plan the interior point fails falls back to IPOPT warm (OcpSettings.warm_fallback)
with the interior point's typed outcome on the plan; not at a time limit, not when disabled,
not past the call's iteration budget."""

from __future__ import annotations

import numpy as np
import pytest

from docking.nlp import NlpOutcome, SolverStatus
from docking.ocp import PLAN_STATUS, DockingOcp, OcpSettings, PlanStatus, SolveOptions
from models.frames import Pose2

START = np.array([0.0, 0.0, 0.15, 0.3])
PALLET = Pose2(5.5, 0.6, 0.1)


@pytest.fixture(scope="module")
def chain(spec):
    """(ocp, cold plan, the start 0.1 s along it) at N = 20."""
    ocp = DockingOcp(spec, OcpSettings(knots=20))
    plan = ocp.solve(START, PALLET, warm_start=False)
    assert plan.success, plan.reason
    return ocp, plan, plan.states_at(np.array([0.1]), ocp.params)[0]


def _failing(status: SolverStatus, iterations: int = 7):
    def solve(x0, warm=False, time_limit=None, max_iter=None, restart=False):
        return NlpOutcome(np.array(x0, dtype=float), status, iterations, 0.0, 0.0, 1.0,
                          f"made to fail: {status.value}", restarted=restart)
    return solve


@pytest.mark.parametrize("status", [SolverStatus.LINE_SEARCH_FAILED,
                                    SolverStatus.ITERATION_LIMIT])
def test_failed_warm_interior_point_falls_back_to_ipopt(chain, monkeypatch, status):
    ocp, plan, z1 = chain
    ipm = ocp.interface_solver("ipm")
    monkeypatch.setattr(ipm, "solve", _failing(status))
    ocp._last = plan
    out = ocp.solve(z1, Pose2(5.52, 0.61, 0.1), warm_start=True,
                    options=SolveOptions(fallback=False))
    assert out.success, out.reason
    assert out.warm and out.solver == "ipopt_exact"
    assert out.fallback_status is PLAN_STATUS[status]
    assert out.fallback_solver_status is status
    # the interior point's two attempts (x0, then restarted) and IPOPT's are counted, within
    # the call's budget (the warm default, 60)
    assert 2 * 7 < out.iterations <= 60
    assert out.cpu_time >= out.fallback_cpu_time > 0.0
    assert "after ipm" in out.reason


def test_no_fallback_when_disabled_or_at_the_time_limit(chain, monkeypatch):
    ocp, plan, z1 = chain
    ipm = ocp.interface_solver("ipm")
    monkeypatch.setattr(ipm, "solve", _failing(SolverStatus.STALLED))
    ocp._last = plan
    out = ocp.solve(z1, PALLET, warm_start=True,
                    options=SolveOptions(fallback=False, warm_fallback=False))
    assert out.status is PlanStatus.SOLVER_FAILED and out.solver == "ipm"
    assert out.fallback_status is None
    monkeypatch.setattr(ipm, "solve", _failing(SolverStatus.TIME_LIMIT))
    ocp._last = plan
    out = ocp.solve(z1, PALLET, warm_start=True,
                    options=SolveOptions(fallback=False, time_limit=10.0))
    assert out.status is PlanStatus.TIME_LIMIT and out.fallback_status is None
    # the interior point used the call's iteration budget (60): nothing left to fall back with
    monkeypatch.setattr(ipm, "solve", _failing(SolverStatus.ITERATION_LIMIT, iterations=30))
    ocp._last = plan
    out = ocp.solve(z1, PALLET, warm_start=True, options=SolveOptions(fallback=False,
                                                                      max_iter=60))
    assert out.status is PlanStatus.ITERATION_LIMIT and out.fallback_status is None
    assert out.iterations == 60


def _attempt(status: PlanStatus, reason: str):
    from types import SimpleNamespace

    return SimpleNamespace(status=status, reason=reason,
                           success=status is PlanStatus.SUCCESS)


def test_a_blocked_plan_is_reported_over_later_guesses_that_did_not_converge():
    """The first guess converged but passes a point its keep-out slots missed (BLOCKED); the
    next did not converge: the blocked plan is the one reported (solve's keep-out rounds
    re-select the slots on its knots), with the later attempt's note; an INACCURATE plan
    (to refine) and a passing plan take precedence."""
    blocked = _attempt(PlanStatus.BLOCKED, "passes 0.3 cm inside")
    last = _attempt(PlanStatus.ITERATION_LIMIT, "no convergence")
    notes = ["guess at 100% speed: plan rejected: passes 0.3 cm inside",
             "guess at 50% speed: no convergence in 100 iterations"]
    out = DockingOcp._reported(last, None, (blocked, 1), notes)
    assert out is blocked and out.status is PlanStatus.BLOCKED
    assert "50% speed: no convergence" in out.reason and out.reason.count("0.3 cm") == 1
    inaccurate = _attempt(PlanStatus.INACCURATE, "collocation error")
    assert DockingOcp._reported(last, inaccurate, (blocked, 1), notes) is inaccurate
    ok = _attempt(PlanStatus.SUCCESS, "converged")
    assert DockingOcp._reported(ok, inaccurate, (blocked, 1), notes) is ok
    assert DockingOcp._reported(last, None, None, notes) is last
