"""Settings of the closed loop: controller, odometry, filter and run; the config YAML.

All values are SI: m, s, rad (degrees only where a name says ``_deg``). One YAML file (or
text) holds the sections of :class:`ClosedLoopConfig` (``controller``, ``odometry``,
``filter``, ``vehicle_overrides``, ``integrator``), read with Drake's typed loader
(``pydrake.common.yaml.yaml_load_typed``: an int field refuses 2.7, a bool field refuses
"no" in quotes, unknown keys are errors) and checked by :meth:`ClosedLoopConfig.validate`,
the one place of the cross-field rules.

Solve budgets (``ControllerConfig.budget``): ``iterations`` (default, deterministic) limits the
interior point by iteration counts and judges a solve by its modelled compute time,
``iteration_time`` s per interior-point iteration (+ ``nlp_fallback_time`` for a SNOPT
fallback at standstill), so that a scenario and seed give the same run on any machine;
``realtime`` limits and judges by this process's CPU time (timing studies; runs then depend
on the machine's load).
"""

# (no ``from __future__ import annotations``: Drake's typed YAML loader reads the field
# types of these dataclasses at run time)
import math
from dataclasses import asdict, dataclass, field, fields, replace
from enum import StrEnum
from pathlib import Path

import numpy as np
import yaml

from models.errors import RlpfDockError, refuse_overwrite


class SolveBudget(StrEnum):
    """How solver time is limited and judged."""

    ITERATIONS = "iterations"  # iteration counts, modelled time: deterministic
    REALTIME = "realtime"  # CPU time of this process: depends on the machine


class ClosedLoopConfigError(RlpfDockError, ValueError):
    """A malformed controller config file or an out-of-range closed-loop setting."""


