"""``rlpf-dock tune``: tune the docking controller with Meshcat sliders.

The page opens looking at the truck and the target pallet from behind and above the truck.
Sliders (short labels that fit Meshcat's panel; units here):

* the OCP: ``w_T`` (1/s) weight of the manoeuvre time, ``w_S`` (1/m) of the distance,
  ``w_steer`` (s^2/rad^2) of the steer effort, the re-plan rate (Hz), the knots N;
* the tracking gains of the approach, ``track k_lat`` (1/m^2) and ``track k_head`` (1/m);
  the insertion's line-following gains ``insert k_lat`` (1/m^2), ``insert k_head`` (1/m);
  the steer-angle feedback ``k_steer`` (1/s);
* the vehicle: steer lag tau (s), tire B (1/rad), C, mu.

Moving a slider re-plans the open-loop OCP from the start and redraws it (``/tune/plan``);
the plan's T, s, J and solver status (or "no plan (status)" and why) are shown in the page
(below the buttons and at the bottom of the view) and printed. "Re-run" runs the closed
loop with the current values (its readout and verdict in the page too), "Save config"
writes the config YAML (``--out``, each key with its unit as a comment, values rounded)
that ``simulate --config`` reads, "Stop" quits. ``--runs N`` runs N closed loops with the
initial values and exits (no browser needed).
Meshcat's own scene tree stays open at the top of the panel: Drake's Meshcat has no way to
fold it (meshcat.js opens that folder when it builds the panel).
"""

from __future__ import annotations

import argparse
import time

from models.errors import RlpfDockError

