"""The nonlinear receding-horizon docking controller.

A digital controller ticking at ``CONTROL_RATE_HZ``; every ``control_rate / replan_rate`` ticks
it re-plans the docking OCP (through :class:`DockingPlanner`, warm-started) from the estimated
state (odometry, frame O) and the filtered pallet pose X_OP. Between re-plans it holds the plan
and tracks it:

    v_delta_cmd = lam * v_delta_cmd_plan(tau_n) + k_steer (delta_ref - delta)
    delta_ref   = atan(tan delta_plan(tau_n) + L (track_k_lat e + track_k_head theta))
    fx          = lam^2 fx_plan(tau) + m k_speed (lam u_plan(tau) - u)

with the plan clock tau advancing at rate lam (1 nominal; ``slow_factor`` when degraded: the
same path, driven slower), tau_n the plan time of the path point nearest to the front axle
and (e, theta) the front axle's lateral and heading errors to it. Phases:

* ``approach`` -- OCP plans to the engagement pose (tips ``standoff`` before the face);
* ``insert`` -- when less than ``switch_time`` of plan is left: follow the pocket axis (rear-steer
  line follower on the front-axle point, poles placed with the steer lag at the measured speed:
  :func:`insertion_gains`; the rest of the plan's last curve as its reference) of X_OP at the
  entry speed and brake to a stop with the fork heels ``heel_gap`` before the face;
* ``stop`` -- brake and hold, then straighten the wheel at rest (no fresh estimate for
  ``stop_time`` with the tips within ``stale_stop_gap`` of the face; ``max_failures`` failed
  re-plans in a row once the last plan is no longer valid; the pallet estimate too uncertain
  to enter: sd across the pocket axis > ``enter_sd_lat`` or yaw sd > ``enter_sd_yaw_deg``
  with the tips within 0.3 m of the face); resumes at rest on a fresh, certain estimate (on
  the prior while nothing has been seen, far from the pallet on an old estimate after
  ``stale_resume_time``); backs off after 1 s near the pallet; also when the fork centre line
  is more than ``enter_max_lat`` / ``enter_max_head_deg`` off the pocket axis with the tips
  within 0.2 m of the face, or ``max_cold_failures`` cold plans from rest failed (then it
  always backs off);
* ``backoff`` -- reverse along the estimated pocket axis (straight while the tips are in the
  pockets) for at least ``backoff_distance`` until the tips are ``backoff_tip_distance``
  before the face and the engagement pose passes the OCP's reachability check
  (``docking.guess.reachability``), at most ``backoff_max``; then stop and re-plan cold;
  after ``max_backoffs`` back-offs it gives up (stops for good, says why);
* ``done`` -- stopped with the forks in; brakes held.

Solve time: the planner's time limits are the solver's and it may overrun them. A re-plan
while the truck moves (warm, plus one cold retry far from the plan's end) must come within
``solve_budget`` s of wall time, or it is a failure (its plan would start from a state the
truck has left); a cold plan from rest is used however long it took, the truck held still
until the solve's wall time has passed in simulated time. After a failure the last valid plan
is kept (lam = slow_factor) -- also near its end: the hand-over to the insertion waits for the
plan's end (handing over earlier, on the final curve, left the line follower errors it could
not null before the face). Output ports: ``command`` (2: v_delta_cmd rad/s, fx N), ``setpoints`` (5:
delta_ref rad, v_delta_ref rad/s, u_ref m/s, plan id, phase code), ``status`` (abstract
ControllerState, for drawing and summaries).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from docking.dynamics import DELTA, FX, NX, PSI, VDCMD, VDELTA, U, VehicleParams, X, Y
from docking.guess import docked_pose, reachability
from models.frames import Pose2, wrap_angle
from models.vehicle import VehicleSpec
from rlpf.laserscan import LaserScan
from sim.closed_loop import clearance
from sim.closed_loop.config import ControllerConfig
from sim.closed_loop.planner import DockingPlanner, PlannedTrajectory, PlanResult
from sim.closed_loop.pose_filter import PalletEstimate

CONTROL_RATE_HZ = 50.0
KEEPOUT_REACH = 1.0  # m, obstacle points kept for the keep-out constraints: within the
# distance to the pallet plus this of the truck (the path stays near that disc)


class Phase(StrEnum):
    """The controller's phase; its integer code (``setpoints.phase``, exports) is the index
    in :data:`PHASES`."""

    APPROACH = "approach"
    INSERT = "insert"
    STOP = "stop"
    BACKOFF = "backoff"
    DONE = "done"
    REFUSED = "refused"  # stopped for good, safely, with a Refusal


PHASES = tuple(Phase)


class Refusal(StrEnum):
    """Why the controller refused to dock (or why it stopped, while it may still resume)."""

    TARGET_NOT_FOUND = "target_not_found"  # nothing detected near the target's prior pose
    TARGET_LOST = "target_lost"  # the target not seen again for stop_time s near it
    TARGET_AMBIGUOUS = "target_ambiguous"  # two detections equally likely the target
    TARGET_UNCERTAIN = "target_uncertain"  # its pose too uncertain to enter the pockets
    NO_SAFE_APPROACH = "no_safe_approach"  # no valid plan / misaligned, back-offs used up
    OBSTACLE_IN_PATH = "obstacle_in_path"  # the laser sees something in the swept footprint


Setpoints = namedview("Setpoints", ["delta_ref", "v_delta_ref", "u_ref", "plan_id", "phase"])


def _idle(s, z, t) -> None:
    """Supervision of a final phase: nothing to do."""


@dataclass
class ControllerState:
    """Everything the controller remembers (abstract state)."""

    phase: Phase = Phase.APPROACH
    traj: PlannedTrajectory | None = None
    plan_id: int = 0
    t_set: float = 0.0  # s, sim time when tau was last set
    tau0: float = 0.0  # s, plan clock at t_set
    lam: float = 1.0  # plan clock rate
    failures: int = 0  # consecutive failed re-plans
    pending: int = 0  # consecutive warm re-solves stopped by their time limit (resumed)
    tick: int = 0
    X_OP: np.ndarray | None = None  # pallet pose used (x, y, yaw in O)
    sd_lat: float = np.inf
    sd_yaw: float = np.inf
    sd_xy: float = np.inf  # m, largest 1-sigma of the pallet position
    estimate_age: float = np.inf
    phase_since: float = 0.0
    backoff_from: np.ndarray | None = None
    must_backoff: bool = False
    refuse_at_rest: str = ""  # why to refuse once at rest ('' none): a stop that must not
    # resume (a back-off blocked behind the truck)
    last_cold: float = -np.inf  # s, sim time of the last cold attempt without a plan
    cold_failures: int = 0  # consecutive failed cold plans without a running plan
    track_error: float = 0.0  # m, front axle to the running plan's path
    retries: int = 0  # back-offs so far
    gave_up: bool = False  # refused: stopped for good
    stop_reason: str = ""  # Refusal of the current stop (the refusal if it does not clear)
    refusal: str = ""  # Refusal, once refused
    ambiguous: int = 0  # scans in a row with an ambiguous target (the filter's count)
    occupancy: np.ndarray = field(default_factory=clearance.empty_occupancy)
    # occupied cells of the laser's returns in O (clearance.add_scan)
    scan_stamp: float = -np.inf  # s, the last scan added
    blocked: str = ""  # what blocks the running plan ('' clear)
    acquired: bool = True  # False while the target "the nearest pallet" is not chosen
    keepout: bool = False  # the running plan keeps the laser's returns out of its footprint
    # (keep-out constraints of the OCP: its warm re-plans do too)
    busy_until: float = -np.inf  # s, sim time until which the solver is still busy with
    # the last re-solve (its modelled time beyond one period)
    command: np.ndarray = field(default_factory=lambda: np.zeros(2))
    setpoints: np.ndarray = field(default_factory=lambda: np.zeros(5))
    results: list = field(default_factory=list)  # (t, PlanResult summary)
    events: list = field(default_factory=list)  # (t, text)

    def tau(self, t: float) -> float:
        return self.tau0 + self.lam * max(t - self.t_set, 0.0)

    def __deepcopy__(self, memo) -> ControllerState:
        """A copy that owns its lists and arrays but shares the plan (a PlannedTrajectory is
        never changed once built) and the records in the lists (never changed once
        appended). Drake copies the whole diagram state around every unrestricted update;
        a recursive deep copy of the growing plan records was a third of a run's time."""
        new = copy.copy(self)
        for f in ("results", "events"):
            setattr(new, f, list(getattr(self, f)))
        for f in ("X_OP", "backoff_from", "occupancy", "command", "setpoints"):
            v = getattr(self, f)
            if v is not None:
                setattr(new, f, np.array(v, copy=True))
        return new

    def cause(self) -> str:
        """Why the run is not docked (from the events): '' when done."""
        if self.phase == "done":
            return ""
        trans = [e for _, e in self.events if "->" in e]
        fails = [e for _, e in self.events if e.startswith("re-plan failed")]
        out = f"ended in {self.phase}"
        if trans:
            out += f"; last: {trans[-1]}"
        if fails:
            out += f"; {len(fails)} failed re-plans, last: {fails[-1][:160]}"
        if self.retries:
            out += f"; {self.retries} back-off(s)"
        return out


