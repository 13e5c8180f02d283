"""Keep-out constraints of the docking OCP (docking/keepout.py): the discs cover the truck,
the rows' derivatives are exact and the same in both solvers, a plan keeps obstacle points
out of its footprint, and bad obstacle input is refused."""

from __future__ import annotations

import numpy as np
import pytest

from docking.keepout import FootprintDiscs, clearance, select_slots, slot_values
from docking.ocp import DockingInputError, DockingOcp, OcpSettings, PlanStatus, SolveOptions
from models.frames import Pose2

PALLET = Pose2(9.0, 0.3, 0.0)  # 9 m ahead: the drum is passed well before the engagement pose


def _drum(x: float, y: float, r: float = 0.29, n: int = 40) -> np.ndarray:
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[x + r * np.cos(th), y + r * np.sin(th)]


def test_discs_cover_the_body_and_forks_grown_by_the_margin(spec):
    """Every point of the body's and the forks' bounding rectangles, grown by the margin (half
    of it for the forks, as the closed loop's check), lies inside a keep-out disc."""
    d = FootprintDiscs.from_spec(spec)
    margin = 0.06
    rho = d.rho(margin, 0.0)
    rng = np.random.default_rng(3)
    parts = [(np.asarray(spec.body_outline), margin)] + [
        (np.concatenate([np.asarray(f) for f in spec.fork_polygons()]), 0.5 * margin)]
    for k, (poly, m) in enumerate(parts):
        lo, hi = poly.min(axis=0) - m, poly.max(axis=0) + m
        pts = rng.uniform(lo, hi, size=(4000, 2))
        dist = np.hypot(pts[:, None, 0] - d.offset[None, :], pts[:, None, 1])
        inside = dist <= rho[None, :] + 1e-12
        assert inside[:, d.part == k].any(axis=1).all(), k
    # and the discs are not much wider than the rectangles they cover
    assert np.all(d.radius <= np.where(d.part == 0, 0.53, 0.24) + 0.04 + 1e-9)


def test_slot_derivatives_match_finite_differences():
    rng = np.random.default_rng(0)
    pose = rng.normal(0.0, 1.0, (5, 3))
    params = np.c_[rng.uniform(-0.3, 2.9, 5), rng.normal(0, 1, (5, 2)), rng.uniform(0.3, 0.8, 5)]
    g, grad, H = slot_values(pose, params)
    eps = 1e-6
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = eps
        gp, grp, _ = slot_values(pose + dp, params)
        gm, grm, _ = slot_values(pose - dp, params)
        assert np.allclose((gp - gm) / (2 * eps), grad[:, i], atol=1e-7)
        assert np.allclose((grp - grm) / (2 * eps), H[:, :, i], atol=1e-6)
    # g is about the clearance near the boundary: a point at rho + 1 cm from the disc centre
    c = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    cen = np.c_[pose[:, 0] + params[:, 0] * c[0], pose[:, 1] + params[:, 0] * c[1]]
    at = np.c_[params[:, 0], cen + np.c_[params[:, 3] + 0.01, np.zeros(5)], params[:, 3]]
    assert np.allclose(slot_values(pose, at)[0], 0.01, atol=2e-4)


