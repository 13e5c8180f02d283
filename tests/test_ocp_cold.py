"""Cold plans that do not fail: a manoeuvre too sharp for N segments (every kinematic guess and
its refinement inaccurate) is solved cold on 2N; the finer programs are built by ``prepare``
before any timed solve; a budgeted call is not escalated."""

from __future__ import annotations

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
    ocp = DockingOcp(spec, OcpSettings(knots=20))
    p = ocp.solve(SHARP_START, SHARP_PALLET, warm_start=False,
                  options=SolveOptions(method="ipopt_exact", fallback=False, alternate=False))
    assert p.success, p.reason
    assert len(p.t) - 1 >= 40 and "cold on 40 segments after 20" in p.reason
    assert "inaccurate" in p.reason  # why the coarse plans were rejected
    chk = simulate_plan(p, ocp.params)
    assert chk.position_error < 0.01 and np.degrees(chk.heading_error) < 0.2
    # the iterations of every attempt are counted (the closed loop models time from them)
    assert p.iterations > 100
    assert ocp._fine._twin and ocp._last is p  # the next warm start


def test_prepare_builds_the_solvers_and_the_finer_twins(spec):
    ocp = DockingOcp(spec, OcpSettings(knots=6, refine_levels=2))
    ocp.prepare()
    twin = ocp._fine
    assert twin is not None and twin.N == 12 and twin._twin and twin._fine.N == 24
    assert twin._fine._fine is None  # refine_levels deep, no further
    for o in (ocp, twin, twin._fine):
        assert set(o._solvers) == {"ipm", "ipopt_exact"}
        assert len(o._solvers["ipopt_exact"]._solvers) == 2  # its cold and warm instances


def test_only_inaccurate_plans_go_to_the_finer_program(spec):
    """An iteration budget is not escalated: the budgeted call stays on N segments."""
    ocp = DockingOcp(spec, OcpSettings(knots=20))
    p = ocp.solve(SHARP_START, SHARP_PALLET, warm_start=False,
                  options=SolveOptions(method="ipopt_exact", max_iter=3, fallback=False))
    assert p.status in (PlanStatus.ITERATION_LIMIT, PlanStatus.UNREACHABLE)
    assert len(p.t) - 1 == 20 and ocp._fine is None
    assert p.iterations <= 3 * len(ocp.settings.cold_guess_speeds)
