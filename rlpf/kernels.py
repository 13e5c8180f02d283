"""Compiled inner loops of the fit (numba): beam ranges against block outlines, robust costs.

The same arithmetic as the numpy reference implementations in ``rlpf.geometry``
(``predicted_ranges_numpy``, ``predicted_ranges_batch_numpy``), written as loops so that one
cast of ~40 beams against ~20 segments costs about a microsecond instead of the ~50 us of numpy
call overhead (issue #11: the fit's cost was call overhead, not arithmetic). The numpy versions
stay as the peer: tests check both give the same ranges and hits, and ``bench perception``
prints the ratio. Compiled once per machine (``cache=True`` keeps the machine code beside the
module); ``RLPF_NO_JIT=1`` selects the numpy path everywhere.

Geometry (both implementations): the laser origin and beam directions are moved into the pallet
frame P; a block outline is a counter-clockwise rectangle, so an edge whose outward normal
(e_y, -e_x) faces away from the laser cannot be the first hit (back-face culling); a beam hits
edge a + u e (0 <= u <= 1) at range t > 1 nm; |denominator| < 1e-12 is parallel.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np

from models.jit import AVAILABLE, jit

PARALLEL_EPS = 1e-12  # |d x e| below which a beam is parallel to an edge
MIN_RANGE = 1e-9  # m, a hit must be farther than this
ENABLED = AVAILABLE  # (the reference path switches it off: see below)
_jit = jit


@_jit
def _ranges(segs, x, y, yaw, angles, r_out, hit_out):
    """Ranges (m, inf for none) and hit segment (-1) of beams at ``angles`` (rad, in L) from
    the laser against ``segs`` (m, 2, 2) in P at pose (x, y, yaw) = X_LP."""
    c, s = np.cos(yaw), np.sin(yaw)
    ox = -(c * x + s * y)
    oy = s * x - c * y
    front, lo, hi = (np.empty(segs.shape[0], dtype=np.int64), np.empty(segs.shape[0]),
                     np.empty(segs.shape[0]))
    nf, mx, my, cull = _cast_setup(segs, ox, oy, np.ones(segs.shape[0], dtype=np.bool_), front,
                                   lo, hi)
    for i in range(angles.shape[0]):
        th = angles[i] - yaw
        r_out[i], hit_out[i] = _first_hit_culled(segs, ox, oy, np.cos(th), np.sin(th), front,
                                                 lo, hi, nf, mx, my, cull)


CULL_DOT = 0.2  # cos of the largest bearing (~78 deg) off the pallet's mid direction culled
CULL_MARGIN = 1e-7  # widening of each edge's interval (tan of the bearing, >= rad)


@_jit
def _cast_setup(segs, ox, oy, include, front, lo, hi):
    """Per pose: the edges (of those ``include`` marks) that face the laser at (ox, oy) in P
    (the back-face test, which does not depend on the beam), in order, into front[:nf], and
    the interval of bearings each spans (``_cast_intervals``) about the mid direction
    (mx, my) of the edges' starts. Returns (nf, mx, my, cull)."""
    mx, my, ok = _mid_direction(segs, ox, oy)
    nf, cull = _cast_intervals(segs, ox, oy, include, mx, my, front, lo, hi)
    return nf, mx, my, cull and ok


@_jit
def _mid_direction(segs, ox, oy):
    """Unit direction (mx, my) from (ox, oy) to the mean of the edges' starts, and whether
    there is one (not at the laser)."""
    sx, sy = 0.0, 0.0
    for j in range(segs.shape[0]):
        sx += segs[j, 0, 0] - ox
        sy += segs[j, 0, 1] - oy
    norm = np.hypot(sx, sy)
    if norm > 1e-9:
        return sx / norm, sy / norm, True
    return 1.0, 0.0, False


@_jit
def _cast_intervals(segs, ox, oy, include, mx, my, front, lo, hi):
    """The edges marked ``include`` that face the laser at (ox, oy) in P, in order, into
    front[:nf], and the interval of bearings each spans, as tan of the bearing off the unit
    (mx, my) (monotone within +-90 deg), widened by CULL_MARGIN, into lo, hi. A beam outside
    an edge's interval cannot hit it. cull is False (no interval is used) when an edge end
    lies more than ~78 deg off (mx, my) or at the laser. Returns (nf, cull)."""
    nf, cull = 0, True
    for j in range(segs.shape[0]):
        if not include[j]:
            continue
        ax0, ay0 = segs[j, 0, 0], segs[j, 0, 1]
        ex, ey = segs[j, 1, 0] - ax0, segs[j, 1, 1] - ay0
        ax, ay = ax0 - ox, ay0 - oy
        if not (ey * ax - ex * ay < 0.0):  # back face
            continue
        bx, by = segs[j, 1, 0] - ox, segs[j, 1, 1] - oy
        da, db = mx * ax + my * ay, mx * bx + my * by
        if not (da > 1e-9 and db > 1e-9 and da * da > CULL_DOT ** 2 * (ax * ax + ay * ay)
                and db * db > CULL_DOT ** 2 * (bx * bx + by * by)):
            cull = False
        else:
            qa, qb = (mx * ay - my * ax) / da, (mx * by - my * bx) / db
            lo[nf], hi[nf] = min(qa, qb) - CULL_MARGIN, max(qa, qb) + CULL_MARGIN
        front[nf] = j
        nf += 1
    return nf, cull


