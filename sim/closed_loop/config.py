"""Settings of the closed loop: controller, odometry, filter and run; controller config YAML.

All values are SI: m, s, rad (degrees only where a name says ``_deg``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import yaml

from models.errors import RlpfDockError, refuse_overwrite


class ClosedLoopConfigError(RlpfDockError, ValueError):
    """A malformed controller config file or an out-of-range closed-loop setting."""


@dataclass(frozen=True)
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
    max_backoffs: int = 3  # back-offs before the controller gives up (stops, aborts)
    timeout: float = 60.0  # s of simulated time before the run is aborted

    def validate(self) -> ControllerConfig:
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
        return self

    @property
    def replan_period(self) -> float:
        return 1.0 / self.replan_rate_hz

    def replace(self, **kw) -> ControllerConfig:
        return replace(self, **kw).validate()


@dataclass(frozen=True)
class OdometryConfig:
    """Wheel-speed and gyro odometry with drift (the controller's state estimate)."""

    rate_hz: float = 100.0
    speed_scale_error: float = 0.01  # relative wheel-speed scale error (wheel radius)
    yaw_rate_bias: float = 0.002  # rad/s gyro bias
    speed_noise: float = 0.005  # m/s, 1 sigma per sample
    yaw_rate_noise: float = 0.002  # rad/s, 1 sigma per sample
    steer_noise: float = 0.002  # rad, steer-encoder noise


@dataclass(frozen=True)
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
    reinit_after: int = 8  # consecutive gated-out detections that re-start the track
    drift_rate_sd: float = 0.005  # rad/s, prior sd of the odometry's yaw drift rate (gyro
    # bias), estimated as a 4th state: in O the pallet turns about the truck at that rate
    # (0: not estimated, X_OP a random walk only)
    drift_rate_walk: float = 1e-4  # rad/s per sqrt(s), random walk of that rate


@dataclass(frozen=True)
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


def load_controller_config(path: str | Path) -> ControllerConfig:
    """Read a controller config YAML (the keys of :class:`ControllerConfig`; missing keys keep
    their defaults; a ``controller:`` top-level mapping is accepted too)."""
    try:
        d = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ClosedLoopConfigError(f"cannot read controller config {path}: {e}") from e
    if isinstance(d, dict) and isinstance(d.get("controller"), dict):
        d = d["controller"]  # other top-level sections (vehicle_overrides) are not ours
    if not isinstance(d, dict):
        raise ClosedLoopConfigError(f"{path}: a controller config is a mapping")
    names = {f.name: f for f in fields(ControllerConfig)}
    bad = sorted(set(d) - set(names))
    if bad:
        raise ClosedLoopConfigError(f"{path}: unknown controller key(s): {', '.join(bad)}")
    kw = {}
    for k, v in d.items():
        default = getattr(ControllerConfig(), k)
        try:
            kw[k] = type(default)(v)
        except (TypeError, ValueError) as e:
            raise ClosedLoopConfigError(f"{path}: {k} must be a {type(default).__name__}") from e
    return ControllerConfig(**kw).validate()


def load_vehicle_overrides(path: str | Path) -> dict:
    """The ``vehicle_overrides`` section of a config YAML (tau, B, C, mu), {} when absent."""
    try:
        d = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ClosedLoopConfigError(f"cannot read controller config {path}: {e}") from e
    ov = d.get("vehicle_overrides", {}) if isinstance(d, dict) else {}
    bad = sorted(set(ov) - set(VEHICLE_OVERRIDES))
    if bad:
        raise ClosedLoopConfigError(f"{path}: unknown vehicle override(s): {', '.join(bad)}")
    return {k: float(v) for k, v in ov.items()}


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


def save_controller_config(cfg: ControllerConfig, path: str | Path, force: bool = False,
                           comment: str = "", vehicle_overrides: dict | None = None) -> Path:
    """Write a controller config YAML readable by :func:`load_controller_config` (and the
    vehicle overrides by :func:`load_vehicle_overrides`)."""
    path = Path(path)
    refuse_overwrite(path, force)
    head = "# RLPF-Dock controller config (SI units); read by rlpf-dock simulate --config\n"
    if comment:
        head += "".join(f"# {line}\n" for line in comment.splitlines())
    doc: dict = {"controller": asdict(cfg)}
    if vehicle_overrides:
        doc["vehicle_overrides"] = {k: float(v) for k, v in vehicle_overrides.items()}
    path.write_text(head + yaml.safe_dump(doc, sort_keys=False))
    return path
