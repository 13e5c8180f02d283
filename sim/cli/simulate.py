"""``rlpf-dock simulate``: closed-loop docking of one scenario, shown in Meshcat.

The truck starts with the target pallet named (a rough pose with its uncertainty: the
scenario's, or ``--target``), sees pallets with its laser (and camera with ``--camera``),
re-plans the docking OCP at the re-plan rate and drives its forks into the pockets of the
target, or refuses safely with a typed reason. Prints the Meshcat URL (unless
``--no-meshcat``), then a summary whose first line is DOCKED / REFUSED (reason) / FAILED
(cause). ``--json`` prints one JSON document on stdout (the human text goes to stderr).
Solve budgets are deterministic (iteration counts, modelled time) unless
``--realtime-budget``. ``--bag run.mcap|run.bag|DIR`` records the run as a ROS log (scans,
odometry, tf, plans, setpoints, detections; images with ``--camera``: sim.io.taps) and
``--can virtual`` streams the setpoints as DBC frames on a python-can bus at the controller's
rate (sim.io.can). Exit status: 0 docked, 1 refused or failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys

from models.errors import RlpfDockError


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of one closed-loop run (simulate, export)."""
    from sim.closed_loop.scenario import DEFAULT_SCENARIO

    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help=f"catalogue scenario (default {DEFAULT_SCENARIO}) or "
                        "'docking-random' for the benchmark's random problem of --seed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target", default=None, metavar="X,Y,YAW_DEG[,SD_XY,SD_YAW_DEG]",
                   help="the pallet to dock into: its entry-face pose in the world (m, deg) "
                        "and 1-sigma uncertainty (m, deg), or 'nearest' (the nearest pallet "
                        "the laser finds); default: the scenario's")
    p.add_argument("--config", default=None, help="config YAML (from 'tune')")
    p.add_argument("--config-text", default=None,
                   help="config YAML text, applied after --config (e.g. "
                        "'controller: {knots: 24}')")
    p.add_argument("--realtime-budget", action="store_true",
                   help="limit and judge solves by this process's CPU time (timing studies; "
                        "runs then depend on the machine) instead of iteration counts")
    p.add_argument("--param-error", type=float, default=0.1,
                   help="plant parameters off from the controller's by up to this fraction")
    p.add_argument("--scanner", default="s300")
    p.add_argument("--camera", action="store_true", help="also simulate the camera")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p)
    p.add_argument("--html", default=None, help="write the Meshcat replay as one HTML file")
    p.add_argument("--export", default=None,
                   help="write this run: CSV + sidecar (.json beside it), or one JSON "
                        "document when the name ends in .json")
    p.add_argument("--no-meshcat", action="store_true", help="no visualizer")
    p.add_argument("--realtime", action="store_true", help="simulate at real-time rate")
    p.add_argument("--json", action="store_true",
                   help="print the summary as one JSON document on stdout")
    p.add_argument("--wait", action="store_true",
                   help="keep Meshcat serving after the run until Enter is pressed")
    p.add_argument("--bag", default=None, help="record the run as a ROS log: .mcap, .bag "
                   "(ROS 1) or a ROS 2 bag directory")
    p.add_argument("--can", default=None, metavar="INTERFACE[:CHANNEL]",
                   help="stream the setpoints as CAN frames on a python-can bus (e.g. "
                        "'virtual', 'virtual:mychannel', 'socketcan:vcan0'), paced to the "
                        "wall clock")
    p.add_argument("--can-dbc", default=None,
                   help="DBC of the frames (default models/data/rlpf_dock_setpoints.dbc)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")


def parse_target(text: str):
    """(Pose2 in W, (sd m, sd rad) or None) of ``--target``."""
    import numpy as np

    from models.frames import Pose2

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise RlpfDockError(f"--target {text!r}: numbers X,Y,YAW_DEG[,SD_XY,SD_YAW_DEG] "
                            "expected") from None
    if len(v) not in (3, 5) or not all(np.isfinite(v)):
        raise RlpfDockError(f"--target {text!r}: 3 or 5 finite numbers expected")
    if len(v) == 5 and (v[3] <= 0 or v[4] <= 0):
        raise RlpfDockError(f"--target {text!r}: the uncertainties must be > 0")
    sd = (v[3], float(np.radians(v[4]))) if len(v) == 5 else None
    return Pose2(v[0], v[1], float(np.radians(v[2]))), sd


