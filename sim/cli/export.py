"""``rlpf-dock export``: an executed closed-loop run for a vehicle controller.

``--run FILE`` reads a run saved by ``simulate --export`` (CSV + sidecar, or JSON; the
reader checks its format version) and writes it in ``--format``; without ``--run`` it
simulates the run the options name (the same options as ``simulate``, headless; it says so)
and writes it. ``--format csv`` (default) writes the CSV and its JSON sidecar, ``--format
json`` one JSON document with the sidecar's content and the columns as arrays, ``--format
can`` the setpoints as timed CAN frames (``--dbc FILE``, default the shipped
``models/data/rlpf_dock_setpoints.dbc``; ``--out`` .asc, .blf or .log, python-can's writers;
``sim.io.can``). Exit status: 0 written (docked), 1 written but not docked, 2 bad input.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sim.cli.simulate import add_run_arguments

    p.add_argument("--run", default=None,
                   help="an exported run (simulate --export) to convert instead of simulating")
    add_run_arguments(p)
    p.add_argument("--out", required=True, help="output file (.csv; .json with --format "
                   "json; .asc, .blf or .log with --format can)")
    p.add_argument("--format", choices=("csv", "json", "can"), default="csv")
    p.add_argument("--dbc", default=None, help="with --format can: the DBC of the setpoint "
                   "frames (default: the shipped models/data/rlpf_dock_setpoints.dbc)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")


def run(args: argparse.Namespace) -> int:
    import sys
    from dataclasses import asdict
    from pathlib import Path

    from docking.profile import check_writable, sidecar_path
    from models.errors import RlpfDockError
    from sim.closed_loop.export import convert_run, write_run

    out = Path(args.out)
    if args.dbc is not None and args.format != "can":
        raise RlpfDockError("--dbc goes with --format can")
    codec = None
    if args.format == "can":
        from sim.io.can import LOG_SUFFIXES, load_codec

        if out.suffix not in LOG_SUFFIXES:
            raise RlpfDockError(f"--out {out}: a CAN log is .asc, .blf or .log (candump)")
        codec = load_codec(args.dbc)
    check_writable([out] + ([sidecar_path(out)] if args.format == "csv" else []), args.force)
    if args.run:
        if Path(args.run).resolve() == out.resolve():
            raise RlpfDockError(f"--out {out} is the --run file itself")
        if codec is not None:
            from sim.closed_loop.export import read_run

            cols, meta = read_run(args.run)
            _write_can(codec, cols, out, args.force)
            verdict = str(meta.get("outcome", {}).get("line", ""))
            print(f"run: {verdict}")
            return 0 if verdict.startswith("DOCKED") else 1
        verdict, paths = convert_run(args.run, out, fmt=args.format, force=args.force)
        print("wrote " + " and ".join(str(p) for p in paths))
        print(f"run: {verdict}")
        return 0 if verdict.startswith("DOCKED") else 1
    from sim.cli.simulate import setup_run
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop

    cfg, run_cfg, sc = setup_run(args)
    print(f"no --run given: simulating {sc.description} (headless)", file=sys.stderr,
          flush=True)
    loop = build_closed_loop(sc, cfg.controller, run_cfg)
    res = run_closed_loop(loop)
    if codec is not None:
        from sim.closed_loop.export import executed_columns

        _write_can(codec, executed_columns(res), out, args.force)
    else:
        paths = write_run(res, loop, out, fmt=args.format, force=args.force,
                          config=asdict(cfg))
        print("wrote " + " and ".join(str(p) for p in paths))
    print(f"run: {res.summary()['line']}")
    return 0 if res.outcome.success else 1


def _write_can(codec, cols: dict, out, force: bool) -> None:
    """The setpoint columns as one frame per row (the controller's ticks), to ``out``."""
    from sim.io.can import profile_frames, write_can_log

    frames = profile_frames(codec, cols)
    write_can_log(frames, out, force)
    dt = float(cols["t"][1] - cols["t"][0]) if len(cols["t"]) > 1 else 0.0
    print(f"wrote {out}: {len(frames)} frames of {codec.message.name} (ID "
          f"{codec.frame_id:#x}, {codec.path.name}), every {1e3 * dt:.0f} ms"
          + (f"; {codec.saturated} values saturated to their signal's range"
             if codec.saturated else ""))
