"""Candidate pallet orientations: OpenCV's Hough transform of the pixelized scan (Fig. 4).

Only lines that hold at least ``min_segments`` separate segments of points are kept: the front
blocks of a pallet are collinear, separated by the fork openings.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from rlpf import kernels
from rlpf.pixelize import PixelGrid, pixelize

HOUGH_RHO_SIGMAS = 2.5  # accumulator distance bin >= this many range sigmas (noise spread)
EXPECTED_VOTE_SHARE = 0.4  # a face line needs this share of the points a face would give
MIN_VOTES = 3  # ... and never fewer votes than this


@dataclass(frozen=True)
class FaceLine:
    """A line n . p = c in L (n at angle ``normal_angle``, pointing away from the laser, c >= 0)
    with the points on it split into segments along the direction t = (-n_y, n_x)."""

    normal_angle: float  # rad; also the candidate pallet yaw (x_P along n)
    c: float  # m
    votes: int
    point_indices: np.ndarray  # indices into the point array
    segments: tuple[tuple[float, float], ...]  # (t0, t1) extents along t, m

    @property
    def normal(self) -> np.ndarray:
        return np.array([np.cos(self.normal_angle), np.sin(self.normal_angle)])

    @property
    def direction(self) -> np.ndarray:
        return np.array([-np.sin(self.normal_angle), np.cos(self.normal_angle)])

    def point_at(self, t: float) -> np.ndarray:
        return self.c * self.normal + t * self.direction


def split_segments(t: np.ndarray, gap: float, min_points: int = 2
                   ) -> list[tuple[float, float, np.ndarray]]:
    """Runs of sorted positions t separated by more than ``gap``: (t0, t1, member order)."""
    order = np.argsort(t)
    ts = t[order]
    cuts = (np.flatnonzero(np.diff(ts) > gap) + 1).tolist()
    bounds = zip([0, *cuts], [*cuts, len(ts)], strict=True)
    return [(float(ts[a]), float(ts[b - 1]), order[a:b]) for a, b in bounds if b - a >= min_points]


def _peak_cells(ti: np.ndarray, ci: np.ndarray, limit: int) -> list[int]:
    """Greedy suppression of Hough peaks (strongest first): a peak is kept unless a kept one
    lies in its (theta, rho) cell or a neighbouring one; at most ``limit`` (the reference of
    ``kernels.peak_cells``)."""
    cells: set[tuple[int, int]] = set()
    keep: list[int] = []
    for j in range(len(ti)):
        a, b = int(ti[j]), int(ci[j])
        if (a, b) in cells:
            continue
        keep.append(j)
        cells.update((a + da, b + db) for da in (-1, 0, 1) for db in (-1, 0, 1))
        if len(keep) >= limit:
            break
    return keep


def _next_line(near: np.ndarray, taken: np.ndarray, n_kept: int, start: int, min_on: int
               ) -> int:
    """The first line j >= start (columns of ``near``, points x lines) with at least
    ``min_on`` points that shares at most half of them with each of the ``n_kept`` lines
    kept so far (their points: the columns of ``taken``), or -1: the non-maximum suppression
    of ``find_face_lines`` (the reference of ``kernels.next_line``)."""
    n_on = near.sum(axis=0)
    for j in range(start, near.shape[1]):
        if n_on[j] < min_on:
            continue
        on = np.flatnonzero(near[:, j])
        if n_kept and (np.count_nonzero(taken[on, :n_kept], axis=0) > 0.5 * len(on)).any():
            continue
        return j
    return -1


def find_face_lines(grid: PixelGrid, points: np.ndarray, theta_step_deg: float = 0.5,
                    min_votes: int = 5, max_lines: int = 16, tolerance: float = 0.04,
                    gap: float = 0.06, min_segments: int = 2,
                    accept=None, rho_step: float = 1.0) -> list[FaceLine]:
    """Lines of the Hough transform that hold at least ``min_segments`` segments of points
    (strongest first, at most ``max_lines``, each sharing at most half its points with a
    stronger one); ``accept(line) -> bool`` can filter them further before they count.
    ``rho_step``: the accumulator's distance resolution in pixels."""
    lines = cv2.HoughLinesWithAccumulator(grid.image, rho_step, np.radians(theta_step_deg),
                                          min_votes)
    if lines is None:
        return []
    res = grid.resolution
    o = np.array([grid.x0 + 0.5 * res, grid.y0 + 0.5 * res])
    kept: list[FaceLine] = []
    L = np.asarray(lines).reshape(-1, 3)[:500]
    N = np.stack([np.cos(L[:, 1]), np.sin(L[:, 1])], axis=1)
    C = L[:, 0] * res + N @ o
    # cheap suppression in (theta, rho) first: a peak's neighbours in the accumulator, found
    # through a grid of cells 2 deg x 2 tolerances
    ti = np.floor(L[:, 1] / np.radians(2.0)).astype(int)
    ci = np.floor(C / (2 * tolerance)).astype(int)
    keep = (kernels.peak_cells(ti, ci, 8 * max_lines) if kernels.ENABLED
            else _peak_cells(ti, ci, 8 * max_lines))
    L, N, C = L[keep], N[keep], C[keep]
    near = np.abs(points @ N.T - C[None, :]) < tolerance  # (points, lines)
    taken = np.zeros((len(points), max_lines), dtype=bool)
    following = kernels.next_line if kernels.ENABLED else _next_line
    j = -1
    while (j := following(near, taken, len(kept), j + 1, 2 * min_segments)) >= 0:
        n, c, votes = N[j], C[j], L[j, 2]
        if c < 0:
            n, c = -n, -c
        ang = float(np.arctan2(n[1], n[0]))
        on = np.flatnonzero(near[:, j])
        # the accumulator bin is coarse (1 deg): refine the line on its points by a robust
        # least-squares fit (cv2.fitLine, Huber), then take its points again
        vx, vy, x0, y0 = cv2.fitLine(points[on].astype(np.float32), cv2.DIST_HUBER, 0.0,
                                     0.01, 0.01).ravel()
        n_fit = np.array([-vy, vx], dtype=float)
        if n_fit @ n < 0:
            n_fit = -n_fit
        c_fit = float(n_fit @ np.array([x0, y0]))
        turn = np.angle(np.exp(1j * (np.arctan2(n_fit[1], n_fit[0]) - ang)))
        if abs(turn) < np.radians(3) and c_fit > 0:
            n, c = n_fit, c_fit
            ang = float(np.arctan2(n[1], n[0]))
            on = np.flatnonzero(np.abs(points @ n - c) < tolerance)
        t = points[on] @ np.array([-n[1], n[0]])
        segs = split_segments(t, gap)
        if len(segs) < min_segments:
            continue
        line = FaceLine(ang, float(c), int(votes), on, tuple((s0, s1) for s0, s1, _ in segs))
        if accept is not None and not accept(line):
            continue
        kept.append(line)
        taken[:, len(kept) - 1] = near[:, j]
        if len(kept) >= max_lines:
            break
    return kept