SLIDERS = (  # name (fits the panel: tests/test_meshcat_browser.py), config key, min, max, step
    ("w_T (1/s)", "w_time", 0.0, 5.0, 0.05),
    ("w_S (1/m)", "w_dist", 0.0, 5.0, 0.05),
    ("w_steer", "w_steer", 0.0, 10.0, 0.1),  # s^2/rad^2
    ("replan (Hz)", "replan_rate_hz", 1.0, 25.0, 1.0),
    ("knots N", "knots", 10, 60, 1),
)
GAIN_SLIDERS = (  # tracking (approach) and insertion gains: name, config key, min, max, step
    ("track k_lat", "track_k_lat", 0.0, 20.0, 0.1),  # 1/m^2
    ("track k_head", "track_k_head", 0.0, 20.0, 0.1),  # 1/m
    ("insert k_lat", "insert_k_lat", 0.5, 30.0, 0.1),  # 1/m^2
    ("insert k_head", "insert_k_head", 0.5, 30.0, 0.1),  # 1/m
    ("k_steer (1/s)", "k_steer", 0.0, 30.0, 0.5),
)
VEHICLE_SLIDERS = (  # name, override key, min, max, step
    ("steer lag (s)", "tau", 0.02, 0.5, 0.01),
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
    for name, key, lo, hi, step in SLIDERS + GAIN_SLIDERS:
        meshcat.AddSlider(name, lo, hi, step, float(getattr(cfg, key)))
    for name, key, lo, hi, step in VEHICLE_SLIDERS:
        meshcat.AddSlider(name, lo, hi, step, float(vehicle[key]))
    for b in BUTTONS:
        meshcat.AddButton(b)


def read_controls(meshcat, cfg):
    """(ControllerConfig, vehicle overrides) from the sliders."""
    kw = {}
    for name, key, *_ in SLIDERS + GAIN_SLIDERS:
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


def first_view(meshcat, X_WV0, X_WP) -> None:
    """The camera behind the truck (pose X_WV0), to its left and well above it, looking at
    the midpoint between the truck and the pallet (X_WP): both in view, the truck hiding
    neither the pallet nor the planned path."""
    import numpy as np

    a, b = X_WV0.translation(), X_WP.translation()
    d = max(float(np.linalg.norm(b - a)), 1.0)
    ahead = (b - a) / d
    left = np.array([-ahead[1], ahead[0]])
    c = 0.5 * (a + b)
    eye = a - 0.55 * d * ahead + 0.3 * d * left
    meshcat.SetCameraPose(np.array([eye[0], eye[1], 0.9 * d]), np.array([c[0], c[1], 0.0]))


def plan_feedback(res) -> list[str]:
    """The page's lines about one open-loop plan (a PlanResult)."""
    if res.ok:
        p = res.plan
        return [f"plan: T {p.T:.2f} s, s {p.distance:.2f} m",
                f"J {p.cost['J']:.3f}, {res.status} ({res.solve_time * 1e3:.0f} ms)"]
    return [f"no plan ({res.status})", res.reason or "(no reason given)"]


class TunePage:
    """The state of one tune page: the scenario, the controls' last values, the button
    clicks seen, the plan feedback shown (:class:`sim.closed_loop.visualizer.PageReadout`)."""

    def __init__(self, meshcat, scenario, base, cfg, vehicle: dict, *, seed: int = 0,
                 out: str = "controller.yaml", force: bool = False, scenario_name: str = ""):
        from sim.closed_loop.laser import default_X_VL
        from sim.closed_loop.visualizer import (
            X3,
            CameraHud,
            PageReadout,
            draw_forklift,
            draw_scene,
            target_marker,
        )

        self.meshcat, self.scenario, self.base, self.cfg = meshcat, scenario, base, cfg
        self.seed, self.out, self.force, self.name = seed, out, force, scenario_name
        draw_scene(meshcat, scenario.scene)
        draw_forklift(meshcat, base, default_X_VL(base))
        meshcat.SetTransform("/forklift", X3(scenario.X_WV0))
        if scenario.target is not None:
            p = scenario.scene.pallets[scenario.target]
            target_marker(meshcat, p.X_WP, p.model.length, p.model.width)
        first_view(meshcat, scenario.X_WV0, scenario.prior_X_WP)
        add_tuning_controls(meshcat, cfg, vehicle)
        self.feedback = PageReadout(meshcat, "tune")
        self.hud = CameraHud(meshcat, "tune", top=False)
        self.clicks = {b: meshcat.GetButtonClicks(b) for b in BUTTONS}
        self.last = None
        self.saved = False
        self.plan_lines: list[str] = []
        self.run_line = self.save_line = ""
        self._touched = 0.0

    def _show(self) -> None:
        lines = self.plan_lines + [x for x in (self.run_line, self.save_line) if x]
        self.feedback.show(lines)
        self.hud.show(lines)
        self.hud.flush()

    def preview(self, c, ov: dict):
        """Plan the OCP from the start with config c and vehicle overrides ov; draw it and
        show T, s, J and the status in the page (and the terminal). Returns the PlanResult."""
        import numpy as np
        from pydrake.geometry import Rgba

        from docking.dynamics import VehicleParams
        from sim.closed_loop.config import apply_vehicle_overrides
        from sim.closed_loop.odometry import estimate_from_odometry
        from sim.closed_loop.planner import DockingPlanner, PlannedTrajectory

        spec = apply_vehicle_overrides(self.base, ov)
        params = VehicleParams.from_spec(spec)
        s = np.zeros(8)
        s[:3] = self.scenario.X_WV0.to_array()
        res = DockingPlanner(spec, params, c).plan(estimate_from_odometry(s, params),
                                                   self.scenario.prior_X_WP)
        if res.ok:
            xy = PlannedTrajectory(res.plan, params).path_xy()
            self.meshcat.SetLine("/tune/plan", np.c_[xy, np.full(len(xy), 0.03)].T, 4.0,
                                 Rgba(0.6, 0.1, 0.8, 1.0))
        else:
            self.meshcat.Delete("/tune/plan")
        self.plan_lines = plan_feedback(res)
        print("; ".join(self.plan_lines), flush=True)
        self._show()
        return res

    def closed_loop(self, c, ov: dict) -> dict:
        """Run the closed loop with c and ov in this Meshcat; its verdict in the page."""
        from sim.cli.simulate import print_summary
        from sim.closed_loop.config import RunConfig
        from sim.closed_loop.diagram import build_closed_loop, run_closed_loop

        loop = build_closed_loop(self.scenario, c, RunConfig(
            seed=self.seed, param_error=0.1, vehicle_overrides=ov), meshcat=self.meshcat)
        summ = run_closed_loop(loop).summary()
        print_summary(summ)
        self.run_line = "run: " + summ["line"]
        self._show()
        return summ

    def save(self, c, ov: dict) -> None:
        from sim.closed_loop.config import save_controller_config

        try:
            p = save_controller_config(
                c, self.out, force=self.force or self.saved, vehicle_overrides=ov,
                comment=f"saved by rlpf-dock tune --scenario {self.name} --seed {self.seed}")
            self.saved = True
            msg, self.save_line = f"wrote {p}", f"saved {p.name}"
        except RlpfDockError as e:
            msg = self.save_line = f"not saved: {e}"
        print(msg, flush=True)
        self._show()

    def poll(self) -> bool:
        """One round: re-plan if a slider moved, act on the buttons clicked since the last
        round. False once "Stop" was clicked."""
        from sim.closed_loop.visualizer import HUD_ROOT

        if time.monotonic() > self._touched + 1.0:
            # any message makes meshcat.js render again: the text textures (signs, HUD)
            # decoded since the last frame show up, also in a page opened later
            self.meshcat.SetProperty(HUD_ROOT, "visible", True)
            self._touched = time.monotonic()
        c, ov = read_controls(self.meshcat, self.cfg)
        key = (c, tuple(sorted(ov.items())))
        if key != self.last:
            self.last = key
            self.preview(c, ov)
        now = {b: self.meshcat.GetButtonClicks(b) for b in BUTTONS}
        clicked = {b for b in BUTTONS if now[b] > self.clicks[b]}
        self.clicks = now
        if "Stop" in clicked:
            return False
        if "Re-run" in clicked:
            self.closed_loop(c, ov)
        if "Save config" in clicked:
            self.save(c, ov)
        return True


def run(args: argparse.Namespace) -> int:
    from pydrake.geometry import Meshcat

    from models.vehicle import load_vehicle
    from sim.closed_loop.config import load_config
    from sim.closed_loop.laser import default_X_VL
    from sim.closed_loop.scenario import from_catalogue

    full = load_config(args.config, args.config_text)
    cfg = full.controller
    base = load_vehicle("reference-forklift")
    vehicle = {"tau": base.tau_delta, "B": base.tires.B, "C": base.tires.C, "mu": base.tires.mu}
    vehicle.update(full.vehicle_overrides.as_dict())
    scenario = from_catalogue(args.scenario, args.seed, base, default_X_VL(base))
    meshcat = Meshcat()
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    page = TunePage(meshcat, scenario, base, cfg, vehicle, seed=args.seed, out=args.out,
                    force=args.force, scenario_name=args.scenario)
    if args.runs > 0:
        for _ in range(args.runs):
            page.closed_loop(cfg, vehicle)
        return 0
    print("move the sliders; buttons: " + ", ".join(BUTTONS), flush=True)
    while page.poll():
        time.sleep(0.1)
    meshcat.DeleteAddedControls()
    return 0
