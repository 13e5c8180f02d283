"""Fault injection (sim/closed_loop/faults.py): seeded draws, each fault's hook on its system,
the supervisor's safe answer, and a faulted closed-loop run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from docking.dynamics import NX, PSI, U, X, Y
from models.scanner import load_scanner
from sim.campaign.config import CampaignConfigError, load_campaign
from sim.closed_loop.config import ControllerConfig, OdometryConfig
from sim.closed_loop.controller import DockingController
from sim.closed_loop.faults import (
    DeadSector,
    FaultPlan,
    FaultsConfig,
    GhostReturns,
    LaserDropout,
    OdometryFault,
    PalletPush,
    ScanDelay,
    SecondPallet,
    SolverFault,
    Window,
    plan_faults,
    scene_changes,
)
from sim.closed_loop.laser import LaserSystem, default_X_VL
from sim.closed_loop.odometry import OdometrySystem
from sim.closed_loop.planner import DockingPlanner
from sim.closed_loop.pose_filter import PalletEstimate
from sim.closed_loop.scenario import bench_scenario, random_docking_scenario

ALL = FaultsConfig(laser_dropout=LaserDropout(bursts=2), dead_sector=DeadSector(width_deg=10),
                   scan_delay=ScanDelay(0.05, 0.3), ghosts=GhostReturns(per_scan=3),
                   solver=SolverFault(periods=4), odometry=OdometryFault(slip=0.3, jump_m=0.05),
                   pallet_push=PalletPush(0.05, 0.2), second_pallet=SecondPallet(True))


def _state(x=0.0, y=0.0, psi=0.0, u=0.0) -> np.ndarray:
    z = np.zeros(NX)
    z[X], z[Y], z[PSI], z[U] = x, y, psi, u
    return z


def test_fault_draws_are_seeded_and_independent():
    a, b = plan_faults(ALL, 7), plan_faults(ALL, 7)
    assert a == b and a != plan_faults(ALL, 8)
    assert 0.05 <= a.delay <= 0.3 and len(a.dropouts) == 2
    assert all(0.2 <= e - s <= 1.5 for s, e in a.dropouts)
    lo, hi = a.dead_sector
    assert hi - lo == pytest.approx(np.radians(10))
    k0, k1 = a.solver[1], a.solver[2]
    assert k1 - k0 == pytest.approx(4 * 0.1)
    # one fault switched off leaves the others' draws as they were
    only = plan_faults(replace(ALL, laser_dropout=LaserDropout()), 7)
    assert only.delay == a.delay and only.dead_sector == a.dead_sector and not only.dropouts
    assert set(a.names) == {"laser_dropout", "dead_sector", "scan_delay", "ghosts", "solver",
                            "odometry", "pallet_push", "second_pallet"}


def test_bad_fault_settings_name_the_field():
    base = "name: c\nclasses:\n  - name: a\n    scenario: 'bench:random'\n    faults: "
    for text, words in [("{scan_delay: {min_s: 0.3, max_s: 0.1}}", "scan_delay"),
                        ("{camera: {mode: blue}}", "camera.mode"),
                        ("{solver: {periods: -2}}", "solver.periods"),
                        ("{ghosts: {probability: 1.5}}", "ghosts.probability")]:
        with pytest.raises(CampaignConfigError, match=words.replace(".", r"\.")):
            load_campaign(text=base + text)
    with pytest.raises(CampaignConfigError, match="wheel_spin"):
        load_campaign(text=base + "{odometry: {wheel_spin: 1}}")  # unknown key
    with pytest.raises(CampaignConfigError, match="periods"):
        load_campaign(text=base + "{solver: {periods: 2.5}}")  # an int field


def _laser_run(faults, t_end=1.0, scene=None, spec=None):
    """The laser alone over a still truck; the scans published at each scan period."""
    scanner = load_scanner("s300")
    sc = random_docking_scenario(3, spec, clutter=False) if scene is None else scene
    b = DiagramBuilder()
    laser = b.AddSystem(LaserSystem(sc.scene, scanner, default_X_VL(spec), 3, faults=faults,
                                    target=0))
    z = b.AddSystem(ConstantVectorSource(_state()))
    pose = b.AddSystem(ConstantVectorSource(np.zeros(3)))
    b.Connect(z.get_output_port(), laser.GetInputPort("plant_state"))
    b.Connect(pose.get_output_port(), laser.GetInputPort("X_OV"))
    d = b.Build()
    sim = Simulator(d)
    ctx = laser.GetMyContextFromRoot(sim.get_mutable_context())
    out = []
    for t in np.arange(scanner.scan_period / 2, t_end, scanner.scan_period):
        sim.AdvanceTo(t)
        out.append((t, laser.GetOutputPort("scan").Eval(ctx)))
    return scanner, out


def test_laser_dropout_bursts_publish_nothing(spec):
    f = FaultPlan(dropouts=((0.3, 0.6),))
    scanner, out = _laser_run(f, spec=spec)
    dt = scanner.scan_period
    for t, scan in out:
        if 0.3 <= t < 0.6:
            assert scan.stamp < 0.3  # the last scan before the burst, held
        elif t < 0.3 or t >= 0.6 + dt:
            assert t - scan.stamp < dt
    assert not any(0.3 <= s.stamp < 0.6 for _, s in out)


def test_laser_dead_sector_and_ghost_returns(spec):
    scanner, clean = _laser_run(None, t_end=0.1, spec=spec)
    a = np.radians(-5.0), np.radians(5.0)
    _, dead = _laser_run(FaultPlan(dead_sector=a), t_end=0.1, spec=spec)
    ang = scanner.angles()
    r0, r1 = clean[-1][1].ranges, dead[-1][1].ranges
    inside = (ang >= a[0]) & (ang <= a[1])
    assert np.isfinite(r0[inside]).any() and np.all(np.isinf(r1[inside]))
    assert np.array_equal(np.isinf(r0[~inside]), np.isinf(r1[~inside]))
    g = GhostReturns(per_scan=4, radius=0.8, min_m=0.1, max_m=0.5)
    _, ghost = _laser_run(FaultPlan(ghosts=g), t_end=0.1, spec=spec)
    short = ghost[-1][1].ranges < r0 - 0.05
    assert 1 <= short.sum() <= 4  # outliers before the pallet, only there
    assert np.degrees(np.abs(ang[short])).max() < 25.0


def test_delayed_scans_carry_their_capture_time(spec):
    scanner, out = _laser_run(FaultPlan(delay=0.2), t_end=1.0, spec=spec)
    lags = [t - s.stamp for t, s in out if s.meta.get("valid")]
    assert lags and all(0.2 <= lag < 0.2 + scanner.scan_period for lag in lags)
    assert not out[0][1].meta.get("valid")  # nothing published before the delay


def test_camera_faults_lose_blacken_or_saturate_in_their_window():
    img = np.full((4, 6, 3), 90, dtype=np.uint8)
    for mode, want in (("black", 0), ("saturated", 255)):
        f = FaultPlan(camera=(mode, 1.0, 2.0))
        assert np.all(f.camera_image(img, 1.5) == want)
        assert f.camera_image(img, 2.0) is img and f.camera_image(img, 0.9) is img
    assert FaultPlan(camera=("loss", 1.0, 2.0)).camera_image(img, 1.2) is None


def test_odometry_slip_and_jump(params):
    cfg = OdometryConfig(speed_scale_error=0.0, yaw_rate_bias=0.0, speed_noise=0.0,
                         yaw_rate_noise=0.0, steer_noise=0.0)

    def run(faults):
        b = DiagramBuilder()
        odo = b.AddSystem(OdometrySystem(params, cfg, np.zeros(3), 0, faults=faults))
        z = b.AddSystem(ConstantVectorSource(_state(u=0.5)))
        b.Connect(z.get_output_port(), odo.GetInputPort("plant_state"))
        sim = Simulator(b.Build())
        sim.AdvanceTo(1.0)
        return odo.GetOutputPort("X_OV").Eval(odo.GetMyContextFromRoot(sim.get_context()))

    clean = run(None)
    slip = run(FaultPlan(slip=(0.3, 0.2, 0.6)))
    assert slip[0] - clean[0] == pytest.approx(0.3 * 0.5 * 0.4, abs=0.011)
    jump = run(FaultPlan(jump=(0.505, 0.05, -0.02, 0.01)))
    assert jump[0] - clean[0] == pytest.approx(0.05, abs=1e-3)
    assert jump[1] - clean[1] == pytest.approx(-0.02 + 0.5 * 0.5 * 0.01, abs=2e-3)
    assert jump[2] - clean[2] == pytest.approx(0.01)


def test_solver_fault_keeps_the_last_plan_slowed_then_recovers(spec, params):
    """k failed periods: the running plan is driven on, slowed, never dropped; after them a
    fresh plan at full speed. A timeout spends the whole budget (the solver busy)."""
    cfg = ControllerConfig()
    for mode in ("timeout", "fail"):
        ctl = DockingController(spec, params, cfg, DockingPlanner(spec, params, cfg),
                                faults=FaultPlan(solver=(mode, 1.0, 1.5)))
        ctx = ctl.CreateDefaultContext()
        ctl.GetInputPort("pallet_estimate").FixValue(ctx, PalletEstimate(
            np.array([spec.forks.tip_x + 3.0, 0.2, 0.1]), np.eye(3) * 1e-6, stamp=0.0))
        ctl.GetInputPort("estimated_state").FixValue(ctx, _state())
        sim = Simulator(ctl, ctx)
        sim.AdvanceTo(0.99)
        st = ctl.GetOutputPort("status").Eval(ctx)
        pid = st.plan_id
        assert pid >= 1 and st.traj is not None
        sim.AdvanceTo(1.49)
        st = ctl.GetOutputPort("status").Eval(ctx)
        faulted = [r for t, r in st.results if 1.0 <= t < 1.5]
        assert faulted and all(not r["ok"] for r in faulted)
        assert st.plan_id == pid and st.traj is not None and st.phase == "approach"
        assert st.lam == pytest.approx(cfg.slow_factor) and st.failures >= 1
        if mode == "timeout":
            assert all(r["compute_time"] >= cfg.warm_time_limit for r in faulted)
            continue
        ctl.GetInputPort("pallet_estimate").FixValue(ctx, PalletEstimate(  # (kept fresh)
            np.array([spec.forks.tip_x + 3.0, 0.2, 0.1]), np.eye(3) * 1e-6, stamp=1.5))
        sim.AdvanceTo(2.1)
        st = ctl.GetOutputPort("status").Eval(ctx)
        assert st.plan_id > pid and st.lam == pytest.approx(1.0) and st.phase == "approach"


def test_scene_changes_push_the_pallet_and_add_a_neighbour(spec):
    sc = bench_scenario(0, spec)  # random class: posts or drums beside the pallet
    f = FaultsConfig(pallet_push=PalletPush(0.05, 0.2, window=Window(2.0, 5.0)),
                     second_pallet=SecondPallet(True, window=Window(1.0, 3.0)))
    ch = scene_changes(f, 0, sc.scene, sc.target)
    assert ch == scene_changes(f, 0, sc.scene, sc.target) and len(ch) == 2
    assert ch[0][0] <= ch[1][0]
    sc2 = replace(sc, changes=ch)
    assert sc2.scene_at(0.5) is sc.scene and sc2.final_scene is ch[-1][1]
    fin = sc2.final_scene
    moved = np.hypot(*(fin.pallets[0].X_WP.translation() - sc.scene.pallets[0].X_WP.translation()))
    assert 0.05 <= moved <= 0.2
    assert len(fin.pallets) == 2
    d = fin.pallets[0].X_WP.inverse() @ fin.pallets[1].X_WP.translation()
    assert 0.8 + 0.3 - 1e-9 <= abs(d[1]) <= 0.8 + 0.6 + 1e-9 and abs(d[0]) < 0.05


@pytest.mark.slow
def test_pushed_pallet_and_a_second_one_dock_or_refuse_safely(spec):
    """A faulted closed-loop run (pallet pushed, a second one appearing beside it, scans
    100 ms late) never touches anything nor enters the neighbour: docked in the pushed
    pallet's pockets, refused, or still backing off / stopped at the (short) time limit."""
    from sim.closed_loop.config import RunConfig
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop

    sc = random_docking_scenario(5, spec, distance=(2.5, 2.5), lateral=0.1, yaw_deg=3.0,
                                 prior_pos=0.15, prior_yaw_deg=3.0, clutter=False)
    f = FaultsConfig(pallet_push=PalletPush(0.1, 0.15, window=Window(1.0, 2.0)),
                     second_pallet=SecondPallet(True, window=Window(0.5, 1.0)),
                     scan_delay=ScanDelay(0.1, 0.1))
    sc = replace(sc, changes=scene_changes(f, 5, sc.scene, sc.target))
    plan = plan_faults(f, 5)
    assert plan.delay == 0.1 and len(sc.changes) == 2
    res = run_closed_loop(build_closed_loop(sc, ControllerConfig(),
                                            RunConfig(seed=5, param_error=0.1),
                                            faults=plan), timeout=40.0)
    s = res.summary()
    assert s["contact"] is None and len(sc.final_scene.pallets) == 2, s["line"]
    assert s["verdict"] in ("DOCKED", "REFUSED") or (
        s["cause"] == "timeout" and s["final_phase"] in ("backoff", "stop")), s["line"]
    if s["verdict"] == "DOCKED":  # judged against the pallet where it was pushed to
        assert abs(res.outcome.lateral_error) < 0.03
    else:  # the supervisor saw it: a stop or a back-off before the face
        assert any("-> stop" in e or "-> backoff" in e for e in s["deciding_events"])
