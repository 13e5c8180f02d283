"""The closed loop's vectorized checks give what their one-at-a-time forms gave (the
references below are the loops they replaced): occupancy cells, the first footprint hit, the
first logged contact."""

from __future__ import annotations

import numpy as np
import pytest

from docking.dynamics import NX, PSI, X, Y
from models.frames import Pose2
from models.polygons import convex_polygons_intersect
from models.vehicle import load_vehicle
from sim.closed_loop import clearance
from sim.closed_loop.outcome import first_contact, scene_obstacles
from sim.closed_loop.scenario import random_docking_scenario


def _merge_rows(cells: np.ndarray, ij: np.ndarray, t: float) -> np.ndarray:
    """add_scan's merge with numpy's row-wise unique (the form before the 1-D keys)."""
    new = np.unique(ij, axis=0)
    new = np.c_[new, np.ones(len(new)), np.full(len(new), t)]
    both = np.concatenate([cells, new]) if len(cells) else new
    keys, inv = np.unique(both[:, :2], axis=0, return_inverse=True)
    inv = inv.ravel()
    last = np.full(len(keys), -np.inf)
    np.maximum.at(last, inv, both[:, 3])
    return np.c_[keys, np.bincount(inv, weights=both[:, 2]), last]


def test_cell_keys_merge_as_rows():
    rng = np.random.default_rng(0)
    ref = np.zeros((0, 4))
    for k in range(30):
        ij = np.floor(rng.normal(0, 30, (300, 2)) - 40 * (k % 3))
        ref = _merge_rows(ref, ij, 0.08 * k)
        keys = clearance._cell_keys(ref[:, :2])
        assert (np.diff(keys) > 0).all()  # the rows' order, no duplicates
        np.testing.assert_array_equal(clearance._cell_rows(keys), ref[:, :2])
    both = np.r_[ref[:, :2], [[-5.0, 7.0], [-5.0, -7.0], [5.0, -7.0]]]
    k = clearance._cell_keys(both)
    np.testing.assert_array_equal(clearance._cell_rows(np.unique(k)), np.unique(both, axis=0))


def _first_hit_loop(points, poses, boxes):
    for k, (x, y, yaw) in enumerate(poses):
        c, s = np.cos(yaw), np.sin(yaw)
        d = points - np.array([x, y])
        xv, yv = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        for name, (x0, x1, y0, y1) in boxes:
            inside = (xv > x0) & (xv < x1) & (yv > y0) & (yv < y1)
            if inside.any():
                return k, name, points[int(np.argmax(inside))]
    return None


def test_first_hit_as_one_pose_at_a_time():
    boxes = clearance.footprint_boxes(load_vehicle("reference-forklift"), 0.06)
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(300):
        n = int(rng.integers(1, 40))
        pts = rng.uniform(-6, 6, (int(rng.integers(1, 50)), 2))
        poses = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(-3, 3, n)]
        a, b = _first_hit_loop(pts, poses, boxes), clearance.first_hit(pts, poses, boxes)
        assert (a is None) == (b is None)
        if a is not None:
            hits += 1
            assert a[:2] == b[:2] and (a[2] == b[2]).all()
    assert 50 < hits < 300
    assert clearance.first_hit(np.zeros((0, 2)), poses, boxes) is None


def _first_contact_loop(scene, spec, times, states):
    obs = scene_obstacles(scene)
    body = np.asarray(spec.body_outline, dtype=float)
    forks = spec.fork_polygons()
    parts = [("body", body, False)] + [(f"fork{i}", f, True) for i, f in enumerate(forks)]
    r_truck = float(np.max(np.hypot(*np.concatenate([body] + forks).T)))
    for t, z in zip(times, states, strict=True):
        X_WV = Pose2(z[X], z[Y], z[PSI])
        p = X_WV.translation()
        near = [o for o in obs if np.hypot(*(o.centre - p)) < o.radius + r_truck]
        for name, poly_V, is_fork in parts:
            poly = X_WV @ poly_V
            for o in near:
                if is_fork and o.label.startswith("pallet") and not o.fork_height:
                    continue
                if convex_polygons_intersect(poly, o.poly):
                    return {"time": float(t), "part": name, "object": o.label}
    return None


@pytest.mark.parametrize("lateral", [0.0, 0.09, 0.3])
def test_first_contact_as_one_sample_at_a_time(lateral):
    spec = load_vehicle("reference-forklift")
    sc = random_docking_scenario(3, spec, distance=(2.0, 2.0), lateral=0.0, yaw_deg=0.0)
    X_WP = sc.scene.pallets[0].X_WP
    # a straight drive into the pallet, `lateral` m off its axis, to the docked pose
    xs = np.linspace(-4.0, -0.02, 200) - spec.forks.heel_x
    states = np.zeros((len(xs), NX))
    for k, x in enumerate(xs):
        X_WV = X_WP @ Pose2(x, lateral, 0.0)
        states[k, [X, Y, PSI]] = X_WV.x, X_WV.y, X_WV.yaw
    times = 0.02 * np.arange(len(xs))
    ref = _first_contact_loop(sc.scene, spec, times, states)
    assert first_contact(sc.scene, spec, times, states) == ref
    assert (ref is None) == (lateral == 0.0)
