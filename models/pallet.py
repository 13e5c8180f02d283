"""Pallet geometry: the parts of a pallet as boxes, seen from one entry face.

Frames: body frame B (origin at the pallet centre on the floor, as in the data file) and pallet
frame P (origin at the centre of the entry face at floor level, x into the pallet along the fork
pockets, y left, z up). Everything a user of a :class:`PalletModel` sees is expressed in P.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models.errors import UnknownModelError
from models.frames import Pose2
from models.loader import catalogue, model_doc, read_yaml, resolve

FACE_TOL = 0.01  # m; a box whose near side is within this of the face plane is on the face


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in P: x, y, z intervals (m)."""

    name: str
    kind: str  # "block" (a load-bearing block or stringer) or "board"
    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]

    def center(self) -> np.ndarray:
        return np.array([sum(self.x), sum(self.y), sum(self.z)]) / 2

    def size(self) -> np.ndarray:
        return np.array([self.x[1] - self.x[0], self.y[1] - self.y[0], self.z[1] - self.z[0]])


@dataclass(frozen=True)
class PalletModel:
    """One pallet type seen from one entry face, in the pallet frame P."""

    name: str  # "<type>-<face>", e.g. "epal-800"
    type_name: str
    face: str
    description: str
    boxes: tuple[Box, ...]
    color_rgb: tuple[float, float, float]
    length: float  # m, extent along x_P (depth)
    width: float  # m, extent along y_P (face width)
    height: float  # m
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False, compare=False)
    X_BP: Pose2 = field(default_factory=lambda: Pose2(0.0, 0.0, 0.0), compare=False)
    #   pose of the entry-face frame P in the body frame B (the data file's frame)

    def blocks(self) -> list[Box]:
        return [b for b in self.boxes if b.kind == "block"]

    def sections(self, z: float) -> np.ndarray:
        """Horizontal sections of the blocks at height z (m): (k, 4) rows x0, x1, y0, y1 in P."""
        rows = [
            (b.x[0], b.x[1], b.y[0], b.y[1]) for b in self.blocks() if b.z[0] <= z <= b.z[1]
        ]
        return np.array(rows, dtype=float).reshape(-1, 4)

    def front_sections(self, z: float) -> np.ndarray:
        """The sections on the entry face (the 'front blocks'), sorted by y_P."""
        s = self.sections(z)
        s = s[s[:, 0] <= s[:, 0].min() + FACE_TOL] if len(s) else s
        return s[np.argsort(s[:, 2])]

    def pockets(self, z: float) -> np.ndarray:
        """Fork openings on the face at height z: (k, 2) rows y0, y1 in P (m)."""
        f = self.front_sections(z)
        return np.array([(f[i, 3], f[i + 1, 2]) for i in range(len(f) - 1)]).reshape(-1, 2)

    def front_face_boxes(self) -> list[Box]:
        """Every box (blocks and boards) whose near side lies on the entry face plane x_P = 0."""
        return [b for b in self.boxes if abs(b.x[0]) <= FACE_TOL]

    def segments(self, z: float) -> np.ndarray:
        """Outline segments of the block sections at height z: (4k, 2, 2) in P (m)."""
        return rectangles_to_segments(self.sections(z))


def rectangles_to_segments(rects: np.ndarray) -> np.ndarray:
    """Axis-aligned rectangles (k, 4) [x0, x1, y0, y1] -> their 4k edges as (4k, 2, 2)."""
    rects = np.asarray(rects, dtype=float).reshape(-1, 4)
    x0, x1, y0, y1 = rects.T
    c = np.stack(
        [np.stack([x0, y0], -1), np.stack([x1, y0], -1), np.stack([x1, y1], -1),
         np.stack([x0, y1], -1)], axis=1)  # (k, 4, 2) counter-clockwise
    return np.stack([c, np.roll(c, -1, axis=1)], axis=2).reshape(-1, 2, 2)


PALLET_KEYS = ("name", "aliases", "description", "source", "appearance", "body", "blocks",
               "boards", "faces")
MAX_PARTS = 1000
_LEN = {"gt": 0, "le": 100.0, "unit": "m"}
_POS = {"ge": -100.0, "le": 100.0, "unit": "m"}


def _box_in_P(part, kind: str, X_BP: tuple[float, float, float], quarter: int) -> Box:
    """One part (Field of a mapping {name, center, size, z} in B) as a Box in P."""
    part.mapping(("name", "center", "size", "z"))
    cx, cy = part["center"].vec(2, **_POS)
    dx, dy = part["size"].vec(2, **_LEN)
    z0, z1 = part["z"].vec(2, ge=0.0, le=100.0, unit="m")
    if not z1 > z0:
        part["z"].fail("must be [z_min, z_max] with z_max > z_min (m)")
    x, y, yaw = X_BP
    c, s = round(np.cos(yaw)), round(np.sin(yaw))
    # p_P = R_BP^T (p_B - p_BP)
    px = c * (cx - x) + s * (cy - y)
    py = -s * (cx - x) + c * (cy - y)
    ex, ey = (dx, dy) if quarter % 2 == 0 else (dy, dx)
    return Box(part.get("name", "").text(100), kind, (px - ex / 2, px + ex / 2),
               (py - ey / 2, py + ey / 2), (z0, z1))


