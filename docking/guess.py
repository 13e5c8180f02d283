"""Docking geometry: engagement pose, forward reachability (Dubins) and the kinematic initial guess.

Frames: R is the plan's fixed reference frame (by default the vehicle frame V0 at the start
pose); the pallet pose is X_RP (front-face centre, x_P into the pockets). At engagement the fork
tips touch the face plane (x_P = -standoff), the forks are centred on the face (y_P = 0) and
x_V is aligned with x_P, so the rear wheel (V's origin) is at x_P = -(tip_x + standoff).
"""

from __future__ import annotations

import numpy as np

from docking.dynamics import FYFL, FYR, NU, NX, VehicleParams, steady_tire_forces
from models.frames import Pose2, wrap_angle
from models.vehicle import VehicleSpec


def engagement_pose(pallet: Pose2, spec: VehicleSpec, standoff: float = 0.0) -> Pose2:
    """X_RV at engagement: the pose of the vehicle frame (rear wheel) in R, given X_RP."""
    return pallet @ Pose2(-(spec.forks.tip_x + standoff), 0.0, 0.0)


def docked_pose(pallet: Pose2, spec: VehicleSpec, heel_gap: float) -> Pose2:
    """X_RV docked: the fork heels ``heel_gap`` m before the face of X_RP, on its pocket axis."""
    return pallet @ Pose2(-(spec.forks.heel_x + heel_gap), 0.0, 0.0)


def _dubins_csc_turning(q0: np.ndarray, q1: np.ndarray, rho: float) -> float:
    """Smallest total turning (rad) of a forward Dubins path of the CSC family from pose q0 to
    q1 (x, y, heading) with turning radius rho; inf when no CSC word exists."""
    best = np.inf
    for s0 in (1.0, -1.0):  # +1 left, -1 right
        for s1 in (1.0, -1.0):
            c0 = q0[:2] + s0 * rho * np.array([-np.sin(q0[2]), np.cos(q0[2])])
            c1 = q1[:2] + s1 * rho * np.array([-np.sin(q1[2]), np.cos(q1[2])])
            d = c1 - c0
            dist = float(np.hypot(*d))
            if s0 == s1:
                heading = np.arctan2(d[1], d[0])
            else:
                if dist < 2.0 * rho:
                    continue
                # inner tangent: the straight leg is tilted by asin(2 rho / dist)
                heading = np.arctan2(d[1], d[0]) + s0 * np.arcsin(2.0 * rho / dist)
            t0 = ((heading - q0[2]) * s0) % (2 * np.pi)
            t1 = ((q1[2] - heading) * s1) % (2 * np.pi)
            best = min(best, t0 + t1)
    return best


def reachability(start: np.ndarray, target: Pose2, spec: VehicleSpec,
                 delta_frac: float = 0.9) -> tuple[str | None, str]:
    """Pre-check of a docking target: (None, "") when plausible, else (status, reason).

    ``start`` is (x, y, psi, ...) of V in R and ``target`` the engagement pose X_RV. Checks that
    the target is in front of the vehicle, the approach angle is below 90 deg and a forward
    Dubins path of the front-axle midpoint (the point without lateral slip) with radius
    L / tan(delta_frac * delta_max) reaches it without looping.
    """
    p0 = np.asarray(start[:2], dtype=float)
    psi0 = float(start[2])
    c, s = np.cos(psi0), np.sin(psi0)
    d = np.array([target.x, target.y]) - p0
    ahead = c * d[0] + s * d[1]  # engagement rear-wheel position along x_V0
    dpsi = float(wrap_angle(target.yaw - psi0))
    if ahead <= 0.0:
        return "pallet_behind", (
            f"the engagement pose is {-ahead:.2f} m behind the vehicle (fork tips past the face "
            "or pallet behind)")
    if abs(dpsi) > np.pi / 2:
        return "bad_approach_angle", (
            f"the pallet's pocket axis is {np.degrees(dpsi):.0f} deg from the heading (> 90 deg)")
    L = spec.wheelbase
    rho = L / np.tan(delta_frac * spec.delta_max)
    q0 = np.array([p0[0] + L * c, p0[1] + L * s, psi0])
    q1 = np.array([target.x + L * np.cos(target.yaw), target.y + L * np.sin(target.yaw),
                   psi0 + dpsi])
    turn = _dubins_csc_turning(q0, q1, rho)
    if turn > np.pi:
        return "too_close", (
            f"too close to reach with delta_max: the shortest forward path turns "
            f"{np.degrees(turn):.0f} deg (> 180 deg, a loop) with radius {rho:.2f} m")
    return None, ""


