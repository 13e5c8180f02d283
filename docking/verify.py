"""Checking a plan with Drake's tools: integrate the returned inputs open loop with Drake's
Simulator and the same vehicle equations and compare the end with the engagement pose; the
reference implementations of the plan checks (:meth:`docking.ocp.DockingOcp.check_limits` and
:meth:`~docking.ocp.DockingOcp.estimate_end_error` as they were written first: Drake's
PiecewisePolynomial and a numpy RK4 loop), which the tests hold the fast ones to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource

from docking.collocation import NZ, HermiteSimpson, rk4_foh_numpy
from docking.dynamics import (
    DELTA,
    FX,
    NX,
    PSI,
    VDCMD,
    VDELTA,
    ForkliftPlant,
    R,
    U,
    VehicleParams,
    X,
    Y,
)
from docking.ocp import DockingOcp, DockingPlan, limit_verdict
from models.frames import wrap_angle


@dataclass(frozen=True)
class SimCheck:
    """Open-loop integration of a plan: end errors against the engagement pose."""

    position_error: float  # m
    heading_error: float  # rad
    lateral_error: float  # m, across the pocket axis
    final_state: np.ndarray
    max_abs_delta: float  # rad over the integrated trajectory
    times: np.ndarray
    states: np.ndarray  # (n, 11)


def simulate_plan(plan: DockingPlan, params: VehicleParams, *, accuracy: float = 1e-5,
                  samples: int = 101) -> SimCheck:
    """Integrate the plan's first-order-hold inputs from its start state with Drake's Simulator
    (error-controlled RK3, target ``accuracy``) over [0, T]."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(ForkliftPlant(params))
    src = builder.AddSystem(TrajectorySource(plan.input_trajectory()))
    builder.Connect(src.get_output_port(), plant.get_input_port(0))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    pctx.SetContinuousState(np.asarray(plan.start[:NX], dtype=float))
    integ = sim.get_mutable_integrator()
    integ.set_target_accuracy(accuracy)
    integ.set_maximum_step_size(0.02)
    times = np.linspace(0.0, plan.T, samples)
    states = np.empty((samples, NX))
    sim.Initialize()
    for i, t in enumerate(times):
        if t > ctx.get_time():
            sim.AdvanceTo(float(t))
        states[i] = pctx.get_continuous_state_vector().CopyToVector()
    zf = states[-1]
    tgt = plan.target
    dx, dy = zf[X] - tgt.x, zf[Y] - tgt.y
    lat = -np.sin(tgt.yaw) * dx + np.cos(tgt.yaw) * dy
    return SimCheck(position_error=float(np.hypot(dx, dy)),
                    heading_error=float(abs(wrap_angle(zf[PSI] - tgt.yaw))),
                    lateral_error=float(lat), final_state=zf,
                    max_abs_delta=float(np.max(np.abs(states[:, DELTA]))), times=times,
                    states=states)


def check_limits_reference(ocp: DockingOcp, plan: DockingPlan) -> tuple[float, str]:
    """:meth:`DockingOcp.check_limits` on Drake's PiecewisePolynomial (cubic Hermite states,
    first-order-hold inputs) and one array per limit."""
    sp, N = ocp.spec, ocp.N
    st_traj = plan.state_trajectory(ocp.params)
    in_traj = plan.input_trajectory()
    tt = np.linspace(0.0, plan.T, N * ocp.settings.verify_points + 1)
    zz = st_traj.vector_values(tt).T
    ww = in_traj.vector_values(tt).T
    later = tt > plan.T / N * 0.999
    umax = max(sp.docking_speed_max, float(plan.start[U]))
    excess = [
        np.abs(zz[later, DELTA]) - sp.delta_max,
        np.abs(zz[later, VDELTA]) - max(sp.steer_rate_max, abs(plan.start[VDELTA])),
        zz[later, U] - umax,
        -zz[later, U],
        np.abs(ww[:, VDCMD]) - sp.steer_rate_max,
        ww[:, FX] - sp.traction_force_max,
        -sp.brake_force_max - ww[:, FX],
        np.abs(plan.z[1:, U] * plan.z[1:, R]) - sp.lateral_accel_max,
    ]
    return limit_verdict(tuple(float(np.max(ex)) if ex.size else -np.inf for ex in excess),
                         plan, N)


def estimate_end_error_reference(ocp: DockingOcp, plan: DockingPlan) -> tuple[float, float]:
    """:meth:`DockingOcp.estimate_end_error` with the numpy RK4 loop."""
    N, m = len(plan.t) - 1, ocp.settings.accuracy_substeps
    h = plan.T / N / m
    z = rk4_foh_numpy(plan.z[:-1, :NX], plan.w[:-1], plan.w[1:], h, m, ocp.params)
    e = np.zeros((N, NZ))
    e[:, :NX] = z - plan.z[1:, :NX]
    ev = HermiteSimpson(N, ocp.params).evaluate(plan.z, plan.w, plan.T, True)
    phi = -np.linalg.solve(ev["D1"][:, :, :NZ], ev["D0"][:, :, :NZ])
    err = np.zeros(NZ)
    for k in range(N):
        err = phi[k] @ err + e[k]
    return float(np.hypot(err[X], err[Y])), float(abs(err[PSI]))
