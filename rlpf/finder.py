"""The Range and Look Pallet Finder (RLPF), the laser part of the paper's Algorithm 1.

scan -> points -> pixelize -> Hough lines with >= 2 segments, per cluster of points ->
rotated front-block template matched on each line -> candidates -> direct-search fit of the 2D
block model (for a pallet family, with its block sizes: ``rlpf.design``) -> laser gates (free
pockets, uncertainty, approach corridor) -> PCP gate: >= pcp_accept accepted; in
[pcp_ambiguous, pcp_accept) ambiguous (the camera decides; without a camera the candidate stays
ambiguous and is not reported as a pallet); below, rejected. A pallet with something in its
approach corridor is ``blocked``: reported apart, never a detection. A pallet that passes every
gate but whose predicted pose sd exceeds the accuracy a forking needs (``max_sd_xy``,
``max_sd_yaw_deg``) is ``coarse``: reported apart with its covariance (a pallet is there, good
to approach and look again), never a detection to fork from. When pallets are found
their points are removed and the search runs again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np
from scipy.spatial import cKDTree

from models.errors import UnknownModelError
from models.frames import Pose2, wrap_angle
from models.pallet import PalletModel, load_pallet
from models.pallet_family import FamilyFace, family_face_names, find_family_face
from models.polygons import convex_polygons_intersect
from models.scanner import ScannerSpec, load_scanner
from rlpf import camera_consensus
from rlpf.config import ConfigError, FinderConfig
from rlpf.design import (
    Design,
    DesignSpace,
    DesignTrack,
    design_marginal_covariance,
    polish,
    polish_least_squares,
)
from rlpf.fit import FitResult, refine, robust_cost
from rlpf.geometry import point_segment_distance, sector, segments_in_L
from rlpf.laserscan import LaserScan
from rlpf.orientations import FaceLine, find_face_lines_local
from rlpf.pcp import (
    PcpResult,
    corridor_points,
    coupled_fractions,
    face_overrun,
    free_space_conflicts,
    percentage_of_coupled_points,
)
from rlpf.pixelize import PixelGrid, pixelize
from rlpf.template import Template, make_template, match_on_line


class CandidateStatus(StrEnum):
    """What became of a pallet hypothesis (str-valued: equal to its name in JSON)."""

    ACCEPTED = "accepted"  # a pallet, dockable as far as the laser (and camera) can tell
    AMBIGUOUS = "ambiguous"  # the camera must decide; without one, not a pallet
    REJECTED = "rejected"
    BLOCKED = "blocked"  # a pallet, but something stands in its approach corridor
    COARSE = "coarse"  # a pallet, but its pose is too uncertain to fork from (look again)

    def __str__(self) -> str:
        return self.value


ACCEPTED, AMBIGUOUS, REJECTED, BLOCKED = (CandidateStatus.ACCEPTED, CandidateStatus.AMBIGUOUS,
                                          CandidateStatus.REJECTED, CandidateStatus.BLOCKED)
COARSE = CandidateStatus.COARSE
CONFIRMED = (ACCEPTED, COARSE)  # a pallet is there (laser gates, or the camera)


def _cov_json(cov: np.ndarray | None) -> list | None:
    if cov is None or not np.all(np.isfinite(cov)):
        return None
    return cov.tolist()


@dataclass
class Candidate:
    """One pallet hypothesis and what became of it."""

    pallet: str
    X_LP_init: Pose2  # from the template match
    template_score: float
    line_angle: float  # rad, normal of the Hough line
    X_LP: Pose2 | None = None  # after the fit
    covariance: np.ndarray | None = None  # 3x3 for (x m, y m, yaw rad)
    pcp: float | None = None
    n_simulated: int = 0
    status: str = REJECTED
    reason: str = ""
    design: Design = ()  # the design parameters estimated within the pallet's family
    design_var: dict = field(default_factory=dict, repr=False)  # their variances (m^2)
    segments: np.ndarray | None = field(default=None, repr=False)  # its block outlines in P
    fit: FitResult | None = field(default=None, repr=False)
    pcp_result: PcpResult | None = field(default=None, repr=False)
    camera: dict | None = None  # the camera consensus, when one was asked
    pose_doubt: bool = False  # ambiguous because the pose may be shifted along the face (a
    #   face running past the model's end, a row-shifted rival): a camera that confirms the
    #   pallet cannot settle a shift of a few cm (its proximity gate is ~3 cm at 3 m)

    def to_dict(self) -> dict:
        X = self.X_LP or self.X_LP_init
        return {
            "pallet": self.pallet, "x": X.x, "y": X.y, "yaw": X.yaw,
            "pcp": self.pcp, "status": self.status, "reason": self.reason,
            "covariance": _cov_json(self.covariance),
            "template_score": self.template_score,
            "initial": self.X_LP_init.as_dict(), "n_simulated": self.n_simulated,
            **({"design": dict(self.design)} if self.design else {}),
            **({"camera": self.camera} if self.camera is not None else {}),
        }


@dataclass
class Detection:
    """An accepted pallet: pose X_LP of its frame P (entry-face centre, x into the pockets) in
    the laser frame L, with its covariance (x, y in m, yaw in rad)."""

    pallet: str
    X_LP: Pose2
    pcp: float
    covariance: np.ndarray
    status: str = ACCEPTED
    reason: str = ""

    @property
    def distance(self) -> float:
        return float(np.hypot(self.X_LP.x, self.X_LP.y))

    @property
    def off_axis(self) -> float:
        """Angle (rad) between the pallet's pocket axis and the line of sight to it."""
        return abs(float(wrap_angle(self.X_LP.yaw - np.arctan2(self.X_LP.y, self.X_LP.x))))

    def to_dict(self) -> dict:
        return {"pallet": self.pallet, "x": self.X_LP.x, "y": self.X_LP.y, "yaw": self.X_LP.yaw,
                "pcp": self.pcp, "status": self.status, "reason": self.reason,
                "covariance": _cov_json(self.covariance)}


