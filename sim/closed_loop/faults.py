"""Fault injection in the closed loop: typed fault settings, their seeded draw for one trial
(a :class:`FaultPlan`) and the models the systems apply.

A campaign's trial class names its faults (``faults:`` in the campaign YAML, the nested
dataclasses below, read with Drake's ``yaml_load_typed``). :func:`plan_faults` draws, from the
trial's seed, *when* and *how much* (burst times, the dead sector, the delay, the push...): a
FaultPlan, a fixed parameter of the systems, so a fresh Context starts the same run. What is
random per scan (ghost returns) is drawn from the laser's generator in its Context state. Same
scenario, seed and faults: the same run.

Each fault, its hook and the supervisor's safe answer (measured by ``rlpf-dock campaign`` on
``docs/campaigns.md``'s fault classes; never an insertion that misses the pockets):

=====================  ========================  =============================================
fault                  hook                      safe behaviour
=====================  ========================  =============================================
laser dropout bursts   LaserSystem: no scan      continue on the running plan; slow when the
                       published in a burst      estimate is ``stale_time`` old; stop (then
                                                 refuse ``target_lost``) after ``stop_time``
dead sector            LaserSystem: no return    continue; the target inside it is not seen:
                       on those beams            stop / refuse ``target_lost``
delayed scans          LaserSystem: a scan is    continue: each detection is placed with the
(50-300 ms)            published ``delay`` late  odometry pose at its own stamp
ghost returns          LaserSystem: outliers     continue (filter gate, RLPF consensus);
                       near the pallet           persistent ones in the swept footprint: stop,
                                                 refuse ``obstacle_in_path``
camera loss / black /  CameraSystem: no image,   continue on the laser alone, or refuse
saturated              zeros, 255                ``target_uncertain``
solver fail / timeout  DockingController: the    continue on the last valid plan, slowed; stop
for k periods          planner's answer          after ``max_failures`` when it is no longer
                                                 valid; back off, refuse ``no_safe_approach``
wheel slip, odometry   OdometrySystem: speed     continue (the pallet is re-measured in O);
jump                   factor, pose jump         misaligned at the face: stop and back off
pallet pushed 5-20 cm  DockingScenario.changes:  continue on the re-started track; misaligned
                       the scene from then on    at the face: stop and back off
second pallet beside   DockingScenario.changes   continue on the named target (association
the target                                       gated by prior and track) or stop, refuse
                                                 ``target_ambiguous``; never the other one
=====================  ========================  =============================================
"""

# (no ``from __future__ import annotations``: Drake's typed YAML loader reads the field
# types of these dataclasses at run time)
import math
from dataclasses import dataclass, field, fields, replace
from enum import StrEnum

import numpy as np

from models.errors import RlpfDockError
from models.frames import Pose2

DEG = math.pi / 180


class FaultConfigError(RlpfDockError, ValueError):
    """An out-of-range fault setting."""


class CameraFaultMode(StrEnum):
    """What the camera delivers during its fault window."""

    NONE = "none"
    LOSS = "loss"  # no image at all
    BLACK = "black"  # all pixels 0
    SATURATED = "saturated"  # all pixels 255


class SolverFaultMode(StrEnum):
    """How the planner fails during its fault window."""

    FAIL = "fail"  # the solver reports a failure at once
    TIMEOUT = "timeout"  # the solver runs into its time limit (the whole budget spent)


@dataclass
class Window:
    """When a fault starts (s of simulated time, uniform in [start_min, start_max])."""

    start_min: float = 1.0
    start_max: float = 6.0


@dataclass
class LaserDropout:
    """Bursts in which the laser publishes no scan."""

    bursts: int = 0  # number of bursts (0: off)
    min_s: float = 0.2  # s, shortest burst
    max_s: float = 1.5  # s, longest burst
    window: Window = field(default_factory=lambda: Window(1.0, 12.0))


@dataclass
class DeadSector:
    """Beams of a bearing sector with no return (a dirty or blocked window)."""

    width_deg: float = 0.0  # 0: off
    centre_min_deg: float = -30.0  # its centre, uniform in [min, max] (deg, CCW from x_L)
    centre_max_deg: float = 30.0


@dataclass
class ScanDelay:
    """Every scan published ``delay`` s after its capture (uniform in [min_s, max_s])."""

    min_s: float = 0.0
    max_s: float = 0.0  # 0: off


@dataclass
class GhostReturns:
    """Outlier returns near the target pallet: on ``per_scan`` beams whose bearing passes
    within ``radius`` m of the pallet's centre, a return ``min_m``-``max_m`` before it."""

    per_scan: int = 0  # 0: off
    probability: float = 1.0  # per scan
    radius: float = 0.8  # m
    min_m: float = 0.05
    max_m: float = 0.6


