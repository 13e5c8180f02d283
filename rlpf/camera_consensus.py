"""Camera consensus of RLPF (the paper's Sections 4 and 5): does the image confirm a pallet
that the laser found with an ambiguous PCP?

Frames: laser frame L (x forward, y left, z up, origin on the scan plane), camera frame C
(OpenCV: z optical axis, x right, y down) at ``camera.X_LC()``, pallet frame P (entry-face centre
on the floor, x into the pockets, y left, z up) at the planar pose ``X_LP``; the floor is the
plane z_L = -laser_height. Pixels (u, v) follow OpenCV (centre of pixel (col j, row i) at
(j, i)); every 3D -> pixel mapping goes through :meth:`models.camera.CameraSpec.project`.

Steps for one candidate:

1. *Camera-LRF image*: the laser points are projected into the image, those outside the
   camera's field of view are dropped (FOV filter) and so are those that the camera cannot see
   because a nearer object hides them (occlusion filter by the coherence of the sequencing
   directions seen from the laser and from the camera: Section 4).
2. *Template*: the edges of the pallet that the camera should see at the laser pose, from the
   box model: the visible faces of the boxes are rasterized far-to-near, each labelled by its
   plane (coplanar faces, e.g. blocks and board ends on the entry face, share a label), and the
   template pixels are where the label changes (face outlines, pocket openings, silhouette).
3. *Edges*: Canny on a region of interest around the template, with the contrast stretched per
   channel (dim light, glare veil), the gradient of the most contrasted channel (saturated
   channels drop out) and thresholds adapted to the region (a percentile of the gradient
   magnitude, floored by a multiple of its noise level): the paper's lighting failures come
   from fixed thresholds.
4. *Chamfer matching*: distance transform of the edge image (OpenCV's 5x5 chamfer mask, the
   paper's integer-weight chamfer distance, in px), truncated at ``truncate_px``; the score of
   equation (1), D = (1/|T|) sum_{t in T} d_I(t), for every translation of the template in a
   +-``search_radius_px`` window around its laser-projected position (cv2.matchTemplate).
   The chamfer is *oriented* (directional chamfer matching): the edges are split into 6
   orientation bins and each template pixel reads the DT of the edges within 45 deg of its
   own orientation, so that the horizontal deck and pocket edges that a block-like cluster
   lacks cannot be matched by its vertical box sides. ``orientation_bins=1`` is the paper's
   plain chamfer (also reported, as ``d_plain_px``).
5. *Gate*: accepted when the best D is at most ``max_chamfer_px`` AND the best position lies
   within ``gate_px`` of the laser's projected pose (the paper's proximity gate, Fig. 11) AND
   the template turned by +-3 deg does not fit clearly better (the camera is sensitive to yaw:
   the sides and the pockets' depth change; it catches laser fits 2-3 deg off) AND the entry
   face, where the image match puts it, looks like one pallet's (:func:`face_contrast`): its
   front blocks and the boards bridging each fork opening are one material. Three boxes of
   different colours, or a candidate straddling two pallets side by side (the background or
   a pallet's side where it puts a block or the boards over an opening), fail it while their
   edges may still match.

Before matching, a candidate is rejected when laser points nearer to the camera than the
pallet cover its image columns (the camera may see that object instead of the pallet), and
template pixels between two clipped (saturated) areas, whose edge cannot be seen whatever is
there, are left out of the score (at least ``min_observable`` of them must remain).

Anything that prevents a sound decision -- no image, wrong shape or dtype, a black or saturated
image or pallet region, a calibration that puts the pallet outside the image -- rejects the
candidate with that reason: the consensus can only turn an ambiguous laser candidate into an
accepted one, never by default.

The checks are the gate functions of :data:`GATES`, run in order on a per-candidate
:class:`CandidateContext`; the first :class:`Rejection` decides, with its typed
:class:`ConsensusReason` (``ConsensusResult.cause``) beside the text (``reason``).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path

import cv2
import numpy as np

from models.camera import CameraSpec, load_camera
from models.errors import InvalidImageError
from models.frames import Pose2
from models.pallet import PalletModel


class ConsensusStatus(StrEnum):
    """The camera's verdict on a candidate; the values are the strings of the JSON outputs."""

    ACCEPT = "accepted"
    REJECT = "rejected"


ACCEPT, REJECT = ConsensusStatus.ACCEPT, ConsensusStatus.REJECT


class ConsensusReason(StrEnum):
    """Which check decided (typed; ``ConsensusResult.reason`` is the text for people)."""

    NO_IMAGE = "no_image"
    INVALID_IMAGE = "invalid_image"  # unreadable file, not an array, wrong dtype/shape/size
    BLACK_IMAGE = "black_image"
    SATURATED_IMAGE = "saturated_image"
    NOT_PROJECTABLE = "not_projectable"  # behind the camera or beyond the lens model's field
    OUTSIDE_IMAGE = "outside_image"  # template + search window not enough inside the image
    TOO_SMALL = "too_small"  # too few template pixels
    OCCLUDED = "occluded"  # nearer laser points in front of the template's columns
    REGION_SATURATED = "region_saturated"
    NO_CONTRAST = "no_contrast"
    UNOBSERVABLE = "unobservable"  # too many template pixels between clipped areas
    TOO_MANY_EDGES = "too_many_edges"
    NO_MATCH = "no_match"  # best D_chamfer above max_chamfer_px
    OFF_GATE = "off_gate"  # best match too far from the laser-projected pose
    NOT_ONE_FACE = "not_one_face"  # entry face unlike one pallet's (face_contrast)
    YAW_DOUBTFUL = "yaw_doubtful"  # a turned template fits clearly better
    CONFIRMED = "confirmed"  # accepted
    NO_CALIBRATION = "no_calibration"  # an image without the camera model / X_LC (finder)
    FAILED = "failed"  # the consensus raised: any failure rejects (finder)


@dataclass(frozen=True)
class Rejection:
    """Why a gate stops a candidate: the typed cause and the text of the result's reason."""

    cause: ConsensusReason
    reason: str


@dataclass(frozen=True)
class ConsensusConfig:
    """Parameters of the camera consensus (pixels unless stated)."""

    search_radius_px: int = 12  # half-size of the translation search window
    gate_px: float = 6.0  # proximity gate: best match to laser-projected pose
    max_chamfer_px: float = 2.0  # accept when the best D_chamfer (eq. 1) is at most this
    truncate_px: float = 8.0  # distances above this count as this (missing edges)
    dt_mask: int = 5  # chamfer mask of cv2.distanceTransform (3 or 5)
    orientation_bins: int = 6  # oriented chamfer: edges match template pixels of their
    #   orientation +-1.5 bins; 1 = the paper's plain chamfer
    roi_margin_px: int = 10  # extra border of the region of interest beyond the window
    min_template_px: int = 40  # a template with fewer edge pixels is too small to judge
    min_in_image: float = 0.97  # fraction of the template (+ window) that must be in the image
    # image sanity (8-bit digital numbers)
    black_p99: float = 12.0  # image whose 99th percentile is below this is black
    saturated_fraction: float = 0.9  # image with more pixels at >= 250 in all channels
    roi_saturated_fraction: float = 0.75  # pallet region with more such pixels
    min_roi_contrast: float = 8.0  # DN, p99 - p1 of the best channel in the region
    # adaptive Canny
    blur_sigma: float = 0.8  # px, Gaussian pre-smoothing
    canny_percentile: float = 80.0  # high threshold: this percentile of the gradient magnitude
    canny_noise_k: float = 4.0  # ... but at least k times the noise level of the gradient
    canny_low_ratio: float = 0.4  # low threshold = ratio * high
    max_edge_fraction: float = 0.30  # a region with more edge pixels cannot be judged
    min_observable: float = 0.6  # fraction of the template's pixels outside clipped areas
    max_occluded: float = 0.1  # fraction of the template's columns behind nearer laser points
    # yaw check: the template turned by these offsets (deg); rejected when one of them fits
    # the image better than the laser's yaw by a relative gain of yaw_min_gain. () to skip.
    yaw_offsets_deg: tuple[float, ...] = (-3.0, 3.0)
    yaw_min_gain: float = 0.12
    max_bridge_contrast: float = 0.35  # fraction of a part of the entry face (a block, the
    #   boards over an opening) unlike the blocks (see face_contrast)

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class CameraLrfPoints:
    """The laser points in the image (Section 4): uv (n, 2) px, and the masks of the FOV and
    occlusion filters (``visible`` implies ``in_fov``)."""

    uv: np.ndarray
    in_fov: np.ndarray
    visible: np.ndarray


