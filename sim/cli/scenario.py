"""``rlpf-dock scenario list|show NAME [--seed S] [--out FILE]``."""

from __future__ import annotations

import argparse
import json

from models.files import write_atomic
from sim.cli import seed_arg
from sim.scenarios import CATALOGUE, CLASSES, build_scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True)
    sub.add_parser("list", help="list the named scenarios")
    show = sub.add_parser("show", help="print a scenario (with ground truth) as JSON")
    show.add_argument("name", help="scenario name, 'random' or 'random:<class>'")
    show.add_argument("--seed", type=seed_arg, default=0)
    show.add_argument("--out", help="write the JSON to this file instead of stdout")
    show.add_argument("--force", action="store_true", help="overwrite --out")


def run(args: argparse.Namespace) -> int:
    if args.action == "list":
        w = max(map(len, CATALOGUE))
        for s in CATALOGUE.values():
            print(f"{s.name:<{w}}  [{s.cls}]  {s.description}")
        print(f"{'random':<{w}}  [any]  random:<class> with class in {', '.join(CLASSES)}")
        return 0
    scene = build_scenario(args.name, args.seed)
    text = json.dumps(scene.to_dict(), indent=1)
    if args.out is not None:
        write_atomic(args.out, text, args.force)
        print(f"wrote {args.out}")
    else:
        print(text)
    return 0
