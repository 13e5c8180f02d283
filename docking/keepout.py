"""Keep-out constraints of the docking OCP: the truck's outline as discs, obstacles as points.

The body and the fork carriage (the bounding rectangles of ``VehicleSpec.body_outline`` and of
both blades, in V) are each covered by discs centred on V's x axis, spaced so that a disc
exceeds the rectangle's half-width by at most ``COVER_EXCESS``. An obstacle is a point in the
plan's frame R (e.g. an occupied laser cell) with a radius. A keep-out *slot* pairs one disc
with one point at one knot:

    g = (|p + dx (cos psi, sin psi) - c|^2 - rho^2) / (2 rho) >= 0

with (x, y, psi) = p, psi the knot's pose X_RV, dx the disc's offset (m), c the point and rho
the disc radius plus the point's radius and the margins (m); g is about the clearance in m
near the boundary. Each knot has a fixed number of slots (the program's pattern is fixed);
:func:`select_slots` fills them with the pairs nearest to a guess of the path, an empty slot
is inactive (no lower bound). The value, gradient and Hessian are written once here
(:func:`slot_values`); :func:`slot_value` is the scalar-generic form the CasADi peer builds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from docking.scalar import ops
from models.vehicle import VehicleSpec

COVER_EXCESS = 0.015  # m, a disc's radius beyond its rectangle's half-width (9 discs on the
#   reference truck's body, 6 on its forks)
SAMPLING_PAD = 0.02  # m, the discs' clearance is enforced at the knots only: the chord of
#   the path between two knots comes this much closer at 0.3 m knot spacing and rho 0.6 m
RANGE = 1.0  # m, pairs with more clearance than this on the guess are left out
PARAMS = 4  # per slot: dx, cx, cy, rho
INACTIVE = (0.0, 1e3, 1e3, 1.0)  # an empty slot's parameters (far away; no lower bound)


@dataclass(frozen=True)
class FootprintDiscs:
    """Discs covering the truck in V: centres (offset, 0) m and radii m; ``part`` 0 body,
    1 forks (the forks' margin is half the body's, as in the closed loop's clearance check)."""

    offset: np.ndarray
    radius: np.ndarray
    part: np.ndarray

    @staticmethod
    def from_spec(spec: VehicleSpec) -> FootprintDiscs:
        rects = [np.asarray(spec.body_outline, dtype=float),
                 np.concatenate([np.asarray(f, dtype=float) for f in spec.fork_polygons()])]
        off, rad, part = [], [], []
        for k, poly in enumerate(rects):
            x0, x1 = poly[:, 0].min(), poly[:, 0].max()
            hw = max(abs(poly[:, 1].min()), abs(poly[:, 1].max()))
            half = np.sqrt((hw + COVER_EXCESS) ** 2 - hw ** 2)  # half a disc's spacing
            n = int(np.ceil((x1 - x0) / (2.0 * half)))
            a = (x1 - x0) / (2.0 * n)
            off.append(x0 + a * (1 + 2 * np.arange(n)))
            rad.append(np.full(n, np.hypot(hw, a)))
            part.append(np.full(n, k))
        return FootprintDiscs(np.concatenate(off), np.concatenate(rad), np.concatenate(part))

    def rho(self, margin: float, point_radius: float) -> np.ndarray:
        """Keep-out radius (m) of every disc: its radius, its part's margin, the point's radius
        and SAMPLING_PAD (the discs then also cover the rectangle grown by the margin at its
        corners, within COVER_EXCESS + SAMPLING_PAD of its sides)."""
        m = np.where(self.part == 0, margin, 0.5 * margin)
        return self.radius + m + point_radius + SAMPLING_PAD

    def centres(self, poses: np.ndarray) -> np.ndarray:
        """Disc centres (n_poses, n_discs, 2) in R of poses (n, 3: x, y, psi of X_RV)."""
        c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        return np.stack([poses[:, 0:1] + self.offset * c, poses[:, 1:2] + self.offset * s],
                        axis=2)


def clearance(points: np.ndarray, poses: np.ndarray, discs: FootprintDiscs,
              rho: np.ndarray) -> np.ndarray:
    """Smallest |disc centre - point| - rho (m) at each pose (n,): negative inside a keep-out
    (+inf without points)."""
    if not len(points):
        return np.full(len(poses), np.inf)
    tree = cKDTree(points)
    cen = discs.centres(poses)
    d, _ = tree.query(cen.reshape(-1, 2))
    return np.min(d.reshape(cen.shape[:2]) - rho[None, :], axis=1)


def select_slots(points: np.ndarray, poses: np.ndarray, discs: FootprintDiscs,
                 rho: np.ndarray, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """The slots of each pose (n, 3) of a guess: params (n, slots, PARAMS) and active (n,
    slots): per pose the ``slots`` (disc, point) pairs of least clearance, those within RANGE.
    Each disc offers its ``slots`` nearest points."""
    n = len(poses)
    params = np.tile(np.asarray(INACTIVE, dtype=float), (n, slots, 1))
    active = np.zeros((n, slots), dtype=bool)
    if not len(points) or slots == 0:
        return params, active
    tree = cKDTree(points)
    cen = discs.centres(poses)  # (n, D, 2)
    k = min(slots, len(points))
    d, j = tree.query(cen.reshape(-1, 2), k=k)
    nd = len(discs.offset)
    d, j = d.reshape(n, nd * k), j.reshape(n, nd * k)
    disc = np.repeat(np.arange(nd), k)[None, :].repeat(n, axis=0)
    h = d - rho[disc]
    order = np.argsort(h, axis=1, kind="stable")[:, :slots]
    rows = np.arange(n)[:, None]
    hs, js, ds = h[rows, order], j[rows, order], disc[rows, order]
    active[:, :order.shape[1]] = hs < RANGE
    fill = np.stack([discs.offset[ds], points[js, 0], points[js, 1], rho[ds]], axis=2)
    params[:, :order.shape[1]] = np.where(active[:, :order.shape[1], None], fill,
                                          params[:, :order.shape[1]])
    return params, active


def slot_value(x, y, psi, dx, cx, cy, rho, ops):
    """g of one slot (scalar-generic: ``ops`` is a :mod:`docking.scalar` namespace)."""
    ex = x + dx * ops.cos(psi) - cx
    ey = y + dx * ops.sin(psi) - cy
    return (ex * ex + ey * ey - rho * rho) / (2.0 * rho)


def slot_values_only(pose: np.ndarray, params: np.ndarray) -> np.ndarray:
    """g (...,) of slots with ``params`` (..., PARAMS) at poses (..., 3) (broadcast): the
    numpy form of :func:`slot_value`."""
    x, y, psi = pose[..., 0], pose[..., 1], pose[..., 2]
    return slot_value(x, y, psi, *(params[..., i] for i in range(PARAMS)), ops(x))


def slot_values(pose: np.ndarray, params: np.ndarray):
    """g (...,), its gradient (..., 3) and Hessian (..., 3, 3) in (x, y, psi) of slots with
    ``params`` (..., PARAMS) at poses (..., 3) (broadcast)."""
    dx, cx, cy, rho = (params[..., i] for i in range(PARAMS))
    g = slot_values_only(pose, params)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    ex = pose[..., 0] + dx * c - cx
    ey = pose[..., 1] + dx * s - cy
    dpsi_x, dpsi_y = -dx * s, dx * c  # d(ex, ey)/dpsi
    grad = np.stack([ex, ey, ex * dpsi_x + ey * dpsi_y], axis=-1) / rho[..., None]
    H = np.zeros(g.shape + (3, 3))
    H[..., 0, 0] = H[..., 1, 1] = 1.0 / rho
    H[..., 0, 2] = H[..., 2, 0] = dpsi_x / rho
    H[..., 1, 2] = H[..., 2, 1] = dpsi_y / rho
    H[..., 2, 2] = (dx * dx - dx * (ex * c + ey * s)) / rho
    return g, grad, H


__all__ = ["FootprintDiscs", "clearance", "select_slots", "slot_value", "slot_values",
           "slot_values_only"]