@_jit
def _beam_tan(mx, my, dx, dy):
    """(tan of the bearing of the unit beam (dx, dy) off (mx, my), whether it is within
    ~78 deg so that the edge intervals apply)."""
    dd = mx * dx + my * dy
    if dd > CULL_DOT:
        return (mx * dy - my * dx) / dd, True
    return 0.0, False


@_jit
def _first_hit_culled(segs, ox, oy, dx, dy, front, lo, hi, nf, mx, my, cull):
    """Range (m, inf for none) and segment (-1) of the first hit of the beam from (ox, oy)
    along the unit (dx, dy), both in P: ``_first_hit_tan`` with the beam's bearing."""
    q, use = _beam_tan(mx, my, dx, dy)
    return _first_hit_tan(segs, ox, oy, dx, dy, q, cull and use, front, lo, hi, nf)


@_jit
def _first_hit_tan(segs, ox, oy, dx, dy, q, use, front, lo, hi, nf):
    """The first hit (range, segment) of the beam: the edges front[:nf] in order, skipping
    (when ``use``) those whose interval [lo, hi] the beam's bearing q lies outside (it cannot
    hit them), so the same answer as testing every edge."""
    best, bj = np.inf, -1
    for f in range(nf):
        if use and not (q >= lo[f] and q <= hi[f]):
            continue
        j = front[f]
        ax0, ay0 = segs[j, 0, 0], segs[j, 0, 1]
        ex, ey = segs[j, 1, 0] - ax0, segs[j, 1, 1] - ay0
        ax, ay = ax0 - ox, ay0 - oy
        den = dx * ey - dy * ex
        if abs(den) < PARALLEL_EPS:
            continue
        t = (ax * ey - ay * ex) / den
        u = (ax * dy - ay * dx) / den
        if u >= 0.0 and u <= 1.0 and t > MIN_RANGE and t < best:
            best, bj = t, j
    return best, bj


@_jit
def _ranges_batch(segs, x, y, yaw, angles, out):
    """``_ranges`` of D designs (segs (D, m, 2, 2)) at one pose: ranges into out (D, n)."""
    hit = np.empty(angles.shape[0], dtype=np.int64)
    for d in range(segs.shape[0]):
        _ranges(segs[d], x, y, yaw, angles, out[d], hit)


@_jit
def _robust(ranges, rh, s):
    """Mean over beams of 1 - exp(-e^2 / 2 s^2) with e = min(|r - rh|, 10 s); 1 where the model
    predicts no hit; a measured inf against a finite prediction counts as e = 10 s."""
    acc = 0.0
    n = ranges.shape[0]
    for i in range(n):
        acc += _term(ranges[i], rh[i], s)
    return acc / n if n else np.nan


@_jit
def _term(meas, rh, s):
    """One beam's robust cost: 1 - exp(-e^2 / 2 s^2), e = min(|meas - rh|, 10 s); 1 where the
    model predicts no hit (rh inf)."""
    if not np.isfinite(rh):
        return 1.0
    e = abs(meas - rh)
    if not (e < 10.0 * s):  # also inf and NaN
        e = 10.0 * s
    return 1.0 - np.exp(-0.5 * (e / s) ** 2)


@_jit
def _costs_grid(segs, poses, angles, ranges, s, out):
    """Robust cost of D designs (D, m, 2, 2) at K poses (K, 3): into out (D, K)."""
    n = angles.shape[0]
    rh = np.empty(n)
    hit = np.empty(n, dtype=np.int64)
    for d in range(segs.shape[0]):
        for k in range(poses.shape[0]):
            _ranges(segs[d], poses[k, 0], poses[k, 1], poses[k, 2], angles, rh, hit)
            out[d, k] = _robust(ranges, rh, s)