def point_clusters(points: np.ndarray, link: float, min_size: int) -> list[np.ndarray]:
    """Indices (ascending) of the clusters of at least ``min_size`` points, points closer than
    ``link`` (m) joined (scipy's cKDTree pairs; components compiled, ``kernels.components``,
    or scipy.sparse.csgraph's where the kernels are off), in the order of their labels."""
    n = len(points)
    pairs = cKDTree(points).query_pairs(link, output_type="ndarray")
    if kernels.ENABLED:
        labels = kernels.components(n, pairs)
    else:
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        labels = connected_components(graph, directed=False)[1]
    order = np.argsort(labels, kind="stable")  # each cluster's indices stay ascending
    cuts = np.flatnonzero(np.diff(labels[order])) + 1
    return [c for c in np.split(order, cuts) if len(c) >= min_size]


def find_face_lines_local(points: np.ndarray, cfg, range_sigma: float, beam_spacing: float,
                          link: float, min_front_width: float, accept=None,
                          cache: dict | None = None, new_only: bool = False
                          ) -> list[FaceLine]:
    """Candidate lines generated per cluster of points, not ranked globally (a pallet's face
    must not lose to the walls and the clutter of a warehouse).

    Points closer than ``link`` (m) form one cluster (scipy's cKDTree and connected
    components), nearest clusters first. Each is pixelized on its own and Hough-transformed
    with a distance bin of at least ``HOUGH_RHO_SIGMAS`` range sigmas (the noise must not
    spread a face over several bins) and a vote threshold from the beam spacing at its range:
    ``EXPECTED_VOTE_SHARE`` of the points a face of ``min_front_width`` (m) seen head-on gives
    (at least ``MIN_VOTES``, at most ``cfg.hough_min_votes``). At most ``cfg.lines_per_cluster``
    lines per cluster and ``cfg.hough_max_lines`` in all. ``cfg``: a FinderConfig.
    ``cache``: a dict kept across calls on points of one scan with the same ``accept`` (the
    finder's passes): a cluster of the very same points is not transformed again; with
    ``new_only`` its lines are not returned either (they count towards the cap): the finder's
    later passes, whose candidates on those lines were matched already."""
    n = len(points)
    if n < 2 * cfg.min_segments:
        return []
    dist = np.hypot(points[:, 0], points[:, 1])
    res = cfg.resolution
    clusters = point_clusters(points, link, 2 * cfg.min_segments)
    clusters.sort(key=lambda c: (float(dist[c].min()), int(c[0])))
    out: list[FaceLine] = []
    rho = max(1.0, HOUGH_RHO_SIGMAS * range_sigma / res)
    for idx in clusters:
        pc = points[idx]
        spacing = max(float(np.median(dist[idx])) * beam_spacing, res)
        votes = int(np.clip(EXPECTED_VOTE_SHARE * min_front_width / spacing, MIN_VOTES,
                            cfg.hough_min_votes))
        key = pc.tobytes()
        lines = None if cache is None else cache.get(key)
        cached = lines is not None
        if lines is None:
            lo, hi = pc.min(axis=0) - 3 * res, pc.max(axis=0) + 3 * res
            grid, _ = pixelize(pc, res, (float(lo[0]), float(hi[0])),
                               (float(lo[1]), float(hi[1])))
            lines = find_face_lines(grid, pc, cfg.hough_theta_step_deg, votes,
                                    cfg.lines_per_cluster, cfg.line_tolerance, cfg.segment_gap,
                                    cfg.min_segments, accept, rho_step=rho)
            if cache is not None:
                cache[key] = lines
        for ln in lines:
            out.append(None if cached and new_only else FaceLine(
                ln.normal_angle, ln.c, ln.votes, idx[ln.point_indices], ln.segments))
        if len(out) >= cfg.hough_max_lines:
            break
    return [ln for ln in out[:cfg.hough_max_lines] if ln is not None]
