"""The compiled fit kernels (rlpf.kernels) against their numpy references, and the affine
block-outline map of a family against the direct construction."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.frames import Pose2
from models.pallet_family import SEARCHED, family_face_names, find_family_face
from rlpf import kernels
from rlpf.design import DesignSpace, _key
from rlpf.fit import robust_cost, robust_costs
from rlpf.geometry import (
    predicted_ranges,
    predicted_ranges_batch,
    predicted_ranges_batch_numpy,
    predicted_ranges_numpy,
)

SPACE = DesignSpace.of(find_family_face("block-1200x800-800"), 0.06)
pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba not available")


@settings(max_examples=300, deadline=None)
@given(st.floats(0.3, 6.0), st.floats(-3.0, 3.0), st.floats(-np.pi, np.pi),
       st.floats(-2.0, 2.0), st.integers(1, 80))
def test_compiled_ranges_equal_numpy(x, y, yaw, a0, n):
    segs = SPACE.segments(())
    X = Pose2(x, y, yaw)
    a = a0 + np.linspace(0.0, 0.6, n)
    r1, h1 = predicted_ranges(segs, X, a)
    r2, h2 = predicted_ranges_numpy(segs, X, a)
    assert np.array_equal(r1, r2) and np.array_equal(h1, h2)
    assert np.isfinite(r1).any() or not np.isfinite(r2).any()


def test_compiled_batch_and_costs_equal_numpy():
    rng = np.random.default_rng(4)
    rg = SPACE.family.family.ranges
    designs = [{k: float(rng.uniform(rg[k].lo, rg[k].hi)) for k in SEARCHED} for _ in range(7)]
    segs = SPACE.segments_of(designs)
    a = np.linspace(-0.25, 0.25, 50)
    X = Pose2(2.7, 0.2, 0.15)
    assert np.array_equal(predicted_ranges_batch(segs, X, a),
                          predicted_ranges_batch_numpy(segs, X, a))
    meas = predicted_ranges_numpy(segs[0], X, a)[0] + rng.normal(0, 0.01, len(a))
    meas[::9] = np.inf
    fast = robust_costs(X.to_array(), segs, a, meas, 0.03)
    single = [robust_cost(X.to_array(), s, a, meas, 0.03) for s in segs]
    with kernels.disabled():
        ref = robust_costs(X.to_array(), segs, a, meas, 0.03)
        ref1 = robust_cost(X.to_array(), segs[0], a, meas, 0.03)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(single, fast, rtol=0, atol=1e-12)
    assert abs(single[0] - ref1) < 1e-12 and fast[0] < fast[1:].max()


@pytest.mark.parametrize("name", family_face_names())
def test_affine_outlines_equal_direct(name):
    space = DesignSpace.of(find_family_face(name), 0.06)
    assert space._affine() is not None
    rng = np.random.default_rng(1)
    rg = space.family.family.ranges
    for _ in range(20):
        d = {k: float(rng.uniform(rg[k].lo, rg[k].hi)) for k in SEARCHED}
        direct = space._direct_segments(_key(d))
        np.testing.assert_allclose(space.segments(_key(d)), direct, rtol=0, atol=1e-12)


def _scan_of(X: Pose2, seed: int):
    """A noisy synthetic scan (S300-like 0.5 deg beams) of the family's nominal outline at X,
    a wall behind it."""
    rng = np.random.default_rng(seed)
    a = np.radians(np.arange(-60.0, 60.0, 0.5))
    r = predicted_ranges_numpy(SPACE.segments(()), X, a)[0]
    r = np.where(np.isfinite(r), r, 6.0) + rng.normal(0.0, 0.01, len(a))
    r[rng.random(len(a)) < 0.05] = np.inf
    return a, r


@pytest.mark.parametrize("seed", range(6))
def test_compiled_refine_equals_numpy(seed):
    """The compiled refine (sector, compass search, Gauss-Newton, silhouette information)
    lands where the numpy reference does, with the same inliers and covariance."""
    from rlpf.fit import refine
    from rlpf.geometry import sector

    rng = np.random.default_rng(100 + seed)
    X = Pose2(rng.uniform(1.5, 4.0), rng.uniform(-1.0, 1.0), rng.uniform(-0.4, 0.4))
    a, r = _scan_of(X, seed)
    segs = SPACE.segments(())
    X0 = X @ Pose2(0.02, -0.03, np.radians(1.5))
    fast = refine(segs, r, a, X0, 0.01, coarse_scales=(), final_scale=0.03)
    valid = np.isfinite(r)
    s1 = sector(segs, X, a, valid)
    with kernels.disabled():
        ref = refine(segs, r, a, X0, 0.01, coarse_scales=(), final_scale=0.03)
        s2 = sector(segs, X, a, valid)
    assert np.array_equal(s1, s2) and len(s1) > 10
    np.testing.assert_allclose(fast.X_LP.to_array(), ref.X_LP.to_array(), rtol=0, atol=1e-9)
    assert (fast.n_inliers, fast.n_beams, fast.evaluations) == (
        ref.n_inliers, ref.n_beams, ref.evaluations)
    np.testing.assert_allclose(fast.covariance, ref.covariance, rtol=1e-7, atol=1e-14)
    assert abs(fast.X_LP.x - X.x) < 0.02 and abs(fast.X_LP.yaw - X.yaw) < np.radians(1.0)


@pytest.mark.parametrize("X", [Pose2(0.35, 0.0, 0.0), Pose2(0.5, 0.9, 1.2),
                               Pose2(2.0, -0.5, np.pi - 0.1), Pose2(-1.5, 0.2, 0.3)])
def test_culled_cast_equals_numpy_near_and_wide(X):
    """The compiled cast skips edges whose bearing interval a beam lies outside
    (``kernels._cast_setup``); near the laser, off to the side and behind it (where it culls
    nothing or only some beams) it gives the numpy reference's ranges and hits over the whole
    circle of beams."""
    a = np.linspace(-np.pi, np.pi, 3601)
    r1, h1 = predicted_ranges(SPACE.segments(()), X, a)
    r2, h2 = predicted_ranges_numpy(SPACE.segments(()), X, a)
    assert np.array_equal(r1, r2) and np.array_equal(h1, h2) and np.isfinite(r1).sum() > 20


def _design_case(seed: int, half_fov_deg: float):
    """(rng, ranges of the family, a pose X, a true design, beam angles, noise-free ranges) of
    a random family pallet seen from the origin (the same draws in the same order)."""
    rng = np.random.default_rng(seed)
    rg = SPACE.family.family.ranges
    X = Pose2(rng.uniform(2.0, 4.0), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3))
    true = {k: float(rng.uniform(rg[k].lo, rg[k].hi)) for k in SEARCHED}
    a = np.radians(np.arange(-half_fov_deg, half_fov_deg, 0.5))
    return rng, rg, X, true, a, predicted_ranges_numpy(SPACE.segments(_key(true)), X, a)[0]


@pytest.mark.parametrize("seed", range(12))
def test_compiled_design_search_equals_reference(seed):
    """The compiled coordinate search of the design (``_estimate_compiled``: one call per pass
    over the parameters, costs abandoned once they cannot win) returns the reference's design,
    cost and pose exactly (the reference's batched costs are the compiled ones too)."""
    rng, rg, X, true, a, r = _design_case(300 + seed, 60.0)
    r = np.where(np.isfinite(r), r, 6.0) + rng.normal(0.0, 0.01, len(a))
    X0 = X @ Pose2(rng.normal(0, 0.01), rng.normal(0, 0.02), rng.normal(0, 0.01))
    cur = {k: rg[k].nominal for k in SEARCHED}
    best = robust_cost(X0.to_array(), SPACE.segments(_key(cur)), a, r, 0.03)
    fast = SPACE._estimate_compiled(dict(cur), X0, best, a, r, 0.03)
    ref = SPACE._estimate_reference(dict(cur), X0, best, a, r, 0.03)
    assert fast == ref and fast[1] < best and fast[0] != _key(cur)
    with kernels.disabled():  # the numpy casts: the same search up to rounding
        slow = SPACE._estimate_reference(dict(cur), X0, best, a, r, 0.03)
    assert slow[0] == fast[0] and abs(slow[1] - fast[1]) < 1e-9


@pytest.mark.parametrize("seed", range(8))
def test_compiled_polish_equals_reference(seed):
    """The compiled joint pose-design polish (``rlpf.design_kernels``) takes the reference's
    steps (``polish_reference``): the same design (rounded to 0.1 mm) and the pose to
    rounding, on a scan with no-returns and ignored beams."""
    from rlpf.design import polish, polish_reference

    rng, rg, X, true, a, r = _design_case(500 + seed, 135.0)
    r = np.where(np.isfinite(r), r, np.where(rng.random(len(a)) < 0.5, 6.0, np.inf))
    r = r + rng.normal(0.0, 0.01, len(a))
    r[rng.random(len(a)) < 0.02] = np.nan
    d0 = _key({k: float(np.clip(true[k] + rng.normal(0, 0.01), rg[k].lo, rg[k].hi))
               for k in SEARCHED})
    X0 = X @ Pose2(rng.normal(0, 0.005), rng.normal(0, 0.01), rng.normal(0, 0.005))
    fast = polish(SPACE, d0, X0, r, a, 0.01, 0.03)
    ref = polish_reference(SPACE, d0, X0, r, a, 0.01, 0.03)
    assert fast[1] == ref[1] and fast[1] != d0
    np.testing.assert_allclose(fast[0].to_array(), ref[0].to_array(), rtol=0, atol=1e-12)
    assert fast[0] != X0


@pytest.mark.parametrize("seed", range(4))
def test_compiled_design_covariance_equals_reference(seed, monkeypatch):
    """The design-marginal covariance with the compiled range and corner Jacobians equals the
    numpy Jacobians' (``_compiled_args`` None) to rounding."""
    import rlpf.design as design

    rng = np.random.default_rng(700 + seed)
    rg = SPACE.family.family.ranges
    X = Pose2(rng.uniform(2.0, 4.0), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3))
    d = _key({k: float(rng.uniform(rg[k].lo, rg[k].hi)) for k in SEARCHED})
    a = np.radians(np.arange(-135.0, 135.0, 0.5))
    r = predicted_ranges_numpy(SPACE.segments(d), X, a)[0]
    r = np.where(np.isfinite(r), r, 6.0) + rng.normal(0.0, 0.01, len(a))
    cov, var = design.design_marginal_covariance(SPACE, d, X, r, a, 0.01, 0.03, np.eye(3))
    monkeypatch.setattr(design, "_compiled_args", lambda space, cur: None)
    ref, ref_var = design.design_marginal_covariance(SPACE, d, X, r, a, 0.01, 0.03, np.eye(3))
    np.testing.assert_allclose(cov, ref, rtol=1e-9, atol=0)
    assert var.keys() == ref_var.keys() and len(var) == len(SEARCHED)
    np.testing.assert_allclose([var[k] for k in var], [ref_var[k] for k in var], rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