@_jit
def _bounded_cost(segs, ox, oy, cb, sb, tq, tuse, mx, my, include, rest, meas, s, bound):
    """``_robust`` of the cast from the laser at (ox, oy) in P, the same sum in the same order,
    or inf as soon as the running mean reaches ``bound`` (the terms are >= 0, so it cannot end
    below). cb, sb: the beam directions in P (cos, sin of angle - yaw), tq, tuse their
    ``_beam_tan`` about (mx, my); the edges cast are those ``include`` marks, and a beam's
    range is the nearer of their hit and ``rest`` (ranges, inf for none, and terms (n, 2) of
    the other edges: one design's cast split in two)."""
    n = cb.shape[0]
    if n == 0:
        return np.nan
    front, lo, hi = (np.empty(segs.shape[0], dtype=np.int64), np.empty(segs.shape[0]),
                     np.empty(segs.shape[0]))
    nf, cull = _cast_intervals(segs, ox, oy, include, mx, my, front, lo, hi)
    acc = 0.0
    for i in range(n):
        rh, _ = _first_hit_tan(segs, ox, oy, cb[i], sb[i], tq[i], cull and tuse[i], front, lo,
                               hi, nf)
        acc += _term(meas[i], rh, s) if rh < rest[i, 0] else rest[i, 1]
        if acc / n >= bound:
            return np.inf
    return acc / n


@_jit
def _cast_rest(segs, ox, oy, cb, sb, tq, tuse, mx, my, include, meas, s, out):
    """Ranges (m, inf for none) of the beams (directions cb, sb in P, ``_beam_tan`` tq, tuse
    about (mx, my)) against the edges ``include`` marks, from the laser at (ox, oy) in P, and
    their terms (``_term``): into out (n, 2)."""
    front, lo, hi = (np.empty(segs.shape[0], dtype=np.int64), np.empty(segs.shape[0]),
                     np.empty(segs.shape[0]))
    nf, cull = _cast_intervals(segs, ox, oy, include, mx, my, front, lo, hi)
    for i in range(cb.shape[0]):
        out[i, 0], _ = _first_hit_tan(segs, ox, oy, cb[i], sb[i], tq[i], cull and tuse[i],
                                      front, lo, hi, nf)
        out[i, 1] = _term(meas[i], out[i, 0], s)


@_jit
def _affine_outline(p0, b, A, p, out):
    """Block outlines of the design p (searched parameters) by the affine map:
    out = b + sum_j (p_j - p0_j) A[:, j], summed in the order of j (``DesignSpace``)."""
    for i in range(b.shape[0]):
        v = b[i]
        for j in range(p.shape[0]):
            v = v + (p[j] - p0[j]) * A[i, j]
        out[i] = v


@_jit
def _design_pass(p0, b, A, shape, moves, cur, trials, with_cur, sweeps, pose, shifts, angles,
                 meas, s, best):
    """``sweeps`` passes of ``rlpf.design.DesignSpace.estimate``'s coordinate search over the
    searched parameters k in order, until one changes nothing: the trial designs (cur if
    ``with_cur``, then cur with p_k = trials[k, t] for each entry that is neither NaN nor
    cur[k]) at the pose shifted along the face by each of ``shifts`` (m, rad); the first of
    the lowest costs is taken if it is below best - 1e-9. A parameter whose last look changed
    nothing is skipped while nothing else has changed since (the same look again). The edges
    parameter k does not move (moves[k, j] False) are cast once per shift. ``cur`` (design)
    and ``pose`` (x, y, yaw) are updated in place; returns (best, changed)."""
    K, n = shifts.shape[0], angles.shape[0]
    poses, cb, sb = np.empty((K, 3)), np.empty((K, n)), np.empty((K, n))
    version, looked = 0, np.full(cur.shape[0], -1)
    changed = False
    for _ in range(sweeps):
        changed = False
        for k in range(cur.shape[0]):
            if looked[k] == version:
                continue
            _shifted_poses(pose, shifts, angles, poses, cb, sb)
            low, arg_v, arg_q = _look(p0, b, A, shape, moves[k], cur, k, trials[k], with_cur,
                                      poses, cb, sb, meas, s, best - 1e-9)
            if arg_q >= 0:
                cur[k] = arg_v
                pose[:] = poses[arg_q]
                best, changed, version = low, True, version + 1
            else:
                looked[k] = version
        if not changed:
            break
    return best, changed


