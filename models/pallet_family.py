"""Pallet families: one footprint and block grid, and the ranges real pallets of it take.

A pallet *type* in the field is not one drawing. Pallets of the EPAL 1200 x 800 footprint made
by others (and EPALs within their tolerances, or worn) differ from the EN 13698-1 drawing by
centimetres: narrower block faces, shallower blocks, middle and rear rows deeper. A
:class:`PalletFamily` says which geometry a pallet of a footprint may have: the nominal value
and the range [lo, hi] of each *design parameter* (block depths and widths per row and column,
the middle row's offset, board thicknesses, the footprint), with the source of the ranges in its
data file (``models/data/pallet_families``).

Frames as in :mod:`models.pallet`: body frame B (pallet centre on the floor, x along the length,
y along the width), pallet frame P of a face (entry-face centre, x into the pockets). A design
is built into the same YAML schema as the shipped drawings and through the one builder,
:func:`models.pallet.pallet_from_dict`, so a family design and a drawing are the same kind of
:class:`~models.pallet.PalletModel`.

Two uses, never sharing an object: the finder estimates a candidate's design parameters within
the family's ranges (:meth:`FamilyFace.design`, a bank of designs), and the simulator draws the
world's pallets *as built* (:meth:`FamilyFace.sample`: per-block deviations on top of the design,
wear and damage), so the world's pallet is never one of the finder's designs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from models.errors import ModelError, UnknownModelError
from models.loader import catalogue, read_yaml, require
from models.pallet import PalletModel, pallet_from_dict

# design parameters of a 3 x 3 block pallet (m); rows run along y_B (across the length x_B),
# columns along x_B. "outer" rows/columns are flush with the outline.
PARAMS = ("length", "width", "row_depth_outer", "row_depth_middle", "column_width_outer",
          "column_width_centre", "middle_row_offset", "bottom_board", "block_height",
          "cross_board", "deck_board")
# the parameters a 2D scan at block height observes, searched by the finder per candidate;
# the others (footprint tolerance, board thicknesses) stay at their nominal value there
SEARCHED = ("row_depth_outer", "row_depth_middle", "column_width_outer",
            "column_width_centre", "middle_row_offset")
BANK_STEPS = 5  # values per searched parameter in the finder's bank: lo .. hi evenly


@dataclass(frozen=True)
class ParamRange:
    """lo <= nominal <= hi (m)."""

    lo: float
    nominal: float
    hi: float

    def values(self, n: int) -> tuple[float, ...]:
        if self.hi - self.lo < 1e-9:
            return (self.nominal,)
        return tuple(float(v) for v in np.round(np.linspace(self.lo, self.hi, n), 6))


@dataclass(frozen=True)
class Wear:
    """Probabilities of the damage the world draws on a pallet as built (per pallet)."""

    chipped_block: float = 0.0  # a block with a corner broken off (10-40 mm)
    missing_block: float = 0.0  # a middle or rear block missing
    displaced_board: float = 0.0  # a bottom board shifted sideways (10-40 mm)


@dataclass(frozen=True, eq=False)  # compared and hashed by identity (loaded once)
class PalletFamily:
    name: str
    description: str
    source: str
    ranges: dict[str, ParamRange]
    faces: tuple[str, ...]  # "length" (the face across the width, e.g. EPAL's 800) / "width"
    face_names: tuple[str, ...]  # e.g. ("800", "1200")
    block_tolerance: float  # m, 1 sigma, per block and side, of a pallet as built
    wear: Wear
    color_rgb: tuple[float, float, float]

    def face(self, face_name: str) -> FamilyFace:
        if face_name not in self.face_names:
            raise UnknownModelError(f"pallet family {self.name!r} has no face {face_name!r}; "
                                    f"faces: {', '.join(self.face_names)}")
        return FamilyFace(self, face_name)

    def nominal(self) -> dict[str, float]:
        return {k: r.nominal for k, r in self.ranges.items()}


def _layout(p: dict[str, float]) -> tuple[list[tuple], list[tuple]]:
    """Blocks and boards of design p in B: (name, cx, cy, dx, dy, z0, z1) each (m). The one
    layout of a 3 x 3 block pallet, used for its PalletModel and for its fast block sections."""
    L, W = p["length"], p["width"]
    dr_o, dr_m = p["row_depth_outer"], p["row_depth_middle"]
    wc_o, wc_c = p["column_width_outer"], p["column_width_centre"]
    zb, hb, zc, zd = p["bottom_board"], p["block_height"], p["cross_board"], p["deck_board"]
    rows = [(-(L - dr_o) / 2, dr_o), (p["middle_row_offset"], dr_m), ((L - dr_o) / 2, dr_o)]
    cols = [(-(W - wc_o) / 2, wc_o), (0.0, wc_c), ((W - wc_o) / 2, wc_o)]
    top = zb + hb
    blocks = [(f"block_{i}{j}", x, y, dx, dy, zb, top)
              for i, (x, dx) in enumerate(rows) for j, (y, dy) in enumerate(cols)]
    boards = [(f"bottom_{j}", 0.0, y, L, dy, 0.0, zb) for j, (y, dy) in enumerate(cols)]
    boards += [(f"cross_{i}", x, 0.0, dx, W, top, top + zc) for i, (x, dx) in enumerate(rows)]
    boards += [(f"deck_{j}", 0.0, y, L, dy, top + zc, top + zc + zd)
               for j, (y, dy) in enumerate(cols)]
    return blocks, boards


def _X_BP(kind: str, p: dict[str, float]) -> list[float]:
    """Pose [x, y, yaw] in B of the pallet frame P of a face of kind 'length' or 'width'."""
    return [-p["length"] / 2, 0.0, 0.0] if kind == "length" else [0.0, -p["width"] / 2,
                                                                 math.pi / 2]


def _outline_dict(fam: PalletFamily, p: dict[str, float]) -> dict:
    """The design p of family fam as a dict of the pallet YAML schema (models.pallet)."""
    blocks, boards = _layout(p)

    def part(t):
        return {"name": t[0], "center": [t[1], t[2]], "size": [t[3], t[4]], "z": [t[5], t[6]]}

    faces = {f: {"X_BP": _X_BP(k, p)} for k, f in zip(fam.faces, fam.face_names, strict=True)}
    return {"name": fam.name, "description": fam.description, "source": fam.source,
            "appearance": {"color_rgb": list(fam.color_rgb)},
            "blocks": [part(t) for t in blocks], "boards": [part(t) for t in boards],
            "faces": faces}


@dataclass(frozen=True)
class FamilyFace:
    """A family seen from one of its faces: what the finder looks for and the world builds."""

    family: PalletFamily
    face_name: str

    @property
    def name(self) -> str:
        return f"{self.family.name}-{self.face_name}"

    def design(self, params: dict[str, float] | None = None) -> PalletModel:
        """The PalletModel of a design (missing parameters nominal), checked against the
        family's ranges."""
        p = self.family.nominal()
        for k, v in (params or {}).items():
            if k not in p:
                raise ModelError(f"{self.name}: unknown design parameter {k!r}")
            r = self.family.ranges[k]
            if not r.lo - 1e-9 <= float(v) <= r.hi + 1e-9:
                raise ModelError(f"{self.name}: {k} = {v} outside the family's range "
                                 f"[{r.lo}, {r.hi}] m")
            p[k] = float(v)
        return _cached_design(self.family, self.face_name, tuple(sorted(p.items())))

    @property
    def nominal(self) -> PalletModel:
        return self.design()

    def block_sections_P(self, params: dict[str, float], z: float) -> np.ndarray:
        """Sections (k, 4) [x0, x1, y0, y1] in P of the blocks at height z of a design (all
        parameters given): the same rectangles as ``design(params).sections(z)``, without
        building the model (the finder's design search)."""
        blocks, _ = _layout(params)
        kind = self.family.faces[self.family.face_names.index(self.face_name)]
        x, y, _ = _X_BP(kind, params)
        b = np.array([t[1:] for t in blocks if t[5] <= z <= t[6]], dtype=float).reshape(-1, 6)
        if kind == "length":  # P = B shifted: x_P = x_B - x, y_P = y_B - y
            cx, cy, ex, ey = b[:, 0] - x, b[:, 1] - y, b[:, 2], b[:, 3]
        else:  # yaw +90 deg: x_P = y_B - y, y_P = -(x_B - x)
            cx, cy, ex, ey = b[:, 1] - y, -(b[:, 0] - x), b[:, 3], b[:, 2]
        return np.stack([cx - ex / 2, cx + ex / 2, cy - ey / 2, cy + ey / 2], axis=1)

    def full_params(self, params: dict[str, float] | None = None) -> dict[str, float]:
        """Every design parameter: the nominal overridden by ``params``."""
        return {**self.family.nominal(), **(params or {})}

    def bank_values(self) -> dict[str, tuple[float, ...]]:
        """The values of each searched parameter in the finder's bank (lo .. hi)."""
        return {k: self.family.ranges[k].values(BANK_STEPS) for k in SEARCHED}

    def extremes(self) -> list[dict[str, float]]:
        """Designs at the corners that matter for a first look: all lo, all hi."""
        r = self.family.ranges
        return [{k: r[k].lo for k in SEARCHED}, {k: r[k].hi for k in SEARCHED}]

    def sample(self, rng: np.random.Generator, worn: bool = True) -> tuple[PalletModel, dict]:
        """A pallet as built: design parameters drawn uniformly in the family's ranges, every
        block's sides moved independently by the family's tolerance, and (``worn``) damage
        with the family's probabilities. Returns the model and a record of what was drawn."""
        fam = self.family
        p = {k: float(rng.uniform(r.lo, r.hi)) for k, r in fam.ranges.items()}
        d = _outline_dict(fam, p)
        tol = fam.block_tolerance
        for b in d["blocks"]:  # each side of each block off by its own amount (sd tol,
            # at most TOLERANCE_SIGMAS of it: a pallet that far out is rejected at the plant)
            x0, x1, y0, y1 = np.clip(rng.normal(0.0, tol, 4), -TOLERANCE_SIGMAS * tol,
                                     TOLERANCE_SIGMAS * tol)
            b["size"] = [max(b["size"][0] + x1 - x0, 0.03), max(b["size"][1] + y1 - y0, 0.03)]
            b["center"] = [b["center"][0] + (x0 + x1) / 2, b["center"][1] + (y0 + y1) / 2]
        damage = _damage(d, fam.wear, rng, self.face_name) if worn else []
        d["name"] = f"{fam.name}-as-built"
        model = pallet_from_dict(d, self.face_name, where=f"{self.name} as built")
        return model, {"family": fam.name, "face": self.face_name, "params": p,
                       "damage": damage, "dict": d}


