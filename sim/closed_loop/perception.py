"""RLPF perception on each scan: detections X_LP brought into the odometry frame O.

X_OP = X_OV(stamp) * X_VL * X_LP, with X_OV the odometry pose at the scan's time (carried in
the scan's meta) and the covariance rotated by R_OL: cov_O = J cov_L J^T, J = diag(R_OL, 1).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from models.frames import Pose2
from models.scanner import ScannerSpec
from rlpf.finder import CandidateStatus, PalletFinder
from rlpf.laserscan import LaserScan


@dataclass
class PerceptionOutput:
    """Detections of one scan, accepted and coarse (rlpf.finder): (X_OP as (3,), covariance
    (3, 3) in O, pcp) per pallet; ``unconfirmed`` the same of the candidates the laser left
    to a camera that none confirmed (AMBIGUOUS: PCP 80-90 %, few points behind the face,
    grazed boards, an overlapping rival; not those whose pose is in doubt): a confirmed track
    may take one."""

    stamp: float = -np.inf  # s, the scan's time
    detections: list = field(default_factory=list)
    X_LP: list = field(default_factory=list)  # the raw poses in L (Pose2), for drawing
    n_candidates: int = 0
    time_ms: float = 0.0
    camera_used: bool = False
    unconfirmed: list = field(default_factory=list)


def to_odometry_frame(X_OV: Pose2, X_VL: Pose2, X_LP: Pose2,
                      cov_L: np.ndarray) -> tuple[Pose2, np.ndarray]:
    """X_OP and its covariance in O from a detection X_LP with covariance in L."""
    X_OL = X_OV @ X_VL
    J = np.eye(3)
    J[:2, :2] = X_OL.rotation()
    cov = np.asarray(cov_L, dtype=float)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        cov = np.diag([0.01 ** 2, 0.01 ** 2, np.radians(0.5) ** 2])
    return X_OL @ X_LP, J @ cov @ J.T


class PerceptionSystem(LeafSystem):
    """Input ``scan`` (abstract LaserScan) and, with a camera, ``image`` (abstract dict with
    'image', 'stamp'); output ``detections`` (abstract PerceptionOutput). Periodic unrestricted
    update at the scan period, ``latency`` s after each scan; a scan is processed once."""

    def __init__(self, finder: PalletFinder, spec: ScannerSpec, X_VL: Pose2,
                 latency: float = 0.02, camera=None,
                 range_sd: tuple[float, float] = (0.002, 0.002)):
        super().__init__()
        self.set_name("perception")
        self.finder, self.X_VL, self.camera = finder, X_VL, camera
        self.range_sd = range_sd  # (m/m, rad/m): sd added per metre of range (far = biased)
        self._scan_port = self.DeclareAbstractInputPort(
            "scan", AbstractValue.Make(LaserScan.from_spec(spec, np.full(spec.num_beams,
                                                                         np.inf))))
        self._image_port = None
        if camera is not None:
            self._image_port = self.DeclareAbstractInputPort("image", AbstractValue.Make({}))
        self._state = self.DeclareAbstractState(AbstractValue.Make(PerceptionOutput()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(spec.scan_period, latency, self._update)
        self.DeclareStateOutputPort("detections", self._state)
        self.times_ms: list[float] = []

    def _update(self, context, state) -> None:
        scan: LaserScan = self._scan_port.Eval(context)
        prev: PerceptionOutput = context.get_abstract_state(int(self._state)).get_value()
        if not scan.meta.get("valid", False) or scan.stamp <= prev.stamp:
            return
        t0 = time.perf_counter()
        image = None
        if self.camera is not None:
            img = self._image_port.Eval(context)
            image = img.get("image") if img else None
        if image is not None:
            res = self.finder.find(scan, image, self.camera)
        else:
            res = self.finder.find(scan)
        X_OV = Pose2.from_array(scan.meta["X_OV"])
        found = res.detections + res.coarse  # coarse: a pallet with its (larger) covariance;
        # the filter weighs it, the controller enters only once the estimate is precise enough
        dets = [self._in_odometry(X_OV, d.X_LP, d.covariance, d.pcp) for d in found]
        band = [self._in_odometry(X_OV, c.X_LP, c.covariance, c.pcp) for c in res.candidates
                if c.status is CandidateStatus.AMBIGUOUS and not c.pose_doubt
                and c.X_LP is not None and c.covariance is not None]
        ms = 1e3 * (time.perf_counter() - t0)
        self.times_ms.append(ms)
        out = PerceptionOutput(scan.stamp, dets, [d.X_LP for d in found],
                               len(res.candidates), ms, image is not None, band)
        state.get_mutable_abstract_state(int(self._state)).set_value(out)

    def _in_odometry(self, X_OV: Pose2, X_LP: Pose2, cov_L, pcp: float) -> tuple:
        """(X_OP (3,), covariance in O with the range-proportional sd added, pcp)."""
        X_OP, cov = to_odometry_frame(X_OV, self.X_VL, X_LP, cov_L)
        r = float(np.hypot(X_LP.x, X_LP.y))
        cov = cov + np.diag([(self.range_sd[0] * r) ** 2] * 2 + [(self.range_sd[1] * r) ** 2])
        return X_OP.to_array(), cov, float(pcp)
