"""Closed-loop docking (sim/closed_loop): each system on its own, then the whole diagram."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from docking.dynamics import DELTA, NX, PSI, R, U, V, X, Y
from models.errors import OutputExistsError, RlpfDockError
from models.frames import Pose2
from models.polygons import convex_polygons_intersect as convex_intersect
from models.scanner import load_scanner
from sim.closed_loop.config import (
    ClosedLoopConfigError,
    ControllerConfig,
    FilterConfig,
    OdometryConfig,
    RunConfig,
    load_controller_config,
    save_controller_config,
)
from sim.closed_loop.controller import DockingController, insertion_gains
from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
from sim.closed_loop.laser import LaserSystem, default_X_VL
from sim.closed_loop.odometry import OdometrySystem
from sim.closed_loop.outcome import evaluate, first_contact
from sim.closed_loop.perception import to_odometry_frame
from sim.closed_loop.planner import DockingPlanner, PlanResult
from sim.closed_loop.pose_filter import PalletEstimate, PalletPoseFilter
from sim.closed_loop.scenario import random_docking_scenario


def _state(x=0.0, y=0.0, psi=0.0, u=0.0) -> np.ndarray:
    z = np.zeros(NX)
    z[X], z[Y], z[PSI], z[U] = x, y, psi, u
    return z


# ---------------------------------------------------------------------------------- laser
def test_laser_ports_rate_and_pose(spec):
    sc = random_docking_scenario(1, spec, distance=(2.0, 2.0), lateral=0.0, yaw_deg=0.0)
    scanner = load_scanner("s300")
    X_VL = default_X_VL(spec)
    b = DiagramBuilder()
    laser = b.AddSystem(LaserSystem(sc.scene, scanner, X_VL, seed=0, noise=False))
    src = b.AddSystem(ConstantVectorSource(_state()))
    odo = b.AddSystem(ConstantVectorSource(np.array([0.1, 0.2, 0.3])))
    b.Connect(src.get_output_port(), laser.GetInputPort("plant_state"))
    b.Connect(odo.get_output_port(), laser.GetInputPort("X_OV"))
    d = b.Build()
    assert [laser.get_input_port(i).get_name() for i in range(2)] == ["plant_state", "X_OV"]
    assert laser.get_output_port(0).get_name() == "scan"
    sim = Simulator(d)
    sim.AdvanceTo(0.25)
    # 12.5 Hz: scans at 0, 0.08, 0.16, 0.24 s
    assert laser.count == 4
    scan = laser.GetOutputPort("scan").Eval(laser.GetMyContextFromRoot(sim.get_context()))
    assert scan.stamp == pytest.approx(0.24)
    assert scan.num_beams == scanner.num_beams
    np.testing.assert_allclose(scan.meta["X_OV"], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(scan.meta["X_WL"], X_VL.to_array())
    # the beam straight ahead hits the pallet face: tips 2 m from it, laser 1.19 m behind tips
    mid = int(np.argmin(np.abs(scanner.angles())))
    face = spec.forks.tip_x + 2.0 - X_VL.x
    assert scan.ranges[mid] == pytest.approx(face, abs=0.08)


# ---------------------------------------------------------------------------------- odometry
def _run_odometry(params, cfg, u: float, t: float):
    """OdometrySystem fed a constant plant state at speed u (m/s), simulated to just before t
    (s); returns the system and its context."""
    b = DiagramBuilder()
    odo = b.AddSystem(OdometrySystem(params, cfg, np.zeros(3)))
    src = b.AddSystem(ConstantVectorSource(_state(u=u)))
    b.Connect(src.get_output_port(), odo.GetInputPort("plant_state"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(t - 1e-9)
    return odo, odo.GetMyContextFromRoot(sim.get_context())


def test_odometry_rate_and_drift(params):
    cfg = OdometryConfig(speed_scale_error=0.02, yaw_rate_bias=0.0, speed_noise=0.0,
                         yaw_rate_noise=0.0, steer_noise=0.0)
    odo, ctx = _run_odometry(params, cfg, u=1.0, t=1.0)  # 100 updates at 0, 0.01, ..., 0.99
    pose = odo.GetOutputPort("X_OV").Eval(ctx)
    assert pose[0] == pytest.approx(1.02, abs=1e-9)  # 100 steps of 0.01 s at 1.02 m/s
    est = odo.GetOutputPort("estimated_state").Eval(ctx)
    assert est.shape == (NX,) and est[U] == pytest.approx(1.02)

    cfg = OdometryConfig(speed_scale_error=0.0, yaw_rate_bias=0.01, speed_noise=0.0,
                         yaw_rate_noise=0.0, steer_noise=0.0)
    odo, ctx = _run_odometry(params, cfg, u=0.5, t=2.0)
    pose = odo.GetOutputPort("X_OV").Eval(ctx)
    assert pose[2] == pytest.approx(0.02, abs=1e-9)  # gyro bias integrates to a yaw drift


# ---------------------------------------------------------------------------------- perception
def test_detection_into_odometry_frame():
    X_OV = Pose2(1.0, 2.0, np.pi / 2)
    X_VL = Pose2(1.7, 0.0, 0.0)
    X_LP = Pose2(3.0, 0.5, 0.1)
    cov = np.diag([1e-4, 4e-4, 1e-5])
    X_OP, cov_O = to_odometry_frame(X_OV, X_VL, X_LP, cov)
    expect = X_OV @ X_VL @ X_LP
    np.testing.assert_allclose(X_OP.to_array(), expect.to_array())
    # rotated by 90 deg: x and y variances swap
    np.testing.assert_allclose(np.diag(cov_O), [4e-4, 1e-4, 1e-5], atol=1e-12)


# ---------------------------------------------------------------------------------- filter
def test_filter_fuses_and_gates_outliers():
    cfg = FilterConfig()
    true = np.array([5.0, 0.3, 0.2])
    f = PalletPoseFilter(Pose2(5.3, 0.1, 0.3), cfg)
    rng = np.random.default_rng(0)
    R = np.diag([0.005 ** 2, 0.005 ** 2, 0.003 ** 2])
    for k in range(20):
        z = true + rng.normal(0, [0.005, 0.005, 0.003])
        assert f.update(z, R, 0.1 * k)
    assert np.allclose(f.est.mean, true, atol=[0.006, 0.006, 0.004])
    assert f.est.sd()[0] < 0.01 and f.est.sd_lateral() < 0.01
    # a detection 0.5 m off (another pallet, a disturber) is gated out and counted
    before = f.est.mean.copy()
    assert not f.update(true + np.array([0.0, 0.5, 0.0]), R, 3.0)
    assert f.est.n_rejected == 1
    np.testing.assert_array_equal(f.est.mean, before)
    # drift grows the uncertainty with distance travelled
    sd0 = f.est.sd()[0]
    f.predict(10.0)
    assert f.est.sd()[0] > sd0
    # the track re-starts after reinit_after consistent rejections, but only on detections
    # inside the target's prior gate (never on a neighbour seen better)
    cfg = FilterConfig(prior_sd_xy=0.3, prior_sd_yaw=0.1, reinit_after=3)
    f2 = PalletPoseFilter(Pose2(*true), cfg)
    f2.est.mean, f2.est.cov = true + np.array([0.5, 0.0, 0.0]), np.eye(3) * 1e-6  # wrong lock
    neighbour = true + np.array([0.0, 1.5, 0.0])  # 5 prior sigmas away
    for k in range(5):
        assert not f2.update(neighbour, R, float(k))
    assert f2.est.reinits == 0
    near_prior = true + np.array([0.05, 0.0, 0.0])
    for k in range(3):
        f2.update(near_prior, R, 5.0 + k)
    assert f2.est.reinits == 1
    np.testing.assert_allclose(f2.est.mean, near_prior)


def test_filter_association_refuses_ambiguous_scans():
    """Of a scan's detections the nearest to the track is fused only when the next one in
    the gate is ambiguity_ratio times farther; else nothing is fused and it is counted."""
    true = np.array([3.0, 0.2, 0.1])
    R = np.diag([0.005 ** 2, 0.005 ** 2, 0.003 ** 2])
    f = PalletPoseFilter(Pose2(*true), FilterConfig(prior_sd_xy=0.3, prior_sd_yaw=0.1))
    target, neighbour = true + np.array([0.05, 0.02, 0.0]), true + np.array([0.0, 1.0, 0.0])
    f.step([(neighbour, R, 1.0), (target, R, 1.0)], 0.1)  # neighbour 3.3 sigma: clear
    assert f.est.n_used == 1 and f.est.ambiguous_in_row == 0
    np.testing.assert_allclose(f.est.mean[:2], target[:2], atol=0.01)
    g = PalletPoseFilter(Pose2(*true), FilterConfig(prior_sd_xy=0.6, prior_sd_yaw=0.2))
    twin = true + np.array([0.0, -0.3, 0.0])  # both within half a sigma of the prior
    for k in range(3):
        g.step([(true, R, 1.0), (twin, R, 1.0)], 0.1 * k)
    assert g.est.n_used == 0 and g.est.ambiguous_in_row == 3 and g.est.n_ambiguous == 3
    np.testing.assert_allclose(g.est.mean, true)  # the prior, untouched


def test_filter_never_starts_on_a_neighbour_seen_while_the_target_is_not():
    """Bench row2 seed 86: while the truck drives and only the neighbour (1.04 m beside the
    named target, prior sd 0.1 m) is seen, the track's covariance grows with the unobserved
    drift rate until the neighbour is inside its gate; the first detection fused must lie in
    the target's prior gate too (as a re-start's), so the neighbour is not taken, and the
    target, once seen, is."""
    X_WT = Pose2(8.3, -0.26, 0.02)
    R = np.diag([0.012 ** 2, 0.012 ** 2, np.radians(0.5) ** 2])
    f = PalletPoseFilter(X_WT, FilterConfig(), prior_sd=(0.1, np.radians(3.0)))
    neighbour = X_WT.to_array() + np.array([0.03, -1.04, 0.02])
    opened = None
    for k in range(1, 300):  # up to 24 s at 0.25 m/s toward the pallets
        t = 0.08 * k
        f.predict(0.02, 0.08, np.array([0.02 * k, 0.0]))
        f.step([(neighbour, R, 1.0)], t)
        if opened is None and f.mahalanobis2(neighbour, R) < FilterConfig().gate_chi2:
            opened = t  # the track's own gate now holds the neighbour
    assert opened is not None
    assert f.est.n_used == 0 and abs(f.est.mean[1] - X_WT.y) < 0.05  # not taken
    target = X_WT.to_array() + np.array([0.02, 0.03, 0.0])
    f.step([(neighbour, R, 1.0), (target, R, 1.0)], 10.0)
    assert f.est.n_used == 1 and abs(f.est.mean[1] - target[1]) < 0.02


def test_filter_fuses_nothing_the_targets_prior_gate_excludes():
    """The second-pallet fault (campaign seeds 10 and 15): a loose prior let a pallet 1.1 m
    beside the target start the track (an uncertain first detection, inside the prior's
    gate); its later, precise detections lie outside that gate and were fused all the same,
    since the track's own gate holds them. A detection the target's prior gate excludes is
    never fused."""
    X_WT = Pose2(8.4, 0.3, -0.4)
    f = PalletPoseFilter(X_WT, FilterConfig(), prior_sd=(0.3, np.radians(10.0)))
    z = X_WT.to_array() + np.array([0.0, 1.25, 0.0])
    loose = np.diag([0.12 ** 2, 0.12 ** 2, np.radians(1.0) ** 2])
    sharp = np.diag([0.01 ** 2, 0.01 ** 2, np.radians(0.5) ** 2])
    gate = FilterConfig().gate_chi2
    assert f.prior_d2(z, loose) < gate < f.prior_d2(z, sharp)
    assert f.update(z, loose, 0.1) and f.est.n_used == 1
    assert f.mahalanobis2(z, sharp) < gate  # the track's own gate would take it
    for k in range(2, 12):
        assert not f.update(z, sharp, 0.1 * k)
    assert f.est.n_used == 1


def test_a_pallet_the_prior_prefers_to_the_track_makes_every_scan_ambiguous():
    """The second-pallet fault (campaign seed 125): a pallet 1.2 m beside the target, inside
    the loose prior's gate (d^2 11.7), started the track while the target was not seen; the
    target, then seen at prior d^2 3 in scan after scan, was gated out by the track, and the
    forks went into the neighbour. A detection the track does not take that fits the prior
    by identity_margin better than the track does is a pallet more likely the target: from
    its second scan on every scan is ambiguous (the controller stops, then refuses), and the
    track is not switched. A neighbour that fits the prior worse than the track changes
    nothing."""
    X_WT = Pose2(7.8, 0.76, 0.05)
    sd = (0.3, np.radians(10.0))
    R = np.diag([0.01 ** 2, 0.01 ** 2, np.radians(0.5) ** 2])
    target = X_WT.to_array() + np.array([0.0, 0.05, 0.0])
    neighbour = X_WT.to_array() + np.array([0.06, -1.0, 0.01])
    f = PalletPoseFilter(X_WT, FilterConfig(), prior_sd=sd)
    assert f.prior_d2(neighbour, R) < FilterConfig().gate_chi2
    for k in range(5):  # only the neighbour is seen: it starts the track
        f.step([(neighbour, R, 1.0)], 0.1 * k)
    assert f.est.n_used == 5 and f.est.ambiguous_in_row == 0
    assert f.prior_d2(target, R) + FilterConfig().identity_margin < f._track_prior_d2()
    f.step([(target, R, 1.0)], 0.6)  # first sight of the target (gated out by the track)
    assert f.est.ambiguous_in_row == 0 and f.prior_rivals == 1
    f.step([(neighbour, R, 1.0), (target, R, 1.0)], 0.7)
    assert f.est.ambiguous_in_row == 1 and f.est.n_used == 5
    f.step([(neighbour, R, 1.0)], 0.8)  # it stays ambiguous: the identity is in doubt
    assert f.est.ambiguous_in_row == 2 and f.est.n_used == 5
    assert abs(f.est.mean[1] - neighbour[1]) < 0.01  # not switched to the target
    g = PalletPoseFilter(X_WT, FilterConfig(), prior_sd=sd)
    for k in range(5):  # the track on the target, the neighbour seen beside it
        g.step([(target, R, 1.0), (neighbour, R, 1.0)], 0.1 * k)
    assert g.est.n_used == 5 and g.est.n_ambiguous == 0 and g.prior_rivals == 0
    h = PalletPoseFilter(X_WT, FilterConfig(identity_margin=0.0), prior_sd=sd)
    for k in range(5):
        h.step([(neighbour, R, 1.0)], 0.1 * k)
    for k in range(5, 8):  # the rule switched off: the target is only gated out
        h.step([(target, R, 1.0)], 0.1 * k)
    assert h.est.ambiguous_in_row == 0 and h.est.n_rejected == 3


def test_a_confirmed_track_takes_camera_band_candidates_inside_its_gate():
    """Bench row2 seed 111: within 1.2 m of the face the as-built target was only a candidate
    of the camera band (PCP 86-89 %) and the track coasted until it was too uncertain to
    enter. After track_confirm fused detections the track takes such a candidate inside its
    gate (and the prior's) when no accepted detection is there; never before, never one
    outside the gate (not even as a rejection), never with an accepted one in the gate."""
    true = np.array([4.0, 0.1, 0.05])
    R = np.diag([0.004 ** 2, 0.004 ** 2, np.radians(0.3) ** 2])
    cfg = FilterConfig()
    f = PalletPoseFilter(Pose2(*true), cfg, prior_sd=(0.1, np.radians(3.0)))
    near = (true + np.array([0.002, -0.001, 0.001]), R, 0.87)
    f.step([], 0.0, unconfirmed=[near])  # a fresh track: not taken
    assert f.est.n_used == 0
    for k in range(cfg.track_confirm):
        f.step([(true, R, 1.0)], 0.1 * (k + 1))
    assert f.est.n_used == cfg.track_confirm
    f.predict(0.5, 1.5, np.array([2.0, 0.0]))  # coasting: the sd grows
    sd0 = f.est.sd_lateral()
    f.step([], 2.0, unconfirmed=[near])
    assert f.est.n_used == cfg.track_confirm + 1 and f.est.n_track_confirmed == 1
    assert f.est.sd_lateral() < sd0
    far = (true + np.array([0.0, 0.3, 0.0]), R, 0.88)  # a block off: outside the gate
    rejected = f.est.n_rejected
    f.step([], 2.1, unconfirmed=[far])
    assert f.est.n_used == cfg.track_confirm + 1 and f.est.n_rejected == rejected
    f.step([(true, R, 1.0)], 2.2, unconfirmed=[far, near])  # an accepted one in the gate
    assert f.est.n_track_confirmed == 1 and f.est.n_used == cfg.track_confirm + 2
    off = PalletPoseFilter(Pose2(*true), FilterConfig(track_confirm=0), prior_sd=(0.1, 0.05))
    for k in range(12):
        off.step([(true, R, 1.0)], 0.1 * k)
    off.step([], 2.0, unconfirmed=[near])
    assert off.est.n_used == 12 and off.est.n_track_confirmed == 0


def test_filter_follows_the_odometry_yaw_drift():
    """With a gyro bias the pallet turns about the truck in O; the filter's drift-rate state
    finds the rate and its yaw estimate does not lag behind the drift (as it does without)."""
    b, u, dt = 0.002, 0.3, 0.08  # rad/s gyro bias, m/s, s between scans
    X_WP = Pose2(6.0, 0.0, 0.0)
    R = np.diag([0.002 ** 2, 0.002 ** 2, np.radians(0.15) ** 2])
    lag = {}
    for sd in (0.005, 0.0):
        e = []
        for seed in range(10):
            f = PalletPoseFilter(X_WP, FilterConfig(drift_rate_sd=sd))
            rng = np.random.default_rng(seed)
            p_est, last = np.zeros(2), np.zeros(2)
            for k in range(1, 200):  # 16 s straight ahead
                t = k * dt
                p_est = p_est + u * dt * np.array([np.cos(b * t), np.sin(b * t)])
                X_OV = Pose2(p_est[0], p_est[1], b * t)
                X_OP_true = X_OV @ Pose2(u * t, 0.0, 0.0).inverse() @ X_WP
                f.predict(float(np.hypot(*(p_est - last))), dt, p_est)
                last = p_est
                f.update(X_OP_true.to_array() + rng.normal(0.0, np.sqrt(np.diag(R))), R, t)
                if t > 11.0:
                    e.append(f.est.mean[2] - X_OP_true.yaw)
            if sd > 0:
                assert f.rate == pytest.approx(b, abs=3e-4)
        lag[sd] = float(np.mean(e))
    assert abs(lag[0.0]) > 4e-4  # rad: a random-walk model lags ~0.035 deg behind
    assert abs(lag[0.005]) < 0.3 * abs(lag[0.0]), lag


# ---------------------------------------------------------------------------------- controller
class FlakyPlanner(DockingPlanner):
    """A real planner that fails, or reports a slow solve, on demand (to test the
    fallbacks)."""

    fail = False
    solve_time = None  # s: the wall and CPU time each solve reports (slow, fast machine)

    def plan(self, z0, X_OP, warm=True, time_limit=None):
        self.calls = getattr(self, "calls", 0) + 1
        if self.fail:
            return PlanResult(False, "solver_failed", "injected failure", 1e-4)
        if self.solve_time is not None:  # the solve runs to convergence, whatever this
            time_limit = 10.0  # machine's speed; it reports the injected time
        res = super().plan(z0, X_OP, warm, time_limit)
        if self.solve_time is not None:
            res.solve_time = res.cpu_time = res.model_time = self.solve_time
        return res


def _controller_ctx(spec, params, planner, cfg):
    ctl = DockingController(spec, params, cfg, planner)
    ctx = ctl.CreateDefaultContext()
    est = PalletEstimate(np.array([spec.forks.tip_x + 3.0, 0.2, 0.1]), np.eye(3) * 1e-6,
                         stamp=0.0)
    ctl.GetInputPort("pallet_estimate").FixValue(ctx, est)
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state())
    return ctl, ctx


def _started(spec, params, planner, cfg):
    """The controller with ``planner`` simulated through its first (cold) plan at t = 0."""
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.01)
    return ctl, ctx, sim, _status(ctl, ctx)


def _planned_controller(spec, params, cfg):
    """A controller on a fresh context with its first plan made (a planner that takes 50 ms):
    (controller, context, its status)."""
    planner = FlakyPlanner(spec, params, cfg)
    planner.solve_time = 0.05
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    Simulator(ctl, ctx).AdvanceTo(0.01)
    return ctl, ctx, _status(ctl, ctx)


def _status(ctl, ctx):
    return ctl.GetOutputPort("status").Eval(ctx)


def _set_status(ctl, ctx, **kw):
    from dataclasses import replace

    st = replace(_status(ctl, ctx), **kw)
    ctx.get_mutable_abstract_state(0).set_value(st)


def test_controller_ports_rate_and_fallback(spec, params):
    cfg = ControllerConfig(max_failures=3)
    planner = FlakyPlanner(spec, params, cfg)
    planner.solve_time = 0.05  # within the budget, whatever the machine's load
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    assert ctl.GetOutputPort("command").size() == 2
    assert ctl.GetOutputPort("setpoints").size() == 5
    assert ctl.dt == pytest.approx(0.02) and ctl.replan_period == pytest.approx(0.1)
    sim = Simulator(ctl, ctx)  # the controller alone, its inputs fixed
    sim.AdvanceTo(0.01)  # tick at t = 0: the first (cold) plan
    st = _status(ctl, ctx)
    assert st.tick == 1 and st.phase == "approach" and st.plan_id == 1
    # a cold plan from rest starts once it is solved (its wall time): held until then
    t0 = float(np.ceil(st.t_set / 0.1 + 1e-9) * 0.1) + 0.1  # the second re-plan tick after
    sim.AdvanceTo(t0 - 0.01)
    assert ctl.GetOutputPort("command").Eval(ctx)[1] > 0  # drives off
    n, pid = len(_status(ctl, ctx).results), _status(ctl, ctx).plan_id
    planner.fail = True
    sim.AdvanceTo(t0 + 0.01)  # the re-plan fails: the last plan is kept, driven slower
    st = _status(ctl, ctx)
    assert len(st.results) == n + 1 and st.failures == 1 and st.plan_id == pid
    assert st.traj is not None and st.phase == "approach"
    assert st.lam == pytest.approx(cfg.slow_factor)
    sim.AdvanceTo(t0 + 0.21)  # two more failures: the plan still fits the estimate and the
    st = _status(ctl, ctx)  # truck is on its path: driven on, slowed
    assert st.failures == 3 and st.phase == "approach" and st.plan_id == pid
    assert st.lam == pytest.approx(cfg.slow_factor)
    # the pallet estimate moves 10 cm (a fresh detection): the old plan is no longer valid
    est = PalletEstimate(np.array([spec.forks.tip_x + 3.0, 0.3, 0.1]), np.eye(3) * 1e-6,
                         stamp=t0 + 0.2)
    ctl.GetInputPort("pallet_estimate").FixValue(ctx, est)
    sim.AdvanceTo(t0 + 0.31)
    st = _status(ctl, ctx)
    assert st.failures == 4 and st.phase == "stop" and "no longer valid" in st.events[-1][1]
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(u=0.5))
    sim.AdvanceTo(t0 + 0.33)
    assert ctl.GetOutputPort("command").Eval(ctx)[1] < 0  # brakes
    planner.fail = False
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(u=0.0))
    sim.AdvanceTo(t0 + 0.41)  # stopped, fresh certain estimate: back to approach
    st = _status(ctl, ctx)
    assert st.phase == "approach" and st.traj is None and st.plan_id == pid
    sim.AdvanceTo(t0 + 1.41)  # and a cold plan (retry_interval after the last cold one)
    st = _status(ctl, ctx)
    assert st.plan_id > pid and st.traj is not None
    assert not st.results[n + 4][1]["warm"]  # the first plan after the stop is cold


class TimeLimitedPlanner(FlakyPlanner):
    """Warm re-solves stop at their time limit (the real-time iteration case) on demand."""

    time_limited = False

    def plan(self, z0, X_OP, warm=True, time_limit=None):
        if self.time_limited and warm:
            self.calls = getattr(self, "calls", 0) + 1
            return PlanResult(False, "iteration_limit", "interior point did not converge: "
                              "time limit of 0.090 s reached", 0.09, warm=True, cpu_time=0.09,
                              deterministic=False, time_limited=True)
        return super().plan(z0, X_OP, warm, time_limit)


def test_controller_drives_on_while_a_time_limited_solve_is_resumed(spec, params):
    """A warm re-solve stopped by its time limit is resumed by the next one: the running plan
    is driven on at full speed for up to max_pending periods, then it is a failure (slowed).
    (The realtime budget only: with the deterministic one a re-solve has an iteration cap.)"""
    cfg = ControllerConfig(max_pending=3, budget="realtime")
    planner = TimeLimitedPlanner(spec, params, cfg)
    planner.solve_time = 0.05
    ctl, ctx, sim, st = _started(spec, params, planner, cfg)
    t0 = float(np.ceil(st.t_set / 0.1 + 1e-9) * 0.1) + 0.1
    sim.AdvanceTo(t0 - 0.01)
    pid = _status(ctl, ctx).plan_id
    planner.time_limited = True
    sim.AdvanceTo(t0 + 0.21)  # three time-limited re-solves: pending, not failures
    st = _status(ctl, ctx)
    assert st.pending == 3 and st.failures == 0 and st.plan_id == pid
    assert st.lam == pytest.approx(1.0) and st.phase == "approach"
    sim.AdvanceTo(t0 + 0.31)  # the fourth: a failure, the plan driven on slowed
    st = _status(ctl, ctx)
    assert st.failures == 1 and st.pending == 0 and st.lam == pytest.approx(cfg.slow_factor)
    planner.time_limited = False
    sim.AdvanceTo(t0 + 0.41)  # a converged re-solve: a new plan at full speed
    st = _status(ctl, ctx)
    assert st.plan_id == pid + 1 and st.failures == 0 and st.lam == pytest.approx(1.0)


def test_controller_stops_when_too_uncertain_to_enter(spec, params):
    cfg = ControllerConfig()
    planner = FlakyPlanner(spec, params, cfg)
    planner.fail = True
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    # fork tips 0.1 m before the face, pallet estimate with 5 cm sd
    X_OP = np.array([spec.forks.tip_x + 0.1, 0.0, 0.0])
    ctl.GetInputPort("pallet_estimate").FixValue(
        ctx, PalletEstimate(X_OP, np.diag([0.05 ** 2] * 2 + [0.01 ** 2]), stamp=0.0))
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.01)
    st = _status(ctl, ctx)
    assert st.phase == "stop" and "uncertain" in st.events[-1][1]
    sim.AdvanceTo(2.31)  # still uncertain 2 s later, next to the pallet: backs off
    st = _status(ctl, ctx)
    assert st.phase == "backoff"
    assert ctl.GetOutputPort("setpoints").Eval(ctx)[2] < 0


def test_controller_discards_a_solve_over_budget(spec, params):
    """A re-plan that overruns solve_budget while the truck moves is a failure (with
    max_pending = 0: no background continuation): the last valid plan is kept (slower), the
    late plan is not used, and the solver is busy for its (modelled) time."""
    cfg = ControllerConfig(solve_budget=0.25, max_pending=0)
    planner = FlakyPlanner(spec, params, cfg)
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.01)  # the first (cold) plan from rest: accepted
    st = _status(ctl, ctx)
    assert st.plan_id == 1 and st.traj is not None
    t0 = float(np.ceil(st.t_set / 0.1 + 1e-9) * 0.1)  # the first re-plan tick after it
    est = PalletEstimate(np.array([spec.forks.tip_x + 3.0, 0.2, 0.1]), np.eye(3) * 1e-6,
                         stamp=t0)
    ctl.GetInputPort("pallet_estimate").FixValue(ctx, est)
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(x=0.05, u=0.5))  # now moving
    planner.solve_time = 0.3  # every solve now takes 0.3 s > 0.25 s of wall time
    sim.AdvanceTo(t0 + 0.01)
    st = _status(ctl, ctx)
    assert st.results[-1][1]["status"] == "over_budget" and not st.results[-1][1]["ok"]
    assert st.plan_id == 1 and st.failures == 1 and st.phase == "approach"
    assert st.lam == pytest.approx(cfg.slow_factor)
    assert "budget" in st.events[-1][1]
    assert st.busy_until == pytest.approx(t0 + 0.2)  # 0.3 s: two more periods
    planner.solve_time = 0.05
    sim.AdvanceTo(t0 + 0.11)
    assert len(_status(ctl, ctx).results) == len(st.results)  # busy: no re-plan at t0 + 0.1
    sim.AdvanceTo(t0 + 0.21)
    st = _status(ctl, ctx)
    assert st.plan_id == 2 and st.failures == 0 and st.lam == 1.0


def test_a_late_warm_plan_is_the_next_warm_start(spec, params):
    """Deterministic real-time iteration: a warm re-solve that converges after more than the
    budget (modelled) is not driven -- it started where the truck was -- and is not a failure:
    it is a continuation, the running plan is driven on at full speed and the next re-solve
    (from the state then) starts from it."""
    cfg = ControllerConfig(max_pending=3)
    planner = FlakyPlanner(spec, params, cfg)
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.01)
    t0 = float(np.ceil(_status(ctl, ctx).t_set / 0.1 + 1e-9) * 0.1)
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(x=0.05, u=0.5))
    planner.solve_time = 0.15
    sim.AdvanceTo(t0 + 0.01)
    st = _status(ctl, ctx)
    r = st.results[-1][1]
    assert r["time_limited"] and not r["ok"] and "late" in r["reason"]
    assert st.pending == 1 and st.failures == 0 and st.plan_id == 1
    assert st.lam == pytest.approx(1.0)
    planner.solve_time = 0.05
    sim.AdvanceTo(t0 + 0.11)
    st = _status(ctl, ctx)
    assert st.plan_id == 2 and st.pending == 0 and st.results[-1][1]["warm"]


def test_controller_holds_still_while_a_cold_plan_from_rest_is_solved(spec, params):
    """A cold plan from rest that took longer than the budget is used, but only after the
    solve's wall time: the truck brakes until then, and does not re-plan meanwhile."""
    cfg = ControllerConfig(solve_budget=0.25)
    planner = FlakyPlanner(spec, params, cfg)
    planner.solve_time = 0.5
    ctl, ctx, sim, st = _started(spec, params, planner, cfg)
    assert st.plan_id == 1 and st.t_set >= 0.5
    sim.AdvanceTo(0.41)  # still "solving": held, no new solve
    st = _status(ctl, ctx)
    assert planner.calls == 1 and ctl.GetOutputPort("command").Eval(ctx)[1] <= 0.0
    assert ctl.GetOutputPort("setpoints").Eval(ctx)[2] == 0.0
    sim.AdvanceTo(st.t_set + 0.05)
    assert ctl.GetOutputPort("command").Eval(ctx)[1] > 0  # drives off on the plan


def test_controller_resumes_on_the_prior_when_nothing_was_seen(spec, params):
    """Stopped far from the pallet with no detection yet (the prior only): it straightens the
    wheel, resumes and plans cold from rest instead of waiting forever for a detection."""
    cfg = ControllerConfig()
    planner = FlakyPlanner(spec, params, cfg)
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    est = PalletEstimate(np.array([spec.forks.tip_x + 3.0, 0.2, 0.1]), np.eye(3) * 0.09)
    ctl.GetInputPort("pallet_estimate").FixValue(ctx, est)  # stamp -inf: prior only
    z = _state()
    z[DELTA] = 0.3
    ctl.GetInputPort("estimated_state").FixValue(ctx, z)
    _set_status(ctl, ctx, phase="stop")
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.01)
    assert ctl.GetOutputPort("command").Eval(ctx)[0] < 0  # at rest: straightens the wheel
    assert _status(ctl, ctx).phase == "stop"  # not with the wheel turned
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state())
    sim.AdvanceTo(0.11)
    assert _status(ctl, ctx).phase == "approach"
    sim.AdvanceTo(0.21)
    assert _status(ctl, ctx).traj is not None


