"""``rlpf-dock campaign``: run a campaign of docking trials on Dask, or report its results.

    rlpf-dock campaign RUN.yaml --out results.jsonl [--workers N | --scheduler ADDR]
                       [--resume | --force]
    rlpf-dock campaign report results.jsonl [--png F]

The campaign file is described in :mod:`sim.campaign.config` and docs/campaigns.md.
"""

from __future__ import annotations

import argparse
import sys

from models.errors import RlpfDockError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = ("Run a campaign file's trials on a Dask cluster, one JSON line per trial "
                     "in --out; or 'report RESULTS' to print its tables.")
    p.add_argument("file", help="the campaign YAML, or the word 'report'")
    p.add_argument("results", nargs="?", help="report: the results .jsonl")
    p.add_argument("--out", help="run: the results file (JSON Lines)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="run: worker processes of the LocalCluster (default 2)")
    g.add_argument("--scheduler", help="run: address of an existing Dask scheduler "
                                       "(tcp://host:8786) instead of a LocalCluster")
    g2 = p.add_mutually_exclusive_group()
    g2.add_argument("--resume", action="store_true",
                    help="run: continue the campaign of --out (finished trials are kept)")
    g2.add_argument("--force", action="store_true",
                    help="run: start again over an existing --out (its results are lost); "
                         "report: overwrite --png")
    p.add_argument("--png", help="report: also plot the classes into this PNG")


def run(args: argparse.Namespace) -> int:
    if args.file == "report":
        return _report(args)
    if args.results is not None:
        raise RlpfDockError(f"unexpected argument {args.results!r} (a campaign run takes one "
                            f"campaign file; 'report RESULTS' reports)")
    if not args.out:
        raise RlpfDockError("--out RESULTS.jsonl is required to run a campaign")
    if args.png:
        raise RlpfDockError("--png belongs to 'rlpf-dock campaign report'")
    workers = 2 if args.workers is None else args.workers
    if workers < 1:
        raise RlpfDockError(f"--workers must be >= 1, got {workers}")
    from sim.campaign.config import load_campaign
    from sim.campaign.runner import campaign_trials, run_campaign

    cfg = load_campaign(args.file)
    _interrupt_on_signals()
    n = len(campaign_trials(cfg))
    where = args.scheduler or f"a LocalCluster of {workers} worker(s)"
    print(f"campaign {cfg.name}: {n} trials in {len(cfg.classes)} class(es) on {where} "
          f"-> {args.out}", file=sys.stderr, flush=True)
    r = run_campaign(cfg, args.out, workers=workers, scheduler=args.scheduler,
                     resume=args.resume, force=args.force)
    rate = f"{r.per_minute:.1f} trials/min" if r.ran else "nothing to run"
    print(f"campaign {cfg.name}: {r.ran} trials run now ({r.docked} docked), "
          f"{r.done_before} finished before, {r.total - r.done_before - r.ran} left; "
          f"{r.elapsed:.0f} s on {r.workers} worker(s): {rate}", file=sys.stderr)
    if r.interrupted:
        print(f"interrupted: the finished trials are in {args.out}; continue with "
              f"rlpf-dock campaign {args.file} --out {args.out} --resume", file=sys.stderr)
        return 130
    return 0


def _interrupt_on_signals() -> None:
    """SIGTERM (and SIGINT, which a shell's background job ignores) stop a campaign as
    Ctrl-C does: the finished trials are in the file, the cluster is closed."""
    import signal

    def stop(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


def _report(args: argparse.Namespace) -> int:
    if not args.results:
        raise RlpfDockError("usage: rlpf-dock campaign report RESULTS.jsonl [--png F]")
    for flag in ("out", "scheduler", "workers"):
        if getattr(args, flag) is not None:
            raise RlpfDockError(f"--{flag} belongs to a campaign run, not to report")
    if args.resume:
        raise RlpfDockError("--resume belongs to a campaign run, not to report")
    from sim.campaign.report import report

    if args.png:
        from models.files import check_writable

        check_writable(args.png, args.force)
    report(args.results, args.png)
    return 0