def setup_run(args: argparse.Namespace):
    """(ClosedLoopConfig, RunConfig, DockingScenario) of the run options."""
    from dataclasses import replace

    from models.vehicle import load_vehicle
    from sim.closed_loop.config import SolveBudget, load_config
    from sim.closed_loop.scenario import docking_scenario, name_nearest, name_target

    if not 0.0 <= args.param_error <= 0.5:
        raise RlpfDockError("--param-error must be in [0, 0.5]")
    cfg = load_config(args.config, args.config_text)
    if args.realtime_budget:
        cfg.controller = replace(cfg.controller, budget=str(SolveBudget.REALTIME))
    run_cfg = cfg.run_config(scanner=args.scanner, camera=args.camera, seed=args.seed,
                             param_error=args.param_error)
    spec = load_vehicle(run_cfg.vehicle)
    scenario = docking_scenario(args.scenario, args.seed, spec)
    if args.target == "nearest":
        scenario = name_nearest(scenario, spec)
    elif args.target:
        scenario = name_target(scenario, *parse_target(args.target))
    return cfg, run_cfg, scenario


def progress_bar(stream=None):
    """A progress callback drawing a bar on a terminal (None on a pipe: nothing shown)."""
    stream = stream or sys.stderr
    if not stream.isatty():
        return None

    def show(t: float, t_end: float) -> None:
        n = int(30 * min(t / t_end, 1.0))
        stream.write(f"\r  simulating [{'#' * n}{'.' * (30 - n)}] {t:5.1f} s of at most "
                     f"{t_end:.0f} s")
        stream.flush()

    return show


def run(args: argparse.Namespace) -> int:
    from dataclasses import asdict
    from pathlib import Path

    from docking.profile import check_writable, sidecar_path
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
    from sim.closed_loop.export import dumps, write_run

    human = sys.stderr if args.json else sys.stdout
    if args.html and args.no_meshcat:
        raise RlpfDockError("--html needs Meshcat; drop --no-meshcat")
    outs = []
    if args.html:
        outs.append(Path(args.html))
    if args.export:
        outs += [Path(args.export)] + ([] if args.export.endswith(".json")
                                       else [sidecar_path(args.export)])
    check_writable(outs, args.force)
    if args.can_dbc is not None and args.can is None:
        raise RlpfDockError("--can-dbc goes with --can")
    if args.bag is not None:
        from sim.io.rosbag import LogWriter

        LogWriter(args.bag, args.force)  # the name and an existing output, before the run
    cfg, run_cfg, scenario = setup_run(args)
    meshcat = None
    if not args.no_meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}", file=human, flush=True)
    print(f"scenario: {scenario.description}", file=human, flush=True)
    if args.realtime and args.camera:
        print("note: --camera renders every frame; the run may be much slower than real "
              "time", file=human, flush=True)
    with _Taps(args, run_cfg) as taps:
        loop = build_closed_loop(scenario, cfg.controller, run_cfg, meshcat=meshcat,
                                 taps=taps.hook)
        taps.bind(loop)
        bar = progress_bar()
        res = run_closed_loop(loop, realtime=args.realtime, progress=bar)
        if bar is not None:
            sys.stderr.write("\n")
    for line in taps.lines:
        print(line, file=human)
    summ = res.summary()
    if args.json:
        print(dumps(summ))
    print_summary(summ, human)
    if args.html:
        loop.visualizer.save_html(args.html)
        print(f"wrote {args.html}", file=human)
    if args.export:
        paths = write_run(res, loop, args.export, force=args.force,
                          fmt="json" if args.export.endswith(".json") else "csv",
                          config=asdict(cfg))
        print("wrote " + " and ".join(str(p) for p in paths), file=human)
    if args.wait and meshcat is not None and sys.stdin.isatty():
        input("Meshcat is still serving; press Enter to quit. ")
    return 0 if res.outcome.success else 1


