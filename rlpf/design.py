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

from models.frames import Pose2
from models.pallet import PalletModel
from models.pallet_family import SEARCHED, FamilyFace
from rlpf.fit import robust_cost
from rlpf.geometry import (
    model_segments_P,
    predicted_ranges,
    range_jacobian,
    sector,
    silhouette_information,
)

SEARCH_SWEEPS = 2  # coordinate-search sweeps over the searched parameters
Design = tuple[tuple[str, float], ...]  # sorted (parameter, value) pairs; () = the nominal


@dataclass
class DesignSpace:
    """The designs of one pallet type seen from one face, at the laser height ``z`` (m)."""

    name: str
    nominal: PalletModel
    z: float
    family: FamilyFace | None = None
    _segments: dict = field(default_factory=dict, repr=False)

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

    def segments(self, design: Design = ()) -> np.ndarray:
        """Block outline segments (m, 2, 2) in P of a design at the laser height."""
        if design not in self._segments:
            self._segments[design] = model_segments_P(self.model(design), self.z)
        return self._segments[design]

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
                 scale: float) -> tuple[Design, float]:
        """Coordinate search of the design at pose X_LP on the beam-range cost (width
        ``scale`` m); returns the best design and its cost. Ties keep the current value."""
        if self.family is None:
            return design, float("nan")
        usable = ~np.isnan(ranges)
        idx = sector(self.segments(self.template_model_design()), X_LP, angles, usable)
        if len(idx) < 3:
            return design, float("nan")
        a, r = angles[idx], np.where(np.isnan(ranges[idx]), np.inf, ranges[idx])
        x = X_LP.to_array()
        cur = dict(design) or {k: self.family.family.ranges[k].nominal for k in SEARCHED}
        best = robust_cost(x, self.segments(_key(cur)), a, r, scale)
        values = self.family.bank_values()
        for _ in range(SEARCH_SWEEPS):
            changed = False
            for k in SEARCHED:
                for v in values[k]:
                    if v == cur[k]:
                        continue
                    trial = {**cur, k: v}
                    cost = robust_cost(x, self.segments(_key(trial)), a, r, scale)
                    if cost < best - 1e-9:
                        best, cur, changed = cost, trial, True
            if not changed:
                break
        return _key(cur), best

    def template_model_design(self) -> Design:
        return () if self.family is None else _key({
            "row_depth_outer": self.family.family.ranges["row_depth_outer"].hi,
            "row_depth_middle": self.family.family.ranges["row_depth_middle"].hi})


def _key(p: dict[str, float]) -> Design:
    return tuple(sorted((k, float(v)) for k, v in p.items()))


FD_STEP = 0.002  # m, finite-difference step of the design parameters


def design_marginal_covariance(space: DesignSpace, design: Design, X_LP: Pose2,
                               ranges: np.ndarray, angles: np.ndarray, range_sigma: float,
                               scale: float, info_pose: np.ndarray) -> np.ndarray:
    """Covariance (3x3) of the pose with the design parameters marginalized out.

    ``info_pose`` (the fit's pose information) is used where the design cannot be: no family,
    or too few beams. The silhouette corners inform the pose, and the beams on block faces
    inform the pose and the searched design
    parameters jointly (range Jacobian in the design by central differences of ``FD_STEP``);
    the family's range of each parameter is its prior, a uniform of variance (hi - lo)^2 / 12.
    The pose covariance is the inverse of the Schur complement: a pose that trades off against
    a block's size (a face's position against its blocks' widths) is reported as uncertain."""
    if space.family is None or not design:
        return np.linalg.inv(info_pose)
    usable = ~np.isnan(ranges)
    segs = space.segments(design)
    idx = sector(segs, X_LP, angles, usable)
    a, r = angles[idx], np.where(np.isnan(ranges[idx]), np.inf, ranges[idx])
    rh, hit = predicted_ranges(segs, X_LP, a)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(rh) & np.isfinite(r) & (np.abs(r - rh) < scale)
    cur = dict(design)
    cols, keys = [], []
    for k in SEARCHED:
        rg = space.family.family.ranges[k]
        if rg.hi - rg.lo < 1e-9:
            continue
        lo, hi = max(cur[k] - FD_STEP, rg.lo), min(cur[k] + FD_STEP, rg.hi)
        r_lo, h_lo = predicted_ranges(space.segments(_key({**cur, k: lo})), X_LP, a)
        r_hi, h_hi = predicted_ranges(space.segments(_key({**cur, k: hi})), X_LP, a)
        same = (h_lo == hit) & (h_hi == hit)
        ok &= same
        with np.errstate(invalid="ignore"):
            cols.append(np.where(same, (r_hi - r_lo) / (hi - lo), 0.0))
        keys.append(k)
    if not keys or ok.sum() < 3:
        return np.linalg.inv(info_pose)
    J_p = range_jacobian(segs, X_LP, a[ok], hit[ok])
    J_d = np.stack(cols, axis=1)[ok]
    w = 1.0 / max(range_sigma, 1e-4) ** 2
    prior = np.diag([12.0 / (space.family.family.ranges[k].hi
                             - space.family.family.ranges[k].lo) ** 2 for k in keys])
    # the joint information: silhouette corners (pose only), ranges (pose and design), prior
    A = silhouette_information(segs, X_LP, angles) + J_p.T @ J_p * w
    B = J_p.T @ J_d * w
    D = J_d.T @ J_d * w + prior
    schur = A - B @ np.linalg.solve(D, B.T)
    return np.linalg.inv(schur)
