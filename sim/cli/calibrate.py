"""``rlpf-dock calibrate --scans DIR --images DIR --board 9x6x0.025 --out camera.yaml
[--camera default-640x480]``: the LRF-camera extrinsic X_LC from a user's checkerboard captures.

One capture per board pose: ``DIR/NAME.jsonl`` (the scans while the board was held still)
and ``DIR/NAME.png`` (its image), matched by name (sim.io.captures; docs/io.md). The camera's
intrinsics and the first guess of X_LC (which selects the board's laser points) come from
``--camera``. Runs rlpf.calibration on the captures, prints the residuals, the captures not
used and why, X_LC with its 1-sigma and 6x6 covariance, and writes the camera model file
with the calibrated X_LC that ``detect --camera`` reads. ``--board COLSxROWSxSQUARE``: inner
corners (OpenCV's pattern size) and the square side in m. Exit status: 0 written, 2 bad input
or no calibration.
"""

from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scans", required=True, help="folder of scan files, one per capture "
                   "(NAME.jsonl: the scans of one board pose)")
    p.add_argument("--images", required=True, help="folder of images, one per capture "
                   "(NAME.png, same names as the scans)")
    p.add_argument("--board", required=True, metavar="COLSxROWSxSQUARE",
                   help="inner corners across x down and the square side (m), e.g. 9x6x0.025")
    p.add_argument("--camera", default="default-640x480", help="camera file or catalogue "
                   "name: the intrinsics and the initial guess of X_LC")
    p.add_argument("--out", required=True, help="the calibrated camera file (.yaml)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--force", action="store_true", help="overwrite --out")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from pydrake.math import RollPitchYaw

    from models.camera import load_camera
    from models.errors import refuse_overwrite
    from models.files import write_atomic
    from rlpf.calibration import calibrate_captures
    from sim.io.captures import (
        camera_yaml,
        capture_residuals,
        covariance_X_LC,
        find_captures,
        load_capture,
        parse_board,
    )

    board = parse_board(args.board)
    refuse_overwrite(args.out, args.force)
    camera = load_camera(args.camera)
    files = find_captures(args.scans, args.images)
    images, points = [], []
    for c in files:
        img, pts = load_capture(c, camera)
        images.append(img)
        points.append(pts)
    res = calibrate_captures(images, points, camera, board, camera.X_LC())
    used = [files[k].name for k in range(len(files))
            if not any(r.startswith(f"capture {k}:") for r in res.rejected)]
    rejected = [r.replace(f"capture {k}:", f"{files[k].name}:", 1)
                for r in res.rejected for k in range(len(files))
                if r.startswith(f"capture {k}:")]
    cov = covariance_X_LC(res)
    write_atomic(args.out, camera_yaml(camera, res, cov, f"{args.scans}, {args.images}"),
                 args.force)
    X = res.X_LC
    sd = np.sqrt(np.diag(cov))
    rep = {"captures": len(files), "used": used, "rejected": rejected,
           "rms_residual_m": res.rms_m, "n_points": res.n_points,
           "per_capture": [{"name": n, "laser_points": len(o.p_LQ), "range_rms_m": r,
                            "reprojection_px": o.reprojection_px}
                           for n, o, r in zip(used, res.observations, capture_residuals(res),
                                              strict=True)],
           "X_LC": {"xyz": X.translation().tolist(),
                    "rpy": RollPitchYaw(X.rotation()).vector().tolist()},
           "sd_xyz_m": sd[:3].tolist(), "sd_rotation_rad": sd[3:].tolist(),
           "covariance": cov.tolist(), "out": args.out}
    if args.json:
        print(json.dumps(rep))
    else:
        _print_report(rep)
    return 0


def _print_report(rep: dict) -> None:
    import numpy as np

    print(f"captures: {rep['captures']}, used {len(rep['used'])}; residual RMS "
          f"{1e3 * rep['rms_residual_m']:.2f} mm over {rep['n_points']} laser points on the "
          "boards")
    for c in rep["per_capture"]:
        print(f"  {c['name']}: {c['laser_points']} laser points, range RMS "
              f"{1e3 * c['range_rms_m']:.2f} mm, corners RMS {c['reprojection_px']:.2f} px")
    for r in rep["rejected"]:
        print(f"  not used: {r}")
    print(f"X_LC: xyz {np.round(rep['X_LC']['xyz'], 4).tolist()} m, rpy "
          f"{np.round(np.degrees(rep['X_LC']['rpy']), 3).tolist()} deg")
    print(f"  1-sigma: p_LC {np.round(1e3 * np.array(rep['sd_xyz_m']), 2).tolist()} mm, "
          f"rotation (in L) {np.round(np.degrees(rep['sd_rotation_rad']), 3).tolist()} deg")
    print("  covariance (p_LC m, rotation vector in L rad):")
    for row in rep["covariance"]:
        print("   " + " ".join(f"{v: .2e}" for v in row))
    print(f"wrote {rep['out']} (detect --camera {rep['out']})")
