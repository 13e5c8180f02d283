"""Pallet block outlines in the laser frame and the model's predicted ranges along beams."""

from __future__ import annotations

import numpy as np

from models.frames import Pose2, wrap_angle
from models.pallet import PalletModel, rectangles_to_segments
from rlpf import kernels


def model_segments_P(model: PalletModel, z: float) -> np.ndarray:
    """Outline segments (m, 2, 2) of every block section the laser plane at height z cuts, in P."""
    segs = rectangles_to_segments(model.sections(z))
    if len(segs) == 0:
        raise ValueError(f"the laser plane at z = {z} m cuts no block of {model.name}")
    return segs


def segments_in_L(segments_P: np.ndarray, X_LP: Pose2) -> np.ndarray:
    return (X_LP @ segments_P.reshape(-1, 2)).reshape(-1, 2, 2)


def predicted_ranges(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free ranges (m, inf for no hit) of beams at ``angles`` (rad, in L) from the laser
    origin against the pallet at X_LP, with the index of the segment each beam hits (-1).
    The compiled kernel (``rlpf.kernels``) when available, else ``predicted_ranges_numpy``
    (same arithmetic, tested equal)."""
    if kernels.ENABLED:
        return kernels.ranges(_f64(segments_P), X_LP.x, X_LP.y, X_LP.yaw, _f64(angles))
    return predicted_ranges_numpy(segments_P, X_LP, angles)


_SPACINGS: dict[bytes, float] = {}  # angles' bytes -> beam spacing; a scanner has one


def beam_spacing(angles: np.ndarray) -> float:
    """Median beam spacing (rad) of ``angles`` (0 for fewer than two), memoized on the exact
    array contents (the fit asks for it tens of times per scan)."""
    a = np.ascontiguousarray(angles, dtype=np.float64)
    key = a.tobytes()
    d = _SPACINGS.get(key)
    if d is None:
        d = float(np.median(np.diff(a))) if len(a) > 1 else 0.0
        if len(_SPACINGS) > 64:
            _SPACINGS.clear()
        _SPACINGS[key] = d
    return d


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def predicted_ranges_numpy(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free ranges (m, inf for no hit) of beams at ``angles`` (rad, in L) from the laser
    origin against the pallet at X_LP, with the index of the segment each beam hits.

    Same answer as ``models.raycast.cast_rays`` on the segments moved to L, computed in P
    instead (only the laser origin and the beam directions move) and with back-face culling:
    the block outlines are counter-clockwise rectangles, so an edge whose outward normal points
    away from the laser cannot be the first hit. This is the inner loop of the fit.
    """
    c, s = np.cos(X_LP.yaw), np.sin(X_LP.yaw)
    ox = -(c * X_LP.x + s * X_LP.y)  # laser origin in P
    oy = s * X_LP.x - c * X_LP.y
    a = segments_P[:, 0]
    e = segments_P[:, 1] - a
    # outward normal of a CCW edge is (e_y, -e_x); it faces the laser if n . (a - o) < 0
    front = np.flatnonzero(e[:, 1] * (a[:, 0] - ox) - e[:, 0] * (a[:, 1] - oy) < 0)
    ax = a[front, 0] - ox
    ay = a[front, 1] - oy
    ex = e[front, 0]
    ey = e[front, 1]
    th = np.asarray(angles, dtype=float) - X_LP.yaw
    dx = np.cos(th)[:, None]
    dy = np.sin(th)[:, None]
    denom = dx * ey - dy * ex
    bad = np.abs(denom) < 1e-12
    denom = np.where(bad, 1.0, denom)
    t = (ax * ey - ay * ex) / denom
    u = (ax * dy - ay * dx) / denom
    t = np.where(~bad & (u >= 0.0) & (u <= 1.0) & (t > 1e-9), t, np.inf)
    if t.shape[1] == 0:
        return np.full(len(th), np.inf), np.full(len(th), -1, dtype=int)
    j = np.argmin(t, axis=1)
    r = t[np.arange(len(th)), j]
    return r, np.where(np.isfinite(r), front[j], -1)


def predicted_ranges_batch(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray
                           ) -> np.ndarray:
    """``predicted_ranges`` of D designs (segments (D, m, 2, 2) in P): ranges (D, n); the
    compiled kernel when available, else ``predicted_ranges_batch_numpy``."""
    if kernels.ENABLED:
        return kernels.ranges_batch(_f64(segments_P), X_LP.x, X_LP.y, X_LP.yaw, _f64(angles))
    return predicted_ranges_batch_numpy(segments_P, X_LP, angles)


def predicted_ranges_batch_numpy(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray
                                 ) -> np.ndarray:
    """``predicted_ranges`` of D designs at once: segments (D, m, 2, 2) in P, all with the same
    number of segments; ranges (D, n) (m, inf for no hit). One numpy pass instead of D."""
    c, s = np.cos(X_LP.yaw), np.sin(X_LP.yaw)
    ox = -(c * X_LP.x + s * X_LP.y)  # laser origin in P
    oy = s * X_LP.x - c * X_LP.y
    a = segments_P[:, :, 0]  # (D, m, 2)
    e = segments_P[:, :, 1] - a
    front = e[..., 1] * (a[..., 0] - ox) - e[..., 0] * (a[..., 1] - oy) < 0  # (D, m)
    ax, ay = a[..., 0] - ox, a[..., 1] - oy
    ex, ey = e[..., 0], e[..., 1]
    th = np.asarray(angles, dtype=float) - X_LP.yaw
    dx = np.cos(th)[None, :, None]
    dy = np.sin(th)[None, :, None]
    ax, ay, ex, ey = (v[:, None, :] for v in (ax, ay, ex, ey))
    denom = dx * ey - dy * ex  # (D, n, m)
    bad = (np.abs(denom) < 1e-12) | ~front[:, None, :]
    denom = np.where(bad, 1.0, denom)
    t = (ax * ey - ay * ex) / denom
    u = (ax * dy - ay * dx) / denom
    t = np.where(~bad & (u >= 0.0) & (u <= 1.0) & (t > 1e-9), t, np.inf)
    return t.min(axis=2) if t.shape[2] else np.full(t.shape[:2], np.inf)


def range_jacobian(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray,
                   hit: np.ndarray) -> np.ndarray:
    """d r_hat / d (x, y, yaw) of X_LP for beams that hit segment ``hit`` (>= 0), (n, 3).

    The hit segment's line in L is n_L . p = c_L with n_L = R(yaw) n_P and
    c_L = c_P + n_L . p_LP; the range along the unit beam d is r = c_L / (n_L . d).
    """
    seg = segments_P[hit]
    e = seg[:, 1] - seg[:, 0]
    n_P = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1, keepdims=True)
    c_P = np.einsum("ij,ij->i", n_P, seg[:, 0])
    R = X_LP.rotation()
    n = n_P @ R.T
    dn = np.stack([-n[:, 1], n[:, 0]], axis=1)  # d n_L / d yaw
    t = X_LP.translation()
    c = c_P + n @ t
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    nd = np.einsum("ij,ij->i", n, d)
    dnd = np.einsum("ij,ij->i", dn, d)
    dc_dyaw = dn @ t
    J = np.empty((len(hit), 3))
    J[:, 0] = n[:, 0] / nd
    J[:, 1] = n[:, 1] / nd
    J[:, 2] = (dc_dyaw * nd - c * dnd) / nd**2
    return J


