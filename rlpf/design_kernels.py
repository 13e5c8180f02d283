"""Compiled joint pose-design polish of a family candidate (numba): ``rlpf.design.polish``.

The same residuals, Jacobians, prior, steps and roundings as the numpy reference
(``rlpf.design.polish_reference``), written as loops over the beams, corners and design
parameters on the family's affine block outlines (``DesignSpace._affine``), so that one
Gauss-Newton step costs tens of microseconds instead of the ~0.8 ms of numpy calls. The
products and least-squares solve are not the same machine code as numpy's (BLAS, LAPACK), so
the two agree to rounding (~1e-15), not bit for bit: tests compare them, ``bench perception``
runs the finder with both. Enabled with the other kernels (``rlpf.kernels.ENABLED``).
"""

from __future__ import annotations

import numpy as np

from rlpf.kernels import _affine_outline, _jacobian_rows, _jit, _ranges, _sector, _silhouette

FD_STEP = 0.002  # m, central-difference step of the design parameters (rlpf.design.FD_STEP)
SECTOR_MARGIN = np.radians(3.0)  # rad, rlpf.geometry.sector's default margin
DEPTH_STEP = 0.05  # m, rlpf.geometry.silhouette_corners' default depth step


@_jit
def _silhouette_target(segs, x, y, yaw, angles, r_data, scale, dtheta, px, py):
    """``rlpf.design._silhouette_targets`` of one corner at (px, py) in L: the bearing (rad)
    between the last beam on the block and the first behind it, NaN if none within 2 beams."""
    n = angles.shape[0]
    ph, rc = np.arctan2(py, px), np.hypot(px, py)
    i0 = min(max(np.searchsorted(angles, ph), 3), n - 4)
    a = angles[i0 - 3:i0 + 4]
    rh, hit = np.empty(7), np.empty(7, dtype=np.int64)
    _ranges(segs, x, y, yaw, a, rh, hit)
    on, behind = np.empty(7, dtype=np.bool_), np.empty(7, dtype=np.bool_)
    before, after = 0, 0
    for q in range(7):
        rd = r_data[i0 - 3 + q]
        on[q] = abs(rd - rh[q]) < scale
        behind[q] = not (rd < rc + 0.05)
        at_corner = abs(rh[q] - rc) < 0.1
        side = np.sign(ph - a[q])
        if at_corner and side > 0:
            before += 1
        elif at_corner and side < 0:
            after += 1
    blk_before = before >= after
    best, found = 0.0, False
    for j in range(6):
        a_on, b_on = (j, j + 1) if blk_before else (j + 1, j)
        if on[a_on] and behind[b_on]:
            mid = 0.5 * (a[j] + a[j + 1])
            if not found or abs(mid - ph) < abs(best - ph):
                best, found = mid, True
    if found and abs(best - ph) <= 2 * dtheta:
        return best
    return np.nan


@_jit
def _fd_pair(p0, b, A, cur, k, lo_k, hi_k, flat_lo, flat_hi):
    """The central-difference designs of parameter k (FD_STEP each way, clipped to
    [lo_k, hi_k]): their outlines into flat_lo, flat_hi; returns (lo, hi) values."""
    lo, hi = max(cur[k] - FD_STEP, lo_k), min(cur[k] + FD_STEP, hi_k)
    p = cur.copy()
    p[k] = lo
    _affine_outline(p0, b, A, p, flat_lo)
    p[k] = hi
    _affine_outline(p0, b, A, p, flat_hi)
    return lo, hi


@_jit
def _range_rows(p0, b, A, shape, cur, keys, lo, hi, segs, x, y, yaw, a, r, scale):
    """``rlpf.design._joint_jacobian``: residuals e (n_ok,), pose Jacobian (n_ok, 3) and
    design Jacobian (n_ok, len(keys)) of the beams a (ranges r) on block faces within
    ``scale`` whose hit segment the design differences keep, their indices into a and the
    segments they hit."""
    n, nk = a.shape[0], keys.shape[0]
    rh, hit = np.empty(n), np.empty(n, dtype=np.int64)
    _ranges(segs, x, y, yaw, a, rh, hit)
    ok = np.empty(n, dtype=np.bool_)
    for i in range(n):
        ok[i] = np.isfinite(rh[i]) and np.isfinite(r[i]) and abs(r[i] - rh[i]) < scale
    sel = np.flatnonzero(ok)  # the differences are cast on these beams only
    a_s, nc = a[sel], sel.shape[0]
    cols = np.zeros((nc, nk))
    f_lo, f_hi = np.empty(b.shape[0]), np.empty(b.shape[0])
    r_lo, h_lo = np.empty(nc), np.empty(nc, dtype=np.int64)
    r_hi, h_hi = np.empty(nc), np.empty(nc, dtype=np.int64)
    keep = np.ones(nc, dtype=np.bool_)
    for c in range(nk):
        k = keys[c]
        v_lo, v_hi = _fd_pair(p0, b, A, cur, k, lo[k], hi[k], f_lo, f_hi)
        _ranges(f_lo.reshape(shape), x, y, yaw, a_s, r_lo, h_lo)
        _ranges(f_hi.reshape(shape), x, y, yaw, a_s, r_hi, h_hi)
        for q in range(nc):
            same = h_lo[q] == hit[sel[q]] and h_hi[q] == hit[sel[q]]
            keep[q] = keep[q] and same
            if same:
                cols[q, c] = (r_hi[q] - r_lo[q]) / (v_hi - v_lo)
    sel, cols = sel[keep], cols[keep]
    J_p = np.empty((sel.shape[0], 3))
    _jacobian_rows(segs, x, y, yaw, a[sel], hit[sel], J_p)
    e = np.empty(sel.shape[0])
    for q in range(sel.shape[0]):
        e[q] = r[sel[q]] - rh[sel[q]]
    return e, J_p, cols, sel, hit[sel]