def test_cold_plan_from_rest_ignores_the_gyro_bias(spec, params):
    """At rest the odometry estimate still carries the gyro bias and noise in r (and v and
    tire forces derived from it); the cold plan starts from the measured pose and steer angle
    with every rate zero, and is found (before, it was infeasible: failed re-approaches)."""
    from sim.closed_loop.controller import rest_state
    from sim.closed_loop.odometry import estimate_from_odometry

    s = np.zeros(8)
    s[:3] = [0.1, -0.2, 0.05]
    s[3], s[4], s[5] = 0.003, 0.004, 0.02  # u noise, r = bias + noise, steer angle
    z = estimate_from_odometry(s, params)
    assert z[R] != 0.0 and z[V] != 0.0
    zr = rest_state(z)
    np.testing.assert_array_equal(zr[[X, Y, PSI, DELTA]], z[[X, Y, PSI, DELTA]])
    assert not np.any(np.delete(zr, [X, Y, PSI, DELTA]))
    cfg = ControllerConfig()
    planner = FlakyPlanner(spec, params, cfg)
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    ctl.GetInputPort("estimated_state").FixValue(ctx, z)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.01)
    st = _status(ctl, ctx)
    assert st.plan_id == 1 and st.results[0][1]["ok"], st.results


def test_hand_over_to_insert_only_when_the_line_follower_can_align(spec, params):
    """At the plan's end the truck hands over to the insertion only near the pocket axis;
    far off it (the plan was made on an older estimate) it stops and backs off."""
    cfg = ControllerConfig()
    planner = FlakyPlanner(spec, params, cfg)
    planner.solve_time = 0.05
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.01)
    st = _status(ctl, ctx)
    X_OP = Pose2(*st.X_OP)
    for off, phase in ((0.02, "insert"), (0.2, "stop")):
        # at the engagement pose (tips standoff before the face), `off` m to the side
        X_OV = X_OP @ Pose2(-(spec.forks.tip_x + cfg.standoff), off, 0.0)
        _set_status(ctl, ctx, phase="approach", tau0=st.traj.T - 0.5, t_set=0.1, lam=1.0,
                    traj=st.traj)
        ctl.GetInputPort("estimated_state").FixValue(ctx, _state(X_OV.x, X_OV.y, X_OV.yaw,
                                                                 cfg.entry_speed))
        t = ctx.get_time()
        sim.AdvanceTo(t + 0.1)
        st2 = _status(ctl, ctx)
        assert st2.phase == phase, st2.events[-1]
        if phase == "stop":
            assert st2.must_backoff and "too far to insert" in st2.events[-1][1]
    # a failed re-plan 1.5 s before the plan's end, 0.2 m off the axis: not yet a hand-over
    # (nor a back-off): it drives on on the last plan, slowed
    X_OV = X_OP @ Pose2(-(spec.forks.tip_x + cfg.standoff) - 0.5, 0.2, 0.0)
    _set_status(ctl, ctx, phase="approach", tau0=st.traj.T - 1.5, t_set=ctx.get_time(),
                lam=1.0, traj=st.traj, must_backoff=False, failures=0)
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(X_OV.x, X_OV.y, X_OV.yaw,
                                                             cfg.entry_speed))
    planner.fail = True
    sim.AdvanceTo(ctx.get_time() + 0.1)
    st2 = _status(ctl, ctx)
    assert st2.phase == "approach" and st2.failures == 1 and not st2.must_backoff
    assert st2.lam == pytest.approx(cfg.slow_factor)


