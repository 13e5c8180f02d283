"""The one adapter between the closed loop and ``docking.ocp.DockingOcp``.

The OCP is built once (per controller) and re-solved in place with a warm start; this class
turns the controller's requests (11-state estimate in O, pallet pose X_OP) into calls, never
raises for a failed solve, and gives the reference z(tau), w(tau) of a plan. If the OCP's API
changes, only this module changes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from docking.dynamics import NX, U, VehicleParams
from docking.guess import engagement_pose
from docking.ocp import (
    INTERFACE_METHODS,
    NO_SOLVER,
    DockingOcp,
    DockingPlan,
    OcpSettings,
    OcpWeights,
    PlanStatus,
    SolveOptions,
)
from models.errors import RlpfDockError
from models.frames import Pose2
from models.vehicle import VehicleSpec
from sim.closed_loop.config import ControllerConfig


@dataclass
class PlanResult:
    """One re-plan: ``ok`` only for a plan that may be executed."""

    ok: bool
    status: str
    reason: str
    solve_time: float  # s, wall time of the call
    plan: DockingPlan | None = None
    warm: bool = False
    cpu_time: float = float("nan")  # s, CPU time of this process during the call (on a
    # machine shared with other jobs the wall time also counts the waits for a core)
    at_rest: bool = False  # a plan from standstill, the truck held still while it is solved
    # (the first plan, after a back-off): not a receding-horizon re-plan
    iterations: int = 0  # interior-point iterations of the call (all attempts)
    method: str = ""  # "ipm", "ipm+snopt", ...
    model_time: float = 0.0  # s, modelled compute time: iterations x iteration_time, plus
    # nlp_fallback_time for a fallback to SNOPT/IPOPT, plus plan_check_time
    deterministic: bool = True  # judged by model_time (else by CPU time)
    retry: bool = False  # a cold retry after a failed warm re-solve (times: both)
    time_limited: bool = False  # (realtime budget) a warm re-solve stopped by its CPU limit:
    # the next warm re-solve resumes it (real-time iteration)

    @property
    def compute_time(self) -> float:
        """The solve's duration the controller judges: the modelled time (deterministic
        budget) or, with the realtime budget, the CPU time (the wall time when that is
        unknown or smaller)."""
        if self.deterministic:
            return self.model_time
        return self.solve_time if not self.cpu_time < self.solve_time else self.cpu_time


class PlannedTrajectory:
    """A successful plan with its interpolants: z(tau) (11) cubic Hermite, w(tau) (2) FOH."""

    def __init__(self, plan: DockingPlan, params: VehicleParams):
        self.plan = plan
        self.T = float(plan.T)
        self._z = plan.state_trajectory(params)
        self._w = plan.input_trajectory()
        # the front-axle path (the point without lateral slip), sampled for nearest-point
        # look-ups of the path-tracking feedback
        self._taus = np.linspace(0.0, self.T, max(2, int(np.ceil(self.T / 0.02)) + 1))
        zs = np.stack([self._z.value(t).ravel()[:3] for t in self._taus])
        L = params.wheelbase
        self._front = zs[:, :2] + L * np.stack([np.cos(zs[:, 2]), np.sin(zs[:, 2])], axis=1)

    def reference(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        tau = float(np.clip(tau, 0.0, self.T))
        return self._z.value(tau).ravel(), self._w.value(tau).ravel()

    def nearest_tau(self, p_front: np.ndarray, tau: float, window: float = 1.0) -> float:
        """The plan time (s) within ``window`` s of ``tau`` whose front-axle point is nearest
        to ``p_front`` (2, in O)."""
        k = np.flatnonzero(np.abs(self._taus - tau) <= window)
        if k.size == 0:
            return float(np.clip(tau, 0.0, self.T))
        d = np.sum((self._front[k] - np.asarray(p_front)[None, :2]) ** 2, axis=1)
        return float(self._taus[k[int(np.argmin(d))]])

    def path_xy(self, n: int = 60) -> np.ndarray:
        """Rear-wheel path (n, 2) in the plan's frame O."""
        return np.stack([self._z.value(t).ravel()[:2] for t in np.linspace(0, self.T, n)])