@dataclass
class ControllerConfig:
    """The receding-horizon docking controller (what ``tune`` saves, ``simulate`` reads)."""

    w_time: float = 1.0  # 1/s, OCP weight of the manoeuvre time T (docking default: 0.2)
    w_dist: float = 0.2  # 1/m, OCP weight of the travelled distance s
    w_steer: float = 1.0  # s^2/rad^2, OCP weight of int v_delta_cmd^2
    knots: int = 30  # OCP collocation segments N
    replan_rate_hz: float = 10.0  # re-plans per second
    entry_speed: float = 0.3  # m/s at engagement and during the insertion
    standoff: float = 0.8  # m, OCP end: fork tips this far before the face; then insertion
    # (the line follower's distance to null a hand-over error before the face: with 0.6 m
    # the heading error at insertion stayed above 0.5 deg; with 1.0 m the re-plans near the
    # plan's end failed more often)
    solver: str = "snopt"
    budget: str = "iterations"  # SolveBudget: "iterations" (deterministic) or "realtime"
    iteration_time: float = 0.003  # s, modelled compute time of one interior-point iteration
    # at N = 30 on one core (measured median ~2.5-3.5 ms: docking/ipm.py; issue 12's bench)
    nlp_fallback_time: float = 2.0  # s, modelled time of a SNOPT fallback at standstill
    # (SNOPT reports no iteration count to the planner; its cold limit)
    warm_time_limit: float = 0.09  # s (CPU), solver time limit of a warm re-solve (one
    # re-plan period with room for the plan checks; a re-solve stopped by it is resumed by
    # the next one, up to max_pending times)
    max_pending: int = 3  # time-limited warm re-solves in a row before one counts as failed
    cold_time_limit: float = 2.0  # s, of a cold solve (first plan, retry after a failure)
    warm_optimality_tol: float = 1e-3  # SNOPT major optimality tolerance of warm re-solves
    warm_major_iterations: int = 60  # SNOPT major iterations limit of warm re-solves
    solve_budget: float = 0.1  # s (CPU) a re-plan may take while the truck moves (the
    # warm re-solve plus its cold retry); a slower one is discarded as failed (its plan would
    # start from a state the truck has left) and the last valid plan is kept. A cold plan from
    # rest is used however long it took, the truck held still for that time
    plan_check_time: float = 0.01  # s (CPU) the checks of a plan take after its solver stops
    # (limits between the knots, accuracy estimate): a cold retry's solver limit leaves it
    # setpoint tracking between re-plans
    k_steer: float = 8.0  # 1/s, steer-angle feedback into the steer-rate command
    k_speed: float = 2.0  # 1/s, speed feedback into the drive force (times the mass)
    # approach: feedback on the pose error to the plan's nearest point (gains per metre)
    track_k_lat: float = 4.0  # 1/m^2, front-axle lateral error to the planned path
    track_k_head: float = 4.0  # 1/m, heading error to the planned path
    # insertion phase: line following of the pocket axis, pole placement on the rear-steer
    # kinematics with the steer lag (controller.insertion_gains): (s^2 + k_head u s +
    # k_lat u^2)(s^2 + 2 zeta omega s + omega^2)
    insert_k_lat: float = 8.0  # 1/m^2, lateral-error gain: poles at 1 and 8 /m travelled; on
    insert_k_head: float = 9.0  # 1/m  the slow one the fork middle (~1 m ahead of the front
    # axle) stays on the axis, and the estimate's yaw noise (x the ~2 m lever to the front
    # axle) moves the steering 6x less than with the former double pole at 5 /m (25, 10)
    insert_steer_omega: float = 8.0  # rad/s, the steer-angle loop's pole pair
    insert_steer_zeta: float = 0.8  # its damping ratio (the old loop, k_steer only: ~0.3)
    insert_feedforward: bool = True  # the plan's last curve as the insertion's reference
    insert_decel: float = 0.4  # m/s^2, braking to the stop with the heels at the face
    heel_gap: float = 0.02  # m, final gap between the fork heels and the pallet face
    switch_time: float = 0.8  # s of plan left when the approach hands over to the insertion
    switch_on_failure: float = 2.0  # s of plan left below which a failed warm re-solve gets
    # no cold retry (the last plan is driven on to its end, where the hand-over is checked)
    insert_max_lat: float = 0.05  # m, front axle off the pocket axis: too far to insert
    insert_max_head_deg: float = 3.0  # deg   (stop and back off instead of the hand-over)
    plan_accuracy_pos: float = 0.03  # m, largest accepted end error estimate of a plan (the
    plan_accuracy_yaw_deg: float = 1.0  # deg    next re-plan corrects it; the OCP's own: 1 cm)
    obstacle_margin: float = 0.06  # m, laser returns kept this far from the truck body's
    # outline (half of it from the fork blades) along the rest of the plan and the insertion
    keepout_slots: int = 3  # a plan whose swept footprint is not clear is solved again with
    # the laser's returns as keep-out constraints of the OCP, this many slots per knot (and
    # its warm re-plans after it, docking/keepout.py); 0: such a plan is refused at once
    keepout_max_iter: int = 60  # iterations of that solve from rest (modelled time: a
    # refusal waits for it; from a near guess a clear plan took 18-22 in tests)
    # fallbacks
    stale_time: float = 1.0  # s without a filter update: the estimate is stale, slow down
    stop_time: float = 4.0  # s without a filter update: stop (with the tips within
    stale_stop_gap: float = 1.5  # m of the face; farther away it drives on, slowed)
    stale_resume_time: float = 2.0  # s stopped (far) before resuming on an old estimate
    slow_factor: float = 0.5  # plan time-scaling when degraded (no fresh estimate, failed solve)
    max_failures: int = 5  # consecutive failed re-plans before stopping, if the last plan
    plan_valid_pos: float = 0.05  # m  is no longer valid: its engagement pose this far from
    plan_valid_yaw_deg: float = 2.0  # deg  the current estimate's, or the truck this far
    plan_valid_track: float = 0.15  # m   off its path (else it drives on, slowed)
    max_cold_failures: int = 2  # failed cold plans (no plan running) before backing off
    retry_interval: float = 1.0  # s between cold attempts while there is no valid plan
    enter_sd_lat: float = 0.015  # m, largest pallet lateral sd (1 sigma) to enter the pockets
    enter_sd_yaw_deg: float = 0.6  # deg, largest pallet yaw sd to enter
    enter_max_lat: float = 0.03  # m, fork centre line off the pocket axis at the face: abort
    enter_max_head_deg: float = 2.0  # deg, heading off the pocket axis at the face: abort
    backoff_distance: float = 1.2  # m driven backwards (at least) when it is not safe to enter
    backoff_tip_distance: float = 2.0  # m, and until the fork tips are this far before the face
    backoff_max: float = 3.5  # m, longest back-off (then stop and re-plan from there)
    backoff_k_lat: float = 4.0  # 1/m^2, reversing along the pocket axis: lateral gain
    backoff_k_head: float = 4.0  # 1/m, heading gain
    backoff_speed: float = 0.25  # m/s
    backoff_lookahead: float = 0.6  # m reversed straight whose footprint must be clear of the
    # laser's returns (grown by obstacle_margin) at every step of a back-off; else it refuses
    max_backoffs: int = 3  # back-offs before the controller refuses (no safe approach)
    retry_time_min: float = 20.0  # s of the run's timeout left to start a back-off (a back-off,
    # an approach and an insertion took 15-25 s in bench trials); else refuse (the stop's why)
    refuse_after: float = 12.0  # s stopped at rest without a way on: refuse (the stop's why)
    ambiguous_stop: int = 5  # scans in a row with two detections equally likely the target
    acquire_timeout: float = 5.0  # s at rest to choose "the nearest pallet" as the target
    # (FilterConfig.acquire_*): none found by then is target_not_found
    # (filter.ambiguity_ratio): stop; refused when it does not clear
    timeout: float = 60.0  # s of simulated time before the run is aborted

    def validate(self) -> "ControllerConfig":
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (int, float)) and (not np.isfinite(v) or v < 0):
                raise ClosedLoopConfigError(f"controller {f.name} must be finite and >= 0: {v}")
        if not 1.0 <= self.replan_rate_hz <= 50.0:
            raise ClosedLoopConfigError("replan_rate_hz must be in [1, 50]")
        if not 4 <= int(self.knots) <= 200 or int(self.knots) != self.knots:
            raise ClosedLoopConfigError("knots must be an integer in [4, 200]")
        if self.w_time == 0 and self.w_dist == 0:
            raise ClosedLoopConfigError("w_time and w_dist cannot both be 0")
        if self.solver not in ("snopt", "ipopt"):
            raise ClosedLoopConfigError("solver must be snopt or ipopt")
        if int(self.max_pending) != self.max_pending or self.max_pending < 0:
            raise ClosedLoopConfigError("max_pending must be an integer >= 0")
        if self.insert_steer_omega <= 0.0:
            raise ClosedLoopConfigError("insert_steer_omega must be > 0")
        if not 0.0 < self.slow_factor < 1.0:
            raise ClosedLoopConfigError("slow_factor must be in (0, 1)")
        if self.budget not in tuple(SolveBudget):
            raise ClosedLoopConfigError(f"controller budget must be one of "
                                        f"{', '.join(SolveBudget)}: {self.budget!r}")
        if self.iteration_time <= 0.0:
            raise ClosedLoopConfigError("controller iteration_time must be > 0")
        period = self.replan_period
        if self.warm_time_limit + self.plan_check_time > period + 1e-9:
            raise ClosedLoopConfigError(
                f"controller warm_time_limit + plan_check_time ({self.warm_time_limit:g} + "
                f"{self.plan_check_time:g} s) must fit in the re-plan period ({period:g} s)")
        return self

    @property
    def replan_period(self) -> float:
        return 1.0 / self.replan_rate_hz

    @property
    def deterministic(self) -> bool:
        return self.budget == SolveBudget.ITERATIONS

    def iterations_for(self, seconds: float) -> int:
        """Interior-point iterations that fit in ``seconds`` of modelled compute time."""
        return max(1, int(math.floor(seconds / self.iteration_time + 1e-9)))

    def replace(self, **kw) -> "ControllerConfig":
        return replace(self, **kw).validate()


