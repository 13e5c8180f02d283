"""Camera specifications: pinhole intrinsics, lens distortion and the mounting on the laser.

Frames: laser frame L (x forward, y left, z up, origin at the scan centre) and camera frame C in
the OpenCV convention (origin at the optical centre, z along the optical axis, x right, y down).
Image coordinates (u, v) are in pixels with OpenCV's convention: the centre of pixel (column j,
row i) is at (u, v) = (j, i). Distortion follows OpenCV's ``k1, k2, p1, p2, k3`` model.

:meth:`CameraSpec.project` (``cv2.projectPoints``) is the one projection used everywhere: the
simulated images of ``sim.camera`` agree with it to a fraction of a pixel.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass, field, replace

import cv2
import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from models.loader import catalogue, model_doc, read_yaml, resolve

# R_LC of a camera looking straight along x_L: z_C = x_L, x_C = -y_L, y_C = -z_L.
R_L_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class ImageNoise:
    """Sensor noise and lens shading of one camera, in 8-bit digital numbers (DN)."""

    read_sigma: float = 1.0  # DN, 1-sigma read (dark) noise at unit gain
    shot_gain: float = 0.3  # DN per electron-equivalent: shot-noise variance = shot_gain * signal
    vignetting: float = 0.15  # relative brightness loss at the image corners (0 = none)
    psf_sigma: float = 0.5  # px, Gaussian blur of lens and sensor (optics MTF), 0 for none


@dataclass(frozen=True)
class CameraSpec:
    """A calibrated colour camera mounted on the laser (pose X_LC of C in L)."""

    name: str
    width: int  # px
    height: int  # px
    fx: float  # px
    fy: float  # px
    cx: float  # px, OpenCV convention (pixel centres at integers)
    cy: float  # px
    distortion: tuple[float, float, float, float, float]  # k1, k2, p1, p2, k3
    xyz_LC: tuple[float, float, float]  # m, p_LC: optical centre in L
    rpy_LC: tuple[float, float, float]  # rad, R_LC = RollPitchYaw(rpy_LC) (Drake: Rz Ry Rx)
    noise: ImageNoise = field(default_factory=ImageNoise)
    frame_rate_hz: float = 30.0
    description: str = ""
    source: str = ""

    # --- intrinsics ------------------------------------------------------------------------
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix (px)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def dist(self) -> np.ndarray:
        """Distortion coefficients (5,) in OpenCV order k1, k2, p1, p2, k3."""
        return np.array(self.distortion, dtype=float)

    @property
    def hfov(self) -> float:
        """Horizontal field of view (rad) of the pinhole part (distortion excluded)."""
        return 2.0 * float(np.arctan2(self.width / 2.0, self.fx))

    @property
    def vfov(self) -> float:
        """Vertical field of view (rad) of the pinhole part (distortion excluded)."""
        return 2.0 * float(np.arctan2(self.height / 2.0, self.fy))

    @functools.cached_property
    def max_r2(self) -> float:
        """Largest squared normalized radius r^2 = (x/z)^2 + (y/z)^2 where the radial
        distortion r * (1 + k1 r^2 + k2 r^4 + k3 r^6) is still increasing; beyond it the
        polynomial folds back and projections are meaningless."""
        return _monotonic_r2(self.distortion[0], self.distortion[1], self.distortion[4])

    # --- extrinsics ------------------------------------------------------------------------
    def X_LC(self) -> RigidTransform:
        """Pose of the camera frame C (OpenCV) in the laser frame L."""
        return RigidTransform(RollPitchYaw(*self.rpy_LC), np.array(self.xyz_LC, dtype=float))

    def R_LC(self) -> np.ndarray:
        return self._R_LC.copy()

    @functools.cached_property
    def _R_LC(self) -> np.ndarray:
        return RollPitchYaw(*self.rpy_LC).ToRotationMatrix().matrix()

    def with_X_LC(self, X_LC: RigidTransform) -> CameraSpec:
        """A copy mounted at another pose (e.g. a perturbed or calibrated extrinsic)."""
        rpy = RollPitchYaw(X_LC.rotation()).vector()
        return replace(self, xyz_LC=tuple(float(v) for v in X_LC.translation()),
                       rpy_LC=tuple(float(v) for v in rpy))

    # --- projection ------------------------------------------------------------------------
    def p_CQ(self, p_LQ) -> np.ndarray:
        """Points (n, 3) in L (m) expressed in C (m)."""
        p = np.asarray(p_LQ, dtype=float).reshape(-1, 3)
        return (p - np.asarray(self.xyz_LC)) @ self.R_LC()

    def project(self, p_LQ) -> tuple[np.ndarray, np.ndarray]:
        """Project points p_LQ (n, 3) given in the laser frame L (m) to pixels.

        Returns ``uv`` (n, 2) in px (OpenCV convention, with lens distortion) and the mask
        ``in_front`` (n,): True where the point is in front of the camera (z_C > 1 mm) and
        inside the field where the lens model is valid (see :attr:`max_r2`). ``uv`` is NaN
        where the mask is False. Points need not fall inside the image: see :meth:`in_image`.
        """
        return self.project_C(self.p_CQ(p_LQ))

    def project_C(self, p_CQ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`project`, for points already expressed in the camera frame C (m)."""
        p = np.asarray(p_CQ, dtype=float).reshape(-1, 3)
        z = p[:, 2]
        ok = z > 1e-3
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = (p[:, 0] ** 2 + p[:, 1] ** 2) / np.where(ok, z, 1.0) ** 2
        ok &= r2 <= self.max_r2
        uv = np.full((len(p), 2), np.nan)
        if ok.any():
            out, _ = cv2.projectPoints(p[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                       self.K(), self.dist())
            uv[ok] = out.reshape(-1, 2)
        return uv, ok

    def undistort(self, uv) -> np.ndarray:
        """Normalized image coordinates (n, 2) (x_C / z_C, y_C / z_C) of pixels uv (n, 2): the
        inverse of the lens model (iterative; accurate to ~1e-6 px inside the image)."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        return cv2.undistortPoints(uv, self.K(), self.dist(), criteria=crit).reshape(-1, 2)

    def ray_L(self, uv) -> np.ndarray:
        """Unit directions (n, 3) in L of the rays through pixels uv (n, 2)."""
        xy = self.undistort(uv)
        d_C = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        d_C /= np.linalg.norm(d_C, axis=1, keepdims=True)
        return d_C @ self.R_LC().T

    def in_image(self, uv, margin: float = 0.0) -> np.ndarray:
        """Mask (n,) of pixels uv (n, 2) inside the image, at least ``margin`` px from its
        border (pixel centres span [0, width - 1] x [0, height - 1]); False for NaN."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return ((uv[:, 0] >= -0.5 + margin) & (uv[:, 0] <= self.width - 0.5 - margin)
                    & (uv[:, 1] >= -0.5 + margin) & (uv[:, 1] <= self.height - 0.5 - margin))

    def as_dict(self) -> dict:
        return asdict(self)