@_jit
def _look(p0, b, A, shape, moves, cur, k, values, with_cur, poses, cb, sb, meas, s, thr):
    """One parameter's trials of ``_design_pass`` at every shifted pose: (lowest cost, its
    value of p_k, its shift) if that cost is below thr, else (inf, NaN, -1)."""
    K, n = poses.shape[0], cb.shape[1]
    flat = np.empty(b.shape[0])
    segs = flat.reshape(shape)
    _affine_outline(p0, b, A, cur, flat)
    ox, oy, mid = np.empty(K), np.empty(K), np.empty((K, 2))
    rest, tq, tuse = np.empty((K, n, 2)), np.empty((K, n)), np.empty((K, n), dtype=np.bool_)
    for q in range(K):
        c, sn = np.cos(poses[q, 2]), np.sin(poses[q, 2])
        ox[q], oy[q] = -(c * poses[q, 0] + sn * poses[q, 1]), sn * poses[q, 0] - c * poses[q, 1]
        mid[q, 0], mid[q, 1], ok = _mid_direction(segs, ox[q], oy[q])
        for i in range(n):
            tq[q, i], tuse[q, i] = _beam_tan(mid[q, 0], mid[q, 1], cb[q, i], sb[q, i])
            tuse[q, i] = tuse[q, i] and ok
        _cast_rest(segs, ox[q], oy[q], cb[q], sb[q], tq[q], tuse[q], mid[q, 0], mid[q, 1],
                   ~moves, meas, s, rest[q])
    p = cur.copy()
    low, arg_v, arg_q = np.inf, np.nan, -1
    for t in range(-1, values.shape[0]):
        v = cur[k] if t < 0 else values[t]
        if (t < 0 and not with_cur) or np.isnan(v) or (t >= 0 and v == cur[k]):
            continue
        p[k] = v
        _affine_outline(p0, b, A, p, flat)
        for q in range(K):
            f = _bounded_cost(segs, ox[q], oy[q], cb[q], sb[q], tq[q], tuse[q], mid[q, 0],
                              mid[q, 1], moves, rest[q], meas, s, min(low, thr))
            if f < low:
                low, arg_v, arg_q = f, v, q
    if low < thr:
        return low, arg_v, arg_q
    return np.inf, np.nan, -1


@_jit
def _shifted_poses(pose, shifts, angles, poses, cb, sb):
    """X @ Pose2(0, dy, dyaw) for each shift (as models.frames.Pose2 computes it) into poses,
    and the beam directions in P at each (cos, sin of angle - yaw; computed once per yaw)."""
    c, sn = np.cos(pose[2]), np.sin(pose[2])
    for q in range(shifts.shape[0]):
        poses[q, 0] = -sn * shifts[q, 0] + pose[0]
        poses[q, 1] = c * shifts[q, 0] + pose[1]
        poses[q, 2] = _wrap(pose[2] + shifts[q, 1])
        if q > 0 and poses[q, 2] == poses[q - 1, 2]:
            cb[q], sb[q] = cb[q - 1], sb[q - 1]
            continue
        for i in range(angles.shape[0]):
            th = angles[i] - poses[q, 2]
            cb[q, i], sb[q, i] = np.cos(th), np.sin(th)


