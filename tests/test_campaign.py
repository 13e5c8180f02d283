"""Campaigns (sim/campaign, rlpf-dock campaign): the file, the results store, the report's
statistics, a LocalCluster campaign interrupted and resumed, the contact checker's skip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models.frames import Pose2
from sim.campaign.config import CampaignConfigError, load_campaign
from sim.campaign.report import class_stats, plot_png, report_text, upper_bound
from sim.campaign.runner import campaign_trials, header_of, run_campaign
from sim.campaign.store import ResultsError, ResultsWriter, read_results

TINY = """
name: tiny
classes:
  - {name: random, scenario: "bench:random", trials: 3, timeout: 0.3}
  - name: faulted
    scenario: docking-random
    trials: 2
    first_seed: 4
    timeout: 0.3
    faults: {scan_delay: {min_s: 0.1, max_s: 0.2}, laser_dropout: {bursts: 1}}
"""


def test_campaign_file_seeds_and_errors(tmp_path):
    cfg = load_campaign(text=TINY)
    keys = [t.key for t in campaign_trials(cfg)]
    # round-robin over the classes; bench classes keep their seed mod 5
    assert keys == ["random/0", "faulted/4", "random/5", "faulted/5", "random/10"]
    assert cfg.classes[1].faults.scan_delay.max_s == 0.2
    p = tmp_path / "bad.yaml"
    for text, words in [("name: x\nclasses: []\n", "at least one"),
                        ("classes:\n  - {name: a, scenario: moon}\n", "scenario 'moon'"),
                        ("classes:\n  - {name: a}\n  - {name: a}\n", "used twice"),
                        ("classes:\n  - {name: a, trials: 2.5}\n", "trials"),
                        ("classes:\n  - {name: a, colour: red}\n", "colour")]:
        p.write_text(text)
        with pytest.raises(CampaignConfigError, match=words) as e:
            load_campaign(p)
        assert str(p) in str(e.value)


def test_clopper_pearson_upper_bound():
    from scipy.stats import binomtest

    for k, n in [(0, 3000), (0, 10), (3, 100), (7, 50)]:
        two_sided_90 = binomtest(k, n).proportion_ci(0.90, method="exact").high
        assert upper_bound(k, n) == pytest.approx(two_sided_90, rel=1e-9)
    assert upper_bound(0, 3000) == pytest.approx(1 - 0.05 ** (1 / 3000))
    assert upper_bound(0, 3000) < 0.001 < upper_bound(0, 2900)  # the 3000-trial claim
    assert upper_bound(5, 5) == 1.0


def _row(key, cls, outcome, cause="", lat=None, head=None, **kw):
    return {"key": key, "class": cls, "seed": int(key.split("/")[1]), "outcome": outcome,
            "cause": cause, "refusal": kw.pop("refusal", ""), "lat_ins": lat,
            "head_ins": head, "unsafe": cause in ("collision", "wrong_pallet"), **kw}


def test_report_counts_causes_rates_and_percentiles(tmp_path):
    rows = [_row(f"a/{i}", "a", "DOCKED", lat=float(i), head=-0.1 * i) for i in range(20)]
    rows += [_row("a/20", "a", "FAILED", "timeout"), _row("a/21", "a", "REFUSED",
                                                           refusal="target_lost")]
    rows += [_row("b/0", "b", "FAILED", "collision"), _row("b/1", "b", "DOCKED", lat=-2.0,
                                                           head=0.3)]
    st = {s["class"]: s for s in class_stats(rows)}
    a = st["a"]
    assert (a["trials"], a["docked"], a["failed"], a["refused"]) == (22, 20, 1, 1)
    assert a["causes"] == {"timeout": 1} and a["refusals"] == {"target_lost": 1}
    assert a["failure_rate"] == pytest.approx(1 / 22)
    assert a["failure_upper"] == pytest.approx(upper_bound(1, 22))
    assert a["lateral_mm"] == pytest.approx((np.percentile(range(20), 50),
                                             np.percentile(range(20), 95), 19.0))
    assert st["b"]["unsafe"] == 1 and st["all"]["trials"] == 24
    w = ResultsWriter.create(tmp_path / "r.jsonl", {"campaign": "x", "config": {}})
    for r in rows:
        w.append(r)
    w.close()
    txt = report_text(read_results(tmp_path / "r.jsonl"))
    assert "timeout 1" in txt and "target_lost 1" in txt and "collision 1" in txt
    png = plot_png(rows, tmp_path / "r.png")
    assert png.stat().st_size > 10_000


def test_results_store_torn_line_header_and_bad_lines(tmp_path):
    p = tmp_path / "r.jsonl"
    hdr = {"campaign": "c", "config": {"n": 1}}
    with ResultsWriter.create(p, hdr) as w:
        w.append({"key": "a/1", "x": float("nan")})
    with pytest.raises(ResultsError, match="exists"):
        ResultsWriter.create(p, hdr)
    assert json.loads(p.read_text().splitlines()[1])["x"] is None  # strict JSON
    with open(p, "ab") as fh:
        fh.write(b'{"key": "a/2", "outc')  # a write cut off
    r = read_results(p)
    assert [x["key"] for x in r.rows] == ["a/1"] and r.torn == 20
    with pytest.raises(ResultsError, match="another campaign"):
        ResultsWriter.resume(p, {"campaign": "c", "config": {"n": 2}})
    w, prev = ResultsWriter.resume(p, hdr)
    w.append({"key": "a/3"})
    w.close()
    assert [x["key"] for x in read_results(p).rows] == ["a/1", "a/3"]
    assert read_results(p).torn == 0
    lines = p.read_text().splitlines()
    p.write_text("\n".join([lines[0], lines[1].replace('"key":', '"key"'), lines[2]]) + "\n")
    with pytest.raises(ResultsError, match=r"r\.jsonl:2"):
        read_results(p)


@pytest.mark.slow
def test_local_cluster_campaign_interrupted_and_resumed(tmp_path):
    """A LocalCluster of 2 workers runs a tiny campaign; it is interrupted after 2 trials (as
    Ctrl-C does) while a write is torn; the resume runs exactly the rest: no trial lost or
    repeated, the finished lines untouched, the same trial giving the same record."""
    from distributed import LocalCluster

    cfg = load_campaign(text=TINY)
    out = tmp_path / "results.jsonl"

    def stop_after_two(row, n):
        if n >= 2:
            raise KeyboardInterrupt

    # one cluster for both runs (its workers stay warm), reached by its address: the
    # --scheduler path, the same code as the LocalCluster of --workers
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster:
        addr = cluster.scheduler_address
        r1 = run_campaign(cfg, out, scheduler=addr, progress=False, on_row=stop_after_two)
        assert r1.interrupted and r1.ran == 2 and r1.workers == 2
        first = out.read_bytes()
        with open(out, "ab") as fh:
            fh.write(b'{"key": "random/5", "outcome": "DOC')  # killed mid-write
        r2 = run_campaign(cfg, out, scheduler=addr, progress=False, resume=True)
    assert not r2.interrupted and r2.done_before == 2 and r2.ran == 3
    data = out.read_bytes()
    assert data.startswith(first)
    res = read_results(out)
    keys = [r["key"] for r in res.rows]
    assert sorted(keys) == sorted(t.key for t in campaign_trials(cfg))
    assert len(set(keys)) == len(keys) and res.header == json.loads(json.dumps(
        dict(header_of(cfg), format=1)))
    for r in res.rows:
        assert r["outcome"] in ("DOCKED", "REFUSED", "FAILED") and "cause" in r
        assert r["sim_time"] == pytest.approx(0.3, abs=0.05)
    f = [r for r in res.rows if r["class"] == "faulted"]
    assert all(0.1 <= r["faults"]["delay"] <= 0.2 for r in f)
    r3 = run_campaign(cfg, out, workers=1, progress=False, resume=True)
    assert r3.ran == 0 and out.read_bytes() == data  # nothing left: nothing redone


def test_cli_campaign_user_errors_exit_2(tmp_path, capsys):
    from sim.cli import main

    run = tmp_path / "run.yaml"
    run.write_text(TINY)
    assert main(["campaign", str(run)]) == 2
    assert "--out" in capsys.readouterr().err
    (tmp_path / "r.jsonl").write_text("{}\n")
    assert main(["campaign", str(run), "--out", str(tmp_path / "r.jsonl")]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["campaign", "report", str(tmp_path / "r.jsonl")]) == 2
    assert "not a campaign results header" in capsys.readouterr().err
    assert main(["campaign", "report", str(tmp_path / "none.jsonl")]) == 2
    assert main(["campaign", str(run), "--out", str(tmp_path / "x.jsonl"), "--workers",
                 "0"]) == 2


def test_contact_checker_skips_only_poses_that_cannot_touch(spec):
    """The checker's clearance skip gives the contact a test of every pose gives."""
    from sim.closed_loop.outcome import ContactChecker
    from sim.closed_loop.scenario import bench_scenario

    sc = bench_scenario(1, spec)  # two pallets side by side: wrong pallet and blocks
    X_WP = sc.scene.pallets[1].X_WP
    start = X_WP @ np.array([-4.0, 0.05])
    end = X_WP @ np.array([0.3, 0.05])
    for target in (0, 1):
        fast, full = ContactChecker(sc.scene, spec, target), ContactChecker(sc.scene, spec,
                                                                            target)
        got = want = None
        for k, a in enumerate(np.linspace(0.0, 1.0, 700)):
            p = (1 - a) * start + a * end
            z = np.zeros(11)
            z[0], z[1], z[2] = p[0] - spec.forks.tip_x * np.cos(X_WP.yaw), \
                p[1] - spec.forks.tip_x * np.sin(X_WP.yaw), X_WP.yaw + 0.02
            got = got or fast.check(0.01 * k, z)
            want = want or full._test(0.01 * k, Pose2(z[0], z[1], z[2]))[0]
            if want is not None:
                break
        assert want is not None and got == want