TOLERANCE_SIGMAS = 3.0  # as-built block sides are drawn within this many sd of the design


def _damage(d: dict, wear: Wear, rng: np.random.Generator, face: str) -> list[str]:
    """Apply wear to a pallet dict in place: a middle or rear block missing (never one of the
    entry face's: such a pallet is not to be forked), a corner broken off any block, a bottom
    board displaced sideways."""
    out = []
    X_BP = d["faces"][face]["X_BP"]
    inner = [b for b in d["blocks"] if not _is_front(b, X_BP)]
    if inner and rng.random() < wear.missing_block:
        b = inner[int(rng.integers(len(inner)))]
        d["blocks"].remove(b)
        out.append(f"missing {b['name']}")
    if rng.random() < wear.chipped_block:
        b = d["blocks"][int(rng.integers(len(d["blocks"])))]
        out.append(_chip(d, b, rng))
    if rng.random() < wear.displaced_board:
        b = d["boards"][int(rng.integers(3))]  # a bottom board, shifted inwards (an outer
        # board sticking out of the outline would be a different footprint)
        y = b["center"][1]
        sign = -float(np.sign(y)) if abs(y) > 1e-6 else float(rng.choice([-1, 1]))
        s = float(rng.uniform(0.01, 0.04)) * sign
        b["center"][1] += s
        out.append(f"displaced {b['name']} by {1e3 * s:+.0f} mm")
    return out