class DockingPlanner:
    """Wraps a :class:`DockingOcp` built once with the controller's parameters."""

    def __init__(self, spec: VehicleSpec, params: VehicleParams, cfg: ControllerConfig):
        self.spec, self.params, self.cfg = spec, params, cfg
        self.settings = OcpSettings(knots=int(cfg.knots), entry_speed=cfg.entry_speed,
                                    standoff=cfg.standoff, solver=cfg.solver,
                                    # warm re-plans: the engagement pose a penalty, not
                                    # an equality (solvable when the estimate jumps or
                                    # the horizon is short)
                                    terminal="soft_warm",
                                    # v and the tire forces (unmeasured) from the last plan
                                    start_unmeasured="plan",
                                    accuracy_pos=cfg.plan_accuracy_pos,
                                    accuracy_yaw=float(np.radians(cfg.plan_accuracy_yaw_deg)))
        self.plain = DockingOcp(spec, self.settings, weights=self.weights(cfg), params=params)
        self.plain.prepare(levels=0)  # IPOPT built here, not inside the first plan's CPU time
        self.ocp = self.plain  # the program of the last call (plain or with keep-out slots)
        self._keepout: DockingOcp | None = None  # built on first use
        self.has_plan = False
        self.last_options: SolveOptions | None = None  # of the last call (for inspection)
        self._cold_options = dict(self.ocp.solver_options)

    def _limit(self, warm: bool, time_limit: float | None = None) -> tuple[float, SolveOptions]:
        """Solver options of a warm re-solve (looser optimality, few iterations: the next
        re-plan refines it) or of a cold solve (the OCP's defaults), limited to ``time_limit``
        s (else the config's warm or cold limit): CPU time with the realtime budget, the
        interior point's iterations that fit in it (``iteration_time`` each) with the
        deterministic one. Returns the limit (s) and the OCP's per-call options."""
        opts = self.ocp.solver_options
        opts.clear()
        opts.update(self._cold_options)
        cfg = self.cfg
        limit = float(time_limit if time_limit is not None
                      else cfg.warm_time_limit if warm else cfg.cold_time_limit)
        unhurried = not warm and limit >= cfg.cold_time_limit
        st = self.settings if self.ocp is self.plain else self._keepout_settings
        # a hurried cold solve (a retry while moving) tries the first kinematic guess only
        self.ocp.settings = st if unhurried or warm else replace(
            st, cold_guess_speeds=st.cold_guess_speeds[:1])
        if cfg.deterministic:
            if warm and self.cfg.solver == "snopt":
                opts["Major optimality tolerance"] = float(cfg.warm_optimality_tol)
                opts["Major iterations limit"] = int(cfg.warm_major_iterations)
            cap = st.ipm_cold_max_iter if unhurried else cfg.iterations_for(limit)
            return limit, SolveOptions(max_iter=cap, time_limit=None, fallback=unhurried)
        # the interior point solves first (docking/ipm.py); only an unhurried cold plan (from
        # standstill, the full cold limit) falls back to SNOPT/IPOPT when it fails: a re-plan
        # while moving is not handed over (SNOPT checks its time limit between major
        # iterations and overruns it by seconds; the controller keeps the last valid plan)
        if self.cfg.solver == "snopt":
            opts["Time limit"] = limit
            if warm:
                opts["Major optimality tolerance"] = float(cfg.warm_optimality_tol)
                opts["Major iterations limit"] = int(cfg.warm_major_iterations)
        else:
            opts["max_cpu_time"] = limit
        return limit, SolveOptions(time_limit=limit, fallback=unhurried)

    @staticmethod
    def weights(cfg: ControllerConfig) -> OcpWeights:
        return OcpWeights(w_time=cfg.w_time, w_dist=cfg.w_dist, w_steer=cfg.w_steer)

    def set_weights(self, cfg: ControllerConfig) -> None:
        """New cost weights, changed in place in the existing programs."""
        for ocp in (self.plain, self._keepout):
            if ocp is not None:
                ocp.set_weights(self.weights(cfg))

    def engagement(self, X_OP: Pose2) -> Pose2:
        """X_OV at the OCP's end: fork tips ``standoff`` before the face, on the pocket axis."""
        return engagement_pose(X_OP, self.spec, self.cfg.standoff)

    def keepout_ocp(self) -> DockingOcp:
        """The program with keep-out slots (built on first use): the occupied cells' centres
        and the controller's margin, as its swept-footprint check has them."""
        if self._keepout is None:
            st = replace(self.settings, keepout_slots=int(self.cfg.keepout_slots),
                         keepout_margin=float(self.cfg.obstacle_margin),
                         keepout_point_radius=0.0)
            self._keepout_settings = st
            self._keepout = DockingOcp(self.spec, st, weights=self.weights(self.cfg),
                                       params=self.params)
            self._keepout.prepare(levels=0)
        return self._keepout

    def plan(self, z0: np.ndarray, X_OP: Pose2, warm: bool = True,
             time_limit: float | None = None, obstacles: np.ndarray | None = None,
             guess: DockingPlan | None = None) -> PlanResult:
        """Solve from the estimated state z0 (11, in O) to the pallet X_OP; with
        ``obstacles`` (points (m, 2) in O) on the program with keep-out slots, from ``guess``
        (a plan: cold from its trajectory) when given.

        A warm re-solve (from the last successful plan) gets a solver time limit of
        ``warm_time_limit`` s; the first plan, and the first after :meth:`reset`, is cold
        (kinematic initial guess) within ``cold_time_limit`` s; ``time_limit`` overrides
        either. The limits are the solver's own and it may overrun them: the caller judges
        ``compute_time``. (A cold solve leaves the last successful plan as the next warm
        start: a failed cold retry does not cost the warm start of the next re-plan.)"""
        z = np.array(z0, dtype=float).ravel()[:NX]
        z[U] = float(np.clip(z[U], 0.0, self.spec.docking_speed_max))
        t0, c0 = time.perf_counter(), time.process_time()
        self.ocp = self.plain if obstacles is None else self.keepout_ocp()
        use_warm = bool(warm and self.has_plan and guess is None)
        _, options = self._limit(use_warm, time_limit)
        if obstacles is not None:  # (SNOPT's quasi-Newton fallback: seconds, measured to fail
            options = replace(options, fallback=False)  # where both exact-Hessian solvers do)
        self.last_options = options
        try:
            plan = self.ocp.solve(
                z, X_OP, warm_start=use_warm, options=options, obstacles=obstacles,
                guess=None if guess is None else (guess.z, guess.w, guess.T))
        except (RlpfDockError, RuntimeError, ValueError) as e:
            res = PlanResult(False, "error", f"{type(e).__name__}: {e}", 0.0)
            plan = None
        else:
            res = PlanResult(bool(plan.success), str(plan.status.value), plan.reason, 0.0,
                             plan if plan.success else None, bool(plan.warm))
            self.has_plan = self.has_plan or res.ok
        res.solve_time = time.perf_counter() - t0
        res.cpu_time = time.process_time() - c0
        res.deterministic = self.cfg.deterministic
        res.warm = use_warm
        res.method = plan.solver if plan is not None else ""
        res.iterations = self._iterations(plan)
        res.model_time = self.model_time(res.iterations, res.method)
        res.time_limited = (not res.deterministic and use_warm and plan is not None
                            and plan.status is PlanStatus.TIME_LIMIT)
        return res

    def _iterations(self, plan: DockingPlan | None) -> int:
        """Interior-point iterations of a plan (a fallback's: every cold attempt at its cap,
        the OCP does not report them past the fallback)."""
        if plan is None:
            return 0
        if plan.iterations is not None and plan.solver in (*INTERFACE_METHODS, NO_SOLVER):
            return int(plan.iterations)  # the interface solvers' (IPOPT's count alike; none
            # for a plan refused by the reachability checks before any solve)
        st = self.ocp.settings
        return int(st.ipm_cold_max_iter * len(st.cold_guess_speeds))

    def model_time(self, iterations: int, method: str) -> float:
        """Modelled compute time (s) of a solve: ``iteration_time`` per interior-point
        iteration, ``nlp_fallback_time`` for a fallback to the NLP solver, and the plan's
        checks (``plan_check_time``)."""
        cfg = self.cfg
        nlp = cfg.nlp_fallback_time if method not in ("", *INTERFACE_METHODS) else 0.0
        return iterations * cfg.iteration_time + nlp + cfg.plan_check_time

    def reset(self) -> None:
        for ocp in (self.plain, self._keepout):
            if ocp is not None:
                ocp.reset_warm_start()
        self.has_plan = False
