"""``rlpf-dock detect SCAN.json|SCANS.jsonl [--pallet P ...] [--sensor S] [--image IMG.png
--camera CAM.yaml] [--png debug.png]``.

Prints one JSON object per scan: ``{"detections": [...], "candidates": [...],
"timing_ms": {...}}``. With ``--image`` and ``--camera`` (a camera file whose ``X_LC`` is the
LRF-camera calibration), ambiguous candidates go through the camera consensus (accepted only
if the image confirms them; a missing, unreadable, black or saturated image rejects them, with
the reason in the candidate's ``camera`` entry). ``--png debug.png`` draws the laser stages
(the paper's Figs. 3-5) and, with an image, ``debug-camera.png`` (Figs. 10 and 11).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from models.camera import load_camera
from models.errors import InvalidImageError, RlpfDockError, refuse_overwrite
from rlpf.camera_consensus import read_image
from rlpf.config import FinderConfig
from rlpf.finder import PalletFinder
from rlpf.laserscan import read_scans

# real 1200 x 800 pallets are rarely the EPAL drawing (issue #11): look for the family
DEFAULT_PALLETS = ("block-1200x800-800", "block-1200x800-1200")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scans", help="a scan .json file or a .jsonl file of scans")
    p.add_argument("--pallet", action="append", help="pallet family face (e.g. "
                   "block-1200x800-800: any 1200x800 block pallet from its 800 face, block sizes "
                   "estimated) or drawing (e.g. epal-800: the EN 13698-1 drawing exactly) to "
                   f"look for (repeatable; default {' '.join(DEFAULT_PALLETS)})")
    p.add_argument("--sensor", default="s300", help="scanner model (sets the noise model)")
    p.add_argument("--select", default="nearest", choices=["nearest", "head-on", "best-pcp"])
    p.add_argument("--laser-height", type=float, default=FinderConfig.laser_height,
                   help="height of the scan plane above the floor (m)")
    p.add_argument("--image", help="camera image (PNG/JPEG) taken with the scan(s): the camera "
                   "consensus of the ambiguous candidates")
    p.add_argument("--camera", help="camera model file (or catalogue name) with the calibrated "
                   "X_LC; required with --image")
    p.add_argument("--png", help="draw the stages of the first scan (the paper's Figs. 3-5; "
                   "with --image also <name>-camera.png, Figs. 10 and 11)")
    p.add_argument("--force", action="store_true", help="overwrite --png")
    p.add_argument("--skip-bad", action="store_true", help="a .jsonl: skip bad lines (each "
                   "reported on stderr with its file:line) instead of stopping at the first")


def _camera_png(path: str) -> str:
    p = Path(path)
    return str(p.with_name(f"{p.stem}-camera{p.suffix or '.png'}"))


def run(args: argparse.Namespace) -> int:
    image, camera, image_array = None, None, None
    if args.image is not None or args.camera is not None:
        if args.image is None or args.camera is None:
            raise RlpfDockError("--image and --camera go together (the camera file holds the "
                                "LRF-camera calibration X_LC)")
        camera = load_camera(args.camera)
        try:  # an unreadable image is not fatal: the consensus rejects with the reason
            image = image_array = read_image(args.image)
        except InvalidImageError as e:
            print(f"rlpf-dock detect: warning: {e}; ambiguous candidates will be rejected",
                  file=sys.stderr)
            image = args.image
    if args.png:
        refuse_overwrite(args.png, args.force)
        if image_array is not None:
            refuse_overwrite(_camera_png(args.png), args.force)
    finder = PalletFinder(args.pallet or list(DEFAULT_PALLETS), args.sensor,
                          FinderConfig(laser_height=args.laser_height), select=args.select)
    bad: list = []
    for i, scan in enumerate(read_scans(args.scans, skip_bad=args.skip_bad, bad=bad)):
        while bad:
            print(f"rlpf-dock detect: skipped: {bad.pop(0)}", file=sys.stderr)
        res = finder.find(scan, image=image, camera=camera)
        out = res.to_dict()
        out["timing_ms"] = {k: round(v, 3) for k, v in out["timing_ms"].items()}
        print(json.dumps(out))
        sys.stdout.flush()
        if i == 0 and args.png:
            from sim.debug_plot import draw_find_result

            draw_find_result(scan, res, finder, args.png)
            print(f"wrote {args.png}", file=sys.stderr)
            if image_array is not None:
                from sim.debug_plot import draw_consensus

                draw_consensus(image_array, camera, res, finder, _camera_png(args.png),
                               scan.points()[0])
                print(f"wrote {_camera_png(args.png)}", file=sys.stderr)
    for e in bad:
        print(f"rlpf-dock detect: skipped: {e}", file=sys.stderr)
    return 0