@_jit
def _wrap(a):
    """``models.frames.wrap_angle`` of one angle: [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@_jit
def _sector(segs, x, y, yaw, angles, valid, margin):
    """``rlpf.geometry.sector``: indices of the beams (``valid``) that can see the block
    outlines ``segs`` (in P) at pose (x, y, yaw), ``margin`` rad either side."""
    c, s = np.cos(yaw), np.sin(yaw)
    m = segs.shape[0]
    a = np.empty(2 * m)
    for j in range(m):
        for k in range(2):
            px, py = segs[j, k, 0], segs[j, k, 1]
            a[2 * j + k] = np.arctan2(px * s + py * c + y, px * c + py * (-s) + x)
    mid = np.arctan2(np.sin(a).mean(), np.cos(a).mean())
    lo, hi = np.inf, -np.inf
    for i in range(a.shape[0]):
        rel = _wrap(a[i] - mid)
        lo, hi = min(lo, rel), max(hi, rel)
    lo, hi = mid + lo - margin - mid, mid + hi + margin - mid
    out = np.empty(angles.shape[0], dtype=np.int64)
    n = 0
    for i in range(angles.shape[0]):
        rb = _wrap(angles[i] - mid)
        if rb >= lo and rb <= hi and valid[i]:
            out[n] = i
            n += 1
    return out[:n]


@_jit
def _compass(segs, x0, angles, meas, s, h0, max_evals, xatol, fatol):
    """``rlpf.fit.direct_search``'s compass search (same steps, order and tests): the pose and
    the cost evaluations used. A trial's cost is abandoned once it cannot be the first lowest
    below the acceptance threshold (``_pose_cost``); the beam directions are computed once
    per trial yaw."""
    n = angles.shape[0]
    rh = np.empty(n)
    hit = np.empty(n, dtype=np.int64)
    x, h = x0.copy(), h0.copy()
    _ranges(segs, x[0], x[1], x[2], angles, rh, hit)
    f, evals = _robust(meas, rh, s), 1
    p, best_p = np.empty(3), np.empty(3)
    cb, sb = np.empty((3, n)), np.empty((3, n))  # at yaw, yaw + h, yaw - h
    while evals + 6 <= max_evals and h.max() > xatol:
        for u, dyaw in ((0, 0.0), (1, h[2]), (2, -h[2])):
            for i in range(n):
                th = angles[i] - (x[2] + dyaw if u else x[2])
                cb[u, i], sb[u, i] = np.cos(th), np.sin(th)
        thr = f - fatol * 1e-3
        best = np.inf
        first = True
        for j in range(6):
            p[:] = x
            k = j % 3
            p[k] = x[k] + (1.0 if j < 3 else -1.0) * h[k]
            u = 0 if k < 2 else (1 if j < 3 else 2)
            cj = _pose_cost(segs, p[0], p[1], p[2], cb[u], sb[u], meas, s, min(best, thr))
            if first or cj < best:  # np.argmin: the first of equals
                best, best_p[:], first = cj, p, False
        evals += 6
        if best < thr:
            x[:], f = best_p, best
        else:
            h = h / 2
    return x, evals


@_jit
def _pose_cost(segs, x, y, yaw, cb, sb, meas, s, bound):
    """``_robust`` of ``_ranges`` at pose (x, y, yaw), the beam directions in P given (cb, sb:
    cos, sin of angle - yaw), the same sum in the same order, or inf once the running mean
    reaches ``bound`` (it cannot end below)."""
    c, sn = np.cos(yaw), np.sin(yaw)
    ox, oy = -(c * x + sn * y), sn * x - c * y
    n, m = cb.shape[0], segs.shape[0]
    front, lo, hi = np.empty(m, dtype=np.int64), np.empty(m), np.empty(m)
    mx, my, ok = _mid_direction(segs, ox, oy)
    nf, cull = _cast_intervals(segs, ox, oy, np.ones(m, dtype=np.bool_), mx, my, front, lo, hi)
    acc = 0.0
    for i in range(n):
        q, use = _beam_tan(mx, my, cb[i], sb[i])
        rh, _ = _first_hit_tan(segs, ox, oy, cb[i], sb[i], q, cull and ok and use, front, lo,
                               hi, nf)
        acc += _term(meas[i], rh, s)
        if acc / n >= bound:
            return np.inf
    return acc / n if n else np.nan


@_jit
def _jacobian_rows(segs, x, y, yaw, angles, hit, J):
    """``rlpf.geometry.range_jacobian`` into J (n, 3): d r_hat / d (x, y, yaw)."""
    c, s = np.cos(yaw), np.sin(yaw)
    for i in range(hit.shape[0]):
        j = hit[i]
        ex, ey = segs[j, 1, 0] - segs[j, 0, 0], segs[j, 1, 1] - segs[j, 0, 1]
        norm = np.sqrt(ex * ex + ey * ey)
        npx, npy = ey / norm, -ex / norm
        cp = npx * segs[j, 0, 0] + npy * segs[j, 0, 1]
        nx, ny = npx * c + npy * (-s), npx * s + npy * c
        dnx, dny = -ny, nx
        cl = cp + (nx * x + ny * y)
        dx, dy = np.cos(angles[i]), np.sin(angles[i])
        nd = nx * dx + ny * dy
        dnd = dnx * dx + dny * dy
        dc = dnx * x + dny * y
        J[i, 0] = nx / nd
        J[i, 1] = ny / nd
        J[i, 2] = (dc * nd - cl * dnd) / nd ** 2


@_jit
def _gauss_newton(segs, a, r, x0, final_scale, dtheta, iterations):
    """``rlpf.fit.refine``'s Gauss-Newton stage: (pose, inlier beams, J^T J of the last step's
    inliers, whether there was one, steps taken)."""
    n = a.shape[0]
    x = x0.copy()
    rh, hit = np.empty(n), np.empty(n, dtype=np.int64)
    rl, hl = np.empty(n), np.empty(n, dtype=np.int64)
    ok = np.zeros(n, dtype=np.bool_)
    JtJ = np.zeros((3, 3))
    have_j, n_in, steps = False, 0, 0
    for it in range(iterations):
        _ranges(segs, x[0], x[1], x[2], a, rh, hit)
        e = r - rh
        if it < 2:  # choose the inlier beams: finite, near, footprint core on one segment
            for i in range(n):
                ok[i] = np.isfinite(rh[i]) and np.isfinite(r[i]) and abs(e[i]) < final_scale
            _ranges(segs, x[0], x[1], x[2], a - 0.25 * dtheta, rl, hl)
            for i in range(n):
                ok[i] = ok[i] and hl[i] == hit[i]
            _ranges(segs, x[0], x[1], x[2], a + 0.25 * dtheta, rl, hl)
            for i in range(n):
                ok[i] = ok[i] and hl[i] == hit[i]
        else:
            for i in range(n):
                ok[i] = ok[i] and np.isfinite(rh[i])
        n_in = int(ok.sum())
        if n_in < 4:
            break
        sel = np.flatnonzero(ok)
        J = np.empty((n_in, 3))
        _jacobian_rows(segs, x[0], x[1], x[2], a[sel], hit[sel], J)
        es = e[sel]
        sw = np.sqrt(1.0 / (1.0 + (es / final_scale) ** 2)) if it < 2 else np.ones(n_in)
        A = np.ascontiguousarray(J * sw.reshape(-1, 1))
        dx = np.linalg.lstsq(A, sw * es, 1e-9)[0]
        x = x + dx
        JtJ, have_j, steps = J.T @ J, True, steps + 1
        if abs(dx[0]) < 1e-5 and abs(dx[1]) < 1e-5 and abs(dx[2]) < 1e-6:
            break
    x[2] = _wrap(x[2])
    return x, n_in, JtJ, have_j, steps


@_jit
def _corner_probes(segs, x, y, yaw):
    """The outline's corners (the segments' first points) at pose (x, y, yaw) in L: their
    positions px, py and the ranges lo, hi of beams 1e-4 rad either side of their bearings
    (where the outline steps in range: a silhouette corner)."""
    c, s = np.cos(yaw), np.sin(yaw)
    m = segs.shape[0]
    px, py, phi = np.empty(m), np.empty(m), np.empty(m)
    for j in range(m):
        qx, qy = segs[j, 0, 0], segs[j, 0, 1]
        px[j], py[j] = qx * c + qy * (-s) + x, qx * s + qy * c + y
        phi[j] = np.arctan2(py[j], px[j])
    lo, hi = np.empty(m), np.empty(m)
    hit = np.empty(m, dtype=np.int64)
    _ranges(segs, x, y, yaw, phi - 1e-4, lo, hit)
    _ranges(segs, x, y, yaw, phi + 1e-4, hi, hit)
    return px, py, lo, hi


@_jit
def _silhouette(segs, x, y, yaw, dtheta, depth_step, sil, g, d_dp):
    """``rlpf.geometry.silhouette_corners``: indices of the silhouette corners into sil, the
    bearing gradients on the pose into g (n, 3) and on the corner's position in L into d_dp
    (n, 2); returns n (0 when dtheta <= 0)."""
    if dtheta <= 0:
        return 0
    m = segs.shape[0]
    px, py, lo, hi = _corner_probes(segs, x, y, yaw)
    n = 0
    for j in range(m):
        rj = np.hypot(px[j], py[j])
        near, far = min(lo[j], hi[j]), max(lo[j], hi[j])
        if not (abs(near - rj) < 1e-3 and far > rj + depth_step):
            continue
        r2 = rj ** 2
        qx, qy = px[j] - x, py[j] - y
        sil[n] = j
        d_dp[n, 0], d_dp[n, 1] = -py[j] / r2, px[j] / r2
        g[n, 0], g[n, 1] = d_dp[n, 0], d_dp[n, 1]
        g[n, 2] = (py[j] * qy + px[j] * qx) / r2
        n += 1
    return n


@_jit
def _silhouette_information(segs, x, y, yaw, dtheta, depth_step):
    """``rlpf.geometry.silhouette_information`` (3x3) with the beam spacing ``dtheta``: the
    bearing gradients of the silhouette corners (:func:`_silhouette`), summed as g g'."""
    info = np.zeros((3, 3))
    if dtheta <= 0:
        return info
    m = segs.shape[0]
    sil, g, d_dp = np.empty(m, dtype=np.int64), np.empty((m, 3)), np.empty((m, 2))
    n = _silhouette(segs, x, y, yaw, dtheta, depth_step, sil, g, d_dp)
    for j in range(n):
        for u in range(3):
            for v in range(3):
                info[u, v] += g[j, u] * g[j, v]
    return info * (12.0 / dtheta ** 2)