@dataclass
class FindResult:
    detections: list[Detection]
    candidates: list[Candidate]
    timing_ms: dict[str, float]
    beam_counts: dict[str, int]
    debug: dict = field(default_factory=dict, repr=False)
    blocked: list[Detection] = field(default_factory=list)  # pallets with a blocked approach
    coarse: list[Detection] = field(default_factory=list)  # pallets, pose too uncertain to fork

    @property
    def selected(self) -> Detection | None:
        """The pallet picked by the finder's selection criterion (detections are sorted)."""
        return self.detections[0] if self.detections else None

    def to_dict(self) -> dict:
        return {"detections": [d.to_dict() for d in self.detections],
                "blocked": [d.to_dict() for d in self.blocked],
                "coarse": [d.to_dict() for d in self.coarse],
                "candidates": [c.to_dict() for c in self.candidates],
                "timing_ms": self.timing_ms, "beams": self.beam_counts}


SAME_POSE_M, SAME_POSE_RAD = 1e-4, 1e-5  # pose-only fits this close continue alike (the
# direct search's own tolerance XATOL is 1e-3)


def _same_pose(A: Pose2, B: Pose2) -> bool:
    """Are two fitted poses one for the design fit that follows (``SAME_POSE_*``)?"""
    return bool(np.hypot(A.x - B.x, A.y - B.y) < SAME_POSE_M
                and abs(float(wrap_angle(A.yaw - B.yaw))) < SAME_POSE_RAD)


@dataclass
class ScanContext:
    """What one scan gives every candidate of one ``PalletFinder.find`` call, and the
    judgements so far (a fresh one per scan: the finder keeps no state between scans)."""

    angles: np.ndarray  # rad, beam angles in L
    ranges: np.ndarray  # m; inf: no return or out of limits, NaN: ignored
    points: np.ndarray  # (n, 2) valid returns in L (m)
    mixed: np.ndarray  # (n,) bool: may be a mixed pixel (see mixed_pixel_candidates)
    tree: cKDTree  # over points
    beam_spacing: float  # rad
    image: np.ndarray | None
    camera: object
    timing: dict[str, float]  # s per stage
    debug: dict
    prepared: object = None  # camera_consensus.PreparedImage, once an image is judged
    geometry: dict = field(default_factory=dict)  # pallet type -> DesignTrack (see find)
    candidates: list[Candidate] = field(default_factory=list)
    detections: list[Detection] = field(default_factory=list)
    blocked: list[Detection] = field(default_factory=list)
    coarse: list[Detection] = field(default_factory=list)
    claimed: list[Candidate] = field(default_factory=list)  # accepted, ambiguous, blocked, coarse
    line_cache: dict = field(default_factory=dict)  # cluster points -> lines, across passes

    def drop_detection(self, c: Candidate) -> None:
        self.detections[:] = [d for d in self.detections if d.X_LP is not c.X_LP]
        self.coarse[:] = [d for d in self.coarse if d.X_LP is not c.X_LP]


def _pose_sd(cov: np.ndarray) -> np.ndarray:
    """1 sigma (x m, y m, yaw rad) of a pose covariance."""
    return np.sqrt(np.diag(cov))


def _detection(c: Candidate) -> Detection:
    return Detection(c.pallet, c.X_LP, float(c.pcp), c.covariance, c.status, c.reason)


SELECTION: dict[str, Callable[[Detection], float]] = {
    "nearest": lambda d: d.distance,
    "head-on": lambda d: d.off_axis,
    "best-pcp": lambda d: -d.pcp,
}


def mixed_pixel_candidates(ranges: np.ndarray, beam_idx: np.ndarray, gap: float) -> np.ndarray:
    """Mask of the points (beams ``beam_idx``) that may be mixed pixels: their range lies
    strictly between the ranges of the two neighbouring beams, more than ``gap`` from both
    (a beam that straddled a depth step)."""
    r = np.where(np.isfinite(ranges), ranges, 1e6)
    prev = np.r_[r[0], r[:-1]][beam_idx]
    nxt = np.r_[r[1:], r[-1]][beam_idx]
    lo, hi = np.minimum(prev, nxt), np.maximum(prev, nxt)
    me = r[beam_idx]
    return (me > lo + gap) & (me < hi - gap)


def _load_pallet_or_family(name: str) -> PalletModel | FamilyFace:
    """A family face ('block-1200x800-800') or a drawing ('epal-800', a YAML path)."""
    fam = find_family_face(name)
    if fam is not None:
        return fam
    try:
        return load_pallet(name)
    except UnknownModelError as e:
        raise UnknownModelError(f"{e}; pallet families: {', '.join(family_face_names())}"
                                ) from None


def footprint(model: PalletModel, X_LP: Pose2) -> np.ndarray:
    """Plan outline (4, 2) of a pallet at X_LP, in L (m)."""
    h = model.width / 2
    return X_LP @ np.array([[0.0, -h], [model.length, -h], [model.length, h], [0.0, h]])


