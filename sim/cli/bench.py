"""``rlpf-dock bench NAME``: benchmarks that print their figures as tables."""

from __future__ import annotations

import argparse
import importlib
import inspect

from models.errors import RlpfDockError

BENCHES: dict[str, str] = {
    "perception": "sim.bench.perception",
    "ocp": "sim.bench.ocp",
    "campaign": "sim.bench.campaign",
    "docking": "sim.bench.docking",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=sorted(BENCHES), help="which benchmark")
    p.add_argument("--quick", action="store_true", help="fewer trials (smoke run)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="also write the figures as JSON to this file")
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
            print(f"rlpf-dock bench: '{args.name}' is not built yet")
            return 2
        raise
    kw = {}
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
