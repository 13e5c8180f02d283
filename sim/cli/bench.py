"""``rlpf-dock bench NAME``: benchmarks that print their figures as tables."""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys

from models.errors import RlpfDockError
from models.files import check_writable
from sim.cli import seed_arg

BENCHES: dict[str, str] = {
    "perception": "sim.bench.perception",
    "ocp": "sim.bench.ocp",
    "campaign": "sim.bench.campaign",
    "docking": "sim.bench.docking",
    "fuzz": "sim.bench.fuzz",
}
PARTIAL = ".partial.jsonl"  # bench docking streams its finished trials to <out>.partial.jsonl


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=sorted(BENCHES), help="which benchmark")
    p.add_argument("--quick", action="store_true", help="fewer trials (smoke run)")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--out", help="also write the figures as JSON to this file")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing --out (and its .partial.jsonl)")
    p.add_argument("--cases", type=int, default=None,
                   help="fuzz only: number of generated inputs (default 2000, --quick 300)")
    p.add_argument("--seeds", default=None,
                   help="docking only: run just these trial seeds (comma-separated, as the "
                        "bench prints them, e.g. 3,17), to reproduce failures")
    p.add_argument("--trials", type=int, default=None,
                   help="docking only: number of random trials (default 100, --quick 10)")


def run(args: argparse.Namespace) -> int:
    try:
        mod = importlib.import_module(BENCHES[args.name])
    except ModuleNotFoundError as e:
        if e.name == BENCHES[args.name]:
            print(f"rlpf-dock bench: '{args.name}' is not built yet", file=sys.stderr)
            return 2
        raise
    if args.out:  # before the (long) run: never overwrite the user's files silently
        check_writable(args.out, args.force)
        if args.name == "docking":
            check_writable(args.out + PARTIAL, args.force)
    kw = {}
    if getattr(args, "cases", None) is not None:
        if args.cases < 1:
            raise RlpfDockError("--cases must be >= 1")
        kw["cases"] = args.cases
    if getattr(args, "seeds", None) is not None:
        kw["seeds"] = parse_seeds(args.seeds)
    if getattr(args, "trials", None) is not None:
        if args.trials < 1:
            raise RlpfDockError("--trials must be >= 1")
        kw["trials"] = args.trials
    if kw and not set(kw) <= set(inspect.signature(mod.main).parameters):
        raise RlpfDockError(f"bench {args.name} does not take --{' / --'.join(sorted(kw))}")
    return int(mod.main(quick=args.quick, seed=args.seed, out=args.out, **kw) or 0)


def parse_seeds(text: str) -> list[int]:
    """'3,17, 42' -> [3, 17, 42] (each once, in the order given)."""
    try:
        seeds = [int(p) for p in text.replace(" ", "").split(",") if p]
    except ValueError as e:
        raise RlpfDockError(f"--seeds must be comma-separated integers: {text!r}") from e
    if not seeds or min(seeds) < 0:
        raise RlpfDockError(f"--seeds must be comma-separated integers >= 0: {text!r}")
    return list(dict.fromkeys(seeds))
