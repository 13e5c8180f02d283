"""Known-answer tests of the forklift model (models/vehicle.py, docking/dynamics.py)."""

from __future__ import annotations

import numpy as np
import pydrake.symbolic as sym
import pytest
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from docking.dynamics import (
    DELTA,
    FYFL,
    FYFR,
    FYR,
    NU,
    NX,
    PSI,
    STATE_NAMES,
    ForkliftPlant,
    R,
    U,
    V,
    X,
    Y,
    dynamics_components,
    kinematic_state,
    magic_formula,
    steady_tire_forces,
    vehicle_dynamics,
)
from docking.scalar import Jet
from models.errors import ModelError, UnknownModelError
from models.vehicle import load_vehicle, vehicle_from_dict, vehicle_names


def simulate(params, z0, w, t_end, accuracy=1e-8):
    builder = DiagramBuilder()
    plant = builder.AddSystem(ForkliftPlant(params))
    src = builder.AddSystem(ConstantVectorSource(np.asarray(w, dtype=float)))
    builder.Connect(src.get_output_port(), plant.get_input_port(0))
    sim = Simulator(builder.Build())
    ctx = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    ctx.SetContinuousState(np.asarray(z0, dtype=float))
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    sim.AdvanceTo(t_end)
    return ctx.get_continuous_state_vector().CopyToVector()


def _eval(exprs: np.ndarray, env: dict) -> np.ndarray:
    return np.array([[e.Evaluate(env) for e in row] for row in exprs])


def test_load_reference_forklift(spec):
    assert "reference-forklift" in vehicle_names()
    assert load_vehicle("forklift") == spec
    assert spec.forks.tip_x == pytest.approx(spec.forks.heel_x + spec.forks.length)
    assert 0 < spec.com_x < spec.wheelbase < spec.forks.heel_x
    rear, front = spec.static_loads
    assert rear + 2 * front == pytest.approx(spec.mass * 9.81)
    assert len(spec.body_outline) >= 3


def test_vehicle_errors(spec):
    with pytest.raises(UnknownModelError):
        load_vehicle("no-such-truck")
    d = spec.as_dict()
    bad = {**_yaml_like(d), "mass": -1.0}
    with pytest.raises(ModelError):
        vehicle_from_dict(bad, "bad")
    missing = _yaml_like(d)
    del missing["tires"]
    with pytest.raises(ModelError):
        vehicle_from_dict(missing, "bad")


def _yaml_like(d: dict) -> dict:
    """A VehicleSpec dict back in the YAML file's layout."""
    return {
        "name": d["name"], "mass": d["mass"], "yaw_inertia": d["yaw_inertia"],
        "com_x": d["com_x"], "com_height": d["com_height"], "wheelbase": d["wheelbase"],
        "front_track": d["front_track"], "forks": dict(d["forks"]),
        "body_outline": [list(p) for p in d["body_outline"]],
        "steer": {"delta_max": d["delta_max"], "rate_max": d["steer_rate_max"],
                  "tau": d["tau_delta"]},
        "longitudinal": {k: d[k] for k in ("speed_max", "docking_speed_max", "accel_max",
                                           "decel_max", "lateral_accel_max")},
        "tires": dict(d["tires"]),
    }


def test_straight_line_at_constant_speed(params):
    z0 = np.zeros(NX)
    z0[U] = 1.2
    zf = simulate(params, z0, [0.0, 0.0], 5.0)
    assert zf[X] == pytest.approx(6.0, abs=1e-9)
    assert zf[U] == pytest.approx(1.2, abs=1e-12)
    for i in (Y, PSI, V, R, FYR, FYFR, FYFL, DELTA):
        assert abs(zf[i]) < 1e-12


@pytest.mark.parametrize("delta", [0.03, -0.06])
def test_steady_turn_radius_matches_kinematics(params, delta):
    """Small steer, low speed: the rear wheel circles with R = L / sin(delta), turning right for
    a positive (left) rear steer angle, and v = -r L (no lateral slip at the front axle)."""
    z0 = kinematic_state(0.0, 0.0, 0.0, 0.5, delta, params)
    zf = simulate(params, z0, [0.0, 0.0], 15.0)
    radius = np.hypot(zf[U], zf[V]) / abs(zf[R])
    assert radius == pytest.approx(params.wheelbase / np.sin(abs(delta)), rel=2e-3)
    assert np.sign(zf[R]) == -np.sign(delta)
    assert zf[V] == pytest.approx(-zf[R] * params.wheelbase, abs=2e-3 * abs(zf[V]) + 1e-6)


