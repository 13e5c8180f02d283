"""Keeping obstacles clear: an occupancy of the laser's returns in the odometry frame O and
the check of a plan's swept footprint against it.

Every scan's returns go into O through the odometry pose at the scan's time (X_OL = X_OV *
X_VL) and are kept as occupied cells of ``CELL`` m (at most ``MAX_CELLS``, the newest kept),
each at its returns' centroid: what the laser saw beside the path stays known after it has
left the laser's view (until a beam passes through it, or MEMORY_UNSEEN). A cell is
occupied once returns fell in it in ``MIN_HITS`` scans: a laser's mixed pixels (a beam
grazing an edge returns a range between the edge and the background: seen here 1 m behind a
pallet's rear blocks, in single scans) do not block a plan. A plan is
clear when no occupied cell -- other than those on the target pallet (its outline in the
estimated X_OP, grown by ``TARGET_PAD``) -- lies within the truck's body or fork outline
(their bounding rectangles in V, grown by the margin) at any pose of the rest of the plan and
of the insertion along the pocket axis to the docked pose.
"""

from __future__ import annotations

import numpy as np

from models.frames import Pose2
from models.vehicle import VehicleSpec

CELL = 0.05  # m, occupancy cell
MAX_CELLS = 20000
MIN_HITS = 3  # scans with a return in a cell before it counts as occupied
MEMORY = 4.0  # s a cell is kept after its last return once a beam has passed through it (the
# scan sees it free): the odometry drifts (a gyro bias of 2 mrad/s turns O by 8 mrad in that
# time, 3 cm at 4 m), old cells smear in O
MEMORY_UNSEEN = 30.0  # s a cell no beam passes through is kept (out of the laser's field of
# view, behind it, occluded): held-out bench seed 2123 reversed into a box beside its path 4 s
# after its last return, the cells forgotten while the laser could not see them
TARGET_PAD = 0.12  # m around the target's outline: its own returns, not an obstacle


COLUMNS = 7  # of an occupancy row: cell indices x, y, scans with a return in it, time of the
# last one, returns in it, and their sums of x and y in O (the centroid: a cell stands for its
# returns' mean, not its centre, as PCL's VoxelGrid filter; the centre is up to 3.5 cm off)


def empty_occupancy() -> np.ndarray:
    """An occupancy without cells (0, COLUMNS)."""
    return np.zeros((0, COLUMNS))


def add_scan(cells: np.ndarray, scan, X_VL: Pose2) -> np.ndarray:
    """The occupancy ``cells`` (k, COLUMNS) with the returns of ``scan`` added and the cells
    older than MEMORY dropped (a new array: the caller's state is not changed in place).
    Beyond MAX_CELLS the cells seen least often are dropped."""
    pts_L, _ = scan.points()
    if not len(pts_L) or "X_OV" not in scan.meta:
        return cells
    t = float(scan.stamp)
    X_OL = Pose2.from_array(scan.meta["X_OV"]) @ X_VL
    if len(cells):
        old = cells[:, 3] <= t - MEMORY
        old[old] = (cells[old, 3] <= t - MEMORY_UNSEEN) | _seen_free(cells[old], scan, X_OL)
        cells = cells[~old]
    p_O = X_OL @ pts_L
    keys, inv = np.unique(_cell_keys(np.floor(p_O / CELL)), return_inverse=True)
    inv = inv.ravel()
    new = np.c_[_cell_rows(keys), np.ones(len(keys)), np.full(len(keys), t),
                np.bincount(inv), np.bincount(inv, weights=p_O[:, 0]),
                np.bincount(inv, weights=p_O[:, 1])]
    both = np.concatenate([cells, new]) if len(cells) else new
    keys, inv = np.unique(_cell_keys(both[:, :2]), return_inverse=True)
    inv = inv.ravel()
    last = np.full(len(keys), -np.inf)
    np.maximum.at(last, inv, both[:, 3])
    out = np.c_[_cell_rows(keys), np.bincount(inv, weights=both[:, 2]), last,
                *(np.bincount(inv, weights=both[:, c]) for c in (4, 5, 6))]
    if len(out) > MAX_CELLS:
        out = out[np.argsort(-out[:, 2], kind="stable")[:MAX_CELLS]]
    return out


def _seen_free(cells: np.ndarray, scan, X_OL: Pose2) -> np.ndarray:
    """Whether the scan's beam toward each cell's centroid passed through it (a return, or
    none, beyond the cell by more than CELL): the cell is free now. A cell outside the field
    of view, or behind a nearer return, or on an invalid beam, is not seen."""
    p_L = X_OL.inverse() @ (cells[:, 5:7] / cells[:, 4:5])
    rng = np.hypot(p_L[:, 0], p_L[:, 1])
    k = np.rint((np.arctan2(p_L[:, 1], p_L[:, 0]) - scan.angle_min) / scan.angle_increment)
    ranges = np.asarray(scan.ranges, dtype=float)
    inside = (k >= 0) & (k < len(ranges))
    r = np.where(inside, ranges[np.clip(k, 0, len(ranges) - 1).astype(int)], np.nan)
    with np.errstate(invalid="ignore"):  # (NaN: an invalid beam, not seen)
        return inside & (r > rng + CELL) & (rng < scan.range_max)


