"""``rlpf-dock campaign report``: per class the trials, outcomes, failures by cause, the
failure rate with its 95 % Clopper-Pearson upper bound, and the errors at insertion.

The upper bound is one-sided: the largest failure probability p for which seeing at most k
failures in n trials still has a 5 % chance, ``scipy.stats.beta.ppf(0.95, k + 1, n - k)``
(k = 0: 1 - 0.05^(1/n), about 3 / n: 3000 trials without a failure bound p below 0.1 %). It
equals the upper end of the two-sided 90 % exact interval of
``scipy.stats.binomtest(k, n).proportion_ci(0.90, "exact")`` (a test checks both).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from sim.campaign.store import Results, read_results

CONFIDENCE = 0.95


def upper_bound(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided Clopper-Pearson upper bound of a failure probability (k failures in n)."""
    from scipy.stats import beta

    if n <= 0:
        return 1.0
    return 1.0 if k >= n else float(beta.ppf(confidence, k + 1, n - k))


def _pcts(x) -> tuple[float, float, float]:
    x = np.abs(np.asarray([v for v in x if v is not None], dtype=float))
    if x.size == 0:
        return (float("nan"),) * 3
    return float(np.percentile(x, 50)), float(np.percentile(x, 95)), float(np.max(x))


def class_stats(rows: list[dict]) -> list[dict]:
    """Per class (in order of first appearance) and 'all': counts, causes, rate, bound,
    errors at insertion of the docked trials (|lateral| mm, |heading| deg: p50, p95, max)."""
    names = list(dict.fromkeys(r["class"] for r in rows))
    out = []
    for name, rs in [(n, [r for r in rows if r["class"] == n]) for n in names] + [
            ("all", rows)]:
        if not rs or (name == "all" and len(names) < 2):
            continue
        n = len(rs)
        docked = [r for r in rs if r["outcome"] == "DOCKED"]
        failed = [r for r in rs if r["outcome"] == "FAILED"]
        refused = [r for r in rs if r["outcome"] == "REFUSED"]
        k, u = len(failed), sum(bool(r.get("unsafe")) for r in rs)
        out.append({
            "class": name, "trials": n, "docked": len(docked), "refused": len(refused),
            "failed": k, "unsafe": u,
            "refusals": dict(sorted(Counter(r.get("refusal", "") for r in refused).items())),
            "causes": dict(sorted(Counter(r.get("cause", "") for r in failed).items())),
            "failure_rate": k / n, "failure_upper": upper_bound(k, n),
            "unsafe_upper": upper_bound(u, n),
            "lateral_mm": _pcts(r.get("lat_ins") for r in docked),
            "heading_deg": _pcts(r.get("head_ins") for r in docked)})
    return out


def report_text(res: Results, path: str = "") -> str:
    """The report's tables (also printed)."""
    from sim.bench.common import table

    rows = res.rows
    keys = Counter(r["key"] for r in rows)
    twice = [k for k, c in keys.items() if c > 1]
    st = class_stats(rows)
    head = [f"campaign {res.header.get('campaign', '?')}: {len(rows)} trials in {path}"
            + (f" (a torn last line of {res.torn} bytes ignored)" if res.torn else "")
            + (f"; {len(twice)} keys twice: {twice[:5]}" if twice else "")]
    print(head[0], flush=True)
    txt = [head[0], table(
        "Outcome per class",
        ["class", "trials", "docked", "refused (why)", "failed (cause)", "unsafe",
         "failure rate %", "95% upper %", "unsafe 95% upper %"],
        [[s["class"], s["trials"], s["docked"],
          _counts(s["refused"], s["refusals"]), _counts(s["failed"], s["causes"]),
          s["unsafe"], 100.0 * s["failure_rate"], 100.0 * s["failure_upper"],
          100.0 * s["unsafe_upper"]] for s in st],
        note="failure: a FAILED trial (collision, wrong_pallet, timeout, not_inserted, "
             "unsafe_refusal, crash); a refusal is a safe stop with a typed reason; unsafe: "
             "collision, wrong pallet or a refusal while moving. Upper bounds: one-sided 95 % "
             "Clopper-Pearson")]
    txt.append(table(
        "Errors at insertion of the docked trials (absolute)",
        ["class", "docked", "lateral p50 mm", "p95", "max", "heading p50 deg", "p95", "max"],
        [[s["class"], s["docked"], *s["lateral_mm"], *s["heading_deg"]] for s in st]))
    txt.append(_throughput(rows))
    return "\n".join(txt)