def test_nlp_keepout_rows_exact_and_equal_in_the_casadi_peer(spec):
    """The NLP's Jacobian and Lagrangian Hessian of the keep-out rows against central
    differences, and g of CasADi's problem (the IPOPT peer) equal to the NLP's."""
    import casadi as ca

    from docking.casadi_ipopt import casadi_functions

    ocp = DockingOcp(spec, OcpSettings(knots=8, keepout_slots=2))
    rng = np.random.default_rng(1)
    ocp.obstacles = rng.uniform(0.0, 4.0, (30, 2))
    x = rng.normal(0.0, 0.5, ocp.prog.num_vars())
    x[ocp._tidx] = 0.5
    ocp._select_keepout(x)
    nlp = ocp.nlp
    assert ocp.keepout_active.any() and nlp.m_ko == 16
    ko = slice(nlp.m - nlp.m_ko, nlp.m)

    def jac(xx):
        _, v, _ = nlp.constraints(xx, True)
        J = np.zeros((nlp.m, nlp.n))
        np.add.at(J, (nlp.jac_rows, nlp.jac_cols), v)
        return J

    eps = 1e-6
    E = np.eye(nlp.n) * eps
    Jfd = np.stack([(nlp.constraints(x + e)[0] - nlp.constraints(x - e)[0]) / (2 * eps)
                    for e in E], axis=1)
    assert np.allclose(jac(x)[ko], Jfd[ko], atol=1e-7)
    y = np.zeros(nlp.m)
    y[ko] = rng.normal(0.0, 1.0, nlp.m_ko)
    _, _, ev = nlp.constraints(x, True)
    H = np.zeros((nlp.n, nlp.n))
    np.add.at(H, (nlp.hess_rows, nlp.hess_cols), nlp.lagrangian_hessian(ev, y))
    Hfd = np.stack([(jac(x + e).T @ y - jac(x - e).T @ y) / (2 * eps) for e in E], axis=1)
    assert np.allclose(H, Hfd, atol=1e-5)
    xs, p, _, gs = casadi_functions(nlp)
    cost = nlp.cost()
    gc = np.array(ca.Function("g", [xs, p], [gs])(
        x, np.r_[cost.q_vals, cost.c, nlp.keepout_params().ravel()])).ravel()
    assert np.allclose(gc, nlp.constraints(x)[0], atol=1e-12)


def test_select_slots_take_the_nearest_pairs_within_range(spec):
    d = FootprintDiscs.from_spec(spec)
    rho = d.rho(0.06, 0.0)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    pts = np.array([[1.0, 0.8], [1.0, -3.0], [20.0, 0.0]])
    params, active = select_slots(pts, poses, d, rho, 2)
    assert active.shape == (2, 2) and params.shape == (2, 2, 4)
    # the near point is taken (by the disc nearest to it, then by the next disc); the far
    # ones are out of range
    assert active.all()
    assert np.allclose(params[:, :, 1:3], [1.0, 0.8])
    assert params[0, 0, 0] != params[0, 1, 0]
    assert not select_slots(pts[1:], poses, d, rho, 2)[1].any()
    g = slot_values(poses[0], params[0, 0])[0]
    assert g == pytest.approx(clearance(pts, poses[:1], d, rho)[0], abs=0.05)


@pytest.mark.parametrize("method", ["ipopt_exact", "ipm"])
def test_a_plan_keeps_a_drum_beside_the_path_out_of_its_footprint(spec, method):
    """A drum 0.8 m right of the straight line: the plan without obstacles passes it inside
    the keep-out radius; with the drum's points each solver's cold plan is clear of them, and
    its warm re-plan from 0.3 s along it stays clear."""
    ocp = DockingOcp(spec, OcpSettings(knots=30, keepout_slots=3, cold_method=method))
    drum = _drum(3.0, -0.8)
    opts = SolveOptions(fallback=False, alternate=False)
    free = ocp.solve([0, 0, 0, 0], PALLET, warm_start=False, options=opts)
    assert free.success
    ocp.obstacles = drum
    assert ocp.plan_clearance(free) < -0.05  # (the case is not trivially clear)
    plan = ocp.solve([0, 0, 0, 0], PALLET, warm_start=False, options=opts, obstacles=drum)
    assert plan.success, plan.reason
    assert ocp.plan_clearance(plan) >= -1e-3
    assert ocp.keepout_active.any()
    z = plan.states_at(np.array([0.3]), ocp.params)[0]
    nxt = ocp.solve(z, PALLET, warm_start=True, obstacles=drum,
                    options=SolveOptions(method=method, fallback=False, warm_fallback=False))
    assert nxt.success and ocp.plan_clearance(nxt) >= -1e-3, nxt.reason