def test_insertion_gains_place_the_poles_with_the_steer_lag(params):
    """On the linearised rear-steer kinematics with the steer lag, the insertion's steer-rate
    command puts the closed-loop poles at the designed roots at every speed; at u = 0 its
    steer target is the kinematic law tan delta_ref = L (k_lat e + k_head theta)."""
    cfg = ControllerConfig()
    L, tau = params.wheelbase, params.tau_delta
    for u in (0.1, 0.3, 0.9):
        k_e, k_th, k_d, k_v = insertion_gains(cfg, params, u)
        # x = (e, theta, delta, v_delta); v_delta_cmd = k_e e + k_th th - k_d delta - k_v v
        A = np.array([[0.0, u, 0.0, 0.0], [0.0, 0.0, -u / L, 0.0], [0.0, 0.0, 0.0, 1.0],
                      [k_e / tau, k_th / tau, -k_d / tau, -(1.0 + k_v) / tau]])
        want = np.r_[np.roots([1.0, cfg.insert_k_head * u, cfg.insert_k_lat * u * u]),
                     np.roots([1.0, 2.0 * cfg.insert_steer_zeta * cfg.insert_steer_omega,
                               cfg.insert_steer_omega ** 2])]
        got = np.linalg.eigvals(A)
        assert np.sort_complex(np.round(got, 6)) == pytest.approx(
            np.sort_complex(np.round(want, 6)), abs=1e-3)
        assert np.all(got.real < 0)
    k_e, k_th, k_d, _ = insertion_gains(cfg, params, 0.0)
    assert k_e / k_d == pytest.approx(L * cfg.insert_k_lat)
    assert k_th / k_d == pytest.approx(L * cfg.insert_k_head)


