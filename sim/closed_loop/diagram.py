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
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from docking.dynamics import NX, U, VehicleParams, X, Y
from models.frames import Pose2
from models.scanner import load_scanner
from models.vehicle import VehicleSpec, load_vehicle
from rlpf.finder import PalletFinder
from sim.closed_loop.config import (
    ControllerConfig,
    IntegratorConfig,
    RunConfig,
    apply_vehicle_overrides,
)
from sim.closed_loop.controller import PHASES, ControllerState, DockingController, Phase
from sim.closed_loop.laser import LaserSystem, default_X_VL
from sim.closed_loop.odometry import OdometrySystem
from sim.closed_loop.outcome import (
    ContactChecker,
    DockingOutcome,
    FailureCause,
    Verdict,
    evaluate,
)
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
    integrator: IntegratorConfig = field(default_factory=IntegratorConfig)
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
        """The run as JSON-friendly values (no NaN: None where nothing could be measured,
        with a note); everything but the ``machine`` section is reproducible."""
        o = self.outcome
        ins = np.isfinite(o.lateral_at_insertion)
        return {"verdict": str(o.verdict), "cause": o.cause, "refusal": o.refusal,
                "line": verdict_line(o, self.stats), "success": o.success,
                "reasons": o.reasons,
                "lateral_error_mm": _num(1e3 * o.lateral_error),
                "heading_error_deg": _num(np.degrees(o.heading_error)),
                "lateral_at_insertion_mm": _num(1e3 * o.lateral_at_insertion),
                "heading_at_insertion_deg": _num(np.degrees(o.heading_at_insertion)),
                "not_measured": [] if ins else [
                    "errors at insertion: the fork tips never crossed the target's face"],
                "heel_gap_mm": _num(1e3 * o.heel_gap), "final_speed": _num(o.final_speed),
                "contact": o.contact, **self.stats}


def _num(v) -> float | None:
    """A finite float, or None (JSON null: not measured)."""
    v = float(v)
    return v if np.isfinite(v) else None


def verdict_line(o: DockingOutcome, stats: dict) -> str:
    """The one line of the outcome: DOCKED / REFUSED (reason) / FAILED (cause)."""
    if o.verdict == Verdict.DOCKED:
        return f"DOCKED at {stats.get('docked_time_s') or 0.0:.2f} s"
    if o.verdict == Verdict.REFUSED:
        last = stats.get("refusal_event", "")
        return f"REFUSED ({o.refusal}), safe: stopped with no contact; {last}"
    c = o.contact
    if c is not None:
        return (f"FAILED ({o.cause}): {c['part']} into {c['object']} at t = "
                f"{c['time']:.2f} s")
    return f"FAILED ({o.cause}): " + "; ".join(o.reasons)


def build_closed_loop(scenario: DockingScenario, ctrl: ControllerConfig | None = None,
                      run: RunConfig | None = None, *, meshcat=None,
                      planner=None, taps=None, faults=None) -> ClosedLoop:
    """The Diagram of one closed-loop run (not yet simulated). ``taps(builder, systems)``
    may add recorders of the run before it is built (sim.io.taps: simulate --bag, --can);
    ``faults``: a :class:`sim.closed_loop.faults.FaultPlan` injected into the laser,
    camera, odometry and planner (the world's changes are the scenario's ``changes``)."""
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
                                     run.seed, faults=faults))
    laser = b.AddSystem(LaserSystem(scenario.scene, scanner, X_VL, run.seed, faults=faults,
                                    scene_at=scenario.scene_at if scenario.changes else None,
                                    target=scenario.target))
    cam_sys = None
    camera_spec = None
    if run.camera:
        from sim.closed_loop.camera import CameraSystem

        cam_sys = b.AddSystem(CameraSystem(
            scenario.scene, run.camera_name, X_VL, run.seed, faults=faults,
            scene_at=scenario.scene_at if scenario.changes else None))
        camera_spec = cam_sys.renderer.spec
    types = set(run.pallet_types)
    if scenario.target is not None:
        types.add(scenario.scene.pallets[scenario.target].model_name)
    finder = PalletFinder(sorted(types), scanner)
    perc = b.AddSystem(PerceptionSystem(finder, scanner, X_VL, run.perception_latency,
                                        camera_spec))
    prior = None if scenario.target_nearest else scenario.prior_X_WP
    filt = b.AddSystem(PalletFilterSystem(prior, run.filter, scanner.scan_period,
                                          run.perception_latency + 1e-3, scenario.prior_sd,
                                          tip_x=spec.forks.tip_x))
    tm = (scenario.scene.pallets[scenario.target].model if scenario.target is not None
          else None)
    ctl = b.AddSystem(DockingController(spec, ctrl_params, ctrl, planner, X_VL,
                                        (tm.length, tm.width) if tm is not None
                                        else (1.2, 0.8), faults=faults))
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
    b.Connect(laser.GetOutputPort("scan"), ctl.GetInputPort("scan"))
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
    if taps is not None:
        taps(b, {"laser": laser, "odometry": odo, "camera": cam_sys, "perception": perc,
                 "controller": ctl})
    diagram = b.Build()
    diagram.set_name("closed_loop_docking")
    return ClosedLoop(diagram, plant, laser, odo, perc, filt, ctl, loggers, scenario, spec,
                      true_params, ctrl_params, X_VL, run.integrator, viz, cam_sys)


