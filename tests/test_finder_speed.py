"""The laser path's fast paths (issue #11 item 4): each beside its reference, and the later
search passes' pruning (lines of unchanged clusters are not matched again) keeping true pallets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from models.frames import Pose2
from models.pallet import load_pallet
from models.pallet_family import SEARCHED, family_face_names, find_family_face
from models.scanner import load_scanner
from rlpf import kernels
from rlpf.config import FinderConfig
from rlpf.design import DesignSpace, _board_boxes, _key
from rlpf.finder import ACCEPTED, PalletFinder
from rlpf.geometry import (
    point_segment_distance,
    point_segment_distance_numpy,
    predicted_ranges,
)
from rlpf.laserscan import LaserScan
from rlpf.orientations import _next_line, _peak_cells, find_face_lines_local, point_clusters
from rlpf.pcp import coupled_fractions, percentage_of_coupled_points
from sim.world import PalletInstance, Scene, box


def test_compiled_clusters_equal_scipy():
    """Union-find components give scipy.sparse.csgraph's clusters, each ascending."""
    rng = np.random.default_rng(3)
    for _ in range(40):
        p = rng.uniform(0.0, 4.0, (int(rng.integers(2, 300)), 2))
        fast = point_clusters(p, 0.25, 3)
        with kernels.disabled():
            ref = point_clusters(p, 0.25, 3)
        assert len(fast) == len(ref) and all(len(c) >= 3 for c in fast)
        for a, b in zip(fast, ref, strict=True):
            assert np.array_equal(a, b) and np.all(np.diff(a) > 0)


def test_compiled_point_segment_distance_equals_numpy():
    rng = np.random.default_rng(4)
    for _ in range(40):
        p = rng.uniform(-3, 3, (int(rng.integers(1, 100)), 2))
        s = rng.uniform(-3, 3, (int(rng.integers(1, 30)), 2, 2))
        assert np.array_equal(point_segment_distance(p, s), point_segment_distance_numpy(p, s))


def test_compiled_line_suppression_equals_reference():
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(0, 200))
        ti, ci = rng.integers(-15, 15, n), rng.integers(-20, 20, n)
        lim = int(rng.integers(1, 50))
        assert list(kernels.peak_cells(ti, ci, lim)) == _peak_cells(ti, ci, lim)
        near = rng.random((int(rng.integers(1, 50)), int(rng.integers(1, 20)))) < 0.3
        taken = rng.random((near.shape[0], 6)) < 0.3
        args = (int(rng.integers(0, 7)), int(rng.integers(0, near.shape[1])),
                int(rng.integers(1, 6)))
        assert kernels.next_line(near, taken, *args) == _next_line(near, taken, *args)


def test_first_looks_in_one_query_equal_pcp():
    """The pre-check's figures (one tree query for all first looks) are the PCP function's."""
    space = DesignSpace.of(find_family_face("block-1200x800-800"), 0.06)
    designs = [space.segments(d) for d in space.first_looks()]
    a = np.radians(np.arange(-60.0, 60.0, 0.5))
    rng = np.random.default_rng(6)
    for _ in range(10):
        X = Pose2(rng.uniform(1.5, 4.0), rng.uniform(-1, 1), rng.uniform(-0.3, 0.3))
        r = predicted_ranges(designs[0], X, a)[0] + rng.normal(0, 0.01, len(a))
        ok = np.isfinite(r)
        tree = cKDTree(np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], 1))
        X0 = X @ Pose2(0.01, 0.02, 0.01)
        got = coupled_fractions(designs, X0, a, tree, 0.04, 8.0)
        for segs, (pcp, n) in zip(designs, got, strict=True):
            ref = percentage_of_coupled_points(segs, X0, a, tree, 0.04, 8.0, stable_only=False)
            assert (pcp, n) == (ref.pcp, ref.n_simulated) and n > 10


