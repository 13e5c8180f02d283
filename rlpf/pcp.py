"""The PCP validation gate: percentage of coupled points (the paper's Section 3).

A scan of the fitted pallet alone is simulated with the real scan's beam angles (the shared ray
caster); each simulated point is coupled with its nearest real point (scipy's cKDTree) when
they are closer than the coupling distance. PCP = coupled / simulated points.

The coupling distance of a simulated point at range r is ``hypot(d_noise, r * dtheta)``: the
range noise allowance ``d_noise`` (a few sigma of the scanner) combined with the beam spacing
``r * dtheta``, since the real point nearest to a simulated one at a block edge can be the
neighbouring beam's (the edge return itself is often a mixed pixel).

Only *stable* simulated points count: beams whose footprint (the scanner's ``beam_divergence``,
at least +-a quarter of the beam spacing) falls on one block face. A beam whose footprint
straddles a block edge, or peeks through an opening past an edge, may return a mixed pixel (a
range between the two surfaces) and predicts a point that a pose error of a millimetre makes or
breaks; it carries no evidence either way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from models.frames import Pose2, wrap_angle
from models.pallet import PalletModel, rectangles_to_segments
from rlpf.geometry import (
    beam_spacing,
    point_segment_distance,
    predicted_ranges,
    sector,
    segments_in_L,
)


@dataclass(frozen=True)
class PcpResult:
    pcp: float  # in [0, 1]
    n_simulated: int
    n_coupled: int
    simulated_points: np.ndarray  # (n, 2) in L
    coupled: np.ndarray  # (n,) bool
    n_conflicts: int = 0  # real points where the model says free space (see free_space_conflicts)
    n_depth: int = 0  # coupled simulated points behind the entry face (x_P > depth_offset),
    #   stable or not (a real point where a block side or inner face is predicted)


def percentage_of_coupled_points(segments_P: np.ndarray, X_LP: Pose2, angles: np.ndarray,
                                 tree: cKDTree, noise_distance: float,
                                 range_max: float = np.inf, depth_offset: float = 0.02,
                                 stable_only: bool = True, footprint: float = 0.0) -> PcpResult:
    """PCP of the pallet at X_LP against the real points indexed by ``tree``; ``angles`` are
    the scan's beam angles (rad, evenly spaced), ``noise_distance`` the range allowance (m) and
    ``footprint`` the beam's full width (rad, the scanner's beam divergence)."""
    dtheta = beam_spacing(angles)
    angles = angles[sector(segments_P, X_LP, angles, np.ones(len(angles), dtype=bool))]
    rh, hit = predicted_ranges(segments_P, X_LP, angles)
    ok = np.isfinite(rh) & (rh <= range_max)
    a = angles[ok]
    p = np.stack([rh[ok] * np.cos(a), rh[ok] * np.sin(a)], axis=1)
    if len(p) == 0 or tree.n == 0:
        return PcpResult(0.0, 0, 0, p[:0], np.zeros(0, dtype=bool))
    limit = np.hypot(noise_distance, rh[ok] * dtheta)
    d, _ = tree.query(p, k=1, distance_upper_bound=float(limit.max()) + 1e-9)
    coupled = d <= limit
    # a coupled point behind the entry face is depth evidence, stable or not
    n_depth = int((coupled & ((X_LP.inverse() @ p)[:, 0] > depth_offset)).sum())
    stable = np.ones(len(p), dtype=bool)
    if stable_only and dtheta > 0:
        half = max(0.25 * dtheta, 0.5 * footprint)
        _, hl = predicted_ranges(segments_P, X_LP, a - half)
        _, hr = predicted_ranges(segments_P, X_LP, a + half)
        stable = (hl == hit[ok]) & (hr == hit[ok])
    p, coupled = p[stable], coupled[stable]
    if len(p) == 0:
        return PcpResult(0.0, 0, 0, p, coupled, 0, n_depth)
    return PcpResult(float(coupled.mean()), len(p), int(coupled.sum()), p, coupled, 0, n_depth)


def coupled_fractions(designs: list[np.ndarray], X_LP: Pose2, angles: np.ndarray,
                      tree: cKDTree, noise_distance: float, range_max: float = np.inf
                      ) -> list[tuple[float, int]]:
    """(PCP, simulated points) of several block outlines (segments in P each) at one pose,
    every simulated point counted: ``percentage_of_coupled_points(..., stable_only=False)``'s
    figures, with one tree query for all (the finder's first looks at a template pose)."""
    dtheta = beam_spacing(angles)
    every = np.ones(len(angles), dtype=bool)
    pts, lims = [], []
    for segs in designs:
        a = angles[sector(segs, X_LP, angles, every)]
        rh, _ = predicted_ranges(segs, X_LP, a)
        ok = np.isfinite(rh) & (rh <= range_max)
        a, rh = a[ok], rh[ok]
        pts.append(np.stack([rh * np.cos(a), rh * np.sin(a)], axis=1))
        lims.append(np.hypot(noise_distance, rh * dtheta))
    n = [len(p) for p in pts]
    if sum(n) == 0 or tree.n == 0:
        return [(0.0, 0) for _ in designs]
    limit = np.concatenate(lims)
    d, _ = tree.query(np.concatenate(pts), k=1, distance_upper_bound=float(limit.max()) + 1e-9)
    coupled = np.split(d <= limit, np.cumsum(n)[:-1])
    return [(float(c.mean()), len(c)) if len(c) else (0.0, 0) for c in coupled]


def free_space_conflicts(segments_P: np.ndarray, X_LP: Pose2, points_L: np.ndarray,
                         model: PalletModel, band: tuple[float, float, float],
                         distance: float, board_boxes: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the real points that contradict a pallet ``model`` at X_LP, and of those
    that only a grazed board explains.

    Contradicting: inside its footprint from the entry-face plane on (0 < x_P < length -
    distance, |y_P| < width / 2 + distance: the long sides' line included, where a side seen at
    a slant shows what stands between the rows) and farther than ``distance`` from every block
    outline, i.e. in the fork pockets or between blocks, which a pallet leaves empty. The scan
    plane is a height band: at range r it may be as low as ``band[0] - r * band[2]`` and as
    high as ``band[1] + r * band[2]`` (m; band[2] = sin of the largest tilt), and a point within
    ``distance`` of the outline of a board that the band reaches there may be a board hit: it is
    not a conflict but lands in the second mask (it is just as well explained by blocks deeper
    than a pallet's: evidence for neither). ``model`` gives the footprint and, unless
    ``board_boxes`` (k, 6) [x0, x1, y0, y1, z0, z1] in P (m) are given, the boards."""
    n = len(points_L)
    if n == 0:
        return np.zeros(0, dtype=bool), np.zeros(0, dtype=bool)
    p_P = X_LP.inverse() @ points_L
    inside = (p_P[:, 0] > 0.0) & (p_P[:, 0] < model.length - distance) & (
        np.abs(p_P[:, 1]) < model.width / 2 + distance)
    out, boards = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    if not inside.any():
        return out, boards
    idx = np.flatnonzero(inside)
    far = point_segment_distance(points_L[idx], segments_in_L(segments_P, X_LP)) > distance
    idx = idx[far]
    r = np.hypot(points_L[idx, 0], points_L[idx, 1])
    z_lo, z_hi = band[0] - r * band[2], band[1] + r * band[2]
    if len(idx) == 0:
        return out, boards
    on_board = np.zeros(len(idx), dtype=bool)
    if board_boxes is None:
        board_boxes = [(*b.x, *b.y, *b.z) for b in model.boxes if b.kind == "board"]
    boxes = np.asarray(board_boxes, dtype=float).reshape(-1, 6)
    outlines = rectangles_to_segments(boxes[:, :4]).reshape(-1, 4, 2, 2)  # one per board
    for b in range(len(boxes)):
        reach = (boxes[b, 4] <= z_hi) & (boxes[b, 5] >= z_lo)
        if not reach.any():
            continue
        d = point_segment_distance(p_P[idx], outlines[b])
        on_board |= reach & (d <= distance)
    out[idx[~on_board]] = True
    boards[idx[on_board]] = True
    return out, boards


def corridor_points(X_LP: Pose2, points_L: np.ndarray, model: PalletModel, length: float,
                    distance: float) -> np.ndarray:
    """Mask of the real points in the approach corridor of a pallet at X_LP: in front of its
    entry face (-length < x_P < -distance) and within its face width (|y_P| < width / 2):
    where the forks and the truck must pass to dock."""
    if len(points_L) == 0:
        return np.zeros(0, dtype=bool)
    p_P = X_LP.inverse() @ points_L
    return (p_P[:, 0] > -length) & (p_P[:, 0] < -distance) & (
        np.abs(p_P[:, 1]) < model.width / 2)


FACE_END_SLACK = 0.005  # m, the face ends' own tolerance (footprint and block sides)


def face_overrun(X_LP: Pose2, points_L: np.ndarray, model: PalletModel, range_sigma: float,
                 beam_spacing: float) -> int:
    """Real points on the entry-face line (|x_P| < 3 sigma + 1 cm) beyond either end of the
    face by more than the beam spacing at the face (m), the lateral spread of the range noise
    along an oblique beam (3 sigma |sin(view angle)|) and ``FACE_END_SLACK``: a face that
    runs on past the model's is longer than the model or the pose is shifted along it (a
    row-shifted fit that explains the blocks it sees). Returns the larger count of the two
    ends."""
    if len(points_L) == 0:
        return 0
    p_P = X_LP.inverse() @ points_L
    view = float(wrap_angle(X_LP.yaw - np.arctan2(X_LP.y, X_LP.x)))
    margin = beam_spacing + 3 * range_sigma * abs(np.sin(view)) + FACE_END_SLACK
    on = np.abs(p_P[:, 0]) < 3 * range_sigma + 0.01
    y = p_P[on, 1]
    half = model.width / 2
    near = np.abs(y) < half + 0.15
    return int(max(np.sum(near & (y > half + margin)), np.sum(near & (y < -half - margin))))
