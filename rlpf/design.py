"""The geometry a pallet hypothesis may have: one drawing, or a family's bank of designs.

A real pallet of a footprint is not the drawing (``models.pallet_family``). For a family the
finder estimates, per candidate and at the fitted pose, the design parameters a 2D scan at block
height observes (block depths per row, block widths per column, the middle row's offset) by a
coordinate search over the family's bank (``BANK_STEPS`` values per parameter from lo to hi) on
the same bounded beam-range cost the pose fit minimizes (``rlpf.fit.robust_cost``). The pose is
then refitted with that design. A drawing (``epal-800``) is a space of one design.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from models.frames import Pose2
from models.pallet import PalletModel, rectangles_to_segments
from models.pallet_family import BANK_STEPS, SEARCHED, FamilyFace
from rlpf import design_kernels, kernels
from rlpf.fit import robust_cost, robust_costs_grid
from rlpf.geometry import (
    _f64,
    beam_spacing,
    model_segments_P,
    predicted_ranges,
    range_jacobian,
    sector,
    silhouette_corners,
)

SEARCH_SWEEPS = 2  # coordinate-search sweeps over the searched parameters
# (m along the face, rad) offsets of the pose tried with each bank trial; a yaw grid of
# +-0.5 deg as well was tried: 2 fewer accepted, no fewer outliers, 3x the cost (S300, as-built)
SHIFT_GRID = tuple((dy, 0.0) for dy in (0.0, -0.015, 0.015, -0.03, 0.03))
COMPASS_FRACTIONS = (0.5, 0.25)  # compass steps after the bank, in bank steps
_SHIFTS = np.array(SHIFT_GRID, dtype=float)  # (K, 2) for the compiled search
_NO_SHIFT = np.zeros((1, 2))
SEGMENT_CACHE = 20000  # designs whose block outlines are kept (the bank has 5^5 = 3125)
AFFINE_TOLERANCE = 1e-9  # m, the affine outline map against the direct construction
Design = tuple[tuple[str, float], ...]  # sorted (parameter, value) pairs; () = the nominal


@dataclass
class DesignSpace:
    """The designs of one pallet type seen from one face, at the laser height ``z`` (m)."""

    name: str
    nominal: PalletModel
    z: float
    family: FamilyFace | None = None
    _segments: dict = field(default_factory=dict, repr=False)
    _affine_map: tuple | None = field(default=None, repr=False)
    _affine_checked: bool = field(default=False, repr=False)
    _boards_map: tuple | None = field(default=None, repr=False)  # see boards
    _boards_checked: bool = field(default=False, repr=False)
    _bank: np.ndarray | None = field(default=None, repr=False)  # the compiled search's
    _moves: np.ndarray | None = field(default=None, repr=False)  # (see _estimate_compiled)

    @staticmethod
    def of(model_or_family: PalletModel | FamilyFace, z: float) -> DesignSpace:
        if isinstance(model_or_family, FamilyFace):
            f = model_or_family
            return DesignSpace(f.name, f.nominal, z, f)
        return DesignSpace(model_or_family.name, model_or_family, z)

    def model(self, design: Design = ()) -> PalletModel:
        if not design or self.family is None:
            return self.nominal
        return self.family.design(dict(design))

    def footprint_model(self, design: Design = ()) -> PalletModel:
        """A model with the design's footprint (length, width): the nominal where the design
        sets only searched parameters (they leave the footprint alone), cheap to get."""
        if {k for k, _ in design} <= set(SEARCHED):
            return self.nominal
        return self.model(design)

    def boards(self, design: Design = ()) -> np.ndarray:
        """The boards of a design as boxes (k, 6) [x0, x1, y0, y1, z0, z1] in P (m). For a
        family, an affine function of the searched parameters like the block outlines (fitted
        on and checked against the designs' models once, ``_fit_boards``): building a design's
        model costs a millisecond. Otherwise (or where it does not hold) the model's."""
        if not self._boards_checked:
            self._boards_checked = True
            self._boards_map = self._fit_boards() if self.family is not None else None
        if self._boards_map is None or not {k for k, _ in design} <= set(SEARCHED):
            return _board_boxes(self.model(design))
        p0, b, A = self._boards_map
        d = dict(design)
        out = b.ravel()
        for j, k in enumerate(SEARCHED):
            out = out + (d.get(k, p0[j]) - p0[j]) * A[:, j]
        return out.reshape(b.shape)

    def _fit_boards(self):
        rg = self.family.family.ranges
        p0 = {k: rg[k].lo for k in SEARCHED}  # the models exist within the ranges only
        b = _board_boxes(self.model(_key(p0)))
        cols = []
        for k in SEARCHED:
            h = rg[k].hi - rg[k].lo
            d = _board_boxes(self.model(_key({**p0, k: rg[k].hi}))) if h > 1e-9 else b
            if d.shape != b.shape:
                return None
            cols.append((d - b).ravel() / max(h, 1e-9))
        fit = (np.array([p0[k] for k in SEARCHED]), b, np.stack(cols, axis=1))
        self._boards_map, self._boards_checked = fit, True
        for e in self.family.extremes() + [{k: rg[k].lo if j % 2 else rg[k].hi
                                            for j, k in enumerate(SEARCHED)}]:
            d = _board_boxes(self.model(_key(e)))
            if d.shape != b.shape or np.abs(self.boards(_key(e)) - d).max() > AFFINE_TOLERANCE:
                return None
        return fit

    def segments(self, design: Design = ()) -> np.ndarray:
        """Block outline segments (m, 2, 2) in P of a design at the laser height."""
        segs = self._segments.get(design)
        if segs is None:
            aff = self._affine()
            if aff is not None and design and {k for k, _ in design} <= set(SEARCHED):
                segs = self._affine_segments(aff, [dict(design)])[0]
            else:
                segs = self._direct_segments(design)
            if len(self._segments) > SEGMENT_CACHE:
                self._segments.clear()
            self._segments[design] = segs
        return segs

    def segments_of(self, designs: list[dict[str, float]]) -> np.ndarray:
        """Block outlines (D, m, 2, 2) of D designs (dicts of searched parameters) at once."""
        aff = self._affine()
        if aff is None:
            return np.stack([self.segments(_key(d)) for d in designs])
        return self._affine_segments(aff, designs)

    def _direct_segments(self, design: Design) -> np.ndarray:
        if self.family is None or not design:
            return model_segments_P(self.model(design), self.z)
        rects = self.family.block_sections_P(self.family.full_params(dict(design)), self.z)
        return rectangles_to_segments(rects)

    def _affine(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The block outlines as an affine function of the searched parameters p (the layout
        places every block edge at a linear combination of them): segments = b + A (p - p0),
        as (p0, b, A); checked against the direct construction at the family's extremes,
        None where it does not hold (a drawing, or a layout with a branch)."""
        if not self._affine_checked:
            self._affine_checked = True
            self._affine_map = self._fit_affine() if self.family is not None else None
        return self._affine_map

    def _fit_affine(self):
        rg = self.family.family.ranges
        p0 = {k: rg[k].nominal for k in SEARCHED}
        b = self._direct_segments(_key(p0))
        cols = []
        for k in SEARCHED:
            h = max(rg[k].hi - rg[k].lo, 1e-3)
            d = self._direct_segments(_key({**p0, k: p0[k] + h}))
            if d.shape != b.shape:
                return None
            cols.append((d - b).ravel() / h)
        aff = (np.array([p0[k] for k in SEARCHED]), b, np.stack(cols, axis=1))
        for e in self.family.extremes():
            d = self._direct_segments(_key(e))
            if d.shape != b.shape or np.abs(self._affine_segments(aff, [e])[0] - d).max(
                    ) > AFFINE_TOLERANCE:
                return None
        return aff

    @staticmethod
    def _affine_segments(aff, designs: list[dict[str, float]]) -> np.ndarray:
        """b + sum_j (p_j - p0_j) A[:, j], summed in the order of ``SEARCHED`` (the compiled
        ``kernels._affine_outline`` sums alike, so both give the same bits)."""
        p0, b, A = aff
        P = np.array([[d.get(k, p0[j]) for j, k in enumerate(SEARCHED)] for d in designs])
        out = np.repeat(b.reshape(1, -1), len(designs), axis=0)
        for j in range(len(p0)):
            out = out + (P[:, j:j + 1] - p0[j]) * A[None, :, j]
        return out.reshape(len(designs), *b.shape)

    def first_looks(self) -> list[Design]:
        """Designs tried at a template pose before any fit: the nominal and the extremes."""
        if self.family is None:
            return [()]
        return [()] + [tuple(sorted(e.items())) for e in self.family.extremes()]

    def template_model(self) -> PalletModel:
        """The design with the widest front blocks: narrower real blocks lie inside its
        template strips, and its fork openings are the narrowest (they must stay empty)."""
        if self.family is None:
            return self.nominal
        r = self.family.family.ranges
        return self.model(tuple(sorted({"column_width_outer": r["column_width_outer"].hi,
                                        "column_width_centre": r["column_width_centre"].hi,
                                        "row_depth_outer": r["row_depth_outer"].hi,
                                        "row_depth_middle": r["row_depth_middle"].hi
                                        }.items())))

    def pocket_widths(self) -> tuple[float, float]:
        """Narrowest and widest fork opening on the face over the designs (m)."""
        widths = []
        models = [self.nominal, self.template_model()]
        if self.family is not None:
            r = self.family.family.ranges
            models.append(self.model(tuple(sorted({
                "column_width_outer": r["column_width_outer"].lo,
                "column_width_centre": r["column_width_centre"].lo}.items()))))
        for m in models:
            p = m.pockets(self.z)
            widths += list(p[:, 1] - p[:, 0])
        return float(min(widths)), float(max(widths))

    def estimate(self, X_LP: Pose2, design: Design, ranges: np.ndarray, angles: np.ndarray,
                 scale: float) -> tuple[Design, float, Pose2]:
        """Coordinate search of the design near pose X_LP on the beam-range cost (width
        ``scale`` m): every trial design is tried at the pose shifted along the face by
        ``SHIFT_GRID`` (a block's width trades against the face's position, so a design change
        needs its shift to show its worth). Returns the best design, its cost and the pose it
        was found at. Ties keep the current value (and pose)."""
        if self.family is None:
            return design, float("nan"), X_LP
        usable = ~np.isnan(ranges)
        idx = sector(self.segments(self.template_model_design()), X_LP, angles, usable)
        if len(idx) < 3:
            return design, float("nan"), X_LP
        a, r = angles[idx], np.where(np.isnan(ranges[idx]), np.inf, ranges[idx])
        cur = dict(design) or {k: self.family.family.ranges[k].nominal for k in SEARCHED}
        best = robust_cost(X_LP.to_array(), self.segments(_key(cur)), a, r, scale)
        if kernels.ENABLED and self._affine() is not None and set(cur) == set(SEARCHED):
            return self._estimate_compiled(cur, X_LP, best, _f64(a), _f64(r), scale)
        return self._estimate_reference(cur, X_LP, best, a, r, scale)

    def _estimate_reference(self, cur: dict, X_LP: Pose2, best: float, a: np.ndarray,
                            r: np.ndarray, scale: float) -> tuple[Design, float, Pose2]:
        """``estimate``'s search after its first cost (``best``), one batched cast per
        parameter (``_best_of``): the reference of ``_estimate_compiled``."""
        values = self.family.bank_values()
        X = X_LP
        for _ in range(SEARCH_SWEEPS):
            changed = False
            for k in SEARCHED:
                trials = [cur] + [{**cur, k: v} for v in values[k] if v != cur[k]]
                cur, X, best, better = self._best_of(trials, cur, X, best, a, r, scale,
                                                     SHIFT_GRID)
                changed |= better
            if not changed:
                break
        # compass search below the bank's step: the bank's value may be half a step off
        rg = self.family.family.ranges
        for frac in COMPASS_FRACTIONS:
            for k in SEARCHED:
                step = frac * (rg[k].hi - rg[k].lo) / (BANK_STEPS - 1)
                vs = {round(float(np.clip(v, rg[k].lo, rg[k].hi)), 5)
                      for v in (cur[k] - step, cur[k] + step)} - {cur[k]}
                trials = [{**cur, k: v} for v in sorted(vs)]
                cur, X, best, _ = self._best_of(trials, cur, X, best, a, r, scale,
                                                ((0.0, 0.0),))
        return _key(cur), best, X

    def _estimate_compiled(self, cur: dict, X_LP: Pose2, best: float, a: np.ndarray,
                           r: np.ndarray, scale: float) -> tuple[Design, float, Pose2]:
        """``estimate``'s search after its first cost, each pass over the parameters one
        compiled call (``kernels.design_pass``): the same trials in the same order, the same
        costs and ties."""
        aff = self._affine()
        p = np.array([cur[k] for k in SEARCHED], dtype=float)
        pose = X_LP.to_array()
        if self._bank is None:  # (parameters, bank values) NaN-padded; the pass skips cur
            self._moves = kernels.edges_moved(aff)
            values = self.family.bank_values()
            self._bank = np.full((len(SEARCHED), max(map(len, values.values()))), np.nan)
            for j, k in enumerate(SEARCHED):
                self._bank[j, :len(values[k])] = values[k]
        best, _ = kernels.design_pass(aff, self._moves, p, self._bank, True, SEARCH_SWEEPS,
                                      pose, _SHIFTS, a, r, scale, best)
        rg = self.family.family.ranges
        for frac in COMPASS_FRACTIONS:
            trials = np.full((len(SEARCHED), 2), np.nan)
            for j, k in enumerate(SEARCHED):
                lo, hi = rg[k].lo, rg[k].hi
                step = frac * (hi - lo) / (BANK_STEPS - 1)
                c = float(p[j])  # min/max: np.clip's value on floats
                vs = sorted({round(min(max(v, lo), hi), 5) for v in (c - step, c + step)} - {c})
                trials[j, :len(vs)] = vs
            best, _ = kernels.design_pass(aff, self._moves, p, trials, False, 1, pose,
                                          _NO_SHIFT, a, r, scale, best)
        design = _key({k: float(v) for k, v in zip(SEARCHED, p, strict=True)})
        X = X_LP if np.array_equal(pose, X_LP.to_array()) else Pose2(*map(float, pose))
        return design, best, X

    def _best_of(self, trials: list[dict], cur: dict, X: Pose2, best: float, a, r, scale,
                 shifts: tuple[tuple[float, float], ...]) -> tuple[dict, Pose2, float, bool]:
        """The trial design and shift along the face of lowest cost if it beats ``best`` (the
        first of equals: earlier trials, then smaller shifts), in one batched cast; else the
        current design and pose."""
        if not trials:
            return cur, X, best, False
        poses = np.array([(X @ Pose2(0.0, dy, dyaw)).to_array() for dy, dyaw in shifts])
        costs = robust_costs_grid(poses, self.segments_of(trials), a, r, scale)
        j, k = np.unravel_index(int(np.argmin(costs)), costs.shape)
        if costs[j, k] < best - 1e-9:
            return trials[j], Pose2(*poses[k]), float(costs[j, k]), True
        return cur, X, best, False

    def template_model_design(self) -> Design:
        return () if self.family is None else _key({
            "row_depth_outer": self.family.family.ranges["row_depth_outer"].hi,
            "row_depth_middle": self.family.family.ranges["row_depth_middle"].hi})


def _board_boxes(model: PalletModel) -> np.ndarray:
    """The boards of a model as boxes (k, 6) [x0, x1, y0, y1, z0, z1] in P (m)."""
    return np.array([[*b.x, *b.y, *b.z] for b in model.boxes if b.kind == "board"],
                    dtype=float).reshape(-1, 6)


def _key(p: dict[str, float]) -> Design:
    return tuple(sorted((k, float(v)) for k, v in p.items()))


FD_STEP = 0.002  # m, finite-difference step of the design parameters
POLISH_ITERATIONS = 4  # joint Gauss-Newton steps on pose and design after the design search


def _joint_jacobian(space: DesignSpace, cur: dict, X_LP: Pose2, a: np.ndarray, r: np.ndarray,
                    scale: float):
    """Residuals and Jacobians (pose; searched design parameters by central differences) of
    the stable beams on block faces within ``scale`` of the model."""
    segs = space.segments(_key(cur))
    rh, hit = predicted_ranges(segs, X_LP, a)
    with np.errstate(invalid="ignore"):
        e = r - rh
        ok = np.isfinite(rh) & np.isfinite(r) & (np.abs(e) < scale)
    cols, keys = [], []
    for k in SEARCHED:
        rg = space.family.family.ranges[k]
        if rg.hi - rg.lo < 1e-9:
            continue
        lo, hi, s_lo, s_hi = _fd_designs(space, cur, k)
        r_lo, h_lo = predicted_ranges(s_lo, X_LP, a)
        r_hi, h_hi = predicted_ranges(s_hi, X_LP, a)
        same = (h_lo == hit) & (h_hi == hit)
        ok &= same
        with np.errstate(invalid="ignore"):
            cols.append(np.where(same, (r_hi - r_lo) / (hi - lo), 0.0))
        keys.append(k)
    if not keys or ok.sum() < 3:
        return None
    J_p = range_jacobian(segs, X_LP, a[ok], hit[ok])
    return e[ok], J_p, np.stack(cols, axis=1)[ok], keys, hit[ok], a[ok]


def _prior(space: DesignSpace, keys: list[str]) -> np.ndarray:
    r = space.family.family.ranges
    return np.diag([12.0 / (r[k].hi - r[k].lo) ** 2 for k in keys])


def _beams(space: DesignSpace, design: Design, X_LP: Pose2, ranges, angles):
    usable = ~np.isnan(ranges)
    idx = sector(space.segments(design), X_LP, angles, usable)
    return angles[idx], np.where(np.isnan(ranges[idx]), np.inf, ranges[idx])


def _silhouette_targets(segs: np.ndarray, X_LP: Pose2, angles: np.ndarray,
                        ranges: np.ndarray, scale: float, sil: np.ndarray) -> np.ndarray:
    """Bearing (rad) at which the scan puts each silhouette corner ``sil`` of the model: the
    middle between the last beam on the block and the first beam behind it (NaN where the scan
    shows no such transition within 3 beams of the model's corner)."""
    corners = X_LP @ segs[sil, 0]
    phi = np.arctan2(corners[:, 1], corners[:, 0])
    r_c = np.hypot(corners[:, 0], corners[:, 1])
    out = np.full(len(sil), np.nan)
    if len(angles) < 2:
        return out
    d = beam_spacing(angles)
    r_data = np.where(np.isnan(ranges), np.inf, ranges)
    for n, (ph, rc) in enumerate(zip(phi, r_c, strict=True)):
        i0 = int(np.clip(np.searchsorted(angles, ph), 3, len(angles) - 4))
        k = np.arange(i0 - 3, i0 + 4)
        rh, _ = predicted_ranges(segs, X_LP, angles[k])
        with np.errstate(invalid="ignore"):
            on = np.abs(r_data[k] - rh) < scale
            behind = ~(r_data[k] < rc + 0.05)
        side = np.sign(ph - angles[k])  # +1: beam before the corner (smaller bearing)
        # the block is on the side where the model's beams hit at about the corner's range
        with np.errstate(invalid="ignore"):
            at_corner = np.abs(rh - rc) < 0.1
        blk_before = at_corner[side > 0].sum() >= at_corner[side < 0].sum()
        best = None
        for j in range(len(k) - 1):
            a_on, b_on = (j, j + 1) if blk_before else (j + 1, j)
            if on[a_on] and behind[b_on]:
                mid = 0.5 * (angles[k[j]] + angles[k[j + 1]])
                if best is None or abs(mid - ph) < abs(best - ph):
                    best = mid
        if best is not None and abs(best - ph) <= 2 * d:
            out[n] = best
    return out


def polish(space: DesignSpace, design: Design, X_LP: Pose2, ranges: np.ndarray,
           angles: np.ndarray, range_sigma: float, scale: float) -> tuple[Pose2, Design]:
    """``polish_reference`` compiled (``rlpf.design_kernels``) where the kernels are enabled
    and the family's outlines are affine in its parameters; the same steps to rounding."""
    if space.family is None or not design:
        return X_LP, design
    cur = dict(design)
    aff = space._affine()
    if not (kernels.ENABLED and aff is not None and set(cur) == set(SEARCHED)
            and len(angles) >= 7):
        return polish_reference(space, design, X_LP, ranges, angles, range_sigma, scale)
    _, p, keys, lo, hi = _compiled_args(space, cur)
    pose = X_LP.to_array()
    design_kernels.polish(aff, p, keys, lo, hi, pose, _f64(angles), _f64(ranges), range_sigma,
                          scale, beam_spacing(angles), POLISH_ITERATIONS)
    return Pose2(*map(float, pose)), _key({k: float(v) for k, v in zip(SEARCHED, p,
                                                                       strict=True)})


def polish_reference(space: DesignSpace, design: Design, X_LP: Pose2, ranges: np.ndarray,
                     angles: np.ndarray, range_sigma: float, scale: float
                     ) -> tuple[Pose2, Design]:
    """Joint Gauss-Newton steps on the pose and the (continuous) design parameters from the
    bank's best: the range residuals of the beams on block faces, and the bearing residuals of
    the silhouette corners (where the scan puts each edge between two beams, variance
    dtheta^2 / 12), with the family's ranges as bounds and their uniform prior. The range cost
    alone is flat along a face between beams, and the design search at a fixed pose trades a
    face's position against its blocks' widths; the corners fix both."""
    if space.family is None or not design:
        return X_LP, design
    cur = dict(design)
    w = 1.0 / max(range_sigma, 1e-4) ** 2
    rg = space.family.family.ranges
    for _ in range(POLISH_ITERATIONS):
        a, r = _beams(space, _key(cur), X_LP, ranges, angles)
        jac = _joint_jacobian(space, cur, X_LP, a, r, scale)
        if jac is None:
            break
        e, J_p, J_d, keys, _, _ = jac
        J = np.hstack([J_p, J_d])
        H, g = J.T @ J * w, J.T @ e * w
        segs = space.segments(_key(cur))
        sc = silhouette_corners(segs, X_LP, angles)
        if sc is not None:
            sil, g_p, d_dp, w_b = sc
            target = _silhouette_targets(segs, X_LP, angles, ranges, scale, sil)
            ok = np.isfinite(target)
            if ok.any():
                c = X_LP @ segs[sil[ok], 0]
                e_s = np.angle(np.exp(1j * (target[ok] - np.arctan2(c[:, 1], c[:, 0]))))
                G = np.hstack([g_p[ok], _corner_design_jacobian(space, cur, keys, X_LP,
                                                                sil[ok], d_dp[ok])])
                H, g = H + G.T @ G * w_b, g + G.T @ e_s * w_b
        H[3:, 3:] += _prior(space, keys)
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
            break
        # minimum-norm step: a direction the scan does not observe stays where it is
        dx = np.linalg.lstsq(H, g, rcond=1e-12)[0]
        X_LP = Pose2(X_LP.x + dx[0], X_LP.y + dx[1], X_LP.yaw + dx[2])
        for k, dk in zip(keys, dx[3:], strict=True):
            cur[k] = round(float(np.clip(cur[k] + dk, rg[k].lo, rg[k].hi)), 4)
        if np.all(np.abs(dx[:3]) < 1e-4):
            break
    return X_LP, _key(cur)


def polish_least_squares(space: DesignSpace, design: Design, X_LP: Pose2, ranges: np.ndarray,
                         angles: np.ndarray, range_sigma: float, scale: float
                         ) -> tuple[Pose2, Design]:
    """The library peer of ``polish``: scipy's ``least_squares`` (trust-region reflective,
    the family's ranges as bounds, two-point Jacobian) on the same residuals: the ranges of the
    beams on block faces and the bearings of the silhouette corners, both selected (with the
    corners' targets) at the start and weighted by their sigmas."""
    if space.family is None or not design:
        return X_LP, design
    rg = space.family.family.ranges
    keys = [k for k in SEARCHED if rg[k].hi - rg[k].lo > 1e-9]
    cur = dict(design)
    a, r = _beams(space, design, X_LP, ranges, angles)
    segs = space.segments(design)
    rh, hit = predicted_ranges(segs, X_LP, a)
    with np.errstate(invalid="ignore"):
        on = np.isfinite(rh) & np.isfinite(r) & (np.abs(r - rh) < scale)
    sc = silhouette_corners(segs, X_LP, angles)
    sil = target = np.zeros(0)
    w_b = 0.0
    if sc is not None:
        sil, _, _, w_b = sc
        target = _silhouette_targets(segs, X_LP, angles, ranges, scale, sil)
        sil, target = sil[np.isfinite(target)], target[np.isfinite(target)]

    def residuals(z: np.ndarray) -> np.ndarray:
        X = Pose2(*z[:3])
        sg = space.segments_of([{**cur, **dict(zip(keys, z[3:], strict=True))}])[0]
        rr = predicted_ranges(sg, X, a[on])[0]
        e = np.where(np.isfinite(rr), r[on] - rr, scale) / max(range_sigma, 1e-4)
        c = X @ sg[sil.astype(int), 0] if len(sil) else np.zeros((0, 2))
        e_s = np.angle(np.exp(1j * (target - np.arctan2(c[:, 1], c[:, 0])))) * np.sqrt(w_b)
        return np.concatenate([e, e_s])

    z0 = np.r_[X_LP.to_array(), [cur[k] for k in keys]]
    lo = np.r_[z0[:3] - 0.1, [rg[k].lo for k in keys]]
    hi = np.r_[z0[:3] + 0.1, [rg[k].hi for k in keys]]
    if on.sum() < 3:
        return X_LP, design
    res = least_squares(residuals, np.clip(z0, lo, hi), bounds=(lo, hi), method="trf",
                        max_nfev=POLISH_LSQ_EVALUATIONS)
    z = res.x
    return Pose2(*z[:3]), _key({**cur, **{k: round(float(v), 4) for k, v in zip(
        keys, z[3:], strict=True)}})


POLISH_LSQ_EVALUATIONS = 60  # residual evaluations of the least-squares peer


def _corner_design_jacobian(space: DesignSpace, cur: dict, keys: list[str], X_LP: Pose2,
                            sil: np.ndarray, d_dp: np.ndarray) -> np.ndarray:
    """d bearing / d design parameter (n, len(keys)) of the corners ``sil``, by central
    differences of their positions in P."""
    R = X_LP.rotation()
    out = np.zeros((len(sil), len(keys)))
    for j, k in enumerate(keys):
        lo, hi, s_lo, s_hi = _fd_designs(space, cur, k)
        out[:, j] = np.einsum("ij,ij->i", d_dp, (s_hi[sil, 0] - s_lo[sil, 0]) @ R.T) / (hi - lo)
    return out


def _fd_designs(space: DesignSpace, cur: dict, k: str):
    """The central-difference pair of designs for parameter k (``FD_STEP`` each way, clipped
    to the family's range): (lo, hi, their block outline segments)."""
    rg = space.family.family.ranges[k]
    lo, hi = max(cur[k] - FD_STEP, rg.lo), min(cur[k] + FD_STEP, rg.hi)
    return lo, hi, space.segments(_key({**cur, k: lo})), space.segments(_key({**cur, k: hi}))


def design_marginal_covariance(space: DesignSpace, design: Design, X_LP: Pose2,
                               ranges: np.ndarray, angles: np.ndarray, range_sigma: float,
                               scale: float, info_pose: np.ndarray
                               ) -> tuple[np.ndarray, dict[str, float]]:
    """Covariance (3x3) of the pose with the design parameters and the block tolerances
    marginalized out, and the variance (m^2) of each searched design parameter (empty when
    there is none).

    The joint information on (pose, searched design parameters, the offset of every block side
    seen along its normal): the beams on block faces (range Jacobian; in the design by central
    differences of ``FD_STEP``), the silhouette corners (bearing Jacobian; a corner moves with
    the design too: an opening's edge is a block width away from the pallet's side), the
    family's range of each parameter as its prior, a uniform of variance (hi - lo)^2 / 12, and
    the family's ``block_tolerance`` (1 sigma) as the prior of each side's offset: the beams on
    one block face share its offset, so more beams do not average it away. The pose covariance
    is the inverse of the Schur complement: a pose that trades off against a block's size (a
    face's position against its blocks' widths) or against the blocks' misalignment is
    reported as uncertain. ``info_pose`` (the fit's pose information) is used where there is
    no design to marginalize (a drawing, or too few beams)."""
    if space.family is None or not design:
        return np.linalg.inv(info_pose), {}
    a, r = _beams(space, design, X_LP, ranges, angles)
    cur = dict(design)
    compiled = _compiled_args(space, cur)
    jac = (_joint_jacobian(space, cur, X_LP, a, r, scale) if compiled is None
           else _joint_jacobian_compiled(space, compiled, X_LP, a, r, scale))
    if jac is None:
        return np.linalg.inv(info_pose), {}
    _, J_p, J_d, keys, hit, a_ok = jac
    segs = space.segments(design)
    sc = silhouette_corners(segs, X_LP, angles)
    sides = _seen_sides(hit, sc)
    w = 1.0 / max(range_sigma, 1e-4) ** 2
    J = np.hstack([J_p, J_d, _side_range_columns(segs, X_LP, a_ok, hit, sides)])
    H = J.T @ J * w
    nd = len(keys)
    H[3:3 + nd, 3:3 + nd] += _prior(space, keys)
    tol = max(space.family.family.block_tolerance, MIN_SIDE_TOLERANCE)
    H[3 + nd:, 3 + nd:] += np.eye(len(sides)) / tol**2
    if sc is not None:
        sil, g_p, d_dp, w_b = sc
        G_d = (_corner_design_jacobian(space, cur, keys, X_LP, sil, d_dp) if compiled is None
               else design_kernels.corner_design_jacobian(*compiled, X_LP.yaw, sil, d_dp))
        G = np.hstack([g_p, G_d, _side_corner_columns(segs, X_LP, sil, d_dp, sides)])
        H += G.T @ G * w_b
    return _schur_pose_covariance(H, keys)


def _compiled_args(space: DesignSpace, cur: dict) -> tuple | None:
    """(affine map, searched parameters, indices of those with a range, lo, hi) for the
    compiled Jacobians (``rlpf.design_kernels``), or None where they do not apply."""
    aff = space._affine()
    if not (kernels.ENABLED and aff is not None and set(cur) == set(SEARCHED)):
        return None
    rg = space.family.family.ranges
    return (aff, np.array([cur[k] for k in SEARCHED], dtype=float),
            np.array([j for j, k in enumerate(SEARCHED) if rg[k].hi - rg[k].lo >= 1e-9],
                     dtype=np.int64),
            np.array([rg[k].lo for k in SEARCHED]), np.array([rg[k].hi for k in SEARCHED]))


def _joint_jacobian_compiled(space: DesignSpace, args: tuple, X_LP: Pose2, a: np.ndarray,
                             r: np.ndarray, scale: float):
    """``_joint_jacobian`` by ``design_kernels.joint_rows`` (same rows, to rounding)."""
    keys = [SEARCHED[j] for j in args[2]]
    e, J_p, J_d, hit, a_ok = design_kernels.joint_rows(*args, X_LP.to_array(), _f64(a),
                                                       _f64(r), scale)
    if not keys or len(e) < 3:
        return None
    return e, J_p, J_d, keys, hit, a_ok


def _schur_pose_covariance(H: np.ndarray, keys: list[str]) -> tuple[np.ndarray, dict]:
    """Pose covariance (3x3) from the joint information H (pose first) by the Schur
    complement, and the design variances; NaN where H does not determine them (the finder
    then rejects the fit as too uncertain)."""
    A, B, D = H[:3, :3], H[:3, 3:], H[3:, 3:]
    try:
        cov = np.linalg.inv(H + 1e-12 * np.eye(len(H)))
        pose = np.linalg.inv(A - B @ np.linalg.solve(D, B.T))
    except np.linalg.LinAlgError:
        return np.full((3, 3), np.nan), {k: float("nan") for k in keys}
    return pose, {k: float(cov[3 + j, 3 + j]) for j, k in enumerate(keys)}


MIN_SIDE_TOLERANCE = 1e-4  # m, floor of a side's offset prior (a family of exact blocks)


def _seen_sides(hit: np.ndarray, sc) -> np.ndarray:
    """Outline segments (block sides) that beams hit or whose corners are silhouettes: each
    silhouette corner (the start of segment j) lies on side j and on the side before it in the
    same rectangle (4 segments per block, ``rectangles_to_segments``)."""
    seen = set(int(j) for j in hit)
    if sc is not None:
        for j in sc[0]:
            seen |= set(_corner_sides(j))
    return np.array(sorted(seen), dtype=int)


def _corner_sides(j: int) -> tuple[int, int]:
    """The two sides of the corner that starts segment j: side j and the one before it in
    the same rectangle (4 segments per block)."""
    return int(j), int(4 * (j // 4) + (j - 1) % 4)


def _side_normals_L(segs: np.ndarray, X_LP: Pose2, sides: np.ndarray) -> np.ndarray:
    e = segs[sides, 1] - segs[sides, 0]
    n_P = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1, keepdims=True)
    return n_P @ X_LP.rotation().T


def _side_range_columns(segs: np.ndarray, X_LP: Pose2, a: np.ndarray, hit: np.ndarray,
                        sides: np.ndarray) -> np.ndarray:
    """d range / d (offset of each side along its outward normal), (beams, sides): a beam
    along unit d meets the moved line n . p = c + delta at r = (c + delta) / (n . d)."""
    n_L = _side_normals_L(segs, X_LP, sides)
    col = {int(j): k for k, j in enumerate(sides)}
    out = np.zeros((len(a), len(sides)))
    k = np.array([col[int(j)] for j in hit], dtype=int)
    nd = n_L[k, 0] * np.cos(a) + n_L[k, 1] * np.sin(a)
    out[np.arange(len(a)), k] = 1.0 / nd
    return out


def _side_corner_columns(segs: np.ndarray, X_LP: Pose2, sil: np.ndarray, d_dp: np.ndarray,
                         sides: np.ndarray) -> np.ndarray:
    """d bearing / d side offset (corners, sides): a corner moves with both of its sides."""
    n_L = _side_normals_L(segs, X_LP, sides)
    col = {int(j): k for k, j in enumerate(sides)}
    out = np.zeros((len(sil), len(sides)))
    for i, j in enumerate(sil):
        for side in _corner_sides(j):
            out[i, col[side]] = d_dp[i] @ n_L[col[side]]
    return out


@dataclass
class DesignTrack:
    """One pallet's geometry over scans: the information-weighted mean of its design
    estimates (the blocks do not change while the pose does). Feed it each accepted
    detection's design and variances (``Candidate.design``, ``Candidate.design_var``), and
    pass ``geometry()`` to the next ``PalletFinder.find`` for that pallet: its design search
    starts there, and once ``settled`` the finder keeps it instead of searching again."""

    mean: dict[str, float] = field(default_factory=dict)
    info: dict[str, float] = field(default_factory=dict)  # 1 / variance (m^-2)
    n: int = 0
    settle_after: int = 3  # estimates before the geometry is kept fixed

    def update(self, design: Design, var: dict[str, float]) -> None:
        for k, v in design:
            w = 1.0 / max(var.get(k, np.inf), 1e-10)
            if not np.isfinite(w) or w <= 0:
                continue
            m, i = self.mean.get(k, v), self.info.get(k, 0.0)
            self.mean[k], self.info[k] = (m * i + v * w) / (i + w), i + w
        self.n += 1

    @property
    def settled(self) -> bool:
        return self.n >= self.settle_after

    def geometry(self) -> Design:
        return _key(self.mean) if self.mean else ()