def _chip(d: dict, b: dict, rng: np.random.Generator) -> str:
    """Break a corner off block b (in place in d): 15-40 mm of its width, 10-30 mm deep,
    at a random corner. The block becomes two boxes: the whole part and the notched one."""
    (cx, cy), (sx, sy) = b["center"], b["size"]
    w = min(float(rng.uniform(0.015, 0.04)), 0.5 * sy)
    c = min(float(rng.uniform(0.01, 0.03)), 0.5 * sx)
    side_x, side_y = float(rng.choice([-1, 1])), float(rng.choice([-1, 1]))
    whole = {**b, "center": [cx, cy - side_y * w / 2], "size": [sx, sy - w]}
    notch = {**b, "name": b["name"] + "_chipped",
             "center": [cx - side_x * c / 2, cy + side_y * (sy - w) / 2],
             "size": [sx - c, w]}
    i = d["blocks"].index(b)
    d["blocks"][i:i + 1] = [whole, notch]
    return f"chipped {b['name']}: a corner {1e3 * w:.0f} x {1e3 * c:.0f} mm broken off"


def _is_front(block: dict, X_BP: list[float]) -> bool:
    x, y, yaw = X_BP
    if abs(yaw) < 1e-6:
        return block["center"][0] - block["size"][0] / 2 <= x + 0.06
    return block["center"][1] - block["size"][1] / 2 <= y + 0.06