@dataclass
class CameraFault:
    """The camera's image lost, black or saturated for ``duration`` s from a start time."""

    mode: str = "none"  # CameraFaultMode
    duration: float = 1e9  # s (default: until the end)
    window: Window = field(default_factory=lambda: Window(0.0, 4.0))


@dataclass
class SolverFault:
    """The planner failing (or timing out) for ``periods`` re-plan periods in a row."""

    periods: int = 0  # k (0: off)
    mode: str = "fail"  # SolverFaultMode
    window: Window = field(default_factory=lambda: Window(1.0, 8.0))


@dataclass
class OdometryFault:
    """Wheel slip (the wheel speed reads ``1 + slip`` times the truck's for ``slip_s``) and a
    jump of the odometry pose (``jump_m`` in a random direction, ``jump_deg`` of yaw of
    random sign), both from one start time."""

    slip: float = 0.0  # 0: no slip
    slip_s: float = 1.0
    jump_m: float = 0.0  # 0: no jump
    jump_deg: float = 0.0
    window: Window = field(default_factory=lambda: Window(1.0, 6.0))


@dataclass
class PalletPush:
    """The target pallet pushed ``min_m``-``max_m`` in a random direction (and up to
    ``max_yaw_deg`` turned) during the approach."""

    min_m: float = 0.0
    max_m: float = 0.0  # 0: off
    max_yaw_deg: float = 3.0
    window: Window = field(default_factory=lambda: Window(2.0, 5.0))


@dataclass
class SecondPallet:
    """A second pallet of the target's type appearing beside it (gap ``gap_min``-``gap_max``
    m, on a random side; clutter where it stands is removed)."""

    enabled: bool = False
    gap_min: float = 0.3
    gap_max: float = 0.6
    window: Window = field(default_factory=lambda: Window(1.0, 3.0))


@dataclass
class FaultsConfig:
    """The faults of a trial class (every section optional; defaults: off)."""

    laser_dropout: LaserDropout = field(default_factory=LaserDropout)
    dead_sector: DeadSector = field(default_factory=DeadSector)
    scan_delay: ScanDelay = field(default_factory=ScanDelay)
    ghosts: GhostReturns = field(default_factory=GhostReturns)
    camera: CameraFault = field(default_factory=CameraFault)
    solver: SolverFault = field(default_factory=SolverFault)
    odometry: OdometryFault = field(default_factory=OdometryFault)
    pallet_push: PalletPush = field(default_factory=PalletPush)
    second_pallet: SecondPallet = field(default_factory=SecondPallet)

    def validate(self, where: str = "faults") -> "FaultsConfig":
        """Ranges and enums (errors name the field, the value and the rule)."""
        for sec in fields(self):
            _check_numbers(getattr(self, sec.name), f"{where}.{sec.name}")
        if self.camera.mode not in tuple(CameraFaultMode):
            raise FaultConfigError(f"{where}.camera.mode must be one of "
                                   f"{', '.join(CameraFaultMode)}: {self.camera.mode!r}")
        if self.solver.mode not in tuple(SolverFaultMode):
            raise FaultConfigError(f"{where}.solver.mode must be one of "
                                   f"{', '.join(SolverFaultMode)}: {self.solver.mode!r}")
        for name, lo, hi in (("laser_dropout", "min_s", "max_s"), ("scan_delay", "min_s",
                             "max_s"), ("ghosts", "min_m", "max_m"),
                             ("pallet_push", "min_m", "max_m"),
                             ("second_pallet", "gap_min", "gap_max"),
                             ("dead_sector", "centre_min_deg", "centre_max_deg")):
            sec = getattr(self, name)
            if getattr(sec, lo) > getattr(sec, hi):
                raise FaultConfigError(f"{where}.{name}: {lo} ({getattr(sec, lo)}) must be "
                                       f"<= {hi} ({getattr(sec, hi)})")
        if not 0.0 <= self.ghosts.probability <= 1.0:
            raise FaultConfigError(f"{where}.ghosts.probability must be in [0, 1]: "
                                   f"{self.ghosts.probability}")
        return self

    def active(self) -> list[str]:
        """The names of the faults switched on."""
        on = {"laser_dropout": self.laser_dropout.bursts > 0,
              "dead_sector": self.dead_sector.width_deg > 0,
              "scan_delay": self.scan_delay.max_s > 0,
              "ghosts": self.ghosts.per_scan > 0,
              "camera": self.camera.mode != CameraFaultMode.NONE,
              "solver": self.solver.periods > 0,
              "odometry": self.odometry.slip > 0 or self.odometry.jump_m > 0
              or self.odometry.jump_deg > 0,
              "pallet_push": self.pallet_push.max_m > 0,
              "second_pallet": self.second_pallet.enabled}
        return [k for k, v in on.items() if v]


