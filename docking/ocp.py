"""The docking optimal control problem of the paper's Section 6 in Drake's MathematicalProgram.

Time is scaled to zeta in [0, 1], t = zeta * T, with the manoeuvre time T a decision variable
(dT/dzeta = 0 holds trivially for one scalar). The state is the vehicle state of
:mod:`docking.dynamics` augmented with the rear-wheel travelled distance s,
ds/dzeta = T sqrt(u^2 + v^2). The cost is

    J = w_T T + w_S s(1) + w_steer * int_0^1 v_delta_cmd^2 dzeta + w_drive * int_0^1 (fx/m)^2 dzeta

(the last, small term is not in the paper: it regularizes the otherwise unpenalized traction
command). Constraints: the dynamics, |delta| <= delta_max, |v_delta_cmd| <= steer-rate limit
(which bounds v_delta too, v_delta being a first-order lag of it), 0 <= u <= speed cap, the
drive/brake force limits, |u r| <= lateral-acceleration limit; boundary conditions: the measured
state at zeta = 0 and, at zeta = 1, the engagement pose with the entry speed, straight wheels and
steady straight motion (v = r = tire forces = delta = v_delta = 0).

Transcription: compressed Hermite-Simpson collocation on N uniform segments in zeta, inputs
first-order hold. Decision variables are scaled to order one. The defects are evaluated in
chunks of segments by vectorized numpy code that returns analytic Jacobians (forward-mode
:class:`docking.scalar.Jet` through the same equations the simulator integrates), which is far
cheaper than per-knot symbolic or AutoDiffXd constraints.

The program is built once; :meth:`DockingOcp.solve` only changes bounds (the measured state on
knot 0, the engagement pose on knot N) and cost coefficients, and warm-starts from the last
solution shifted to the new start.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from enum import StrEnum

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgram,
    SnoptSolver,
    SolverOptions,
)
from pydrake.trajectories import PiecewisePolynomial

from docking.collocation import HermiteSimpson, f_values, rk4_foh
from docking.dynamics import (
    DELTA,
    FX,
    FYFL,
    FYFR,
    FYR,
    NU,
    NX,
    NZ,
    PSI,
    VDCMD,
    VDELTA,
    R,
    U,
    V,
    VehicleParams,
    X,
    Y,
)
from docking.guess import engagement_pose, kinematic_guess, reach_limit, reachability
from docking.keepout import INACTIVE, FootprintDiscs, clearance, select_slots, slot_values
from docking.nlp import DockingNlp, SolverStatus
from models.errors import RlpfDockError
from models.frames import Pose2, wrap_angle
from models.vehicle import VehicleSpec

S = NX
MAX_KNOTS = 400
KEEPOUT_ROUNDS = 3  # solves with the keep-out slots re-selected on the last plan's knots
KEEPOUT_TOL = 1e-3  # m, a plan may enter a keep-out radius by this much (the solvers' tolerance)


class DockingInputError(RlpfDockError, ValueError):
    """Invalid arguments to the docking planner (non-finite state, bad weights, bad knots...)."""


class PlanStatus(StrEnum):
    """Outcome of a docking plan; only SUCCESS is a plan to execute."""

    SUCCESS = "success"
    PALLET_BEHIND = "pallet_behind"
    BAD_APPROACH_ANGLE = "bad_approach_angle"
    TOO_CLOSE = "too_close"
    INFEASIBLE = "infeasible"
    ITERATION_LIMIT = "iteration_limit"
    SOLVER_FAILED = "solver_failed"
    LIMIT_VIOLATION = "limit_violation"
    INACCURATE = "inaccurate"  # the collocation error estimate exceeds the docking tolerance
    TARGET_MISSED = "target_missed"  # soft terminal pose: the plan ends too far from it
    TIME_LIMIT = "time_limit"  # real-time mode: stopped by the CPU-time limit (resumable)
    UNREACHABLE = "unreachable"  # near the edge of reachability: no plan, the reason names
    #   the binding limit (turn radius, lateral offset)
    BLOCKED = "blocked"  # keep-out slots: the plan still passes an obstacle point closer than
    #   its keep-out radius after KEEPOUT_ROUNDS re-selections of the slots


# solver outcome -> plan status (a converged solve is SUCCESS until a plan check fails)
PLAN_STATUS = {
    SolverStatus.CONVERGED: PlanStatus.SUCCESS,
    SolverStatus.ITERATION_LIMIT: PlanStatus.ITERATION_LIMIT,
    SolverStatus.TIME_LIMIT: PlanStatus.TIME_LIMIT,
    SolverStatus.INFEASIBLE: PlanStatus.INFEASIBLE,
    SolverStatus.LINE_SEARCH_FAILED: PlanStatus.SOLVER_FAILED,
    SolverStatus.STALLED: PlanStatus.SOLVER_FAILED,
    SolverStatus.SINGULAR: PlanStatus.SOLVER_FAILED,
    SolverStatus.NUMERICAL: PlanStatus.SOLVER_FAILED,
    SolverStatus.FAILED: PlanStatus.SOLVER_FAILED,
}
# the limits a converged plan is checked against between the knots (DockingOcp.check_limits),
# in the order the first violated one is named, with the excess each tolerates
LIMIT_CHECKS = (
    ("|delta| <= delta_max (rad)", 1e-3),
    ("|v_delta| <= steer rate max (rad/s)", 1e-3),
    ("u <= docking speed (m/s)", 2e-3),
    ("u >= 0 (m/s)", 2e-3),
    ("|v_delta_cmd| <= steer rate max (rad/s)", 1e-6),
    ("fx <= traction limit (N)", 1e-3),
    ("fx >= -brake limit (N)", 1e-3),
    ("|u r| <= lateral accel max (m/s^2)", 1e-3),
)


def limit_verdict(excess: tuple[float, ...], plan: DockingPlan, N: int) -> tuple[float, str]:
    """(worst excess, message) of a plan from the largest excess of each of LIMIT_CHECKS (in
    its order; '' when every check is within its tolerance and the end pose is reached)."""
    worst, msg = 0.0, ""
    for (name, tol), e in zip(LIMIT_CHECKS, excess, strict=True):
        e = float(e)
        worst = max(worst, e)
        if e > tol and not msg:
            msg = f"limit violated: {name} by {e:.4g}"
    end_err = float(np.hypot(plan.z[N, X] - plan.target.x, plan.z[N, Y] - plan.target.y))
    if end_err > 1e-3 and not msg and not plan.soft_terminal:
        msg = f"end pose misses the engagement pose by {end_err:.4f} m"
    return worst, msg


# failed cold plans that are UNREACHABLE when the geometry is near the edge of reachability
UNREACHABLE_CANDIDATES = (PlanStatus.INFEASIBLE, PlanStatus.ITERATION_LIMIT,
                          PlanStatus.SOLVER_FAILED, PlanStatus.LIMIT_VIOLATION,
                          PlanStatus.INACCURATE)
# solve methods: the solvers of the NLP interface (docking.nlp) and "nlp", Drake's
# SNOPT / IPOPT (quasi-Newton) on the MathematicalProgram (``OcpSettings.solver``)
INTERFACE_METHODS = ("ipm", "ipopt_exact")
METHODS = (*INTERFACE_METHODS, "nlp")
# the method of a plan refused before any solver ran (the reachability checks: pallet behind,
# too close, bad approach angle): no iterations, no solver time
NO_SOLVER = ""
# the fastest at equal success, measured by ``bench ocp`` (issue 12; docs/vehicle_model.md),
# 150 problems per N at N = 20 / 40 / 80 (/work/runs/ocp150_s6, the banded LDL' of
# docking/kkt.py): cold, the interior point (150 / 150 / 150 checked plans, as IPOPT's; the
# same optimum on 134 / 145 / 149; median CPU 0.79 / 0.64 / 0.49x IPOPT's), with IPOPT as the
# alternate when it fails (before the LDL': IPOPT, the interior point 1.7-2.0x its time and
# 48 / 49 / 48 of 50); warm, the interior point with IPOPT warm as its fallback (0.62 / 0.43
# / 0.36x IPOPT warm's; alone 129 / 146 / 150 of 150, IPOPT 128 / 146 / 150: the failures
# are plans both reject as inaccurate)
MEASURED_COLD_METHOD = "ipm"
MEASURED_WARM_METHOD = "ipm"


@dataclass(frozen=True)
class SolveOptions:
    """Options of one :meth:`DockingOcp.solve` call (None: the settings' value).

    ``method``: "ipopt_exact" (IPOPT with exact Hessians, :mod:`docking.casadi_ipopt`),
    "ipm" (the hand-written interior point, :mod:`docking.ipm`) or "nlp" (Drake's SNOPT /
    IPOPT); ``max_iter``: the iteration budget of each attempt (deterministic; an attempt is
    one kinematic guess of one solver);
    ``time_limit``: CPU s over all attempts, the real-time mode (None: no time limit, the
    result depends on the inputs only); ``fallback``: to the Drake NLP solver when the
    interface solver fails."""

    method: str | None = None
    max_iter: int | None = None
    time_limit: float | None = None
    fallback: bool | None = None
    alternate: bool | None = None  # a failed cold plan tried with the other interface solver
    #   (None: settings.cold_alternate when ``fallback``, else no: a budgeted call stays in it)
    warm_fallback: bool | None = None  # a failed warm interior-point re-plan solved by IPOPT
    #   warm within what is left of the budgets (None: settings.warm_fallback)
    restart: bool | None = None  # a failed warm solve restarted from the same guess without
    #   its multipliers (None: yes; a refinement's is not, see DockingOcp._refined)


@dataclass(frozen=True)
class _Request:
    """One solve's data: pallet, start (11), engagement pose, end (x, y, psi, u), warm,
    soft terminal and its weights (3)."""

    pallet: Pose2
    z0: np.ndarray
    target: Pose2
    end: np.ndarray
    warm: bool
    soft: bool
    w_end: np.ndarray


@dataclass(frozen=True)
class OcpWeights:
    """Cost weights: w_time (1/s), w_dist (1/m), w_steer (s^2/rad^2), w_drive (s^4/m^2)."""

    w_time: float = 0.2
    w_dist: float = 0.2
    w_steer: float = 1.0
    w_drive: float = 0.05

    def validate(self) -> OcpWeights:
        vals = asdict(self)
        for k, v in vals.items():
            if not np.isfinite(v) or v < 0:
                raise DockingInputError(f"weight {k} must be finite and >= 0, got {v}")
        if self.w_time == 0 and self.w_dist == 0:
            raise DockingInputError("w_time and w_dist cannot both be 0 (T is then unbounded)")
        return self


@dataclass(frozen=True)
class OcpSettings:
    """Transcription and solver settings of a :class:`DockingOcp`."""

    knots: int = 40  # N segments (N + 1 knots)
    entry_speed: float = 0.3  # m/s at engagement
    standoff: float = 0.0  # m, fork tips this far before the pallet face at the end
    solver: str = "snopt"  # "snopt" or "ipopt"
    chunk: int = 20  # segments per defect constraint binding
    scaled: bool = True  # scale the decision variables to order one
    steady_end: str = "rates"  # "none", "rates" (v = r = 0) or "full" (also tire forces = 0)
    t_min: float = 0.5  # s
    t_max: float = 60.0  # s
    knot_margin: float = 0.005  # relative tightening of the steer limit at the knots
    speed_margin: float = 0.03  # relative tightening of the speed cap at the knots
    u_min: float = 0.15  # m/s, the truck keeps rolling (no stop-and-steer): below ~3 eps_v the
    # regularized slip dynamics get stiff and the collocation loses accuracy
    u_min_start: float = 0.05  # m/s, floor on the first start_fraction of the knots, where the
    start_fraction: float = 0.125  # truck may still be accelerating from rest
    verify_points: int = 8  # interpolated checks of the limits per segment
    accuracy_pos: float = 0.01  # m, largest accepted estimated end error of the integrated plan
    accuracy_yaw: float = np.radians(0.2)  # rad
    accuracy_substeps: int = 8  # RK4 steps per segment for the error estimate
    # a solver of the NLP interface first, Drake's NLP solver (``solver``) as the fallback when
    # it does not converge: "ipopt_exact" (IPOPT with exact Hessians, docking/casadi_ipopt.py)
    # or "ipm" (the hand-written interior point, docking/ipm.py); "nlp": the NLP solver only.
    # Measured (``bench ocp``, issue 12): the interior point wins cold (MEASURED_COLD_METHOD)
    # and warm (MEASURED_WARM_METHOD). The closed loop's modelled compute time counts
    # the iterations of either (sim/closed_loop/planner.py)
    cold_method: str = MEASURED_COLD_METHOD
    warm_method: str = MEASURED_WARM_METHOD
    ipm_max_iter: int = 60  # interior-point iterations of a warm re-solve (and its restart)
    ipm_cold_max_iter: int = 100  # of a cold solve (~3 ms each at N = 30; SNOPT costs more)
    # the kinematic guesses a cold interior-point solve tries in turn: their cruise speed as a
    # fraction of the docking speed limit (a slower path succeeds in about half of the cases
    # where the first converges to a poor local solution or not at all)
    cold_guess_speeds: tuple[float, ...] = (1.0, 0.5, 0.3)
    # "hard": the engagement x, y, psi are equality bounds on the last knot; "soft": they are
    # a heavy quadratic penalty instead (the program is then feasible even when the target has
    # jumped out of reach or the horizon is short, as in receding-horizon re-plans), and a
    # plan ending farther than terminal_tol_pos / terminal_tol_yaw from it is TARGET_MISSED;
    # "soft_warm": soft for warm re-solves, hard for cold solves (from the kinematic guess
    # the penalty form has poor local solutions: the solvers stop short of the target)
    terminal: str = "hard"
    # warm re-solves: the start's lateral velocity and tire forces, which no sensor measures,
    # "given" (as passed in) or "plan": the last plan's prediction at the start (an estimate
    # made from noisy yaw rate through the steep tire curve jumps by hundreds of N between
    # re-plans, and every jump is a transient the re-solve has to plan anew)
    start_unmeasured: str = "given"
    # a cold plan rejected as INACCURATE is solved again on this many times the segments
    # (1: never; the plan then has refine_factor * knots + 1 knots), at most refine_levels
    # times in a row while it stays INACCURATE
    refine_factor: int = 2
    refine_levels: int = 2
    # a failed cold plan of one solver of the NLP interface is tried with the other (in the
    # deterministic mode, before the NLP fallback; SolveOptions.alternate)
    cold_alternate: bool = True
    # a cold plan rejected as INACCURATE is refined at once, before the next kinematic guess
    # (those mostly converge to the same optimum, each for a cold solve's iterations); False:
    # after every guess, the most accurate of them
    refine_first: bool = True
    # a warm re-plan the interior point fails (not at its time limit) is solved by IPOPT with
    # exact Hessians from the same shifted guess, within what is left of the call's iteration
    # and time budgets; the plan says so (fallback_status: the interior point's outcome)
    warm_fallback: bool = True
    # a warm re-plan re-samples the solvers' stored multipliers at the shifted knots' old
    # times, as the primal guess is (a bound active at a knot's old time stays active there)
    shift_multipliers: bool = True
    terminal_weight_pos: float = 1e4  # 1/m^2
    terminal_weight_yaw: float = 1e4  # 1/rad^2
    terminal_tol_pos: float = 0.01  # m
    terminal_tol_yaw: float = float(np.radians(0.3))  # rad
    # obstacles (solve(..., obstacles=points)): keep-out slots per knot (docking/keepout.py;
    # 0: the program has none and takes no obstacles), the margin kept around the truck's
    # body (half of it around the forks) and the radius of an obstacle point (m)
    keepout_slots: int = 0
    keepout_margin: float = 0.06
    keepout_point_radius: float = 0.0


@dataclass
class DockingPlan:
    """A solved (or failed) docking OCP. Arrays: t (N+1,) s, z (N+1, 12) state + s, w (N+1, 2)."""

    status: PlanStatus
    reason: str
    t: np.ndarray
    z: np.ndarray
    w: np.ndarray
    T: float
    cost: dict[str, float]
    pallet: Pose2
    start: np.ndarray
    target: Pose2
    solver: str  # method: "ipm", "ipopt_exact", "snopt", "ipopt", "ipm+snopt" / "ipm+ipopt"
    #   (fallback) or NO_SOLVER (refused by the reachability checks before any solve)
    solve_time: float  # s, wall time of the solve, up to the checked plan (limits, accuracy)
    python_time: float  # s, in the numpy defect/derivative evaluation during the solve
    iterations: int | None = None  # major iterations when the solver reports them
    solver_info: int | None = None
    max_violation: float = 0.0
    end_error_estimate: tuple[float, float] = (0.0, 0.0)  # m, rad (see estimate_end_error)
    warm: bool = False
    settings: dict = field(default_factory=dict)
    cpu_time: float = float("nan")  # s, CPU time of the solver call (this process): what the
    #   solve takes on a dedicated core when the machine is shared
    linalg_time: float = float("nan")  # s, the interior point's KKT assembly and LU (nan for
    #   a plan of the NLP solver)
    end_miss: tuple[float, float] = (0.0, 0.0)  # m, rad: last knot off the engagement pose
    soft_terminal: bool = False  # the engagement pose was a penalty (end_miss within the
    #   settings' terminal_tol_*), not an equality
    solver_status: SolverStatus | None = None  # the interface solver's last outcome
    fallback_status: PlanStatus | None = None  # a warm re-plan of the interior point that
    #   failed with this status and was solved by IPOPT warm instead (``warm_fallback``)
    fallback_solver_status: SolverStatus | None = None  # the interior point's own outcome
    #   (CONVERGED when its plan failed a check)
    fallback_cpu_time: float = 0.0  # s, CPU of that failed solve (part of cpu_time)
    refine_tried: bool = False  # an INACCURATE cold plan whose refinement failed already
    _trajectories: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def success(self) -> bool:
        return self.status is PlanStatus.SUCCESS

    def __getstate__(self) -> dict:
        """Pickled and copied without the cached trajectories (Drake's are not picklable)."""
        state = self.__dict__.copy()
        state["_trajectories"] = {}
        return state

    @property
    def distance(self) -> float:
        """Rear-wheel travelled distance s(1) (m)."""
        return float(self.z[-1, S])

    def state_trajectory(self, params: VehicleParams) -> PiecewisePolynomial:
        """Cubic Hermite interpolation of the 11 vehicle states (the collocation polynomial).
        Built once per plan and params (~1 ms at N = 40: the closed loop's executor and the
        next warm start share it) while t, z and w stay the same arrays; read-only."""
        key = ("z", self.t, self.z, self.w)
        hit = self._trajectories.get("z")
        if hit is not None and all(a is b for a, b in zip(hit[0][1:], key[1:], strict=True)) \
                and hit[1] == params:
            return hit[2]
        zdot = f_values(self.z[:, :NX], self.w, params)[:, :NX].T  # the compiled kernels
        traj = PiecewisePolynomial.CubicHermite(self.t, self.z[:, :NX].T, zdot)
        self._trajectories["z"] = (key, params, traj)
        return traj

    def input_trajectory(self) -> PiecewisePolynomial:
        """First-order hold of (v_delta_cmd rad/s, fx N), as used by the transcription
        (built once per plan like :meth:`state_trajectory`; read-only)."""
        hit = self._trajectories.get("w")
        if hit is not None and hit[0][0] is self.t and hit[0][1] is self.w:
            return hit[1]
        traj = PiecewisePolynomial.FirstOrderHold(self.t, self.w.T)
        self._trajectories["w"] = ((self.t, self.w), traj)
        return traj

    def knot_rates(self, params: VehicleParams) -> np.ndarray:
        """d(vehicle state)/dt (N+1, 11) at the knots: the Hermite interpolation's slopes."""
        return f_values(self.z[:, :NX], self.w, params)[:, :NX]

    def states_at(self, tq: np.ndarray, params: VehicleParams,
                  zdot: np.ndarray | None = None) -> np.ndarray:
        """The 11 vehicle states (len(tq), 11) at the times tq (s, clipped to [0, T]) of the
        cubic Hermite interpolation :meth:`state_trajectory` builds (the same polynomial,
        evaluated vectorized in numpy: it agrees with Drake's to rounding); ``zdot``: the
        :meth:`knot_rates` if already computed."""
        t = self.t
        zdot = self.knot_rates(params) if zdot is None else zdot
        tq = np.clip(np.asarray(tq, dtype=float), t[0], t[-1])
        k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
        hk = (t[k + 1] - t[k])[:, None]
        s = (tq - t[k])[:, None] / hk
        s2, s3 = s * s, s * s * s
        z = self.z[:, :NX]
        return ((2.0 * s3 - 3.0 * s2 + 1.0) * z[k] + (s3 - 2.0 * s2 + s) * hk * zdot[k]
                + (3.0 * s2 - 2.0 * s3) * z[k + 1] + (s3 - s2) * hk * zdot[k + 1])

    def inputs_at(self, tq: np.ndarray) -> np.ndarray:
        """(v_delta_cmd, fx) (len(tq), 2) at the times tq of the first-order hold."""
        t = self.t
        tq = np.clip(np.asarray(tq, dtype=float), t[0], t[-1])
        k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
        s = ((tq - t[k]) / (t[k + 1] - t[k]))[:, None]
        return self.w[k] + s * (self.w[k + 1] - self.w[k])


class DockingOcp:
    """The docking OCP for one vehicle, built once and re-solved in place.

    >>> ocp = DockingOcp(load_vehicle("reference-forklift"))
    >>> plan = ocp.solve(start=[0, 0, 0, 0.5], pallet=Pose2(5.0, 0.5, 0.1))
    """

    def __init__(self, spec: VehicleSpec, settings: OcpSettings | None = None,
                 weights: OcpWeights | None = None, solver_options: dict | None = None,
                 params: VehicleParams | None = None):
        self.spec = spec
        self.settings = settings or OcpSettings()
        self.weights = (weights or OcpWeights()).validate()
        self.params = params or VehicleParams.from_spec(spec)
        st = self.settings
        if int(st.knots) != st.knots or st.knots < 4 or st.knots > MAX_KNOTS:
            raise DockingInputError(
                f"knots must be an integer in [4, {MAX_KNOTS}], got {st.knots}")
        for name in ("cold_method", "warm_method"):
            if getattr(st, name) not in METHODS:
                raise DockingInputError(
                    f"{name} must be one of {METHODS}, got {getattr(st, name)!r}")
        if st.start_unmeasured not in ("given", "plan"):
            raise DockingInputError(
                f"start_unmeasured must be 'given' or 'plan', got {st.start_unmeasured!r}")
        if st.terminal not in ("hard", "soft", "soft_warm"):
            raise DockingInputError(
                f"terminal must be 'hard', 'soft' or 'soft_warm', got {st.terminal!r}")
        if st.solver not in ("snopt", "ipopt"):
            raise DockingInputError(f"solver must be 'snopt' or 'ipopt', got {st.solver!r}")
        if not 0.0 <= st.entry_speed <= spec.docking_speed_max:
            raise DockingInputError(
                f"entry speed must be in [0, {spec.docking_speed_max}] m/s, got {st.entry_speed}")
        self.N = int(st.knots)
        self.hs = HermiteSimpson(self.N, self.params)
        if int(st.keepout_slots) != st.keepout_slots or st.keepout_slots < 0:
            raise DockingInputError(
                f"keepout_slots must be an integer >= 0, got {st.keepout_slots}")
        self.discs = FootprintDiscs.from_spec(spec)
        self.keepout_rho = self.discs.rho(st.keepout_margin, st.keepout_point_radius)
        self.obstacles = np.zeros((0, 2))  # obstacle points (m, 2) in R of the current solve
        self._scales()
        self._build()
        self._solver = SnoptSolver() if st.solver == "snopt" else IpoptSolver()
        if not self._solver.available() or not self._solver.enabled():
            raise DockingInputError(f"solver {st.solver} is not available in this Drake build")
        self.solver_options = self._default_options()
        self.solver_options.update(solver_options or {})
        self._last: DockingPlan | None = None
        # a warm re-solve stopped by its time limit: its iterate is the next warm start
        self._resume: DockingPlan | None = None
        self.nlp = DockingNlp(self)  # the problem interface its solvers see
        self._solvers: dict = {}  # solvers of self.nlp by method, built on first use
        self._mult_plan: dict = {}  # method -> the plan its solver's multipliers belong to
        self._notes: list[str] = []  # the last interface solve's attempts (for a fallback)
        self._fine: DockingOcp | None = None  # the twin on refine_factor x N segments
        self._twin = False  # this is another program's twin (no cold solve on a finer one)
        self.python_time = 0.0
        self.n_evals = 0
        self.ipm_time_limit: float | None = None  # s, CPU-time budget of the interior point
        self.nlp_fallback = True  # fall back to the NLP solver when the interior point fails

    # --- construction ---------------------------------------------------------------------------
    def _scales(self) -> None:
        sp = self.spec
        fz = sp.mass * 9.81 / 3.0
        if self.settings.scaled:
            self.sz = np.array([2.0, 2.0, 1.0, 1.0, 0.3, 0.3, fz, fz, fz, 1.0, 1.0, 5.0])
            self.sw = np.array([1.0, sp.mass * 1.0])
            self.sT = 10.0
        else:
            self.sz, self.sw, self.sT = np.ones(NZ), np.ones(NU), 1.0

    def _build(self) -> None:
        N, sp, st = self.N, self.spec, self.settings
        prog = MathematicalProgram()
        self.prog = prog
        self.Zv = prog.NewContinuousVariables(N + 1, NZ, "z")
        self.Wv = prog.NewContinuousVariables(N + 1, NU, "w")
        self.Tv = prog.NewContinuousVariables(1, "T")
        self._zidx = np.array(prog.FindDecisionVariableIndices(self.Zv.ravel())).reshape(N + 1, NZ)
        self._widx = np.array(prog.FindDecisionVariableIndices(self.Wv.ravel())).reshape(N + 1, NU)
        self._tidx = prog.FindDecisionVariableIndex(self.Tv[0])
        # bounds: one bounding box per block, updated in place by solve()
        self._zlb, self._zub = self._path_state_bounds(None)
        self.zbox = prog.AddBoundingBoxConstraint(
            (self._zlb / self.sz).ravel(), (self._zub / self.sz).ravel(), self.Zv.ravel())
        wlb = np.tile([-sp.steer_rate_max, -sp.brake_force_max], (N + 1, 1))
        wub = np.tile([sp.steer_rate_max, sp.traction_force_max], (N + 1, 1))
        wlb[N, VDCMD] = wub[N, VDCMD] = 0.0  # the steering stays still at engagement
        self.wbox = prog.AddBoundingBoxConstraint(
            (wlb / self.sw).ravel(), (wub / self.sw).ravel(), self.Wv.ravel())
        self.tbox = prog.AddBoundingBoxConstraint(st.t_min / self.sT, st.t_max / self.sT,
                                                  self.Tv)
        # dynamics defects + lateral acceleration, in chunks of segments
        self.defect_bindings = []
        self.defect_functions = []
        a_lat = sp.lateral_accel_max
        for k0 in range(0, N, st.chunk):
            k1 = min(N, k0 + st.chunk)
            nseg = k1 - k0
            vars_ = np.concatenate([self.Zv[k0:k1 + 1].ravel(), self.Wv[k0:k1 + 1].ravel(),
                                    self.Tv])
            lb = np.r_[np.zeros(nseg * NZ), -a_lat * np.ones(nseg)]
            ub = np.r_[np.zeros(nseg * NZ), a_lat * np.ones(nseg)]
            fn = self._make_defect(nseg)
            self.defect_functions.append(fn)
            b = prog.AddConstraint(fn, lb, ub, vars_)
            b.evaluator().SetGradientSparsityPattern(self._sparsity(fn, nseg))
            b.evaluator().set_description(f"hs_defects_{k0}_{k1}")
            self.defect_bindings.append(b)
        self._build_keepout()
        # costs
        w = self.weights
        self.lin_cost = prog.AddLinearCost(
            np.array([w.w_time * self.sT, w.w_dist * self.sz[S]]), 0.0,
            np.array([self.Tv[0], self.Zv[N, S]]))
        q = self._foh_quadratic()
        self.steer_cost = prog.AddQuadraticCost(
            2 * w.w_steer * self.sw[VDCMD] ** 2 * q, np.zeros(N + 1), self.Wv[:, VDCMD],
            is_convex=True)
        self.drive_cost = prog.AddQuadraticCost(
            2 * w.w_drive * (self.sw[FX] / sp.mass) ** 2 * q, np.zeros(N + 1), self.Wv[:, FX],
            is_convex=True)
        # soft terminal pose (zero unless settings.terminal == "soft"; updated per solve)
        self.end_cost = prog.AddQuadraticCost(np.zeros((3, 3)), np.zeros(3),
                                              self.Zv[N, [X, Y, PSI]], is_convex=True)

    def _build_keepout(self) -> None:
        """The keep-out slots of knots 1..N (settings.keepout_slots each): their parameters
        and activity, set by :meth:`_select_keepout` per solve, and one constraint binding
        (for the NLP solver; the interface reads the same arrays through the DockingNlp)."""
        N, K = self.N, int(self.settings.keepout_slots)
        self.keepout_params = np.tile(np.asarray(INACTIVE, dtype=float), (N, K, 1))
        self.keepout_active = np.zeros((N, K), dtype=bool)
        self.keepout_binding = None
        if K == 0:
            return
        sc = self.sz[[X, Y, PSI]]
        nv = 3 * N

        def evaluate(x: np.ndarray):
            pose = x.reshape(N, 3) * sc
            g, grad, _ = slot_values(pose[:, None, :], self.keepout_params)
            J = np.zeros((N * K, nv))
            rows = np.arange(N * K)
            cols = 3 * np.repeat(np.arange(N), K)
            for i in range(3):
                J[rows, cols + i] = grad[..., i].ravel() * sc[i]
            return g.ravel(), J

        def constraint(x):
            if x.dtype == object:
                val, J = evaluate(ExtractValue(x).ravel())
                return InitializeAutoDiff(val, J @ ExtractGradient(x)).ravel()
            return evaluate(np.asarray(x, dtype=float))[0]

        b = self.prog.AddConstraint(constraint, np.full(N * K, -np.inf), np.full(N * K, np.inf),
                                    self.Zv[1:, [X, Y, PSI]].ravel())
        b.evaluator().set_description("keepout_slots")
        self.keepout_binding = b

    def _select_keepout(self, x: np.ndarray) -> None:
        """Fill the keep-out slots from the knot poses of the scaled vector x (a guess or a
        plan): per knot the (disc, point) pairs of least clearance (docking.keepout)."""
        if self.keepout_binding is None:
            return
        poses = x[self._zidx[1:][:, [X, Y, PSI]]] * self.sz[[X, Y, PSI]]
        params, active = select_slots(self.obstacles, poses, self.discs, self.keepout_rho,
                                      self.nlp.slots)
        self.keepout_params[...] = params
        self.keepout_active[...] = active
        self.keepout_binding.evaluator().UpdateLowerBound(
            np.where(active, 0.0, -np.inf).ravel())

    def plan_clearance(self, plan: DockingPlan) -> float:
        """Smallest clearance (m) of the plan's knots 1..N from the obstacle points: the
        distance of a footprint disc's centre to a point less its keep-out radius (+inf
        without obstacles)."""
        if not len(self.obstacles) or not plan.z.size:
            return float("inf")
        return float(np.min(clearance(self.obstacles, plan.z[1:, [X, Y, PSI]], self.discs,
                                      self.keepout_rho)))

    def _foh_quadratic(self) -> np.ndarray:
        """Q with a^T Q a = int_0^1 a(zeta)^2 dzeta for a first-order hold on the knots."""
        N = self.N
        d = np.full(N + 1, 2.0 / 3.0)
        d[[0, N]] = 1.0 / 3.0
        q = np.diag(d) + np.diag(np.full(N, 1.0 / 6.0), 1) + np.diag(np.full(N, 1.0 / 6.0), -1)
        return q / N

    def _path_state_bounds(self, start: np.ndarray | None):
        """Physical state bounds (N+1, 12) for all knots; knot 0 = start, knot N = free here."""
        sp, N = self.spec, self.N
        marg = 1.0 - self.settings.knot_margin
        big = 1e3
        fzmax = 2.0 * sp.tires.mu * sp.mass * 9.81
        umax = sp.docking_speed_max * (1.0 - self.settings.speed_margin)
        vdmax = sp.steer_rate_max
        if start is not None:
            umax = max(umax, float(start[U]))
            vdmax = max(vdmax, abs(float(start[VDELTA])))
        umin = min(self.settings.u_min, self.settings.entry_speed)
        lb = np.array([-big, -big, -big, umin, -5.0, -5.0, -fzmax, -fzmax, -fzmax,
                       -sp.delta_max * marg, -vdmax, 0.0])
        ub = np.array([big, big, big, umax, 5.0, 5.0, fzmax, fzmax, fzmax,
                       sp.delta_max * marg, vdmax, big])
        lbs, ubs = np.tile(lb, (N + 1, 1)), np.tile(ub, (N + 1, 1))
        # the first knots may still be accelerating from rest: a lower floor there
        n_start = max(1, int(np.ceil(self.settings.start_fraction * N)))
        lbs[:n_start + 1, U] = min(self.settings.u_min_start, umin)
        return lbs, ubs

    def _sparsity(self, fn, nseg: int) -> list[tuple[int, int]]:
        """Structural nonzeros of a defect chunk's Jacobian: the union of the nonzeros at a few
        random points (the equations have no data-dependent sparsity)."""
        nk = nseg + 1
        nvar = nk * (NZ + NU) + 1
        rng = np.random.default_rng(12345)
        mask = None
        for _ in range(3):
            x = rng.normal(0.0, 0.5, nvar)
            x[-1] = rng.uniform(0.3, 1.0)
            _, J = fn.evaluate(x, True)
            mask = (J != 0.0) if mask is None else (mask | (J != 0.0))
        rows, cols = np.nonzero(mask)
        return list(zip(rows.tolist(), cols.tolist(), strict=True))

    # --- the defect evaluation ------------------------------------------------------------------
    def _make_defect(self, nseg: int):
        """The constraint function of a chunk of nseg segments for the Drake program: the
        scaled defects and |u r| rows, with the analytic Jacobian in the chunk's variables
        (z of nseg+1 knots, w of nseg+1 knots, T), assembled from docking.collocation's blocks."""
        nk = nseg + 1
        sz, sw, sT = self.sz, self.sw, self.sT
        nrow = nseg * NZ + nseg
        nvar = nk * (NZ + NU) + 1
        # chunk columns of each knot's 14 variables (z 12, w 2) and of T
        kcols = np.concatenate([np.arange(nk * NZ).reshape(nk, NZ),
                                nk * NZ + np.arange(nk * NU).reshape(nk, NU)], axis=1)
        tcol = nvar - 1
        rows = np.arange(nseg * NZ).reshape(nseg, NZ)
        kscale = np.concatenate([np.tile(sz, (nk, 1)), np.tile(sw, (nk, 1))], axis=1)
        lat_rows = nseg * NZ + np.arange(nseg)
        r_ = rows[:, :, None]

        def evaluate(x: np.ndarray, with_jac: bool):
            zk = x[:nk * NZ].reshape(nk, NZ) * sz
            wk = x[nk * NZ:nk * (NZ + NU)].reshape(nk, NU) * sw
            T = x[-1] * sT
            ev = self.hs.evaluate(zk, wk, T, with_jac)
            lat = zk[1:, U] * zk[1:, R]
            val = np.concatenate([(ev["d"] / sz).ravel(), lat])
            if not with_jac:
                return val, None
            J = np.zeros((nrow, nvar))
            J[r_, kcols[:-1][:, None, :]] = ev["D0"] / sz[None, :, None] * kscale[:-1, None, :]
            J[r_, kcols[1:][:, None, :]] = ev["D1"] / sz[None, :, None] * kscale[1:, None, :]
            J[rows, tcol] = ev["DT"] / sz[None, :] * sT
            J[lat_rows, kcols[1:, U]] = zk[1:, R] * sz[U]
            J[lat_rows, kcols[1:, R]] = zk[1:, U] * sz[R]
            return val, J

        def constraint(x):
            t0 = time.perf_counter()
            if x.dtype == object:
                xv = ExtractValue(x).ravel()
                val, J = evaluate(xv, True)
                G = ExtractGradient(x)
                if G.shape != (nvar, nvar) or not np.array_equal(G, np.eye(nvar)):
                    J = J @ G
                out = InitializeAutoDiff(val, J).ravel()
            else:
                out = evaluate(np.asarray(x, dtype=float), False)[0]
            self.python_time += time.perf_counter() - t0
            self.n_evals += 1
            return out

        constraint.evaluate = evaluate  # for tests of the analytic Jacobian
        return constraint

    # --- solving --------------------------------------------------------------------------------
    def _default_options(self) -> dict:
        if self.settings.solver == "snopt":
            return {"Major feasibility tolerance": 1e-6, "Major optimality tolerance": 1e-4,
                    "Minor feasibility tolerance": 1e-6, "Major iterations limit": 500,
                    "Iterations limit": 20000, "Superbasics limit": 2000,
                    "Scale option": 0 if self.settings.scaled else 1,
                    "Time limit": 30.0}
        return {"tol": 1e-6, "constr_viol_tol": 1e-6, "max_iter": 1000,
                "print_level": 0, "spral_scaling": "none", "mu_strategy": "adaptive",
                "max_cpu_time": 60.0}

    def _options(self) -> SolverOptions:
        opts = SolverOptions()
        sid = self._solver.solver_id()
        for k, v in self.solver_options.items():
            if isinstance(v, bool | int) and not isinstance(v, float):
                opts.SetOption(sid, k, int(v))
            elif isinstance(v, float):
                opts.SetOption(sid, k, float(v))
            else:
                opts.SetOption(sid, k, str(v))
        return opts

    def set_weights(self, weights: OcpWeights) -> None:
        """Change the cost weights of the existing program (coefficients updated in place)."""
        w = weights.validate()
        self.weights = w
        self.lin_cost.evaluator().UpdateCoefficients(
            np.array([w.w_time * self.sT, w.w_dist * self.sz[S]]), 0.0)
        q = self._foh_quadratic()
        self.steer_cost.evaluator().UpdateCoefficients(
            2 * w.w_steer * self.sw[VDCMD] ** 2 * q, np.zeros(self.N + 1))
        self.drive_cost.evaluator().UpdateCoefficients(
            2 * w.w_drive * (self.sw[FX] / self.spec.mass) ** 2 * q, np.zeros(self.N + 1))

    def full_start(self, start) -> np.ndarray:
        """The 11-state start from (x, y, psi, u) (wheels straight, no slip) or 11 numbers."""
        s = np.asarray(start, dtype=float).ravel()
        if s.shape == (4,):
            s = np.r_[s, np.zeros(NX - 4)]
        if s.shape != (NX,) or not np.all(np.isfinite(s)):
            raise DockingInputError(
                f"start must be 4 (x, y, psi, u) or {NX} finite numbers, got {start!r}")
        if s[U] < -0.05:
            raise DockingInputError(f"start speed u = {s[U]:.3f} m/s: forward docking only")
        if s[U] > self.spec.speed_max:
            raise DockingInputError(f"start speed u = {s[U]:.3f} m/s above the vehicle limit")
        s[DELTA] = float(np.clip(s[DELTA], -self.spec.delta_max, self.spec.delta_max))
        return s

    def solve(self, start, pallet: Pose2 | tuple | np.ndarray, *,
              weights: OcpWeights | None = None, warm_start: bool = True,
              guess: tuple[np.ndarray, np.ndarray, float] | None = None,
              options: SolveOptions | None = None,
              obstacles: np.ndarray | None = None) -> DockingPlan:
        """Plan from ``start`` (4 or 11 numbers in R) to the pallet X_RP; never raises for an
        infeasible target (see :class:`PlanStatus`), raises DockingInputError for bad input.
        ``options`` (per call, as Drake's ``Solve(prog, x0, solver_options)``): method,
        iteration budget, real-time limit, fallback; None: the settings' and the attributes
        ``ipm_time_limit`` / ``nlp_fallback``. ``obstacles``: points (m, 2) in R the truck's
        footprint keeps clear of (keep-out slots, ``settings.keepout_slots`` > 0); a plan that
        still passes one after KEEPOUT_ROUNDS selections of the slots is BLOCKED."""
        self.obstacles = self._check_obstacles(obstacles)
        plan = self._solve_once(start, pallet, weights=weights, warm_start=warm_start,
                                guess=guess, options=options)
        for _ in range(KEEPOUT_ROUNDS - 1):
            if plan.status is not PlanStatus.BLOCKED:
                break
            # the slots chosen on this plan's knots, solved from it
            nxt = self._solve_once(start, pallet, guess=(plan.z, plan.w, plan.T),
                                   options=options)
            nxt.solve_time += plan.solve_time
            nxt.cpu_time += plan.cpu_time
            nxt.iterations = (nxt.iterations or 0) + (plan.iterations or 0)
            plan = nxt
        return plan

    def _check_obstacles(self, obstacles) -> np.ndarray:
        if obstacles is None:
            return np.zeros((0, 2))
        pts = np.asarray(obstacles, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise DockingInputError(f"obstacles must be finite points (m, 2) in m, got an "
                                    f"array of shape {pts.shape}")
        if len(pts) and self.keepout_binding is None:
            raise DockingInputError("obstacles given to a program without keep-out slots "
                                    "(settings.keepout_slots = 0)")
        return pts

    def _solve_once(self, start, pallet, *, weights: OcpWeights | None = None,
                    warm_start: bool = True,
                    guess: tuple[np.ndarray, np.ndarray, float] | None = None,
                    options: SolveOptions | None = None) -> DockingPlan:
        """One solve of :meth:`solve` with the keep-out slots chosen on its first guess (its
        times count the warm start's guess and the slots' selection too)."""
        t_in, c_in = time.perf_counter(), time.process_time()
        z0 = self.full_start(start)
        try:
            pal = pallet if isinstance(pallet, Pose2) else Pose2.from_array(pallet)
        except ValueError as e:
            raise DockingInputError(str(e)) from e
        if weights is not None:
            self.set_weights(weights)
        st = self.settings
        target = engagement_pose(pal, self.spec, st.standoff)
        code, why = reachability(z0, target, self.spec)
        if code is not None:
            return self._failed_plan(PlanStatus(code), why, pal, z0, target)
        warm = guess is None and warm_start and self._last is not None and self._last.success
        psi_t = z0[PSI] + float(wrap_angle(target.yaw - z0[PSI]))
        end = np.array([target.x, target.y, psi_t, st.entry_speed])
        if warm:
            zg, wg, Tg, q = self._shifted_guess(self._resume or self._last, z0, end)
            if self._resume is None:
                self._sync_multipliers(self._last)
                if st.shift_multipliers:
                    for solver in self._solvers.values():
                        solver.shift_warm(q)
            if st.start_unmeasured == "plan":
                z0 = z0.copy()
                z0[[V, FYR, FYFR, FYFL]] = zg[0, [V, FYR, FYFR, FYFL]]
        soft = st.terminal == "soft" or (st.terminal == "soft_warm" and warm)
        req = _Request(pal, z0, target, end, warm, soft, self._set_bounds(z0, end, soft))
        opts = self._resolve_options(options, warm)
        if guess is not None:
            x0 = self._vector(req, *guess)
        elif warm:
            x0 = self._vector(req, zg, wg, Tg)
        else:
            x0 = self._kinematic_vector(req, st.cold_guess_speeds[0])
        kinematic = None if guess is not None or warm else st.cold_guess_speeds
        self._select_keepout(x0)
        prep = (time.perf_counter() - t_in, time.process_time() - c_in)
        plan = self._solve_request(opts, req, x0, kinematic)
        plan.solve_time += prep[0]
        plan.cpu_time += prep[1]
        return plan

    def _solve_request(self, opts: SolveOptions, req: _Request, x0: np.ndarray,
                       kinematic) -> DockingPlan:
        """The plan of a request from x0: the interface solver with its refinements, warm
        fallback, finer cold plan and alternate, then SNOPT when allowed."""
        st = self.settings
        plan = None
        if opts.method in INTERFACE_METHODS:
            plan = self._refined(self._solve_interface(opts, req, x0, kinematic), req, opts)
            if not plan.success and req.warm and opts.warm_fallback:
                plan = self._warm_fallback(plan, opts, req, x0)
            if not plan.success and kinematic is not None and opts.time_limit is None:
                plan = self._finer_cold(plan, req, opts)
                if not plan.success and opts.alternate:
                    plan = self._alternate(plan, opts, req, x0, kinematic)
            if plan.success or not opts.fallback or (kinematic is not None and reach_limit(
                    req.z0, req.target, self.spec, st.entry_speed)):
                # (near the edge of reachability, where the exact-Hessian solvers failed,
                # SNOPT's quasi-Newton fallback would run for seconds to fail as well)
                return self._classify_unreachable(plan, req)
        plan = self._solve_nlp(req, x0, plan)
        return self._classify_unreachable(plan, req)

    def _alternate(self, plan: DockingPlan, opts: SolveOptions, req: _Request, x0: np.ndarray,
                   kinematic) -> DockingPlan:
        """A failed cold plan of one interface solver: the other from the same guesses (their
        failures differ: ``bench ocp``); the times and iterations of both are counted."""
        other = next(m for m in INTERFACE_METHODS if m != opts.method)
        alt = self._refined(self._solve_interface(replace(opts, method=other), req, x0,
                                                  kinematic), req, opts)
        keep, first = (alt, plan) if alt.success else (plan, alt)
        keep.solve_time, keep.cpu_time = (alt.solve_time + plan.solve_time,
                                          alt.cpu_time + plan.cpu_time)
        keep.iterations = (alt.iterations or 0) + (plan.iterations or 0)
        keep.reason += (f" (after {first.solver}: {first.status.value})" if alt.success
                        else f"; then {other}: {alt.status.value}: {alt.reason}")
        return keep

    def _sync_multipliers(self, last: DockingPlan) -> None:
        """Before a warm re-plan from ``last``: every interface solver starts from the
        multipliers of ``last`` (the solver that found it exports them, the others import
        them: a warm interior-point re-plan after a cold IPOPT plan, an IPOPT fallback after
        interior-point re-plans), or from none when no solver of this program found it
        (multipliers of an older plan are dropped, not used)."""
        owner = next((m for m, p in self._mult_plan.items()
                      if p is last and m in self._solvers), None)
        mult = self._solvers[owner].export_multipliers() if owner is not None else None
        for method, solver in self._solvers.items():
            if self._mult_plan.get(method) is last:
                continue
            if mult is None:
                solver.warm = None
            else:
                solver.import_multipliers(*mult)
                self._mult_plan[method] = last

    def _warm_fallback(self, plan: DockingPlan, opts: SolveOptions, req: _Request,
                       x0: np.ndarray) -> DockingPlan:
        """A warm re-plan of the interior point that failed (not stopped by its time limit,
        which resumes) solved by IPOPT warm from the same guess, within what is left of the
        call's budgets: ``opts.max_iter`` less the interior point's iterations (a budgeted
        re-plan stays within its modelled compute time; none left: no fallback) and of
        ``opts.time_limit``. The plan carries the interior point's outcome
        (``fallback_status``, ``fallback_solver_status``) and both solves' iterations and
        times."""
        left_it = opts.max_iter - (plan.iterations or 0)
        left_t = None if opts.time_limit is None else opts.time_limit - plan.cpu_time
        if (opts.method != "ipm" or plan.status is PlanStatus.TIME_LIMIT or left_it <= 0
                or (left_t is not None and left_t <= 0.0)):
            return plan
        alt = self._solve_interface(replace(opts, method="ipopt_exact", max_iter=left_it,
                                            time_limit=left_t), req, x0, None)
        alt.fallback_status, alt.fallback_solver_status = plan.status, plan.solver_status
        alt.fallback_cpu_time = plan.cpu_time
        alt.solve_time += plan.solve_time
        alt.cpu_time += plan.cpu_time
        alt.python_time += plan.python_time
        alt.iterations = (alt.iterations or 0) + (plan.iterations or 0)
        alt.reason = f"{alt.reason} (after ipm: {plan.status.value}: {plan.reason})"
        return alt

    def _refined(self, plan: DockingPlan, req: _Request, opts: SolveOptions,
                 levels: int | None = None) -> DockingPlan:
        """A cold plan the solver converged to but whose collocation error is too large
        (INACCURATE: the transients of the tires and the steer lag between the knots) is
        solved again on ``refine_factor`` x N segments from its own interpolation (a twin
        program, built on first use), up to ``refine_levels`` times; the finer plan if it
        passes the checks."""
        st = self.settings
        levels = st.refine_levels if levels is None else levels
        n_fine = self.N * st.refine_factor
        if (plan.status is not PlanStatus.INACCURATE or req.warm or st.refine_factor < 2
                or levels < 1 or n_fine > MAX_KNOTS or plan.refine_tried):
            return plan
        fine = self._fine_twin()
        fine.set_weights(self.weights)
        # the coarse plan as the fine program's warm start (re-sampled on its knots; a small
        # barrier parameter: the guess is near the fine optimum), the start as measured
        # (the twin is private: its last plan is this converged one, rejected only by the
        # accuracy check the finer mesh is for)
        fine._last, fine._resume = replace(plan, status=PlanStatus.SUCCESS), None
        fine.forget_multipliers()
        # (within the warm budget, not restarted: a refinement that does not converge from
        # the coarse plan is dropped, the next kinematic guess is cheaper)
        out = fine.solve(req.z0, req.pallet, warm_start=True, options=replace(
            opts, fallback=False, restart=False, max_iter=min(opts.max_iter, st.ipm_max_iter)),
            obstacles=self.obstacles)
        out.warm = False
        if out.status is PlanStatus.INACCURATE and levels > 1:
            out = fine._refined(out, replace(req, warm=False), opts, levels - 1)
        out.solve_time += plan.solve_time
        out.cpu_time += plan.cpu_time
        out.iterations = (out.iterations or 0) + (plan.iterations or 0)
        if not out.success:
            plan.reason += f"; on {n_fine} segments: {out.status.value}: {out.reason}"
            plan.iterations = out.iterations
            return plan
        out.reason = f"{out.reason}; refined from {self.N} to {n_fine} segments ({plan.reason})"
        self._last, self._resume = out, None
        return out

    def _finer_cold(self, plan: DockingPlan, req: _Request, opts: SolveOptions) -> DockingPlan:
        """A cold plan still INACCURATE after every kinematic guess and its refinement (a
        manoeuvre too sharp for N segments: the coarse plans are poor local optima whose
        refinements stay inaccurate, ``bench ocp`` at N = 20) is solved cold on the twin of
        ``refine_factor`` x N segments, once (not from the twin); the times and iterations
        of both are counted. Other failures (iteration budget, infeasible) are not."""
        st = self.settings
        if (plan.status is not PlanStatus.INACCURATE or req.warm or self._twin
                or st.refine_levels < 1 or st.refine_factor < 2
                or self.N * st.refine_factor > MAX_KNOTS):
            return plan
        fine = self._fine_twin()
        fine.set_weights(self.weights)
        out = fine.solve(req.z0, req.pallet, warm_start=False,
                         options=replace(opts, fallback=False, alternate=False),
                         obstacles=self.obstacles)
        out.solve_time += plan.solve_time
        out.cpu_time += plan.cpu_time
        out.iterations = (out.iterations or 0) + (plan.iterations or 0)
        if not out.success:
            plan.reason += f"; cold on {fine.N} segments: {out.status.value}: {out.reason}"
            plan.solve_time, plan.cpu_time = out.solve_time, out.cpu_time
            plan.iterations = out.iterations
            return plan
        out.reason = f"{out.reason}; cold on {fine.N} segments after {self.N}: {plan.reason}"
        self._last, self._resume = out, None
        return out

    def _fine_twin(self) -> DockingOcp:
        """The program on ``refine_factor`` x N segments (built on first use and kept)."""
        if self._fine is None:
            st = self.settings
            terminal = "hard" if st.terminal == "soft_warm" else st.terminal
            self._fine = DockingOcp(self.spec, replace(
                st, knots=self.N * st.refine_factor, terminal=terminal, cold_alternate=False,
                refine_levels=st.refine_levels - 1),
                self.weights, dict(self.solver_options), self.params)
            self._fine._twin = True
        return self._fine

    def prepare(self, levels: int | None = None) -> None:
        """Build now what solves build on first use: both interface solvers (IPOPT's
        instances of the default budgets) and the refinement twins (``levels``, default
        ``refine_levels``), so that no timed solve pays for construction (~1-2 s each)."""
        st = self.settings
        levels = st.refine_levels if levels is None else levels
        self.interface_solver("ipm")
        self.interface_solver("ipopt_exact").prebuild(st.ipm_cold_max_iter, st.ipm_max_iter)
        if levels > 0 and st.refine_factor >= 2 and self.N * st.refine_factor <= MAX_KNOTS:
            self._fine_twin().prepare(levels - 1)

    def _resolve_options(self, options: SolveOptions | None, warm: bool) -> SolveOptions:
        st = self.settings
        o = options or SolveOptions()
        method = o.method or (st.warm_method if warm else st.cold_method)
        if method not in METHODS:
            raise DockingInputError(f"method must be one of {METHODS}, got {method!r}")
        max_iter = o.max_iter if o.max_iter is not None else (
            st.ipm_max_iter if warm else st.ipm_cold_max_iter)
        time_limit = o.time_limit if options is not None else self.ipm_time_limit
        fallback = o.fallback if o.fallback is not None else self.nlp_fallback
        alternate = o.alternate if o.alternate is not None else (st.cold_alternate
                                                                  and bool(fallback))
        warm_fb = o.warm_fallback if o.warm_fallback is not None else st.warm_fallback
        return SolveOptions(method, int(max_iter), time_limit, bool(fallback), bool(alternate),
                            bool(warm_fb), o.restart is not False)

    def _failed_plan(self, status: PlanStatus, reason: str, pal: Pose2, z0: np.ndarray,
                     target: Pose2) -> DockingPlan:
        return DockingPlan(status=status, reason=reason, t=np.zeros(0), z=np.zeros((0, NZ)),
                           w=np.zeros((0, NU)), T=float("nan"), cost={}, pallet=pal, start=z0,
                           target=target, solver=NO_SOLVER, solve_time=0.0,
                           python_time=0.0, iterations=0, settings=self._settings_dict())

    def _set_bounds(self, z0: np.ndarray, end: np.ndarray, soft: bool) -> np.ndarray:
        """Bounds of the program for this request (path limits, the measured start on knot 0,
        the engagement pose on knot N, or its penalty when ``soft``); returns the penalty
        weights (3,) of x, y, psi (zeros: hard)."""
        st, N = self.settings, self.N
        zlb, zub = self._path_state_bounds(z0)
        zlb[0, :NX] = zub[0, :NX] = z0
        zlb[0, S] = zub[0, S] = 0.0
        w_end = (np.array([st.terminal_weight_pos, st.terminal_weight_pos,
                           st.terminal_weight_yaw]) if soft else np.zeros(3))
        if soft:  # w (z - end)^2 in the scaled variables x = z / sz
            s3 = self.sz[[X, Y, PSI]]
            self.end_cost.evaluator().UpdateCoefficients(
                np.diag(2.0 * w_end * s3 ** 2), -2.0 * w_end * s3 * end[:3],
                float(np.sum(w_end * end[:3] ** 2)))
            zlb[N, U] = zub[N, U] = end[3]
        else:
            self.end_cost.evaluator().UpdateCoefficients(np.zeros((3, 3)), np.zeros(3), 0.0)
            zlb[N, [X, Y, PSI, U]] = zub[N, [X, Y, PSI, U]] = end
        steady = {"none": (), "rates": (V, R), "full": (V, R, FYR, FYFR, FYFL)}[st.steady_end]
        for i in (DELTA, VDELTA, *steady):
            zlb[N, i] = zub[N, i] = 0.0
        self.zbox.evaluator().set_bounds((zlb / self.sz).ravel(), (zub / self.sz).ravel())
        return w_end

    def _vector(self, req: _Request, zg: np.ndarray, wg: np.ndarray, Tg: float) -> np.ndarray:
        """The scaled decision vector of a guess (knot 0 replaced by the measured start); a
        guess on another number of knots (a refined plan's, on refine_factor x N segments) is
        re-sampled on this program's uniform knots (linear in time)."""
        st = self.settings
        zg, wg = resample_knots(zg, self.N), resample_knots(wg, self.N)
        zg[0, :NX], zg[0, S] = req.z0, 0.0
        x = np.zeros(self.prog.num_vars())
        x[self._zidx] = zg / self.sz
        x[self._widx] = wg / self.sw
        x[self._tidx] = float(np.clip(Tg, st.t_min, st.t_max)) / self.sT
        return x

    def _kinematic_vector(self, req: _Request, frac: float) -> np.ndarray:
        """The kinematic guess cruising at ``frac`` of the docking speed limit."""
        st, sp = self.settings, self.spec
        e = req.end
        return self._vector(req, *kinematic_guess(
            req.z0, Pose2(e[0], e[1], e[2]), st.entry_speed, sp, self.params, self.N,
            speed_cap=frac * sp.docking_speed_max, speed_floor=min(st.u_min, st.entry_speed)))

    def _settings_dict(self) -> dict:
        """asdict(settings) for a plan (a fresh dict; computed once per settings object)."""
        st = self.settings
        if getattr(self, "_settings_cache", (None,))[0] is not st:
            self._settings_cache = (st, asdict(st))
        return dict(self._settings_cache[1])

    def _make_plan(self, xv: np.ndarray, req: _Request, status: PlanStatus, reason: str,
                   method: str, python_time: float, info: int | None = None) -> DockingPlan:
        """The plan of a solution vector, with its cost parts; then :meth:`_check_plan`."""
        N, sp, wts = self.N, self.spec, self.weights
        zs = xv[self._zidx] * self.sz
        ws = xv[self._widx] * self.sw
        T = float(xv[self._tidx] * self.sT)
        qn = self._foh_quadratic()
        cost = {"time": wts.w_time * T, "distance": wts.w_dist * float(zs[N, S]),
                "steer": float(wts.w_steer * ws[:, VDCMD] @ qn @ ws[:, VDCMD]),
                "drive": float(wts.w_drive * (ws[:, FX] / sp.mass) @ qn @ (ws[:, FX] / sp.mass))}
        miss = zs[N, [X, Y, PSI]] - req.end[:3]
        if req.soft:
            cost["terminal"] = float(np.sum(req.w_end * miss ** 2))
        cost = {"J": sum(cost.values()), **cost}
        plan = DockingPlan(status=status, reason=reason, t=np.linspace(0.0, T, N + 1), z=zs,
                           w=ws, T=T, cost=cost, pallet=req.pallet, start=req.z0,
                           target=req.target, solver=method, solve_time=0.0,
                           python_time=python_time, solver_info=info, warm=req.warm,
                           settings=self._settings_dict())
        plan.end_miss = (float(np.hypot(miss[0], miss[1])), float(abs(miss[2])))
        plan.soft_terminal = req.soft
        if plan.success:
            self._check_plan(plan)
        return plan

    def _check_plan(self, plan: DockingPlan) -> None:
        """The checks of a converged plan, in turn: the soft terminal's miss (TARGET_MISSED),
        the limits between the knots (LIMIT_VIOLATION), the integrated end error
        (INACCURATE), the keep-out radii of the obstacle points at the knots (BLOCKED). Sets
        status and reason of the first that fails."""
        st = self.settings
        if plan.end_miss[0] > st.terminal_tol_pos or plan.end_miss[1] > st.terminal_tol_yaw:
            plan.status = PlanStatus.TARGET_MISSED
            plan.reason = (f"the plan ends {plan.end_miss[0] * 100:.1f} cm / "
                           f"{np.degrees(plan.end_miss[1]):.2f} deg from the engagement pose "
                           f"(soft terminal; limits {st.terminal_tol_pos * 100:.1f} cm / "
                           f"{np.degrees(st.terminal_tol_yaw):.2f} deg): not reachable from "
                           f"this start")
            return
        viol, what = self.check_limits(plan)
        plan.max_violation = viol
        if what:
            plan.status, plan.reason = PlanStatus.LIMIT_VIOLATION, what
            return
        epos, eyaw = self.estimate_end_error(plan)
        plan.end_error_estimate = (epos, eyaw)
        if epos > st.accuracy_pos or eyaw > st.accuracy_yaw:
            plan.status = PlanStatus.INACCURATE
            plan.reason = (
                f"collocation error too large: the integrated inputs would end about "
                f"{epos * 100:.1f} cm / {np.degrees(eyaw):.2f} deg from the engagement pose "
                f"(limits {st.accuracy_pos * 100:.1f} cm / {np.degrees(st.accuracy_yaw):.2f} "
                f"deg)")
            return
        gap = self.plan_clearance(plan)
        if gap < -KEEPOUT_TOL:
            plan.status = PlanStatus.BLOCKED
            plan.reason = (f"the plan passes {-gap * 100:.1f} cm inside the keep-out radius of "
                           f"an obstacle point ({len(self.obstacles)} points)")

    def interface_solver(self, method: str):
        """The solver of :attr:`nlp` for ``method`` ("ipm" or "ipopt_exact"), built on first
        use and kept (its warm-start state with it)."""
        if method not in self._solvers:
            if method == "ipm":
                from docking.ipm import InteriorPointSolver

                self._solvers[method] = InteriorPointSolver(self.nlp)
            else:
                from docking.casadi_ipopt import CasadiIpopt

                self._solvers[method] = CasadiIpopt(self.nlp)
        return self._solvers[method]

    @property
    def _ipm(self):
        """The interior-point solver once built (None before)."""
        return self._solvers.get("ipm")

    def _attempts(self, warm: bool, kinematic,
                  restart: bool = True) -> list[tuple[float | None, bool]]:
        """(guess speed fraction or None for x0, restart) of each attempt: warm, x0 then x0
        restarted (if ``restart``); cold, x0 then the slower kinematic guesses (``kinematic``
        None: x0 only)."""
        if warm:
            return [(None, False)] + ([(None, True)] if restart else [])
        return [(None, False)] + [(f, False) for f in (kinematic or ())[1:]]

    def _solve_interface(self, opts: SolveOptions, req: _Request, x0: np.ndarray,
                         kinematic) -> DockingPlan:
        """A solver of the NLP interface, over the attempts of :meth:`_attempts`; each gets
        what is left of ``opts.time_limit`` (real-time mode). The times of the plan run up to
        the checked plan."""
        solver = self.interface_solver(opts.method)
        t0, c0 = time.perf_counter(), time.process_time()
        iters, ev_t, lin_t, notes, out, plan, best = 0, 0.0, 0.0, [], None, None, None
        blocked = None
        refined = False
        for k, (frac, restart) in enumerate(self._attempts(req.warm, kinematic, opts.restart)):
            left = (None if opts.time_limit is None
                    else opts.time_limit - (time.process_time() - c0))
            if k > 0 and ((left is not None and left <= 0.0)
                          or (req.warm and (out.converged or out.restarted
                                            or out.time_limited))):
                break  # (a warm plan that converged but was rejected would converge again)
            x = x0 if frac is None else self._kinematic_vector(req, frac)
            out = solver.solve(x, warm=req.warm, restart=restart, time_limit=left,
                               max_iter=opts.max_iter)
            iters += out.iterations
            ev_t += out.eval_time
            lin_t += out.linalg_time
            label = ""
            if frac is not None or (not req.warm and kinematic):
                label = f"guess at {frac if frac is not None else kinematic[0]:.0%} speed: "
            if out.converged:
                plan = self._make_plan(out.x, req, PlanStatus.SUCCESS,
                                       f"converged ({opts.method}, {iters} iterations)",
                                       opts.method, ev_t)
                if plan.success:
                    break
                notes.append(f"{label}plan rejected: {plan.reason}")
                if plan.status is PlanStatus.INACCURATE and self._refine_first(req):
                    fine = self._refined(plan, req, opts)  # (its iterations: the finer
                    iters += (fine if fine.success else plan).iterations or 0  # solves')
                    if fine.success:
                        plan, refined = fine, True
                        break
                    plan.refine_tried = True
                if plan.status is PlanStatus.INACCURATE and (
                        best is None or sum(plan.end_error_estimate)
                        < sum(best.end_error_estimate)):
                    best = plan  # the one to refine (see _refined) if none passes
                if plan.status is PlanStatus.BLOCKED and blocked is None:
                    blocked = (plan, len(notes))  # (solve's next keep-out round starts from it)
            else:
                notes.append(label + out.reason)
                plan = self._make_plan(out.x, req, PLAN_STATUS[out.status],
                                       f"{opts.method} did not converge: " + "; then ".join(notes),
                                       opts.method, ev_t)
        plan = self._reported(plan, best, blocked, notes)
        plan.iterations, plan.linalg_time = iters, lin_t
        plan.solve_time = time.perf_counter() - t0
        plan.cpu_time = time.process_time() - c0
        plan.solver_status = out.status
        if plan.success and not refined:  # (a refined plan's multipliers are not this
            self._last, self._resume = plan, None  # program's: see _refined)
            self._mult_plan[opts.method] = plan
        elif req.warm:
            self._resume = plan if out.time_limited else None
        self._notes = notes
        return plan

    @staticmethod
    def _reported(plan: DockingPlan, best: DockingPlan | None, blocked: tuple | None,
                  notes: list[str]) -> DockingPlan:
        """The plan :meth:`_solve_interface` reports when no attempt passed its checks: the
        most accurate INACCURATE one (to refine), else the first BLOCKED one (a converged plan
        that passes an obstacle point the slots missed is nearer a plan than a guess that
        did not converge: solve's keep-out rounds re-select from it), else the last."""
        if plan.success:
            return plan
        if best is not None and best is not plan:
            best.reason = f"{best.reason} (the most accurate of: {'; then '.join(notes)})"
            return best
        if blocked is not None and plan.status is not PlanStatus.BLOCKED:
            plan, k = blocked
            plan.reason = f"{plan.reason} (then: {'; then '.join(notes[k:])})"
        return plan

    def _refine_first(self, req: _Request) -> bool:
        """Whether an INACCURATE plan of this cold request is refined before the next guess."""
        st = self.settings
        return (st.refine_first and not req.warm and st.refine_levels >= 1
                and st.refine_factor >= 2 and self.N * st.refine_factor <= MAX_KNOTS)

    def _solve_nlp(self, req: _Request, x0: np.ndarray, prior: DockingPlan | None) -> DockingPlan:
        """Drake's SNOPT / IPOPT (quasi-Newton) on the program, after ``prior`` (a failed plan
        of the interface solver: its times are added, its notes kept in the reason)."""
        st = self.settings
        self.python_time = 0.0
        self.n_evals = 0
        t0, c0 = time.perf_counter(), time.process_time()
        result = self._solver.Solve(self.prog, x0, self._options())
        status, reason, info, _ = self._classify(result)
        note = ""
        if prior is not None:
            note = f"; {prior.solver} fell back to {st.solver} ({'; then '.join(self._notes)})"
        method = st.solver if prior is None else f"{prior.solver}+{st.solver}"
        plan = self._make_plan(result.GetSolution(), req, status, reason + note, method,
                               self.python_time + (prior.python_time if prior else 0.0), info)
        plan.solve_time = time.perf_counter() - t0 + (prior.solve_time if prior else 0.0)
        plan.cpu_time = time.process_time() - c0 + (prior.cpu_time if prior else 0.0)
        if plan.success:
            self._last, self._resume = plan, None
            self.forget_multipliers()  # they belong to an older solution
        return plan

    def _classify_unreachable(self, plan: DockingPlan, req: _Request) -> DockingPlan:
        """A failed cold plan near the edge of what the truck can do is UNREACHABLE with the
        limit that binds (see :func:`docking.guess.reach_margin`), not a solver failure."""
        if plan.success or req.warm or plan.status not in UNREACHABLE_CANDIDATES:
            return plan
        limit = reach_limit(req.z0, req.target, self.spec, self.settings.entry_speed)
        if limit:
            plan.reason = f"unreachable: {limit} ({plan.status.value}: {plan.reason})"
            plan.status = PlanStatus.UNREACHABLE
        return plan

    def _classify(self, result) -> tuple[PlanStatus, str, int | None, int | None]:
        details = result.get_solver_details()
        if self.settings.solver == "snopt":
            info = int(details.info)
            iters = None
            if info in (1, 2):
                return PlanStatus.SUCCESS, "optimal", info, iters
            if info in (31, 32, 33, 34):
                return (PlanStatus.ITERATION_LIMIT,
                        f"SNOPT stopped at an iteration or time limit (info {info})", info, iters)
            if 10 <= info < 20:
                return (PlanStatus.INFEASIBLE,
                        f"SNOPT found the constraints infeasible (info {info}): the target cannot "
                        "be reached within the limits", info, iters)
            return (PlanStatus.SOLVER_FAILED, f"SNOPT failed (info {info}, "
                    f"{result.get_solution_result().name})", info, iters)
        status = int(details.status)
        if status in (0, 1):  # Solve_Succeeded, Solved_To_Acceptable_Level
            return PlanStatus.SUCCESS, "optimal", status, None
        if status in (-1, -4):  # Maximum_Iterations_Exceeded, Maximum_CpuTime_Exceeded
            return (PlanStatus.ITERATION_LIMIT,
                    f"IPOPT stopped at an iteration or time limit (status {status})", status, None)
        if status == 2:
            return (PlanStatus.INFEASIBLE, "IPOPT converged to a point of local infeasibility: "
                    "the target cannot be reached within the limits", status, None)
        return (PlanStatus.SOLVER_FAILED, f"IPOPT failed (status {status}, "
                f"{result.get_solution_result().name})", status, None)

    def check_limits(self, plan: DockingPlan) -> tuple[float, str]:
        """Largest limit violation at and between the knots (physical units) and a message
        naming the first violated limit, '' when every limit holds within tolerance.

        The state at ``verify_points`` points per segment is the plan's cubic Hermite
        interpolation (:meth:`DockingPlan.states_at`, one vectorized evaluation; the
        reference with Drake's PiecewisePolynomial is
        :func:`docking.verify.check_limits_reference`)."""
        sp, N = self.spec, self.N
        tt = np.linspace(0.0, plan.T, N * self.settings.verify_points + 1)
        zz = plan.states_at(tt, self.params)
        ww = plan.inputs_at(tt)
        later = tt > plan.T / N * 0.999  # the limits do not bind the measured start
        zl = zz[later]
        umax = max(sp.docking_speed_max, float(plan.start[U]))
        excess = (
            np.max(np.abs(zl[:, DELTA])) - sp.delta_max,
            np.max(np.abs(zl[:, VDELTA])) - max(sp.steer_rate_max, abs(plan.start[VDELTA])),
            np.max(zl[:, U]) - umax,
            np.max(-zl[:, U]),
            np.max(np.abs(ww[:, VDCMD])) - sp.steer_rate_max,
            np.max(ww[:, FX]) - sp.traction_force_max,
            np.max(-sp.brake_force_max - ww[:, FX]),
            np.max(np.abs(plan.z[1:, U] * plan.z[1:, R])) - sp.lateral_accel_max,
        )
        return limit_verdict(excess, plan, N)

    def estimate_end_error(self, plan: DockingPlan) -> tuple[float, float]:
        """Estimated end error (m, rad) of integrating the plan's inputs from its start.

        Every segment is integrated from its knot with RK4 (all segments at once: the
        compiled kernels' loop, or the numpy one without a compiler) under the first-order-
        hold inputs, which gives the local errors e_k = z_sim(t_k+1) - z_k+1; they are
        propagated to the end with the discrete sensitivities of the collocation, dz_k+1/dz_k
        = -(dd_k/dz_k+1)^-1 dd_k/dz_k, taken from the analytic defect Jacobians: e_end =
        sum_k Phi(N, k+1) e_k (first order). About 1 ms at N = 40."""
        N, m = len(plan.t) - 1, self.settings.accuracy_substeps
        h = plan.T / N / m
        z = rk4_foh(plan.z[:-1, :NX], plan.w[:-1], plan.w[1:], h, m, self.params)
        e = np.zeros((N, NZ))
        e[:, :NX] = z - plan.z[1:, :NX]  # local errors
        hs = self.hs if N == self.N else HermiteSimpson(N, self.params)
        ev = hs.evaluate(plan.z, plan.w, plan.T, True)
        phi = -np.linalg.solve(ev["D1"][:, :, :NZ], ev["D0"][:, :, :NZ])  # (N, 12, 12)
        err = np.zeros(NZ)
        for k in range(N):
            err = phi[k] @ err + e[k]
        return float(np.hypot(err[X], err[Y])), float(abs(err[PSI]))

    def _shifted_guess(self, last: DockingPlan, z0: np.ndarray, end: np.ndarray):
        """The last plan re-sampled from the point nearest to the new start: warm start."""
        N = self.N
        zdot = last.knot_rates(self.params)  # (the Hermite polynomial, evaluated in numpy)
        tt = np.linspace(0.0, last.T, 8 * N + 1)
        pts = last.states_at(tt, self.params, zdot)[:, :2]
        i = int(np.argmin(np.hypot(*(pts - z0[:2]).T)))
        t_off = float(tt[i])
        T_new = max(last.T - t_off, self.settings.t_min)
        tk = t_off + np.linspace(0.0, 1.0, N + 1) * (last.T - t_off)
        zg = last.states_at(tk, self.params, zdot)
        wg = last.inputs_at(tk)
        s_all = np.interp(tk, last.t, last.z[:, S]) - np.interp(t_off, last.t, last.z[:, S])
        zg = np.concatenate([zg, s_all[:, None]], axis=1)
        # move the old end onto the new engagement pose, blending the correction along the plan
        old_end = zg[-1, [X, Y, PSI]]
        blend = np.linspace(0.0, 1.0, N + 1)[:, None]
        zg[:, [X, Y, PSI]] += blend * (np.array(end[:3]) - old_end)
        return zg, wg, T_new, (tk - last.t[0]) / (last.T / (len(last.t) - 1))

    def forget_multipliers(self) -> None:
        """Forget the interface solvers' multipliers (their next warm start estimates them)."""
        for solver in self._solvers.values():
            solver.warm = None

    def reset_warm_start(self) -> None:
        self._last = None
        self._resume = None


def resample_knots(v: np.ndarray, n_seg: int) -> np.ndarray:
    """Rows of v (k + 1 uniform knots of [0, 1]) at n_seg + 1 uniform knots (linear; a copy)."""
    v = np.asarray(v, dtype=float)
    if len(v) == n_seg + 1:
        return v.copy()
    src, dst = np.linspace(0.0, 1.0, len(v)), np.linspace(0.0, 1.0, n_seg + 1)
    return np.stack([np.interp(dst, src, col) for col in v.T], axis=1)


def plan_summary(plan: DockingPlan) -> dict:
    """JSON-friendly summary of a plan (no arrays)."""
    return {"status": plan.status.value, "reason": plan.reason, "T": plan.T,
            "distance": plan.distance if plan.z.size else float("nan"), "cost": plan.cost,
            "solver": plan.solver, "solve_time": plan.solve_time, "cpu_time": plan.cpu_time,
            "python_time": plan.python_time, "solver_info": plan.solver_info,
            "max_violation": plan.max_violation, "warm_start": plan.warm,
            "end_error_estimate": {"position_m": plan.end_error_estimate[0],
                                   "heading_rad": plan.end_error_estimate[1]},
            "pallet": plan.pallet.as_dict(), "engagement": plan.target.as_dict(),
            "start": {"x": float(plan.start[X]), "y": float(plan.start[Y]),
                      "psi": float(plan.start[PSI]), "u": float(plan.start[U])}}


__all__ = ["DockingInputError", "DockingOcp", "DockingPlan", "MEASURED_COLD_METHOD",
           "MEASURED_WARM_METHOD", "METHODS", "INTERFACE_METHODS", "NO_SOLVER", "OcpSettings",
           "OcpWeights", "PlanStatus", "SolveOptions", "plan_summary"]