@pytest.mark.parametrize("name", family_face_names())
def test_affine_boards_equal_the_designs_models(name):
    """The free-space gate's boards of a design without building its model are its model's."""
    space = DesignSpace.of(find_family_face(name), 0.06)
    rg = space.family.family.ranges
    rng = np.random.default_rng(7)
    for _ in range(10):
        d = _key({k: float(rng.uniform(rg[k].lo, rg[k].hi)) for k in SEARCHED})
        np.testing.assert_allclose(space.boards(d), _board_boxes(space.model(d)), rtol=0,
                                   atol=1e-12)
    assert space._boards_map is not None  # the affine map holds for the family
    drawing = DesignSpace.of(load_pallet("epal-800"), 0.06)
    assert np.array_equal(drawing.boards(), _board_boxes(drawing.nominal))


def test_later_passes_skip_lines_of_unchanged_clusters():
    """With the cache of an earlier pass, ``new_only`` returns only the lines of clusters
    whose points changed (the others were matched already) and counts the others."""
    cfg = FinderConfig()
    face = np.stack([np.full(40, 2.0), np.r_[np.linspace(-0.4, -0.25, 10),
                                             np.linspace(-0.07, 0.07, 10),
                                             np.linspace(0.25, 0.4, 10),
                                             np.linspace(0.6, 0.7, 10)]], 1)
    other = face + [0.0, 3.0]
    pts = np.vstack([face, other])
    args = (cfg, 0.01, np.radians(0.5), 0.5, 0.3)
    cache: dict = {}
    first = find_face_lines_local(pts, *args, cache=cache, new_only=True)
    assert {len(ln.point_indices) > 0 for ln in first} == {True}
    sides = {bool(pts[ln.point_indices, 1].mean() > 1.5) for ln in first}
    assert sides == {False, True}  # both clusters give lines
    # the second cluster loses a point: only its lines come back
    fewer = np.vstack([face, other[1:]])
    again = find_face_lines_local(fewer, *args, cache=cache, new_only=True)
    assert again and all(fewer[ln.point_indices, 1].mean() > 1.5 for ln in again)
    every = find_face_lines_local(fewer, *args, cache=dict(cache), new_only=False)
    assert len(every) > len(again)


def test_two_pallets_are_both_found_across_passes(monkeypatch):
    """The pruning of later passes keeps true pallets: two pallets side by side, each found,
    as without the pruning (every line matched in every pass)."""
    spec = load_scanner("s300")
    sc = Scene("two", [PalletInstance("epal-800", Pose2(2.5, -0.7, 0.05)),
                       PalletInstance("epal-800", Pose2(3.0, 0.8, -0.1))],
               [box("wall", 5.5, 0, 0, 0.2, 12, 2)])
    scan = LaserScan.from_spec(spec, sc.scan(spec, np.random.default_rng(8))[0])
    import rlpf.finder as finder_module

    counts = []

    def counted(*a, **k):  # lines returned, and those the pass would match unpruned
        out = find_face_lines_local(*a, **k)
        counts.append((len(out), len(find_face_lines_local(
            *a, **{**k, "cache": dict(k["cache"]), "new_only": False}))))
        return out

    monkeypatch.setattr(finder_module, "find_face_lines_local", counted)
    res = PalletFinder(["epal-800"], spec).find(scan)
    assert len(counts) >= 2 and any(n < full for n, full in counts[1:])  # a later pass pruned
    found = sorted((round(d.X_LP.x, 1), round(d.X_LP.y, 1)) for d in res.detections
                   if d.status == ACCEPTED)
    assert found == [(2.5, -0.7), (3.0, 0.8)]

    def every_line(*a, **k):
        return find_face_lines_local(*a, **{**k, "new_only": False})

    monkeypatch.setattr(finder_module, "find_face_lines_local", every_line)
    ref = PalletFinder(["epal-800"], spec).find(scan)
    assert [d.X_LP for d in ref.detections] == [d.X_LP for d in res.detections]
