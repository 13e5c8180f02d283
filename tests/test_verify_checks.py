"""The plan checks (DockingOcp.check_limits, estimate_end_error) and the plan's vectorized
interpolation against their reference implementations (docking/verify.py: Drake's
PiecewisePolynomial, the numpy RK4 loop) on fixed plans: solved ones, and ones altered to
violate each limit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from docking import compiled
from docking.collocation import rk4_foh, rk4_foh_numpy
from docking.dynamics import DELTA, FX, NX, VDCMD, VDELTA, U
from docking.ocp import LIMIT_CHECKS, DockingOcp, OcpSettings
from docking.verify import check_limits_reference, estimate_end_error_reference
from models.frames import Pose2

PROBLEMS = [((0.0, 0.0, 0.15, 0.3), Pose2(5.5, 0.6, 0.1)),
            ((0.0, 0.0, -0.2, 0.0), Pose2(4.8, -0.7, -0.2)),
            ((0.0, 0.0, 0.0, 0.8), Pose2(6.5, 0.2, 0.05))]


@pytest.fixture(scope="module")
def solved(spec):
    """(ocp, plans) at N = 20: three cold plans and a warm re-plan of the last."""
    ocp = DockingOcp(spec, OcpSettings(knots=20))
    plans = [ocp.solve(s, p, warm_start=False) for s, p in PROBLEMS]
    assert all(p.success for p in plans), [p.reason for p in plans]
    z1 = plans[-1].states_at(np.array([0.1]), ocp.params)[0]
    plans.append(ocp.solve(z1, Pose2(6.52, 0.21, 0.05), warm_start=True))
    assert plans[-1].success and plans[-1].warm
    return ocp, plans


def _altered(ocp, plan):
    """Copies of ``plan`` that break each checked limit in turn (and the end pose)."""
    sp = ocp.spec
    out = []
    for col, val in ((DELTA, sp.delta_max + 0.01), (VDELTA, sp.steer_rate_max + 0.01),
                     (U, sp.docking_speed_max + 0.01), (U, -0.01)):
        z = plan.z.copy()
        z[len(z) // 2, col] = val
        out.append(replace(plan, z=z))
    for col, val in ((VDCMD, sp.steer_rate_max + 1e-3), (FX, sp.traction_force_max + 1.0),
                     (FX, -sp.brake_force_max - 1.0)):
        w = plan.w.copy()
        w[len(w) // 3, col] = val
        out.append(replace(plan, w=w))
    z = plan.z.copy()
    z[5, 5] = 2.0 * sp.lateral_accel_max / max(z[5, U], 0.1)  # u r too large
    out.append(replace(plan, z=z))
    z = plan.z.copy()
    z[-1, 0] += 0.05  # the last knot off the engagement pose
    out.append(replace(plan, z=z))
    return out


def test_limit_checks_equal_the_reference(solved):
    ocp, plans = solved
    cases = plans + _altered(ocp, plans[0])
    names = set()
    for plan in cases:
        worst, msg = ocp.check_limits(plan)
        worst_ref, msg_ref = check_limits_reference(ocp, plan)
        assert msg == msg_ref
        assert worst == pytest.approx(worst_ref, rel=1e-9, abs=1e-12)
        names.add(msg.split(" by ")[0])
    # every limit's message was produced (the altered plans exercise all of them)
    assert {f"limit violated: {n}" for n, _ in LIMIT_CHECKS} <= names
    assert "" in names and any(n.startswith("end pose misses") for n in names)


def test_end_error_estimate_equals_the_reference(solved):
    ocp, plans = solved
    for plan in plans + _altered(ocp, plans[1])[:3]:
        est, ref = ocp.estimate_end_error(plan), estimate_end_error_reference(ocp, plan)
        if compiled.kernels() is not None:
            assert est == ref  # the compiled RK4 runs the numpy loop's operations
        else:
            np.testing.assert_allclose(est, ref, rtol=1e-12)


def test_compiled_rk4_equals_the_numpy_loop_bit_for_bit(solved):
    if compiled.kernels() is None:
        pytest.skip("no C compiler: the numpy loop is what runs")
    ocp, plans = solved
    p = plans[0]
    for m in (1, 3, 8):
        h = p.T / (len(p.t) - 1) / m
        a = rk4_foh(p.z[:-1], p.w[:-1], p.w[1:], h, m, ocp.params)
        b = rk4_foh_numpy(p.z[:-1], p.w[:-1], p.w[1:], h, m, ocp.params)
        assert a.shape == (len(p.t) - 1, NX)
        assert np.array_equal(a, b)


def test_vectorized_interpolation_equals_drakes(solved):
    ocp, plans = solved
    rng = np.random.default_rng(0)
    for plan in plans:
        tq = np.r_[plan.t, np.sort(rng.uniform(0.0, plan.T, 200)), 0.0, plan.T]
        ref = plan.state_trajectory(ocp.params).vector_values(tq).T
        scale = np.maximum(1.0, np.abs(ref).max(axis=0))
        np.testing.assert_allclose(plan.states_at(tq, ocp.params) / scale, ref / scale,
                                   rtol=0, atol=1e-12)
        np.testing.assert_array_equal(plan.states_at(plan.t, ocp.params), plan.z[:, :NX])
        np.testing.assert_allclose(plan.inputs_at(tq), plan.input_trajectory().vector_values(
            tq).T, rtol=1e-13, atol=1e-9)


def test_trajectories_are_built_once_per_plan_and_not_pickled(solved):
    import pickle

    ocp, plans = solved
    plan = replace(plans[0])  # a fresh copy: no cached trajectories
    a = plan.state_trajectory(ocp.params)
    assert plan.state_trajectory(ocp.params) is a
    assert plan.input_trajectory() is plan.input_trajectory()
    z = plan.z.copy()
    z[3, U] += 0.05
    moved = replace(plan, z=z)  # other arrays: built anew, with the new values
    b = moved.state_trajectory(ocp.params)
    assert b is not a and b.value(plan.t[3])[U, 0] == pytest.approx(z[3, U], abs=1e-12)
    back = pickle.loads(pickle.dumps(plan))  # Drake's trajectories do not pickle: dropped
    np.testing.assert_allclose(back.state_trajectory(ocp.params).value(1.0), a.value(1.0))