def test_insertion_follows_the_plans_last_curve_onto_the_axis(spec, params):
    """Right after the hand-over the line follower's reference is the rest of the plan (its
    steer angle as feedforward, its errors to its own end pose): a truck on the plan has no
    error to correct, also when the estimate moved since the plan (the plan's end is put on
    the current engagement pose); past the plan's end the reference is the axis itself."""
    cfg = ControllerConfig()
    ctl, ctx, st = _planned_controller(spec, params, cfg)
    traj, L = st.traj, params.wheelbase
    zT, _ = traj.reference(traj.T)
    X_OE = Pose2(zT[X], zT[Y], zT[PSI])
    for moved in (Pose2(), Pose2(-0.2, 0.03, np.radians(1.5))):  # the estimate moved
        X_OP = Pose2.from_array(st.X_OP) @ moved
        X_OT = ctl.planner.engagement(X_OP)
        for tau in (traj.T - 0.6, traj.T - 0.3):
            zn, _ = traj.reference(tau)
            X_OV = X_OT @ X_OE.inverse() @ Pose2(zn[X], zn[Y], zn[PSI])  # on the moved plan
            z = zn.copy()
            z[[X, Y, PSI]] = X_OV.to_array()
            e_n, th_n, d_n, _, _ = ctl._plan_end_reference(st, z, X_OP.to_array(), zn[U])
            X_PV = X_OP.inverse() @ X_OV
            assert e_n == pytest.approx((X_PV @ np.array([L, 0.0]))[1], abs=2e-3)
            assert th_n == pytest.approx(X_PV.yaw, abs=2e-3)
            assert d_n == pytest.approx(zn[DELTA], abs=0.02)
        assert abs(th_n) + abs(e_n) > 1e-4  # the plan's last curve, not the axis
    z = zT.copy()
    z[[X, Y, PSI]] = (ctl.planner.engagement(Pose2.from_array(st.X_OP)) @
                      Pose2(0.1, 0.0, 0.0)).to_array()  # 10 cm past the plan's end
    assert ctl._plan_end_reference(st, z, st.X_OP, 0.3) == (0.0, 0.0, 0.0, 0.0, 0.0)
    off = DockingController(spec, params, cfg.replace(insert_feedforward=False),
                            ctl.planner)
    assert off._plan_end_reference(st, zT, st.X_OP, 0.3) == (0.0, 0.0, 0.0, 0.0, 0.0)