_KEY_OFFSET = 1 << 30  # cell indices within +-2^30 (+-5e7 m at 5 cm): keys < 2^63


def _cell_keys(ij: np.ndarray) -> np.ndarray:
    """One int64 per cell (k, 2: float cell indices x, y), ordered as the rows (x, then y):
    a 1-D unique instead of numpy's slower row-wise one, the same cells in the same order."""
    i = ij.astype(np.int64) + _KEY_OFFSET
    return (i[:, 0] << 32) | i[:, 1]


def _cell_rows(keys: np.ndarray) -> np.ndarray:
    """The cell indices (k, 2, float) of :func:`_cell_keys`' keys."""
    return np.c_[(keys >> 32) - _KEY_OFFSET, (keys & 0xFFFFFFFF) - _KEY_OFFSET].astype(float)


def footprint_boxes(spec: VehicleSpec, margin: float) -> list[tuple[str, np.ndarray]]:
    """(name, [x0, x1, y0, y1] in V) of the body and each fork blade, grown by ``margin``."""
    out = []
    for name, poly in [("body", np.asarray(spec.body_outline, dtype=float))] + [
            (f"fork{i}", f) for i, f in enumerate(spec.fork_polygons())]:
        m = margin if name == "body" else 0.5 * margin
        out.append((name, np.array([poly[:, 0].min() - m, poly[:, 0].max() + m,
                                    poly[:, 1].min() - m, poly[:, 1].max() + m])))
    return out


def obstacle_points(cells: np.ndarray, X_OP: Pose2, size: tuple[float, float],
                    centre: np.ndarray, radius: float, pad: float = TARGET_PAD) -> np.ndarray:
    """The returns' centroids (n, 2, in O) of the occupied cells within ``radius`` of
    ``centre`` that are not on the target pallet (length, width ``size`` m, entry face at
    X_OP; its outline grown by ``pad`` m: the estimate's uncertainty)."""
    if not len(cells):
        return np.zeros((0, 2))
    occ = cells[cells[:, 2] >= MIN_HITS]
    p = occ[:, 5:7] / occ[:, 4:5]
    p = p[np.hypot(*(p - centre).T) < radius]
    if not len(p):
        return p
    q = X_OP.inverse() @ p
    length, width = size
    on_target = ((q[:, 0] > -pad) & (q[:, 0] < length + pad)
                 & (np.abs(q[:, 1]) < width / 2 + pad))
    return p[~on_target]


def _inside(points: np.ndarray, poses: np.ndarray,
            boxes: list[tuple[str, np.ndarray]]) -> np.ndarray:
    """(boxes, poses, points) whether each footprint box at each pose (n, 3: x, y, yaw in O)
    holds each point (m, 2): every pose against every point at once, the same arithmetic as
    one pose at a time."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    dx = points[None, :, 0] - poses[:, 0, None]
    dy = points[None, :, 1] - poses[:, 1, None]
    xv, yv = c * dx + s * dy, -s * dx + c * dy
    return np.stack([(xv > x0) & (xv < x1) & (yv > y0) & (yv < y1)
                     for _, (x0, x1, y0, y1) in boxes])


def held(points: np.ndarray, pose: np.ndarray, boxes: list[tuple[str, np.ndarray]]) -> np.ndarray:
    """Which of ``points`` (m, 2, in O) the footprint ``boxes`` at ``pose`` (x, y, yaw) holds."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    return _inside(pts, np.asarray(pose, dtype=float).reshape(1, 3), boxes)[:, 0].any(axis=0)


def first_hit(points: np.ndarray, poses: np.ndarray,
              boxes: list[tuple[str, np.ndarray]]) -> tuple[int, str, np.ndarray] | None:
    """(pose index, part, point) of the first pose (n, 3: x, y, yaw in O) whose footprint
    ``boxes`` holds one of ``points``, or None."""
    if not len(points) or not len(poses):
        return None
    inside = _inside(points, poses, boxes)  # (boxes, poses, points)
    hit = inside.any(axis=2)  # (boxes, poses)
    poses_hit = np.flatnonzero(hit.any(axis=0))
    if not len(poses_hit):
        return None
    k = int(poses_hit[0])
    b = int(np.argmax(hit[:, k]))
    return k, boxes[b][0], points[int(np.argmax(inside[b, k]))]


def swept_poses(traj, tau: float, X_OE: Pose2, X_OD: Pose2, step: float = 0.1) -> np.ndarray:
    """Poses (n, 3) of the rest of a plan (from plan time ``tau``, every ``step`` s; none
    without a plan) and of the straight insertion from the engagement pose X_OE to the docked
    pose X_OD (every ``step`` m)."""
    out = []
    if traj is not None:
        for t in np.arange(min(tau, traj.T), traj.T + 1e-9, step):
            z, _ = traj.reference(float(t))
            out.append(z[:3])
    d = float(np.hypot(X_OD.x - X_OE.x, X_OD.y - X_OE.y))
    for a in np.linspace(0.0, 1.0, max(2, int(np.ceil(d / step)) + 1)):
        out.append([X_OE.x + a * (X_OD.x - X_OE.x), X_OE.y + a * (X_OD.y - X_OE.y),
                    X_OD.yaw])
    return np.array(out, dtype=float)
