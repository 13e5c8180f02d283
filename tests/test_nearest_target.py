"""A target named "the nearest pallet": the filter acquires the nearest pallet it sees, only
when the next is clearly farther; a rival seen later about as near makes the target
ambiguous; the closed loop docks into the nearest, or refuses with a typed reason."""

from __future__ import annotations

import numpy as np
import pytest

from sim.closed_loop.config import FilterConfig
from sim.closed_loop.pose_filter import PalletPoseFilter

R = np.diag([0.01 ** 2, 0.01 ** 2, np.radians(0.5) ** 2])
TIP = np.zeros(2)  # the fork tips at the origin of O


def _pallet(d: float, y: float) -> np.ndarray:
    """A pallet whose face centre is d m from the tips, y m to the side."""
    return np.array([np.sqrt(d * d - y * y), y, 0.0])


def test_the_nearest_clearly_nearer_pallet_is_acquired():
    cfg = FilterConfig()
    f = PalletPoseFilter(None, cfg)
    near, far = _pallet(3.0, -0.6), _pallet(3.0 + cfg.nearest_margin + 0.1, 0.7)
    assert not f.est.acquired
    for k in range(cfg.acquire_scans - 1):
        f.step([(far, R, 1.0), (near, R, 1.0)], 0.1 * k, TIP)
        assert not f.est.acquired  # (the choice waits for acquire_scans scans)
    f.step([(near, R, 1.0), (far, R, 1.0)], 0.5, TIP)
    assert f.est.acquired and f.est.n_used == 1
    np.testing.assert_allclose(f.est.mean, near)
    # from then on it is tracked as a named target: the far one is never fused
    f.step([(far, R, 1.0)], 0.6, TIP)
    assert f.est.n_used == 1 and np.allclose(f.est.mean, near)


def test_two_pallets_about_as_near_are_ambiguous():
    cfg = FilterConfig()
    f = PalletPoseFilter(None, cfg)
    a, b = _pallet(3.0, -0.6), _pallet(3.0 + 0.5 * cfg.nearest_margin, 0.6)
    for k in range(cfg.acquire_scans + 4):
        f.step([(a, R, 1.0), (b, R, 1.0)], 0.1 * k, TIP)
    assert not f.est.acquired and f.est.ambiguous_in_row == 5 and f.est.n_used == 0
    # a pallet seen once only (at range) does not count yet, and farther ones do not matter
    g = PalletPoseFilter(None, cfg)
    for k in range(cfg.acquire_scans):
        g.step([(a, R, 1.0)], 0.1 * k, TIP)
    assert g.est.acquired


def test_a_rival_seen_later_about_as_near_makes_the_target_ambiguous():
    """At range only one of two equally near pallets was seen, and it was acquired; the
    other, detected on the way about as near from where the choice was made, makes every
    scan ambiguous from its second detection (the controller stops and refuses)."""
    cfg = FilterConfig()
    f = PalletPoseFilter(None, cfg)
    a, b = _pallet(6.0, -0.6), _pallet(6.1, 0.6)
    for k in range(cfg.acquire_scans):
        f.step([(a, R, 1.0)], 0.1 * k, TIP)
    assert f.est.acquired
    f.step([(a, R, 1.0), (b, R, 1.0)], 1.0, TIP)
    assert f.est.ambiguous_in_row == 0 and f.est.n_used == 2  # one sighting: fused on
    for k in range(3):
        f.step([(a, R, 1.0), (b, R, 1.0)], 1.1 + 0.1 * k, TIP)
        f.step([(a, R, 1.0)], 1.15 + 0.1 * k, TIP)  # also the scans it is not seen in
    assert f.est.ambiguous_in_row == 6 and f.est.n_used == 2
    # a pallet clearly farther than the target is no rival
    g = PalletPoseFilter(None, cfg)
    for k in range(cfg.acquire_scans):
        g.step([(a, R, 1.0)], 0.1 * k, TIP)
    for k in range(4):
        g.step([(a, R, 1.0), (_pallet(7.0, 0.8), R, 1.0)], 1.0 + 0.1 * k, TIP)
    assert g.est.ambiguous_in_row == 0 and g.est.n_used == 5


def test_cli_target_nearest(spec):
    import argparse

    from sim.cli.simulate import add_run_arguments, setup_run

    p = argparse.ArgumentParser()
    add_run_arguments(p)
    _, _, sc = setup_run(p.parse_args(["--scenario", "docking-bench", "--seed", "1",
                                       "--target", "nearest"]))
    assert sc.target_nearest and sc.target == 0 and "nearest" in sc.description


@pytest.mark.slow
def test_closed_loop_docks_into_the_nearest_or_refuses(spec):
    """Bench row2 seed 1 (the nearer pallet 0.67 m nearer than the other): docked into it;
    the two-pallets scene of seed 1 (0.13 m apart): refused, target_ambiguous."""
    from sim.closed_loop.config import ControllerConfig, RunConfig
    from sim.closed_loop.diagram import build_closed_loop, run_closed_loop
    from sim.closed_loop.scenario import docking_scenario, name_nearest

    out = {}
    for name in ("docking-bench", "two-pallets"):
        sc = name_nearest(docking_scenario(name, 1, spec), spec)
        res = run_closed_loop(build_closed_loop(sc, ControllerConfig(), RunConfig(
            seed=1, param_error=0.2)), timeout=40.0)
        out[name] = res.summary()
    assert out["docking-bench"]["verdict"] == "DOCKED", out["docking-bench"]["line"]
    s = out["two-pallets"]
    assert s["verdict"] == "REFUSED" and s["refusal"] == "target_ambiguous", s["line"]