class DockingController(LeafSystem):
    """Inputs ``estimated_state`` (11, in O) and ``pallet_estimate`` (abstract PalletEstimate);
    outputs ``command``, ``setpoints``, ``status`` (see the module docstring)."""

    def __init__(self, spec: VehicleSpec, params: VehicleParams, cfg: ControllerConfig,
                 planner: DockingPlanner | None = None, X_VL: Pose2 | None = None,
                 target_size: tuple[float, float] = (1.2, 0.8), faults=None):
        """``X_VL``: the laser's mounting (for the ``scan`` input); ``target_size``: length
        and width (m) of the target pallet type (its own returns are not obstacles);
        ``faults``: a :class:`sim.closed_loop.faults.FaultPlan` (a failing solver)."""
        super().__init__()
        self.set_name("docking_controller")
        self.faults = faults
        self.spec, self.params, self.cfg = spec, params, cfg.validate()
        self.planner = planner or DockingPlanner(spec, params, cfg)
        self.dt = 1.0 / CONTROL_RATE_HZ
        self.replan_every = max(1, int(round(CONTROL_RATE_HZ / cfg.replan_rate_hz)))
        self.ambiguous_stop = int(cfg.ambiguous_stop)
        self.X_VL = X_VL if X_VL is not None else Pose2(spec.forks.heel_x - 0.04, 0.0, 0.0)
        self.target_size = target_size
        self.boxes = clearance.footprint_boxes(spec, cfg.obstacle_margin)
        self.bare_boxes = clearance.footprint_boxes(spec, 0.0)
        self._z_port = self.DeclareVectorInputPort("estimated_state", NX)
        self._est_port = self.DeclareAbstractInputPort(
            "pallet_estimate", AbstractValue.Make(PalletEstimate(np.zeros(3), np.eye(3))))
        self._scan_port = self.DeclareAbstractInputPort(
            "scan", AbstractValue.Make(LaserScan(0.0, 0.01, 0.0, 1.0, np.full(2, np.inf))))
        self._s = self.DeclareAbstractState(AbstractValue.Make(ControllerState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.dt, 0.0, self._tick)
        ticket = {self.abstract_state_ticket(self._s)}
        self._command_port = self.DeclareVectorOutputPort("command", 2, self._calc_command,
                                                          ticket)
        self._setpoints_port = self.DeclareVectorOutputPort(
            "setpoints", len(Setpoints.get_fields()), self._calc_setpoints, ticket)
        self._status_port = self.DeclareStateOutputPort("status", self._s)

    @property
    def replan_period(self) -> float:
        return self.replan_every * self.dt

    @property
    def state_index(self):
        """The AbstractStateIndex of the ControllerState (read it without a copy)."""
        return self._s

    # ------------------------------------------------------------------------------ outputs
    def _calc_command(self, context, out: BasicVector) -> None:
        out.SetFromVector(context.get_abstract_state(int(self._s)).get_value().command)

    def _calc_setpoints(self, context, out: BasicVector) -> None:
        out.SetFromVector(context.get_abstract_state(int(self._s)).get_value().setpoints)

    # ------------------------------------------------------------------------------ the tick
    def _tick(self, context, state) -> None:
        t = float(context.get_time())
        old: ControllerState = context.get_abstract_state(int(self._s)).get_value()
        s = replace(old, tick=old.tick + 1)
        z = np.array(self._z_port.Eval(context), dtype=float)
        est: PalletEstimate = self._est_port.Eval(context)
        self._read_estimate(s, est, t)
        if self._scan_port.HasValue(context):
            scan: LaserScan = self._scan_port.Eval(context)
            if scan.meta.get("valid", False) and scan.stamp > s.scan_stamp:
                s.scan_stamp = scan.stamp
                s.occupancy = clearance.add_scan(s.occupancy, scan, self.X_VL)
        if s.phase not in (Phase.DONE, Phase.REFUSED) and old.tick % self.replan_every == 0:
            self._supervise(s, z, t)
        s.command, s.setpoints = self._control(s, z, t)
        state.get_mutable_abstract_state(int(self._s)).set_value(s)

    def _read_estimate(self, s: ControllerState, est: PalletEstimate, t: float) -> None:
        s.X_OP = np.array(est.mean, dtype=float)
        s.sd_lat = est.sd_lateral()
        s.sd_yaw = float(est.sd()[2])
        s.estimate_age = est.age(t)
        s.sd_xy = float(np.sqrt(max(np.max(np.linalg.eigvalsh(est.cov[:2, :2])), 0.0)))
        s.ambiguous = int(getattr(est, "ambiguous_in_row", 0))
        s.acquired = bool(getattr(est, "acquired", True))

    def _set_phase(self, s: ControllerState, phase: Phase, t: float, why: str) -> None:
        phase = Phase(phase)
        if s.phase != phase:
            s.events.append((t, f"{s.phase} -> {phase}: {why}"))
            s.phase, s.phase_since = phase, t

    def _certain(self, s: ControllerState) -> bool:
        return (s.sd_lat <= self.cfg.enter_sd_lat
                and s.sd_yaw <= np.radians(self.cfg.enter_sd_yaw_deg))

    def fork_offset(self, s: ControllerState, z: np.ndarray) -> tuple[float, float]:
        """(lateral m of the fork centre line at the tips, heading rad) in the estimated P."""
        X_PV = Pose2.from_array(s.X_OP).inverse() @ Pose2(z[X], z[Y], z[PSI])
        return float((X_PV @ np.array([self.spec.forks.tip_x, 0.0]))[1]), float(X_PV.yaw)

    def fork_tip_depth(self, s: ControllerState, z: np.ndarray) -> float:
        """x_P of the fork tips (m; > 0 inside the pallet) from the estimates."""
        X_PV = Pose2.from_array(s.X_OP).inverse() @ Pose2(z[X], z[Y], z[PSI])
        return float((X_PV @ np.array([self.spec.forks.tip_x, 0.0]))[0])

    def _supervise(self, s: ControllerState, z: np.ndarray, t: float) -> None:
        """Re-plan tick: the checks that stop any motion towards the pallet, then the
        handler of the phase."""
        if not s.acquired:
            self._on_acquire(s, t)
            return
        if s.phase in (Phase.APPROACH, Phase.INSERT) and self._must_stop(s, z, t):
            return
        {Phase.APPROACH: self._on_approach, Phase.INSERT: self._on_insert,
         Phase.STOP: self._on_stop, Phase.BACKOFF: self._on_backoff,
         Phase.DONE: _idle, Phase.REFUSED: _idle}[s.phase](s, z, t)

    def _on_acquire(self, s: ControllerState, t: float) -> None:
        """At rest while the filter chooses "the nearest pallet" as the target: refuse when
        the nearest two stay equally near (``ambiguous_stop`` scans in a row) or none is
        found within ``acquire_timeout`` s."""
        if s.phase is not Phase.APPROACH:
            return
        if s.ambiguous >= self.ambiguous_stop:
            self._refuse(s, t, Refusal.TARGET_AMBIGUOUS, f"{s.ambiguous} scans in a row with "
                         f"two pallets equally near: which is the nearest is not clear")
        elif t >= self.cfg.acquire_timeout:
            self._refuse(s, t, Refusal.TARGET_NOT_FOUND, f"no pallet found within "
                         f"{self.cfg.acquire_timeout:.0f} s to be the nearest")

    def _must_stop(self, s: ControllerState, z: np.ndarray, t: float) -> bool:
        """Stop (True) when the target is ambiguous, too uncertain to enter near the face, or
        not seen for ``stop_time`` s within ``stale_stop_gap`` of it."""
        cfg = self.cfg
        if s.ambiguous >= self.ambiguous_stop:
            self._stop(s, t, Refusal.TARGET_AMBIGUOUS, f"{s.ambiguous} scans in a row with "
                       f"two pallet detections equally likely the target")
            return True
        if self.fork_tip_depth(s, z) > -0.3 and not self._certain(s):
            code = Refusal.TARGET_NOT_FOUND if s.estimate_age == np.inf else \
                Refusal.TARGET_UNCERTAIN
            self._stop(s, t, code, f"pallet too uncertain to enter (sd lateral "
                                   f"{s.sd_lat * 1e3:.0f} mm, yaw "
                                   f"{np.degrees(s.sd_yaw):.2f} deg)")
            return True
        if cfg.stop_time < s.estimate_age < np.inf and \
                self.fork_tip_depth(s, z) > -cfg.stale_stop_gap:
            self._stop(s, t, Refusal.TARGET_LOST,
                       f"no pallet estimate for {s.estimate_age:.1f} s")
            return True
        return False

    def _stop(self, s: ControllerState, t: float, why: Refusal, text: str) -> None:
        """To the stop phase, remembering why (the refusal if it does not clear)."""
        s.stop_reason = str(why)
        self._set_phase(s, Phase.STOP, t, text)

    def _refuse(self, s: ControllerState, t: float, why: Refusal, text: str) -> None:
        """Stop for good, safely, with a typed reason (the run ends REFUSED)."""
        s.refusal = str(why)
        s.gave_up = True
        self._set_phase(s, Phase.REFUSED, t, f"refused ({why}): {text}")

    def _on_stop(self, s: ControllerState, z: np.ndarray, t: float) -> None:
        cfg = self.cfg
        fresh = s.estimate_age <= cfg.stale_time
        near = self.fork_tip_depth(s, z) > -0.3
        at_rest = abs(z[U]) < 0.05
        if at_rest and t - s.phase_since > cfg.refuse_after:
            self._refuse(s, t, Refusal(s.stop_reason or Refusal.NO_SAFE_APPROACH),
                         f"stopped for {t - s.phase_since:.0f} s without a way on")
            return
        if near and at_rest and s.estimate_age == np.inf:
            self._refuse(s, t, Refusal.TARGET_NOT_FOUND, "no detection of the target at its "
                         "prior pose")
            return
        if s.refuse_at_rest:
            if at_rest:
                self._refuse(s, t, Refusal(s.stop_reason), s.refuse_at_rest)
        elif s.must_backoff:
            if at_rest:
                self._start_backoff(s, z, t, "backing off to try again")
        elif at_rest and abs(z[DELTA]) < 0.05 and s.ambiguous == 0 and (
                self._certain(s) or not near) and (
                fresh or s.estimate_age == np.inf
                or (t - s.phase_since > cfg.stale_resume_time
                    and self.fork_tip_depth(s, z) < -cfg.stale_stop_gap)):
            # at rest, wheel straight: resume on a fresh estimate, on the prior (nothing
            # seen yet) or, far from the pallet, on an old one after a while (driving on
            # finds the pallet again; the certainty check above stops before the face)
            s.traj, s.failures = None, 0
            self.planner.reset()
            self._set_phase(s, Phase.APPROACH, t, "fresh certain estimate" if fresh else
                            "resuming on the last estimate")
        elif near and t - s.phase_since > 1.0 and s.ambiguous == 0:
            self._start_backoff(s, z, t, "not safe to enter: backing off")

    def _on_backoff(self, s: ControllerState, z: np.ndarray, t: float) -> None:
        hit = self._reverse_blocked(s, z)
        if hit:  # (brake, then refuse at rest: a refusal is a stop)
            s.must_backoff, s.refuse_at_rest = False, f"backing off would hit {hit}"
            self._stop(s, t, Refusal.OBSTACLE_IN_PATH, s.refuse_at_rest)
            return
        done = self._backoff_done(s, z)
        if done:
            s.must_backoff = False
            self._stop(s, t, Refusal(s.stop_reason or Refusal.NO_SAFE_APPROACH),
                       f"backed off ({done})")

    def _on_insert(self, s: ControllerState, z: np.ndarray, t: float) -> None:
        cfg = self.cfg
        hit = self.blocked(s, None, 0.0, Pose2.from_array(s.X_OP), z)
        if hit:
            self._stop(s, t, Refusal.OBSTACLE_IN_PATH, f"the insertion is blocked: {hit}")
            return
        lat, head = self.fork_offset(s, z)
        depth = self.fork_tip_depth(s, z)
        if -0.2 < depth < 0.0 and (abs(lat) > cfg.enter_max_lat
                                   or abs(head) > np.radians(cfg.enter_max_head_deg)):
            self._stop(s, t, Refusal.NO_SAFE_APPROACH, f"misaligned at the face "
                       f"({lat * 1e3:.0f} mm, {np.degrees(head):.1f} deg): not entering")
            s.must_backoff = True

    def _on_approach(self, s: ControllerState, z: np.ndarray, t: float) -> None:
        """Re-plan (cold without a plan, warm with one) and use or judge the result."""
        cfg = self.cfg
        if s.traj is not None and t < s.t_set:
            return  # a cold plan from rest: the truck waits the solve's compute time
        if s.traj is not None and t < s.busy_until - 1e-9:
            return  # the last re-solve is still running (modelled time): driving on
        X_OP = Pose2.from_array(s.X_OP)
        if s.traj is not None:
            s.blocked = self.blocked(s, s.traj, s.tau(t), X_OP, z)
            if s.blocked:
                self._stop(s, t, Refusal.OBSTACLE_IN_PATH, f"the running plan is blocked: "
                                                           f"{s.blocked}")
                return
        if s.traj is not None and s.traj.T - s.tau(t) < cfg.switch_time:
            self._hand_over(s, z, t, "plan end reached")
            return
        if s.traj is None:
            if t - s.last_cold < cfg.retry_interval:
                return  # no plan yet: wait (braking) before the next cold attempt
            s.last_cold = t
            at_rest = abs(z[U]) < 0.05
            res = self._plan(t, rest_state(z) if at_rest else z, X_OP, warm=False, s=s)
            res.at_rest = at_rest
            if not at_rest:
                self._judge_budget(res)
        else:
            res = self._replan_moving(s, z, t, X_OP)
        if res.ok:
            hit = self.blocked(s, PlannedTrajectory(res.plan, self.params), 0.0, X_OP, z)
            if hit and cfg.keepout_slots > 0:
                res = self._around(s, z, t, X_OP, res, hit)
                hit = self.blocked(s, PlannedTrajectory(res.plan, self.params), 0.0, X_OP,
                                   z) if res.ok else ""
            if hit:
                res.ok, res.status, res.plan = False, "blocked", None
                res.reason = f"the plan's swept footprint is not clear: {hit}"
        s.results.append((t, _summary(res)))
        if res.ok:
            self._adopt(s, res, t, degraded=s.estimate_age > cfg.stale_time)
        else:
            self._on_failed_plan(s, z, t, res)

    def _replan_moving(self, s: ControllerState, z: np.ndarray, t: float,
                       X_OP: Pose2) -> PlanResult:
        """The warm re-solve while the truck moves on the running plan and, far from its
        end, one cold retry in what is left of ``solve_budget``."""
        cfg = self.cfg
        budget = cfg.solve_budget
        # deterministic budget: the warm re-solve may run on in the background for up to
        # max_pending more periods (real-time iteration, in modelled time): a late plan is
        # not driven (it starts where the truck was) but is the warm start of the next
        # re-solve, from the state then; the realtime budget stops it at its CPU limit and
        # resumes the iterate instead
        limit = min(cfg.warm_time_limit, budget)
        if cfg.deterministic:
            limit += max(cfg.max_pending - s.pending, 0) * self.replan_period
        res = self._plan(t, self._start_state(s, z, t), X_OP, time_limit=limit, s=s)
        if res.compute_time > self.replan_period:
            s.busy_until = t + res.compute_time - self.replan_period  # the solver was busy
        if res.deterministic and res.ok and res.compute_time > budget and \
                s.pending < cfg.max_pending:
            res.ok, res.time_limited, res.plan = False, True, None
            res.reason = (f"converged late ({res.compute_time * 1e3:.0f} ms modelled, "
                          f"{res.iterations} iterations): the warm start of the next re-solve")
            return res
        left = budget - res.compute_time - (0.0 if res.deterministic else cfg.plan_check_time)
        if not res.ok and not res.time_limited and \
                s.traj.T - s.tau(t) > cfg.switch_on_failure and left > 0.25 * budget:
            # far from the end (the estimate moved, the warm start is poor): one cold
            # solve in what is left of the budget (its checks included)
            cold = self._plan(t, z, X_OP, warm=False, time_limit=left - (
                cfg.plan_check_time if res.deterministic else 0.0), s=s)
            for k in ("solve_time", "cpu_time", "model_time", "iterations"):
                setattr(cold, k, getattr(cold, k) + getattr(res, k))
            cold.retry = True
            res = cold
        self._judge_budget(res)
        return res

    def _around(self, s: ControllerState, z: np.ndarray, t: float, X_OP: Pose2,
                res: PlanResult, hit: str) -> PlanResult:
        """A plan whose swept footprint is not clear solved again with the laser's returns as
        keep-out constraints, from that plan (cold on the program with keep-out slots, from
        the same start, at most ``keepout_max_iter`` iterations; while a plan runs, within the
        re-plan budget); its warm re-plans keep them (``s.keepout``, set when it is adopted).
        No plan around them is ``blocked`` (refused at rest). The times and iterations of
        both solves are counted."""
        s.events.append((t, f"plan not clear ({hit}): planned around the laser's returns"))
        cfg = self.cfg
        limit = (cfg.keepout_max_iter * cfg.iteration_time if s.traj is None
                 else cfg.solve_budget)
        out = self._plan(t, res.plan.start, X_OP, warm=False, time_limit=limit,
                         guess=res.plan, keepout=True, s=s)
        for k in ("solve_time", "cpu_time", "model_time", "iterations"):
            setattr(out, k, getattr(out, k) + getattr(res, k))
        out.at_rest, out.retry = res.at_rest, res.retry
        if not out.ok:
            out.reason = f"{hit}; no plan around it ({out.status}: {out.reason})"
            out.status = "blocked"
        return out

    def obstacle_points(self, s: ControllerState, X_OP: Pose2, z: np.ndarray,
                        reach: float) -> np.ndarray:
        """The occupied cells (n, 2, in O) within ``reach`` m of the truck, the target's own
        returns (its outline grown by TARGET_PAD and 3 sigma of the estimate) left out."""
        pad = clearance.TARGET_PAD + 3.0 * (s.sd_xy + self.target_size[0] * s.sd_yaw)
        return clearance.obstacle_points(s.occupancy, X_OP, self.target_size,
                                         np.array([z[X], z[Y]]), reach, pad)

    def _plan(self, t: float, z: np.ndarray, X_OP: Pose2, warm: bool = True,
              time_limit: float | None = None, s: ControllerState | None = None,
              guess=None, keepout: bool = False) -> PlanResult:
        """The planner's answer at time t, or an injected solver fault's (fail at once, or
        run into the limit: the whole budget spent, no plan); with ``keepout``, or for a
        warm re-plan of a running plan that has them (``s.keepout``), the laser's returns
        are keep-out constraints."""
        mode = None if self.faults is None else self.faults.solver_mode(t)
        if mode is None:
            kw = {} if guess is None else {"guess": guess}
            if s is not None and (keepout or (warm and s.keepout and s.traj is not None)):
                reach = float(np.hypot(X_OP.x - z[X], X_OP.y - z[Y])) + KEEPOUT_REACH
                kw["obstacles"] = self.obstacle_points(s, X_OP, z, reach)
            return self.planner.plan(z, X_OP, warm=warm, time_limit=time_limit, **kw)
        cfg = self.cfg
        limit = float(time_limit if time_limit is not None
                      else cfg.warm_time_limit if warm else cfg.cold_time_limit)
        timeout = mode == "timeout"
        iters = cfg.iterations_for(limit) if timeout else 0
        return PlanResult(False, "time_limit" if timeout else "solver_fault",
                          f"injected solver fault ({mode})", limit if timeout else 0.0,
                          warm=warm and self.planner.has_plan,
                          cpu_time=limit if timeout else 0.0, iterations=iters, method="ipm",
                          model_time=self.planner.model_time(iters, "ipm"),
                          deterministic=cfg.deterministic)

    def _adopt(self, s: ControllerState, res: PlanResult, t: float, degraded: bool) -> None:
        from_rest = s.traj is None
        s.cold_failures = s.pending = 0
        s.keepout = bool((getattr(res.plan, "settings", None) or {}).get("keepout_slots", 0))
        s.traj = PlannedTrajectory(res.plan, self.params)
        s.plan_id += 1
        # a cold plan from rest starts once the solver is done (the truck held still)
        s.tau0, s.t_set, s.failures = 0.0, t + (res.compute_time if from_rest else 0.0), 0
        s.lam = self.cfg.slow_factor if degraded else 1.0

    def _on_failed_plan(self, s: ControllerState, z: np.ndarray, t: float,
                        res: PlanResult) -> None:
        cfg = self.cfg
        if s.traj is not None and res.time_limited and s.pending < cfg.max_pending:
            # (realtime budget) real-time iteration: the next re-plan resumes this solve;
            # the running plan is driven on unchanged meanwhile
            s.pending += 1
            return
        s.pending = 0
        s.failures += 1
        s.events.append((t, f"re-plan failed ({res.status}): {res.reason[:120]}"))
        if s.traj is None and res.status == "blocked" and abs(z[U]) < 0.05:
            self._refuse(s, t, Refusal.OBSTACLE_IN_PATH, res.reason)
            return
        if s.traj is None:
            s.cold_failures += 1
            if s.cold_failures >= cfg.max_cold_failures:
                # no plan from here (too close, badly placed): back off along the pocket
                # axis to a pose the OCP accepts, then try again
                s.cold_failures = 0
                s.must_backoff = True
                self._stop(s, t, Refusal.NO_SAFE_APPROACH, f"no valid plan from here "
                                                           f"({cfg.max_cold_failures} cold "
                                                           f"attempts)")
            return
        stale = self._plan_stale(s, z)
        if s.failures >= cfg.max_failures and stale:
            self._stop(s, t, Refusal.NO_SAFE_APPROACH, f"{s.failures} failed re-plans and "
                                                       f"the last plan is no longer valid "
                                                       f"({stale})")
            return
        s.tau0, s.t_set = s.tau(t), t  # keep the last valid plan, slower
        s.lam = cfg.slow_factor

    def blocked(self, s: ControllerState, traj, tau: float, X_OP: Pose2,
                z: np.ndarray) -> str:
        """What the laser saw inside the swept footprint (grown by ``obstacle_margin``) of
        the rest of ``traj`` from ``tau`` and of the insertion to the docked pose ('' when
        clear; from the truck's current pose when there is no plan)."""
        X_OE = self.planner.engagement(X_OP)
        X_OD = docked_pose(X_OP, self.spec, self.cfg.heel_gap)
        if traj is None:  # the insertion from where the truck is, along the pocket axis
            X_OE = Pose2(z[X], z[Y], z[PSI])
        poses = clearance.swept_poses(traj, tau, X_OE, X_OD)
        centre = np.array([z[X], z[Y]])
        reach = float(np.max(np.hypot(*(poses[:, :2] - centre).T))) + 4.0
        pts = self.obstacle_points(s, X_OP, z, reach)
        hit = clearance.first_hit(pts, poses, self.boxes)
        if hit is None:
            return ""
        k, part, p = hit
        return (f"a laser return at ({p[0]:.2f}, {p[1]:.2f}) m in O within "
                f"{self.cfg.obstacle_margin * 100:.0f} cm of the {part} at pose {k} of "
                f"{len(poses)}")

    def _axis_offset(self, s: ControllerState, z: np.ndarray) -> tuple[float, float]:
        """(front axle across the estimated pocket axis m, heading to it rad)."""
        X_PV = Pose2.from_array(s.X_OP).inverse() @ Pose2(z[X], z[Y], z[PSI])
        return (float((X_PV @ np.array([self.params.wheelbase, 0.0]))[1]),
                float(wrap_angle(X_PV.yaw)))

    def _alignable(self, s: ControllerState, z: np.ndarray) -> bool:
        e, th = self._axis_offset(s, z)
        return abs(e) <= self.cfg.insert_max_lat and \
            abs(th) <= np.radians(self.cfg.insert_max_head_deg)

    def _hand_over(self, s: ControllerState, z: np.ndarray, t: float, why: str) -> None:
        """Approach -> insert, if the line follower can align the forks from here: the front
        axle within ``insert_max_lat`` and the heading within ``insert_max_head_deg`` of the
        pocket axis; else stop and back off along the axis (then re-plan)."""
        if not self._alignable(s, z):
            e, th = self._axis_offset(s, z)
            s.must_backoff = True
            self._stop(s, t, Refusal.NO_SAFE_APPROACH, f"{why}, but {e * 1e3:.0f} mm / "
                       f"{np.degrees(th):.1f} deg off the pocket axis: too far to insert, "
                       f"backing off")
            return
        self._set_phase(s, Phase.INSERT, t, f"{why}: following the pocket axis")

    def _plan_stale(self, s: ControllerState, z: np.ndarray) -> str:
        """Why the running plan may no longer be driven ('' while it may): its engagement
        pose is more than ``plan_valid_pos`` / ``plan_valid_yaw_deg`` from the one of the
        current pallet estimate, or the truck is more than ``plan_valid_track`` off its
        path."""
        cfg = self.cfg
        goal = s.traj.plan.target
        now = self.planner.engagement(Pose2.from_array(s.X_OP))
        dpos = float(np.hypot(goal.x - now.x, goal.y - now.y))
        dyaw = abs(float(wrap_angle(goal.yaw - now.yaw)))
        if dpos > cfg.plan_valid_pos or dyaw > np.radians(cfg.plan_valid_yaw_deg):
            return (f"the pallet estimate moved {dpos * 1e3:.0f} mm / {np.degrees(dyaw):.1f} "
                    f"deg since it was planned")
        if s.track_error > cfg.plan_valid_track:
            return f"the truck is {s.track_error * 1e3:.0f} mm off its path"
        return ""

    def _judge_budget(self, res: PlanResult) -> None:
        """A re-plan slower than ``solve_budget`` (while moving) is a failure: its plan
        starts from where the truck was when the solve began."""
        if res.ok and res.compute_time > self.cfg.solve_budget:
            res.ok, res.status = False, "over_budget"
            res.reason = (f"the solve took {res.compute_time * 1e3:.0f} ms (CPU; wall "
                          f"{res.solve_time * 1e3:.0f} ms), more than the "
                          f"{self.cfg.solve_budget * 1e3:.0f} ms budget: plan discarded")
            res.plan = None

    def _start_backoff(self, s: ControllerState, z: np.ndarray, t: float, why: str) -> None:
        """Back off to try again, unless ``max_backoffs`` were driven or less than
        ``retry_time_min`` of the run's ``timeout`` is left (a back-off, an approach and an
        insertion would not fit: the run would end in a timeout, neither docked nor refused);
        then refuse with the stop's reason."""
        cfg = self.cfg
        why_stop = Refusal(s.stop_reason or Refusal.NO_SAFE_APPROACH)
        if s.retries >= cfg.max_backoffs:
            self._refuse(s, t, why_stop, f"giving up after {s.retries} back-offs ({why})")
            return
        if cfg.timeout - t < cfg.retry_time_min:
            self._refuse(s, t, why_stop, f"giving up: {cfg.timeout - t:.0f} s left of the "
                                         f"{cfg.timeout:.0f} s run, less than another try "
                                         f"takes ({cfg.retry_time_min:.0f} s; {why})")
            return
        s.retries += 1
        s.backoff_from = z[[X, Y]].copy()
        self._set_phase(s, Phase.BACKOFF, t, why)

    def _reverse_blocked(self, s: ControllerState, z: np.ndarray) -> str:
        """What the laser saw (the occupancy) inside the footprint, grown by
        ``obstacle_margin``, of the next ``backoff_lookahead`` m reversed straight from the
        truck's pose ('' when clear): the back-off is not a plan, nothing else checks it
        (held-out bench seed 2123 reversed into a box beside its path). A return already
        within the margin where the truck is (it came that close) counts only if the sweep
        reaches it with the footprint itself (bench seed 208: a post beside the body)."""
        X_OV = Pose2(z[X], z[Y], z[PSI])
        back = X_OV @ Pose2(-self.cfg.backoff_lookahead, 0.0, 0.0)
        poses = clearance.swept_poses(None, 0.0, X_OV, back, step=0.05)
        pts = self.obstacle_points(s, Pose2.from_array(s.X_OP), z,
                                   self.cfg.backoff_lookahead + 4.0)
        near = clearance.held(pts, poses[0], self.boxes)
        hit = clearance.first_hit(pts[~near], poses, self.boxes) if (~near).any() else None
        if hit is None and near.any():
            hit = clearance.first_hit(pts[near], poses, self.bare_boxes)
        if hit is None:
            return ""
        k, part, p = hit
        return (f"a laser return at ({p[0]:.2f}, {p[1]:.2f}) m in O with its {part} "
                f"{k * 0.05:.2f} m back")

    def _backoff_done(self, s: ControllerState, z: np.ndarray) -> str:
        """Why the back-off may end ('' while it must go on): driven at least
        ``backoff_distance`` with the tips ``backoff_tip_distance`` before the face and the
        engagement pose reachable forwards within the steer limit (docking.guess), or
        ``backoff_max`` driven."""
        cfg = self.cfg
        driven = float(np.hypot(*(z[[X, Y]] - s.backoff_from)))
        if driven >= cfg.backoff_max:
            return f"{driven:.1f} m, the longest back-off"
        if driven < cfg.backoff_distance:
            return ""
        gap = -self.fork_tip_depth(s, z)
        if gap < cfg.backoff_tip_distance:
            return ""
        code, _ = reachability(z, self.planner.engagement(Pose2.from_array(s.X_OP)), self.spec)
        if code is not None:
            return ""
        return f"{driven:.1f} m, tips {gap:.1f} m before the face, engagement reachable"

    def _start_state(self, s: ControllerState, z: np.ndarray, t: float) -> np.ndarray:
        """The OCP's start: the measured x, y, psi, u, delta (odometry, steer encoder) and,
        while a plan runs, its prediction of the states nobody measures (v, r, tire forces,
        v_delta), which keeps the start consistent with the model (warm starts converge)."""
        if s.traj is None:
            return z
        zr, _ = s.traj.reference(s.tau(t))
        out = zr.copy()
        out[[X, Y, PSI, U, DELTA]] = z[[X, Y, PSI, U, DELTA]]
        return out

    # ------------------------------------------------------------------------------ tracking
    def _control(self, s: ControllerState, z: np.ndarray, t: float):
        sp, cfg, m = self.spec, self.cfg, self.params.m
        delta, u = z[DELTA], z[U]
        if s.phase == "approach" and s.traj is not None and t >= s.t_set:
            tau = s.tau(t)
            zr, wr = s.traj.reference(tau)
            lam = s.lam
            u_ref = lam * zr[U]
            fx = lam * lam * wr[FX] + m * cfg.k_speed * (u_ref - u)
            # steering from the nearest point of the path (the truck may lag or lead the plan
            # clock), with feedback on the front-axle lateral and heading errors to it
            delta_ref, vd_ref = self._path_steer(s, z, tau)
            vd = vd_ref + cfg.k_steer * (delta_ref - delta)
        elif s.phase == "insert":
            delta_ref, vd, u_ref, d = self._line_follow(s, z)
            vd_ref = vd
            # braking along u_ref = sqrt(2 a d): feedforward -a plus a stiff speed loop. The
            # feedforward fades with the speed below the profile's (u / u_ref): at rest short
            # of the stop it would cancel the loop's push (bench seed 3 stood 5.6 mm short,
            # where 3 k u_ref = a, until its estimate timed out)
            braking = cfg.insert_decel * min(max(u, 0.0) / u_ref, 1.0) if (
                0.0 < u_ref < cfg.entry_speed) else 0.0
            fx = m * (-braking + 3.0 * cfg.k_speed * (u_ref - u))
            if d <= 0.003 and abs(u) < 0.02:
                self._set_phase(s, Phase.DONE, t, f"stopped, heels {d * 1e3:.0f} mm from "
                                                  f"target")
        elif s.phase == "backoff":
            delta_ref, u_ref = self._reverse_follow(s, z), -cfg.backoff_speed
            vd = vd_ref = cfg.k_steer * (delta_ref - delta)
            fx = m * cfg.k_speed * (u_ref - u)
        elif s.phase == "done":  # brakes and steering held
            delta_ref, u_ref = delta, 0.0
            vd = vd_ref = -z[VDELTA]
            fx = m * cfg.k_speed * 2.0 * (0.0 - u)
        else:  # stop, approach without a plan: brake, hold the steering while rolling;
            # at rest straighten the wheel (the cold plans start from it straight)
            u_ref = 0.0
            delta_ref = delta if abs(u) > 0.05 else 0.0
            vd = vd_ref = -z[VDELTA] if abs(u) > 0.05 else cfg.k_steer * (0.0 - delta)
            fx = m * cfg.k_speed * 2.0 * (0.0 - u)
        vd = float(np.clip(vd, -sp.steer_rate_max, sp.steer_rate_max))
        fx = float(np.clip(fx, -sp.brake_force_max, sp.traction_force_max))
        setp = Setpoints(np.zeros(5))
        setp.delta_ref, setp.v_delta_ref, setp.u_ref = delta_ref, vd_ref, u_ref
        setp.plan_id, setp.phase = float(s.plan_id), float(PHASES.index(s.phase))
        return np.array([vd, fx]), np.array(setp[:], dtype=float)

    def _path_steer(self, s: ControllerState, z: np.ndarray, tau: float) -> tuple[float, float]:
        """(delta_ref rad, v_delta feedforward rad/s) of the approach: the plan's steer at the
        path point nearest to the truck's front axle plus tan-space feedback
        L (k_lat e + k_head theta) on the errors to that point (per metre, as the insertion's
        line follower), at most 0.3 rad."""
        cfg, L = self.cfg, self.params.wheelbase
        c, sn = np.cos(z[PSI]), np.sin(z[PSI])
        p_front = np.array([z[X] + L * c, z[Y] + L * sn])
        tau_n = s.traj.nearest_tau(p_front, tau)
        zn, wn = s.traj.reference(tau_n)
        cn, snn = np.cos(zn[PSI]), np.sin(zn[PSI])
        d = p_front - np.array([zn[X] + L * cn, zn[Y] + L * snn])
        e = float(-snn * d[0] + cn * d[1])
        th = float(wrap_angle(z[PSI] - zn[PSI]))
        s.track_error = float(np.hypot(*d))
        fb = float(np.arctan(np.tan(zn[DELTA]) + L * (cfg.track_k_lat * e
                                                      + cfg.track_k_head * th)) - zn[DELTA])
        delta_ref = float(np.clip(zn[DELTA] + np.clip(fb, -0.3, 0.3),
                                  -self.spec.delta_max, self.spec.delta_max))
        return delta_ref, s.lam * float(wn[VDCMD])

    def _reverse_follow(self, s: ControllerState, z: np.ndarray) -> float:
        """delta_ref (rad) of the back-off: reversing along the estimated pocket axis (the
        steered rear wheel leads: tan delta = L (k_lat e - k_head theta) on the front-axle
        point makes e'' + k_head e' + k_lat e = 0 per metre reversed); straight while the
        fork tips are still in (or at) the pockets."""
        cfg, L = self.cfg, self.params.wheelbase
        if self.fork_tip_depth(s, z) > -0.05:
            return 0.0
        X_PV = Pose2.from_array(s.X_OP).inverse() @ Pose2(z[X], z[Y], z[PSI])
        e = float((X_PV @ np.array([L, 0.0]))[1])
        th = float(wrap_angle(X_PV.yaw))
        return float(np.clip(np.arctan(L * (cfg.backoff_k_lat * e - cfg.backoff_k_head * th)),
                             -0.5, 0.5))

    def _line_follow(self, s: ControllerState, z: np.ndarray) -> tuple[float, float, float]:
        """(delta_ref rad, v_delta_cmd rad/s, u_ref m/s, heel distance to go m) of the
        insertion phase."""
        cfg, sp = self.cfg, self.spec
        L = self.params.wheelbase
        X_OP = s.X_OP
        X_PV = Pose2.from_array(X_OP).inverse() @ Pose2(z[X], z[Y], z[PSI])
        e = float((X_PV @ np.array([L, 0.0]))[1])  # front-axle point across the pocket axis
        th = float(wrap_angle(X_PV.yaw))
        u = max(float(z[U]), 0.0)
        e_n, th_n, delta_n, vd_n, vcmd_n = self._plan_end_reference(s, z, X_OP, u)
        k_e, k_th, k_delta, k_v = insertion_gains(cfg, self.params, u)
        delta_ref = float(np.clip(delta_n + np.arctan(
            (k_e * (e - e_n) + k_th * (th - th_n)) / k_delta), -0.5, 0.5))
        vd = vcmd_n + k_delta * (delta_ref - z[DELTA]) - k_v * (z[VDELTA] - vd_n)
        x_heel = float((X_PV @ np.array([sp.forks.heel_x, 0.0]))[0])
        d = -cfg.heel_gap - x_heel
        u_ref = float(min(cfg.entry_speed, np.sqrt(2.0 * cfg.insert_decel * max(d, 0.0))))
        return delta_ref, float(vd), u_ref, d


    def _plan_end_reference(self, s: ControllerState, z: np.ndarray, X_OP: np.ndarray,
                            u: float) -> tuple[float, float, float, float, float]:
        """The rest of the plan as the insertion's reference: (e_n m, theta_n rad, delta_n
        rad, v_delta_n rad/s, v_delta_cmd_n rad/s) of the plan point nearest to the front
        axle, its errors taken to the plan's own end pose and that end put on the current
        engagement pose (the estimate may have moved since the plan), the rates scaled to
        the truck's speed; zeros past the plan's end (or with ``insert_feedforward`` off).
        At the hand-over the truck is on the plan's last curve (steering up to ~0.45 rad,
        heading up to ~3 deg off the axis): without this the follower only sees the pose
        errors and overshoots while the steer lag unwinds the wheel."""
        if not self.cfg.insert_feedforward or s.traj is None:
            return 0.0, 0.0, 0.0, 0.0, 0.0
        L, traj = self.params.wheelbase, s.traj
        zT, _ = traj.reference(traj.T)
        X_OE = Pose2(zT[X], zT[Y], zT[PSI])
        X_EV = self.planner.engagement(Pose2.from_array(X_OP)).inverse() @ \
            Pose2(z[X], z[Y], z[PSI])
        p_front = (X_OE @ X_EV) @ np.array([L, 0.0])
        tau_n = traj.nearest_tau(p_front, traj.T - 1.5, window=1.5)
        if tau_n >= traj.T - 1e-9:
            return 0.0, 0.0, 0.0, 0.0, 0.0
        zn, wn = traj.reference(tau_n)
        X_EVn = X_OE.inverse() @ Pose2(zn[X], zn[Y], zn[PSI])
        lam = float(np.clip(u / max(float(zn[U]), 0.05), 0.0, 2.0))
        return (float((X_EVn @ np.array([L, 0.0]))[1]), float(wrap_angle(X_EVn.yaw)),
                float(zn[DELTA]), lam * float(zn[VDELTA]), lam * float(wn[VDCMD]))


def insertion_gains(cfg: ControllerConfig, params: VehicleParams,
                    u: float) -> tuple[float, float, float, float]:
    """(k_e, k_theta, k_delta, k_v) of the insertion's steer-rate command
    v_delta_cmd = k_e e + k_theta theta - k_delta delta - k_v v_delta, written as
    k_delta (delta_ref - delta) - k_v v_delta with tan delta_ref = (k_e e + k_theta theta) /
    k_delta. On e' = u theta, theta' = -u delta / L (front axle, rear steer, linearised),
    delta' = v_delta, tau v_delta' = v_delta_cmd - v_delta (the controller's tau) it places the
    poles at the roots of (s^2 + k_head u s + k_lat u^2) (s^2 + 2 zeta w s + w^2): the lateral
    pair per metre travelled, the steer pair (``insert_steer_omega``, ``insert_steer_zeta``)
    in time, at every speed u. At u = 0 delta_ref is the kinematic law
    tan delta_ref = L (k_lat e + k_head theta)."""
    kl, kh = cfg.insert_k_lat, cfg.insert_k_head
    w, zeta = cfg.insert_steer_omega, cfg.insert_steer_zeta
    tau, L = params.tau_delta, params.wheelbase
    c3 = kh * u + 2.0 * zeta * w
    c2 = w * w + 2.0 * zeta * w * kh * u + kl * u * u
    return (tau * kl * w * w * L, tau * (kh * w * w + 2.0 * zeta * w * kl * u) * L, tau * c2,
            tau * c3 - 1.0)


def rest_state(z: np.ndarray) -> np.ndarray:
    """The OCP start of a truck at rest: the measured x, y, psi and steer angle, every rate,
    slip and tire force zero. (The odometry estimate carries the gyro's bias and noise in r,
    and v and the tire forces derived from it: at u = 0 that state is inconsistent with the
    vehicle model, and the OCP from it is infeasible.)"""
    out = np.zeros(NX)
    out[[X, Y, PSI, DELTA]] = z[[X, Y, PSI, DELTA]]
    return out


def _summary(res: PlanResult) -> dict:
    """One re-plan's record (ControllerState.results): JSON-friendly, no NaN. Times in s:
    ``compute_time`` the one the budget judged (modelled, or CPU with the realtime budget),
    ``model_time`` modelled from the iterations, ``cpu_time`` / ``solve_time`` this process's
    CPU / wall time (machine-dependent)."""
    plan = res.plan
    return {"ok": res.ok, "status": res.status, "compute_time": res.compute_time,
            "model_time": res.model_time, "cpu_time": res.cpu_time,
            "solve_time": res.solve_time, "iterations": int(res.iterations),
            "warm": res.warm, "at_rest": res.at_rest, "retry": res.retry,
            "time_limited": res.time_limited, "method": res.method,
            "T": float(plan.T) if plan is not None else None,
            "J": float(plan.cost["J"]) if plan is not None else None,
            "reason": res.reason[:200]}