def optical_rpy(yaw: float = 0.0, pitch_down: float = 0.0, roll: float = 0.0) -> tuple:
    """rpy_LC (rad) of a camera whose optical axis is x_L turned left by ``yaw`` and pitched
    down by ``pitch_down``, then rolled by ``roll`` about its optical axis (all rad)."""
    c, s = np.cos, np.sin
    Rz = np.array([[c(yaw), -s(yaw), 0], [s(yaw), c(yaw), 0], [0, 0, 1]])
    # pitching the optical axis down is a rotation about x_C (right) by -pitch_down
    Rx = np.array([[1, 0, 0], [0, c(pitch_down), s(pitch_down)],
                   [0, -s(pitch_down), c(pitch_down)]])
    Rr = np.array([[c(roll), -s(roll), 0], [s(roll), c(roll), 0], [0, 0, 1]])
    R = Rz @ R_L_OPTICAL @ Rx @ Rr
    return tuple(float(v) for v in RollPitchYaw(RotationMatrix(R)).vector())


def _monotonic_r2(k1: float, k2: float, k3: float, cap: float = 4.0) -> float:
    """Smallest u = r^2 in (0, cap] where d/dr [r (1 + k1 u + k2 u^2 + k3 u^3)] =
    1 + 3 k1 u + 5 k2 u^2 + 7 k3 u^3 reaches zero; ``cap`` (r = 2, 127 deg FOV) if never."""
    roots = np.roots([7 * k3, 5 * k2, 3 * k1, 1.0]) if any((k1, k2, k3)) else []
    real = [float(r.real) for r in roots if abs(r.imag) < 1e-12 and 0 < r.real < cap]
    return min(real) if real else cap