def _check_numbers(sec, where: str) -> None:
    for f in fields(sec):
        v = getattr(sec, f.name)
        if isinstance(v, Window):
            _check_numbers(v, f"{where}.{f.name}")
            if v.start_min > v.start_max:
                raise FaultConfigError(f"{where}.{f.name}: start_min ({v.start_min}) must be "
                                       f"<= start_max ({v.start_max})")
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and f.name not in (
                "centre_min_deg", "centre_max_deg") and (not math.isfinite(v) or v < 0):
            raise FaultConfigError(f"{where}.{f.name} must be finite and >= 0, got {v}")


@dataclass(frozen=True)
class FaultPlan:
    """The faults of one trial, drawn: times in s of simulated time, angles in rad."""

    dropouts: tuple[tuple[float, float], ...] = ()  # (start, end) of each burst
    dead_sector: tuple[float, float] | None = None  # (from, to) bearing in L
    delay: float = 0.0  # s
    ghosts: GhostReturns | None = None
    camera: tuple[str, float, float] | None = None  # (mode, start, end)
    solver: tuple[str, float, float] | None = None  # (mode, start, end)
    slip: tuple[float, float, float] | None = None  # (factor - 1, start, end)
    jump: tuple[float, float, float, float] | None = None  # (time, dx, dy, dyaw) in V
    names: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        """JSON-friendly (the campaign's record of what was injected)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "ghosts":
                v = None if v is None else {"per_scan": v.per_scan, "radius": v.radius}
            out[f.name] = _plain(v)
        return out

    # -- the laser ------------------------------------------------------------------------
    def scan_lost(self, t: float) -> bool:
        """No scan is published at time t (inside a dropout burst)."""
        return any(a <= t < b for a, b in self.dropouts)

    def apply_to_ranges(self, r: np.ndarray, angles: np.ndarray, X_WL: Pose2,
                        target_xy: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        """The ranges (m, inf: no return) with the dead sector and ghost returns."""
        r = np.array(r, dtype=float)
        if self.dead_sector is not None:
            a, b = self.dead_sector
            r[(angles >= a) & (angles <= b)] = np.inf
        g = self.ghosts
        if g is not None and target_xy is not None and rng.random() < g.probability:
            c = X_WL.inverse() @ np.asarray(target_xy, dtype=float)
            dist = float(np.hypot(*c))
            if dist > g.radius:
                half = math.asin(min(1.0, g.radius / dist))
                bearing = math.atan2(c[1], c[0])
                near = np.flatnonzero(np.abs(np.angle(np.exp(1j * (angles - bearing))))
                                      <= half)
                if near.size:
                    k = rng.choice(near, size=min(g.per_scan, near.size), replace=False)
                    r[k] = np.maximum(dist - rng.uniform(g.min_m, g.max_m, size=k.size),
                                      0.05)
        return r

    # -- the camera -----------------------------------------------------------------------
    def camera_image(self, image: np.ndarray, t: float) -> np.ndarray | None:
        """The image the camera delivers at t (None: lost)."""
        if self.camera is None or not self.camera[1] <= t < self.camera[2]:
            return image
        mode = self.camera[0]
        if mode == CameraFaultMode.LOSS:
            return None
        return np.full_like(image, 0 if mode == CameraFaultMode.BLACK else 255)

    # -- the planner ----------------------------------------------------------------------
    def solver_mode(self, t: float) -> str | None:
        """The SolverFaultMode at t, or None (the solver works)."""
        if self.solver is None or not self.solver[1] <= t < self.solver[2]:
            return None
        return self.solver[0]

    # -- odometry -------------------------------------------------------------------------
    def speed_factor(self, t: float) -> float:
        """The wheel speed reads this many times the true one at t (wheel slip)."""
        if self.slip is None or not self.slip[1] <= t < self.slip[2]:
            return 1.0
        return 1.0 + self.slip[0]

    def jump_between(self, t0: float, t1: float) -> Pose2 | None:
        """The odometry pose jump (in V) of the update [t0, t1), or None."""
        if self.jump is None or not t0 <= self.jump[0] < t1:
            return None
        return Pose2(*self.jump[1:])


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, float):
        return round(v, 6)
    return v


def _start(rng: np.random.Generator, w: Window) -> float:
    return float(rng.uniform(w.start_min, w.start_max))


def plan_faults(cfg: FaultsConfig, seed: int, replan_period: float = 0.1) -> FaultPlan:
    """The faults of the trial ``seed``: every draw from its own generator (seed, fault), so
    switching one fault on leaves the others' draws unchanged."""
    cfg.validate()

    def gen(k: int) -> np.random.Generator:
        return np.random.default_rng([seed, 0xFA17, k])

    kw: dict = {"names": tuple(cfg.active())}
    d = cfg.laser_dropout
    if d.bursts > 0:
        g = gen(1)
        starts = sorted(_start(g, d.window) for _ in range(d.bursts))
        kw["dropouts"] = tuple((s, s + float(g.uniform(d.min_s, d.max_s))) for s in starts)
    ds = cfg.dead_sector
    if ds.width_deg > 0:
        c = float(gen(2).uniform(ds.centre_min_deg, ds.centre_max_deg)) * DEG
        kw["dead_sector"] = (c - 0.5 * ds.width_deg * DEG, c + 0.5 * ds.width_deg * DEG)
    if cfg.scan_delay.max_s > 0:
        kw["delay"] = float(gen(3).uniform(cfg.scan_delay.min_s, cfg.scan_delay.max_s))
    if cfg.ghosts.per_scan > 0:
        kw["ghosts"] = cfg.ghosts
    cam = cfg.camera
    if cam.mode != CameraFaultMode.NONE:
        s = _start(gen(4), cam.window)
        kw["camera"] = (str(cam.mode), s, s + cam.duration)
    sv = cfg.solver
    if sv.periods > 0:
        s = _start(gen(5), sv.window)
        kw["solver"] = (str(sv.mode), s, s + sv.periods * replan_period)
    od = cfg.odometry
    g = gen(6)
    s = _start(g, od.window)
    if od.slip > 0:
        kw["slip"] = (od.slip, s, s + od.slip_s)
    if od.jump_m > 0 or od.jump_deg > 0:
        a = float(g.uniform(0, 2 * math.pi))
        kw["jump"] = (s, od.jump_m * math.cos(a), od.jump_m * math.sin(a),
                      float(g.choice([-1.0, 1.0])) * od.jump_deg * DEG)
    return FaultPlan(**kw)


