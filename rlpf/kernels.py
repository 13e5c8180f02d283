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
import os
from collections.abc import Iterator

import numpy as np

PARALLEL_EPS = 1e-12  # |d x e| below which a beam is parallel to an edge
MIN_RANGE = 1e-9  # m, a hit must be farther than this
ENABLED = os.environ.get("RLPF_NO_JIT", "") not in ("1", "true", "yes")

try:  # pragma: no cover - import guard
    import numba
except ImportError:  # pragma: no cover
    numba = None
    ENABLED = False


def _jit(f):
    """Compiled (cached on disk) when enabled; else the plain Python loop."""
    return numba.njit(cache=True, nogil=True)(f) if ENABLED else f


@_jit
def _ranges(segs, x, y, yaw, angles, r_out, hit_out):
    """Ranges (m, inf for none) and hit segment (-1) of beams at ``angles`` (rad, in L) from
    the laser against ``segs`` (m, 2, 2) in P at pose (x, y, yaw) = X_LP."""
    c, s = np.cos(yaw), np.sin(yaw)
    ox = -(c * x + s * y)
    oy = s * x - c * y
    m = segs.shape[0]
    for i in range(angles.shape[0]):
        th = angles[i] - yaw
        dx, dy = np.cos(th), np.sin(th)
        best, bj = np.inf, -1
        for j in range(m):
            ax0, ay0 = segs[j, 0, 0], segs[j, 0, 1]
            ex, ey = segs[j, 1, 0] - ax0, segs[j, 1, 1] - ay0
            ax, ay = ax0 - ox, ay0 - oy
            if not (ey * ax - ex * ay < 0.0):  # back face
                continue
            den = dx * ey - dy * ex
            if abs(den) < PARALLEL_EPS:
                continue
            t = (ax * ey - ay * ex) / den
            u = (ax * dy - ay * dx) / den
            if u >= 0.0 and u <= 1.0 and t > MIN_RANGE and t < best:
                best, bj = t, j
        r_out[i] = best
        hit_out[i] = bj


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
        if not np.isfinite(rh[i]):
            acc += 1.0
            continue
        e = abs(ranges[i] - rh[i])
        if not (e < 10.0 * s):  # also inf and NaN
            e = 10.0 * s
        acc += 1.0 - np.exp(-0.5 * (e / s) ** 2)
    return acc / n if n else np.nan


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


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Within the block, every caller takes the numpy reference path (the bench's peer row)."""
    global ENABLED
    was, ENABLED = ENABLED, False
    try:
        yield
    finally:
        ENABLED = was