CAMERA_KEYS = ("name", "aliases", "description", "source", "resolution", "hfov_deg",
               "intrinsics", "distortion", "X_LC", "frame_rate_hz", "noise")
MAX_PIXELS = 50_000_000  # a camera of at most 50 Mpx


def camera_from_dict(d: dict, where: str = "camera") -> CameraSpec:
    """Build a CameraSpec from the YAML schema of ``models/data/cameras`` (ModelError naming
    the file, line, field, value and rule of the first bad value)."""
    f = model_doc(d, where).mapping(CAMERA_KEYS)
    width, height = (r.int(ge=16, le=100_000) for r in f["resolution"].seq(length=2))
    if width * height > MAX_PIXELS:
        f["resolution"].fail(f"more than {MAX_PIXELS / 1e6:g} Mpx")
    intr = f["intrinsics"].mapping(("fx", "fy", "cx", "cy"))
    fx, fy = (intr[k].num(gt=0, le=1e6, unit="px, focal length") for k in ("fx", "fy"))
    cx = intr["cx"].num(gt=0, lt=width - 1, unit="px, the principal point inside the image")
    cy = intr["cy"].num(gt=0, lt=height - 1, unit="px, the principal point inside the image")
    dd = f.get("distortion", {}).mapping(("k1", "k2", "p1", "p2", "k3"))
    dist = tuple(dd.get(k, 0.0).num(ge=-100, le=100) for k in ("k1", "k2", "p1", "p2", "k3"))
    mount = f["X_LC"].mapping(("xyz", "rpy"))
    xyz = mount["xyz"].vec(3, ge=-100, le=100, unit="m")
    rpy = mount["rpy"].vec(3, ge=-2 * np.pi, le=2 * np.pi, unit="rad")
    nf = f.get("noise", {}).mapping(ImageNoise.__dataclass_fields__)
    noise = ImageNoise(
        read_sigma=nf.get("read_sigma", 1.0).num(ge=0, le=255, unit="DN"),
        shot_gain=nf.get("shot_gain", 0.3).num(ge=0, le=255, unit="DN"),
        vignetting=nf.get("vignetting", 0.15).num(ge=0, lt=1),
        psf_sigma=nf.get("psf_sigma", 0.5).num(ge=0, le=100, unit="px"))
    rate = f.get("frame_rate_hz", 30.0).num(gt=0, le=10_000, unit="Hz")
    if f.has("aliases"):
        [a.str(100) for a in f["aliases"].seq()]
    spec = CameraSpec(f["name"].str(100), width, height, fx, fy, cx, cy, dist, xyz, rpy,
                      noise, rate, f.get("description", "").text(), f.get("source", "").text())
    if f.has("hfov_deg"):  # a stated FOV guards against a focal length typo
        stated = f["hfov_deg"].num(gt=0, lt=180, unit="deg")
        if abs(np.degrees(spec.hfov) - stated) > 0.5:
            f["hfov_deg"].fail(f"disagrees with fx = {fx} px (pinhole HFOV "
                               f"{np.degrees(spec.hfov):.2f} deg)")
    corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]])
    xy = spec.undistort(corners)
    if not np.all(np.isfinite(xy)) or np.max(np.sum(xy**2, axis=1)) > spec.max_r2:
        dd.fail(f"the distortion folds back inside the image (max r^2 {spec.max_r2:.3f}); "
                "check k1, k2, k3", value=dist)
    return spec


def load_camera(name: str) -> CameraSpec:
    """Load a camera by name or alias ('default-640x480', 'default', 'hd-1280x720') or from a
    path to a user's YAML file of the same schema."""
    return camera_from_dict(read_yaml(resolve("cameras", name)), where=name)


def camera_names() -> list[str]:
    return sorted(catalogue("cameras"))
