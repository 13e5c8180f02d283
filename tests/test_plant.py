"""The closed loop's plant: compiled dz/dt equal to the Python equations, the default
integrator against a tight reference integration, the noise state's copies."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from scipy.integrate import solve_ivp

from docking.compiled import kernels
from docking.dynamics import NX, ForkliftPlant, VehicleParams, kinematic_state, vehicle_dynamics
from models.vehicle import load_vehicle
from sim.closed_loop.config import IntegratorConfig
from sim.closed_loop.noise import RngState

PERIOD = 0.02  # s, the controller's tick: the command is constant between ticks


@pytest.fixture(scope="module")
def params() -> VehicleParams:
    return VehicleParams.from_spec(load_vehicle("reference-forklift"))


def _derivatives(plant: ForkliftPlant, z, w) -> np.ndarray:
    ctx = plant.CreateDefaultContext()
    ctx.SetContinuousState(z)
    plant.get_input_port(0).FixValue(ctx, w)
    return plant.EvalTimeDerivatives(ctx).CopyToVector()


def test_compiled_plant_derivatives_equal_the_equations(params):
    if kernels() is None:
        pytest.skip("no compiled kernels (no C compiler)")
    fast, ref = ForkliftPlant(params), ForkliftPlant(params, compiled=False)
    assert fast.compiled and not ref.compiled
    rng = np.random.default_rng(0)
    for _ in range(50):
        z = kinematic_state(*rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi),
                            rng.uniform(-2, 2), rng.uniform(-0.8, 0.8), params)
        z[[4, 5]] += rng.normal(0, 0.1, 2)  # some slip
        z[6:9] += rng.normal(0, 500.0, 3)  # tire forces off their steady values
        z[10] = rng.normal(0, 0.3)
        w = np.array([rng.normal(0, 0.5), rng.normal(0, 2000.0)])
        a, b = _derivatives(fast, z, w), _derivatives(ref, z, w)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b, vehicle_dynamics(z, w, params), rtol=0, atol=0)


def _drive(n: int) -> np.ndarray:
    """A command per controller tick (2, n): accelerate, steer both ways, coast, brake."""
    rng = np.random.default_rng(1)
    t = np.arange(n) * PERIOD
    v_delta = 0.6 * np.sin(2 * np.pi * t / 3.0) + 0.1 * rng.standard_normal(n)
    fx = np.where(t < 2.0, 3000.0, np.where(t < 4.0, 0.0, -2500.0)) \
        + 200.0 * rng.standard_normal(n)
    return np.stack([v_delta, fx])


def test_default_integrator_matches_a_reference_integration(params):
    """The closed loop's default (fixed-step RK5, 10 ms; steps end at each tick) against
    DOP853 at rtol 1e-11 on the Python equations, 6 s of driving under a command held
    between 20 ms ticks: position and yaw within 1e-6 m / rad, speeds 1e-6 m/s, tire
    forces 0.05 N (measured: 4e-10 m, 2e-10 rad, 1e-9 m/s, 2e-4 N)."""
    W = _drive(300)
    z0 = kinematic_state(0.0, 0.0, 0.0, 0.3, 0.0, params)
    ref = [z0]
    for k in range(W.shape[1]):
        s = solve_ivp(lambda _t, z, w=W[:, k]: vehicle_dynamics(z, w, params), (0.0, PERIOD),
                      ref[-1], method="DOP853", rtol=1e-11, atol=1e-11)
        ref.append(s.y[:, -1])
    b = DiagramBuilder()
    plant = b.AddSystem(ForkliftPlant(params))
    src = b.AddSystem(ConstantVectorSource(W[:, 0]))
    b.Connect(src.get_output_port(), plant.get_input_port(0))
    sim = Simulator(b.Build())
    ApplySimulatorConfig(IntegratorConfig().simulator_config(), sim)
    root = sim.get_mutable_context()
    pctx, sctx = plant.GetMyMutableContextFromRoot(root), src.GetMyMutableContextFromRoot(root)
    pctx.SetContinuousState(z0)
    got = [z0]
    for k in range(W.shape[1]):
        src.get_mutable_source_value(sctx).SetFromVector(W[:, k])
        sim.AdvanceTo((k + 1) * PERIOD)
        got.append(pctx.get_continuous_state_vector().CopyToVector())
    err = np.abs(np.array(got) - np.array(ref))
    assert err.shape == (301, NX)
    assert np.max(np.hypot(ref[-1][0], ref[-1][1])) > 3.0  # it did drive somewhere
    assert np.hypot(err[:, 0], err[:, 1]).max() < 1e-6
    assert err[:, 2].max() < 1e-6
    assert err[:, 3:6].max() < 1e-6
    assert err[:, 6:9].max() < 0.05
    assert err[:, 9:].max() < 1e-6
    # fixed steps: at most 10 ms, 7 stages (and a restart per AdvanceTo); the error-controlled
    # RK3 at accuracy 1e-4 of before took 25980 evaluations here
    assert sim.get_integrator().get_num_derivative_evaluations() <= 9 * 600


def test_rng_state_draws_as_its_generator_and_is_its_own_copy():
    g = np.random.default_rng([3, 0x1A5E])
    s = RngState.seeded([3, 0x1A5E])
    assert copy.deepcopy(s) is s and copy.copy(s) is s
    a = g.standard_normal(5)
    h = s.generator()
    np.testing.assert_array_equal(h.standard_normal(5), a)
    s2 = RngState.of(h)
    assert s2 != s
    np.testing.assert_array_equal(s2.generator().uniform(size=3), g.uniform(size=3))
    # drawing from a generator does not change the state it came from
    np.testing.assert_array_equal(s.generator().standard_normal(5), a)
    with pytest.raises(TypeError, match="PCG64"):
        RngState.of(np.random.Generator(np.random.MT19937(0)))


def test_integrator_section_of_the_config():
    from sim.closed_loop.config import ClosedLoopConfigError, load_config

    cfg = load_config(text="integrator: {scheme: runge_kutta3, error_control: true, "
                           "max_step: 0.02}")
    run = cfg.run_config(seed=3)
    assert run.integrator.scheme == "runge_kutta3" and run.integrator.error_control
    assert run.integrator.simulator_config().max_step_size == 0.02
    assert load_config().run_config().integrator == IntegratorConfig()
    with pytest.raises(ClosedLoopConfigError, match="integrator.scheme 'rk4'"):
        load_config(text="integrator: {scheme: rk4}")
    with pytest.raises(ClosedLoopConfigError, match="integrator.max_step"):
        load_config(text="integrator: {max_step: 0.0}")
