"""``rlpf-dock detect SCAN.json|SCANS.jsonl [--pallet P ...] [--sensor S] [--image IMG.png
--camera CAM.yaml] [--png debug.png]``.

Prints one JSON object per scan: ``{"detections": [...], "blocked": [...], "coarse": [...],
"candidates": [...]}`` (``--timing``: and ``"timing_ms"``). ``detections`` are pallets to fork
from (pose within 3 cm / 1 deg at 3 sigma); ``coarse`` are pallets whose pose is less precise
(far, or few beams: approach and look again); ``blocked`` are pallets with something in their
approach corridor. With ``--image`` and ``--camera`` (a camera file whose ``X_LC`` is the
LRF-camera calibration), ambiguous candidates go through the camera consensus (accepted only
if the image confirms them; a missing, unreadable, black or saturated image rejects them, with
the reason in the candidate's ``camera`` entry). ``--png debug.png`` draws the laser stages
(the paper's Figs. 3-5) and, with an image, ``debug-camera.png`` (Figs. 10 and 11).

A ROS log (``.bag``, ``.mcap``, a ROS 2 bag directory; ``sim.io.rosbag``) is read from its
``--topic`` (sensor_msgs/LaserScan) and, with ``--image-topic`` and ``--camera``, each scan is
paired with the image nearest in stamp (within ``--max-dt``). Every line carries the scan's
``stamp`` (s), ``stamp_ns`` (from a log) and ``frame_id``. ``--out FILE.jsonl`` writes the lines
to a file; ``--out FILE.bag|.mcap|DIR`` writes a new log with the input's topics and the
detections as geometry_msgs/PoseWithCovarianceStamped on ``--detections-topic``.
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
    p.add_argument("scans", help="a scan .json file, a .jsonl file of scans, or a ROS log "
                   "(.bag, .mcap, ROS 2 bag directory)")
    p.add_argument("--topic", default="/scan", help="a ROS log's sensor_msgs/LaserScan topic")
    p.add_argument("--image-topic", help="a ROS log's sensor_msgs/Image or CompressedImage "
                   "topic: each scan gets the image nearest in stamp (needs --camera)")
    p.add_argument("--max-dt", type=float, default=0.05,
                   help="largest scan-image stamp difference of a pair (s)")
    p.add_argument("--out", help="write the results: .jsonl lines, or a ROS log (.bag, .mcap, "
                   "bag directory) with the input topics and the detections")
    p.add_argument("--detections-topic", default="/rlpf/detections",
                   help="topic of the detections in --out's log")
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
    p.add_argument("--timing", action="store_true", help="add each scan's stage times "
                   "(timing_ms, wall ms of this run: the output is then not reproducible)")
    p.add_argument("--skip-bad", action="store_true", help="a .jsonl: skip bad lines (each "
                   "reported on stderr with its file:line) instead of stopping at the first")


def _camera_png(path: str) -> str:
    p = Path(path)
    return str(p.with_name(f"{p.stem}-camera{p.suffix or '.png'}"))


def run(args: argparse.Namespace) -> int:
    from sim.io.rosbag import is_ros_log

    ros = is_ros_log(args.scans)
    if args.image_topic is not None and not ros:
        raise RlpfDockError(f"--image-topic reads a ROS log; {args.scans} is not one")
    if args.image_topic is not None and (args.image is not None or args.camera is None):
        raise RlpfDockError("--image-topic takes the images from the log and needs --camera "
                            "(the camera file with the LRF-camera calibration X_LC), not "
                            "--image")
    if not args.max_dt >= 0:
        raise RlpfDockError(f"--max-dt {args.max_dt}: must be >= 0 (s)")
    image, camera, image_array = None, None, None
    if args.image is not None or (args.camera is not None and args.image_topic is None):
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
    elif args.camera is not None:
        camera = load_camera(args.camera)
    out_kind = _check_outputs(args)
    finder = PalletFinder(args.pallet or list(DEFAULT_PALLETS), args.sensor,
                          FinderConfig(laser_height=args.laser_height), select=args.select)
    lines, found = [], []
    for i, (scan, pair) in enumerate(_source(args, ros)):
        img = image
        if args.image_topic is not None:
            img = None if pair is None else pair.image
            if pair is not None and pair.image is None:
                print(f"rlpf-dock detect: warning: {pair.error}; ambiguous candidates of "
                      f"the scan at {scan.stamp:.3f} s will be rejected", file=sys.stderr)
        res = finder.find(scan, image=img, camera=camera)
        line = _line(res, scan, pair, ros, args.timing)
        if args.out is None:
            print(line)
            sys.stdout.flush()
        else:
            lines.append(line)
            found.append((scan, res))
        if i == 0 and args.png:
            _draw(args, scan, res, finder, camera,
                  image_array if args.image_topic is None else img)
    if args.out is not None:
        _write_out(args, out_kind, lines, found, ros)
        print(f"wrote {args.out} ({len(lines)} scans, "
              f"{sum(len(r.detections) for _, r in found)} detections)", file=sys.stderr)
    return 0


def _check_outputs(args: argparse.Namespace) -> str | None:
    """Refuse existing outputs before the work; the kind of --out (jsonl / ros1 / ros2 /
    mcap)."""
    if args.png:
        refuse_overwrite(args.png, args.force)
        if args.image is not None or args.image_topic is not None:
            refuse_overwrite(_camera_png(args.png), args.force)
    if args.out is None:
        return None
    if Path(args.out).resolve() == Path(args.scans).resolve():
        raise RlpfDockError(f"--out {args.out} is the input itself")
    if Path(args.out).suffix == ".jsonl":
        refuse_overwrite(args.out, args.force)
        return "jsonl"
    from sim.io.rosbag import LogWriter, RosLogError, log_kind

    kind = LogWriter(args.out, args.force).kind  # checks the name and an existing log
    src = log_kind(args.scans)
    if src is not None and (src == "ros1") != (kind == "ros1"):
        raise RosLogError(f"--out {args.out}: the topics of {args.scans} (ROS "
                          f"{'1' if src == 'ros1' else '2'}) can be copied only into a ROS "
                          f"{'1 .bag' if src == 'ros1' else '2 log (.mcap or a bag directory)'}"
                          "; or write the detections as .jsonl")
    return kind


def _source(args: argparse.Namespace, ros: bool):
    """(scan, paired image or None) in order, from a ROS log or scan files."""
    if ros:
        from sim.io.rosbag import scans_with_images

        yield from scans_with_images(args.scans, args.topic, args.image_topic, args.max_dt)
        return
    bad: list = []
    for scan in read_scans(args.scans, skip_bad=args.skip_bad, bad=bad):
        while bad:
            print(f"rlpf-dock detect: skipped: {bad.pop(0)}", file=sys.stderr)
        yield scan, None
    for e in bad:
        print(f"rlpf-dock detect: skipped: {e}", file=sys.stderr)


def _line(res, scan, pair, ros: bool, timing: bool) -> str:
    """One output line; the CPU time of the stages only with ``--timing`` (without it, the
    same scans give the same bytes on any machine)."""
    out = {"stamp": scan.stamp, "frame_id": scan.frame_id}
    if ros:
        from sim.io.rosbag import scan_ns

        out["stamp_ns"] = scan_ns(scan)
        if pair is not None:
            out["image_stamp_ns"] = pair.stamp_ns
    out.update(res.to_dict())
    if timing:
        out["timing_ms"] = {k: round(v, 3) for k, v in out["timing_ms"].items()}
    else:
        del out["timing_ms"]
    return json.dumps(out)


def _draw(args, scan, res, finder, camera, image_array) -> None:
    from sim.debug_plot import draw_find_result

    draw_find_result(scan, res, finder, args.png)
    print(f"wrote {args.png}", file=sys.stderr)
    if image_array is not None:
        from sim.debug_plot import draw_consensus

        draw_consensus(image_array, camera, res, finder, _camera_png(args.png),
                       scan.points()[0])
        print(f"wrote {_camera_png(args.png)}", file=sys.stderr)


def _write_out(args, kind: str, lines: list[str], found: list, ros: bool) -> None:
    """--out: the JSON lines, or a log with the input's topics (the scans of scan files) and
    one PoseWithCovarianceStamped per detection, stamped and framed as its scan."""
    if kind == "jsonl":
        from models.files import write_atomic

        write_atomic(args.out, "".join(line + "\n" for line in lines), args.force)
        return
    from sim.io.rosbag import (
        POSE_TYPE,
        SCAN_TYPE,
        LogWriter,
        copy_log,
        open_log,
        pose_msg,
        scan_ns,
        scan_to_msg,
    )

    with LogWriter(args.out, args.force) as w:
        if ros:
            with open_log(args.scans) as reader:
                copy_log(reader, w, Path(args.scans), skip=(args.detections_topic,))
        for scan, res in found:
            ns = scan_ns(scan)
            if not ros:
                w.write(args.topic, SCAN_TYPE, ns, scan_to_msg(scan, w.store))
            for d in res.detections:
                w.write(args.detections_topic, POSE_TYPE, ns,
                        pose_msg(w.store, ns, scan.frame_id, d.X_LP.x, d.X_LP.y, d.X_LP.yaw,
                                 d.covariance, z=-args.laser_height))