@dataclass
class OdometryConfig:
    """Wheel-speed and gyro odometry with drift (the controller's state estimate)."""

    rate_hz: float = 100.0
    speed_scale_error: float = 0.01  # relative wheel-speed scale error (wheel radius)
    yaw_rate_bias: float = 0.002  # rad/s gyro bias
    speed_noise: float = 0.005  # m/s, 1 sigma per sample
    yaw_rate_noise: float = 0.002  # rad/s, 1 sigma per sample
    steer_noise: float = 0.002  # rad, steer-encoder noise


@dataclass
class FilterConfig:
    """Pallet pose Kalman filter in O (x, y, yaw)."""

    prior_sd_xy: float = 0.3  # m, 1 sigma of the rough initial pallet estimate
    prior_sd_yaw: float = 0.15  # rad
    gate_chi2: float = 16.27  # Mahalanobis gate (chi^2, 3 dof, 99.9 %)
    meas_sd_min_xy: float = 0.005  # m, floor of a detection's sd (the fit's is optimistic)
    meas_sd_min_yaw: float = 0.005  # rad
    meas_inflation: float = 2.0  # detection covariance factor
    drift_xy_per_m: float = 0.02  # m of odometry drift (1 sigma) per m travelled
    drift_yaw_per_m: float = 0.003  # rad per sqrt(m) travelled: the gyro bias is the drift
    # rate state; what remains is its noise, ~3e-4 rad per sqrt(m) at 0.5 m/s (0.01 before the
    # rate state: the estimate then followed each detection's yaw noise into the insertion;
    # 100 trials: heading at insertion p95 0.69 -> 0.45 deg)
    drift_xy_per_s: float = 0.002  # m per sqrt(s): slow forgetting of old detections
    drift_yaw_per_s: float = 0.002  # rad per sqrt(s)
    reinit_after: int = 8  # consecutive gated-out detections that re-start the track (only
    # on detections inside the target's prior gate: never on a neighbour)
    ambiguity_ratio: float = 4.0  # a detection is the target only when the next one in the
    # gate is this many times farther (Mahalanobis d^2); else the scan is ambiguous
    track_confirm: int = 10  # fused detections after which the track takes a candidate of the
    # laser's camera band (PCP 80-90 %) inside its gate when no accepted detection is there
    # (pose_filter.PalletPoseFilter._track_confirmed); 0: never
    identity_margin: float = 4.0  # chi^2 (the prior's d^2): a detection the track does not
    # take, inside the target's prior gate, that fits the prior this much better than the
    # track does (a likelihood ratio of e^2) is a pallet more likely the target than the one
    # tracked: from its second such scan on, every scan is ambiguous and the controller stops
    # and refuses (pose_filter.PalletPoseFilter._prior_rival); 0: never

    drift_rate_sd: float = 0.005  # rad/s, prior sd of the odometry's yaw drift rate (gyro
    # bias), estimated as a 4th state: in O the pallet turns about the truck at that rate
    # (0: not estimated, X_OP a random walk only)
    drift_rate_walk: float = 1e-4  # rad/s per sqrt(s), random walk of that rate
    # a target named "the nearest pallet" (no prior pose): of the pallets detected within
    # acquire_range m of the truck in its first acquire_scans scans (and after), the nearest
    # seen twice or more, when the next is at least nearest_margin m farther (else the scan
    # is ambiguous); its last detection is then the target's prior, as a named pose would be
    acquire_scans: int = 5
    acquire_range: float = 8.0
    nearest_margin: float = 0.3