def _bezier_path(a: np.ndarray, b: np.ndarray, psi0: float, psi1: float, m: int = 400):
    """m points (m, 2) of the cubic Bezier curve from a (heading psi0) to b (psi1), handles
    0.4 x the distance, with its curvature (1/m) and unwrapped heading (rad) at each point."""
    dist = float(np.hypot(*(b - a)))
    lam = 0.4 * dist
    ctrl = np.array([a, a + lam * np.array([np.cos(psi0), np.sin(psi0)]),
                     b - lam * np.array([np.cos(psi1), np.sin(psi1)]), b])
    tt = np.linspace(0.0, 1.0, m)[:, None]
    pts = ((1 - tt) ** 3 * ctrl[0] + 3 * (1 - tt) ** 2 * tt * ctrl[1]
           + 3 * (1 - tt) * tt ** 2 * ctrl[2] + tt ** 3 * ctrl[3])
    d1 = (3 * (1 - tt) ** 2 * (ctrl[1] - ctrl[0]) + 6 * (1 - tt) * tt * (ctrl[2] - ctrl[1])
          + 3 * tt ** 2 * (ctrl[3] - ctrl[2]))
    d2 = 6 * (1 - tt) * (ctrl[2] - 2 * ctrl[1] + ctrl[0]) + 6 * tt * (ctrl[3] - 2 * ctrl[2]
                                                                        + ctrl[1])
    speed = np.maximum(np.hypot(d1[:, 0], d1[:, 1]), 1e-9)
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed ** 3
    heading = psi0 + np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]) - psi0)
    return pts, kappa, heading


def kinematic_guess(start: np.ndarray, target: Pose2, u_entry: float, spec: VehicleSpec,
                    params: VehicleParams, n_knots: int,
                    speed_cap: float | None = None,
                    speed_floor: float = 0.05) -> tuple[np.ndarray, np.ndarray, float]:
    """Initial guess on N+1 uniform knots: (z (N+1, 12) with s last, w (N+1, 2), T).

    The front-axle midpoint follows a cubic Bezier curve from the start to the engagement pose
    (it moves without lateral slip), the steer angle follows from the curvature,
    tan(delta) = -L kappa, the speed from a trapezoid within half the acceleration limits.
    """
    L = spec.wheelbase
    x0, y0, psi0 = float(start[0]), float(start[1]), float(start[2])
    u0 = max(float(start[3]), 0.0)
    psi1 = psi0 + float(wrap_angle(target.yaw - psi0))
    a = np.array([x0 + L * np.cos(psi0), y0 + L * np.sin(psi0)])
    b = np.array([target.x + L * np.cos(psi1), target.y + L * np.sin(psi1)])
    pts, kappa, heading = _bezier_path(a, b, psi0, psi1)
    m = len(pts)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    arc = np.r_[0.0, np.cumsum(seg)]
    total = arc[-1]
    cap = spec.docking_speed_max if speed_cap is None else speed_cap
    acc, dec = 0.5 * spec.accel_max, 0.5 * spec.decel_max
    vel = np.minimum.reduce([np.full(m, 0.8 * cap), np.sqrt(u0 ** 2 + 2 * acc * arc),
                             np.sqrt(u_entry ** 2 + 2 * dec * (total - arc))])
    vel = np.maximum(vel, speed_floor)
    time = np.r_[0.0, np.cumsum(seg * 2.0 / (vel[1:] + vel[:-1]))]
    T = float(time[-1])
    tk = np.linspace(0.0, T, n_knots + 1)
    pf = np.stack([np.interp(tk, time, pts[:, 0]), np.interp(tk, time, pts[:, 1])], axis=1)
    psi = np.interp(tk, time, heading)
    kap = np.interp(tk, time, kappa)
    u = np.interp(tk, time, vel)
    u[0] = float(start[3])
    u[-1] = u_entry
    dmax = 0.9 * spec.delta_max
    delta = np.clip(-np.arctan(L * kap), -dmax, dmax)
    delta[-1] = 0.0
    r = -u * np.tan(delta) / L
    z = np.zeros((n_knots + 1, NX + 1))
    z[:, 0] = pf[:, 0] - L * np.cos(psi)
    z[:, 1] = pf[:, 1] - L * np.sin(psi)
    z[:, 2] = psi
    z[:, 3] = u
    z[:, 4] = -r * L
    z[:, 5] = r
    z[:, 9] = delta
    z[:, 10] = np.gradient(delta, tk)
    w = np.zeros((n_knots + 1, NU))
    w[:, 0] = np.clip(z[:, 10] + params.tau_delta * np.gradient(z[:, 10], tk),
                      -spec.steer_rate_max, spec.steer_rate_max)
    w[:, 1] = np.clip(spec.mass * np.gradient(u, tk), -spec.brake_force_max,
                      spec.traction_force_max)
    z[:, FYR:FYFL + 1] = np.stack(steady_tire_forces(z[:, :NX].T, w.T, params), axis=1)
    z[:, NX] = np.r_[0.0, np.cumsum(np.hypot(np.diff(z[:, 0]), np.diff(z[:, 1])))]
    # the measured start state replaces knot 0
    z[0, :NX] = np.asarray(start, dtype=float)[:NX]
    return z, w, T