def _face_pose(faces, face: str) -> tuple[tuple[float, float, float], int]:
    """X_BP = (x, y, yaw) of one face and its yaw in quarter turns."""
    fd = dict(faces.items())[face].mapping(("X_BP",))
    x, y, yaw = fd["X_BP"].vec(3, **_POS)
    quarter = int(round(yaw / (np.pi / 2)))
    if abs(yaw - quarter * np.pi / 2) > 1e-6:
        fd["X_BP"].fail("the face yaw must be a multiple of 90 deg (pi/2 rad)")
    return (x, y, yaw), quarter


def pallet_from_dict(d: dict, face: str | None = None, where: str = "pallet") -> PalletModel:
    """Build a PalletModel from the YAML schema of ``models/data/pallets`` (ModelError naming
    the file, line, field, value and rule of the first bad value)."""
    f = model_doc(d, where).mapping(PALLET_KEYS)
    type_name = f["name"].str(100)
    faces = f["faces"].mapping()
    if not faces.value:
        faces.fail("must map face names to {X_BP: [x, y, yaw]}")
    names = [k for k, _ in faces.items()]
    face = str(face) if face is not None else names[0]
    if face not in names:
        raise UnknownModelError(
            f"pallet {type_name!r} has no face {face!r}; faces: {', '.join(names)}")
    poses = {k: _face_pose(faces, k) for k in names}  # every face of the file is checked
    X_BP, quarter = poses[face]
    blocks = f["blocks"].seq(min_len=1, max_len=MAX_PARTS)
    boards = f.get("boards", []).seq(max_len=MAX_PARTS)
    boxes = [_box_in_P(p, "block", X_BP, quarter) for p in blocks]
    boxes += [_box_in_P(p, "board", X_BP, quarter) for p in boards]
    xs = [v for b in boxes for v in b.x]
    ys = [v for b in boxes for v in b.y]
    if abs(min(xs)) > FACE_TOL:
        dict(faces.items())[face].fail(
            f"the face is not on the pallet outline (min x_P = {min(xs):.4f} m, must be "
            f"within {FACE_TOL} m of 0)")
    app = f.get("appearance", {}).mapping(("color_rgb", "material"))
    color = app.get("color_rgb", [0.7, 0.6, 0.4]).vec(3, ge=0.0, le=1.0)
    app.get("material", "").text(100)
    body = f.get("body", {}).mapping(("length", "width", "height"))
    for k in ("length", "width", "height"):
        body.get(k, 1.0).num(**_LEN)
    return PalletModel(
        name=f"{type_name}-{face}", type_name=type_name, face=face,
        description=f.get("description", "").text(), boxes=tuple(boxes), color_rgb=color,
        length=max(xs) - min(xs), width=max(ys) - min(ys),
        height=max(v for b in boxes for v in b.z), source=f.get("source", "").text(), raw=d,
        X_BP=Pose2(*X_BP))


def pallet_names() -> list[str]:
    """Every shipped '<type>-<face>' name."""
    names = []
    for stem, path in catalogue("pallets").items():
        d = read_yaml(path)
        if d.get("name") != stem:
            continue
        names += [f"{stem}-{f}" for f in d.get("faces", {})]
    return sorted(names)


def load_pallet(name: str) -> PalletModel:
    """Load a pallet by '<type>-<face>' (e.g. 'epal-800'), '<type>' (its first face), or a path
    to a user's YAML file of the same schema, optionally followed by ':<face>'."""
    if not isinstance(name, str) or not name:
        raise UnknownModelError(f"a pallet name must be a non-empty text, got {name!r}")
    face = None
    if name.endswith((".yaml", ".yml")) or ".yaml:" in name or ".yml:" in name or "/" in name:
        path, _, face = name.partition(":")
        d = read_yaml(resolve("pallets", path))
        return pallet_from_dict(d, face or None, where=path)
    cat = catalogue("pallets")
    if name in cat:
        return pallet_from_dict(read_yaml(cat[name]), None, where=name)
    type_name, _, face = name.rpartition("-")
    if type_name in cat:
        return pallet_from_dict(read_yaml(cat[type_name]), face, where=name)
    raise UnknownModelError(f"unknown pallet {name!r}; known: {', '.join(pallet_names())}")