class _Taps:
    """The --bag recorder and --can streamer of a run (a context manager: the log is renamed
    into place and the bus shut down at the end; a failed run leaves no log)."""

    def __init__(self, args: argparse.Namespace, run_cfg):
        self.args, self.run_cfg = args, run_cfg
        self.hook, self.lines = None, []
        self.writer = self.recorder = self.streamer = None

    def __enter__(self) -> _Taps:
        from models.scanner import load_scanner
        from sim.closed_loop.controller import CONTROL_RATE_HZ
        from sim.io.taps import BagRecorder, CanSink, closed_loop_taps

        sinks = []
        if self.args.can is not None:
            from sim.io.can import CanStreamer, load_codec

            self.streamer = CanStreamer(load_codec(self.args.can_dbc), self.args.can)
            sinks.append(CanSink(self.streamer))
        if self.args.bag is not None:
            from sim.io.rosbag import LogWriter

            self.writer = LogWriter(self.args.bag, self.args.force).__enter__()
            self.recorder = BagRecorder(self.writer, None)
            sinks.append(self.recorder)
        if sinks:
            self.hook = closed_loop_taps(sinks, 1.0 / CONTROL_RATE_HZ,
                                         load_scanner(self.run_cfg.scanner))
        return self

    def bind(self, loop) -> None:
        """The mounting of the laser (and camera) of the built loop, for the log's tf."""
        if self.recorder is not None:
            self.recorder.X_VL = loop.X_VL
            if loop.camera is not None:
                self.recorder.X_LC = loop.camera.renderer.spec.X_LC()

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if self.writer is not None:
                self.writer.__exit__(exc_type, exc, tb)
                if exc_type is None:
                    c = self.recorder.counts
                    self.lines.append(f"wrote {self.args.bag}: {c['scans']} scans, "
                                      f"{c['images']} images, {c['ticks']} setpoints and "
                                      f"odometry samples, {c['plans']} plans, "
                                      f"{c['detections']} detections")
        finally:
            if self.streamer is not None:
                self.streamer.close()
                self.lines.append(self.streamer.summary())


def _f(v, fmt: str, unit: str = "") -> str:
    return "not measured" if v is None else f"{v:{fmt}}{unit}"


def print_summary(s: dict, out=None) -> None:
    """The human summary of a run: the verdict line, errors, times, plans, every phase
    change (the events that decided the outcome)."""
    out = out or sys.stdout

    def p(text: str = "") -> None:
        print(text, file=out)

    p()
    p(s["line"])
    if s["verdict"] == "FAILED" and s["reasons"]:
        p("  why: " + "; ".join(s["reasons"]))
    p(f"  final: lateral {_f(s['lateral_error_mm'], '+.1f', ' mm')} (fork centre line to "
      f"pocket centre line), heading {_f(s['heading_error_deg'], '+.3f', ' deg')}, heel gap "
      f"{_f(s['heel_gap_mm'], '.0f', ' mm')}, speed {_f(s['final_speed'], '.3f', ' m/s')}")
    p(f"  at insertion (tips at the face): {_f(s['lateral_at_insertion_mm'], '+.1f', ' mm')}"
      f", {_f(s['heading_at_insertion_deg'], '+.3f', ' deg')}")
    for note in s.get("not_measured", []):
        p(f"    (not measured: {note})")
    m = s.get("machine", {})
    rf = m.get("realtime_factor")
    p(f"  time {s['time_s']:.2f} s simulated, distance {s['distance_m']:.2f} m; wall "
      f"{m.get('wall_time_s', 0.0):.1f} s" + (f" ({rf:.2f}x real time)" if rf else ""))
    pl = s["plans"]
    first = pl["first"]
    mc = pl["moving_compute"]
    budget = "modelled" if s.get("budget") == "iterations" else "CPU"
    if first is not None:
        p(f"  first plan: {first['status']}, {first['iterations']} iterations, "
          f"{first['compute_ms']:.0f} ms ({budget})")
    p(f"  re-plans while moving {pl['moving']}: {pl['moving_failed']} failed (no usable "
      f"plan; {pl['over_budget']} over budget), {pl['cold_retries']} cold retries"
      + (f", {pl['continued']} real-time-iteration continuations (not failures)"
         if pl["continued"] else "")
      + (f"; {budget} time median {mc['median_ms']:.0f} ms, p99 {mc['p99_ms']:.0f} ms "
         f"(period {s['replan_period_ms']:.0f} ms)" if mc["n"] else ""))
    p(f"  plans at standstill after the first: {pl['at_rest']} ({pl['at_rest_failed']} "
      f"failed); back-offs {s['backoffs']}")
    p(f"  scans {s['scans']}, detections used {s['detections_used']} "
      f"({s['detections_track_confirmed']} camera-band ones by the confirmed track), gated "
      f"out {s['detections_rejected']}, ambiguous scans {s['scans_ambiguous']}")
    if s["contact"]:
        c = s["contact"]
        p(f"  contact: {c['part']} with {c['object']} at {c['time']:.2f} s")
    for e in s.get("deciding_events", []):
        p(f"    {e}")