@dataclass
class ConsensusResult:
    """The verdict of the camera on one candidate and what it is based on."""

    verdict: ConsensusStatus  # ACCEPT or REJECT
    reason: str
    d_chamfer: float = float("nan")  # px, best eq. (1) score in the window
    d_chamfer_laser: float = float("nan")  # px, score at the laser-projected position
    distance_px: float = float("nan")  # px, best match to laser-projected pose
    laser_uv: tuple[float, float] | None = None  # px, projected pallet frame origin (laser)
    match_uv: tuple[float, float] | None = None  # px, the same point at the best match
    n_template: int = 0
    edge_fraction: float = float("nan")
    canny: tuple[float, float] | None = None
    lrf: dict = field(default_factory=dict)  # counts of the camera-LRF points
    time_ms: float = 0.0
    d_plain: float = float("nan")  # px, plain (orientation-blind) chamfer at the best match
    yaw_offset_deg: float = float("nan")  # deg, yaw of the best image fit minus the laser's
    yaw_scores: dict = field(default_factory=dict)  # D (px) per yaw offset (deg)
    bridge_contrast: float | None = None  # worst part of the entry face, see face_contrast()
    cause: ConsensusReason | None = None  # the deciding check (None: not from consensus())
    # images for the figures (not serialized)
    roi: tuple[int, int, int, int] | None = field(default=None, repr=False)  # u0, v0, w, h
    template: np.ndarray | None = field(default=None, repr=False)  # bool, ROI-sized
    edges: np.ndarray | None = field(default=None, repr=False)
    dt: np.ndarray | None = field(default=None, repr=False)
    score_map: np.ndarray | None = field(default=None, repr=False)
    points: CameraLrfPoints | None = field(default=None, repr=False)

    @property
    def accepted(self) -> bool:
        return self.verdict == ACCEPT

    def to_dict(self) -> dict:
        def f(x):
            return None if x is None or not np.isfinite(x) else round(float(x), 3)

        return {"verdict": str(self.verdict), "reason": self.reason,
                "d_chamfer_px": f(self.d_chamfer), "d_chamfer_laser_px": f(self.d_chamfer_laser),
                "d_plain_px": f(self.d_plain), "yaw_offset_deg": f(self.yaw_offset_deg),
                "yaw_scores": self.yaw_scores, "bridge_contrast": f(self.bridge_contrast),
                "distance_px": f(self.distance_px),
                "laser_uv": None if self.laser_uv is None else [f(v) for v in self.laser_uv],
                "match_uv": None if self.match_uv is None else [f(v) for v in self.match_uv],
                "n_template": self.n_template, "edge_fraction": f(self.edge_fraction),
                "canny": None if self.canny is None else [f(v) for v in self.canny],
                "lrf_points": self.lrf, "time_ms": f(self.time_ms)}


# --------------------------------------------------------------------- images ----------------
from rlpf.image_io import read_image  # noqa: E402, F401 - moved; re-exported here


def check_image(image, camera: CameraSpec, cfg: ConsensusConfig) -> tuple[np.ndarray | None,
                                                                        str]:
    """(RGB uint8 (H, W, 3) image, "") when ``image`` is usable for the camera, else (None,
    the reason). ``image`` may be an array (RGB or grey) or a path to an image file."""
    img, rejection = _check_image(image, camera, cfg)
    return img, "" if rejection is None else rejection.reason


def _check_image(image, camera: CameraSpec, cfg: ConsensusConfig
                 ) -> tuple[np.ndarray | None, Rejection | None]:
    """:func:`check_image` with the typed cause: (image, None) or (None, the rejection)."""
    bad = ConsensusReason.INVALID_IMAGE
    if image is None:
        return None, Rejection(ConsensusReason.NO_IMAGE, "no camera image")
    if isinstance(image, (str, Path)):
        try:
            image = read_image(image)
        except InvalidImageError as e:
            return None, Rejection(bad, str(e))
    if not isinstance(image, np.ndarray):
        return None, Rejection(bad, f"camera image is a {type(image).__name__}, not an array")
    if image.dtype != np.uint8:
        return None, Rejection(bad, f"camera image has dtype {image.dtype}, expected uint8")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        return None, Rejection(bad, f"camera image has shape {image.shape}, expected (H, W, 3)")
    if image.shape[:2] != (camera.height, camera.width):
        return None, Rejection(bad, f"camera image is {image.shape[1]}x{image.shape[0]} but "
                               f"camera {camera.name} is {camera.width}x{camera.height}")
    image = image[:, :, :3]
    sub = np.ascontiguousarray(image[::8, ::8])
    hist = cv2.calcHist([sub.reshape(-1, 1)], [0], None, [256], [0, 256]).ravel()
    if float(np.searchsorted(np.cumsum(hist), 0.99 * hist.sum())) < cfg.black_p99:
        return None, Rejection(ConsensusReason.BLACK_IMAGE,
                               "black camera image (no light or lens covered)")
    if float(np.mean(channel_min(sub) >= 250)) > cfg.saturated_fraction:
        return None, Rejection(ConsensusReason.SATURATED_IMAGE, "saturated camera image")
    return image, None


def channel_min(rgb: np.ndarray) -> np.ndarray:
    """Per-pixel minimum over the channels of an (H, W, C) image (numpy's reduction over a
    short last axis is several times slower)."""
    out = rgb[:, :, 0]
    for ch in range(1, rgb.shape[2]):
        out = np.minimum(out, rgb[:, :, ch])
    return out


# --------------------------------------------------------------------- camera-LRF image -------
def lrf_points_3d(p_LQ: np.ndarray) -> np.ndarray:
    """Scan points (n, 2) in L to 3D points (n, 3) on the scan plane z_L = 0 (m)."""
    p = np.asarray(p_LQ, dtype=float).reshape(-1, 2)
    return np.concatenate([p, np.zeros((len(p), 1))], axis=1)


def occlusion_filter(camera: CameraSpec, p_LQ: np.ndarray) -> np.ndarray:
    """Mask (n,) of the scan points (n, 2) in L, given in beam order (counter-clockwise), that
    the camera can see: a pair of points whose order as seen from the camera's centre is the
    opposite of the laser's is a point hidden behind a nearer one (Section 4): the farther of
    the two (from the camera) is hidden. Bearings from the camera are taken about the vertical
    through its optical centre, in the scan plane."""
    p = np.asarray(p_LQ, dtype=float).reshape(-1, 2)
    n = len(p)
    if n < 2:
        return np.ones(n, dtype=bool)
    c = np.asarray(camera.xyz_LC[:2], dtype=float)
    d = p - c
    b_L = np.unwrap(np.arctan2(p[:, 1], p[:, 0]))
    b_C = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    r_C = np.hypot(d[:, 0], d[:, 1])
    # points are in laser order; pairs (i < j) with b_C[j] < b_C[i] are incoherent
    visible = np.ones(n, dtype=bool)
    order = np.argsort(b_L, kind="stable")
    bC, rC = b_C[order], r_C[order]
    # only nearby pairs can flip (baseline of cm): compare within a band of neighbours in
    # bearing; 64 neighbours on each side covers 32 deg of a 0.5 deg scanner
    k = min(64, n - 1)
    for s in range(1, k + 1):
        inc = bC[s:] < bC[:-s] - 1e-9  # pair (i, i + s) incoherent
        if not inc.any():
            continue
        i = np.flatnonzero(inc)
        j = i + s
        far_i = rC[i] > rC[j]
        visible[order[i[far_i]]] = False
        visible[order[j[~far_i]]] = False
    return visible