def test_an_obstacle_on_the_engagement_pose_is_blocked_not_a_plan(spec):
    """Points around the engagement pose itself (no path can avoid them): the solve ends
    without a plan (BLOCKED or a solver failure), never SUCCESS."""
    ocp = DockingOcp(spec, OcpSettings(knots=20, keepout_slots=3))
    free = ocp.solve([0, 0, 0, 0], PALLET, warm_start=False,
                     options=SolveOptions(fallback=False))
    end = free.z[-1, :2]
    plan = ocp.solve([0, 0, 0, 0], PALLET, warm_start=False, obstacles=_drum(*end, r=0.3),
                     options=SolveOptions(fallback=False))
    assert not plan.success and plan.status is not PlanStatus.SUCCESS


def test_obstacles_are_checked(spec):
    plain = DockingOcp(spec, OcpSettings(knots=10))
    with pytest.raises(DockingInputError, match="keep-out slots"):
        plain.solve([0, 0, 0, 0], PALLET, obstacles=_drum(3.0, 0.0))
    ocp = DockingOcp(spec, OcpSettings(knots=10, keepout_slots=1))
    for bad in (np.zeros((3, 3)), np.array([[1.0, np.nan]])):
        with pytest.raises(DockingInputError, match="obstacles must be finite points"):
            ocp.solve([0, 0, 0, 0], PALLET, obstacles=bad)
    with pytest.raises(DockingInputError, match="keepout_slots"):
        DockingOcp(spec, OcpSettings(knots=10, keepout_slots=-1))


def _drum_scene(spec, drum_xy=(2.5, -0.85)):
    from sim.closed_loop.scenario import DockingScenario
    from sim.world import PalletInstance, Scene, box, cylinder

    X_WP = Pose2(spec.forks.tip_x + 4.5, 0.0, 0.0)
    scene = Scene("keepout-drum", [PalletInstance("epal-800", X_WP)],
                  [cylinder("drum", *drum_xy, 0.29, 0.88, label="drum beside the path"),
                   box("wall", X_WP.x + 3.0, 0.0, 0.0, 0.2, 12.0, 2.5, label="back wall")],
                  X_WL=Pose2(), seed=0, tags=["docking"])
    return DockingScenario(scene, Pose2(0.0, 0.0, 0.0), X_WP, 0.0, 0,
                           "a drum beside the straight path", prior_sd=(0.1, np.radians(3.0)))


def test_insertion_blocked_is_the_worlds_verdict(spec):
    """The judge's truth of whether a docking exists: clear with the drum beside the path;
    blocked with the drum on the pocket axis between the engagement and the docked pose."""
    from sim.closed_loop.config import ControllerConfig
    from sim.closed_loop.scenario import insertion_blocked

    cfg = ControllerConfig()
    args = (spec, cfg.standoff, cfg.heel_gap, cfg.obstacle_margin)
    assert insertion_blocked(_drum_scene(spec), *args) == ""
    x_face = spec.forks.tip_x + 4.5
    blocked = insertion_blocked(_drum_scene(spec, (x_face - 2.5, 0.7)), *args)
    assert "drum beside the path" in blocked and "body" in blocked


@pytest.mark.slow
def test_closed_loop_plans_around_a_drum_it_would_otherwise_refuse(spec):
    """A drum 0.85 m beside the straight path, in the straight plan's swept footprint: with
    keep-out slots the run plans around it and docks with no contact; without them it
    refuses (obstacle_in_path)."""
    from sim.closed_loop.config import ControllerConfig, RunConfig
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop

    out = {}
    for k in (3, 0):
        res = run_closed_loop(build_closed_loop(_drum_scene(spec), ControllerConfig(
            keepout_slots=k), RunConfig(seed=0, param_error=0.0)), timeout=40.0)
        out[k] = (res.summary(), res.controller.events)
    s, events = out[3]
    assert s["verdict"] == "DOCKED" and s["contact"] is None, s["line"]
    assert any("planned around the laser's returns" in e for _, e in events)
    s0, _ = out[0]
    assert s0["verdict"] == "REFUSED" and s0["refusal"] == "obstacle_in_path", s0["line"]
