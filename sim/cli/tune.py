"""``rlpf-dock tune``: tune the docking controller with Meshcat sliders.

Sliders: the OCP weights w_T (time), w_S (distance) and the steer-effort weight, the re-plan
rate, the horizon knots, and the vehicle's steer lag and tire B, C, mu. Moving a slider
re-plans the open-loop OCP from the start and redraws it (``/tune/plan``); the button
"Re-run" runs the closed loop with the current values and redraws its result, "Save config"
writes the controller config YAML (``--out``) that ``simulate --config`` reads, "Stop" quits.
``--runs N`` runs N closed loops with the initial values and exits (no browser needed).
"""

from __future__ import annotations

import argparse
import time

from models.errors import RlpfDockError

SLIDERS = (  # name, config key, min, max, step
    ("w_T (time weight, 1/s)", "w_time", 0.0, 5.0, 0.05),
    ("w_S (distance weight, 1/m)", "w_dist", 0.0, 5.0, 0.05),
    ("steer-effort weight (s^2/rad^2)", "w_steer", 0.0, 10.0, 0.1),
    ("re-plan rate (Hz)", "replan_rate_hz", 1.0, 25.0, 1.0),
    ("horizon knots", "knots", 10, 60, 1),
)
VEHICLE_SLIDERS = (  # name, override key, min, max, step
    ("steer lag tau (s)", "tau", 0.02, 0.5, 0.01),
    ("tire B (1/rad)", "B", 3.0, 20.0, 0.1),
    ("tire C", "C", 0.8, 2.0, 0.05),
    ("tire mu", "mu", 0.3, 1.2, 0.05),
)
BUTTONS = ("Re-run", "Save config", "Stop")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sim.closed_loop.scenario import DEFAULT_SCENARIO

    p.add_argument("--scenario", default=DEFAULT_SCENARIO)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", default=None, help="start from this config YAML")
    p.add_argument("--config-text", default=None,
                   help="config YAML text, applied after --config")
    p.add_argument("--out", default="controller.yaml", help="where 'Save config' writes")
    p.add_argument("--runs", type=int, default=0,
                   help="run this many closed loops with the initial values, then exit")
    p.add_argument("--force", action="store_true", help="let 'Save config' overwrite --out")


def add_tuning_controls(meshcat, cfg, vehicle: dict) -> None:
    """The sliders and buttons, at the values of ``cfg`` and ``vehicle`` (tau, B, C, mu)."""
    for name, key, lo, hi, step in SLIDERS:
        meshcat.AddSlider(name, lo, hi, step, float(getattr(cfg, key)))
    for name, key, lo, hi, step in VEHICLE_SLIDERS:
        meshcat.AddSlider(name, lo, hi, step, float(vehicle[key]))
    for b in BUTTONS:
        meshcat.AddButton(b)