def camera_lrf_points(camera: CameraSpec, p_LQ: np.ndarray) -> CameraLrfPoints:
    """Project the scan points (n, 2) in L (beam order) into the image with the FOV and the
    occlusion filters of Section 4."""
    uv, ok = camera.project(lrf_points_3d(p_LQ))
    in_fov = ok & camera.in_image(uv)
    visible = in_fov & occlusion_filter(camera, p_LQ)
    return CameraLrfPoints(uv, in_fov, visible)


def occluded_columns(camera: CameraSpec, pts: CameraLrfPoints, p_LQ: np.ndarray,
                     template: np.ndarray, roi: tuple[int, int, int, int], X_LP: Pose2,
                     laser_height: float, margin: float = 0.3) -> float:
    """Fraction of the template's image columns in front of which the laser sees an object
    nearer to the camera (by more than ``margin`` m) than the pallet's entry face: the camera
    may see that object instead of the pallet, whose image cannot then confirm it."""
    cols = np.flatnonzero(template.any(axis=0)) + roi[0]
    if len(cols) == 0 or not pts.in_fov.any():
        return 0.0
    p_LC = np.asarray(camera.xyz_LC[:2], dtype=float)
    face = X_LP @ np.array([[0.0, -0.5], [0.0, 0.5], [0.0, 0.0]])  # entry face (m)
    d_face = float(np.min(np.linalg.norm(face - p_LC, axis=1)))
    p = np.asarray(p_LQ, dtype=float).reshape(-1, 2)
    near = pts.in_fov & (np.linalg.norm(p - p_LC, axis=1) < d_face - margin)
    if not near.any():
        return 0.0
    u = np.sort(pts.uv[near, 0])
    k = np.clip(np.searchsorted(u, cols), 1, len(u) - 1) if len(u) > 1 else np.zeros(
        len(cols), int)
    gap = np.minimum(np.abs(u[k] - cols), np.abs(u[np.maximum(k - 1, 0)] - cols))
    return float(np.mean(gap <= 2.0))


# --------------------------------------------------------------------- template ---------------
_FACES = (  # (axis, side): outward normal +-x, +-y, +-z of a box
    (0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1))


def _face_polygon_P(b, axis: int, side: int, k: int) -> np.ndarray:
    """Boundary of one face of a box (in P), sampled with k points per edge (k*4, 3)."""
    lims = [b.x, b.y, b.z]
    a1, a2 = [a for a in range(3) if a != axis]
    (p0, p1), (q0, q1) = lims[a1], lims[a2]
    t = np.linspace(0.0, 1.0, k, endpoint=False)
    uv = np.concatenate([np.stack([p0 + (p1 - p0) * t, np.full(k, q0)], 1),
                         np.stack([np.full(k, p1), q0 + (q1 - q0) * t], 1),
                         np.stack([p1 - (p1 - p0) * t, np.full(k, q1)], 1),
                         np.stack([np.full(k, p0), q1 - (q1 - q0) * t], 1)])
    out = np.zeros((len(uv), 3))
    out[:, axis] = lims[axis][side]
    out[:, a1], out[:, a2] = uv[:, 0], uv[:, 1]
    return out


def P_to_L(p_PQ: np.ndarray, X_LP: Pose2, laser_height: float) -> np.ndarray:
    """Points (n, 3) in the pallet frame P (on the floor) to L (m)."""
    p = np.asarray(p_PQ, dtype=float).reshape(-1, 3)
    xy = X_LP @ p[:, :2]
    return np.concatenate([xy, p[:, 2:3] - laser_height], axis=1)


@functools.lru_cache(maxsize=32)
def _model_faces(model: PalletModel, samples: int):
    """Every box face of a model in P: centres (f, 3), outward normals (f, 3), plane labels
    (f,) and boundary polygons (f, 4 * samples, 3) (m)."""
    centres, normals, keys, polys = [], [], [], []
    for b in model.boxes:
        lims = [b.x, b.y, b.z]
        c_P = np.array([sum(v) / 2 for v in lims])
        for axis, side in _FACES:
            n_P = np.zeros(3)
            n_P[axis] = 1.0 if side else -1.0
            f_P = c_P.copy()
            f_P[axis] = lims[axis][side]
            centres.append(f_P)
            normals.append(n_P)
            keys.append((axis, side, int(round(lims[axis][side] / 0.005))))
            polys.append(_face_polygon_P(b, axis, side, samples))
    ids: dict = {}
    labels = np.array([ids.setdefault(k, len(ids) + 1) for k in keys])
    return np.array(centres), np.array(normals), labels, np.array(polys)


def visible_faces_L(camera: CameraSpec, model: PalletModel, X_LP: Pose2, laser_height: float,
                    samples: int = 4) -> tuple[list[int], np.ndarray]:
    """The faces of the pallet's boxes that face the camera, far to near: their plane labels
    (coplanar faces share one) and their boundary polygons (k, 4 * samples, 3) in L (m)."""
    p_LC = np.asarray(camera.xyz_LC, dtype=float)
    c_P, n_P, labels, polys_P = _model_faces(model, samples)
    f_L = P_to_L(c_P, X_LP, laser_height)
    n_L = np.concatenate([X_LP.transform_dirs(n_P[:, :2]), n_P[:, 2:]], axis=1)
    dist = np.linalg.norm(p_LC - f_L, axis=1)
    facing = np.einsum("ij,ij->i", n_L, p_LC - f_L) > 1e-6
    keep = [i for i in np.argsort(-dist) if facing[i]]
    polys = P_to_L(polys_P[keep].reshape(-1, 3), X_LP, laser_height).reshape(
        len(keep), polys_P.shape[1], 3)
    return [int(labels[i]) for i in keep], polys


def pallet_face_polygons(camera: CameraSpec, model: PalletModel, X_LP: Pose2,
                         laser_height: float, samples: int = 4):
    """The faces of the pallet's boxes that face the camera, far to near, projected: a list of
    (label, uv polygon (m, 2) px). None if any vertex cannot be projected (behind the camera or
    outside the lens model's field)."""
    labels, polys = visible_faces_L(camera, model, X_LP, laser_height, samples)
    if not labels:
        return None
    uv, ok = camera.project(polys.reshape(-1, 3))
    return _split_polygons(labels, uv, ok, polys.shape[1])


def _split_polygons(labels: list[int], uv: np.ndarray, ok: np.ndarray, m: int):
    if not labels or not ok.all():
        return None
    return [(lab, uv[k * m:(k + 1) * m]) for k, lab in enumerate(labels)]


@functools.lru_cache(maxsize=32)
def face_parts_P(model: PalletModel, laser_height: float) -> tuple[tuple, tuple]:
    """The parts of the entry face x_P = 0 that the camera checks, as rectangles (y0, y1, z0,
    z1) in P (m): the front blocks, and for each fork opening the boards of the entry face
    that bridge it (the parts of those boards within the opening's width: for an EPAL's 800
    face the cross board and the ends of the deck boards above the opening, not the gaps
    between deck boards; for its 1200 face the deck board above and the bottom board below).
    Returns (blocks, bridges), bridges a tuple (one per opening) of tuples of rectangles."""
    boxes = model.front_face_boxes()
    blocks = tuple((b.y[0], b.y[1], b.z[0], b.z[1]) for b in boxes if b.kind == "block")
    boards = [b for b in boxes if b.kind != "block"]
    bridges = []
    for y0, y1 in model.pockets(laser_height):
        rects = tuple((max(b.y[0], y0), min(b.y[1], y1), b.z[0], b.z[1]) for b in boards
                      if min(b.y[1], y1) - max(b.y[0], y0) > 1e-3)
        if rects:
            bridges.append(rects)
    return blocks, tuple(bridges)


@functools.lru_cache(maxsize=32)
def _face_part_polygons_P(model: PalletModel, laser_height: float) -> np.ndarray:
    blocks, bridges = face_parts_P(model, laser_height)
    return rect_polygons_P(list(blocks) + [r for br in bridges for r in br])