def scene_changes(cfg: FaultsConfig, seed: int, scene, target: int | None) -> tuple:
    """The world's changes of the faults (pallet pushed, second pallet appearing): a tuple of
    (time s, Scene from then on), in time order; () when none or no target."""
    from sim.world import PalletInstance

    if target is None:
        return ()
    events = []
    push = cfg.pallet_push
    if push.max_m > 0:
        g = np.random.default_rng([seed, 0xFA17, 7])
        t = _start(g, push.window)
        a, m = float(g.uniform(0, 2 * math.pi)), float(g.uniform(push.min_m, push.max_m))
        dyaw = float(g.uniform(-push.max_yaw_deg, push.max_yaw_deg)) * DEG
        events.append((t, "push", (m * math.cos(a), m * math.sin(a), dyaw)))
    sp = cfg.second_pallet
    if sp.enabled:
        g = np.random.default_rng([seed, 0xFA17, 8])
        t = _start(g, sp.window)
        events.append((t, "second", (float(g.uniform(sp.gap_min, sp.gap_max)),
                                     float(g.choice([-1.0, 1.0])),
                                     float(g.normal(0.0, 1.0)) * DEG)))
    out, cur = [], scene
    for t, kind, p in sorted(events, key=lambda e: e[0]):
        pals = list(cur.pallets)
        tgt = pals[target]
        if kind == "push":
            X = tgt.X_WP
            pals[target] = replace(tgt, X_WP=Pose2(X.x + p[0], X.y + p[1], X.yaw + p[2]))
            cur = replace(cur, pallets=pals)
        else:
            gap, side, dyaw = p
            w = tgt.model.width
            X_WN = tgt.X_WP @ Pose2(0.0, side * (w + gap), dyaw)
            new = PalletInstance(tgt.model_name, X_WN)
            pals.append(new)
            cur = replace(cur, pallets=pals, obstacles=[
                o for o in cur.obstacles if not _overlaps(o, X_WN, tgt.model)])
        out.append((t, cur))
    return tuple(out)


def _overlaps(obstacle, X_WP: Pose2, model, margin: float = 0.15) -> bool:
    """Does a clutter object stand within ``margin`` of a pallet's footprint at X_WP?"""
    for s in obstacle.solids:
        pts = X_WP.inverse() @ np.asarray(s.outline_W(), dtype=float)
        if (pts[:, 0].max() > -margin and pts[:, 0].min() < model.length + margin
                and pts[:, 1].max() > -model.width / 2 - margin
                and pts[:, 1].min() < model.width / 2 + margin):
            return True
    return False