def test_backoff_reverses_along_the_pocket_axis_until_reachable(spec, params):
    """The back-off steers onto the estimated pocket axis while reversing (the steered rear
    wheel leads) and ends only when the tips are backoff_tip_distance before the face and
    the engagement pose is reachable; after max_backoffs the controller gives up."""
    cfg = ControllerConfig(max_backoffs=1)
    planner = FlakyPlanner(spec, params, cfg)
    planner.fail = True
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    X_OP = np.array([spec.forks.tip_x + 0.15, 0.0, 0.0])  # tips 15 cm before the face
    ctl.GetInputPort("pallet_estimate").FixValue(
        ctx, PalletEstimate(X_OP, np.diag([0.001 ** 2] * 2 + [0.001 ** 2]), stamp=0.0))
    _set_status(ctl, ctx, phase="stop", must_backoff=True)
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(0.11)
    assert _status(ctl, ctx).phase == "backoff"
    # 5 cm left of the axis (front axle), heading parallel: steer to get back onto it
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(x=-0.5, y=0.05, u=-0.25))
    sim.AdvanceTo(0.13)
    d_left = ctl.GetOutputPort("setpoints").Eval(ctx)[0]
    assert ctl.GetOutputPort("setpoints").Eval(ctx)[2] < 0  # reversing
    # reversing with the rear wheel steered: tan(delta) = L (k_lat e - k_head th) > 0
    assert d_left == pytest.approx(np.arctan(params.wheelbase * cfg.backoff_k_lat * 0.05),
                                   rel=1e-6)
    # front axle on the axis, heading 2 deg to the left: steer the other way
    L, th = params.wheelbase, np.radians(2.0)
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(x=-0.5, y=-L * np.sin(th),
                                                             psi=th, u=-0.25))
    sim.AdvanceTo(0.15)
    assert ctl.GetOutputPort("setpoints").Eval(ctx)[0] < 0
    # 1.3 m back (more than backoff_distance), tips only 1.45 m before the face: go on
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(x=-1.3, u=-0.25))
    sim.AdvanceTo(0.31)
    assert _status(ctl, ctx).phase == "backoff"
    x_far = 0.15 - cfg.backoff_tip_distance - 0.05  # tips 5 cm beyond backoff_tip_distance
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(x=x_far, u=-0.25))
    sim.AdvanceTo(0.41)
    st = _status(ctl, ctx)
    assert st.phase == "stop" and "engagement reachable" in st.events[-1][1]
    # the OCP still fails from there: no second back-off (max_backoffs = 1), it refuses
    ctl.GetInputPort("estimated_state").FixValue(ctx, _state(x=x_far))
    _set_status(ctl, ctx, must_backoff=True)
    sim.AdvanceTo(0.61)
    st = _status(ctl, ctx)
    assert st.gave_up and st.phase == "refused" and "giving up" in st.cause()
    assert st.refusal == "no_safe_approach"
    assert ctl.GetOutputPort("command").Eval(ctx)[1] <= 0.0  # braking, held