def silhouette_corners(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray,
                       depth_step: float = 0.05):
    """The block corners that the beams see as silhouette edges (a block against a farther
    surface or no return): indices into ``segments_P[:, 0]`` (each outline segment starts at
    one corner), the gradients of their bearings in L with respect to the pose (n, 3: x, y,
    yaw of X_LP) and to their position in L (n, 2), and the information weight 12 / dtheta^2
    of a bearing (rad^-2). None when there are none."""
    dtheta = beam_spacing(angles)
    if dtheta <= 0:
        return None
    corners_P = segments_P[:, 0]
    p = X_LP @ corners_P
    r = np.hypot(p[:, 0], p[:, 1])
    phi = np.arctan2(p[:, 1], p[:, 0])
    eps = 1e-4
    lo, _ = predicted_ranges(segments_P, X_LP, phi - eps)
    hi, _ = predicted_ranges(segments_P, X_LP, phi + eps)
    near = np.minimum(lo, hi)
    far = np.maximum(lo, hi)
    sil = np.flatnonzero((np.abs(near - r) < 1e-3) & (far > r + depth_step))
    if len(sil) == 0:
        return None
    ps, rs = p[sil], r[sil]
    q = ps - X_LP.translation()  # R p_P
    d_dp = np.stack([-ps[:, 1] / rs**2, ps[:, 0] / rs**2], axis=1)
    g = np.column_stack([d_dp, (ps[:, 1] * q[:, 1] + ps[:, 0] * q[:, 0]) / rs**2])
    return sil, g, d_dp, 12.0 / dtheta**2


