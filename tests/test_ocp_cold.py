"""Cold plans that do not fail: a manoeuvre too sharp for N segments (every kinematic guess and
its refinement inaccurate) is solved cold on 2N; the finer programs are built by ``prepare``
before any timed solve; a budgeted call is not escalated."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from docking.ocp import DockingOcp, OcpSettings, PlanStatus, SolveOptions
from docking.verify import simulate_plan
from models.frames import Pose2

# bench ocp's problem 135 at N = 20 (seed 20): moving at 0.77 m/s, heading 9 deg left of a
# pallet 0.9 m to the right: an S-turn whose N = 20 plans end 0.9-2.8 m off when integrated
SHARP_START = [0.0, 0.0, 0.15680632914871212, 0.7743488805939697]
SHARP_PALLET = Pose2(5.88576595431339, -0.8889462687376937, 0.1864910713797347)


@pytest.mark.slow
def test_a_manoeuvre_too_sharp_for_n_segments_is_solved_cold_on_2n(spec):
    """Every kinematic guess and the refinement of the most accurate plan are inaccurate (with
    refine_first off; by default the first plan's refinement does not converge within its
    budget): the manoeuvre is solved cold on 2N."""
    opts = SolveOptions(method="ipopt_exact", fallback=False, alternate=False)
    for first in (False, True):
        ocp = DockingOcp(spec, OcpSettings(knots=20, refine_first=first))
        p = ocp.solve(SHARP_START, SHARP_PALLET, warm_start=False, options=opts)
        assert p.success, p.reason
        assert len(p.t) - 1 >= 40 and "cold on 40 segments after 20" in p.reason
        assert "collocation error too large" in p.reason  # why the coarse plans were rejected
        chk = simulate_plan(p, ocp.params)
        assert chk.position_error < 0.01 and np.degrees(chk.heading_error) < 0.2
        # the iterations of every attempt are counted (the closed loop models time from them)
        assert p.iterations > 100
        assert ocp._fine._twin and ocp._last is p  # the next warm start


# bench docking seed 64 (class wall), its first plan: from rest to a pallet 7.7 m ahead and
# 0.9 m aside (the closed loop's frame O); the first guess's plan ends 2.7 cm / 1.14 deg off
REST_PALLET = Pose2(7.665101701706032, 0.8990950522519366, -0.16707490303550987)


@pytest.mark.slow
def test_an_inaccurate_cold_plan_is_refined_before_the_next_guess(spec):
    """The closed loop's first plan of bench seed 64: with every guess tried first (refine_first
    off) the third guess passes after two inaccurate plans, 159 iterations (487 ms modelled);
    by default the first plan is refined on 2N at once, for fewer iterations; both checked."""
    from docking.dynamics import VehicleParams
    from sim.closed_loop.config import ControllerConfig
    from sim.closed_loop.planner import DockingPlanner

    res = {}
    for first in (False, True):
        planner = DockingPlanner(spec, VehicleParams.from_spec(spec), ControllerConfig())
        planner.settings = replace(planner.settings, refine_first=first)
        planner.ocp.settings = planner.settings
        res[first] = r = planner.plan(np.zeros(11), REST_PALLET, warm=False)
        assert r.ok, r.reason
    assert len(res[False].plan.t) == 31 and len(res[True].plan.t) == 61
    assert "refined from 30 to 60 segments" in res[True].reason
    assert res[True].iterations < res[False].iterations
    assert res[True].model_time < res[False].model_time


def test_prepare_builds_the_solvers_and_the_finer_twins(spec):
    ocp = DockingOcp(spec, OcpSettings(knots=6, refine_levels=2))
    ocp.prepare()
    twin = ocp._fine
    assert twin is not None and twin.N == 12 and twin._twin and twin._fine.N == 24
    assert twin._fine._fine is None  # refine_levels deep, no further
    for o in (ocp, twin, twin._fine):
        assert set(o._solvers) == {"ipm", "ipopt_exact"}
        # its cold and warm instances, and the cold one of the warm budget (refinements)
        assert len(o._solvers["ipopt_exact"]._solvers) == 3


def test_only_inaccurate_plans_go_to_the_finer_program(spec):
    """An iteration budget is not escalated: the budgeted call stays on N segments."""
    ocp = DockingOcp(spec, OcpSettings(knots=20))
    p = ocp.solve(SHARP_START, SHARP_PALLET, warm_start=False,
                  options=SolveOptions(method="ipopt_exact", max_iter=3, fallback=False))
    assert p.status in (PlanStatus.ITERATION_LIMIT, PlanStatus.UNREACHABLE)
    assert len(p.t) - 1 == 20 and ocp._fine is None
    assert p.iterations <= 3 * len(ocp.settings.cold_guess_speeds)


def test_a_request_refused_before_solving_costs_no_modelled_solver_time(spec):
    """A pallet behind the truck is refused by the reachability checks before any solver runs:
    no iterations, no solver method; the closed loop models only the plan checks' time (it
    modelled a SNOPT fallback, 2.9 s, for these: the p99 of plans at standstill)."""
    from docking.dynamics import VehicleParams
    from docking.ocp import NO_SOLVER
    from sim.closed_loop.config import ControllerConfig
    from sim.closed_loop.planner import DockingPlanner

    cfg = ControllerConfig()
    planner = DockingPlanner(spec, VehicleParams.from_spec(spec), cfg)
    res = planner.plan(np.zeros(11), Pose2(-2.0, 0.0, 0.0), warm=False)
    assert not res.ok and res.status == PlanStatus.PALLET_BEHIND.value
    assert res.method == NO_SOLVER and res.iterations == 0
    assert res.model_time == pytest.approx(cfg.plan_check_time)