@_jit
def _corner_rows(p0, b, A, shape, cur, keys, lo, hi, segs, x, y, yaw, angles, r_data,
                 scale, dtheta):
    """The silhouette corners the scan places (``rlpf.design.polish``): bearing residuals
    (n,), their pose gradients (n, 3) and design Jacobian (n, len(keys)), and the bearing
    weight 12 / dtheta^2."""
    m, nk = segs.shape[0], keys.shape[0]
    sil, g, d_dp = np.empty(m, dtype=np.int64), np.empty((m, 3)), np.empty((m, 2))
    ns = _silhouette(segs, x, y, yaw, dtheta, DEPTH_STEP, sil, g, d_dp)
    c, s = np.cos(yaw), np.sin(yaw)
    keep = np.zeros(ns, dtype=np.bool_)
    e_s = np.empty(ns)
    for i in range(ns):
        qx, qy = segs[sil[i], 0, 0], segs[sil[i], 0, 1]
        px, py = qx * c + qy * (-s) + x, qx * s + qy * c + y
        t = _silhouette_target(segs, x, y, yaw, angles, r_data, scale, dtheta, px, py)
        if np.isfinite(t):
            d = t - np.arctan2(py, px)
            keep[i], e_s[i] = True, np.arctan2(np.sin(d), np.cos(d))
    idx = np.flatnonzero(keep)
    G = np.empty((idx.shape[0], 3 + nk))
    for q in range(idx.shape[0]):
        G[q, :3] = g[idx[q]]
    G[:, 3:] = _corner_design_cols(p0, b, A, shape, cur, keys, lo, hi, yaw, sil[idx],
                                   d_dp[idx])
    return e_s[idx], G, (12.0 / dtheta ** 2 if dtheta > 0 else 0.0)


