"""The scenario catalogue: named, seeded warehouse scenes of the paper's campaign.

Every scenario is built by a class generator from a ``numpy`` Generator seeded with the
scenario's seed, so ``build_scenario(name, seed)`` always gives the same scene. The laser sits
at the origin of W looking along +x (X_WL = identity) unless a generator says otherwise; a
pallet facing the laser head-on has yaw 0.

Classes (the paper's Section 7): ``single`` (one pallet at 2-4 m, -15..+15 deg), ``two``
(two pallets side by side), ``disturber`` (a cluster of objects laid out like pallet blocks,
with or without a real pallet), ``fallen`` (an object fallen next to a pallet), ``industrial``
and ``laboratory`` (cluttered backgrounds); any of them with lighting dim..saturating.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from models.errors import ScenarioError, UnknownModelError
from models.frames import Pose2
from models.pallet import load_pallet
from sim.world import LIGHTING, Obstacle, PalletInstance, Scene, Solid, box, cylinder

DEG = np.pi / 180
WOOD = (0.62, 0.48, 0.30)
GREY = (0.55, 0.55, 0.58)
STEEL_BLUE = (0.15, 0.25, 0.55)
RACK_ORANGE = (0.85, 0.40, 0.10)
CARDBOARD = (0.70, 0.55, 0.35)
WALL = (0.80, 0.80, 0.76)


@dataclass(frozen=True)
class ScenarioSpec:
    """A named entry of the catalogue: a class generator and its fixed parameters."""

    name: str
    cls: str
    description: str
    params: dict = field(default_factory=dict)


# ------------------------------------------------------------------ building blocks -----------
def _clear(p: np.ndarray, taken: list[tuple[np.ndarray, float]], r: float) -> bool:
    return all(np.hypot(*(p - q)) > r + rq for q, rq in taken)


def _footprint(p: PalletInstance) -> tuple[np.ndarray, float]:
    m = p.model
    c = p.X_WP @ np.array([m.length / 2, 0.0])
    return c, 0.5 * np.hypot(m.length, m.width)


def _back_wall(d: float, width: float = 12.0) -> Obstacle:
    return box("wall", d + 0.1, 0.0, 0.0, 0.2, width, 2.5, color=WALL, label="back wall")


def _pallet(rng: np.random.Generator, model: str, d: tuple[float, float],
            yaw_deg: tuple[float, float], y: tuple[float, float] = (-0.3, 0.3)) -> PalletInstance:
    return PalletInstance(model, Pose2(float(rng.uniform(*d)), float(rng.uniform(*y)),
                                       float(rng.uniform(*yaw_deg)) * DEG))


def disturber_cluster(X_WD: Pose2, rng: np.random.Generator, like: str = "epal-800",
                      jitter: float = 0.01, with_rear: bool = False,
                      depth_factor: tuple[float, float] = (1.3, 3.0)) -> Obstacle:
    """Boxes laid out like the front blocks of a pallet model (the paper's Fig. 6), at pose
    X_WD (same convention as X_WP), widths and gaps jittered by ``jitter`` m, depths a factor
    ``depth_factor`` of the blocks' (real objects: boxes, shelf feet, crates); optionally with
    boxes where the pallet's middle and rear blocks would be. A cluster with exactly the
    blocks' depths and nothing else is, seen from the front, the same 2D section as a pallet:
    no 2D laser can tell them apart, only the camera."""
    m = load_pallet(like)
    secs = m.sections(0.06)
    if not with_rear:
        secs = m.front_sections(0.06)
    solids = []
    for x0, x1, y0, y1 in secs:
        dx = (x1 - x0) * float(rng.uniform(*depth_factor))
        dy = (y1 - y0) + float(rng.normal(0, jitter))
        c = X_WD @ np.array([x0 + dx / 2, (y0 + y1) / 2 + float(rng.normal(0, jitter))])
        solids.append(Solid("box", Pose2(float(c[0]), float(c[1]), X_WD.yaw),
                            (float(dx), float(max(dy, 0.03)), float(rng.uniform(0.2, 0.9))),
                            0.0, tuple(rng.choice([GREY, CARDBOARD, STEEL_BLUE]))))
    return Obstacle("disturber", tuple(solids), f"block-like cluster like {like}")


def _in_sight(p: np.ndarray, r: float, targets: list[PalletInstance]) -> bool:
    """Would an object of radius r at p stand between the laser (origin of W) and a pallet's
    entry face? Background clutter must not: occlusion is its own scenario class."""
    for t in targets:
        m = t.model
        a, b = t.X_WP @ np.array([[0.0, -m.width / 2], [0.0, m.width / 2]])
        d = np.hypot(*p)
        if d > max(np.hypot(*a), np.hypot(*b)) + r:
            continue
        ang = np.arctan2(p[1], p[0])
        lo, hi = sorted([np.arctan2(a[1], a[0]), np.arctan2(b[1], b[0])])
        margin = (r + 0.3) / max(d, 0.1)
        if lo - margin <= ang <= hi + margin:
            return True
    return False


def _clutter(rng: np.random.Generator, n: int, taken: list[tuple[np.ndarray, float]],
             region: tuple[float, float, float, float], kinds=("box", "post", "drum"),
             keep_clear: tuple[PalletInstance, ...] = ()) -> list[Obstacle]:
    out = []
    x0, x1, y0, y1 = region
    for _ in range(200):
        if len(out) >= n:
            break
        kind = str(rng.choice(kinds))
        p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if np.hypot(*p) < 1.0:
            continue
        if kind == "post":
            r = 0.06
            o = box("post", *p, float(rng.uniform(0, np.pi)), 0.1, 0.1, 2.5, color=GREY)
        elif kind == "drum":
            r = 0.3
            o = cylinder("drum", *p, 0.29, 0.88, color=tuple(rng.choice([STEEL_BLUE, GREY])))
        else:
            dx, dy = rng.uniform(0.3, 1.0, size=2)
            r = 0.5 * float(np.hypot(dx, dy))
            o = box("box", *p, float(rng.uniform(0, np.pi)), float(dx), float(dy),
                    float(rng.uniform(0.3, 1.2)), color=CARDBOARD)
        if _clear(p, taken, r + 0.15) and not _in_sight(p, r, list(keep_clear)):
            taken.append((p, r))
            out.append(o)
    return out


def _rack_row(x: float, y0: float, y1: float, bay: float = 2.7) -> list[Obstacle]:
    """A pallet-rack row along y at depth x: uprights (cut by the laser) and beams above it."""
    out = []
    for y in np.arange(y0, y1 + 1e-9, bay):
        for dx in (0.0, 1.1):
            out.append(box("rack", x + dx, float(y), 0.0, 0.1, 0.08, 4.0, color=STEEL_BLUE,
                           label="rack upright"))
        out.append(box("rack", x + 0.55, float(y) + bay / 2, 0.0, 1.2, bay, 0.12, z0=1.5,
                       color=RACK_ORANGE, label="rack beam level"))
    return out


# ------------------------------------------------------------------ class generators ----------
def _single(rng, p) -> Scene:
    pal = _pallet(rng, p.get("model", "epal-800"), p.get("d", (2.0, 4.0)),
                  p.get("yaw_deg", (-15.0, 15.0)), p.get("y", (-0.3, 0.3)))
    obs = [_back_wall(pal.X_WP.x + 1.2 + float(rng.uniform(1.0, 3.0)))]
    taken = [_footprint(pal)]
    obs += _clutter(rng, int(p.get("clutter", 2)), taken, (1.0, pal.X_WP.x + 2.0, -4.0, 4.0),
                    keep_clear=(pal,))
    return Scene("", [pal], obs)


def _two(rng, p) -> Scene:
    model = p.get("model", "epal-800")
    d = float(rng.uniform(*p.get("d", (3.0, 4.5))))
    yaw = float(rng.uniform(-8, 8)) * DEG
    w = load_pallet(model).width
    gap = float(rng.uniform(*p.get("gap", (0.1, 0.5))))
    yc = float(rng.uniform(-0.2, 0.2))
    left = Pose2(d, yc, yaw) @ Pose2(0.0, (w + gap) / 2, float(rng.normal(0, 1.5)) * DEG)
    right = Pose2(d, yc, yaw) @ Pose2(0.0, -(w + gap) / 2, float(rng.normal(0, 1.5)) * DEG)
    pals = [PalletInstance(model, right), PalletInstance(model, left)]
    obs = [_back_wall(d + 1.2 + float(rng.uniform(1.0, 2.5)))]
    obs += _clutter(rng, int(p.get("clutter", 1)), [_footprint(q) for q in pals],
                    (1.0, d + 2.0, -4.0, 4.0), keep_clear=tuple(pals))
    return Scene("", pals, obs)


def _disturber(rng, p) -> Scene:
    pals = []
    taken: list = []
    if p.get("with_pallet", True):
        pal = _pallet(rng, p.get("model", "epal-800"), (3.0, 4.5), (-15, 15), (0.8, 1.6))
        if rng.random() < 0.5:
            pal = PalletInstance(pal.model_name, Pose2(pal.X_WP.x, -pal.X_WP.y, pal.X_WP.yaw))
        pals = [pal]
        taken.append(_footprint(pal))
    side = -1.0 if pals and pals[0].X_WP.y > 0 else 1.0
    X_WD = Pose2(float(rng.uniform(2.5, 4.5)), side * float(rng.uniform(0.6, 1.6)) if pals
                 else float(rng.uniform(-0.8, 0.8)), float(rng.uniform(-15, 15)) * DEG)
    obs = [disturber_cluster(X_WD, rng, p.get("like", "epal-800"),
                             with_rear=bool(p.get("with_rear", False)))]
    obs.append(_back_wall(max(X_WD.x, pals[0].X_WP.x if pals else 0) + 1.2
                          + float(rng.uniform(1.0, 2.5))))
    obs += _clutter(rng, int(p.get("clutter", 1)), taken + [(X_WD.translation(), 0.8)],
                    (1.0, 6.0, -4.0, 4.0), keep_clear=tuple(pals))
    return Scene("", pals, obs)


def _fallen(rng, p) -> Scene:
    pal = _pallet(rng, p.get("model", "epal-800"), (2.5, 4.0), (-15, 15))
    m = pal.model
    # an object lying on the floor next to the pallet's front face, left or right, or in
    # front of one block
    where = str(rng.choice(["left", "right", "front"]))
    if where == "front":
        p_P = np.array([-float(rng.uniform(0.15, 0.6)), float(rng.uniform(-0.3, 0.3))])
    else:
        s = 1.0 if where == "left" else -1.0
        p_P = np.array([float(rng.uniform(-0.2, 0.6)), s * (m.width / 2 + float(rng.uniform(0.2,
                                                                                        0.5)))])
    c = pal.X_WP @ p_P
    if rng.random() < 0.5:
        fallen = box("fallen", float(c[0]), float(c[1]), float(rng.uniform(0, np.pi)),
                     float(rng.uniform(0.3, 0.6)), float(rng.uniform(0.2, 0.4)),
                     float(rng.uniform(0.15, 0.35)), color=CARDBOARD, label="fallen box")
    else:
        L = float(rng.uniform(0.6, 1.0))
        fallen = box("fallen", float(c[0]), float(c[1]), float(rng.uniform(0, np.pi)), L, 0.3,
                     0.3, color=STEEL_BLUE, label="drum lying on its side")
    obs = [fallen, _back_wall(pal.X_WP.x + 1.2 + float(rng.uniform(1.0, 2.5)))]
    return Scene("", [pal], obs, tags=[f"fallen-{where}"])


def _industrial(rng, p) -> Scene:
    pal = _pallet(rng, p.get("model", "epal-800"), (2.5, 4.5), (-15, 15))
    depth = pal.X_WP.x + 1.2 + float(rng.uniform(0.8, 2.0))
    obs: list[Obstacle] = _rack_row(depth, -6.0, 6.0)
    obs.append(box("wall", depth + 1.5, 0.0, 0.0, 0.2, 14.0, 5.0, color=WALL))
    taken = [_footprint(pal)]
    obs += _clutter(rng, int(p.get("clutter", 5)), taken, (1.0, depth - 0.3, -5.0, 5.0),
                    kinds=("box", "post", "drum", "box"), keep_clear=(pal,))
    return Scene("", [pal], obs)


def _laboratory(rng, p) -> Scene:
    pal = _pallet(rng, p.get("model", "epal-800"), (2.0, 4.0), (-15, 15))
    depth = pal.X_WP.x + 1.2 + float(rng.uniform(0.5, 1.5))
    obs = [box("wall", depth, 0.0, 0.0, 0.2, 8.0, 3.0, color=WALL),
           box("wall", depth / 2, 3.5, 0.0, depth, 0.2, 3.0, color=WALL),
           box("wall", depth / 2, -3.5, 0.0, depth, 0.2, 3.0, color=WALL)]
    taken = [_footprint(pal)]
    # tables: four legs (cut by the laser) and a top
    for _ in range(int(p.get("tables", 2))):
        c = np.array([rng.uniform(1.5, depth - 0.6), rng.uniform(-3.0, 3.0)])
        if not _clear(c, taken, 1.0) or _in_sight(c, 0.9, [pal]):
            continue
        taken.append((c, 0.9))
        yaw = float(rng.choice([0.0, np.pi / 2]))
        X = Pose2(float(c[0]), float(c[1]), yaw)
        legs = [Solid("box", X @ Pose2(sx * 0.7, sy * 0.35, 0.0), (0.04, 0.04, 0.72), 0.0, GREY)
                for sx in (-1, 1) for sy in (-1, 1)]
        top = Solid("box", X, (1.6, 0.8, 0.03), 0.72, (0.9, 0.9, 0.88))
        obs.append(Obstacle("table", tuple(legs + [top]), "lab table"))
    obs += _clutter(rng, int(p.get("clutter", 2)), taken, (1.0, depth - 0.5, -3.0, 3.0),
                    kinds=("box", "post"), keep_clear=(pal,))
    return Scene("", [pal], obs)


def _as_built(rng, p) -> Scene:
    from sim.as_built import as_built  # the world as built: pallet families, tilted plane

    return as_built(rng, p)


def _empty(rng, p) -> Scene:
    obs = [_back_wall(float(rng.uniform(4.0, 7.0)))]
    obs += _clutter(rng, int(p.get("clutter", 4)), [], (1.0, 5.0, -4.0, 4.0))
    return Scene("", [], obs)


CLASSES: dict[str, Callable[[np.random.Generator, dict], Scene]] = {
    "single": _single, "two": _two, "disturber": _disturber, "fallen": _fallen,
    "industrial": _industrial, "laboratory": _laboratory, "empty": _empty,
    "as-built": _as_built,
}

CATALOGUE: dict[str, ScenarioSpec] = {s.name: s for s in [
    ScenarioSpec("single-pallet", "single", "one EPAL (800 face) 3 m ahead, head-on",
                 {"d": (3.0, 3.0), "yaw_deg": (0.0, 0.0), "y": (0.0, 0.0), "clutter": 0}),
    ScenarioSpec("single-pallet-angled", "single", "one EPAL at 4 m turned 15 deg",
                 {"d": (4.0, 4.0), "yaw_deg": (15.0, 15.0), "y": (0.2, 0.2)}),
    ScenarioSpec("single-random", "single", "one EPAL at 2-4 m, -15..+15 deg, some clutter"),
    ScenarioSpec("single-epal-1200", "single", "one EPAL seen from its 1200 mm face",
                 {"model": "epal-1200"}),
    ScenarioSpec("single-gma", "single", "one GMA 48x40 stringer pallet",
                 {"model": "gma-48x40-40"}),
    ScenarioSpec("two-pallets", "two", "two EPALs side by side at 3-4.5 m"),
    ScenarioSpec("disturber-cluster", "disturber",
                 "a cluster of boxes laid out like pallet blocks beside a real pallet"),
    ScenarioSpec("disturber-only", "disturber", "a block-like cluster and no pallet",
                 {"with_pallet": False}),
    ScenarioSpec("fallen-object", "fallen", "an object fallen next to a pallet"),
    ScenarioSpec("industrial", "industrial", "pallet before a rack row, posts, boxes, drums"),
    ScenarioSpec("laboratory", "laboratory", "pallet in a lab: walls, tables, boxes"),
    ScenarioSpec("empty", "empty", "clutter and no pallet at all"),
    ScenarioSpec("dim-light", "single", "one pallet in dim light", {"lighting": "dim"}),
    ScenarioSpec("saturating-light", "single", "one pallet in saturating light",
                 {"lighting": "saturating"}),
]}
DEFAULT_SCENARIO = "single-pallet"


def scenario_names() -> list[str]:
    return list(CATALOGUE)


def build_scenario(name: str, seed: int = 0) -> Scene:
    """Build the named scenario (or 'random:<class>' / 'random') with a seed."""
    if name == "random" or name.startswith("random:"):
        cls = name.partition(":")[2] or None
        return random_scenario(seed, classes=[cls] if cls else None)
    if name not in CATALOGUE:
        raise UnknownModelError(f"unknown scenario {name!r}; known: {', '.join(CATALOGUE)}"
                                " (or random, random:<class>)")
    spec = CATALOGUE[name]
    rng = np.random.default_rng([seed, sum(map(ord, name))])
    scene = CLASSES[spec.cls](rng, spec.params)
    scene.name, scene.seed = name, seed
    scene.lighting = spec.params.get("lighting", "normal")
    scene.tags = [spec.cls, *scene.tags]
    return scene


def random_scenario(seed: int, classes: list[str] | None = None,
                    lighting: list[str] | None = None) -> Scene:
    """A scene of a random class (and lighting) with random parameters, from one seed."""
    classes = classes or ["single", "two", "disturber", "fallen", "industrial", "laboratory"]
    for c in classes:
        if c not in CLASSES:
            raise ScenarioError(f"unknown scenario class {c!r}; known: {', '.join(CLASSES)}")
    rng = np.random.default_rng([seed, 7919])
    cls = str(rng.choice(classes))
    params: dict = {}
    if cls in ("single", "fallen", "industrial", "laboratory", "disturber"):
        params["model"] = str(rng.choice(["epal-800", "epal-800", "epal-maxtol-800",
                                          "epal-blue-800", "epal-1200"]))
    scene = CLASSES[cls](rng, params)
    scene.name, scene.seed = f"random:{cls}", seed
    scene.lighting = str(rng.choice(lighting or list(LIGHTING)))
    scene.tags = [cls, *scene.tags]
    return scene
