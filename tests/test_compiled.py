"""The compiled vehicle kernels (docking.compiled) against the Python evaluation of the same
equations, and the Hessian against differences of the exact Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

from docking import compiled
from docking.collocation import (
    NY,
    NZ,
    contracted_hessian_fd,
    f_and_jac_jet,
)
from docking.dynamics import NX, VehicleParams, travel_rate, vehicle_dynamics


@pytest.fixture(scope="module")
def kern():
    k = compiled.kernels()
    if k is None:
        pytest.skip("no C compiler: the Jet fallback is what runs (tested elsewhere)")
    return k


def _points(rng, P=40):
    """States around docking manoeuvres: forward speeds, small slip, tire forces of kN."""
    y = np.zeros((P, NY))
    y[:, :3] = rng.normal(0.0, 2.0, (P, 3))
    y[:, 3] = rng.uniform(0.0, 1.5, P)
    y[:, 4] = rng.normal(0.0, 0.05, P)
    y[:, 5] = rng.normal(0.0, 0.3, P)
    y[:, 6:9] = rng.normal(0.0, 800.0, (P, 3))
    y[:, 9] = rng.uniform(-1.2, 1.2, P)
    y[:, 10] = rng.normal(0.0, 0.3, P)
    y[:, 11] = rng.normal(0.0, 0.3, P)
    y[:, 12] = rng.normal(0.0, 2000.0, P)
    return y


def test_f_and_jacobian_equal_the_python_evaluation(kern, params):
    rng = np.random.default_rng(1)
    y = _points(rng)
    prm = kern.params_vector(params)
    f, A = kern.f_and_jac(y, prm)
    z = np.c_[y[:, :NX], np.zeros(len(y))]
    f_ref, A_ref = f_and_jac_jet(z, y[:, NX:], params)
    np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-9)
    # the plain evaluation, and the vectorized numpy path of the simulator's equations
    np.testing.assert_allclose(kern.f(y, prm), f, rtol=1e-13, atol=1e-9)
    np.testing.assert_allclose(kern.f(y, prm)[:, :NX], vehicle_dynamics(y[:, :NX].T,
                               y[:, NX:].T, params).T, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(f[:, NX], travel_rate(y[:, :NX].T, params), rtol=1e-12)


def test_parameters_are_inputs_not_constants(kern, params):
    """One library serves every parameter set: a heavier truck gives its own answers."""
    from dataclasses import replace

    rng = np.random.default_rng(2)
    y = _points(rng, 10)
    heavy = replace(params, m=1.3 * params.m, B=0.8 * params.B, tau_delta=0.3)
    f = kern.f(y, kern.params_vector(heavy))
    ref = vehicle_dynamics(y[:, :NX].T, y[:, NX:].T, heavy).T
    np.testing.assert_allclose(f[:, :NX], ref, rtol=1e-12, atol=1e-9)
    assert not np.allclose(f[:, :NX], vehicle_dynamics(y[:, :NX].T, y[:, NX:].T, params).T)


def test_contracted_hessian_is_exact(kern, params):
    """Against central differences of the exact compiled Jacobian (error ~1e-7 relative), and
    closer to them than the forward-difference fallback."""
    rng = np.random.default_rng(3)
    y = _points(rng, 30)
    om = rng.normal(0.0, 1.0, (len(y), NZ))
    prm = kern.params_vector(params)
    H = kern.hessian(y, om, prm)
    assert np.allclose(H, H.transpose(0, 2, 1))
    Hc = np.zeros_like(H)
    for j in range(NY):
        step = 1e-5 * np.maximum(1.0, np.abs(y[:, j]))
        yp, ym = y.copy(), y.copy()
        yp[:, j] += step
        ym[:, j] -= step
        gp = np.einsum("pi,pij->pj", om, kern.f_and_jac(yp, prm)[1])
        gm = np.einsum("pi,pij->pj", om, kern.f_and_jac(ym, prm)[1])
        Hc[:, j, :] = (gp - gm) / (2.0 * step[:, None])
    Hc = 0.5 * (Hc + Hc.transpose(0, 2, 1))
    scale = np.abs(H).max()
    err = np.abs(H - Hc).max() / scale
    assert err < 1e-5
    assert err <= np.abs(contracted_hessian_fd(y, om, params) - Hc).max() / scale
    # x, y (positions) and the linear v_delta, v_delta_cmd have no curvature
    for i in (0, 1, 10, 11):
        assert np.all(H[:, i, :] == 0.0)


def test_disabled_compilation_falls_back_to_jet(monkeypatch, params):
    from docking.collocation import f_and_jac

    monkeypatch.setenv("RLPF_DOCK_NO_COMPILE", "1")
    assert compiled.kernels() is None
    rng = np.random.default_rng(4)
    y = _points(rng, 5)
    z = np.c_[y[:, :NX], np.zeros(len(y))]
    f, A = f_and_jac(z, y[:, NX:], params)
    f_ref, A_ref = f_and_jac_jet(z, y[:, NX:], params)
    np.testing.assert_array_equal(f, f_ref)
    np.testing.assert_array_equal(A, A_ref)


def test_library_is_cached_by_key(kern, monkeypatch):
    """A second build with the same key reuses the file (no compiler run)."""
    monkeypatch.setattr(compiled.subprocess, "run",
                        lambda *a, **k: pytest.fail("recompiled a cached library"))
    cache = kern.path.parent
    assert compiled._build(cache) == kern.path


def test_params_vector_order(params):
    v = compiled.Kernels.params_vector(params)
    assert v.shape == (len(compiled.PARAM_NAMES),)
    assert v[compiled.PARAM_NAMES.index("m")] == params.m
    assert isinstance(params, VehicleParams)
