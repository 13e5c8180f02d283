"""The one 2D laser ray caster of RLPF-Dock, and the scanner noise model.

It lives in ``models`` so that both ``sim`` (which simulates the scans of a world) and ``rlpf``
(whose PCP gate simulates the scan of a fitted pallet) use the same implementation without
``rlpf`` importing ``sim``. Geometry is a set of line segments in a frame A; rays start at a
point of A. Hand-written on purpose: a vectorized numpy ray/segment test over a few hundred
segments is faster here than building a BVH or a Drake QueryObject per scan.
"""

from __future__ import annotations

import numpy as np

from models.frames import Pose2
from models.scanner import ScannerSpec

NO_HIT = -1


def cast_rays(
    p_AO: np.ndarray, theta_A: np.ndarray, segments_A: np.ndarray, max_range: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays from the point p_AO at angles theta_A (rad, in A) against segments (m, 2, 2).

    Returns the distance to the first hit (m; inf where nothing is hit within max_range) and
    the index of the segment hit (NO_HIT where none).
    """
    n = np.asarray(theta_A).size
    return cast_rays_between(p_AO, theta_A, segments_A, np.zeros(n), np.full(n, max_range))


def cast_rays_between(p_AO: np.ndarray, theta_A: np.ndarray, segments_A: np.ndarray,
                      r_min: np.ndarray, r_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays from p_AO at angles theta_A (rad, in A) against segments (m, 2, 2): the
    distance to the first surface ray i meets within [r_min[i], r_max[i]] of its range (m; inf
    where none; a hit must be farther than 1 nm) and the index of the segment hit (NO_HIT)."""
    theta = np.asarray(theta_A, dtype=float).ravel()
    segs = np.asarray(segments_A, dtype=float).reshape(-1, 2, 2)
    if segs.shape[0] == 0 or theta.size == 0:
        return np.full(theta.size, np.inf), np.full(theta.size, NO_HIT, dtype=int)
    d = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    a = segs[:, 0, :] - np.asarray(p_AO, dtype=float)
    e = segs[:, 1, :] - segs[:, 0, :]
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    ax_e = a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ax_e[None, :] / denom
        u = (a[None, :, 0] * d[:, None, 1] - a[None, :, 1] * d[:, None, 0]) / denom
    lo = np.maximum(np.asarray(r_min, dtype=float), 1e-9)[:, None]
    hi = np.asarray(r_max, dtype=float)[:, None]
    valid = (np.abs(denom) > 1e-12) & (u >= 0.0) & (u <= 1.0) & (t >= lo) & (t <= hi)
    t = np.where(valid, t, np.inf)
    idx = np.argmin(t, axis=1)
    r = t[np.arange(theta.size), idx]
    return r, np.where(np.isfinite(r), idx, NO_HIT)


def simulate_scan(
    spec: ScannerSpec,
    X_AL: Pose2,
    segments_A: np.ndarray,
    rng: np.random.Generator | None = None,
    noise: bool = True,
    caster=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Ranges (m) of one scan of ``spec`` at pose X_AL against segments in A, with its noise.

    Returns ``(ranges, hit_segment)``; no-return beams are ``inf`` (REP 117). Noise model, in
    this order: mixed pixels (a beam whose footprint, of width ``beam_divergence``, straddles a
    depth step larger than ``mixed_pixel_min_gap`` returns, with probability
    ``mixed_pixel_prob``, a range drawn uniformly between the near and far surfaces), Gaussian
    range noise plus bias, quantization, dropouts, then range limits.
    ``caster(p, theta) -> (ranges, hit keys)`` replaces the cast against ``segments_A`` (e.g. a
    tilted scan plane); its hit keys then play the segments' part.
    """
    theta = spec.angles() + X_AL.yaw
    p = X_AL.translation()
    if caster is None:
        def caster(p_, th):
            return cast_rays(p_, th, segments_A, np.inf)
    r, hit = caster(p, theta)
    nz = spec.noise
    if noise and (nz.range_sigma or nz.quantization or nz.mixed_pixel_prob or nz.dropout_prob
                  or nz.range_bias):
        if rng is None:
            raise ValueError("a noisy scan needs a numpy Generator (rng)")
        r = r.copy()
        if nz.mixed_pixel_prob > 0 and spec.beam_divergence > 0:
            h = spec.beam_divergence / 2
            rl, hl = caster(p, theta - h)
            rr, hr = caster(p, theta + h)
            stack = np.stack([r, rl, rr])
            fin = np.isfinite(stack).all(axis=0)
            lo = np.min(stack, axis=0)
            hi = np.where(fin, np.max(stack, axis=0), lo)
            # a depth discontinuity: the footprint's edges hit other segments than its centre,
            # at a depth step larger than the threshold
            other = (hl != hit) | (hr != hit)
            with np.errstate(invalid="ignore"):
                step = np.where(fin, hi - lo, 0.0) > nz.mixed_pixel_min_gap
            mixed = fin & other & step & (rng.random(r.size) < nz.mixed_pixel_prob)
            r[mixed] = lo[mixed] + rng.random(int(mixed.sum())) * (hi[mixed] - lo[mixed])
        fin = np.isfinite(r)
        r[fin] += nz.range_bias + nz.range_sigma * rng.standard_normal(int(fin.sum()))
        if nz.quantization > 0:
            r[fin] = np.round(r[fin] / nz.quantization) * nz.quantization
        if nz.dropout_prob > 0:
            drop = fin & (rng.random(r.size) < nz.dropout_prob)
            r[drop] = np.inf
            hit = np.where(drop, NO_HIT, hit)
    out = (r > spec.range_max) | (r < spec.range_min)
    r = np.where(out, np.inf, r)
    hit = np.where(out, NO_HIT, hit)
    return r, hit
