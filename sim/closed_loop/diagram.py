"""Wiring of the closed loop in a Drake Diagram and running it with the Simulator.

    plant.state ──► laser.plant_state            laser.scan ──► perception.scan
    plant.state ──► odometry.plant_state         perception.detections ──► filter.detections
    odometry.X_OV ──► laser.X_OV                 odometry.estimated_state ──► filter, controller
    filter.pallet_estimate ──► controller        controller.command ──► plant.command
    (camera.image ──► perception.image with --camera; the visualizer reads all of them)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from docking.dynamics import NX, U, VehicleParams, X, Y
from models.frames import Pose2
from models.scanner import load_scanner
from models.vehicle import VehicleSpec, load_vehicle
from rlpf.finder import PalletFinder
from sim.closed_loop.config import ControllerConfig, RunConfig, apply_vehicle_overrides
from sim.closed_loop.controller import PHASES, ControllerState, DockingController
from sim.closed_loop.laser import LaserSystem, default_X_VL
from sim.closed_loop.odometry import OdometrySystem
from sim.closed_loop.outcome import DockingOutcome, evaluate
from sim.closed_loop.perception import PerceptionSystem
from sim.closed_loop.plant import initial_state, make_plant, perturb_params
from sim.closed_loop.pose_filter import PalletFilterSystem
from sim.closed_loop.scenario import DockingScenario


@dataclass
class ClosedLoop:
    """A built diagram and handles to its systems."""

    diagram: object
    plant: object
    laser: LaserSystem
    odometry: OdometrySystem
    perception: PerceptionSystem
    filter: PalletFilterSystem
    controller: DockingController
    loggers: dict
    scenario: DockingScenario
    spec: VehicleSpec
    true_params: VehicleParams
    ctrl_params: VehicleParams
    X_VL: Pose2
    visualizer: object | None = None
    camera: object | None = None


@dataclass
class ClosedLoopResult:
    """A finished run: outcome, logs (t, true state, estimate, setpoints) and statistics."""

    outcome: DockingOutcome
    t: np.ndarray
    states: np.ndarray  # (n, 11) true, in W
    estimates: np.ndarray  # (n, 11) odometry, in O
    setpoints: np.ndarray  # (n, 5) delta_ref, v_delta_ref, u_ref, plan id, phase code
    commands: np.ndarray  # (n, 2) v_delta_cmd, fx
    sim_time: float
    wall_time: float
    controller: ControllerState
    stats: dict = field(default_factory=dict)

    def summary(self) -> dict:
        o = self.outcome
        return {"success": o.success, "reasons": o.reasons,
                "lateral_error_mm": 1e3 * o.lateral_error,
                "heading_error_deg": float(np.degrees(o.heading_error)),
                "lateral_at_insertion_mm": 1e3 * o.lateral_at_insertion,
                "heading_at_insertion_deg": float(np.degrees(o.heading_at_insertion)),
                "heel_gap_mm": 1e3 * o.heel_gap, "final_speed": o.final_speed,
                "contact": o.contact, **self.stats}


def build_closed_loop(scenario: DockingScenario, ctrl: ControllerConfig | None = None,
                      run: RunConfig | None = None, *, meshcat=None,
                      planner=None) -> ClosedLoop:
    """The Diagram of one closed-loop run (not yet simulated)."""
    ctrl = (ctrl or ControllerConfig()).validate()
    run = run or RunConfig()
    spec = apply_vehicle_overrides(load_vehicle(run.vehicle), run.vehicle_overrides)
    scanner = load_scanner(run.scanner)
    ctrl_params = VehicleParams.from_spec(spec)
    rng = np.random.default_rng([run.seed, 0x9A7A])
    true_params = perturb_params(ctrl_params, rng, run.param_error)
    X_VL = default_X_VL(spec)
    b = DiagramBuilder()
    plant = b.AddSystem(make_plant(true_params))
    odo = b.AddSystem(OdometrySystem(ctrl_params, run.odometry, scenario.X_WV0.to_array(),
                                     run.seed))
    laser = b.AddSystem(LaserSystem(scenario.scene, scanner, X_VL, run.seed))
    cam_sys = None
    camera_spec = None
    if run.camera:
        from sim.closed_loop.camera import CameraSystem

        cam_sys = b.AddSystem(CameraSystem(scenario.scene, run.camera_name, X_VL, run.seed))
        camera_spec = cam_sys.renderer.spec
    finder = PalletFinder(sorted({scenario.scene.pallets[scenario.target].model_name,
                                  *run.pallet_types}), scanner)
    perc = b.AddSystem(PerceptionSystem(finder, scanner, X_VL, run.perception_latency,
                                        camera_spec))
    filt = b.AddSystem(PalletFilterSystem(scenario.prior_X_WP, run.filter, scanner.scan_period,
                                          run.perception_latency + 1e-3))
    ctl = b.AddSystem(DockingController(spec, ctrl_params, ctrl, planner))
    b.Connect(plant.get_output_port(0), odo.GetInputPort("plant_state"))
    b.Connect(plant.get_output_port(0), laser.GetInputPort("plant_state"))
    b.Connect(odo.GetOutputPort("X_OV"), laser.GetInputPort("X_OV"))
    b.Connect(laser.GetOutputPort("scan"), perc.GetInputPort("scan"))
    if cam_sys is not None:
        b.Connect(plant.get_output_port(0), cam_sys.GetInputPort("plant_state"))
        b.Connect(cam_sys.GetOutputPort("image"), perc.GetInputPort("image"))
    b.Connect(perc.GetOutputPort("detections"), filt.GetInputPort("detections"))
    b.Connect(odo.GetOutputPort("estimated_state"), filt.GetInputPort("estimated_state"))
    b.Connect(odo.GetOutputPort("estimated_state"), ctl.GetInputPort("estimated_state"))
    b.Connect(filt.GetOutputPort("pallet_estimate"), ctl.GetInputPort("pallet_estimate"))
    b.Connect(ctl.GetOutputPort("command"), plant.GetInputPort("command"))
    period = 1.0 / run.log_rate_hz
    loggers = {"state": LogVectorOutput(plant.get_output_port(0), b, period),
               "estimate": LogVectorOutput(odo.GetOutputPort("estimated_state"), b, period),
               "setpoints": LogVectorOutput(ctl.GetOutputPort("setpoints"), b, period),
               "command": LogVectorOutput(ctl.GetOutputPort("command"), b, period)}
    viz = None
    if meshcat is not None:
        from sim.closed_loop.visualizer import MeshcatVisualizer

        viz = b.AddSystem(MeshcatVisualizer(meshcat, scenario.scene, spec, X_VL,
                                            scenario.target))
        b.Connect(plant.get_output_port(0), viz.GetInputPort("plant_state"))
        b.Connect(laser.GetOutputPort("scan"), viz.GetInputPort("scan"))
        b.Connect(filt.GetOutputPort("pallet_estimate"), viz.GetInputPort("pallet_estimate"))
        b.Connect(ctl.GetOutputPort("status"), viz.GetInputPort("controller_status"))
    diagram = b.Build()
    diagram.set_name("closed_loop_docking")
    return ClosedLoop(diagram, plant, laser, odo, perc, filt, ctl, loggers, scenario, spec,
                      true_params, ctrl_params, X_VL, viz, cam_sys)


def run_closed_loop(loop: ClosedLoop, *, realtime: bool = False,
                    timeout: float | None = None, settle: float = 0.3) -> ClosedLoopResult:
    """Simulate until the controller is done (plus ``settle`` s) or the timeout."""
    sc = loop.scenario
    sim = Simulator(loop.diagram)
    ctx = sim.get_mutable_context()
    pctx = loop.plant.GetMyMutableContextFromRoot(ctx)
    pctx.SetContinuousState(initial_state(sc.X_WV0, sc.u0, loop.true_params))
    integ = sim.get_mutable_integrator()
    integ.set_maximum_step_size(0.02)
    integ.set_target_accuracy(1e-4)
    if realtime:
        sim.set_target_realtime_rate(1.0)
    ctl = loop.controller
    cctx = ctl.GetMyContextFromRoot(ctx)
    done_at = [None]

    def monitor(root_context):
        st: ControllerState = ctl.GetOutputPort("status").Eval(cctx)
        t = root_context.get_time()
        if st.phase == "done" and done_at[0] is None:
            done_at[0] = t
        if done_at[0] is not None and t >= done_at[0] + settle:
            return EventStatus.ReachedTermination(ctl, "docked")
        return EventStatus.Succeeded()

    sim.set_monitor(monitor)
    t_end = timeout if timeout is not None else ctl.cfg.timeout
    if loop.visualizer is not None:
        loop.visualizer.start_recording()
    sim.Initialize()
    w0 = time.perf_counter()
    sim.AdvanceTo(t_end)
    wall = time.perf_counter() - w0
    if loop.visualizer is not None:
        loop.visualizer.finish_recording()
    t_now = ctx.get_time()
    logs = {k: lg.FindLog(ctx) for k, lg in loop.loggers.items()}
    t = logs["state"].sample_times()
    states = logs["state"].data().T
    z_now = loop.plant.get_output_port(0).Eval(pctx)
    if len(t) == 0 or t[-1] < t_now:
        t = np.r_[t, t_now]
        states = np.vstack([states.reshape(-1, NX), z_now])
    st: ControllerState = ctl.GetOutputPort("status").Eval(cctx)
    outcome = evaluate(sc.scene, loop.spec, t, states, sc.target)
    if st.phase != "done":
        outcome.success = False
        outcome.reasons.append(f"controller ended in phase {st.phase!r}, not docked "
                               f"(after {t_now:.1f} s)")
    solve = np.array([r["solve_time"] for _, r in st.results]) if st.results else np.zeros(0)
    ok = np.array([r["ok"] for _, r in st.results], dtype=bool) if st.results else np.zeros(0)
    pe = loop.filter.filter.est
    dist = float(np.sum(np.hypot(np.diff(states[:, X]), np.diff(states[:, Y]))))
    stats = {
        "time_s": float(t_now), "docked_time_s": done_at[0], "wall_time_s": wall,
        "realtime_factor": float(t_now / wall) if wall > 0 else float("inf"),
        "distance_m": dist, "replans": int(len(solve)), "replans_failed": int((~ok).sum()),
        "solve_ms_median": float(np.median(solve) * 1e3) if solve.size else float("nan"),
        "solve_ms_p99": float(np.percentile(solve, 99) * 1e3) if solve.size else float("nan"),
        "solve_ms_max": float(np.max(solve) * 1e3) if solve.size else float("nan"),
        "replan_period_ms": 1e3 * ctl.replan_period,
        "scans": loop.laser.count, "detections_used": pe.n_used,
        "detections_rejected": pe.n_rejected,
        "perception_ms_median": float(np.median(loop.perception.times_ms))
        if loop.perception.times_ms else float("nan"),
        "pallet_sd_lateral_mm": 1e3 * st.sd_lat, "final_phase": st.phase,
        "final_speed_mps": float(abs(states[-1][U])),
        "events": [f"{tt:.2f}s {e}" for tt, e in st.events],
        "cause": st.cause() if not outcome.success else "",
        "backoffs": st.retries,
    }
    return ClosedLoopResult(outcome, t, states, logs["estimate"].data().T,
                            logs["setpoints"].data().T, logs["command"].data().T, float(t_now),
                            wall, st, stats)


def phase_name(code: float) -> str:
    return PHASES[int(round(code))]
