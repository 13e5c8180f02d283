"""Runs that reproduce: the same scenario and seed give byte-identical exports and the same
summary (deterministic solve budgets: iteration counts and modelled compute time); the
exported run reads back with its version checked; simulate --json is one JSON document."""

from __future__ import annotations

import json

import pytest

from docking.profile import ProfileFormatError
from sim.cli import main
from sim.closed_loop.export import read_run

ARGS = ["simulate", "--no-meshcat", "--scenario", "single-pallet", "--seed", "3", "--json",
        "--config-text", "controller: {timeout: 40.0}"]


@pytest.mark.slow
def test_same_scene_and_seed_give_identical_exports(tmp_path, capsys):
    docs = []
    for k in range(2):
        (tmp_path / f"r{k}").mkdir()
        out = tmp_path / f"r{k}" / "run.csv"
        rc = main(ARGS + ["--export", str(out)])
        captured = capsys.readouterr()
        doc = json.loads(captured.out)  # stdout is one JSON document, nothing else
        assert rc == (0 if doc["verdict"] == "DOCKED" else 1)
        assert "scenario:" in captured.err and "scenario:" not in captured.out
        assert "NaN" not in captured.out
        docs.append(doc)
    a, b = (tmp_path / "r0/run.csv").read_bytes(), (tmp_path / "r1/run.csv").read_bytes()
    assert a == b and len(a) > 10_000
    assert (tmp_path / "r0/run.json").read_bytes() == (tmp_path / "r1/run.json").read_bytes()
    for d in docs:
        d.pop("machine")
    assert docs[0] == docs[1]
    assert docs[0]["verdict"] == "DOCKED", docs[0]["line"]
    # the export converts to one JSON document and back, the reader checks the version
    js = tmp_path / "run.json"
    assert main(["export", "--run", str(tmp_path / "r0/run.csv"), "--format", "json",
                 "--out", str(js)]) == 0
    cols, meta = read_run(js)
    cols0, _ = read_run(tmp_path / "r0/run.csv")
    assert set(cols) == set(cols0) and (cols["t"] == cols0["t"]).all()
    meta["version"] = 1
    old = tmp_path / "old.json"
    old.write_text(json.dumps({**meta, "data": {}}))
    with pytest.raises(ProfileFormatError, match="version 1"):
        read_run(old)
    assert main(["export", "--run", str(old), "--out", str(tmp_path / "x.csv")]) == 2