class PalletFinder:
    """Find pallets of the given types in laser scans.

    ``pallets``: names of drawings ('epal-800', a YAML path...) or of pallet families
    ('block-1200x800-800': any 1200 x 800 block pallet from its 800 face, whose block sizes are
    estimated per candidate, see ``rlpf.design``), PalletModels or FamilyFaces, several types
    and faces at once. ``sensor``: the ScannerSpec (or its name) whose noise sets the PCP
    coupling distance. ``select``: 'nearest', 'head-on', 'best-pcp' or a callable
    ``Detection -> sort key`` (smallest first).
    """

    def __init__(self, pallets: Sequence[str | PalletModel] = ("epal-800",),
                 sensor: ScannerSpec | str = "s300", config: FinderConfig | None = None,
                 select: str | Callable[[Detection], float] = "nearest") -> None:
        if not pallets:
            raise ConfigError("give at least one pallet type to look for")
        z = (config or FinderConfig()).laser_height
        self.spaces = {}
        for p in pallets:
            if isinstance(p, str):
                p = _load_pallet_or_family(p)
            space = DesignSpace.of(p, z)
            self.spaces[space.name] = space
        self.models = [s.nominal for s in self.spaces.values()]
        self.sensor = sensor if isinstance(sensor, ScannerSpec) else load_scanner(sensor)
        self.config = config or FinderConfig()
        if isinstance(select, str):
            if select not in SELECTION:
                raise ConfigError(f"unknown selection {select!r}; known: {', '.join(SELECTION)}"
                                  " or a callable")
            select = SELECTION[select]
        self.select = select
        self.segments = {}
        for name, space in self.spaces.items():
            try:
                self.segments[name] = space.segments()
            except ValueError as e:
                raise ConfigError(str(e)) from e
            if len(space.nominal.front_sections(z)) < 2:
                raise ConfigError(f"{name}: fewer than two front blocks at z = {z} m")
        self._pockets = {n: s.pocket_widths() for n, s in self.spaces.items()}
        # local lines: points closer than this (m) are one cluster (the widest fork opening of
        # the types plus the beam spacing must not split a face), and the narrowest front
        # (m, summed block widths) sets the vote rule
        self._cluster_link = max(w for _, w in self._pockets.values()) + 0.1
        self._min_front_width = min(float(np.sum(f[:, 3] - f[:, 2])) for f in
                                    (s.nominal.front_sections(z) for s in self.spaces.values()))
        self._templates: dict[tuple[str, int], Template] = {}

    @property
    def coupling_distance(self) -> float:
        c = self.config
        return max(c.pcp_coupling_sigmas * self.sensor.noise.range_sigma, c.pcp_coupling_min)

    def template(self, model: PalletModel, yaw: float) -> Template:
        step = np.radians(self.config.hough_theta_step_deg)
        k = int(round(float(wrap_angle(yaw)) / step))
        key = (model.name, k)
        if key not in self._templates:
            thick = max(self.config.resolution, 4 * self.sensor.noise.range_sigma)
            space = self.spaces[model.name]
            tpl = make_template(space.template_model(), self.config.laser_height, k * step,
                                self.config.resolution, thick)
            f = model.front_sections(self.config.laser_height)  # expected hits: the nominal's
            self._templates[key] = replace(tpl, front_width=float(np.sum(f[:, 3] - f[:, 2])))
        return self._templates[key]

    # ----------------------------------------------------------------------------------------
    def find(self, scan: LaserScan, image: np.ndarray | None = None, camera=None,
             geometry: dict[str, DesignTrack] | None = None) -> FindResult:
        """Run RLPF on one scan. ``image``/``camera`` feed the camera consensus of ambiguous
        candidates (when a consensus is available; otherwise they stay ambiguous).
        ``geometry``: per pallet type (family face name), the DesignTrack of the pallet being
        tracked: its design is tried first, and kept without a search once settled."""
        cfg = self.config
        t_start = time.perf_counter()
        ctx = self._context(scan, image, camera)
        ctx.geometry = dict(geometry or {})
        available = np.ones(len(ctx.points), dtype=bool)
        for _ in range(cfg.max_pallets):
            progress = self._search_pass(ctx, available)
            for c in ctx.claimed:
                available &= ~self._points_of(c, ctx.points)
            if not progress or len(ctx.detections) >= cfg.max_pallets:
                break
        ctx.detections.sort(key=self.select)
        ctx.timing["total"] = time.perf_counter() - t_start
        return FindResult(ctx.detections, ctx.candidates,
                          {k: 1e3 * v for k, v in ctx.timing.items()}, scan.counts(), ctx.debug,
                          ctx.blocked, ctx.coarse)

    def _context(self, scan: LaserScan, image, camera) -> ScanContext:
        """What every candidate of this scan shares (built once per ``find``)."""
        ranges = np.where(scan.valid_mask(), scan.ranges,
                          np.where(np.isnan(scan.ranges), np.nan, np.inf))
        points, beam_idx = scan.points()
        tree = cKDTree(points) if len(points) else cKDTree(np.zeros((1, 2)) + 1e9)
        return ScanContext(
            angles=scan.angles(), ranges=ranges, points=points,
            mixed=mixed_pixel_candidates(scan.ranges, beam_idx, self.coupling_distance),
            tree=tree, beam_spacing=scan.angle_increment, image=image, camera=camera,
            timing={k: 0.0 for k in ("pixelize", "hough", "template", "fit", "pcp", "total")},
            debug={"lines": [], "grid": None, "matches": []})

    def _search_pass(self, ctx: ScanContext, available: np.ndarray) -> bool:
        """One pass over the points not yet claimed: lines, templates, fits, judgements.
        Returns whether a pallet (accepted, ambiguous or blocked) was claimed."""
        cfg = self.config
        t = time.perf_counter()
        grid, inside = pixelize(ctx.points[available], cfg.resolution, cfg.roi_x, cfg.roi_y)
        work = ctx.points[available][inside]
        ctx.timing["pixelize"] += time.perf_counter() - t
        if ctx.debug["grid"] is None:
            ctx.debug["grid"] = grid
        t = time.perf_counter()
        lines = find_face_lines_local(
            work, cfg, self.sensor.noise.range_sigma, ctx.beam_spacing, self._cluster_link,
            self._min_front_width,
            accept=lambda ln: any(self._opening_centres(ln, m, ctx.beam_spacing)
                                  for m in self.models), cache=ctx.line_cache,
            new_only=True)
        ctx.timing["hough"] += time.perf_counter() - t
        ctx.debug["lines"] += lines
        new = [c for c in self._match(grid, lines, ctx) if not any(
            self._same(c.X_LP_init, k.X_LP_init, k.pallet == c.pallet) for k in ctx.candidates)]
        if not new:
            return False
        # best template first; a candidate on the footprint of a pallet already accepted
        # is the same pallet: its fit is skipped (the paper cancels the found pallet's data)
        new.sort(key=lambda c: -c.template_score)
        progress, fitted = False, 0
        for c in new:
            # the same pallet as one already accepted: not fitted again (a different
            # hypothesis on its footprint is fitted: it may be a rival, see _demote_rivals)
            dup = next((k for k in ctx.claimed if k.status in CONFIRMED
                        and self._same(c.X_LP_init, k.X_LP, c.pallet == k.pallet)), None)
            if dup is not None:
                c.reason = (f"the {dup.status} {dup.pallet} at ({dup.X_LP.x:.3f}, "
                            f"{dup.X_LP.y:.3f}); not fitted again")
                continue
            if fitted >= cfg.max_fits:
                c.reason = (f"template score {c.template_score:.2f} not among the best "
                            f"{cfg.max_fits} of this pass; not fitted")
                continue
            self._evaluate(c, ctx)
            fitted += c.fit is not None
            if c.status != REJECTED:
                progress |= self._judge(c, ctx)
        ctx.candidates += new
        self._demote_rivals(ctx)
        return progress

    def _judge(self, c: Candidate, ctx: ScanContext) -> bool:
        """A fitted candidate that passed the laser gates against the pallets already claimed:
        a duplicate, a rival, the camera's decision, a contradiction. Returns whether it
        claims its points."""
        # the same pallet by the same face fitted from another template (yaws of the
        # templates more than duplicate_angle_deg apart, fits converged together)
        twin = next((k for k in ctx.claimed if k.pallet == c.pallet
                     and self._same(c.X_LP, k.X_LP, True)), None)
        if twin is not None:
            c.status, c.reason = REJECTED, (
                f"duplicate of the {twin.status} {twin.pallet} at ({twin.X_LP.x:.3f}, "
                f"{twin.X_LP.y:.3f}) fitted from another template")
            return False
        if c.status == BLOCKED:
            ctx.claimed.append(c)
            ctx.blocked.append(_detection(c))
            return True
        dup = next((k for k in ctx.claimed if self._overlap(c, k)
                    and not self._same_body(c, k)), None)
        if dup is not None and self._alternatives(c, dup):
            self._both_ambiguous(c, dup, ctx)
        elif dup is not None and self._rank(dup) >= self._rank(c):
            rel = "duplicate of" if self._same(c.X_LP, dup.X_LP, True) else "overlaps"
            c.status, c.reason = REJECTED, (f"{rel} the {dup.status} {dup.pallet} at "
                                            f"({dup.X_LP.x:.3f}, {dup.X_LP.y:.3f}), more precise "
                                            "or with higher PCP")
            return False
        elif dup is not None:  # this one explains the scan better: it replaces dup
            dup.status, dup.reason = REJECTED, (
                f"duplicate of the {c.pallet} at ({c.X_LP.x:.3f}, {c.X_LP.y:.3f}), "
                "more precise or with higher PCP")
            ctx.claimed.remove(dup)
            ctx.drop_detection(dup)
        asks = c.status == AMBIGUOUS or (self.config.camera_confirms_all and c.status == ACCEPTED
                                         and ctx.image is not None)
        if asks:
            self._consensus(c, ctx)
            if c.status == REJECTED:  # the camera said no: it claims nothing
                return False
        if c.status in CONFIRMED and self._contradicted(c, ctx):
            return False
        ctx.claimed.append(c)
        self._report(c, ctx)
        return True

    def _report(self, c: Candidate, ctx: ScanContext) -> None:
        """A confirmed candidate into the scan's detections (ACCEPTED) or coarse pallets."""
        self._accuracy(c)
        if c.status == ACCEPTED:
            ctx.detections.append(_detection(c))
        elif c.status == COARSE:
            ctx.coarse.append(_detection(c))

    def _too_uncertain(self, c: Candidate) -> bool:
        """Is the predicted pose sd (design and block tolerances marginalized) beyond what
        forking needs (``max_sd_xy``, ``max_sd_yaw_deg``: 3 cm / 1 deg over ACCURACY_SIGMAS)?"""
        cfg = self.config
        sd = _pose_sd(c.covariance)
        return bool(sd[0] > cfg.max_sd_xy or sd[1] > cfg.max_sd_xy
                    or sd[2] > np.radians(cfg.max_sd_yaw_deg))

    def _rank(self, c: Candidate) -> tuple[bool, float]:
        """Of two hypotheses of one pallet, the one precise enough to fork wins, then PCP."""
        return (not self._too_uncertain(c), c.pcp or 0.0)

    def _accuracy(self, c: Candidate) -> None:
        """A confirmed pallet too uncertain to fork from (``_too_uncertain``) is COARSE: a
        pallet is there (every other gate passed), its pose is not good enough yet."""
        cfg = self.config
        if c.status == ACCEPTED and self._too_uncertain(c):
            sd = _pose_sd(c.covariance)
            c.status, c.reason = COARSE, (
                f"pose too uncertain to fork: sd {1e3 * sd[0]:.0f} mm, {1e3 * sd[1]:.0f} mm, "
                f"{np.degrees(sd[2]):.2f} deg (limits {1e3 * cfg.max_sd_xy:.0f} mm, "
                f"{cfg.max_sd_yaw_deg:.2f} deg); was: {c.reason}")

    def _both_ambiguous(self, c: Candidate, dup: Candidate, ctx: ScanContext) -> None:
        """Two different poses explain the scan about equally well (two pallets side by side
        whose gap is as wide as a fork opening look like one pallet shifted by a block):
        neither is safe to accept from the laser alone; the camera may decide."""
        why = (f"an overlapping {{}} at ({{:.3f}}, {{:.3f}}) explains the scan as well "
               f"(PCP {100 * c.pcp:.0f}% and {100 * dup.pcp:.0f}%)")
        for k, other in ((c, dup), (dup, c)):
            if k.status in CONFIRMED:
                k.status = AMBIGUOUS
                k.reason = why.format(other.pallet, other.X_LP.x, other.X_LP.y)
        ctx.drop_detection(dup)
        if dup.camera is None:
            self._consensus(dup, ctx)
        self._report(dup, ctx)

    # ----------------------------------------------------------------------------------------
    def _match(self, grid: PixelGrid, lines: list[FaceLine], ctx: ScanContext
               ) -> list[Candidate]:
        t = time.perf_counter()
        out: list[Candidate] = []
        for line in lines:
            for m in self.models:
                centres = self._opening_centres(line, m, ctx.beam_spacing)
                if not centres:
                    continue
                tpl = self.template(m, line.normal_angle)
                for match in match_on_line(grid, line, tpl, self.config.template_min_score,
                                           self.config.max_candidates_per_line, 0.5 * m.width,
                                           ctx.beam_spacing, centres):
                    c = Candidate(m.name, match.X_LP, match.score, line.normal_angle)
                    if not any(self._same(c.X_LP_init, k.X_LP_init, k.pallet == c.pallet)
                               for k in out):
                        out.append(c)
                    ctx.debug["matches"].append((m.name, match, tpl))
        ctx.timing["template"] += time.perf_counter() - t
        return out

    def _opening_centres(self, line: FaceLine, m: PalletModel, beam_spacing: float
                         ) -> list[float]:
        """Positions along the line (m) of the gaps between consecutive segments that could
        be a fork opening of model m: the template is matched only around them."""
        narrow, wide = self._pockets[m.name]
        lo = 0.6 * narrow
        spacing = line.c * beam_spacing * 2 + 2 * self.config.line_tolerance
        hi = wide + spacing + 0.05
        segs = line.segments
        out = []
        for (_, a1), (b0, _) in zip(segs[:-1], segs[1:], strict=True):
            if lo <= b0 - a1 <= hi:
                out.append(0.5 * (a1 + b0))
        return out

    def _demote_rivals(self, ctx: ScanContext) -> None:
        """An accepted pallet that overlaps another fitted hypothesis of nearly the same PCP
        (whatever became of it: e.g. the real pallet, rejected as too uncertain, behind a
        candidate straddling two pallets) is not safe: it becomes ambiguous."""
        cfg = self.config
        for c in ctx.candidates:
            if c.status not in CONFIRMED:
                continue
            rival = next((k for k in ctx.candidates if k is not c and k.fit is not None
                          and (k.pcp or 0.0) >= cfg.pcp_accept - cfg.alternative_pcp_margin
                          and not self._same(k.X_LP, c.X_LP, True) and self._overlap(c, k)
                          and not self._same_body(c, k)), None)
            if rival is None:
                continue
            c.status = AMBIGUOUS
            c.reason = (f"a rival {rival.pallet} at ({rival.X_LP.x:.3f}, {rival.X_LP.y:.3f}) "
                        f"with PCP {100 * (rival.pcp or 0):.0f}% overlaps it")
            ctx.drop_detection(c)
            self._consensus(c, ctx)
            self._report(c, ctx)

    def _body_pose(self, pallet: str, X_LP: Pose2) -> Pose2:
        """Pose X_LB of the pallet's body frame B (its centre, as in the data file)."""
        m = self._model(pallet)
        return X_LP @ m.X_BP.inverse()

    def _same_body_pose(self, c: Candidate, pallet: str, X_LP: Pose2) -> bool:
        """The same physical pallet seen as two of its faces (e.g. an EPAL's 800 and 1200
        faces): same type, same body centre, body axes equal up to a half turn."""
        a, b = self._model(c.pallet), self._model(pallet)
        if a.type_name != b.type_name:
            return False
        A, B = self._body_pose(c.pallet, c.X_LP), self._body_pose(pallet, X_LP)
        turn = abs(float(wrap_angle(2.0 * (A.yaw - B.yaw)))) / 2.0  # modulo pi
        return bool(np.hypot(A.x - B.x, A.y - B.y) < self.config.duplicate_distance
                    and turn < np.radians(self.config.duplicate_angle_deg))

    def _same_body(self, c: Candidate, k: Candidate) -> bool:
        return self._same_body_pose(c, k.pallet, k.X_LP)

    def _alternatives(self, c: Candidate, k: Candidate) -> bool:
        """Are two overlapping fitted candidates different hypotheses (not the same pallet
        fitted twice) that both (nearly) pass the PCP gate?"""
        cfg = self.config
        if self._same(c.X_LP, k.X_LP, True) or c.status == REJECTED or k.status == REJECTED:
            return False
        return min(c.pcp or 0.0, k.pcp or 0.0) >= cfg.pcp_accept - cfg.alternative_pcp_margin

    def _contradicted(self, c: Candidate, ctx: ScanContext) -> bool:
        """An accepted candidate whose footprint overlaps an accepted detection of another body
        (two pallets cannot share floor): contradictory hypotheses, both confirmed (by the laser
        or the camera), so neither is trusted: both are rejected and the detection withdrawn
        (the earlier keeps its points claimed; keeping the first one accepted docked a candidate
        straddling two pallets side by side whenever it was judged first). A candidate that
        overlaps two or more accepted pallets (which agree with each other) is rejected alone."""
        clash = [k for k in ctx.claimed if k.status in CONFIRMED and k.X_LP is not c.X_LP
                 and not self._same_body_pose(c, k.pallet, k.X_LP)
                 and convex_polygons_intersect(footprint(self._model(k.pallet), k.X_LP),
                                               footprint(self._model(c.pallet), c.X_LP))]
        if len(clash) >= 2:  # it contradicts several pallets that agree with each other
            c.status, c.reason = REJECTED, (
                f"overlaps {len(clash)} confirmed pallets that do not overlap each other: "
                "contradictory hypotheses, the pallets are kept")
            return True
        for k in clash:
            k.status, k.reason = REJECTED, (
                f"contradicted by an overlapping confirmed {c.pallet} at ({c.X_LP.x:.3f}, "
                f"{c.X_LP.y:.3f}): contradictory hypotheses, neither is trusted")
            ctx.drop_detection(k)
        if clash:
            c.status, c.reason = REJECTED, (
                f"overlaps the confirmed {clash[0].pallet} at ({clash[0].X_LP.x:.3f}, "
                f"{clash[0].X_LP.y:.3f}): contradictory hypotheses, neither is trusted")
        return bool(clash)

    def _same(self, a: Pose2, b: Pose2, same_type: bool) -> bool:
        cfg = self.config
        return same_type and np.hypot(a.x - b.x, a.y - b.y) < cfg.duplicate_distance and abs(
            float(wrap_angle(a.yaw - b.yaw))) < np.radians(cfg.duplicate_angle_deg)

    def _overlap(self, c: Candidate, k: Candidate) -> bool:
        """Do the footprints (plan rectangles) of two fitted candidates intersect?"""
        return convex_polygons_intersect(footprint(self._model(c.pallet), c.X_LP),
                                    footprint(self._model(k.pallet), k.X_LP))

    def _evaluate(self, c: Candidate, ctx: ScanContext) -> None:
        """Pre-check, fit (pose and, for a family, design) and gates of one candidate. A
        candidate that passes is fitted again from the yaws ``cfg.yaw_restarts_deg`` and shifts
        away (``_restart``), and judged again if that fits the scan better."""
        design = first = self._precheck(c, ctx)
        if design is None:
            return
        t = time.perf_counter()
        track = ctx.geometry.get(c.pallet)
        settled = track is not None and track.settled
        if settled:  # one geometry per tracked pallet
            fit, design = self._fit_pose(c, track.geometry(), ctx), track.geometry()
        else:
            fit, design = self._fit(c, design, ctx, [(0.0, 0.0)])[0][1:]
        ctx.timing["fit"] += time.perf_counter() - t
        self._judge_fit(c, fit, design, ctx)
        if c.status != REJECTED and not settled:
            self._restart(c, (fit, design), first, ctx)

    def _restart(self, c: Candidate, incumbent: tuple[FitResult, Design], first: Design,
                 ctx: ScanContext) -> None:
        """A candidate that passed, fitted again from yaws ``yaw_restarts_deg`` and shifts
        along its face ``shift_restarts`` away (a drawing's pose alone: a face seen by few
        beams has local optima a degree and a few cm off): the best fit is judged again. A
        different pose (> duplicate_distance / 2 away) that explains the scan nearly as well
        (``rival_cost_margin``) is a row-shifted rival: the face's position trades against
        its blocks' widths, and the candidate is ambiguous. The restarts start from the
        first-look design ``first``, not the incumbent's (which pulls the pose back)."""
        cfg = self.config
        starts = [(0.0, d) for d in cfg.yaw_restarts_deg] + [(y, 0.0) for y in
                                                           cfg.shift_restarts]
        t = time.perf_counter()
        fits = self._fit(c, first, ctx, starts, incumbent)
        ctx.timing["fit"] += time.perf_counter() - t
        best = fits[0]
        if best[1] is not incumbent[0]:
            self._judge_fit(c, best[1], best[2], ctx)
        X = best[1].X_LP
        rival = next((f for f in fits[1:] if f[0] < best[0] + cfg.rival_cost_margin and np.hypot(
            f[1].X_LP.x - X.x, f[1].X_LP.y - X.y) > cfg.duplicate_distance / 2), None)
        if rival is not None and c.status == ACCEPTED:
            c.pose_doubt = True
            c.status, c.reason = AMBIGUOUS, (
                f"a row-shifted rival at ({rival[1].X_LP.x:.3f}, {rival[1].X_LP.y:.3f}) with "
                f"other block sizes explains the scan nearly as well (cost {rival[0]:.3f} vs "
                f"{best[0]:.3f}); needs the camera consensus")

    def _judge_fit(self, c: Candidate, fit: FitResult, design: Design,
                   ctx: ScanContext) -> None:
        """Covariance (design marginalized), PCP, pocket conflicts, grazed boards, approach
        corridor and the gates of a fitted candidate: its fields and status."""
        cfg = self.config
        c.pose_doubt = False  # judged afresh for this fit
        space = self.spaces[c.pallet]
        segs = space.segments(design)
        cov = fit.covariance
        if space.family is not None and np.all(np.isfinite(cov)):
            cov, c.design_var = design_marginal_covariance(
                space, design, fit.X_LP, ctx.ranges, ctx.angles, self.sensor.noise.range_sigma,
                max(3 * self.sensor.noise.range_sigma, 0.015), np.linalg.inv(cov))
            fit = replace(fit, covariance=cov)
        c.fit, c.X_LP, c.covariance, c.design, c.segments = (fit, fit.X_LP, cov, design, segs)
        t = time.perf_counter()
        pr = percentage_of_coupled_points(segs, fit.X_LP, ctx.angles, ctx.tree,
                                          self.coupling_distance, self.sensor.range_max,
                                          footprint=self.sensor.beam_divergence)
        m = space.footprint_model(design)  # its boards: space.boards
        free = ~ctx.mixed
        band = (cfg.laser_height - cfg.laser_height_tolerance,
                cfg.laser_height + cfg.laser_height_tolerance,
                np.sin(np.radians(cfg.laser_tilt_max_deg)))
        conflict, on_boards = free_space_conflicts(segs, fit.X_LP, ctx.points, m, band,
                                                   self.coupling_distance,
                                                   space.boards(design))
        conflicts, n_boards = int((conflict & free).sum()), int((on_boards & free).sum())
        in_corridor = int((corridor_points(fit.X_LP, ctx.points, m, cfg.corridor_length,
                                           2 * self.coupling_distance) & free).sum())
        ctx.timing["pcp"] += time.perf_counter() - t
        pr = replace(pr, n_conflicts=conflicts)
        c.pcp_result, c.pcp, c.n_simulated = pr, pr.pcp, pr.n_simulated
        overrun = face_overrun(fit.X_LP, ctx.points[free], m, self.sensor.noise.range_sigma,
                               self.sensor.angle_increment * np.hypot(fit.X_LP.x, fit.X_LP.y))
        c.status, c.reason = self._gate(c, fit, pr)
        self._downgrade(c, n_boards, overrun, in_corridor)

    def _downgrade(self, c: Candidate, n_boards: int, overrun: int, in_corridor: int) -> None:
        """Laser findings that make a passing candidate ambiguous (grazed boards, a face
        running on past the model's end) or blocked (its approach corridor)."""
        cfg = self.config
        if c.status == ACCEPTED and n_boards >= cfg.max_board_points:
            c.status, c.reason = AMBIGUOUS, (
                f"{n_boards} scan points where only a grazed bottom board (a low scan plane) "
                "or blocks deeper than a pallet's explain them; needs the camera consensus")
        if c.status == ACCEPTED and overrun >= cfg.face_overrun_points:
            c.pose_doubt = True
            c.status, c.reason = AMBIGUOUS, (
                f"{overrun} scan point(s) on the entry-face line beyond its end: the face is "
                "longer than the model or the pose is shifted along it; needs the camera "
                "consensus")
        if c.status in (ACCEPTED, AMBIGUOUS) and in_corridor >= cfg.corridor_points:
            c.status, c.reason = BLOCKED, (
                f"{in_corridor} scan points in the approach corridor (within "
                f"{cfg.corridor_length:.1f} m in front of the entry face): not dockable; "
                f"was: {c.reason}")

    def _precheck(self, c: Candidate, ctx: ScanContext) -> Design | None:
        """PCP at the template pose (twice the coupling distance, every simulated point) of
        the best of the first-look designs; None (and c rejected) if it is too low."""
        cfg = self.config
        space = self.spaces[c.pallet]
        t = time.perf_counter()
        track = ctx.geometry.get(c.pallet)
        looks = ([track.geometry()] if track is not None and track.mean else [])
        looks += space.first_looks()
        figures = coupled_fractions([space.segments(d) for d in looks], c.X_LP_init,
                                    ctx.angles, ctx.tree, 2 * self.coupling_distance,
                                    self.sensor.range_max)
        best, (pcp, n_sim) = looks[0], figures[0]
        for d, f in zip(looks[1:], figures[1:], strict=True):
            if f[0] > pcp + 1e-9:
                best, (pcp, n_sim) = d, f
        ctx.timing["pcp"] += time.perf_counter() - t
        if n_sim < cfg.min_simulated_points:
            c.pcp, c.n_simulated = pcp, n_sim
            c.status, c.reason = REJECTED, (f"only {n_sim} beams would hit the "
                                            f"pallet (< {cfg.min_simulated_points}), not fitted")
            return None
        if pcp < cfg.pcp_precheck:
            c.pcp, c.n_simulated = pcp, n_sim
            c.status, c.reason = REJECTED, (f"template candidate explains only "
                                            f"{100 * pcp:.0f}% of its simulated points "
                                            f"(< {100 * cfg.pcp_precheck:.0f}%), not fitted")
            return None
        return best

    def _refine(self, segments: np.ndarray, ranges, angles, X0: Pose2,
                coarse_scales: tuple[float, ...] = ()) -> FitResult:
        """The pose alone, block outlines ``segments`` (in P) given, from X0: the finder's one
        direct-search setting (final scale 3 sigma, at least 15 mm; its budget and search)."""
        sigma = self.sensor.noise.range_sigma
        return refine(segments, ranges, angles, X0, sigma, coarse_scales=coarse_scales,
                      final_scale=max(3 * sigma, 0.015), max_evals=self.config.fit_max_evals,
                      search=self.config.fit_direct_search)

    def _fit_pose(self, c: Candidate, design: Design, ctx: ScanContext) -> FitResult:
        """The pose alone, with the design given, from the template pose."""
        return self._refine(self.spaces[c.pallet].segments(design), ctx.ranges, ctx.angles,
                            c.X_LP_init, self.config.fit_coarse_scales)

    def _fit(self, c: Candidate, design: Design, ctx: ScanContext,
             starts: list[tuple[float, float]],
             incumbent: tuple[FitResult, Design] | None = None
             ) -> list[tuple[float, FitResult, Design]]:
        """Direct-search fit of the pose; for a family, the design estimated with it
        (``_fit_design``); a drawing's pose is fitted from the starts only as restarts. From
        each start (shift along the face m, yaw deg) away from the
        incumbent's pose, or from the pose-only fit of the template pose (a face seen by few
        beams gives a yaw a degree or two off, from which the alternation of pose fit and design
        search does not come back). Returns (beam-range cost over one fixed sector, fit,
        design) of the incumbent and every start, best first."""
        space = self.spaces[c.pallet]
        scale = max(3 * self.sensor.noise.range_sigma, 0.015)
        start = incumbent[0] if incumbent else self._fit_pose(c, design, ctx)
        if space.family is None and incumbent is None:
            return [(0.0, start, design)]
        idx = sector(space.segments(space.template_model_design()), start.X_LP, ctx.angles,
                     ~np.isnan(ctx.ranges), margin=np.radians(5.0))
        a, r = ctx.angles[idx], np.where(np.isnan(ctx.ranges[idx]), np.inf, ctx.ranges[idx])

        def cost(f: FitResult, d: Design) -> float:
            return robust_cost(f.X_LP.to_array(), space.segments(d), a, r, scale)

        out = [(cost(*incumbent), *incumbent)] if incumbent else []
        seen: list[tuple[FitResult, tuple[FitResult, Design]]] = []
        for dy, dyaw in starts:
            X0 = start.X_LP @ Pose2(0.0, dy, np.radians(dyaw))
            first = self._refine(space.segments(design), ctx.ranges, ctx.angles, X0)
            if space.family is None:  # a drawing: the pose alone, from the shifted start
                f, d = first, design
            else:  # starts whose pose-only fits meet continue alike: fitted once
                same = next((r for p, r in seen if _same_pose(p.X_LP, first.X_LP)), None)
                f, d = same or self._fit_design(space, design, first, ctx.ranges, ctx.angles)
                seen.append((first, (f, d)))
            out.append((cost(f, d), f, d))
        out.sort(key=lambda t: t[0])  # stable: the incumbent wins ties
        return out

    def _fit_design(self, space: DesignSpace, design: Design, fit: FitResult, ranges,
                    angles) -> tuple[FitResult, Design]:
        """From the pose-only fit ``fit`` of ``design``: rounds of design search and pose
        refit, then the joint polish."""
        cfg = self.config
        sigma = self.sensor.noise.range_sigma
        scale = max(3 * sigma, 0.015)
        for _ in range(cfg.design_rounds):
            new, _, X = space.estimate(fit.X_LP, design, ranges, angles, scale)
            if new == design and X == fit.X_LP:
                break
            design = new
            fit = self._refine(space.segments(design), ranges, angles, X)
        how = polish if cfg.fit_polish == "gauss-newton" else polish_least_squares
        X, polished = how(space, design, fit.X_LP, ranges, angles, sigma, scale)
        moved = np.hypot(X.x - fit.X_LP.x, X.y - fit.X_LP.y)
        if moved < cfg.polish_max_move and np.all(np.isfinite(X.to_array())):
            fit, design = replace(fit, X_LP=Pose2(X.x, X.y, float(wrap_angle(X.yaw)))), polished
        return fit, design

    def _gate(self, c: Candidate, fit: FitResult, pr: PcpResult) -> tuple[CandidateStatus, str]:
        """The laser gates in order: status and reason of a fitted candidate."""
        cfg = self.config
        moved = np.hypot(fit.X_LP.x - c.X_LP_init.x, fit.X_LP.y - c.X_LP_init.y)
        turned = abs(float(wrap_angle(fit.X_LP.yaw - c.X_LP_init.yaw)))
        view = abs(float(wrap_angle(fit.X_LP.yaw - np.arctan2(fit.X_LP.y, fit.X_LP.x))))
        var = np.diag(fit.covariance)
        sd = np.sqrt(np.where(var >= 0.0, var, np.nan))  # a negative variance: not a pose
        max_conflicts = max(cfg.max_conflicts, int(cfg.max_conflict_fraction * pr.n_simulated))
        if pr.n_simulated < cfg.min_simulated_points:
            return REJECTED, (f"only {pr.n_simulated} beams would hit the fitted pallet "
                              f"(< {cfg.min_simulated_points})")
        if view > np.radians(cfg.max_view_angle_deg):
            return REJECTED, (f"entry face seen {np.degrees(view):.0f} deg off the line of "
                              f"sight (> {cfg.max_view_angle_deg:.0f})")
        if moved > 0.3 or turned > np.radians(15):
            return REJECTED, (f"fit left the candidate ({moved:.2f} m, "
                              f"{np.degrees(turned):.1f} deg)")
        if fit.n_inliers < 4:
            return REJECTED, "fit has fewer than 4 inlier beams"
        if not np.all(np.isfinite(sd)):  # too uncertain but finite: COARSE (_accuracy)
            return REJECTED, "the fit's covariance is not finite (the pose is not determined)"
        if pr.n_conflicts > max_conflicts:
            return REJECTED, (f"{pr.n_conflicts} scan points inside the pallet where its "
                              f"pockets must be free (PCP {100 * pr.pcp:.0f}%)")
        if pr.pcp >= cfg.pcp_accept and pr.n_depth < cfg.min_depth_points:
            return AMBIGUOUS, (
                f"PCP {100 * pr.pcp:.0f}% but only {pr.n_depth} point(s) behind the entry face: "
                "a 2D laser cannot tell a pallet seen head-on from block-like objects; "
                "needs the camera consensus")
        if pr.pcp >= cfg.pcp_accept:
            return ACCEPTED, (f"PCP {100 * pr.pcp:.0f}% >= {100 * cfg.pcp_accept:.0f}% with "
                              f"{pr.n_depth} points behind the entry face")
        if pr.pcp >= cfg.pcp_ambiguous:
            return AMBIGUOUS, (f"PCP {100 * pr.pcp:.0f}% in [{100 * cfg.pcp_ambiguous:.0f}, "
                               f"{100 * cfg.pcp_accept:.0f})%: needs the camera consensus")
        return REJECTED, f"PCP {100 * pr.pcp:.0f}% < {100 * cfg.pcp_ambiguous:.0f}%"

    def _model(self, name: str) -> PalletModel:
        return next(m for m in self.models if m.name == name)

    def _consensus(self, c: Candidate, ctx: ScanContext) -> None:
        """Ambiguous candidates: the camera decides (rlpf.camera_consensus, Algorithm 1 lines
        24-29). Neither image nor camera: no consensus possible, the candidate stays ambiguous
        (not a detection). Otherwise it is ACCEPTED only if the image confirms it, and
        REJECTED with the reason in every other case (missing, bad or black/saturated image,
        no calibration, pallet outside the image, edges that do not match, gate)."""
        if ctx.image is None and ctx.camera is None:
            c.reason += "; no camera image given, not accepted"
            return
        if ctx.camera is None:
            res = camera_consensus.ConsensusResult(
                camera_consensus.REJECT, "no camera calibration for the image",
                cause=camera_consensus.ConsensusReason.NO_CALIBRATION)
        else:
            try:
                cfg = self.config.consensus
                if ctx.prepared is None:  # the image's checks and projected points, once
                    ctx.prepared = camera_consensus.prepare_image(ctx.image, ctx.camera,
                                                                  ctx.points, cfg)
                # the front-face template of the geometry estimated for this candidate
                model = self.spaces[c.pallet].model(c.design or ())
                res = camera_consensus.consensus(
                    ctx.prepared, ctx.prepared.camera, model, c.X_LP,
                    self.config.laser_height, ctx.points, cfg)
            except Exception as e:  # noqa: BLE001 -- safety: any failure rejects
                res = camera_consensus.ConsensusResult(
                    camera_consensus.REJECT, f"camera consensus failed: {type(e).__name__}: {e}",
                    cause=camera_consensus.ConsensusReason.FAILED)
        c.camera = res.to_dict()
        c.status = ACCEPTED if res.accepted else REJECTED
        c.reason += f"; camera: {res.reason}"
        if c.status == ACCEPTED and c.pose_doubt:  # a pallet, but not its pose
            c.status = COARSE
            c.reason += "; the pose along the face stays in doubt: coarse"

    def _points_of(self, c: Candidate, points: np.ndarray) -> np.ndarray:
        """Points that belong to a fitted pallet: near its block outlines or inside it."""
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        segs = segments_in_L(c.segments if c.segments is not None
                             else self.segments[c.pallet], c.X_LP)
        near = point_segment_distance(points, segs) < 2 * self.coupling_distance
        m = next(m for m in self.models if m.name == c.pallet)
        p_P = c.X_LP.inverse() @ points
        inside = (p_P[:, 0] > -0.02) & (p_P[:, 0] < m.length + 0.02) & (
            np.abs(p_P[:, 1]) < m.width / 2 + 0.02)
        return near | inside