def rect_polygons_P(rects, k: int = 4) -> np.ndarray:
    """Boundaries (n, 4k, 3) in P (m) of rectangles (y0, y1, z0, z1) on the entry face x_P =
    0, k points per side."""
    t = np.linspace(0.0, 1.0, k, endpoint=False)
    out = []
    for y0, y1, z0, z1 in rects:
        yz = np.concatenate([np.stack([y0 + (y1 - y0) * t, np.full(k, z0)], 1),
                             np.stack([np.full(k, y1), z0 + (z1 - z0) * t], 1),
                             np.stack([y1 - (y1 - y0) * t, np.full(k, z1)], 1),
                             np.stack([np.full(k, y0), z1 - (z1 - z0) * t], 1)])
        out.append(np.concatenate([np.zeros((len(yz), 1)), yz], axis=1))
    return np.array(out).reshape(len(out), 4 * k, 3)  # (0, 4k, 3) without rectangles


def face_contrast(crop: np.ndarray, front: np.ndarray, parts: list[list[np.ndarray]],
                  n_blocks: int, origin: tuple[float, float], tol: float = 0.3,
                  min_px: int = 12, min_thick: int = 6) -> tuple[float | None, str]:
    """Does the entry face look like one pallet? The fraction of the pixels of a part of the
    entry face whose colour is unlike the front blocks', for the worst part: each front block
    and the boards bridging each fork opening (:func:`face_parts_P`). A pallet's blocks and
    boards are the same material; block-like objects of different colours, or three boxes, or a
    candidate straddling two pallets side by side (the background, or a pallet's side, where
    it puts a block or the boards over an opening) are not.

    ``parts``: per part, its polygons (px, image coordinates), the first ``n_blocks`` the
    blocks; ``front`` (bool, ``crop``-sized): where the camera sees the entry face (the
    template's label); ``origin``: image coordinates of the crop's pixel (0, 0). The
    reference colour is the per-channel median of the blocks' medians (one odd block cannot
    set it); a pixel is unlike when a channel differs from it by more than ``tol`` (relative,
    reference level >= 20 DN), the tolerance raised to 1.25x the 95th percentile of each
    block's differences to its own median, for the most uniform block (grain, shading, noise
    in dim light: the material's own texture sets the bar, not a block that is in fact
    something else). A part's pixels are those of its polygons inside ``front``, 2 px from
    its sides and 1 px from its top and bottom; parts with fewer than ``min_px`` such pixels,
    or fewer than ``min_thick`` pixels 2 px from every side (thinner than 5 px: board ends
    far away, blocks seen obliquely), are not judged. Returns (fraction, which part) or
    (None, "") when no block can be judged."""
    h, w = front.shape
    off = np.asarray(origin, dtype=float)
    lab = np.zeros((h, w), np.uint8)  # part k + 1 (parts do not overlap on the face)
    for k, polys in enumerate(parts):
        cv2.fillPoly(lab, [np.round((uv - off) * 16).astype(np.int32) for uv in polys],
                     k + 1, cv2.LINE_8, shift=4)
    # the interior of each part: 2 px from its sides, 1 px from its top and bottom (a faint
    # misregistration of the laser pose moves the image of a face seen obliquely sideways)
    k35, k55 = np.ones((3, 5), np.uint8), np.ones((5, 5), np.uint8)
    inner = (cv2.erode(lab, k35) == cv2.dilate(lab, k35)) & front
    # a part thinner than 5 px in the image (a 22 mm board end is 3 px at 4 m; a block seen
    # obliquely) is mostly outline, whose pixels mix colours and move with a pixel of
    # misregistration: it is not judged
    thick = np.bincount(lab[(cv2.erode(lab, k55) == cv2.dilate(lab, k55)) & front],
                        minlength=len(parts) + 1)[1:]
    lab = np.where(inner, lab, 0)
    idx = np.flatnonzero(lab)
    which_part = lab.ravel()[idx]
    pix = crop.reshape(-1, crop.shape[2])[idx].astype(np.float32)
    groups = [pix[which_part == k + 1] for k in range(len(parts))]
    judged = [len(g) >= min_px and thick[k] >= min_thick for k, g in enumerate(groups)]
    blocks = [g for g, j in zip(groups[:n_blocks], judged, strict=False) if j]
    if not blocks:
        return None, ""
    meds = [np.median(g, axis=0) for g in blocks]
    ref = np.median(np.array(meds), axis=0)
    own = [float(np.percentile(np.max(np.abs(g - m) / np.maximum(m, 20.0), axis=1), 95))
           for g, m in zip(blocks, meds, strict=True)]
    tol = max(tol, 1.25 * min(own))
    unlike_px = np.max(np.abs(pix - ref) / np.maximum(ref, 20.0), axis=1) > tol
    worst, which = None, ""
    for k in range(len(groups)):
        if not judged[k]:
            continue
        unlike = float(np.mean(unlike_px[which_part == k + 1]))
        if worst is None or unlike > worst:
            worst = unlike
            which = (f"front block {k + 1}" if k < n_blocks
                     else f"the boards over fork opening {k - n_blocks + 1}")
    return worst, which


def _front_label(model: PalletModel) -> int:
    """Label of the entry-face plane x_P = 0 in the template's label images."""
    _, _, labels, _ = _model_faces(model, 4)
    keys = _model_face_keys(model)
    return int(labels[keys.index((0, 0, 0))]) if (0, 0, 0) in keys else -1


@functools.lru_cache(maxsize=32)
def _model_face_keys(model: PalletModel) -> list:
    return [(axis, side, int(round([b.x, b.y, b.z][axis][side] / 0.005)))
            for b in model.boxes for axis, side in _FACES]


def rasterize_labels(polys, roi: tuple[int, int, int, int]) -> np.ndarray:
    """Label image (h, w) int32 of the ROI (u0, v0, w, h): later polygons over earlier ones."""
    u0, v0, w, h = roi
    lab = np.zeros((h, w), np.int32)
    if not polys:
        return lab
    pts = np.round((np.stack([uv for _, uv in polys]) - [u0, v0]) * 16).astype(np.int32)
    for (label, _), q in zip(polys, pts, strict=True):
        cv2.fillPoly(lab, [q], int(label), cv2.LINE_8, shift=4)
    return lab


