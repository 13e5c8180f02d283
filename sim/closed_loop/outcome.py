"""Physical success of a docking: forks fully in the pockets, no contact, errors, speed.

Contact is polygon intersection in plan (separating axes; every outline here is convex): the
two fork blades against every block section of every pallet, and the chassis outline
(``VehicleSpec.body_outline``) against every solid of the pallets (blocks and boards) and of the
clutter, at every logged true pose. Touching anything is a failure, whatever the final pose.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import StrEnum

import numpy as np

from docking.dynamics import PSI, U, X, Y
from models.frames import Pose2, wrap_angle
from models.polygons import convex_polygons_intersect
from models.vehicle import VehicleSpec
from sim.world import Scene


class Verdict(StrEnum):
    """How a run ended: docked, refused safely (with a Refusal), or failed (a FailureCause)."""

    DOCKED = "DOCKED"
    REFUSED = "REFUSED"
    FAILED = "FAILED"


class FailureCause(StrEnum):
    """Why a run failed."""

    COLLISION = "collision"  # the truck or a fork touched an object or a pallet block
    WRONG_PALLET = "wrong_pallet"  # a fork entered a pallet other than the target
    TIMEOUT = "timeout"  # neither docked nor refused within the time limit
    NOT_INSERTED = "not_inserted"  # stopped as docked, but the forks are not (fully) in
    UNSAFE_REFUSAL = "unsafe_refusal"  # refused while still moving


@dataclass(frozen=True)
class SuccessCriteria:
    """Tolerances of a successful docking."""

    max_heel_gap: float = 0.05  # m, fork heels at most this far before the face (forks in)
    max_final_speed: float = 0.03  # m/s
    max_lateral: float = 0.03  # m, fork centre line to pocket centre line at the end
    max_heading_deg: float = 1.5


@dataclass
class DockingOutcome:
    """The verdict and the errors (m, rad) in the pallet frame P of the target pallet."""

    success: bool
    reasons: list[str]
    lateral_error: float  # m, at the end: fork centre line to pocket centre line (y_P)
    heading_error: float  # rad, at the end: yaw of V in P
    lateral_at_insertion: float  # m, when the fork tips crossed the face (nan if never)
    heading_at_insertion: float  # rad
    insertion_time: float  # s, when the tips crossed the face
    heel_gap: float  # m, fork heels before the face at the end (< 0: pushed in)
    final_speed: float  # m/s
    contact: dict | None = None  # first contact: time, part, object
    extra: dict = field(default_factory=dict)
    verdict: Verdict = Verdict.FAILED
    cause: str = ""  # FailureCause of a FAILED run
    refusal: str = ""  # the controller's Refusal of a REFUSED run

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class _Obstacle:
    poly: np.ndarray
    centre: np.ndarray
    radius: float
    label: str
    fork_height: bool  # a pallet block: the forks can hit it


def scene_obstacles(scene: Scene) -> list[_Obstacle]:
    """Plan outlines of everything the truck may touch, with bounding circles."""
    out = []
    for i, p in enumerate(scene.pallets):
        for b in p.model.boxes:
            rect = np.array([[b.x[0], b.y[0]], [b.x[1], b.y[0]], [b.x[1], b.y[1]],
                             [b.x[0], b.y[1]]])
            poly = p.X_WP @ rect
            c = poly.mean(axis=0)
            out.append(_Obstacle(poly, c, float(np.max(np.hypot(*(poly - c).T))),
                                 f"pallet:{i}:{b.name}", b.kind == "block"))
    for i, o in enumerate(scene.obstacles):
        for s in o.solids:
            poly = s.outline_W()
            c = poly.mean(axis=0)
            out.append(_Obstacle(poly, c, float(np.max(np.hypot(*(poly - c).T))),
                                 f"{o.kind}:{i}", False))
    return out


class ContactChecker:
    """Contact of the true truck (body, fork blades) with the world at one pose: blocks and
    boards of every pallet and all clutter (``collision``), or a fork blade inside the
    footprint of a pallet other than the target (``wrong_pallet``). Run every simulator
    step."""

    def __init__(self, scene: Scene, spec: VehicleSpec, target: int | None):
        self.obs = scene_obstacles(scene)
        self._centres = np.array([o.centre for o in self.obs]).reshape(-1, 2)
        self._radii = np.array([o.radius for o in self.obs], dtype=float)
        self._last: tuple[np.ndarray, float] | None = None  # the last pose tested
        self._clearance = 0.0  # m, its clearance (lower bound)
        body = np.asarray(spec.body_outline, dtype=float)
        forks = spec.fork_polygons()
        self.parts = [("body", body, False)] + [(f"fork{i}", f, True)
                                                for i, f in enumerate(forks)]
        self.forks = forks
        self.r_truck = float(np.max(np.hypot(*np.concatenate([body] + forks).T)))
        self.others = []
        for i, p in enumerate(scene.pallets):
            if i == target:
                continue
            m = p.model
            rect = np.array([[0.0, -m.width / 2], [m.length, -m.width / 2],
                             [m.length, m.width / 2], [0.0, m.width / 2]])
            poly = p.X_WP @ rect
            c = poly.mean(axis=0)
            self.others.append((i, poly, c, float(np.max(np.hypot(*(poly - c).T)))))

    def check(self, t: float, z: np.ndarray) -> dict | None:
        """The contact at time t (s) with the true state z (11, in W), or None. A pose that
        cannot touch anything (it moved less than the clearance of the last pose tested:
        translation + |yaw change| x the truck's radius) is not tested again."""
        p, psi = np.array([z[X], z[Y]], dtype=float), float(z[PSI])
        if self._last is not None:
            moved = float(np.hypot(*(p - self._last[0]))) + abs(
                wrap_angle(psi - self._last[1])) * self.r_truck
            if moved < self._clearance:
                return None
        contact, clearance = self._test(t, Pose2(p[0], p[1], psi))
        self._last, self._clearance = (p, psi), clearance
        return contact

    def _test(self, t: float, X_WV: Pose2) -> tuple[dict | None, float]:
        """(the contact at X_WV or None, a lower bound (m) of the clearance to everything)."""
        p = X_WV.translation()
        d = np.hypot(self._centres[:, 0] - p[0], self._centres[:, 1] - p[1])
        far = d >= self._radii + self.r_truck
        clear = float(np.min(d[far] - self._radii[far] - self.r_truck, initial=np.inf))
        near = [self.obs[i] for i in np.flatnonzero(~far)]
        for name, poly_V, is_fork in self.parts:
            if not near:
                break
            poly = X_WV @ poly_V
            for o in near:
                if is_fork and o.label.startswith("pallet") and not o.fork_height:
                    continue  # boards are above/below the blades
                g = separation(poly, o.poly)
                clear = min(clear, g)
                if g <= 0.0 and convex_polygons_intersect(poly, o.poly):
                    return {"time": float(t), "kind": str(FailureCause.COLLISION),
                            "part": name, "object": o.label,
                            "where": [float(v) for v in poly.mean(axis=0)]}, 0.0
        for i, poly_W, c, r in self.others:
            dc = float(np.hypot(*(c - p)))
            if dc > r + self.r_truck:
                clear = min(clear, dc - r - self.r_truck)
                continue
            for k, f in enumerate(self.forks):
                g = separation(X_WV @ f, poly_W)
                clear = min(clear, g)
                if g <= 0.0 and convex_polygons_intersect(X_WV @ f, poly_W):
                    return {"time": float(t), "kind": str(FailureCause.WRONG_PALLET),
                            "part": f"fork{k}", "object": f"pallet:{i}",
                            "where": [float(v) for v in (X_WV @ f).mean(axis=0)]}, 0.0
        return None, clear


def separation(a: np.ndarray, b: np.ndarray) -> float:
    """A lower bound (m) of the distance between two convex polygons (k, 2): their largest
    gap along the unit edge normals of both (<= 0 when the projections overlap on every
    normal; the contact itself is decided by ``convex_polygons_intersect``)."""
    best = -np.inf
    for poly in (a, b):
        e = np.roll(poly, -1, axis=0) - poly
        n = np.stack([-e[:, 1], e[:, 0]], axis=1)
        n /= np.maximum(np.hypot(n[:, 0], n[:, 1]), 1e-12)[:, None]
        pa, pb = a @ n.T, b @ n.T
        best = max(best, float(np.max(np.maximum(pb.min(axis=0) - pa.max(axis=0),
                                                 pa.min(axis=0) - pb.max(axis=0)))))
    return best


def first_contact(scene: Scene, spec: VehicleSpec, times: np.ndarray,
                  states: np.ndarray) -> dict | None:
    """The first logged pose at which forks or body touch a block or clutter, or None."""
    obs = scene_obstacles(scene)
    body = np.asarray(spec.body_outline, dtype=float)
    forks = spec.fork_polygons()
    parts = [("body", body, False)] + [(f"fork{i}", f, True) for i, f in enumerate(forks)]
    r_truck = float(np.max(np.hypot(*np.concatenate([body] + forks).T)))
    if not obs:
        return None
    centres = np.array([o.centre for o in obs], dtype=float).reshape(-1, 2)
    reach = np.array([o.radius for o in obs], dtype=float) + r_truck
    states = np.asarray(states, dtype=float)
    # (samples, obstacles): within reach of the truck's circle (all samples at once)
    within = np.hypot(centres[None, :, 0] - states[:, X, None],
                      centres[None, :, 1] - states[:, Y, None]) < reach[None, :]
    # each part's bounding circle (centre in V, radius): a pair whose circles are apart
    # cannot touch and skips the polygon test (the same answer, a tenth of the tests)
    circles = [(poly.mean(axis=0), float(np.max(np.hypot(*(poly - poly.mean(axis=0)).T))))
               for _, poly, _ in parts]
    for k in np.flatnonzero(within.any(axis=1)):
        t, z = times[k], states[k]
        X_WV = Pose2(z[X], z[Y], z[PSI])
        near = [obs[j] for j in np.flatnonzero(within[k])]
        for (name, poly_V, is_fork), (c_V, r) in zip(parts, circles, strict=True):
            c_W, poly = X_WV @ c_V, None
            for o in near:
                if is_fork and o.label.startswith("pallet") and not o.fork_height:
                    continue  # boards are above/below the blades
                if np.hypot(o.centre[0] - c_W[0], o.centre[1] - c_W[1]) > o.radius + r:
                    continue
                poly = X_WV @ poly_V if poly is None else poly
                if convex_polygons_intersect(poly, o.poly):
                    return {"time": float(t), "part": name, "object": o.label}
    return None


def pallet_errors(spec: VehicleSpec, X_WP: Pose2, z: np.ndarray) -> tuple[float, float, float]:
    """(lateral m, heading rad, heel x_P m) of the truck state z against the pallet X_WP."""
    X_PV = X_WP.inverse() @ Pose2(z[X], z[Y], z[PSI])
    mid = X_PV @ np.array([0.5 * (spec.forks.heel_x + spec.forks.tip_x), 0.0])
    heel = X_PV @ np.array([spec.forks.heel_x, 0.0])
    return float(mid[1]), float(wrap_angle(X_PV.yaw)), float(heel[0])


def evaluate(scene: Scene, spec: VehicleSpec, times: np.ndarray, states: np.ndarray,
             target: int | None = 0, criteria: SuccessCriteria | None = None) -> DockingOutcome:
    """Judge a run from the logged true states (n, 11) at times (n,)."""
    cr = criteria or SuccessCriteria()
    if target is None:  # no pallet at the named target: only contact can be judged
        contact = first_contact(scene, spec, times, states)
        nan = float("nan")
        return DockingOutcome(False, ["no pallet at the named target"], nan, nan, nan, nan,
                              nan, nan, float(abs(states[-1][U])), contact)
    X_WP = scene.pallets[target].X_WP
    lat, head, heel = pallet_errors(spec, X_WP, states[-1])
    reasons = []
    contact = first_contact(scene, spec, times, states)
    if contact is not None:
        reasons.append(f"contact of the {contact['part']} with {contact['object']} at "
                       f"t = {contact['time']:.2f} s")
    gap = -heel
    if gap > cr.max_heel_gap:
        reasons.append(f"forks not fully in: heels {gap * 1e3:.0f} mm before the face")
    speed = float(abs(states[-1][U]))
    if speed > cr.max_final_speed:
        reasons.append(f"still moving at {speed:.2f} m/s")
    if abs(lat) > cr.max_lateral:
        reasons.append(f"lateral error {lat * 1e3:.0f} mm")
    if abs(head) > np.radians(cr.max_heading_deg):
        reasons.append(f"heading error {np.degrees(head):.2f} deg")
    # the moment the tips cross the face
    tip = np.array([(X_WP.inverse() @ Pose2(z[X], z[Y], z[PSI]) @
                     np.array([spec.forks.tip_x, 0.0]))[0] for z in states])
    k = np.flatnonzero((tip[:-1] < 0.0) & (tip[1:] >= 0.0))
    if len(k):
        i = int(k[0])
        a = -tip[i] / (tip[i + 1] - tip[i])
        zi = states[i] + a * (states[i + 1] - states[i])
        lat_i, head_i, _ = pallet_errors(spec, X_WP, zi)
        t_i = float(times[i] + a * (times[i + 1] - times[i]))
    else:
        lat_i = head_i = t_i = float("nan")
    return DockingOutcome(not reasons, reasons, lat, head, lat_i, head_i, t_i, gap, speed,
                          contact)