@dataclass
class VehicleOverrides:
    """Truck parameters the controller and plant assume instead of the vehicle file's
    (``tune``'s vehicle sliders); None keeps the file's value."""

    tau: float | None = None  # s, steer lag
    B: float | None = None  # 1/rad, tire stiffness factor
    C: float | None = None  # tire shape factor
    mu: float | None = None  # tire friction coefficient

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items() if v is not None}


@dataclass
class IntegratorConfig:
    """How the Simulator integrates the plant (Drake's ``SimulatorConfig``; schemes:
    ``pydrake.systems.analysis.GetIntegrationSchemes()``)."""

    scheme: str = "runge_kutta5"
    max_step: float = 0.01  # s, largest step (the fixed step without error control)
    accuracy: float = 1e-4  # target accuracy of error-controlled schemes
    error_control: bool = False
    # default: 5th-order Runge-Kutta at a fixed 10 ms (the steps also end at every event:
    # odometry at 100 Hz, the controller at 50 Hz, scans). Seed 3 of the bench: 2400 steps and
    # 16800 evaluations of dz/dt for 20.8 s, against 20317 steps and 62691 evaluations of the
    # error-controlled RK3 at accuracy 1e-4 (the old default, whose steps its error control
    # held near 1 ms), same insertion errors to 1e-5 mm; error bound: tests/test_plant.py

    def validate(self, where: str = "config") -> None:
        """The scheme is one of Drake's; steps and accuracy positive and finite."""
        from pydrake.systems.analysis import GetIntegrationSchemes

        schemes = GetIntegrationSchemes()
        if self.scheme not in schemes:
            raise ClosedLoopConfigError(f"{where}: integrator.scheme {self.scheme!r} is not "
                                        f"one of {', '.join(schemes)}")
        for name in ("max_step", "accuracy"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ClosedLoopConfigError(
                    f"{where}: integrator.{name} must be finite and > 0, got {v}")

    def simulator_config(self, realtime: bool = False):
        """The Drake ``SimulatorConfig`` of these settings."""
        from pydrake.systems.analysis import SimulatorConfig

        return SimulatorConfig(integration_scheme=self.scheme, max_step_size=self.max_step,
                               accuracy=self.accuracy, use_error_control=self.error_control,
                               target_realtime_rate=1.0 if realtime else 0.0)


@dataclass
class RunConfig:
    """One closed-loop run: sensors, truth, randomness."""

    scanner: str = "s300"
    vehicle: str = "reference-forklift"
    pallet_types: tuple[str, ...] = ("epal-800",)
    camera: bool = False
    camera_name: str = "default-640x480"
    seed: int = 0
    perception_latency: float = 0.02  # s from scan to detection
    log_rate_hz: float = 50.0
    param_error: float = 0.0  # plant parameters off from the controller's by up to this
    vehicle_overrides: dict = field(default_factory=dict)  # tau, B, C, mu of the vehicle
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    integrator: IntegratorConfig = field(default_factory=IntegratorConfig)


@dataclass
class ClosedLoopConfig:
    """The sections of a config file (every one optional; missing keys keep defaults)."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    vehicle_overrides: VehicleOverrides = field(default_factory=VehicleOverrides)
    integrator: IntegratorConfig = field(default_factory=IntegratorConfig)

    def validate(self, where: str = "config") -> "ClosedLoopConfig":
        """All rules, cross-field ones included, in one place (errors name the section)."""
        try:
            self.controller.validate()
        except ClosedLoopConfigError as e:
            raise ClosedLoopConfigError(f"{where}: {e}") from None
        for sec in ("odometry", "filter", "vehicle_overrides", "integrator"):
            for f in fields(getattr(self, sec)):
                v = getattr(getattr(self, sec), f.name)
                if v is not None and isinstance(v, (int, float)) and (
                        not np.isfinite(v) or v < 0):
                    raise ClosedLoopConfigError(
                        f"{where}: {sec}.{f.name} must be finite and >= 0, got {v}")
        if self.filter.ambiguity_ratio < 1.0:
            raise ClosedLoopConfigError(f"{where}: filter.ambiguity_ratio must be >= 1")
        if not self.filter.identity_margin >= 0.0:
            raise ClosedLoopConfigError(f"{where}: filter.identity_margin must be >= 0 (0: off), "
                                        f"got {self.filter.identity_margin}")
        self.integrator.validate(where)
        return self

    def run_config(self, **kw) -> RunConfig:
        """A RunConfig with these odometry, filter and vehicle sections."""
        return RunConfig(odometry=self.odometry, filter=self.filter,
                         vehicle_overrides=self.vehicle_overrides.as_dict(),
                         integrator=self.integrator, **kw)


def load_config(path: str | Path | None = None, text: str | None = None) -> "ClosedLoopConfig":
    """The config of a YAML file ``path`` and/or YAML ``text`` (applied after the file);
    defaults when both are None. Raises ClosedLoopConfigError naming the file and field."""
    from pydrake.common.yaml import yaml_load_typed

    cfg = ClosedLoopConfig()
    for where, kw in ((str(path), {"filename": str(path)}) if path is not None else (None, None),
                      ("--config-text", {"data": text}) if text is not None else (None, None)):
        if where is None:
            continue
        if "filename" in kw and not Path(path).is_file():
            raise ClosedLoopConfigError(f"cannot read config {path}: no such file")
        try:
            cfg = yaml_load_typed(schema=ClosedLoopConfig, defaults=cfg, **kw)
        except (RuntimeError, ValueError, TypeError, AssertionError, yaml.YAMLError) as e:
            # (the typed loader asserts on a list where a mapping belongs)
            what = f"a section must be a mapping, got {e}" if isinstance(e, AssertionError) \
                else str(e)
            raise ClosedLoopConfigError(f"{where}: {what}") from None
        cfg.validate(where)
    return cfg


def load_controller_config(path: str | Path) -> "ControllerConfig":
    """The ``controller`` section of a config file (:func:`load_config`)."""
    return load_config(path).controller


def load_vehicle_overrides(path: str | Path) -> dict:
    """The ``vehicle_overrides`` section of a config YAML (tau, B, C, mu), {} when absent."""
    return load_config(path).vehicle_overrides.as_dict()


VEHICLE_OVERRIDES = ("tau", "B", "C", "mu")


def apply_vehicle_overrides(spec, overrides: dict):
    """A VehicleSpec with the steer lag ``tau`` (s) and tire ``B``, ``C``, ``mu`` replaced."""
    if not overrides:
        return spec
    tires = replace(spec.tires, **{k: float(overrides[k]) for k in ("B", "C", "mu")
                                   if k in overrides})
    kw = {"tires": tires}
    if "tau" in overrides:
        kw["tau_delta"] = float(overrides["tau"])
    return replace(spec, **kw)


def _field_comments(cls) -> dict[str, str]:
    """The trailing comment of each field's line in the source of ``cls`` (for saved YAML)."""
    import inspect

    out = {}
    try:
        src = inspect.getsource(cls).splitlines()
    except OSError:
        return out
    names = {f.name for f in fields(cls)}
    for line in src:
        head, sep, comment = line.partition("#")
        name = head.strip().split(":")[0]
        if sep and name in names and ":" in head:
            out[name] = comment.strip()
    return out


def _round(v):
    """A float with 6 significant digits (9.600000000000001 -> 9.6)."""
    return float(f"{v:.6g}") if isinstance(v, float) else v


def save_controller_config(cfg: ControllerConfig, path: str | Path, force: bool = False,
                           comment: str = "", vehicle_overrides: dict | None = None) -> Path:
    """Write a config YAML readable by :func:`load_config`: the controller section (each key
    with its unit and meaning as a comment, values rounded to 6 significant digits) and the
    vehicle overrides."""
    path = Path(path)
    refuse_overwrite(path, force)
    lines = ["# RLPF-Dock closed-loop config (SI units); read by rlpf-dock simulate --config"]
    lines += [f"# {line}" for line in comment.splitlines()]
    notes = _field_comments(ControllerConfig)
    lines.append("controller:")
    for k, v in asdict(cfg).items():
        val = yaml.safe_dump(_round(v), default_flow_style=True).strip().removesuffix("...")
        lines.append(f"  {k}: {val.strip()}" + (f"  # {notes[k]}" if notes.get(k) else ""))
    if vehicle_overrides:
        lines.append("vehicle_overrides:  # truck parameters instead of the vehicle file's")
        for k, v in vehicle_overrides.items():
            lines.append(f"  {k}: {_round(float(v))}")
    path.write_text("\n".join(lines) + "\n")
    return path