@_jit
def _corner_design_cols(p0, b, A, shape, cur, keys, lo, hi, yaw, sil, d_dp):
    """``rlpf.design._corner_design_jacobian``: d bearing / d design parameter (n, len(keys))
    of the corners sil (bearing gradients d_dp on their position in L) by central
    differences."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty((sil.shape[0], keys.shape[0]))
    f_lo, f_hi = np.empty(b.shape[0]), np.empty(b.shape[0])
    for col in range(keys.shape[0]):
        k = keys[col]
        v_lo, v_hi = _fd_pair(p0, b, A, cur, k, lo[k], hi[k], f_lo, f_hi)
        s_lo, s_hi = f_lo.reshape(shape), f_hi.reshape(shape)
        for q in range(sil.shape[0]):
            j = sil[q]
            dx = s_hi[j, 0, 0] - s_lo[j, 0, 0]
            dy = s_hi[j, 0, 1] - s_lo[j, 0, 1]
            out[q, col] = (d_dp[q, 0] * (dx * c - dy * s)
                           + d_dp[q, 1] * (dx * s + dy * c)) / (v_hi - v_lo)
    return out


@_jit
def _normal_equations(p0, b, A, shape, cur, keys, lo, hi, prior, pose, angles, r_all,
                      usable, scale, w, dtheta):
    """One step's information H and gradient g on (pose, design[keys]) of ``polish``; ok is
    False where fewer than 3 beams remain (the polish stops)."""
    nk = keys.shape[0]
    flat = np.empty(b.shape[0])
    _affine_outline(p0, b, A, cur, flat)
    segs = flat.reshape(shape)
    x, y, yaw = pose[0], pose[1], pose[2]
    idx = _sector(segs, x, y, yaw, angles, usable, SECTOR_MARGIN)
    e, J_p, J_d, _, _ = _range_rows(p0, b, A, shape, cur, keys, lo, hi, segs, x, y, yaw,
                                    angles[idx], r_all[idx], scale)
    H, g = np.zeros((3 + nk, 3 + nk)), np.zeros(3 + nk)
    if nk == 0 or e.shape[0] < 3:
        return H, g, False
    J = np.hstack((J_p, J_d))
    H += (J.T @ J) * w
    g += (J.T @ e) * w
    e_s, G, w_b = _corner_rows(p0, b, A, shape, cur, keys, lo, hi, segs, x, y, yaw, angles,
                               r_all, scale, dtheta)
    if e_s.shape[0] > 0:
        H += (G.T @ G) * w_b
        g += (G.T @ e_s) * w_b
    for c in range(nk):
        H[3 + c, 3 + c] += prior[c]
    return H, g, True


@_jit
def _polish(p0, b, A, shape, cur, keys, lo, hi, prior, pose, angles, r_all, usable, scale,
            w, dtheta, iterations):
    """``rlpf.design.polish``'s Gauss-Newton steps: cur (design) and pose updated in place,
    the design rounded to 0.1 mm and clipped to [lo, hi] after every step."""
    for _ in range(iterations):
        H, g, ok = _normal_equations(p0, b, A, shape, cur, keys, lo, hi, prior, pose, angles,
                                     r_all, usable, scale, w, dtheta)
        if not ok or not (np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
            break
        dx = np.linalg.lstsq(H, g, 1e-12)[0]
        pose[0], pose[1], pose[2] = pose[0] + dx[0], pose[1] + dx[1], pose[2] + dx[2]
        for c in range(keys.shape[0]):
            k = keys[c]
            cur[k] = round(min(max(cur[k] + dx[3 + c], lo[k]), hi[k]), 4)
        if abs(dx[0]) < 1e-4 and abs(dx[1]) < 1e-4 and abs(dx[2]) < 1e-4:
            break


def polish(aff: tuple, cur: np.ndarray, keys: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           pose: np.ndarray, angles: np.ndarray, ranges: np.ndarray, range_sigma: float,
           scale: float, dtheta: float, iterations: int) -> None:
    """Compiled ``rlpf.design.polish`` on the affine outlines ``aff`` = (p0, b, A): the
    searched parameters ``cur`` (m, all of them, in SEARCHED order) and ``pose`` (x, y, yaw of
    X_LP) are updated in place; ``keys``: indices of the parameters with a range, ``lo``,
    ``hi``: the family's ranges (m); ``ranges``, ``angles``: the whole scan (NaN: ignored)."""
    usable = ~np.isnan(ranges)
    r_all = np.where(usable, ranges, np.inf)
    prior = np.array([12.0 / (hi[k] - lo[k]) ** 2 for k in keys])
    _polish(*_design_args(aff, cur, keys, lo, hi), prior, pose, angles, r_all, usable,
            float(scale), 1.0 / max(range_sigma, 1e-4) ** 2, float(dtheta), int(iterations))


def _design_args(aff: tuple, cur: np.ndarray, keys: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray) -> tuple:
    p0, b, A = aff
    return p0, b.ravel(), A, b.shape, cur, keys, lo, hi


def joint_rows(aff: tuple, cur: np.ndarray, keys: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               X: np.ndarray, a: np.ndarray, r: np.ndarray, scale: float) -> tuple:
    """Compiled ``rlpf.design._joint_jacobian`` (arguments as ``polish``; X: x, y, yaw of
    X_LP; a, r: the beams and their ranges, inf for none): (e, J_p, J_d, hit, a_ok)."""
    flat = np.empty(aff[1].size)
    _affine_outline(aff[0], aff[1].ravel(), aff[2], cur, flat)
    e, J_p, J_d, sel, hit = _range_rows(*_design_args(aff, cur, keys, lo, hi),
                                        flat.reshape(aff[1].shape), float(X[0]), float(X[1]),
                                        float(X[2]), a, r, float(scale))
    return e, J_p, J_d, hit, a[sel]


def corner_design_jacobian(aff: tuple, cur: np.ndarray, keys: np.ndarray, lo: np.ndarray,
                           hi: np.ndarray, yaw: float, sil: np.ndarray, d_dp: np.ndarray
                           ) -> np.ndarray:
    """Compiled ``rlpf.design._corner_design_jacobian`` (n corners, len(keys))."""
    return _corner_design_cols(*_design_args(aff, cur, keys, lo, hi), float(yaw),
                               np.ascontiguousarray(sil, dtype=np.int64),
                               np.ascontiguousarray(d_dp, dtype=np.float64))