def test_a_backoff_stops_before_what_the_laser_saw_behind(spec, params):
    """The back-off is not a plan: its next backoff_lookahead m reversed straight are
    checked against the occupancy at every step (held-out bench seed 2123 reversed into a
    box beside its path); a return there refuses obstacle_in_path, one beside it does not,
    nor one already within the margin of the body that the sweep does not reach."""
    from sim.closed_loop import clearance

    cfg = ControllerConfig()
    planner = FlakyPlanner(spec, params, cfg)
    X_OP = np.array([spec.forks.tip_x + 2.0, 0.0, 0.0])
    outcomes = {}
    # behind: the reversing body reaches it; beside: clear; alongside: within the margin of
    # the body where it stands (it came that close, bench seed 208), not on its way back
    for name, p in (("behind", (-0.45 - 0.4, 0.3)), ("beside", (-0.45 - 0.4, 1.2)),
                    ("alongside", (0.5, 0.53 + 0.03))):
        ctl, ctx = _controller_ctx(spec, params, planner, cfg)
        ctl.GetInputPort("pallet_estimate").FixValue(
            ctx, PalletEstimate(X_OP, np.diag([0.001 ** 2] * 3), stamp=0.0))
        ctl.GetInputPort("estimated_state").FixValue(ctx, _state(u=-0.25))
        cell = np.array([[np.floor(p[0] / clearance.CELL), np.floor(p[1] / clearance.CELL),
                          clearance.MIN_HITS, 0.0, 1.0, p[0], p[1]]])
        _set_status(ctl, ctx, phase="backoff", backoff_from=np.zeros(2), occupancy=cell)
        sim = Simulator(ctl, ctx)
        sim.AdvanceTo(0.11)
        outcomes[name] = _status(ctl, ctx)
        if name == "behind":  # it brakes first and refuses once at rest
            assert outcomes[name].phase == "stop"
            assert ctl.GetOutputPort("command").Eval(ctx)[1] > 0.0  # braking a reversing truck
            ctl.GetInputPort("estimated_state").FixValue(ctx, _state(u=0.0))
            sim.AdvanceTo(0.31)
            outcomes[name] = _status(ctl, ctx)
    st = outcomes["behind"]
    assert st.phase == "refused" and st.refusal == "obstacle_in_path"
    assert "backing off would hit" in st.cause()
    assert outcomes["beside"].phase == "backoff" and outcomes["alongside"].phase == "backoff"


def test_no_backoff_without_time_for_another_try(spec, params):
    """A back-off is not started with less than retry_time_min of the run's timeout left
    (bench seeds 111 and 235 ended 'neither docked nor refused' in a fourth try): the
    controller refuses with the stop's reason instead."""
    cfg = ControllerConfig(timeout=30.0, retry_time_min=20.0)
    planner = FlakyPlanner(spec, params, cfg)
    planner.fail = True
    ctl, ctx = _controller_ctx(spec, params, planner, cfg)
    X_OP = np.array([spec.forks.tip_x + 0.15, 0.0, 0.0])
    ctl.GetInputPort("pallet_estimate").FixValue(
        ctx, PalletEstimate(X_OP, np.diag([0.001 ** 2] * 3), stamp=0.0))
    _set_status(ctl, ctx, phase="stop", must_backoff=True, stop_reason="obstacle_in_path")
    ctx.SetTime(10.5)  # 19.5 s left
    sim = Simulator(ctl, ctx)
    sim.AdvanceTo(10.61)
    st = _status(ctl, ctx)
    assert st.phase == "refused" and st.refusal == "obstacle_in_path" and st.retries == 0
    assert "s left of the 30 s run" in st.cause()
    ok, ok_ctx = _controller_ctx(spec, params, planner, cfg)
    ok.GetInputPort("pallet_estimate").FixValue(
        ok_ctx, PalletEstimate(X_OP, np.diag([0.001 ** 2] * 3), stamp=0.0))
    _set_status(ok, ok_ctx, phase="stop", must_backoff=True, stop_reason="obstacle_in_path")
    ok_ctx.SetTime(9.5)  # 20.5 s left: it backs off
    sim = Simulator(ok, ok_ctx)
    sim.AdvanceTo(9.61)
    assert _status(ok, ok_ctx).phase == "backoff"


# ---------------------------------------------------------------------------------- outcome
def test_polygon_contact():
    a = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert convex_intersect(a, a + 0.5)
    assert not convex_intersect(a, a + np.array([1.01, 0.0]))


def test_outcome_success_and_contact(spec):
    sc = random_docking_scenario(3, spec, distance=(2.0, 2.0), lateral=0.0, yaw_deg=0.0,
                                 clutter=False)
    X_WP = sc.scene.pallets[0].X_WP
    good = X_WP @ Pose2(-spec.forks.heel_x - 0.02, 0.0, 0.0)
    z = _state(good.x, good.y, good.yaw)
    out = evaluate(sc.scene, spec, np.array([0.0, 1.0]), np.stack([_state(), z]))
    assert first_contact(sc.scene, spec, np.array([1.0]), z[None]) is None
    assert out.success, out.reasons
    assert abs(out.lateral_error) < 1e-9 and out.heel_gap == pytest.approx(0.02)
    # 9 cm to the side: a fork blade is in a block
    bad = X_WP @ Pose2(-spec.forks.heel_x - 0.02, 0.09, 0.0)
    zb = _state(bad.x, bad.y, bad.yaw)
    out = evaluate(sc.scene, spec, np.array([0.0, 1.0]), np.stack([_state(), zb]))
    assert not out.success and out.contact["part"].startswith("fork")
    assert "block" in out.contact["object"]


