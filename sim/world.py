"""The simulated warehouse: pallets and clutter on a floor, with their ground-truth poses.

World frame W: floor plane z = 0, x and y horizontal. Every solid is an oriented box or a
vertical cylinder standing on (or above) the floor; the laser sees their horizontal sections at
its height, the camera renders them in 3D (``sim.camera``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from models.errors import ScenarioError
from models.frames import Pose2
from models.pallet import PalletModel, load_pallet, pallet_from_dict
from models.pallet_family import find_family_face
from models.raycast import NO_HIT, cast_rays_between, simulate_scan
from models.scanner import ScannerSpec

OBSTACLE_KINDS = ("wall", "shelf", "rack", "post", "box", "disturber", "fallen", "table",
                  "drum", "person")
LIGHTING = ("dim", "normal", "bright", "saturating")
FLOOR = -2  # object id of a beam that hits the floor (a tilted scan plane at range)


@dataclass(frozen=True)
class Solid:
    """One rigid solid in W: an oriented box (size = dx, dy, dz) or a cylinder
    (radius, height), with its base at height z0 (m)."""

    shape: str  # "box" or "cylinder"
    X_WS: Pose2  # pose of the solid's centre (in plan) in W
    size: tuple[float, float, float]  # box: dx, dy, dz; cylinder: (radius, radius, height)
    z0: float = 0.0
    color_rgb: tuple[float, float, float] = (0.5, 0.5, 0.5)

    @property
    def z1(self) -> float:
        return self.z0 + self.size[2]

    def outline_W(self) -> np.ndarray:
        """Plan outline polygon (k, 2) in W, counter-clockwise."""
        if self.shape == "box":
            hx, hy = self.size[0] / 2, self.size[1] / 2
            c = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        else:
            a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            c = self.size[0] * np.stack([np.cos(a), np.sin(a)], 1)
        return self.X_WS @ c


@dataclass(frozen=True)
class PalletInstance:
    """A pallet of a model at pose X_WP (pallet frame P: entry-face centre, x into pockets).

    ``model_name`` is a drawing ('epal-800') or a family face ('block-1200x800-800'). A pallet
    *as built* (``built``, from :meth:`models.pallet_family.FamilyFace.sample`) carries its own
    geometry (its YAML dict, the design drawn and its damage): the world's pallet is then never
    the object the finder assumes."""

    model_name: str
    X_WP: Pose2
    built: dict | None = field(default=None, compare=False)

    @cached_property
    def model(self) -> PalletModel:
        if self.built is not None:
            return pallet_from_dict(self.built["dict"], self.built["face"],
                                    where=f"as-built {self.model_name}")
        fam = find_family_face(self.model_name)
        return fam.nominal if fam is not None else load_pallet(self.model_name)

    def solids(self) -> list[Solid]:
        out = []
        for b in self.model.boxes:
            c = b.center()
            X_WS = self.X_WP @ Pose2(float(c[0]), float(c[1]), 0.0)
            s = b.size()
            out.append(Solid("box", X_WS, (float(s[0]), float(s[1]), float(s[2])), b.z[0],
                             self.model.color_rgb))
        return out


@dataclass(frozen=True)
class Obstacle:
    """A non-pallet object: walls, racks, posts, boxes, disturbers, fallen objects..."""

    kind: str
    solids: tuple[Solid, ...]
    label: str = ""


@dataclass
class Scene:
    """A world with ground truth, a laser pose X_WL at height laser_height, and lighting."""

    name: str
    pallets: list[PalletInstance]
    obstacles: list[Obstacle]
    X_WL: Pose2 = field(default_factory=Pose2)
    laser_height: float = 0.06  # m above the floor
    lighting: str = "normal"
    seed: int = 0
    tags: list[str] = field(default_factory=list)
    # tilt of the scan plane (rad; pitch > 0: the beams go down ahead, roll > 0: down on the
    # right), from the mounting and an uneven floor: the plane is a height band over range
    laser_pitch: float = 0.0
    laser_roll: float = 0.0

    def __post_init__(self) -> None:
        if self.lighting not in LIGHTING:
            raise ScenarioError(f"lighting must be one of {LIGHTING}, got {self.lighting!r}")
        for o in self.obstacles:
            if o.kind not in OBSTACLE_KINDS:
                raise ScenarioError(f"unknown obstacle kind {o.kind!r}; known: {OBSTACLE_KINDS}")

    # --- things and their ids ---------------------------------------------------------------
    def object_labels(self) -> list[str]:
        """Label of each object id: pallets first ('pallet:0', ...), then obstacles."""
        return [f"pallet:{i}" for i in range(len(self.pallets))] + [
            f"{o.kind}:{i}" for i, o in enumerate(self.obstacles)]

    def object_solids(self) -> list[list[Solid]]:
        return [p.solids() for p in self.pallets] + [list(o.solids) for o in self.obstacles]

    def laser_segments(self, z: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Outline segments (m, 2, 2) in W of every solid cut by the plane at height z, and the
        object id of each segment."""
        z = self.laser_height if z is None else z
        segs, ids = [], []
        for oid, solids in enumerate(self.object_solids()):
            for s in solids:
                if s.z0 <= z <= s.z1:
                    poly = s.outline_W()
                    segs.append(np.stack([poly, np.roll(poly, -1, axis=0)], axis=1))
                    ids.append(np.full(len(poly), oid))
        if not segs:
            return np.zeros((0, 2, 2)), np.zeros(0, dtype=int)
        return np.concatenate(segs), np.concatenate(ids)

    def scan(self, spec: ScannerSpec, rng: np.random.Generator | None = None,
             noise: bool = True, X_WL: Pose2 | None = None,
             extra_segments: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ranges (m, inf = no return) of one scan from X_WL, and the object id of each beam
        (NO_HIT where none). ``extra_segments`` (k, 2, 2) in W are added as one more object
        (id = len(object_labels())), e.g. a calibration target's cut by the laser plane."""
        X_WL = self.X_WL if X_WL is None else X_WL
        extra = (np.asarray(extra_segments, dtype=float).reshape(-1, 2, 2)
                 if extra_segments is not None else np.zeros((0, 2, 2)))
        if self.laser_pitch == 0.0 and self.laser_roll == 0.0:
            segs, ids = self.laser_segments()
            segs = np.concatenate([segs, extra])
            ids = np.concatenate([ids, np.full(len(extra), len(self.object_labels()))])
            r, seg = simulate_scan(spec, X_WL, segs, rng, noise)
            return r, np.where(seg == NO_HIT, NO_HIT, ids[np.maximum(seg, 0)] if len(ids) else -1)
        caster = TiltedPlaneCaster(self, X_WL, extra)
        r, key = simulate_scan(spec, X_WL, np.zeros((0, 2, 2)), rng, noise, caster=caster)
        return r, caster.object_id(key)

    def X_LP(self, i: int) -> Pose2:
        """Ground-truth pose of pallet i in the laser frame."""
        return self.X_WL.inverse() @ self.pallets[i].X_WP

    # --- serialization ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        def solid(s: Solid) -> dict:
            d = asdict(s)
            d["X_WS"] = s.X_WS.to_array().tolist()
            return d

        return {
            "name": self.name, "seed": self.seed, "lighting": self.lighting,
            "laser_height": self.laser_height, "X_WL": self.X_WL.to_array().tolist(),
            "tags": list(self.tags),
            "laser_pitch": self.laser_pitch, "laser_roll": self.laser_roll,
            "pallets": [{"model": p.model_name, "X_WP": p.X_WP.to_array().tolist(),
                         **({"built": p.built} if p.built is not None else {})}
                        for p in self.pallets],
            "obstacles": [{"kind": o.kind, "label": o.label,
                           "solids": [solid(s) for s in o.solids]} for o in self.obstacles],
        }

    @staticmethod
    def from_dict(d: dict) -> Scene:
        try:
            def solid(s: dict) -> Solid:
                if s["shape"] not in ("box", "cylinder"):
                    raise ScenarioError(f"unknown solid shape {s['shape']!r}")
                size = tuple(float(v) for v in s["size"])
                if len(size) != 3 or min(size) <= 0:
                    raise ScenarioError(f"solid size must be three positive numbers: {size}")
                return Solid(s["shape"], Pose2.from_array(s["X_WS"]), size,
                             float(s.get("z0", 0.0)),
                             tuple(float(c) for c in s.get("color_rgb", (0.5, 0.5, 0.5))))

            return Scene(
                name=str(d["name"]),
                pallets=[PalletInstance(str(p["model"]), Pose2.from_array(p["X_WP"]),
                                        p.get("built")) for p in d.get("pallets", [])],
                obstacles=[Obstacle(str(o["kind"]), tuple(solid(s) for s in o["solids"]),
                                    str(o.get("label", ""))) for o in d.get("obstacles", [])],
                X_WL=Pose2.from_array(d.get("X_WL", [0, 0, 0])),
                laser_height=float(d.get("laser_height", 0.06)),
                lighting=str(d.get("lighting", "normal")), seed=int(d.get("seed", 0)),
                laser_pitch=float(d.get("laser_pitch", 0.0)),
                laser_roll=float(d.get("laser_roll", 0.0)),
                tags=[str(t) for t in d.get("tags", [])])
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, ScenarioError):
                raise
            raise ScenarioError(f"malformed scene: {type(e).__name__}: {e}") from e

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @staticmethod
    def load(path: str | Path) -> Scene:
        """A scene file, checked against its schema (:mod:`sim.scene_schema`)."""
        from sim.scene_schema import load_scene_file

        return load_scene_file(path)


