"""Running a campaign on ``dask.distributed``: a ``LocalCluster`` of ``workers`` processes
(one thread each) by default, or the cluster of an existing scheduler; the same code on both.

The trials are handed out in round-robin order over the classes (an interrupted campaign has
covered every class alike); each finished trial is appended to the results file as it comes
back (:mod:`.store`). ``resume`` runs only the trials whose key is not in the file yet.
"""

from __future__ import annotations

import os
import sys
import time
import uuid
from dataclasses import dataclass
from itertools import zip_longest
from pathlib import Path

from sim.campaign.config import CampaignConfig
from sim.campaign.store import ResultsWriter
from sim.campaign.trial import TrialSpec, run_trial


def campaign_trials(cfg: CampaignConfig) -> list[TrialSpec]:
    """Every trial of the campaign, round-robin over the classes."""
    per_class = [[TrialSpec(f"{c.name}/{s}", c.name, c.scenario, s, c.scanner, c.camera,
                            c.param_error, c.timeout, c.faults) for s in c.seed_list()]
                 for c in cfg.classes]
    return [t for group in zip_longest(*per_class) for t in group if t is not None]


def header_of(cfg: CampaignConfig) -> dict:
    """The results file's first line: the campaign and its whole configuration."""
    return {"campaign": cfg.name, "config": cfg.as_dict()}


@dataclass
class CampaignRun:
    """What one invocation did."""

    total: int  # trials in the campaign
    done_before: int  # finished in an earlier run (resume)
    ran: int  # finished now
    docked: int  # of those
    elapsed: float  # s, wall time from the cluster's start to the last trial
    workers: int
    interrupted: bool = False

    @property
    def per_minute(self) -> float:
        return 60.0 * self.ran / self.elapsed if self.elapsed > 0 else 0.0


def _client(workers: int, scheduler: str | None):
    """(Client, LocalCluster or None)."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(k, "1")  # one core per worker process
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_campaign(cfg: CampaignConfig, out: str | Path, *, workers: int = 2,
                 scheduler: str | None = None, resume: bool = False, force: bool = False,
                 progress: bool | None = None, on_row=None, log=sys.stderr) -> CampaignRun:
    """Run the campaign's unfinished trials and append them to ``out``. ``progress``: a tqdm
    bar on stderr (default: only when stderr is a terminal). ``on_row(row, n_done)`` is
    called after each append (a KeyboardInterrupt from it, as from Ctrl-C, stops the run
    cleanly: the finished trials are in the file)."""
    from distributed import as_completed

    trials = campaign_trials(cfg)
    if resume:
        writer, prev = ResultsWriter.resume(out, header_of(cfg))
        if prev.torn:
            print(f"{out}: a torn last line ({prev.torn} bytes, an interrupted write) was "
                  f"cut off", file=log)
        done = {r["key"] for r in prev.rows}
    else:
        writer, done = ResultsWriter.create(out, header_of(cfg), force), set()
    todo = [t for t in trials if t.key not in done]
    n_done0 = len(trials) - len(todo)
    docked = 0
    run = CampaignRun(len(trials), n_done0, 0, 0, 0.0, workers)
    if not todo:
        writer.close()
        return run
    bar = _bar(progress, len(trials), n_done0)
    t0 = time.perf_counter()
    client, cluster = _client(workers, scheduler)
    run.workers = len(client.scheduler_info().get("workers", {})) or workers
    token = uuid.uuid4().hex[:8]  # keys of this run only (a resumed run may meet the
    # cancelled tasks of an interrupted one on the same scheduler)
    futures = client.map(run_trial, todo, key=[f"trial-{t.key.replace('/', '-')}-{token}"
                                               for t in todo], pure=False)
    spec_of = {f.key: t for f, t in zip(futures, todo, strict=True)}
    try:
        for fut in as_completed(futures):
            row = _result(fut, spec_of[fut.key])
            row["finished_at"] = round(time.time(), 3)
            writer.append(row)
            run.ran += 1
            docked += row["outcome"] == "DOCKED"
            run.docked = docked
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"docked {docked}/{run.ran}")
            if on_row is not None:
                on_row(row, n_done0 + run.ran)
    except KeyboardInterrupt:
        run.interrupted = True
    finally:
        run.elapsed = time.perf_counter() - t0
        writer.close()
        if bar is not None:
            bar.close()
        client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()
    return run


def _result(fut, t: TrialSpec) -> dict:
    """A trial's record; a worker lost while running it is a crashed trial."""
    try:
        return fut.result()
    except Exception as e:  # noqa: BLE001 -- KilledWorker and the like: reported, not lost
        return {"key": t.key, "class": t.trial_class, "seed": t.seed, "outcome": "FAILED",
                "cause": "crash", "error": f"{type(e).__name__}: {e}", "unsafe": False,
                "faults": None}


def _bar(progress: bool | None, total: int, initial: int):
    if progress is None:
        progress = sys.stderr.isatty()
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="trial", file=sys.stderr,
                dynamic_ncols=True)