def test_lateral_force_saturates_at_pacejka_peak(spec, params):
    fz = 7000.0
    alpha = np.linspace(0.0, 1.5, 3001)
    f = magic_formula(alpha, fz, params)
    peak = params.mu * fz
    assert np.max(f) == pytest.approx(peak, rel=1e-5)
    assert np.all(np.abs(f) <= peak * (1 + 1e-12))
    i = int(np.argmax(f))
    assert 0 < alpha[i] < 0.5 and np.all(np.diff(f[:i]) > 0)  # rises to the peak, then falls
    assert magic_formula(-0.2, fz, params) == pytest.approx(-magic_formula(0.2, fz, params))
    # slope at the origin: cornering stiffness B C D
    assert (magic_formula(1e-6, fz, params) / 1e-6) == pytest.approx(
        params.B * params.C * peak, rel=1e-6)
    # in the vehicle: a large side slip drives the relaxed force to (almost) the peak, never above
    z = np.zeros(NX)
    z[U], z[V] = 0.5, 3.0
    fr, ffr, ffl = steady_tire_forces(z, np.zeros(NU), params)
    rear_load = spec.static_loads[0]
    assert -params.mu * rear_load <= fr < -0.9 * params.mu * rear_load
    zf = simulate(params, np.r_[z[:6], fr, ffr, ffl, 0.0, 0.0], [0.0, 0.0], 0.0)
    assert abs(zf[FYR]) <= params.mu * rear_load


def test_scalar_generic_equations_agree(params):
    rng = np.random.default_rng(3)
    z = kinematic_state(0.3, -0.2, 0.4, 0.8, 0.25, params) + rng.normal(0, 0.05, NX)
    w = np.array([0.3, 800.0])
    f = vehicle_dynamics(z, w, params)
    assert f.dtype == float and f.shape == (NX,)
    # AutoDiffXd
    ad = InitializeAutoDiff(np.r_[z, w]).ravel()
    fa = vehicle_dynamics(ad[:NX], ad[NX:], params)
    np.testing.assert_allclose(ExtractValue(fa).ravel(), f, rtol=1e-14, atol=1e-10)
    J = ExtractGradient(fa)
    # symbolic
    zs = np.array([sym.Variable(n) for n in STATE_NAMES])
    ws = np.array([sym.Variable("vdc"), sym.Variable("fx")])
    fs = vehicle_dynamics(zs, ws, params)
    env = {**dict(zip(zs, z, strict=True)), **dict(zip(ws, w, strict=True))}
    np.testing.assert_allclose([e.Evaluate(env) for e in fs], f, rtol=1e-12, atol=1e-9)
    Js = sym.Jacobian(fs, np.r_[zs, ws])
    np.testing.assert_allclose(_eval(Js, env), J, rtol=1e-9,
                               atol=1e-7)
    # vectorized floats and the Jet
    P = 3
    zz = np.tile(z, (P, 1)).T
    ww = np.tile(w, (P, 1)).T
    np.testing.assert_allclose(vehicle_dynamics(zz, ww, params)[:, 1], f)
    seeds = Jet.seeds(np.tile(np.r_[z, w], (P, 1)))
    comps = dynamics_components(seeds[:NX], seeds[NX:], params)
    np.testing.assert_allclose(np.stack([c.g[2] for c in comps]), J, rtol=1e-9, atol=1e-7)


def test_standstill_is_regular(params):
    """No 0/0 at standstill: values and derivatives are finite, also symbolically."""
    z = np.zeros(NX)
    f = vehicle_dynamics(z, np.zeros(NU), params)
    assert np.all(np.isfinite(f)) and np.allclose(f, 0.0)
    ad = InitializeAutoDiff(np.zeros(NX + NU)).ravel()
    assert np.all(np.isfinite(ExtractGradient(vehicle_dynamics(ad[:NX], ad[NX:], params))))
    zs = np.array([sym.Variable(n) for n in STATE_NAMES])
    ws = np.array([sym.Variable("vdc"), sym.Variable("fx")])
    Js = sym.Jacobian(vehicle_dynamics(zs, ws, params), np.r_[zs, ws])
    env = {v: 0.0 for v in np.r_[zs, ws]}
    assert np.all(np.isfinite(_eval(Js, env)))


def test_steer_lag(params):
    """tau dv/dt + v = v_cmd: the steer rate reaches 1 - 1/e of a step after tau."""
    z0 = np.zeros(NX)
    z0[U] = 0.5
    zf = simulate(params, z0, [0.5, 0.0], params.tau_delta)
    assert zf[10] == pytest.approx(0.5 * (1 - np.exp(-1.0)), rel=1e-6)