@lru_cache(maxsize=8192)
def _cached_design(fam: PalletFamily, face: str, items: tuple) -> PalletModel:
    p = dict(items)
    return pallet_from_dict(_outline_dict(fam, p), face, where=f"{fam.name}-{face}")


# ------------------------------------------------------------------ loading ------------------
def _range(v, where: str, key: str) -> ParamRange:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v, v, v]
    if not isinstance(v, list) or len(v) != 3:
        raise ModelError(f"{where}: {key} must be a number or [lo, nominal, hi] (m), got {v!r}")
    try:
        lo, nom, hi = (float(x) for x in v)
    except (TypeError, ValueError) as e:
        raise ModelError(f"{where}: {key} = {v!r}: not numbers") from e
    if not all(map(math.isfinite, (lo, nom, hi))) or not lo <= nom <= hi:
        raise ModelError(f"{where}: {key} = {v!r}: need finite lo <= nominal <= hi")
    if key != "middle_row_offset" and lo <= 0:
        raise ModelError(f"{where}: {key} = {v!r}: sizes must be > 0")
    return ParamRange(lo, nom, hi)


def family_from_dict(d: dict, where: str = "pallet family") -> PalletFamily:
    name = str(require(d, "name", where))
    g = require(d, "design", where)
    if not isinstance(g, dict):
        raise ModelError(f"{where}: 'design' must map parameter names to ranges")
    unknown = set(g) - set(PARAMS)
    missing = set(PARAMS) - set(g)
    if unknown or missing:
        raise ModelError(f"{where}: design parameters: unknown {sorted(unknown)}, "
                         f"missing {sorted(missing)}")
    ranges = {k: _range(g[k], where, k) for k in PARAMS}
    for k in ("row_depth_outer", "row_depth_middle"):
        if 2 * ranges["row_depth_outer"].hi + ranges[k].hi > ranges["length"].lo:
            raise ModelError(f"{where}: block rows deeper than the pallet is long")
    faces = require(d, "faces", where)
    if not isinstance(faces, dict) or not set(faces.values()) <= {"length", "width"}:
        raise ModelError(f"{where}: faces must map a face name to 'length' (the face across "
                         "the width, at the end of the length) or 'width'")
    w = d.get("wear", {}) or {}
    try:
        wear = Wear(**{k: float(v) for k, v in w.items()})
    except TypeError as e:
        raise ModelError(f"{where}: wear: {e}") from e
    tol = float(d.get("block_tolerance", 0.0))
    if not 0.0 <= tol < 0.02:
        raise ModelError(f"{where}: block_tolerance must be in [0, 0.02) m, got {tol}")
    color = tuple(float(c) for c in (d.get("appearance", {}) or {}).get(
        "color_rgb", [0.7, 0.6, 0.4]))
    return PalletFamily(name, str(d.get("description", "")), str(require(d, "source", where)),
                        ranges, tuple(faces.values()), tuple(str(k) for k in faces), tol,
                        wear, color)


@lru_cache(maxsize=64)
def load_family(name: str) -> PalletFamily:
    cat = catalogue("pallet_families")
    if name not in cat:
        raise UnknownModelError(f"unknown pallet family {name!r}; known: "
                                f"{', '.join(sorted(cat))}")
    return family_from_dict(read_yaml(cat[name]), where=str(cat[name]))


def family_names() -> list[str]:
    return sorted(catalogue("pallet_families"))


def family_face_names() -> list[str]:
    return sorted(f"{n}-{f}" for n in family_names() for f in load_family(n).face_names)


def find_family_face(name: str) -> FamilyFace | None:
    """The family face '<family>-<face>' (or '<family>': its first face), None if ``name``
    names no family (it may be a drawing: models.pallet.load_pallet)."""
    cat = catalogue("pallet_families")
    if name in cat:
        fam = load_family(name)
        return fam.face(fam.face_names[0])
    fam_name, _, face = name.rpartition("-")
    if fam_name in cat:
        return load_family(fam_name).face(face)
    return None