def template_from_labels(lab: np.ndarray) -> np.ndarray:
    """Edge template (bool, same shape): pixels whose label differs from the pixel on their
    left or above (a one-pixel outline of every labelled region)."""
    t = np.zeros(lab.shape, bool)
    t[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    t[1:, :] |= lab[1:, :] != lab[:-1, :]
    return t


# --------------------------------------------------------------------- edges and DT -----------
def edge_image(rgb: np.ndarray, cfg: ConsensusConfig,
               valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray,
                                                         tuple[float, float]]:
    """Canny edges (uint8 0/255) of an RGB region, the orientation (rad, [0, pi)) of the
    gradient at the edge pixels (0 elsewhere), and the thresholds, adapted to the region: per
    channel contrast stretch (1st-99th percentile), the gradient of the channel with the
    largest magnitude at each pixel, high threshold = max(percentile, noise floor), low =
    ratio * high. The statistics use only the ``valid`` pixels (bool mask; e.g. not saturated:
    clipped areas have no gradient and would pull the thresholds down to the texture of the
    rest)."""
    lo, hi = _percentiles(rgb, (1.0, 99.0))
    f = rgb.astype(np.float32)
    f -= lo
    f *= 255.0 / np.maximum(hi - lo, cfg.min_roi_contrast)
    if cfg.blur_sigma > 0:
        f = cv2.GaussianBlur(f, (0, 0), cfg.blur_sigma)
    dx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
    dy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
    # per pixel, the gradient of the channel with the largest magnitude (cv2.copyTo: numpy's
    # masked selections are an order of magnitude slower on such random masks)
    xs, ys = cv2.split(dx), cv2.split(dy)
    gx, gy = xs[0], ys[0]
    best = cv2.magnitude(gx, gy)
    for a, b in zip(xs[1:], ys[1:], strict=True):
        m = cv2.magnitude(a, b)
        sel = cv2.compare(m, best, cv2.CMP_GT)
        cv2.copyTo(a, sel, gx)
        cv2.copyTo(b, sel, gy)
        best = cv2.max(best, m)
    sub = best[::2, ::2]
    sub = sub[valid[::2, ::2]] if valid is not None else sub.ravel()
    if sub.size < 16:
        sub = best.ravel()
    q50, qh = np.percentile(sub, (50.0, cfg.canny_percentile))
    noise = float(q50) / 1.1774  # Rayleigh median: sigma of a gradient component
    high = max(float(qh), cfg.canny_noise_k * noise, 8.0)
    low = cfg.canny_low_ratio * high
    gx16 = np.clip(gx, -32767, 32767).astype(np.int16)
    gy16 = np.clip(gy, -32767, 32767).astype(np.int16)
    edges = cv2.Canny(gx16, gy16, low, high, L2gradient=True)
    theta = np.zeros(edges.shape, np.float32)
    e = edges > 0
    theta[e] = np.mod(np.arctan2(gy[e], gx[e]), np.pi)
    return edges, theta, (low, high)


def _percentiles(rgb: np.ndarray, qs: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel percentiles (DN) of a uint8 image region, from its histograms."""
    lo, hi = np.zeros(rgb.shape[2], np.float32), np.zeros(rgb.shape[2], np.float32)
    for ch in range(rgb.shape[2]):
        h = cv2.calcHist([rgb], [ch], None, [256], [0, 256])
        c = np.cumsum(h.ravel()) / max(float(h.sum()), 1.0)
        lo[ch] = float(np.searchsorted(c, qs[0] / 100.0))
        hi[ch] = float(np.searchsorted(c, qs[1] / 100.0))
    return lo, hi


def chamfer_dt(edges: np.ndarray, cfg: ConsensusConfig) -> np.ndarray:
    """Chamfer distance transform (float32 px) of an edge image: distance of every pixel to
    the nearest edge pixel, integer-weight chamfer mask, truncated at ``truncate_px``."""
    return _dt_of_zeros(np.where(edges > 0, 0, 255).astype(np.uint8), cfg)


def _dt_of_zeros(src: np.ndarray, cfg: ConsensusConfig) -> np.ndarray:
    """Truncated chamfer DT of the zero pixels of a uint8 image."""
    mask = cv2.DIST_MASK_5 if cfg.dt_mask == 5 else cv2.DIST_MASK_3
    dt = cv2.distanceTransform(src, cv2.DIST_L2, mask)
    return cv2.min(dt, float(cfg.truncate_px))


def orientation_bins(theta: np.ndarray, n: int) -> np.ndarray:
    """Bin index (0..n-1) of orientations theta (rad, modulo pi), bins centred on k pi / n."""
    return (np.floor(np.mod(theta, np.pi) / (np.pi / n) + 0.5).astype(np.int32)) % n


def oriented_dts(edges: np.ndarray, theta: np.ndarray, cfg: ConsensusConfig) -> list[np.ndarray]:
    """One chamfer DT per orientation bin: the distance to the nearest edge pixel whose
    gradient orientation is in that bin or a neighbouring one (+-1.5 bins, 45 deg for 6
    bins). Edge polarity is ignored (a pallet may be darker or brighter than its
    background)."""
    n = cfg.orientation_bins
    e = edges > 0
    b = np.full(edges.shape, 255, np.uint8)
    b[e] = orientation_bins(theta[e], n)
    out = []
    for k in range(n):
        lut = np.full(256, 255, np.uint8)
        lut[[(k - 1) % n, k, (k + 1) % n]] = 0
        out.append(_dt_of_zeros(cv2.LUT(b, lut), cfg))
    return out


def plain_dt(dts: list[np.ndarray]) -> np.ndarray:
    """The orientation-blind DT from the oriented ones: bins 0, 3, 6... with their neighbours
    cover every edge, and the distance to a union of edge sets is the minimum of the
    distances to each."""
    out = dts[0]
    for k in range(3, len(dts), 3):
        out = cv2.min(out, dts[k])
    return out


def template_orientation(template: np.ndarray) -> np.ndarray:
    """Normal orientation (rad, [0, pi)) of the template's outline at each of its pixels (0
    elsewhere), from the structure tensor of the outline image (smoothed over ~2 px)."""
    out = np.zeros(template.shape, np.float32)
    vv, uu = np.nonzero(template)
    if not len(vv):
        return out
    # only the template's bounding box (+ the filters' reach) matters
    m = 6
    v0, u0 = max(int(vv.min()) - m, 0), max(int(uu.min()) - m, 0)
    v1, u1 = int(vv.max()) + m + 1, int(uu.max()) + m + 1
    t = template[v0:v1, u0:u1].astype(np.float32)
    gx = cv2.Sobel(t, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(t, cv2.CV_32F, 0, 1, ksize=3)
    jxx = cv2.GaussianBlur(gx * gx, (0, 0), 1.5)
    jyy = cv2.GaussianBlur(gy * gy, (0, 0), 1.5)
    jxy = cv2.GaussianBlur(gx * gy, (0, 0), 1.5)
    # the outline's gradient is across the line: the tensor's major axis is the normal
    i, j = vv - v0, uu - u0
    out[vv, uu] = np.mod(0.5 * np.arctan2(2 * jxy[i, j], jxx[i, j] - jyy[i, j]), np.pi)
    return out


def split_by_orientation(template: np.ndarray, n: int) -> list[np.ndarray]:
    """The template's pixels split into n masks by the orientation bin of their normal."""
    m = template.astype(bool)
    b = np.full(m.shape, -1, np.int32)
    b[m] = orientation_bins(template_orientation(template)[m], n)
    return [b == k for k in range(n)]


def chamfer_score(dt: np.ndarray, template: np.ndarray, du: int = 0, dv: int = 0) -> float:
    """Equation (1): mean DT value under the template pixels (bool mask, DT-sized) shifted by
    (du, dv) px; pixels shifted outside the DT count as the truncation distance."""
    v, u = np.nonzero(template)
    u, v = u + du, v + dv
    inside = (u >= 0) & (u < dt.shape[1]) & (v >= 0) & (v < dt.shape[0])
    d = np.full(len(u), float(dt.max()))
    d[inside] = dt[v[inside], u[inside]]
    return float(d.mean()) if len(d) else float("nan")


def chamfer_map(dt: np.ndarray, template: np.ndarray, box: tuple[int, int, int, int],
                radius: int) -> np.ndarray:
    """D_chamfer (2r+1, 2r+1) for every shift (dv, du) in [-r, r]^2 of the template's pixels
    inside ``box`` = (u0, v0, w, h) of the DT image (which must hold the box grown by r)."""
    return oriented_chamfer_map([dt], [template], box, radius)


def oriented_chamfer_map(dts: list[np.ndarray], templates: list[np.ndarray],
                         box: tuple[int, int, int, int], radius: int) -> np.ndarray:
    """Equation (1) with the template split by orientation: D = (1/|T|) sum_k sum_{t in T_k}
    d_k(t), each template pixel reading the DT of its own orientation bin; (2r+1, 2r+1) for
    every shift in [-r, r]^2 (cv2.matchTemplate correlation of the masks with the DTs)."""
    u0, v0, w, h = box
    acc = np.zeros((2 * radius + 1, 2 * radius + 1), np.float32)
    n = 0.0
    for dt, t in zip(dts, templates, strict=True):
        tpl = t[v0:v0 + h, u0:u0 + w]
        if not tpl.any():
            continue
        tpl = tpl.astype(np.float32)
        n += float(cv2.sumElems(tpl)[0])
        img = dt[v0 - radius:v0 + h + radius, u0 - radius:u0 + w + radius]
        acc += cv2.matchTemplate(img, tpl, cv2.TM_CCORR)
    return acc / max(n, 1.0)


class SparseChamfer:
    """Equation (1) for a few shifts of one template by direct look-up (cheaper than
    cv2.matchTemplate for small windows): the oriented DTs stacked and padded by ``pad`` px
    with the truncation distance, so that any shift up to ``pad`` reads inside."""

    def __init__(self, dts: list[np.ndarray], pad: int, fill: float) -> None:
        self.h, self.w = dts[0].shape[0] + 2 * pad, dts[0].shape[1] + 2 * pad
        self.pad = pad
        self.flat = np.stack([cv2.copyMakeBorder(d, pad, pad, pad, pad, cv2.BORDER_CONSTANT,
                                                 value=fill) for d in dts]).ravel()

    def scores(self, bins: np.ndarray, v: np.ndarray, u: np.ndarray, centre: tuple[int, int],
               radius: int) -> np.ndarray:
        """D (2r+1, 2r+1) of the template pixels (v, u) (DT coordinates) of orientation bins
        ``bins``, for the shifts (dv, du) within ``radius`` of ``centre`` = (du, dv)."""
        if not len(v):
            return np.full((2 * radius + 1, 2 * radius + 1), np.inf)
        s = np.arange(-radius, radius + 1)
        off = ((s[:, None] + centre[1]) * self.w + (s[None, :] + centre[0])).ravel()
        idx = bins * (self.h * self.w) + (v + self.pad) * self.w + (u + self.pad)
        vals = self.flat[idx[:, None] + off[None, :]]
        return vals.mean(axis=0).reshape(2 * radius + 1, 2 * radius + 1)


# --------------------------------------------------------------------- the consensus ----------
@functools.lru_cache(maxsize=8)
def _load_camera_cached(name: str) -> CameraSpec:
    return load_camera(name)


def as_camera(camera) -> CameraSpec:
    """A CameraSpec from a spec, a catalogue name or a YAML path."""
    if isinstance(camera, CameraSpec):
        return camera
    return _load_camera_cached(str(camera))


@dataclass
class PreparedImage:
    """The per-image work of the consensus, shared by every candidate of one image: the
    checked image (or why it cannot be used) and the camera-LRF points (Section 4)."""

    camera: CameraSpec
    image: np.ndarray | None
    why: str
    points_L: np.ndarray  # (n, 2) scan points in L, beam order
    points: CameraLrfPoints | None
    lrf: dict
    cause: ConsensusReason | None = None  # typed ``why`` (None: the image is usable)


def prepare_image(image, camera: CameraSpec | str, points_L: np.ndarray | None = None,
                  cfg: ConsensusConfig | None = None) -> PreparedImage:
    """Check the image and project the scan points once for all the candidates of a scan
    (pass the result to :func:`consensus` as its ``image``)."""
    cfg = cfg or ConsensusConfig()
    cam = as_camera(camera)
    img, rejection = _check_image(image, cam, cfg)
    p_L = np.asarray(points_L, dtype=float).reshape(-1, 2) if points_L is not None else (
        np.zeros((0, 2)))
    pts, lrf = None, {}
    if len(p_L):
        uv, ok = cam.project(lrf_points_3d(p_L))
        in_fov = ok & cam.in_image(uv)
        # only points the camera can see can be hidden (and hide others): the filter runs on
        # the points in front of the camera within its horizontal field (+ a margin)
        near = ok & (uv[:, 0] > -0.25 * cam.width) & (uv[:, 0] < 1.25 * cam.width)
        visible = np.zeros(len(p_L), bool)
        visible[near] = occlusion_filter(cam, p_L[near])
        pts = CameraLrfPoints(uv, in_fov, in_fov & visible)
        lrf = {"total": int(len(p_L)), "in_fov": int(in_fov.sum()),
               "visible": int(pts.visible.sum())}
    if rejection is None:
        return PreparedImage(cam, img, "", p_L, pts, lrf)
    return PreparedImage(cam, img, rejection.reason, p_L, pts, lrf, rejection.cause)


@dataclass
class CandidateView:
    """One candidate projected into the image (px, OpenCV image coordinates)."""

    variants: list  # per pose (the laser's, then each of cfg.yaw_offsets_deg): the visible
    #   faces [(label, uv polygon (m, 2))] far to near, or None if one cannot be projected
    laser_uv: tuple[float, float]  # the pallet frame's origin
    parts_uv: np.ndarray  # (k, 16, 2) the entry-face parts of face_parts_P, blocks first
    parts_ok: bool  # there are parts and every vertex of them projects
    bbox: tuple | None  # u0, v0, u1, v1: integer box around the laser-pose template (None
    #   when it cannot be projected)


def project_candidate(cam: CameraSpec, model: PalletModel, X_LP: Pose2, laser_height: float,
                      cfg: ConsensusConfig) -> CandidateView:
    """One projection of everything (a single ``cam.project`` call): the pallet frame's
    origin, the template's faces at the laser pose ``X_LP`` (in L; scan plane ``laser_height``
    m above the floor) and at the yaw check's offsets, and the parts of the entry face."""
    poses = [X_LP] + [Pose2(X_LP.x, X_LP.y, X_LP.yaw + np.radians(d))
                      for d in cfg.yaw_offsets_deg]
    faces = [visible_faces_L(cam, model, X, laser_height) for X in poses]
    rect_P = _face_part_polygons_P(model, laser_height)
    chunks = [P_to_L(np.zeros(3), X_LP, laser_height), P_to_L(rect_P.reshape(-1, 3), X_LP,
                                                              laser_height)]
    chunks += [f[1].reshape(-1, 3) for f in faces]
    uv_all, ok_all = cam.project(np.concatenate(chunks))
    sizes = np.cumsum([0] + [len(q) for q in chunks])
    cut = [(uv_all[a:b], ok_all[a:b]) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    variants = [_split_polygons(f[0], uv, ok, f[1].shape[1] if len(f[0]) else 0)
                for f, (uv, ok) in zip(faces, cut[2:], strict=True)]
    bbox = None
    if variants[0] is not None:
        allp = np.concatenate([uv for _, uv in variants[0]])
        bu0, bv0 = np.floor(allp.min(axis=0)).astype(int) - 1
        bu1, bv1 = np.ceil(allp.max(axis=0)).astype(int) + 2
        bbox = (bu0, bv0, bu1, bv1)
    o_uv = cut[0][0]
    return CandidateView(variants, (float(o_uv[0, 0]), float(o_uv[0, 1])),
                         cut[1][0].reshape(len(rect_P), 16, 2),
                         bool(len(rect_P)) and bool(cut[1][1].all()), bbox)


@dataclass
class TemplateMatch:
    """The best translation of the template in the search window (px, ROI coordinates)."""

    dts: list[np.ndarray]  # the oriented chamfer DTs of the ROI's edges (one if plain)
    in_box: np.ndarray  # bool, ROI-sized: the template's box shrunk to keep +-r in the ROI
    du: int  # shift of the best match from the laser-projected pose
    dv: int


@dataclass
class CandidateContext:
    """One candidate on its way through the gates: its inputs, the result so far (``res``,
    what a rejection returns) and what earlier gates computed for later ones."""

    cam: CameraSpec
    model: PalletModel
    X_LP: Pose2  # candidate pose in L
    laser_height: float  # m, scan plane above the floor
    cfg: ConsensusConfig
    prep: PreparedImage
    keep_images: bool
    res: ConsensusResult
    view: CandidateView | None = None  # gate_projection
    roi: tuple[int, int, int, int] | None = None  # u0, v0, w, h px; gate_template_size
    labels: np.ndarray | None = None  # int32 ROI-sized face labels at the laser pose
    tpl: np.ndarray | None = None  # bool ROI-sized template (observable pixels only)
    crop: np.ndarray | None = None  # RGB uint8 ROI of the image; gate_region_saturated
    clipped: np.ndarray | None = None  # bool ROI-sized, saturated in every channel
    blind: np.ndarray | None = None  # bool ROI-sized, between clipped areas; gate_observable
    match: TemplateMatch | None = None  # match_template


Gate = Callable[[CandidateContext], Rejection | None]


def gate_image(ctx: CandidateContext) -> Rejection | None:
    """The image is usable (checked once per image by :func:`prepare_image`)."""
    if ctx.prep.image is None:
        return Rejection(ctx.prep.cause or ConsensusReason.INVALID_IMAGE, ctx.prep.why)
    return None


def gate_projection(ctx: CandidateContext) -> Rejection | None:
    """Projects the candidate (:func:`project_candidate`); rejects it when its laser-pose
    template cannot be projected (behind the camera or beyond the lens model's field)."""
    ctx.view = project_candidate(ctx.cam, ctx.model, ctx.X_LP, ctx.laser_height, ctx.cfg)
    if ctx.view.variants[0] is None:
        return Rejection(ConsensusReason.NOT_PROJECTABLE,
                         "pallet outside the camera image with this calibration (behind the "
                         "camera or beyond the lens model's field)")
    ctx.res.laser_uv = ctx.view.laser_uv
    return None


def gate_in_image(ctx: CandidateContext) -> Rejection | None:
    """In-FOV: at least ``min_in_image`` of the template's box grown by the search window
    (``search_radius_px``) lies in the image."""
    r = int(ctx.cfg.search_radius_px)
    bu0, bv0, bu1, bv1 = ctx.view.bbox
    iu0, iv0 = max(bu0 - r, 0), max(bv0 - r, 0)
    iu1, iv1 = min(bu1 + r, ctx.cam.width), min(bv1 + r, ctx.cam.height)
    inside = max(iu1 - iu0, 0) * max(iv1 - iv0, 0) / ((bu1 - bu0 + 2 * r) * (bv1 - bv0 + 2 * r))
    if inside < ctx.cfg.min_in_image:
        where = "outside" if inside <= 0 else f"only {100 * inside:.0f}% inside"
        return Rejection(ConsensusReason.OUTSIDE_IMAGE,
                         f"pallet {where} the camera image with this calibration")
    return None


def gate_template_size(ctx: CandidateContext) -> Rejection | None:
    """Rasterizes the laser-pose template in the region of interest (its box grown by the
    window and ``roi_margin_px``, clipped to the image); rejects a template of fewer than
    ``min_template_px`` pixels or a box under 4x that area (px^2)."""
    cfg, cam = ctx.cfg, ctx.cam
    pad = int(cfg.search_radius_px) + cfg.roi_margin_px
    bu0, bv0, bu1, bv1 = ctx.view.bbox
    u0, v0 = max(bu0 - pad, 0), max(bv0 - pad, 0)
    u1, v1 = min(bu1 + pad, cam.width), min(bv1 + pad, cam.height)
    ctx.roi = (int(u0), int(v0), int(u1 - u0), int(v1 - v0))
    ctx.labels = rasterize_labels(ctx.view.variants[0], ctx.roi)
    ctx.tpl = template_from_labels(ctx.labels)
    n_tpl = ctx.res.n_template = int(ctx.tpl.sum())
    box_area = max((bu1 - bu0) * (bv1 - bv0), 1)
    if n_tpl < cfg.min_template_px or box_area < 4 * cfg.min_template_px:
        return Rejection(ConsensusReason.TOO_SMALL,
                         f"pallet too small in the image ({n_tpl} template px)")
    return None


def gate_occlusion(ctx: CandidateContext) -> Rejection | None:
    """Rejects a pallet whose template columns are more than ``max_occluded`` behind objects
    that the laser sees nearer to the camera (:func:`occluded_columns`)."""
    pts = ctx.prep.points
    if pts is None:
        return None
    hidden = occluded_columns(ctx.cam, pts, ctx.prep.points_L, ctx.tpl, ctx.roi, ctx.X_LP,
                              ctx.laser_height)
    if hidden > ctx.cfg.max_occluded:
        return Rejection(ConsensusReason.OCCLUDED,
                         f"pallet hidden in the image: {100 * hidden:.0f}% of its columns are "
                         "behind nearer objects seen by the laser")
    return None


def gate_region_saturated(ctx: CandidateContext) -> Rejection | None:
    """Crops the region of interest; rejects it when more than ``roi_saturated_fraction`` of
    its pixels are clipped (>= 250 DN in every channel)."""
    u0, v0, w, h = ctx.roi
    ctx.crop = ctx.prep.image[v0:v0 + h, u0:u0 + w]
    ctx.clipped = channel_min(ctx.crop) >= 250
    sat = float(np.mean(ctx.clipped))
    if sat > ctx.cfg.roi_saturated_fraction:
        return Rejection(ConsensusReason.REGION_SATURATED,
                         f"pallet region saturated ({100 * sat:.0f}% of its pixels)")
    return None


def gate_region_contrast(ctx: CandidateContext) -> Rejection | None:
    """Rejects a region whose best channel spans less than ``min_roi_contrast`` DN (1st to
    99th percentile)."""
    lo, hi = _percentiles(ctx.crop, (1.0, 99.0))
    contrast = float(np.max(hi - lo))
    if contrast < ctx.cfg.min_roi_contrast:
        return Rejection(ConsensusReason.NO_CONTRAST,
                         f"no contrast in the pallet region ({contrast:.0f} DN): too dark")
    return None


def gate_observable(ctx: CandidateContext) -> Rejection | None:
    """Leaves out the template pixels between clipped areas (5x5 erosion of the clipped
    mask), whose edge cannot be seen whatever is there; rejects when fewer than
    ``min_observable`` of the template remain."""
    if not ctx.clipped.any():
        return None
    blind = cv2.erode(ctx.clipped.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    if not blind.any():
        return None
    seen = ctx.tpl & ~blind
    frac = float(seen.sum()) / max(ctx.res.n_template, 1)
    if frac < ctx.cfg.min_observable:
        return Rejection(ConsensusReason.UNOBSERVABLE,
                         f"pallet region saturated: only {100 * frac:.0f}% of the pallet's "
                         "edges can be seen")
    ctx.tpl, ctx.blind = seen, blind
    return None


def match_template(ctx: CandidateContext) -> Rejection | None:
    """Never rejects: adaptive Canny edges of the region (:func:`edge_image`), the oriented
    chamfer score (eq. 1, px) of every shift in the +-``search_radius_px`` window, the best
    shift, and the result's match figures (D at best and at the laser pose, distance, plain
    D, edge fraction, Canny thresholds; the ROI images with ``keep_images``)."""
    cfg, res, tpl = ctx.cfg, ctx.res, ctx.tpl
    r = int(cfg.search_radius_px)
    edges, theta, thr = edge_image(ctx.crop, cfg)
    # the template's box in ROI coordinates, shrunk so that box +- r stays in the ROI
    bu0, bv0, bu1, bv1 = ctx.view.bbox
    u0, v0, w, h = ctx.roi
    tb_u0, tb_v0 = max(bu0 - u0, r), max(bv0 - v0, r)
    tb_u1, tb_v1 = min(bu1 - u0, w - r), min(bv1 - v0, h - r)
    box = (tb_u0, tb_v0, tb_u1 - tb_u0, tb_v1 - tb_v0)
    n_bins = max(int(cfg.orientation_bins), 1)
    dts = oriented_dts(edges, theta, cfg) if n_bins > 1 else [chamfer_dt(edges, cfg)]
    dt = plain_dt(dts) if n_bins > 1 else dts[0]
    smap = oriented_chamfer_map(dts, split_by_orientation(tpl, n_bins) if n_bins > 1 else [tpl],
                                box, r)
    dv, du = np.unravel_index(int(np.argmin(smap)), smap.shape)
    du, dv = int(du) - r, int(dv) - r
    in_box = np.zeros(tpl.shape, bool)
    in_box[box[1]:box[1] + box[3], box[0]:box[0] + box[2]] = True
    ctx.match = TemplateMatch(dts, in_box, du, dv)
    res.d_chamfer, res.d_chamfer_laser = float(smap[dv + r, du + r]), float(smap[r, r])
    res.distance_px = float(np.hypot(du, dv))
    res.match_uv = (res.laser_uv[0] + du, res.laser_uv[1] + dv)
    res.edge_fraction = float(np.count_nonzero(edges)) / edges.size
    res.canny = thr
    res.d_plain = chamfer_score(dt, tpl & in_box, du, dv)
    if ctx.keep_images:
        res.roi, res.template, res.edges, res.dt, res.score_map = ctx.roi, tpl, edges, dt, smap
    return None


def gate_edge_fraction(ctx: CandidateContext) -> Rejection | None:
    """Rejects a region with more than ``max_edge_fraction`` edge pixels (cannot be judged)."""
    efrac, cfg = ctx.res.edge_fraction, ctx.cfg
    if efrac > cfg.max_edge_fraction:
        return Rejection(ConsensusReason.TOO_MANY_EDGES,
                         f"{100 * efrac:.0f}% of the pallet region are edges (> "
                         f"{100 * cfg.max_edge_fraction:.0f}%): cannot be judged")
    return None


def gate_chamfer(ctx: CandidateContext) -> Rejection | None:
    """Chamfer match: the best D in the window (px) is at most ``max_chamfer_px``."""
    best, cfg = ctx.res.d_chamfer, ctx.cfg
    if best > cfg.max_chamfer_px:
        return Rejection(ConsensusReason.NO_MATCH,
                         f"image edges do not match the pallet template: D_chamfer {best:.2f} "
                         f"px > {cfg.max_chamfer_px:.2f}")
    return None


def gate_proximity(ctx: CandidateContext) -> Rejection | None:
    """The paper's proximity gate (Fig. 11): the best match lies within ``gate_px`` px of the
    laser-projected pose."""
    dist, cfg = ctx.res.distance_px, ctx.cfg
    if dist > cfg.gate_px:
        return Rejection(ConsensusReason.OFF_GATE,
                         f"image match {dist:.1f} px from the laser pose (gate "
                         f"{cfg.gate_px:.1f} px)")
    return None


def gate_face_contrast(ctx: CandidateContext) -> Rejection | None:
    """The entry face, where the image match puts it, looks like one pallet's: its worst part
    (:func:`face_contrast`) is at most ``max_bridge_contrast`` unlike the front blocks. Not
    judged when the parts cannot be projected."""
    view, m, cfg = ctx.view, ctx.match, ctx.cfg
    if not view.parts_ok:
        return None
    blocks_P, bridges_P = face_parts_P(ctx.model, ctx.laser_height)
    parts = [[view.parts_uv[k]] for k in range(len(blocks_P))]
    k = len(blocks_P)
    for br in bridges_P:
        parts.append([view.parts_uv[k + j] for j in range(len(br))])
        k += len(br)
    front = np.roll(ctx.labels == _front_label(ctx.model), (m.dv, m.du), axis=(0, 1))
    fc, part = face_contrast(ctx.crop, front, parts, len(blocks_P),
                             (ctx.roi[0] - m.du, ctx.roi[1] - m.dv))
    ctx.res.bridge_contrast = fc
    if fc is not None and fc > cfg.max_bridge_contrast:
        return Rejection(ConsensusReason.NOT_ONE_FACE,
                         f"{100 * fc:.0f}% of {part} does not look like the front blocks (> "
                         f"{100 * cfg.max_bridge_contrast:.0f}%): not one pallet's entry face")
    return None


def yaw_scores(ctx: CandidateContext) -> tuple[list[float], list[float]]:
    """The yaw offsets (deg; 0 first) and their best D (px): the template turned by each of
    ``yaw_offsets_deg``, translations re-searched +-3 px around the best match. Offsets whose
    template cannot be projected or has fewer than ``min_template_px`` pixels are skipped."""
    cfg, m = ctx.cfg, ctx.match
    r, rr = int(cfg.search_radius_px), 3
    n_bins = max(int(cfg.orientation_bins), 1)
    sparse = SparseChamfer(m.dts, r + rr + 1, float(cfg.truncate_px))
    offs, ds = [0.0], [ctx.res.d_chamfer]
    for d, pp in zip(cfg.yaw_offsets_deg, ctx.view.variants[1:], strict=True):
        if pp is None:
            continue
        t = template_from_labels(rasterize_labels(pp, ctx.roi)) & m.in_box
        if ctx.blind is not None:
            t &= ~ctx.blind
        if t.sum() < cfg.min_template_px:
            continue
        vv, uu = np.nonzero(t)
        bins = (orientation_bins(template_orientation(t)[vv, uu], n_bins) if n_bins > 1
                else np.zeros(len(vv), np.int64))
        offs.append(float(d))
        ds.append(float(np.min(sparse.scores(bins, vv, uu, (m.du, m.dv), rr))))
    return offs, ds


def gate_yaw(ctx: CandidateContext) -> Rejection | None:
    """The laser's yaw, seen by the camera: rejects when a turned template (:func:`yaw_scores`)
    fits better than the laser's yaw by a relative gain of at least ``yaw_min_gain``. Sets the
    result's yaw scores and its parabola-refined yaw offset (deg)."""
    offs, ds = yaw_scores(ctx)
    res, best = ctx.res, ctx.res.d_chamfer
    res.yaw_scores = {f"{o:+.1f}": round(v, 3) for o, v in zip(offs, ds, strict=True)}
    res.yaw_offset_deg = _parabola_min(np.array(offs), np.array(ds))
    k = int(np.argmin(ds))
    gain = (best - ds[k]) / max(best, 1e-9)
    if offs[k] != 0.0 and gain >= ctx.cfg.yaw_min_gain:
        return Rejection(ConsensusReason.YAW_DOUBTFUL,
                         f"the image fits the pallet turned by {offs[k]:+.1f} deg better than "
                         f"at the laser's yaw (D {ds[k]:.2f} vs {best:.2f} px): laser yaw "
                         "doubtful")
    return None


# the checks of one candidate, in order; the first rejection decides (match_template only
# computes what the gates after it read)
GATES: tuple[Gate, ...] = (
    gate_image, gate_projection, gate_in_image, gate_template_size, gate_occlusion,
    gate_region_saturated, gate_region_contrast, gate_observable, match_template,
    gate_edge_fraction, gate_chamfer, gate_proximity, gate_face_contrast, gate_yaw)


def consensus(image, camera: CameraSpec | str, model: PalletModel, X_LP: Pose2,
              laser_height: float, points_L: np.ndarray | None = None,
              cfg: ConsensusConfig | None = None, keep_images: bool = False
              ) -> ConsensusResult:
    """The camera's verdict on a pallet of ``model`` at ``X_LP`` (laser frame; the laser plane
    is ``laser_height`` m above the floor) in ``image`` (RGB uint8 array, image path or a
    :class:`PreparedImage` of this camera and scan) taken by ``camera`` (its X_LC is the
    LRF-camera calibration). ``points_L`` (n, 2): the scan points in beam order, for the
    camera-LRF image (ignored with a PreparedImage). ``keep_images``: keep the ROI images for
    the figures. The candidate goes through :data:`GATES` in order; the first rejection
    decides, and passing them all accepts it."""
    t0 = time.perf_counter()
    cfg = cfg or ConsensusConfig()
    cam = as_camera(camera)
    prep = image if isinstance(image, PreparedImage) and image.camera is cam else (
        prepare_image(image.image if isinstance(image, PreparedImage) else image, cam,
                      points_L, cfg))
    res = ConsensusResult(REJECT, "", lrf=prep.lrf, points=prep.points)
    ctx = CandidateContext(cam, model, X_LP, laser_height, cfg, prep, keep_images, res)
    for gate in GATES:
        rejection = gate(ctx)
        if rejection is not None:
            res.cause, res.reason = rejection.cause, rejection.reason
            break
    else:
        res.verdict, res.cause = ACCEPT, ConsensusReason.CONFIRMED
        res.reason = (f"camera confirms: D_chamfer {res.d_chamfer:.2f} px <= "
                      f"{cfg.max_chamfer_px:.2f}, {res.distance_px:.1f} px from the laser pose "
                      f"(gate {cfg.gate_px:.1f}), yaw {res.yaw_offset_deg:+.1f} deg")
    res.time_ms = 1e3 * (time.perf_counter() - t0)
    return res


def _parabola_min(x: np.ndarray, y: np.ndarray) -> float:
    """Abscissa of the minimum of samples y(x): the vertex of the parabola through the best
    sample and its neighbours, or the best sample itself at the ends of the range."""
    if len(x) < 3:
        return float(x[int(np.argmin(y))])
    o = np.argsort(x)
    x, y = x[o], y[o]
    k = int(np.argmin(y))
    if k == 0 or k == len(x) - 1:
        return float(x[k])
    (x0, x1, x2), (y0, y1, y2) = x[k - 1:k + 2], y[k - 1:k + 2]
    # divided differences: y = y1 + b (x - x1) + a (x - x0)(x - x1)... in closed form
    a = ((y2 - y1) / (x2 - x1) - (y1 - y0) / (x1 - x0)) / (x2 - x0)
    if a <= 0:
        return float(x1)
    b = (y1 - y0) / (x1 - x0) - a * (x0 + x1)
    return float(np.clip(-b / (2 * a), x0, x2))