# ---------------------------------------------------------------------------------- config
def test_controller_config_yaml_roundtrip(tmp_path):
    cfg = ControllerConfig(w_time=0.5, knots=24, replan_rate_hz=5.0)
    p = save_controller_config(cfg, tmp_path / "ctrl.yaml")
    assert load_controller_config(p) == cfg
    with pytest.raises(OutputExistsError):
        save_controller_config(cfg, p)  # refuses to overwrite
    (tmp_path / "bad.yaml").write_text("controller: {w_tiem: 1}\n")
    with pytest.raises(ClosedLoopConfigError):
        load_controller_config(tmp_path / "bad.yaml")


# ---------------------------------------------------------------------------------- diagram
@pytest.mark.slow
def test_diagram_docks_a_short_scenario(spec, tmp_path):
    sc = random_docking_scenario(5, spec, distance=(2.5, 2.5), lateral=0.1, yaw_deg=3.0,
                                 prior_pos=0.15, prior_yaw_deg=3.0, clutter=False)
    loop = build_closed_loop(sc, ControllerConfig(), RunConfig(seed=5, param_error=0.1))
    names = {loop.diagram.GetSubsystemByName(n).get_name() for n in
             ("forklift_plant", "laser", "perception", "pallet_filter", "odometry",
              "docking_controller")}
    assert len(names) == 6
    res = run_closed_loop(loop, timeout=45.0)  # room for one back-off and re-approach
    s = res.summary()
    assert res.outcome.success, s
    assert abs(res.outcome.lateral_error) < 0.01
    assert abs(np.degrees(res.outcome.heading_error)) < 0.5
    assert s["replans"] >= 3 and s["detections_used"] >= 10
    assert s["verdict"] == "DOCKED" and s["line"].startswith("DOCKED")
    assert s["plans"]["first"]["ok"] and s["plans"]["moving"] >= 2
    from sim.closed_loop.export import read_run, write_run

    csv_path, meta_path = write_run(res, loop, tmp_path / "steer.csv")
    cols, meta = read_run(csv_path)
    assert {"t", "delta", "v_delta", "u", "plan_id", "delta_meas", "u_meas"} <= set(cols)
    assert meta["outcome"]["verdict"] == "DOCKED" and cols["plan_id"].max() >= 1
    assert cols["plan_id"].dtype.kind == "i" and set(cols["phase"]) <= set(range(6))
    kinds = {c["name"]: c["kind"] for c in meta["columns"]}
    assert kinds["delta"] == "setpoint" and kinds["delta_meas"] == "measured"
    assert kinds["x"] == "estimate" and meta["codes"]["phase"]["4"] == "done"
    assert meta["frames"]["start_X_OV"]["x"] == pytest.approx(sc.X_WV0.x)
    assert "rear-wheel centre" in meta["reference_point"]
    assert "NaN" not in meta_path.read_text() and "machine" not in meta["outcome"]


# ---------------------------------------------------------------------------------- camera
@pytest.mark.slow
def test_camera_ports_and_rate(spec):
    from sim.closed_loop.camera import CameraSystem

    sc = random_docking_scenario(1, spec)
    b = DiagramBuilder()
    cam = b.AddSystem(CameraSystem(sc.scene, "default-640x480", default_X_VL(spec),
                                   rate_hz=10.0))
    src = b.AddSystem(ConstantVectorSource(_state()))
    b.Connect(src.get_output_port(), cam.GetInputPort("plant_state"))
    sim = Simulator(b.Build())
    sim.AdvanceTo(0.15)  # frames at 0 and 0.1 s
    assert cam.count == 2
    img = cam.GetOutputPort("image").Eval(cam.GetMyContextFromRoot(sim.get_context()))
    assert img["image"].ndim == 3 and img["stamp"] == pytest.approx(0.1)


# ---------------------------------------------------------------------------------- bench
def test_bench_docking_seeds_and_quick():
    from sim.bench.docking import N_FULL, trial_line, trial_seeds
    from sim.cli import build_parser
    from sim.cli.bench import parse_seeds

    full = trial_seeds(seed=0)
    assert len(full) == N_FULL == 100
    quick = trial_seeds(quick=True)
    assert len(quick) == 10 and quick == full[:10]  # the quick run is the full run's start
    assert trial_seeds(seed=2, trials=3) == [2000, 2001, 2002]
    assert trial_seeds(seeds=[17, 3]) == [17, 3]
    assert parse_seeds("3, 17,3") == [3, 17]
    args = build_parser("bench").parse_args(["bench", "docking", "--seeds", "3,17"])
    assert args.seeds == "3,17"
    with pytest.raises(RlpfDockError):
        parse_seeds("3,x")
    line = trial_line({"seed": 4, "class": "obstacle", "verdict": "REFUSED",
                       "refusal": "obstacle_in_path", "lat_ins": None, "head_ins": None,
                       "sim_time": 12.0, "wall": 1.0, "replans": 2, "failed": 1,
                       "line": "REFUSED (obstacle_in_path), safe: ..."})
    assert line.startswith("seed 4 (obstacle): REFUSED (obstacle_in_path), not inserted")
    assert "wall" not in line and "1.0" not in line  # no machine time: reproducible


def test_bench_classes_take_turns_and_name_their_target(spec):
    """Trial seed s is of class s mod 5; in the rows the named target is one of 2 or 3 EPALs
    side by side with gaps of 0.3-0.6 m, its prior closer to it than to any neighbour."""
    from sim.closed_loop.scenario import BENCH_CLASSES, bench_class, bench_scenario

    assert [bench_class(s) for s in range(10)] == list(BENCH_CLASSES) * 2
    for seed in range(40):
        sc = bench_scenario(seed, spec)
        cls = bench_class(seed)
        n = {"row2": 2, "row3": 3}.get(cls, 1)
        assert len(sc.scene.pallets) == n and sc.target == 0
        T = sc.scene.pallets[0].X_WP
        d_prior = np.hypot(sc.prior_X_WP.x - T.x, sc.prior_X_WP.y - T.y)
        assert d_prior <= (0.5 if cls == "random" else 0.1)
        ys = np.sort([(T.inverse() @ p.X_WP.translation())[1] for p in sc.scene.pallets])
        assert np.all((np.diff(ys) - 0.8 >= 0.29) & (np.diff(ys) - 0.8 <= 0.61))
        if cls in ("obstacle", "wall"):
            assert any(o.label.startswith(("drum", "box", "post", "side")) for o in
                       sc.scene.obstacles)


def test_random_scenarios_span_the_issue_ranges(spec):
    """Pallet 3-6 m ahead of the fork tips, up to 1.5 m to the side, 20 deg; the prior off by
    up to 0.5 m and 15 deg (the bench's trials, checked over its 100 seeds)."""
    d, y, yaw, dp, dyaw = [], [], [], [], []
    for seed in range(100):
        sc = random_docking_scenario(seed, spec)
        P, Q = sc.scene.pallets[0].X_WP, sc.prior_X_WP
        d.append(P.x - spec.forks.tip_x)
        y.append(P.y)
        yaw.append(np.degrees(P.yaw))
        dp.append(np.hypot(Q.x - P.x, Q.y - P.y))
        dyaw.append(np.degrees(Q.yaw - P.yaw))
    assert 3.0 <= min(d) and max(d) <= 6.0 and max(d) - min(d) > 2.5
    assert max(np.abs(y)) <= 1.5 and max(np.abs(y)) > 1.3
    assert max(np.abs(yaw)) <= 20.0 and max(np.abs(yaw)) > 18.0
    assert max(dp) <= 0.5 and max(dp) > 0.4
    assert max(np.abs(dyaw)) <= 15.0 and max(np.abs(dyaw)) > 13.0


def test_bench_plant_parameters_off_by_up_to_20_percent(params):
    from sim.closed_loop.plant import PERTURBED, perturb_params

    ratios = []
    for seed in range(50):
        p = perturb_params(params, np.random.default_rng([seed, 0x9A7A]), 0.2)
        ratios += [getattr(p, k) / getattr(params, k) for k in PERTURBED]
    assert 0.8 <= min(ratios) < 0.82 and 1.18 < max(ratios) <= 1.2


