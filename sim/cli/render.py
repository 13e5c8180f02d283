"""``rlpf-dock render --scenario NAME [--seed S] [--camera NAME] [--lighting L] --out image.png``.

Renders the camera image of a scenario (or of a scene JSON file) as the forklift's camera sees it
from the scenario's laser pose. ``--overlay`` draws the true pallets' front faces where
:meth:`models.camera.CameraSpec.project` puts them.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from models.errors import RlpfDockError
from models.files import check_writable, write_atomic
from sim.cli import seed_arg
from sim.world import LIGHTING, Scene


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=None,
                   help="scenario name ('scenario list') or a scene JSON file "
                        "(default: the default scenario)")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the scene and of the noise")
    p.add_argument("--camera", default="default-640x480",
                   help="camera model (default-640x480, hd-1280x720) or a YAML file")
    p.add_argument("--lighting", choices=LIGHTING, default=None,
                   help="override the scenario's lighting")
    p.add_argument("--no-noise", action="store_true", help="no sensor noise")
    p.add_argument("--no-shadows", action="store_true", help="faster, without shadows")
    p.add_argument("--overlay", action="store_true",
                   help="draw the projected front faces of the true pallets")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")


def load_scene(name: str | None, seed: int) -> Scene:
    """A catalogue scenario by name, or a scene saved with Scene.save (a .json path)."""
    if name is not None and name.endswith(".json"):
        return Scene.load(name)
    from sim.scenarios import DEFAULT_SCENARIO, build_scenario

    return build_scenario(name or DEFAULT_SCENARIO, seed)


def front_face_outlines(renderer, scene: Scene, samples: int = 12) -> list[np.ndarray]:
    """Projected outlines (k, 2) px of the front-face boxes' faces x_P = 0 of every pallet."""
    out = []
    for p in scene.pallets:
        c, s = np.cos(p.X_WP.yaw), np.sin(p.X_WP.yaw)
        for b in p.model.front_face_boxes():
            y0, y1 = b.y
            z0, z1 = b.z
            t = np.linspace(0.0, 1.0, samples)
            edge = np.concatenate([
                np.stack([y0 + (y1 - y0) * t, np.full_like(t, z0)], 1),
                np.stack([np.full_like(t, y1), z0 + (z1 - z0) * t], 1),
                np.stack([y1 - (y1 - y0) * t, np.full_like(t, z1)], 1),
                np.stack([np.full_like(t, y0), z1 - (z1 - z0) * t], 1)])
            x = b.x[0]
            p_W = np.stack([p.X_WP.x + c * x - s * edge[:, 0], p.X_WP.y + s * x + c * edge[:, 0],
                            edge[:, 1]], axis=1)
            uv, ok = renderer.project_W(p_W, scene)
            if ok.all():
                out.append(uv)
    return out


def run(args: argparse.Namespace) -> int:
    check_writable(args.out, args.force)
    from sim.camera import CameraRenderer

    scene = load_scene(args.scenario, args.seed)
    if args.lighting:
        scene.lighting = args.lighting
    renderer = CameraRenderer(args.camera, shadows=not args.no_shadows)
    t0 = time.perf_counter()
    img = renderer.render(scene, noise=not args.no_noise)
    dt = time.perf_counter() - t0
    if args.overlay:
        img = np.ascontiguousarray(img)
        for uv in front_face_outlines(renderer, scene):
            cv2.polylines(img, [np.round(uv * 4).astype(np.int32)], True, (0, 255, 0), 1,
                          cv2.LINE_AA, shift=2)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[:, :, ::-1]))
    if not ok:
        raise RlpfDockError(f"cannot encode the image for {args.out} as PNG")
    write_atomic(args.out, buf.tobytes(), args.force)
    spec = renderer.spec
    print(f"wrote {args.out}: {scene.name} (seed {scene.seed}), {spec.name} "
          f"{spec.width}x{spec.height}, lighting {scene.lighting}, {len(scene.pallets)} "
          f"pallet(s); first frame {dt * 1e3:.0f} ms")
    return 0