def run_closed_loop(loop: ClosedLoop, *, realtime: bool = False,
                    timeout: float | None = None, settle: float = 0.3,
                    progress=None) -> ClosedLoopResult:
    """Simulate until the controller is done or has refused (plus ``settle`` s), a contact
    (checked every simulator step: collision, wrong pallet) or the timeout.
    ``progress(t, t_end)`` is called about once per simulated second."""
    sc = loop.scenario
    sim = Simulator(loop.diagram)
    ctx = sim.get_mutable_context()
    pctx = loop.plant.GetMyMutableContextFromRoot(ctx)
    pctx.SetContinuousState(initial_state(sc.X_WV0, sc.u0, loop.true_params))
    ApplySimulatorConfig(loop.integrator.simulator_config(realtime), sim)
    ctl = loop.controller
    cctx = ctl.GetMyContextFromRoot(ctx)
    status_port, state_port = ctl.GetOutputPort("status"), loop.plant.get_output_port(0)
    # one checker per state of the world (a world that changes: sc.changes)
    checkers = [(0.0, ContactChecker(sc.scene, loop.spec, sc.target))] + [
        (tc, ContactChecker(scene, loop.spec, sc.target)) for tc, scene in sc.changes]
    t_end = timeout if timeout is not None else ctl.cfg.timeout
    mon = {"done_at": None, "contact": None, "next_progress": 1.0}

    def monitor(root_context):
        t = root_context.get_time()
        checker = next(c for tc, c in reversed(checkers) if tc <= t)
        contact = checker.check(t, state_port.Eval(pctx))
        if contact is not None:
            mon["contact"] = contact
            return EventStatus.ReachedTermination(ctl, contact["kind"])
        # the controller's state itself, not the status port (whose value is a deep copy
        # of the state, its plan and event lists: a third of a run's time)
        st: ControllerState = cctx.get_abstract_state(int(ctl.state_index)).get_value()
        if st.phase in (Phase.DONE, Phase.REFUSED) and mon["done_at"] is None:
            mon["done_at"] = t
        if progress is not None and t >= mon["next_progress"]:
            mon["next_progress"] += 1.0
            progress(t, t_end)
        if mon["done_at"] is not None and t >= mon["done_at"] + settle:
            return EventStatus.ReachedTermination(ctl, str(st.phase))
        return EventStatus.Succeeded()

    sim.set_monitor(monitor)
    if loop.visualizer is not None:
        loop.visualizer.start_recording()
    sim.Initialize()
    w0 = time.perf_counter()
    sim.AdvanceTo(t_end)
    wall = time.perf_counter() - w0
    if loop.visualizer is not None:
        if mon["contact"] is not None:
            loop.visualizer.mark_contact(mon["contact"])
        loop.visualizer.finish_recording()
    t_now = ctx.get_time()
    logs = {k: lg.FindLog(ctx) for k, lg in loop.loggers.items()}
    t = logs["state"].sample_times()
    states = logs["state"].data().T
    z_now = state_port.Eval(pctx)
    if len(t) == 0 or t[-1] < t_now:
        t = np.r_[t, t_now]
        states = np.vstack([states.reshape(-1, NX), z_now])
    st: ControllerState = status_port.Eval(cctx)
    outcome = evaluate(sc.final_scene, loop.spec, t, states, sc.target)
    _judge(outcome, st, mon["contact"], t_now)
    est = loop.filter.GetOutputPort("pallet_estimate").Eval(loop.filter.GetMyContextFromRoot(ctx))
    stats = _stats(loop, st, est, t, states, t_now, mon["done_at"], wall)
    return ClosedLoopResult(outcome, t, states, logs["estimate"].data().T,
                            logs["setpoints"].data().T, logs["command"].data().T, float(t_now),
                            wall, st, stats)