# ---------------------------------------------------------------------------------- CLI
def test_cli_user_errors_exit_2(tmp_path, capsys):
    from sim.cli import main

    assert main(["simulate", "--no-meshcat", "--html", str(tmp_path / "r.html")]) == 2
    out = tmp_path / "steer.csv"
    out.write_text("x")
    assert main(["simulate", "--no-meshcat", "--export", str(out)]) == 2
    assert main(["export", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["simulate", "--no-meshcat", "--scenario", "nope"]) == 2


# ---------------------------------------------------------------------------------- clearance
def test_clearance_occupancy_and_swept_footprint(spec):
    """Returns seen in MIN_HITS scans are obstacles at their centroid (a mixed pixel in one
    scan is not), the target's own returns are not, cells older than MEMORY are forgotten,
    and a pose whose grown footprint holds an obstacle is found."""
    from rlpf.laserscan import LaserScan
    from sim.closed_loop import clearance

    X_VL = default_X_VL(spec)

    def scan(points_O, t):  # a scan from the origin (X_OV = identity) with these returns
        p_L = X_VL.inverse() @ np.asarray(points_O, dtype=float)
        ang = np.arctan2(p_L[:, 1], p_L[:, 0])
        ranges = np.full(3600, np.inf)
        ranges[np.rint((ang + np.pi) / (np.pi / 1800)).astype(int)] = np.hypot(*p_L.T)
        return LaserScan(-np.pi, np.pi / 1800, 0.05, 30.0, ranges, stamp=t,
                         meta={"valid": True, "X_OV": np.zeros(3)})

    drum, pallet_face = [4.0, 1.0], [5.0, 0.0]
    cells = clearance.empty_occupancy()
    cells = clearance.add_scan(cells, scan([drum, pallet_face, [4.0, -1.0]], 0.0), X_VL)
    for t in (0.04, 0.08):  # the mixed pixel at (4, -1) only in the first scan
        cells = clearance.add_scan(cells, scan([drum, pallet_face], t), X_VL)
    X_OP = Pose2(5.0, 0.0, 0.0)
    pts = clearance.obstacle_points(cells, X_OP, (1.2, 0.8), np.zeros(2), 10.0)
    # at the returns (their centroid; the cell's centre is 3.5 cm from the drum point)
    assert len(pts) == 1 and np.allclose(pts[0], drum, atol=0.005)
    boxes = clearance.footprint_boxes(spec, 0.06)
    side = np.array([[4.0 - 1.0, 1.0 - 0.55, 0.0]])  # body edge 2 cm from the drum
    far = np.array([[4.0 - 1.0, 1.0 - 0.7, 0.0]])
    assert clearance.first_hit(pts, side, boxes)[1] == "body"
    assert clearance.first_hit(pts, far, boxes) is None
    later = clearance.add_scan(cells, scan([pallet_face], clearance.MEMORY + 1.0), X_VL)
    assert len(clearance.obstacle_points(later, X_OP, (1.2, 0.8), np.zeros(2), 10.0)) == 0


def test_occupancy_forgets_only_what_the_laser_sees_free(spec):
    """A cell older than MEMORY is forgotten once a beam passes through it; out of the
    field of view (the truck reversing past it: held-out seed 2123 backed into a box 4 s
    after its last return) or behind a nearer return it is kept up to MEMORY_UNSEEN."""
    from rlpf.laserscan import LaserScan
    from sim.closed_loop import clearance

    X_VL = default_X_VL(spec)

    def scan(points_O, t, x_truck=0.0):  # 180 deg ahead of the truck at (x_truck, 0)
        X_OL = Pose2(x_truck, 0.0, 0.0) @ X_VL
        ranges = np.full(1800, np.inf)
        p_L = X_OL.inverse() @ np.asarray(points_O, dtype=float).reshape(-1, 2)
        ang = np.arctan2(p_L[:, 1], p_L[:, 0])
        k = np.rint((ang + np.pi / 2) / (np.pi / 1800)).astype(int)
        ok = (k >= 0) & (k < 1800)
        ranges[k[ok]] = np.hypot(*p_L[ok].T)
        return LaserScan(-np.pi / 2, np.pi / 1800, 0.05, 30.0, ranges, stamp=t,
                         meta={"valid": True, "X_OV": np.array([x_truck, 0.0, 0.0])})

    box, ahead = np.array([3.0, 1.2]), np.array([9.0, 0.0])
    cells = clearance.empty_occupancy()
    for t in (0.0, 0.04, 0.08):
        cells = clearance.add_scan(cells, scan([box], t), X_VL)
    far = (Pose2(20.0, 0.0, 0.0), (1.2, 0.8), np.zeros(2), 30.0)
    assert len(clearance.obstacle_points(cells, *far)) == 1
    # the truck has driven past: the box is behind the laser, out of view
    behind = clearance.add_scan(cells, scan([ahead], clearance.MEMORY + 1.0, 4.0), X_VL)
    assert len(clearance.obstacle_points(behind, *far)) == 1
    gone = clearance.add_scan(cells, scan([ahead], clearance.MEMORY_UNSEEN + 1.0, 4.0), X_VL)
    assert len(clearance.obstacle_points(gone, *far)) == 0
    # in view, but behind a nearer return on its beam: kept; in view and seen free: forgotten
    screen = box * 0.5 + X_VL.translation() * 0.5
    hidden = clearance.add_scan(cells, scan([screen], clearance.MEMORY + 1.0), X_VL)
    assert np.allclose(clearance.obstacle_points(hidden, *far), [box], atol=0.01)
    free = clearance.add_scan(cells, scan([ahead], clearance.MEMORY + 1.0), X_VL)
    assert len(clearance.obstacle_points(free, *far)) == 0


def test_a_fresh_context_starts_fresh(spec, params):
    """All state in the Context: the odometry's noise generator and the filter's belief;
    a second run in a new Context repeats the first exactly (no state left in the systems)."""
    from sim.closed_loop.pose_filter import PalletFilterSystem

    odo = OdometrySystem(params, OdometryConfig(), np.zeros(3), seed=4)
    runs = []
    for _ in range(2):
        ctx = odo.CreateDefaultContext()
        odo.GetInputPort("plant_state").FixValue(ctx, _state(u=1.0))
        sim = Simulator(odo, ctx)
        sim.AdvanceTo(0.5)
        runs.append(odo.GetOutputPort("estimated_state").Eval(ctx).copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert runs[0][U] != 1.0  # noisy
    filt = PalletFilterSystem(Pose2(3.0, 0.0, 0.0), FilterConfig(), 0.08, 0.021)
    c1 = filt.CreateDefaultContext()
    f1 = filt.filter_of(c1).copy()
    f1.update(np.array([3.05, 0.02, 0.0]), np.eye(3) * 1e-4, 0.1)
    c1.get_mutable_abstract_state(int(filt._filter)).set_value(f1)
    assert filt.GetOutputPort("pallet_estimate").Eval(c1).n_used == 1
    c2 = filt.CreateDefaultContext()
    e2 = filt.GetOutputPort("pallet_estimate").Eval(c2)
    assert e2.n_used == 0 and np.allclose(e2.mean, [3.0, 0.0, 0.0])


def test_insertion_at_rest_short_of_the_stop_pushes_on(spec, params):
    """Standing still a few mm short of the insertion's stop, the drive pushes on: the braking
    feedforward fades with the speed (it once cancelled the speed loop's push there, 5.6 mm
    short: bench seed 3 stood until its pallet estimate timed out)."""
    cfg = ControllerConfig()
    ctl, ctx, st = _planned_controller(spec, params, cfg)
    st.phase = "insert"
    for d in (0.0056, 0.05):  # m of the heels' way to go, on the pocket axis, at rest
        X_OV = Pose2(*st.X_OP) @ Pose2(-(spec.forks.heel_x + cfg.heel_gap + d), 0.0, 0.0)
        cmd, setp = ctl._control(st, _state(X_OV.x, X_OV.y, X_OV.yaw, 0.0), ctx.get_time())
        u_ref = setp[2]
        assert u_ref == pytest.approx(np.sqrt(2 * cfg.insert_decel * d), rel=1e-6)
        push = min(params.m * 3 * cfg.k_speed * u_ref, spec.traction_force_max)
        assert cmd[1] == pytest.approx(push, rel=1e-6) and push > 0.1 * params.m
