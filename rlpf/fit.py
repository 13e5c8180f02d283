"""Refinement: fit of the 2D block model to the scan by a direct search, then Gauss-Newton.

A coarse stage first aligns the model with the points by a two-way chamfer cost (real points
near the candidate to the nearest block outline, and the model's simulated points to the
nearest real point, both with a bounded Gaussian kernel of width ``s``): it has a wide, smooth
basin, so the fit converges from a rough initial pose. The fine cost compares, beam by beam
over the angular sector of the candidate, the measured range with the range the block model
predicts at the candidate pose (every block face the laser can
see, with occlusions between blocks, by the shared ray caster). Each beam contributes
``1 - exp(-e^2 / 2 s^2)``, and 1 when the model predicts no hit: a bounded, robust score (a soft
percentage of coupled points) that points of other objects cannot drag. The direct search
(scipy's Nelder-Mead, the paper's choice) runs coarse to fine in ``s``; a Gauss-Newton polish
with Cauchy weights and the analytic range Jacobian then gives the maximum-likelihood pose
under Gaussian range noise and its covariance ``sigma^2 (J^T J)^-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from models.frames import Pose2, wrap_angle
from rlpf import kernels
from rlpf.geometry import (
    _f64,
    beam_spacing,
    point_segment_distance,
    predicted_ranges,
    range_jacobian,
    sector,
    segments_in_L,
    silhouette_information,
)


@dataclass(frozen=True)
class FitResult:
    X_LP: Pose2
    covariance: np.ndarray  # 3x3, (m, m, rad)
    cost: float  # final robust cost per beam of the sector, in [0, 1]
    n_beams: int  # beams in the sector
    n_inliers: int  # beams used by the Gauss-Newton polish
    evaluations: int


def robust_cost(x: np.ndarray, segments_P, angles, ranges, s: float) -> float:
    """Mean over the beams of 1 - exp(-e^2 / 2 s^2), e the range error (1 where no hit)."""
    if kernels.ENABLED:
        return kernels.robust_cost(_f64(segments_P), x[0], x[1], x[2], _f64(angles),
                                   _f64(ranges), s)
    rh, _ = predicted_ranges(segments_P, Pose2(*x), angles)
    with np.errstate(invalid="ignore"):
        e = np.where(np.isfinite(rh), np.minimum(np.abs(ranges - rh), 10 * s), np.inf)
    return float(np.mean(1.0 - np.exp(-0.5 * (e / s) ** 2)))


def robust_costs(x: np.ndarray, segments_P: np.ndarray, angles, ranges, s: float
                 ) -> np.ndarray:
    """``robust_cost`` of D designs (segments (D, m, 2, 2), same m) at one pose: (D,)."""
    return robust_costs_grid(np.asarray(x, dtype=float)[None], segments_P, angles, ranges,
                             s)[:, 0]


def robust_costs_grid(poses: np.ndarray, segments_P: np.ndarray, angles, ranges, s: float
                      ) -> np.ndarray:
    """``robust_cost`` of D designs (D, m, 2, 2) at K poses (K, 3: x, y, yaw): (D, K)."""
    if kernels.ENABLED:
        return kernels.robust_costs_grid(_f64(segments_P), poses, _f64(angles), _f64(ranges),
                                         s)
    return np.stack([[robust_cost(x, sg, angles, ranges, s) for x in poses]
                     for sg in segments_P])


def chamfer_cost(x: np.ndarray, segments_P, angles, points: np.ndarray, tree: cKDTree,
                 s: float) -> float:
    """Two-way bounded chamfer cost between the real points and the model at pose x."""
    X = Pose2(*x)
    k = 1.0 / (2 * s * s)
    a_term = 1.0 - np.exp(-k * point_segment_distance(points, segments_in_L(segments_P, X)) ** 2)
    rh, _ = predicted_ranges(segments_P, X, angles)
    ok = np.isfinite(rh)
    if not ok.any():
        return 2.0
    q = np.stack([rh[ok] * np.cos(angles[ok]), rh[ok] * np.sin(angles[ok])], axis=1)
    d, _ = tree.query(q, k=1, distance_upper_bound=5 * s)
    b_term = 1.0 - np.exp(-k * np.minimum(d, 5 * s) ** 2)
    return float(a_term.mean() + b_term.mean())


DIRECT_SEARCHES = ("compass", "nelder-mead")
XATOL, FATOL = 1e-3, 1e-4  # direct-search tolerances (m and rad; cost), scipy's names
YAW_STEP0 = 0.02  # rad, first yaw step (simplex edge) of the direct search


def direct_search(x0: np.ndarray, segments_P: np.ndarray, a: np.ndarray, r: np.ndarray,
                  s: float, max_evals: int, search: str = "compass") -> tuple[np.ndarray, int]:
    """Minimize ``robust_cost`` (width s) over the pose (x, y, yaw) from x0 within
    ``max_evals`` cost evaluations; returns (pose, evaluations).

    "nelder-mead": scipy's Nelder-Mead (the paper's direct search), first simplex edges
    (s/2, s/2, YAW_STEP0). "compass": a compass search (Kolda, Lewis and Torczon, SIAM Review
    45(3), 2003, Sec. 3): the 6 poses x +- h_i e_i in one compiled batched cast, a move to the
    best that improves, else every step halved; same first steps and tolerances."""
    h = np.array([0.5 * s, 0.5 * s, YAW_STEP0])
    if search == "nelder-mead":
        res = minimize(robust_cost, x0, args=(segments_P, a, r, s), method="Nelder-Mead",
                       options={"initial_simplex": np.vstack([x0, x0 + np.diag(h)]),
                                "xatol": XATOL, "fatol": FATOL, "maxfev": max_evals})
        return res.x, int(res.nfev)
    if search != "compass":
        raise ValueError(f"unknown direct search {search!r}; known: {DIRECT_SEARCHES}")
    if kernels.ENABLED:
        return kernels.compass(_f64(segments_P), x0, _f64(a), _f64(r), s, h, max_evals, XATOL,
                               FATOL)
    x, f, evals = np.asarray(x0, dtype=float).copy(), robust_cost(x0, segments_P, a, r, s), 1
    D = np.vstack([np.eye(3), -np.eye(3)])
    while evals + len(D) <= max_evals and h.max() > XATOL:
        P = x + D * h
        c = robust_costs_poses(P, segments_P, a, r, s)
        evals += len(D)
        j = int(np.argmin(c))
        if c[j] < f - FATOL * 1e-3:
            x, f = P[j], float(c[j])
        else:
            h = h / 2
    return x, evals


def robust_costs_poses(poses: np.ndarray, segments_P: np.ndarray, angles, ranges, s: float
                       ) -> np.ndarray:
    """``robust_cost`` of one design at K poses (K, 3): (K,)."""
    if kernels.ENABLED:
        return kernels.robust_costs_poses(_f64(segments_P), poses, _f64(angles), _f64(ranges),
                                          s)
    return np.array([robust_cost(x, segments_P, angles, ranges, s) for x in poses])


def refine(segments_P: np.ndarray, ranges: np.ndarray, angles: np.ndarray, X_init: Pose2,
           range_sigma: float, coarse_scales: tuple[float, ...] = (0.05,),
           final_scale: float = 0.03,
           max_evals: int = 400, gn_iterations: int = 4,
           search: str = "compass") -> FitResult:
    """Fit the pallet (its block outlines ``segments_P`` in P) to one scan.

    ``ranges`` and ``angles`` are the whole scan (inf for no return, NaN beams are ignored);
    ``X_init`` is the candidate pose X_LP; ``range_sigma`` is the scanner's noise (m);
    ``search``: the direct search on the beam-range cost (``DIRECT_SEARCHES``).
    """
    usable = ~np.isnan(ranges)
    r_all = np.where(np.isnan(ranges), np.inf, ranges)
    x = X_init.to_array()
    evals = 0
    if coarse_scales:  # the scan's points, for the chamfer stages
        fin = np.isfinite(r_all)
        p_all = np.stack([r_all[fin] * np.cos(angles[fin]), r_all[fin] * np.sin(angles[fin])],
                         1)
    for s in coarse_scales:
        X = Pose2(*x)
        idx = sector(segments_P, X, angles, usable, margin=np.radians(3.0) + 2 * s / max(X.x, 1))
        c = X @ segments_P.reshape(-1, 2).mean(axis=0)
        radius = 0.5 * np.ptp(segments_P.reshape(-1, 2), axis=0).max() * 1.2 + 2 * s
        near = p_all[np.hypot(*(p_all - c).T) < radius]
        if len(idx) < 3 or len(near) < 3:
            break
        res = minimize(chamfer_cost, x, args=(segments_P, angles[idx], near, cKDTree(near), s),
                       method="Nelder-Mead", options={
                           "initial_simplex": np.vstack([x, x + np.diag([s, s, s / 0.5])]),
                           "xatol": 1e-3, "fatol": 1e-4, "maxfev": max_evals})
        evals += res.nfev
        x = res.x
    fine = _fine_compiled if kernels.ENABLED and search == "compass" else _fine
    x, n, n_in, JtJ, info, n_beams, cost = fine(segments_P, angles, r_all, usable, x,
                                                final_scale, max_evals, gn_iterations, search)
    evals += n
    if n_in >= 3 and JtJ is not None:
        info = info + JtJ / max(range_sigma, 1e-4) ** 2  # floor: noise-free inputs
    if np.linalg.cond(info) < 1e12:
        cov = np.linalg.inv(info)
    else:
        cov = np.full((3, 3), np.nan)  # unobservable from this scan
    return FitResult(Pose2(*x), cov, cost, n_beams, n_in, evals)


def _fine(segments_P: np.ndarray, angles: np.ndarray, r_all: np.ndarray, usable: np.ndarray,
          x: np.ndarray, final_scale: float, max_evals: int, gn_iterations: int, search: str):
    """``refine``'s fine stages from pose x: the direct search on the beam-range cost (width
    ``final_scale``) over the sector, Gauss-Newton on the sector of its result, the
    silhouette information there. Returns (pose, evaluations, inliers, J^T J or None,
    silhouette information 3x3, beams of the sector, cost)."""
    evals = 0
    idx = sector(segments_P, Pose2(*x), angles, usable)
    if len(idx) >= 3:
        x, evals = direct_search(x, segments_P, angles[idx], r_all[idx], final_scale,
                                 max_evals, search)
    idx = sector(segments_P, Pose2(*x), angles, usable)
    dtheta = beam_spacing(angles)
    a, r = angles[idx], r_all[idx]
    how = kernels.gauss_newton if kernels.ENABLED else _gauss_newton
    x, n_in, JtJ, steps = how(_f64(segments_P), _f64(a), _f64(r), x, final_scale, dtheta,
                              gn_iterations)
    info = silhouette_information(segments_P, Pose2(*x), angles)
    cost = robust_cost(x, segments_P, a, r, final_scale) if len(a) else 1.0
    return x, evals + steps, n_in, JtJ, info, len(idx), cost


def _fine_compiled(segments_P: np.ndarray, angles: np.ndarray, r_all: np.ndarray,
                   usable: np.ndarray, x: np.ndarray, final_scale: float, max_evals: int,
                   gn_iterations: int, search: str):
    """``_fine`` with the compass search, as one compiled call (``kernels.refine_fine``: the
    same kernels in the same order, so the same pose, inliers and information)."""
    h = np.array([0.5 * final_scale, 0.5 * final_scale, YAW_STEP0])
    return kernels.refine_fine(_f64(segments_P), np.asarray(x, dtype=np.float64),
                               _f64(angles), _f64(r_all), usable, final_scale, max_evals, h,
                               XATOL, FATOL, beam_spacing(angles), gn_iterations)


def _gauss_newton(segments_P: np.ndarray, a: np.ndarray, r: np.ndarray, x: np.ndarray,
                  final_scale: float, dtheta: float, gn_iterations: int
                  ) -> tuple[np.ndarray, int, np.ndarray | None, int]:
    """Gauss-Newton with Cauchy weights on the beams (angles ``a``, ranges ``r``) the model
    explains, from pose x: (pose, inlier beams, J^T J of the last step's inliers or None,
    steps). The numpy reference of ``kernels.gauss_newton``."""
    n_in, steps = 0, 0
    J = np.zeros((0, 3))
    ok = np.zeros(len(a), dtype=bool)
    for it in range(gn_iterations):
        X = Pose2(*x)
        rh, hit = predicted_ranges(segments_P, X, a)
        with np.errstate(invalid="ignore"):
            e = r - rh
        if it < 2:  # choose the inlier beams; later steps are small and keep them
            ok = np.isfinite(rh) & np.isfinite(r) & (np.abs(e) < final_scale)
            # a beam whose footprint core (+-dtheta/4) spans two segments sits on an edge,
            # where the range is not differentiable
            _, hl = predicted_ranges(segments_P, X, a - 0.25 * dtheta)
            _, hr = predicted_ranges(segments_P, X, a + 0.25 * dtheta)
            ok &= (hl == hit) & (hr == hit)
        else:
            ok &= np.isfinite(rh)
        n_in = int(ok.sum())
        if n_in < 4:
            break
        J = range_jacobian(segments_P, X, a[ok], hit[ok])
        # Cauchy weights while the inlier set settles, then plain least squares on it (the
        # maximum-likelihood step for Gaussian range noise)
        sw = np.sqrt(1.0 / (1.0 + (e[ok] / final_scale) ** 2)) if it < 2 else np.ones(n_in)
        # minimum-norm step: directions the ranges do not observe (along a face) stay where
        # the direct search put them
        dx = np.linalg.lstsq(J * sw[:, None], sw * e[ok], rcond=1e-9)[0]
        x = x + dx
        steps += 1
        if np.all(np.abs(dx) < [1e-5, 1e-5, 1e-6]):
            break
    x[2] = float(wrap_angle(x[2]))
    return x, n_in, (J.T @ J if len(J) else None), steps