def silhouette_information(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray,
                           depth_step: float = 0.05) -> np.ndarray:
    """Fisher information (3x3, on x, y, yaw of X_LP) from the block corners that the beams
    see as silhouette edges (``silhouette_corners``).

    The range of a beam says nothing about where, between two beams, such a corner is: its
    bearing is known up to the beam spacing dtheta, a uniform error of variance
    dtheta^2 / 12, taken here as Gaussian. This is what makes the position along a face
    observable at all (the ranges of the face alone only fix its line).
    """
    if kernels.ENABLED:
        return kernels.silhouette_information(_f64(segments_P), X_LP.x, X_LP.y, X_LP.yaw,
                                              beam_spacing(angles), depth_step)
    sc = silhouette_corners(segments_P, X_LP, angles, depth_step)
    if sc is None:
        return np.zeros((3, 3))
    _, g, _, w = sc
    return (g.T @ g) * w


def sector(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray, valid: np.ndarray,
           margin: float = np.radians(3.0)) -> np.ndarray:
    """Indices of the beams (valid or no-return) that can see the pallet near X_LP (the
    compiled kernel when available, same arithmetic)."""
    if kernels.ENABLED:
        return kernels.sector(_f64(segments_P), X_LP.x, X_LP.y, X_LP.yaw, _f64(angles), valid,
                              margin)
    corners = segments_in_L(segments_P, X_LP).reshape(-1, 2)
    a = np.arctan2(corners[:, 1], corners[:, 0])
    mid = np.arctan2(np.sin(a).mean(), np.cos(a).mean())
    rel = wrap_angle(a - mid)
    lo, hi = mid + rel.min() - margin, mid + rel.max() + margin
    rel_beams = wrap_angle(angles - mid)
    sel = (rel_beams >= lo - mid) & (rel_beams <= hi - mid) & valid
    return np.flatnonzero(sel)


def point_segment_distance(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance (m) from each point (n, 2) to the nearest of the segments (m, 2, 2): the
    compiled kernel when available, else ``point_segment_distance_numpy``."""
    if kernels.ENABLED and len(segs):
        return kernels.point_segment_distance(p, segs)
    return point_segment_distance_numpy(p, segs)


def point_segment_distance_numpy(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance (m) from each point (n, 2) to the nearest of the segments (m, 2, 2)."""
    a = segs[:, 0]
    e = segs[:, 1] - a
    ee = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
    ap = p[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("nmj,mj->nm", ap, e) / ee, 0.0, 1.0)
    d = ap - t[..., None] * e[None]
    return np.sqrt(np.min(np.einsum("nmj,nmj->nm", d, d), axis=1))