def _counts(total: int, by: dict) -> str:
    return f"{total}" + (" (" + ", ".join(f"{k} {v}" for k, v in by.items()) + ")" if by
                         else "")


def _throughput(rows: list[dict]) -> str:
    """Trials per minute over the span of finish times, and the worker time per trial."""
    t = sorted(r["finished_at"] for r in rows if r.get("finished_at") is not None)
    wall = [r["wall_s"] for r in rows if r.get("wall_s") is not None]
    cpu = [r["cpu_s"] for r in rows if r.get("cpu_s") is not None]
    sim = [r["sim_time"] for r in rows if r.get("sim_time") is not None]
    if len(t) < 2 or not wall:
        return ""
    span = t[-1] - t[0]
    txt = (f"\nthroughput: {len(t) - 1} trials in {span:.0f} s between the first and the "
           f"last finish ({60 * (len(t) - 1) / max(span, 1e-9):.1f} trials/min, including "
           f"any pause of an interrupted campaign); worker time per trial median "
           f"{np.median(wall):.1f} s, p95 {np.percentile(wall, 95):.1f} s; "
           f"{sum(sim):.0f} s simulated in {sum(wall):.0f} s of worker time")
    if cpu:
        txt += (f"; CPU time per trial median {np.median(cpu):.1f} s, mean {np.mean(cpu):.1f} s"
                f" ({len(cpu)} trials): {60 / np.mean(cpu):.1f} trials per CPU-minute, "
                f"{120 / np.mean(cpu):.1f} per minute on 2 free cores")
    print(txt, flush=True)
    return txt


def plot_png(rows: list[dict], path: str | Path) -> Path:
    """Failure rate with its upper bound per class, and the insertion errors' spread."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    st = [s for s in class_stats(rows) if s["class"] != "all"]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    x = np.arange(len(st))
    rate = np.array([100 * s["failure_rate"] for s in st])
    up = np.array([100 * s["failure_upper"] for s in st])
    ax[0].bar(x, rate, color="tab:red", label="failure rate")
    ax[0].errorbar(x, rate, yerr=[np.zeros_like(up), up - rate], fmt="none", ecolor="k",
                   capsize=4, label="95 % upper bound")
    ax[0].set_xticks(x, [s["class"] for s in st], rotation=30, ha="right")
    ax[0].set_ylabel("%")
    ax[0].set_title("failures per class (n above)")
    for i, s in enumerate(st):
        ax[0].text(i, up[i], f"n={s['trials']}", ha="center", va="bottom", fontsize=8)
    ax[0].legend(fontsize=8)
    for a, key, unit in ((ax[1], "lat_ins", "lateral error at insertion (mm)"),
                         (ax[2], "head_ins", "heading error at insertion (deg)")):
        data = [[abs(r[key]) for r in rows if r["class"] == s["class"]
                 and r["outcome"] == "DOCKED" and r.get(key) is not None] or [np.nan]
                for s in st]
        a.boxplot(data, whis=(5, 95), showfliers=True)
        a.set_xticks(x + 1, [s["class"] for s in st], rotation=30, ha="right")
        a.set_title(unit + ", whiskers p5-p95")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(path: str | Path, png: str | Path | None = None) -> str:
    res = read_results(path)
    txt = report_text(res, str(path))
    if png is not None:
        plot_png(res.rows, png)
        print(f"wrote {png}", flush=True)
    return txt