SECTOR_MARGIN = np.radians(3.0)  # rad, rlpf.geometry.sector's default margin
SILHOUETTE_DEPTH = 0.05  # m, rlpf.geometry.silhouette_information's default depth step


@_jit
def _refine_fine(segs, x0, angles, r_all, usable, s, max_evals, h0, xatol, fatol, dtheta,
                 iterations):
    """``rlpf.fit._fine``: compass search over the sector of x0, Gauss-Newton over the sector
    of its result, the silhouette information and the cost there."""
    x, evals = x0.copy(), 0
    idx = _sector(segs, x[0], x[1], x[2], angles, usable, SECTOR_MARGIN)
    if idx.shape[0] >= 3:
        x, evals = _compass(segs, x, angles[idx], r_all[idx], s, h0, max_evals, xatol, fatol)
    idx = _sector(segs, x[0], x[1], x[2], angles, usable, SECTOR_MARGIN)
    a, r = angles[idx], r_all[idx]
    x, n_in, JtJ, have_j, steps = _gauss_newton(segs, a, r, x, s, dtheta, iterations)
    info = _silhouette_information(segs, x[0], x[1], x[2], dtheta, SILHOUETTE_DEPTH)
    cost = 1.0
    if a.shape[0] > 0:
        rh, hit = np.empty(a.shape[0]), np.empty(a.shape[0], dtype=np.int64)
        _ranges(segs, x[0], x[1], x[2], a, rh, hit)
        cost = _robust(r, rh, s)
    return x, evals + steps, n_in, JtJ, have_j, info, idx.shape[0], cost


