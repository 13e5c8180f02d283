"""Docking scenarios: a Scene, the truck's start pose and a rough initial pallet estimate.

Distances are from the fork tips to the pallet's entry face along the truck's start heading.
For a catalogue scene (laser at the origin of W looking along +x, the pallet ahead) the truck
is placed so that its laser, mounted at X_VL, sits ``back`` m behind the scene's laser pose.

The world's EPALs are built (``sim.as_built.as_built_world``: EN 13698-1's tolerances and wear,
seeded by the scenario's seed) while the finder assumes the drawing: the closed loop never sees
the finder's own model object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from docking.guess import docked_pose, engagement_pose
from models.frames import Pose2
from models.vehicle import VehicleSpec
from sim.as_built import as_built_world
from sim.closed_loop import clearance
from sim.scenarios import WALL, build_scenario
from sim.world import PalletInstance, Scene, box, cylinder

DEFAULT_SCENARIO = "single-pallet-angled"
AS_BUILT_SEED = 0xB11  # the world's pallets as built: rng([seed, AS_BUILT_SEED])
DEG = np.pi / 180


@dataclass
class DockingScenario:
    """What a closed-loop run starts from (poses in W; O = W at the start)."""

    scene: Scene
    X_WV0: Pose2  # true start pose of the truck
    prior_X_WP: Pose2  # the target as the user names it: the rough pallet pose the
    # controller is given (with ``prior_sd``)
    u0: float = 0.0  # m/s start speed
    target: int | None = 0  # index of the scene pallet at the named target (the judge's
    # truth; None: no pallet there, any docking is into a wrong pallet)
    description: str = ""
    prior_sd: tuple[float, float] | None = None  # (m, rad) 1 sigma of the named pose
    # (None: the filter config's prior_sd_xy, prior_sd_yaw)
    changes: tuple = ()  # (time s, Scene from then on), in time order: the world changing
    # during the run (sim.closed_loop.faults: a pallet pushed, a second pallet appearing)
    target_nearest: bool = False  # the target is "the nearest pallet" (no pose given: the
    # filter acquires it, prior_X_WP is not used)

    def scene_at(self, t: float) -> Scene:
        """The world at time t (s): the last change at or before t, else ``scene``."""
        cur = self.scene
        for tc, sc in self.changes:
            if tc <= t:
                cur = sc
        return cur

    @property
    def final_scene(self) -> Scene:
        return self.changes[-1][1] if self.changes else self.scene


TARGET_MATCH = 0.6  # m, a scene pallet this close to the named pose is the target


def name_target(sc: DockingScenario, X_WT: Pose2,
                sd: tuple[float, float] | None = None) -> DockingScenario:
    """The scenario with the target named by the user: pose X_WT (entry-face centre, x into
    the pockets) with 1-sigma uncertainty ``sd`` (m, rad). The judged target is the scene
    pallet within TARGET_MATCH of it (None when there is none)."""
    from dataclasses import replace as _replace

    d = [np.hypot(*(p.X_WP.translation() - X_WT.translation())) for p in sc.scene.pallets]
    k = int(np.argmin(d)) if d else None
    target = k if k is not None and d[k] <= TARGET_MATCH else None
    return _replace(sc, prior_X_WP=X_WT, target=target, prior_sd=sd,
                    description=sc.description + f"; target named at ({X_WT.x:.2f}, "
                    f"{X_WT.y:.2f}, {np.degrees(X_WT.yaw):.1f} deg)"
                    + ("" if target is not None else ": no pallet there"))


def name_nearest(sc: DockingScenario, spec: VehicleSpec) -> DockingScenario:
    """The scenario with the target named "the nearest pallet" (of the finder's type): the
    judged target is the scene pallet whose entry-face centre is nearest to the truck's fork
    tips at the start, the rule the filter acquires it by (FilterConfig.acquire_*)."""
    from dataclasses import replace as _replace

    p0 = sc.X_WV0 @ np.array([spec.forks.tip_x, 0.0])
    d = [np.hypot(*(p.X_WP.translation() - p0)) for p in sc.scene.pallets]
    target = int(np.argmin(d)) if d else None
    return _replace(sc, target_nearest=True, target=target,
                    description=sc.description + "; target: the nearest pallet")


def from_catalogue(name: str, seed: int, spec: VehicleSpec, X_VL: Pose2, back: float = 1.0,
                   prior_error: tuple[float, float, float] = (0.2, -0.15, 5 * DEG)
                   ) -> DockingScenario:
    """A catalogue scene with the truck ``back`` m behind the scene's laser pose and a prior
    pallet estimate off by ``prior_error`` (x m, y m, yaw rad, in P)."""
    scene = as_built_world(build_scenario(name, seed),
                           np.random.default_rng([seed, AS_BUILT_SEED]))
    X_WL = scene.X_WL @ Pose2(-back, 0.0, 0.0)
    X_WV0 = X_WL @ X_VL.inverse()
    if not scene.pallets:
        # nothing to dock into: the user's target where a pallet would stand, 3.5 m ahead of
        # the scene's laser (the run must refuse: nothing there is a pallet)
        prior = scene.X_WL @ Pose2(3.5, 0.0, 0.0) @ Pose2(*prior_error)
        return DockingScenario(scene, X_WV0, prior, 0.0, None,
                               f"{name} (seed {seed}): no pallet; target named 3.5 m ahead")
    target = int(np.argmin([np.hypot(*(p.X_WP.translation() - X_WV0.translation()))
                            for p in scene.pallets]))
    prior = scene.pallets[target].X_WP @ Pose2(*prior_error)
    tip = X_WV0 @ np.array([spec.forks.tip_x, 0.0])
    d = float(np.hypot(*(scene.pallets[target].X_WP.translation() - tip)))
    return DockingScenario(scene, X_WV0, prior, 0.0, target,
                           f"{name} (seed {seed}): pallet {d:.1f} m ahead of the fork tips")


def random_docking_scenario(seed: int, spec: VehicleSpec, *, distance=(3.0, 6.0),
                            lateral: float = 1.5, yaw_deg: float = 20.0,
                            prior_pos: float = 0.5, prior_yaw_deg: float = 15.0,
                            clutter: bool = True) -> DockingScenario:
    """The bench's random problem: an EPAL (800 face) ``distance`` m ahead of the fork tips,
    up to ``lateral`` m to the side and ``yaw_deg`` turned; the prior estimate off by up to
    ``prior_pos`` m (in a random direction) and ``prior_yaw_deg``; a back wall and a few
    posts and boxes beside the pallet, clear of the approach corridor."""
    rng = np.random.default_rng([seed, 0xD0C])
    d = float(rng.uniform(*distance))
    y = float(rng.uniform(-lateral, lateral))
    yaw = float(rng.uniform(-yaw_deg, yaw_deg)) * DEG
    X_WV0 = Pose2(0.0, 0.0, 0.0)
    X_WP = Pose2(spec.forks.tip_x + d, y, yaw)
    pal = PalletInstance("epal-800", X_WP)
    obs = [box("wall", X_WP.x + 1.2 + float(rng.uniform(1.0, 2.5)), 0.0, 0.0, 0.2, 12.0, 2.5,
               color=WALL, label="back wall")]
    if clutter:
        for side in (-1.0, 1.0):
            if rng.random() < 0.7:
                off = float(rng.uniform(0.35, 1.0))
                p = X_WP @ np.array([float(rng.uniform(0.2, 1.2)), side * (0.4 + off)])
                if rng.random() < 0.5:
                    obs.append(box("post", float(p[0]), float(p[1]), float(rng.uniform(0, 3)),
                                   0.1, 0.1, 2.5, label="post beside the pallet"))
                else:
                    obs.append(cylinder("drum", float(p[0]), float(p[1]), 0.29, 0.88,
                                        label="drum beside the pallet"))
    ang = float(rng.uniform(0, 2 * np.pi))
    r = prior_pos * np.sqrt(float(rng.uniform(0, 1)))
    dyaw = float(rng.uniform(-prior_yaw_deg, prior_yaw_deg)) * DEG
    prior = Pose2(X_WP.x + r * np.cos(ang), X_WP.y + r * np.sin(ang), X_WP.yaw + dyaw)
    scene = as_built_world(Scene(f"docking-random:{seed}", [pal], obs, X_WL=Pose2(),
                                 seed=seed, tags=["docking"]),
                           np.random.default_rng([seed, AS_BUILT_SEED]))
    return DockingScenario(scene, X_WV0, prior, 0.0, 0,
                           f"random docking {seed}: d {d:.2f} m, y {y:+.2f} m, "
                           f"yaw {np.degrees(yaw):+.1f} deg")


BENCH_CLASSES = ("random", "row2", "row3", "obstacle", "wall")


def bench_class(seed: int) -> str:
    """The bench class of a trial seed (they take turns: seed mod 5)."""
    return BENCH_CLASSES[int(seed) % len(BENCH_CLASSES)]


START_CLEARANCE = 0.3  # m between an obstacle and the truck (body, forks) at its start


def _approach_obstacle(kind: str, p: np.ndarray, yaw: float):
    """The obstacle class's drum, box or post at p (in W)."""
    x, y = float(p[0]), float(p[1])
    if kind == "drum":
        return cylinder("drum", x, y, 0.29, 0.88, label="drum near the approach")
    if kind == "box":
        return box("box", x, y, yaw, 0.6, 0.4, 0.8, label="box near the approach")
    return box("post", x, y, 0.0, 0.1, 0.1, 2.5, label="post near the approach")


def _clear_of_start(make, a: float, p_WT: np.ndarray, off: np.ndarray, spec: VehicleSpec):
    """``make(p)``, the obstacle at a of the way to the target ``p_WT`` plus ``off`` beside it,
    moved on along the way (0.05 at a time) while it is within ``START_CLEARANCE`` plus its
    plan radius of the truck's outline at its start (V = W): a trial must not begin in contact
    (bench seed 233 started with a fork in a drum)."""
    boxes = [b for _, b in clearance.footprint_boxes(spec, 0.0)]
    while True:
        p = a * p_WT + off
        ob = make(p)
        sol = ob.solids[0]
        radius = sol.size[0] if sol.shape == "cylinder" else 0.5 * np.hypot(*sol.size[:2])
        gaps = [np.hypot(max(b[0] - p[0], 0.0, p[0] - b[1]), max(b[2] - p[1], 0.0, p[1] - b[3]))
                for b in boxes]
        if min(gaps) > radius + START_CLEARANCE or a >= 0.95:
            return ob
        a += 0.05


def bench_scenario(seed: int, spec: VehicleSpec) -> DockingScenario:
    """The bench's trial of ``seed`` in its class (:func:`bench_class`): ``random`` today's
    problem (:func:`random_docking_scenario`); ``row2`` / ``row3`` two or three EPALs side by
    side (gaps 0.3-0.6 m), one of them the named target (prior within 0.1 m / 3 deg, sd
    0.1 m / 3 deg); ``obstacle`` a drum, box or post 0.6-1.6 m beside the straight line to the
    pallet (some block the way: the run must then refuse); ``wall`` a side wall 0.25-0.8 m
    beside the pallet."""
    cls = bench_class(seed)
    if cls == "random":
        return random_docking_scenario(seed, spec)
    rng = np.random.default_rng([seed, 0xBE7C])
    d = float(rng.uniform(3.0, 5.5))
    X_WT = Pose2(spec.forks.tip_x + d, float(rng.uniform(-1.0, 1.0)),
                 float(rng.uniform(-15.0, 15.0)) * DEG)
    pals, obs = [PalletInstance("epal-800", X_WT)], []
    wall_x = X_WT.x + 1.2 + float(rng.uniform(1.0, 2.5))
    if cls in ("row2", "row3"):
        n = 2 if cls == "row2" else 3
        k = int(rng.integers(n))  # the target's place in the row
        y = np.r_[0.0, np.cumsum(0.8 + rng.uniform(0.3, 0.6, size=n - 1))]
        for j in range(n):
            if j != k:
                pals.append(PalletInstance("epal-800", X_WT @ Pose2(
                    0.0, float(y[j] - y[k]), float(rng.normal(0.0, 1.0)) * DEG)))
    elif cls == "obstacle":
        a = float(rng.uniform(0.3, 0.7))
        side = float(rng.choice([-1.0, 1.0]))
        n = np.array([-X_WT.translation()[1], X_WT.translation()[0]])
        off = side * float(rng.uniform(0.6, 1.6)) * n / np.linalg.norm(n)
        kind = str(rng.choice(["drum", "box", "post"]))
        yaw = float(rng.uniform(0, np.pi)) if kind == "box" else 0.0
        obs.append(_clear_of_start(lambda p: _approach_obstacle(kind, p, yaw), a,
                                   X_WT.translation(), off, spec))
    else:  # wall beside the pallet, parallel to its axis
        side = float(rng.choice([-1.0, 1.0]))
        c = X_WT @ np.array([0.6, side * (0.4 + float(rng.uniform(0.25, 0.8)) + 0.1)])
        obs.append(box("wall", float(c[0]), float(c[1]), X_WT.yaw, 4.0, 0.2, 2.5, color=WALL,
                       label="side wall"))
    obs.append(box("wall", wall_x, 0.0, 0.0, 0.2, 12.0, 2.5, color=WALL, label="back wall"))
    err = rng.uniform(-1.0, 1.0, size=3) * np.array([0.07, 0.07, 3.0 * DEG])
    prior = X_WT @ Pose2(*err)
    scene = as_built_world(Scene(f"docking-{cls}:{seed}", pals, obs, X_WL=Pose2(), seed=seed,
                                 tags=["docking", cls]),
                           np.random.default_rng([seed, AS_BUILT_SEED]))
    return DockingScenario(scene, Pose2(0.0, 0.0, 0.0), prior, 0.0, 0,
                           f"{cls} {seed}: target {d:.2f} m ahead, y {X_WT.y:+.2f} m, yaw "
                           f"{np.degrees(X_WT.yaw):+.1f} deg, {len(pals)} pallet(s)",
                           prior_sd=(0.1, 3.0 * DEG))


def docking_scenario(name: str, seed: int, spec: VehicleSpec):
    """The scenario a CLI names: 'docking-random' (the benchmark's random problem of ``seed``),
    'docking-bench' (the bench trial of ``seed`` in its class: :func:`bench_scenario`) or a
    catalogue scenario with the truck at the default laser mounting."""
    if name == "docking-random":
        return random_docking_scenario(seed, spec)
    if name == "docking-bench":
        return bench_scenario(seed, spec)
    from sim.closed_loop.laser import default_X_VL

    return from_catalogue(name, seed, spec, default_X_VL(spec))


def insertion_blocked(scenario: DockingScenario, spec: VehicleSpec, standoff: float,
                      heel_gap: float, margin: float) -> str:
    """The world's verdict on whether the target can be docked at all (the judge's truth,
    not the controller's knowledge): the straight insertion every docking ends with, from
    the engagement pose (fork tips ``standoff`` m before the true face, on the pocket axis) to
    the docked pose (heels ``heel_gap`` m before it), with the truck's outline grown by
    ``margin`` (half of it around the forks, as the controller's clearance check), against
    the outlines of every obstacle and other pallet. Returns what blocks it ('' when clear or
    when there is no target)."""
    if scenario.target is None:
        return ""
    scene = scenario.scene
    X_WP = scene.pallets[scenario.target].X_WP
    X_WE = engagement_pose(X_WP, spec, standoff)
    X_WD = docked_pose(X_WP, spec, heel_gap)
    poses = clearance.swept_poses(None, 0.0, X_WE, X_WD, step=0.02)
    boxes = clearance.footprint_boxes(spec, margin)
    for ob in scene.obstacles:
        for sol in ob.solids:
            hit = clearance.first_hit(_dense_outline(sol.outline_W()), poses, boxes)
            if hit is not None:
                return f"{ob.label or ob.kind} within {margin * 100:.0f} cm of the {hit[1]}"
    for j, pal in enumerate(scene.pallets):
        if j == scenario.target:
            continue
        for sol in pal.solids():
            hit = clearance.first_hit(_dense_outline(sol.outline_W()), poses, boxes)
            if hit is not None:
                return f"pallet {j} within {margin * 100:.0f} cm of the {hit[1]}"
    return ""


def _dense_outline(poly: np.ndarray, step: float = 0.02) -> np.ndarray:
    """Points every ``step`` m along a closed polygon (k, 2)."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / step)))
        out.append(a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(out)