def _judge(o: DockingOutcome, st: ControllerState, contact: dict | None, t_now: float) -> None:
    """The verdict: a contact fails the run whatever the rest; then the controller's end."""
    if contact is not None:
        o.contact = contact
        o.verdict, o.cause = Verdict.FAILED, contact["kind"]
        msg = (f"{contact['part']} {'entered' if contact['kind'] == 'wrong_pallet' else 'hit'}"
               f" {contact['object']} at t = {contact['time']:.2f} s")
        if not any(msg in r for r in o.reasons):
            o.reasons.insert(0, msg)
    elif o.contact is not None:  # (between the monitor's steps, from the log)
        o.verdict, o.cause = Verdict.FAILED, str(FailureCause.COLLISION)
    elif st.phase == Phase.DONE:
        o.verdict = Verdict.DOCKED if o.success else Verdict.FAILED
        o.cause = "" if o.success else str(FailureCause.NOT_INSERTED)
    elif st.phase == Phase.REFUSED:
        safe = o.final_speed <= 0.03
        o.verdict = Verdict.REFUSED if safe else Verdict.FAILED
        o.cause = "" if safe else str(FailureCause.UNSAFE_REFUSAL)
        o.refusal = st.refusal
        o.reasons = [f"refused: {st.refusal}"]
    else:
        o.verdict, o.cause = Verdict.FAILED, str(FailureCause.TIMEOUT)
        o.reasons.append(f"neither docked nor refused after {t_now:.1f} s (controller in "
                         f"{st.phase})")
    o.success = o.verdict == Verdict.DOCKED


def _pcts(x) -> dict:
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"n": 0}
    return {"n": int(x.size), "median_ms": float(np.median(x) * 1e3),
            "p99_ms": float(np.percentile(x, 99) * 1e3), "max_ms": float(np.max(x) * 1e3)}


def plan_stats(results: list) -> dict:
    """The plans of a run, apart: the first, plans at standstill, re-plans while moving (and
    of those the failed -- no usable plan -- and, realtime budget only, the real-time
    iteration continuations, which are not failures)."""
    rs = [r for _, r in results]
    first = rs[0] if rs else None
    rest = [r for r in rs[1:] if r["at_rest"]]
    moving = [r for r in rs[1:] if not r["at_rest"]]
    key = "compute_time"
    return {
        "first": None if first is None else {
            "ok": first["ok"], "status": first["status"], "iterations": first["iterations"],
            "compute_ms": first[key] * 1e3},
        "at_rest": len(rest), "at_rest_failed": sum(not r["ok"] for r in rest),
        "moving": len(moving),
        "moving_failed": sum(not r["ok"] and not r["time_limited"] for r in moving),
        "continued": sum(r["time_limited"] for r in moving),
        "cold_retries": sum(r["retry"] for r in moving),
        "over_budget": sum(r["status"] == "over_budget" for r in rs),
        "moving_compute": _pcts([r[key] for r in moving]),
        "at_rest_compute": _pcts([r[key] for r in rest]),
    }


def _stats(loop: ClosedLoop, st: ControllerState, est, t, states, t_now, done_at,
           wall) -> dict:
    ctl = loop.controller
    rs = [r for _, r in st.results]
    dist = float(np.sum(np.hypot(np.diff(states[:, X]), np.diff(states[:, Y]))))
    events = [f"{tt:.2f}s {e}" for tt, e in st.events]
    deciding = [f"{tt:.2f}s {e}" for tt, e in st.events if "->" in e]
    perc = loop.perception.times_ms
    return {
        "time_s": float(t_now), "docked_time_s": done_at if st.phase == Phase.DONE else None,
        "distance_m": dist, "budget": ctl.cfg.budget,
        "replans": len(rs), "replans_failed": sum(not r["ok"] and not r["time_limited"]
                                                  for r in rs),
        "plans": plan_stats(st.results),
        "replan_period_ms": 1e3 * ctl.replan_period,
        "scans": loop.laser.count, "detections_used": est.n_used,
        "detections_track_confirmed": est.n_track_confirmed,  # of those: camera-band ones
        "detections_rejected": est.n_rejected, "scans_ambiguous": est.n_ambiguous,
        "track_restarts": est.reinits,
        "pallet_sd_lateral_mm": _num(1e3 * st.sd_lat), "final_phase": str(st.phase),
        "final_speed_mps": float(abs(states[-1][U])),
        "events": events, "deciding_events": deciding,
        "refusal_event": next((e for e in reversed(events) if "refused" in e), ""),
        "cause_detail": st.cause(), "backoffs": st.retries,
        "machine": {  # this computer's times: not reproducible
            "wall_time_s": wall,
            "realtime_factor": float(t_now / wall) if wall > 0 else None,
            "cpu_moving": _pcts([r["cpu_time"] for r in rs[1:] if not r["at_rest"]]),
            "cpu_at_rest": _pcts([r["cpu_time"] for r in rs if r["at_rest"]]),
            "perception_ms_median": float(np.median(perc)) if perc else None},
    }


def phase_name(code: float) -> str:
    return PHASES[int(round(code))]
