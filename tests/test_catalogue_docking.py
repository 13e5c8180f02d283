"""Every catalogue scene, run as ``rlpf-dock simulate`` runs it by default: docked, or refused
safely with a typed reason; never a contact, never a wrong pallet, never a timeout."""

from __future__ import annotations

import pytest

from sim.bench.docking import catalogue_trial
from sim.closed_loop.controller import Refusal
from sim.scenarios import scenario_names


@pytest.mark.slow
@pytest.mark.parametrize("name", scenario_names())
def test_catalogue_scene_docks_or_refuses_safely(name):
    r = catalogue_trial(name)
    assert r["contact"] is None, r["line"]
    assert r["verdict"] in ("DOCKED", "REFUSED"), (r["line"], r["events"])
    if r["verdict"] == "REFUSED":
        assert Refusal(r["refusal"]) in Refusal  # a typed reason
    else:
        assert abs(r["lat_ins"]) < 10.0 and abs(r["head_ins"]) < 1.0, r