def refine_fine(segs: np.ndarray, x0: np.ndarray, angles: np.ndarray, r_all: np.ndarray,
                usable: np.ndarray, s: float, max_evals: int, h0: np.ndarray, xatol: float,
                fatol: float, dtheta: float, iterations: int):
    """Compiled ``rlpf.fit._fine`` (compass search): (pose, evaluations, inliers, J^T J or
    None, silhouette information, sector beams, cost)."""
    x, n, n_in, JtJ, have_j, info, n_beams, cost = _refine_fine(
        segs, x0, angles, r_all, np.ascontiguousarray(usable, dtype=np.bool_), float(s),
        int(max_evals), h0, float(xatol), float(fatol), float(dtheta), int(iterations))
    return x, int(n), int(n_in), (JtJ if have_j else None), info, int(n_beams), float(cost)


def ranges(segs: np.ndarray, x: float, y: float, yaw: float, angles: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Compiled ``predicted_ranges``: (ranges (n,), hit segment (n,), -1 for none)."""
    n = len(angles)
    r, h = np.empty(n), np.empty(n, dtype=np.int64)
    _ranges(segs, float(x), float(y), float(yaw), angles, r, h)
    return r, h


def ranges_batch(segs: np.ndarray, x: float, y: float, yaw: float, angles: np.ndarray
                 ) -> np.ndarray:
    """Compiled ``predicted_ranges_batch``: ranges (D, n)."""
    out = np.empty((segs.shape[0], len(angles)))
    _ranges_batch(segs, float(x), float(y), float(yaw), angles, out)
    return out


def robust_cost(segs: np.ndarray, x: float, y: float, yaw: float, angles: np.ndarray,
                meas: np.ndarray, s: float) -> float:
    """Compiled ``robust_cost`` of one design at one pose."""
    r, _ = ranges(segs, x, y, yaw, angles)
    return float(_robust(meas, r, float(s)))


def robust_costs_poses(segs: np.ndarray, poses: np.ndarray, angles: np.ndarray,
                       meas: np.ndarray, s: float) -> np.ndarray:
    """Robust cost of one design at K poses (K, 3: x, y, yaw of X_LP), (K,)."""
    return robust_costs_grid(segs[None], poses, angles, meas, s)[0]


def robust_costs_grid(segs: np.ndarray, poses: np.ndarray, angles: np.ndarray,
                      meas: np.ndarray, s: float) -> np.ndarray:
    """Robust cost of D designs (D, m, 2, 2) at K poses (K, 3), (D, K)."""
    out = np.empty((segs.shape[0], len(poses)))
    _costs_grid(segs, np.ascontiguousarray(poses, dtype=float), angles, meas, float(s), out)
    return out


def edges_moved(aff: tuple) -> np.ndarray:
    """(parameters, edges) bool: which block edges each searched parameter moves (a nonzero
    column of the affine map ``aff`` = (p0, b, A) at one of the edge's coordinates)."""
    p0, b, A = aff
    return np.ascontiguousarray((A.reshape(b.shape[0], 4, -1) != 0.0).any(axis=1).T)


def design_pass(aff: tuple, moves: np.ndarray, cur: np.ndarray, trials: np.ndarray,
                with_cur: bool, sweeps: int, pose: np.ndarray, shifts: np.ndarray,
                angles: np.ndarray, meas: np.ndarray, s: float, best: float
                ) -> tuple[float, bool]:
    """Compiled passes of the design coordinate search (``_design_pass``); ``aff`` = (p0, b,
    A) of ``DesignSpace._affine``, ``moves`` its ``edges_moved``; ``cur`` and ``pose`` are
    updated in place."""
    p0, b, A = aff
    f, changed = _design_pass(p0, b.ravel(), A, b.shape, moves, cur, trials, with_cur,
                              int(sweeps), pose, shifts, angles, meas, float(s), float(best))
    return float(f), bool(changed)


@_jit
def _point_segment_distance(p, segs, out):
    """``rlpf.geometry.point_segment_distance_numpy`` as loops (the same arithmetic)."""
    for i in range(p.shape[0]):
        best = np.inf
        for j in range(segs.shape[0]):
            ax, ay = segs[j, 0, 0], segs[j, 0, 1]
            ex, ey = segs[j, 1, 0] - ax, segs[j, 1, 1] - ay
            ee = max(ex * ex + ey * ey, 1e-18)
            px, py = p[i, 0] - ax, p[i, 1] - ay
            t = min(max((px * ex + py * ey) / ee, 0.0), 1.0)
            dx, dy = px - t * ex, py - t * ey
            d = dx * dx + dy * dy
            if d < best:
                best = d
        out[i] = np.sqrt(best)


def point_segment_distance(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Compiled distance (m) from each point (n, 2) to the nearest of the segments (m, 2, 2)."""
    out = np.empty(len(p))
    _point_segment_distance(np.ascontiguousarray(p, dtype=np.float64),
                            np.ascontiguousarray(segs, dtype=np.float64), out)
    return out


@_jit
def _peak_cells(ti, ci, limit, keep):
    """Greedy suppression of Hough peaks (strongest first) on a grid of cells: a peak is kept
    unless a kept one lies in its cell or a neighbouring one (|dt|, |dc| <= 1); at most
    ``limit``. Indices into keep; returns their number."""
    nk = 0
    for j in range(ti.shape[0]):
        near = False
        for q in range(nk):
            k = keep[q]
            if abs(ti[j] - ti[k]) <= 1 and abs(ci[j] - ci[k]) <= 1:
                near = True
                break
        if near:
            continue
        keep[nk] = j
        nk += 1
        if nk >= limit:
            break
    return nk


def peak_cells(ti: np.ndarray, ci: np.ndarray, limit: int) -> np.ndarray:
    """Compiled suppression of Hough peaks in (theta, rho) cells (``rlpf.orientations``)."""
    ti = np.ascontiguousarray(ti, dtype=np.int64)
    keep = np.empty(len(ti), dtype=np.int64)
    return keep[:_peak_cells(ti, np.ascontiguousarray(ci, dtype=np.int64), int(limit), keep)]


@_jit
def _next_line(near, taken, n_kept, start, min_on):
    """``rlpf.orientations._next_line`` as loops."""
    for j in range(start, near.shape[1]):
        n_on = 0
        for i in range(near.shape[0]):
            n_on += near[i, j]
        if n_on < min_on:
            continue
        shared = False
        for q in range(n_kept):
            count = 0
            for i in range(near.shape[0]):
                count += near[i, j] and taken[i, q]
            if count > 0.5 * n_on:
                shared = True
                break
        if not shared:
            return j
    return -1


def next_line(near: np.ndarray, taken: np.ndarray, n_kept: int, start: int, min_on: int
              ) -> int:
    """Compiled non-maximum suppression step of ``rlpf.orientations.find_face_lines``."""
    return int(_next_line(near, taken, int(n_kept), int(start), int(min_on)))


@_jit
def _components(n, pairs, labels):
    """Connected components of n nodes joined by ``pairs`` (k, 2): union-find with path
    halving; labels[i] = the smallest node of i's component."""
    parent = np.arange(n)
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a < b:
            parent[b] = a
        elif b < a:
            parent[a] = b
    for i in range(n):
        r = i
        while parent[r] != r:
            r = parent[r]
        labels[i] = r


def components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Compiled connected components (scipy.sparse.csgraph's peer): (n,) labels, each the
    smallest node of its component."""
    labels = np.empty(n, dtype=np.int64)
    _components(int(n), np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2), labels)
    return labels


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Within the block, every caller takes the numpy reference path (the bench's peer row)."""
    global ENABLED
    was, ENABLED = ENABLED, False
    try:
        yield
    finally:
        ENABLED = was


def sector(segs: np.ndarray, x: float, y: float, yaw: float, angles: np.ndarray,
           valid: np.ndarray, margin: float) -> np.ndarray:
    """Compiled ``rlpf.geometry.sector``."""
    return _sector(segs, float(x), float(y), float(yaw), angles,
                   np.ascontiguousarray(valid, dtype=np.bool_), float(margin))


def compass(segs: np.ndarray, x0: np.ndarray, angles: np.ndarray, meas: np.ndarray, s: float,
            h0: np.ndarray, max_evals: int, xatol: float, fatol: float) -> tuple[np.ndarray, int]:
    """Compiled compass search of ``rlpf.fit.direct_search``: (pose, evaluations)."""
    x, n = _compass(segs, np.asarray(x0, dtype=np.float64), angles, meas, float(s),
                    np.asarray(h0, dtype=np.float64), int(max_evals), float(xatol),
                    float(fatol))
    return x, int(n)


def gauss_newton(segs: np.ndarray, a: np.ndarray, r: np.ndarray, x0: np.ndarray,
                 final_scale: float, dtheta: float, iterations: int):
    """Compiled Gauss-Newton stage of ``rlpf.fit.refine``: (pose, inliers, J^T J or None,
    steps)."""
    x, n_in, JtJ, have_j, steps = _gauss_newton(segs, a, r, np.asarray(x0, dtype=np.float64),
                                                float(final_scale), float(dtheta),
                                                int(iterations))
    return x, int(n_in), (JtJ if have_j else None), int(steps)


def silhouette_information(segs: np.ndarray, x: float, y: float, yaw: float, dtheta: float,
                           depth_step: float) -> np.ndarray:
    """Compiled ``rlpf.geometry.silhouette_information`` (3x3)."""
    return _silhouette_information(segs, float(x), float(y), float(yaw), float(dtheta),
                                   float(depth_step))
