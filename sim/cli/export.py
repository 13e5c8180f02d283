"""``rlpf-dock export``: an executed closed-loop run for a vehicle controller.

``--run FILE`` reads a run saved by ``simulate --export`` (CSV + sidecar, or JSON; the
reader checks its format version) and writes it in ``--format``; without ``--run`` it
simulates the run the options name (the same options as ``simulate``, headless; it says so)
and writes it. ``--format csv`` (default) writes the CSV and its JSON sidecar, ``--format
json`` one JSON document with the sidecar's content and the columns as arrays. Exit status:
0 written (docked), 1 written but not docked, 2 bad input.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from sim.cli.simulate import add_run_arguments

    p.add_argument("--run", default=None,
                   help="an exported run (simulate --export) to convert instead of simulating")
    add_run_arguments(p)
    p.add_argument("--out", required=True, help="output file (.csv, or .json with --format)")
    p.add_argument("--format", choices=("csv", "json"), default="csv")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")


def run(args: argparse.Namespace) -> int:
    import sys
    from dataclasses import asdict
    from pathlib import Path

    from docking.profile import check_writable, sidecar_path
    from sim.closed_loop.export import convert_run, write_run

    out = Path(args.out)
    check_writable([out] + ([sidecar_path(out)] if args.format == "csv" else []), args.force)
    if args.run:
        if Path(args.run).resolve() == out.resolve():
            from models.errors import RlpfDockError

            raise RlpfDockError(f"--out {out} is the --run file itself")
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
    paths = write_run(res, loop, out, fmt=args.format, force=args.force, config=asdict(cfg))
    print("wrote " + " and ".join(str(p) for p in paths))
    print(f"run: {res.summary()['line']}")
    return 0 if res.outcome.success else 1
