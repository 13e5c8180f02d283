"""Ground truth of a simulated scene for scoring perception: face poses and visibility."""

from __future__ import annotations

import numpy as np

from models.frames import Pose2
from sim.world import Scene


def face_poses(scene: Scene, i: int) -> list[Pose2]:
    """X_LP of every entry face of true pallet i, and of the face opposite each (the
    catalogue's pallets are symmetric: a pallet may be found by any of its four sides)."""
    inst = scene.pallets[i]
    m = inst.model
    d = m.raw
    X_WB = inst.X_WP @ Pose2.from_array(d["faces"][m.face]["X_BP"]).inverse()
    out = []
    for fd in d["faces"].values():
        x, y, yaw = fd["X_BP"]
        for X_BP in (Pose2(x, y, yaw), Pose2(-x, -y, yaw + np.pi)):
            out.append(scene.X_WL.inverse() @ (X_WB @ X_BP))
    return out


def visibility(scene: Scene, i: int, spec) -> float:
    """Fraction of the beams that would hit pallet i alone that reach it in the scene."""
    alone = Scene("a", [scene.pallets[i]], [], X_WL=scene.X_WL, laser_height=scene.laser_height)
    _, ia = alone.scan(spec, noise=False)
    _, ids = scene.scan(spec, noise=False)
    return float((ids == i).sum() / max((ia == 0).sum(), 1))


def block_height_fraction(scene: Scene, i: int, spec) -> float:
    """Fraction of the beams that hit pallet i (noise-free, the scene's tilted scan plane)
    that hit it at block height: between the lowest block bottom and the highest block top.
    A plane that passes above the blocks (on the cross or deck boards) or in the bottom boards
    shows a plank, not a pallet, to any 2D finder. 0 if no beam hits the pallet."""
    r, ids = scene.scan(spec, noise=False)
    hit = (ids == i) & np.isfinite(r)
    if not hit.any():
        return 0.0
    phi = spec.angle_min + spec.angle_increment * np.arange(len(r))
    z = scene.laser_height + r[hit] * (-np.sin(scene.laser_pitch) * np.cos(phi[hit])
                                       + np.sin(scene.laser_roll) * np.sin(phi[hit]))
    zb = np.array([b["z"] for b in scene.pallets[i].model.raw["blocks"]])
    return float(((z >= zb[:, 0].min()) & (z <= zb[:, 1].max())).mean())