def read_controls(meshcat, cfg):
    """(ControllerConfig, vehicle overrides) from the sliders."""
    kw = {}
    for name, key, *_ in SLIDERS:
        v = meshcat.GetSliderValue(name)
        kw[key] = int(round(v)) if key == "knots" else float(v)
    if kw["w_time"] == 0 and kw["w_dist"] == 0:
        kw["w_time"] = 0.05
    ov = {key: float(meshcat.GetSliderValue(name)) for name, key, *_ in VEHICLE_SLIDERS}
    # the solve budget follows the re-plan period (the warm limit leaves the checks' time)
    period = 1.0 / kw["replan_rate_hz"]
    kw["solve_budget"] = min(cfg.solve_budget, period)
    kw["warm_time_limit"] = min(cfg.warm_time_limit, period - cfg.plan_check_time)
    return cfg.replace(**kw), ov


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from pydrake.geometry import Meshcat, Rgba

    from docking.dynamics import VehicleParams
    from models.vehicle import load_vehicle
    from sim.cli.simulate import print_summary
    from sim.closed_loop.config import (
        ControllerConfig,
        RunConfig,
        apply_vehicle_overrides,
        load_config,
        save_controller_config,
    )
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
    from sim.closed_loop.laser import default_X_VL
    from sim.closed_loop.odometry import estimate_from_odometry
    from sim.closed_loop.planner import DockingPlanner, PlannedTrajectory
    from sim.closed_loop.scenario import from_catalogue
    from sim.closed_loop.visualizer import draw_forklift, draw_scene

    full = load_config(args.config, args.config_text)
    cfg = full.controller
    base = load_vehicle("reference-forklift")
    vehicle = {"tau": base.tau_delta, "B": base.tires.B, "C": base.tires.C, "mu": base.tires.mu}
    vehicle.update(full.vehicle_overrides.as_dict())
    scenario = from_catalogue(args.scenario, args.seed, base, default_X_VL(base))
    meshcat = Meshcat()
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    draw_scene(meshcat, scenario.scene)
    draw_forklift(meshcat, base, default_X_VL(base))
    # the first view: truck and pallet, from behind and above the truck
    a, b = scenario.X_WV0.translation(), scenario.prior_X_WP.translation()
    c = 0.5 * (a + b)
    back = a - 0.6 * (b - a)
    meshcat.SetCameraPose(np.array([back[0], back[1], 4.5]), np.array([c[0], c[1], 0.0]))
    add_tuning_controls(meshcat, cfg, vehicle)

    def preview(c: ControllerConfig, ov: dict) -> None:
        spec = apply_vehicle_overrides(base, ov)
        params = VehicleParams.from_spec(spec)
        s = np.zeros(8)
        s[:3] = scenario.X_WV0.to_array()
        res = DockingPlanner(spec, params, c).plan(estimate_from_odometry(s, params),
                                                   scenario.prior_X_WP)
        if res.ok:
            xy = PlannedTrajectory(res.plan, params).path_xy()
            meshcat.SetLine("/tune/plan", np.c_[xy, np.full(len(xy), 0.03)].T, 4.0,
                            Rgba(0.6, 0.1, 0.8, 1.0))
            print(f"plan: T = {res.plan.T:.2f} s, s = {res.plan.distance:.2f} m, "
                  f"J = {res.plan.cost['J']:.3f} ({res.solve_time * 1e3:.0f} ms)", flush=True)
        else:
            meshcat.Delete("/tune/plan")
            print(f"no plan ({res.status}): {res.reason[:120]}", flush=True)

    def closed_loop(c: ControllerConfig, ov: dict) -> None:
        loop = build_closed_loop(scenario, c, RunConfig(seed=args.seed, param_error=0.1,
                                                        vehicle_overrides=ov), meshcat=meshcat)
        print_summary(run_closed_loop(loop).summary())

    if args.runs > 0:
        for _ in range(args.runs):
            closed_loop(cfg, vehicle)
        return 0
    clicks = {b: meshcat.GetButtonClicks(b) for b in BUTTONS}
    last = None
    saved = False
    print("move the sliders; buttons: " + ", ".join(BUTTONS), flush=True)
    while True:
        c, ov = read_controls(meshcat, cfg)
        key = (c, tuple(sorted(ov.items())))
        if key != last:
            last = key
            preview(c, ov)
        now = {b: meshcat.GetButtonClicks(b) for b in BUTTONS}
        if now["Stop"] > clicks["Stop"]:
            break
        if now["Re-run"] > clicks["Re-run"]:
            closed_loop(c, ov)
        if now["Save config"] > clicks["Save config"]:
            try:
                p = save_controller_config(c, args.out, force=args.force or saved,
                                           vehicle_overrides=ov)
                saved = True
                print(f"wrote {p}", flush=True)
            except RlpfDockError as e:
                print(f"not saved: {e}", flush=True)
        clicks = now
        time.sleep(0.1)
    meshcat.DeleteAddedControls()
    return 0
