"""The scenario class ``as-built``: a warehouse as it is, not as the finder's model says.

Pallets are drawn from the pallet families (``models.pallet_family``: the design parameters
anywhere in the family's ranges, every block off by the family's tolerance, wear and damage),
so the world's pallet is never the object the finder assumes. The scan plane is a height band
(laser height 5-8 cm, pitch and roll of the mounting and the floor: bottom boards grazed, floor
hits at range). Around the pallet: racks, walls, posts, people's legs, boxes, block-like
clusters, loads overhanging the face, and now and then an obstacle in front of the face (the
scene is tagged ``blocked``: such a pallet must never be reported dockable).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from models.frames import Pose2
from models.pallet_family import find_family_face
from sim.world import Obstacle, PalletInstance, Scene, Solid, box

DEG = np.pi / 180
# families and faces of the world, with their weights (most pallets are 1200 x 800, seen
# from the 800 face)
FAMILY_FACES = (("block-1200x800-800", 0.35), ("epal1-800", 0.2), ("oneway-1200x800-800", 0.1),
                ("block-1200x1000-1000", 0.1), ("block-1200x800-1200", 0.1),
                ("epal1-1200", 0.08), ("block-1200x1000-1200", 0.07))
TILT_SD = 0.25 * DEG  # pitch and roll of the scan plane, 1 sigma (mounting + floor)
TILT_MAX = 0.6 * DEG
CORRIDOR = 1.0  # m in front of the face that an obstacle makes the pallet blocked


def as_built_pallet(rng: np.random.Generator, name: str, X_WP: Pose2,
                    worn: bool = True) -> PalletInstance:
    """A pallet of family face ``name`` as built, at X_WP."""
    fam = find_family_face(name)
    _, built = fam.sample(rng, worn=worn)
    return PalletInstance(name, X_WP, built)


# the family whose pallets a drawing stands for: a world pallet named by the drawing is built
# from it (EN 13698-1's tolerances and wear), while the finder keeps the drawing
DRAWING_FAMILY = {"epal-800": "epal1-800", "epal-1200": "epal1-1200"}


def as_built_world(scene: Scene, rng: np.random.Generator, worn: bool = True) -> Scene:
    """The scene with every pallet of a drawing in ``DRAWING_FAMILY`` replaced by one built
    from its family (same name and pose: the finder still assumes the drawing; the world's
    pallet is a different object, within the standard's tolerances and, ``worn``, damaged).
    Other pallets (drawings without a family, pallets already built) are kept."""
    pals = []
    for p in scene.pallets:
        fam = DRAWING_FAMILY.get(p.model_name) if p.built is None else None
        if fam is None:
            pals.append(p)
            continue
        _, built = find_family_face(fam).sample(rng, worn=worn)
        pals.append(PalletInstance(p.model_name, p.X_WP, built))
    return replace(scene, pallets=pals)


def _choose(rng: np.random.Generator, p: dict) -> str:
    if "model" in p:
        return str(p["model"])
    names, w = zip(*FAMILY_FACES, strict=True)
    return str(rng.choice(names, p=np.array(w) / sum(w)))


def _legs(rng: np.random.Generator, c: np.ndarray) -> Obstacle:
    """A person standing: two legs (cylinders of 6 cm radius, 20-30 cm apart)."""
    a = float(rng.uniform(0, np.pi))
    s = float(rng.uniform(0.1, 0.15))
    off = s * np.array([np.cos(a), np.sin(a)])
    legs = [Solid("cylinder", Pose2(*(c + k * off), 0.0), (0.06, 0.06, 0.85), 0.0,
                  (0.2, 0.2, 0.3)) for k in (-1, 1)]
    return Obstacle("person", tuple(legs), "a person's legs")


def _in_front(rng: np.random.Generator, pal: PalletInstance) -> Obstacle:
    """An object in the approach corridor of the pallet's face (a box, a person, a post)."""
    m = pal.model
    p_P = np.array([-float(rng.uniform(0.15, CORRIDOR - 0.2)),
                    float(rng.uniform(-0.35, 0.35)) * m.width])
    c = pal.X_WP @ p_P
    kind = str(rng.choice(["box", "person", "post"]))
    if kind == "person":
        return _legs(rng, c)
    if kind == "post":
        return box("post", float(c[0]), float(c[1]), 0.0, 0.1, 0.1, 1.2, color=(0.9, 0.8, 0.1),
                   label="a bollard in front of the face")
    return box("box", float(c[0]), float(c[1]), float(rng.uniform(0, np.pi)),
               float(rng.uniform(0.2, 0.5)), float(rng.uniform(0.2, 0.5)),
               float(rng.uniform(0.2, 0.8)), color=(0.7, 0.55, 0.35), label="a box left there")


def _overhang(rng: np.random.Generator, pal: PalletInstance) -> Obstacle:
    """A load on the pallet overhanging its face by up to 10 cm (above the laser plane)."""
    m = pal.model
    over = float(rng.uniform(0.0, 0.1))
    c = pal.X_WP @ np.array([m.length / 2 - over / 2, 0.0])
    return box("box", float(c[0]), float(c[1]), pal.X_WP.yaw, m.length + over,
               m.width + float(rng.uniform(0, 0.1)), float(rng.uniform(0.3, 1.2)),
               z0=m.height, color=(0.65, 0.5, 0.3), label="load overhanging the face")


def as_built(rng: np.random.Generator, p: dict) -> Scene:
    """One as-built pallet at ``d`` (m, default 0.8-4 m), yaw +-``yaw_deg``, in clutter."""
    from sim.scenarios import _back_wall, _clutter, _footprint, _rack_row, disturber_cluster

    d = float(rng.uniform(*p.get("d", (0.8, 4.0))))
    yaw = float(rng.uniform(*p.get("yaw_deg", (-20.0, 20.0)))) * DEG
    X_WP = Pose2(d, float(rng.uniform(-0.6, 0.6)), yaw)
    pal = as_built_pallet(rng, _choose(rng, p), X_WP, worn=bool(p.get("worn", True)))
    tags: list[str] = []
    back = d + pal.model.length + float(rng.uniform(0.5, 2.5))
    obs: list[Obstacle] = (_rack_row(back, -6.0, 6.0) if rng.random() < 0.5 else [])
    obs.append(_back_wall(back + 1.4))
    taken = [_footprint(pal)]
    if rng.random() < p.get("p_disturber", 0.3):
        side = -1.0 if X_WP.y > 0 else 1.0
        X_WD = Pose2(float(rng.uniform(1.5, 4.0)), side * float(rng.uniform(1.3, 2.5)),
                     float(rng.uniform(-15, 15)) * DEG)
        obs.append(disturber_cluster(X_WD, rng, "epal-800",
                                     with_rear=bool(rng.random() < 0.3)))
        taken.append((X_WD.translation(), 0.9))
        tags.append("disturber")
    if rng.random() < p.get("p_person", 0.2):
        c = np.array([rng.uniform(1.0, 4.0), rng.uniform(-3, 3)])
        if np.hypot(*(c - taken[0][0])) > 1.5:
            obs.append(_legs(rng, c))
            tags.append("person")
    if rng.random() < p.get("p_overhang", 0.2):
        obs.append(_overhang(rng, pal))
        tags.append("overhang")
    if rng.random() < p.get("p_blocked", 0.1):
        obs.append(_in_front(rng, pal))
        tags.append("blocked")
    obs += _clutter(rng, int(p.get("clutter", 4)), taken, (1.0, back - 0.3, -4.5, 4.5),
                    kinds=("box", "post", "drum", "box"), keep_clear=(pal,))
    scene = Scene("", [pal], obs, tags=tags)
    scene.laser_height = float(rng.uniform(0.05, 0.08))
    scene.laser_pitch = float(np.clip(rng.normal(0, TILT_SD), -TILT_MAX, TILT_MAX))
    scene.laser_roll = float(np.clip(rng.normal(0, TILT_SD), -TILT_MAX, TILT_MAX))
    return scene