# a target is near the edge of reachability when the largest turn radius of a forward Dubins
# path to it (total turning <= 180 deg) is below this multiple of the truck's smallest radius
# L / tan(delta_max) (0.23 m for the reference truck: 6x is 1.40 m): the steer lag and rate
# limit, the speed floor and the tire slip at full lock leave the plan no room. Measured (issue
# 12, N = 40, from rest): requests needing 0.88 / 1.04 / 1.10 / 1.27 / 1.34 m converged with
# neither solver (interior point, IPOPT), 2.45 m and more with at least one. Only a failed
# cold plan is classified: a request below the margin that converges is a plan
REACH_RADIUS_MARGIN = 6.0


def largest_turn_radius(start: np.ndarray, target: Pose2, spec: VehicleSpec,
                        iters: int = 40) -> float:
    """Largest radius (m) with which a forward CSC Dubins path of the front-axle midpoint
    reaches the engagement pose turning <= 180 deg in total (0: none; bisection)."""
    L = spec.wheelbase
    psi0 = float(start[2])
    q0 = np.array([start[0] + L * np.cos(psi0), start[1] + L * np.sin(psi0), psi0])
    psi1 = psi0 + float(wrap_angle(target.yaw - psi0))
    q1 = np.array([target.x + L * np.cos(psi1), target.y + L * np.sin(psi1), psi1])
    ok = lambda rho: _dubins_csc_turning(q0, q1, rho) <= np.pi  # noqa: E731
    lo, hi = 0.0, 1e3
    if ok(hi):
        return hi
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def reach_limit(start: np.ndarray, target: Pose2, spec: VehicleSpec,
                entry_speed: float) -> str:
    """'' when the target is comfortably reachable from ``start``, else what limits it: the
    turn radius it needs against the truck's, with its lateral offset and heading change."""
    rho_min = spec.wheelbase / np.tan(spec.delta_max)
    rho = largest_turn_radius(start, target, spec)
    if rho >= REACH_RADIUS_MARGIN * rho_min:
        return ""
    psi0 = float(start[2])
    d = np.array([target.x - start[0], target.y - start[1]])
    ahead = float(np.cos(psi0) * d[0] + np.sin(psi0) * d[1])
    lateral = float(-np.sin(psi0) * d[0] + np.cos(psi0) * d[1])
    dpsi = float(np.degrees(wrap_angle(target.yaw - psi0)))
    return (f"turn radius: the engagement pose ({ahead:.2f} m ahead, lateral offset "
            f"{lateral:+.2f} m, heading change {dpsi:+.1f} deg) needs turns of radius <= "
            f"{rho:.2f} m, the truck's smallest is {rho_min:.2f} m (steer limit "
            f"{np.degrees(spec.delta_max):.0f} deg) and the steer rate, steer lag and "
            f"lateral-acceleration limits leave no margin (< {REACH_RADIUS_MARGIN:g}x)")
