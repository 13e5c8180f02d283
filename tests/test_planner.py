"""The closed loop's adapter to the OCP (sim/closed_loop/planner.py): receding-horizon
settings, which solves may fall back to SNOPT, and the warm start after a failed cold retry."""

from __future__ import annotations

import numpy as np
import pytest

from docking.dynamics import NX
from models.frames import Pose2
from sim.closed_loop.config import ControllerConfig
from sim.closed_loop.planner import DockingPlanner

START = np.array([0.0, 0.0, 0.1, 0.6])
PALLET = Pose2(7.0, 0.3, -0.05)


@pytest.fixture()
def planner(spec, params):
    return DockingPlanner(spec, params, ControllerConfig())


def _state(res, params, t):
    return res.plan.state_trajectory(params).value(t).ravel()[:NX]


def test_receding_horizon_settings(planner):
    st = planner.ocp.settings
    assert st.terminal == "soft_warm" and st.start_unmeasured == "plan"
    assert st.standoff == planner.cfg.standoff and st.knots == planner.cfg.knots


def test_only_unhurried_cold_plans_fall_back_to_snopt(spec, params):
    """Realtime budget: CPU-time limits on the interior point; only a cold plan with the full
    cold limit (from standstill) may fall back to SNOPT."""
    planner = DockingPlanner(spec, params, ControllerConfig(budget="realtime"))
    z0 = planner.ocp.full_start(START)
    res = planner.plan(z0, PALLET, warm=False)  # from standstill: the full cold limit
    assert res.ok, res.reason
    o = planner.last_options
    assert o.fallback and o.time_limit == planner.cfg.cold_time_limit
    warm = planner.plan(_state(res, params, 0.1), PALLET, time_limit=0.09)
    assert warm.ok and warm.warm and not warm.deterministic
    assert warm.compute_time == warm.cpu_time  # (CPU, not the modelled time)
    o = planner.last_options
    assert not o.fallback and o.time_limit == 0.09
    retry = planner.plan(_state(res, params, 0.1), PALLET, warm=False, time_limit=0.05)
    assert not planner.last_options.fallback  # a cold retry while moving: interior point
    assert "snopt" not in (retry.plan.solver if retry.plan is not None else "")


def test_deterministic_budget_limits_iterations_and_models_time(planner, params):
    """Default budget: no CPU-time limit; the interior point gets the iterations that fit in
    the limit (iteration_time each) and a plan is judged by its modelled time."""
    cfg = planner.cfg
    assert cfg.deterministic and cfg.iterations_for(0.09) == 30
    z0 = planner.ocp.full_start(START)
    res = planner.plan(z0, PALLET, warm=False)
    o = planner.last_options
    assert res.ok and o.fallback and o.time_limit is None
    assert res.method == planner.settings.cold_method and res.iterations > 0
    assert res.compute_time == pytest.approx(res.iterations * cfg.iteration_time
                                             + cfg.plan_check_time)
    warm = planner.plan(_state(res, params, 0.1), PALLET, time_limit=0.09)
    o = planner.last_options
    assert warm.ok and warm.warm and o.max_iter == 30
    assert o.time_limit is None and not o.fallback
    retry = planner.plan(_state(res, params, 0.1), PALLET, warm=False, time_limit=0.05)
    assert planner.last_options.max_iter == 16
    assert len(planner.ocp.settings.cold_guess_speeds) == 1
    assert retry.iterations <= 16 and not planner.last_options.fallback
    # the same requests to a second planner: the same plans, to the bit
    other = DockingPlanner(planner.spec, params, cfg)
    again = other.plan(z0, PALLET, warm=False)
    np.testing.assert_array_equal(again.plan.z, res.plan.z)
    assert again.iterations == res.iterations


def test_a_failed_cold_retry_keeps_the_warm_start(planner, params):
    z0 = planner.ocp.full_start(START)
    res = planner.plan(z0, PALLET, warm=False)
    assert res.ok
    z1 = _state(res, params, 0.2)
    failed = planner.plan(z1, PALLET, warm=False, time_limit=1e-6)  # one iteration
    assert not failed.ok and failed.status == "iteration_limit" and failed.iterations == 1
    nxt = planner.plan(_state(res, params, 0.3), PALLET)
    assert nxt.ok and nxt.warm, nxt.reason
