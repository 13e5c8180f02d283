"""LRF-camera calibration captures as files, and the camera file the calibration writes.

Layout (``rlpf-dock calibrate --scans SCANS --images IMAGES``): one capture per board pose,
named by its file stem, in two folders::

    SCANS/pose_01.jsonl    the scans taken while the board was held still (one per line;
                           or one scan, .json), the project's scan format (rlpf.laserscan)
    IMAGES/pose_01.png     the camera image of the same pose (PNG, JPEG, BMP, TIFF)

A stem found in one folder and not in the other is an error (nothing is dropped silently).
:func:`write_captures` writes simulated captures (sim.calibration_captures) in this layout.
:func:`camera_yaml` is the camera model file of ``models/data/cameras``' schema with the
calibrated X_LC, readable by ``detect --camera FILE``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from scipy.spatial.transform import Rotation

from models.camera import CameraSpec
from models.errors import RlpfDockError
from rlpf.calibration import BoardSpec, CalibrationResult

SCAN_SUFFIXES = (".jsonl", ".json")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class CaptureError(RlpfDockError, ValueError):
    """Capture folders that do not hold matching scans and images."""


def parse_board(text: str) -> BoardSpec:
    """``COLSxROWSxSQUARE``: the inner corners along the board's width and height (OpenCV's
    pattern size, e.g. 9x6 for a board of 10 x 7 squares) and the square side (m)."""
    parts = text.lower().split("x")
    try:
        cols, rows, sq = int(parts[0]), int(parts[1]), float(parts[2])
        if len(parts) != 3:
            raise ValueError
    except (ValueError, IndexError):
        raise CaptureError(f"--board {text!r}: COLSxROWSxSQUARE expected (inner corners and "
                           "the square side in m, e.g. 9x6x0.025)") from None
    if not (2 <= cols <= 100 and 2 <= rows <= 100 and 0.001 <= sq <= 1.0):
        raise CaptureError(f"--board {text!r}: 2 to 100 inner corners each way and a square "
                           "of 1 mm to 1 m")
    return BoardSpec(rows=rows + 1, cols=cols + 1, square=sq)


@dataclass
class CaptureFiles:
    name: str
    scans: Path
    image: Path


def find_captures(scans_dir, images_dir) -> list[CaptureFiles]:
    """The captures of the two folders, matched by file stem, in name order."""
    sd, idir = Path(scans_dir), Path(images_dir)
    for d, what in ((sd, "--scans"), (idir, "--images")):
        if not d.is_dir():
            raise CaptureError(f"{what} {d}: not a directory")
    scans = {p.stem: p for p in sorted(sd.iterdir()) if p.suffix.lower() in SCAN_SUFFIXES}
    images = {p.stem: p for p in sorted(idir.iterdir())
              if p.suffix.lower() in IMAGE_SUFFIXES}
    if not scans:
        raise CaptureError(f"--scans {sd}: no scan files (.jsonl, .json)")
    if not images:
        raise CaptureError(f"--images {idir}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    alone = sorted(set(scans) ^ set(images))
    if alone:
        n = alone[0]
        where = scans.get(n) or images.get(n)
        other = "image in " + str(idir) if n in scans else "scans in " + str(sd)
        raise CaptureError(f"{where}: capture {n!r} has no {other} (a capture is a scan "
                           f"file and an image of the same name; {len(alone)} unmatched)")
    return [CaptureFiles(n, scans[n], images[n]) for n in sorted(scans)]


def load_capture(c: CaptureFiles, camera: CameraSpec) -> tuple[np.ndarray, list[np.ndarray]]:
    """(RGB image, the valid points p_LQ (n, 2) of each scan) of one capture."""
    from rlpf.image_io import read_image
    from rlpf.laserscan import read_scans

    img = read_image(c.image)
    if img.shape[:2] != (camera.height, camera.width):
        raise CaptureError(f"{c.image}: {img.shape[1]}x{img.shape[0]} px but camera "
                           f"{camera.name} is {camera.width}x{camera.height}")
    pts = [s.points()[0] for s in read_scans(c.scans)]
    if not pts:
        raise CaptureError(f"{c.scans}: no scans")
    return img, pts


def write_captures(captures, scans_dir, images_dir) -> list[str]:
    """Simulated captures (sim.calibration_captures.Capture) in the layout above; names."""
    import cv2

    sd, idir = Path(scans_dir), Path(images_dir)
    sd.mkdir(parents=True, exist_ok=True)
    idir.mkdir(parents=True, exist_ok=True)
    names = []
    for k, cap in enumerate(captures):
        name = f"pose_{k + 1:02d}"
        (sd / f"{name}.jsonl").write_text("".join(
            json.dumps({kk: v for kk, v in s.to_dict().items() if kk != "meta"}) + "\n"
            for s in cap.scans))
        if not cv2.imwrite(str(idir / f"{name}.png"), cap.image[:, :, ::-1]):
            raise OSError(f"cannot write {idir / name}.png")
        names.append(name)
    return names


def _x_of(X_LC: RigidTransform, dp=(0.0, 0.0, 0.0), dth=(0.0, 0.0, 0.0)) -> np.ndarray:
    """rlpf.calibration's parameters (rotation vector, p_CL) of X_LC perturbed by dp (m) and
    the rotation vector dth (rad, in L: R_LC' = Exp(dth) R_LC)."""
    R = Rotation.from_rotvec(np.asarray(dth, float)).as_matrix() @ X_LC.rotation().matrix()
    X = RigidTransform(RotationMatrix(R), X_LC.translation() + np.asarray(dp, float)).inverse()
    return np.concatenate([Rotation.from_matrix(X.rotation().matrix()).as_rotvec(),
                           X.translation()])


def capture_residuals(res: CalibrationResult) -> list[float]:
    """RMS range residual (m) of each used capture's laser points at the solution."""
    from rlpf.calibration import _residuals

    x = _x_of(res.X_LC)
    return [float(np.sqrt(np.mean(_residuals(x, [o]) ** 2))) for o in res.observations]


def covariance_X_LC(res: CalibrationResult, f_scale: float = 0.02, eps: float = 1e-6
                    ) -> np.ndarray:
    """6x6 covariance of X_LC at the solution: (p_LC m, then the rotation error in L as a
    rotation vector, rad; R_LC' = Exp(dtheta) R_LC), from the range residuals of
    rlpf.calibration (their inliers, |r| < 3 f_scale) by central differences: s^2 (J^T J)^-1."""
    from rlpf.calibration import _residuals

    X = res.X_LC
    r0 = _residuals(_x_of(X), res.observations)
    J = np.zeros((len(r0), 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        J[:, k] = (_residuals(_x_of(X, d[:3], d[3:]), res.observations)
                   - _residuals(_x_of(X, -d[:3], -d[3:]), res.observations)) / (2 * eps)
    inl = np.abs(r0) < 3 * f_scale
    s2 = float(np.sum(r0[inl] ** 2) / max(int(inl.sum()) - 6, 1))
    return s2 * np.linalg.inv(J[inl].T @ J[inl])


def camera_yaml(camera: CameraSpec, res: CalibrationResult, cov: np.ndarray,
                source: str) -> str:
    """The camera file of ``camera`` with the calibrated X_LC (models/data/cameras schema)."""
    X = res.X_LC
    rpy = RollPitchYaw(X.rotation()).vector()
    sd = np.sqrt(np.diag(cov))
    lines = [
        f"# LRF-camera calibration by rlpf-dock calibrate from {res.n_captures} captures "
        f"({source}),",
        f"# {res.n_points} laser points on the boards, RMS range residual "
        f"{1e3 * res.rms_m:.2f} mm.",
        f"# 1-sigma: p_LC {', '.join(f'{1e3 * v:.2f}' for v in sd[:3])} mm; rotation (in L) "
        f"{', '.join(f'{np.degrees(v):.3f}' for v in sd[3:])} deg.",
        "# covariance of (p_LC m, rotation vector in L rad), row-major 6x6:",
        *("#   " + " ".join(f"{v: .3e}" for v in row) for row in cov),
        f"name: {json.dumps(camera.name + '-calibrated')}",
        f"description: {json.dumps(camera.description or camera.name)}",
        f"source: {json.dumps('intrinsics from ' + camera.name + '; X_LC calibrated')}",
        f"resolution: [{camera.width}, {camera.height}]",
        "intrinsics:",
        *(f"  {k}: {getattr(camera, k)!r}" for k in ("fx", "fy", "cx", "cy")),
        "distortion:",
        *(f"  {k}: {v!r}" for k, v in zip(("k1", "k2", "p1", "p2", "k3"),
                                          camera.distortion, strict=True)),
        "X_LC:",
        f"  xyz: [{', '.join(repr(float(v)) for v in X.translation())}]  # m",
        f"  rpy: [{', '.join(repr(float(v)) for v in rpy)}]  # rad",
        f"frame_rate_hz: {camera.frame_rate_hz!r}",
        "noise:",
        *(f"  {k}: {getattr(camera.noise, k)!r}" for k in ("read_sigma", "shot_gain",
                                                           "vignetting", "psf_sigma")),
    ]
    return "\n".join(lines) + "\n"
