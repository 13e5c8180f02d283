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