def box(kind: str, x: float, y: float, yaw: float, dx: float, dy: float, dz: float,
        z0: float = 0.0, color=(0.5, 0.5, 0.5), label: str = "") -> Obstacle:
    """A one-box obstacle centred at (x, y) in W."""
    return Obstacle(kind, (Solid("box", Pose2(x, y, yaw), (dx, dy, dz), z0, tuple(color)),),
                    label)


def cylinder(kind: str, x: float, y: float, radius: float, height: float, z0: float = 0.0,
             color=(0.5, 0.5, 0.5), label: str = "") -> Obstacle:
    return Obstacle(kind, (Solid("cylinder", Pose2(x, y, 0.0), (radius, radius, height), z0,
                                 tuple(color)),), label)


class TiltedPlaneCaster:
    """Ray caster of a tilted scan plane: the beam at bearing phi (in L) is at height
    ``z(r) = h - r sin(pitch) cos(phi) + r sin(roll) sin(phi)`` at range r, so it cuts each solid
    at the height it has there (low boards and blocks alike), and reaches the floor where z = 0.

    Heights are piecewise constant between the solids' z limits: for each such level the beams
    are cast (``models.raycast.cast_rays``) only over the range interval where they are at that
    level, and the nearest hit wins. Hit keys are unique per (level, segment) so that the
    scanner's mixed-pixel model sees depth steps; ``object_id(key)`` maps them to the scene's
    object ids (``FLOOR`` for the floor)."""

    def __init__(self, scene: Scene, X_WL: Pose2, extra_segments: np.ndarray) -> None:
        self.h, self.X_WL = scene.laser_height, X_WL
        self.sp, self.sr = np.sin(scene.laser_pitch), np.sin(scene.laser_roll)
        z_all = sorted({0.0, *(v for sol in scene.object_solids() for s in sol
                               for v in (s.z0, s.z1))})
        self.levels = []  # (z_lo, z_hi, segments (m, 2, 2) in W, object id per segment)
        n_obj = len(scene.object_labels())
        for lo, hi in zip(z_all[:-1], z_all[1:], strict=True):
            if hi - lo < 1e-6:
                continue
            segs, ids = scene.laser_segments(0.5 * (lo + hi))
            if len(extra_segments):
                segs = np.concatenate([segs, extra_segments])
                ids = np.concatenate([ids, np.full(len(extra_segments), n_obj)])
            self.levels.append((lo, hi, segs, ids))
        self.ids = np.concatenate([lv[3] for lv in self.levels] + [np.array([FLOOR])])

    def object_id(self, key: np.ndarray) -> np.ndarray:
        return np.where(key == NO_HIT, NO_HIT, self.ids[np.maximum(key, 0)])

    def __call__(self, p_W: np.ndarray, theta_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        phi = theta_W - self.X_WL.yaw
        slope = -self.sp * np.cos(phi) + self.sr * np.sin(phi)  # dz/dr of each beam
        r_best = np.full(len(theta_W), np.inf)
        key = np.full(len(theta_W), NO_HIT)
        offset = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            for lo, hi, segs, _ in self.levels:
                # ranges where h + slope r lies in [lo, hi)
                a, b = (lo - self.h) / slope, (hi - self.h) / slope
                r0 = np.where(slope == 0, np.where((lo <= self.h) & (self.h < hi), 0, np.inf),
                              np.maximum(np.minimum(a, b), 0.0))
                r1 = np.where(slope == 0, np.where((lo <= self.h) & (self.h < hi), np.inf, 0),
                              np.maximum(a, b))
                live = r1 > r0
                if live.any() and len(segs):
                    r, k = cast_rays_between(p_W, theta_W[live], segs, r0[live], r1[live])
                    better = r < r_best[live]
                    idx = np.flatnonzero(live)[better]
                    r_best[idx] = r[better]
                    key[idx] = k[better] + offset
                offset += len(segs)
            r_floor = np.where(slope < 0, -self.h / slope, np.inf)
        floor = r_floor < r_best
        r_best[floor] = r_floor[floor]
        key[floor] = offset
        return r_best, key
