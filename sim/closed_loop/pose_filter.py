"""Pallet pose filter: a Kalman filter on (x, y, yaw) of X_OP in the odometry frame O, with a
Mahalanobis outlier gate and its uncertainty reported.

The pallet stands still in W; in O it appears to move only by the odometry drift, which the
prediction adds as process noise proportional to the distance travelled and the time. A gyro
bias makes the odometry's yaw drift at a steady rate, and X_OP turns at that rate about the
truck's position in O (about 0.1 deg/s and several mm/s at the pallet); that rate is a 4th
state (a slow random walk, prior sd ``drift_rate_sd``), so the estimate follows the drift
instead of lagging behind it. Each
detection (already in O, with its covariance) is gated by d^2 = nu^T S^-1 nu < ``gate_chi2``
and fused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from docking.dynamics import NX, X, Y
from models.frames import Pose2, wrap_angle
from sim.closed_loop.config import FilterConfig
from sim.closed_loop.perception import PerceptionOutput


@dataclass
class PalletEstimate:
    """The filter's belief: X_OP (x m, y m, yaw rad) and its covariance (3x3)."""

    mean: np.ndarray
    cov: np.ndarray
    stamp: float = -np.inf  # s, time of the last fused detection (-inf: prior only)
    n_used: int = 0
    n_rejected: int = 0
    last_d2: float = float("nan")
    history: list = field(default_factory=list, repr=False)  # (t, x, y, yaw, used)

    @property
    def X_OP(self) -> Pose2:
        return Pose2.from_array(self.mean)

    def sd(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))

    def sd_lateral(self) -> float:
        """1-sigma of the pallet position across its pocket axis (m)."""
        c, s = np.cos(self.mean[2]), np.sin(self.mean[2])
        n = np.array([-s, c])
        return float(np.sqrt(max(n @ self.cov[:2, :2] @ n, 0.0)))

    def age(self, t: float) -> float:
        return float(t - self.stamp)


class PalletPoseFilter:
    """The filter itself (no Drake): ``predict(distance)``, ``update(z, R, t) -> bool``."""

    def __init__(self, prior: Pose2, cfg: FilterConfig):
        self.cfg = cfg
        self.rejected_in_row = 0
        self.reinits = 0
        self.est = PalletEstimate(
            prior.to_array(), np.diag([cfg.prior_sd_xy ** 2, cfg.prior_sd_xy ** 2,
                                       cfg.prior_sd_yaw ** 2]))
        self.rate = 0.0  # rad/s, the yaw drift rate of O (X_OP turns about the truck)
        self._P = np.zeros((4, 4))  # covariance of (x, y, yaw, rate)
        self._P[:3, :3] = self.est.cov
        self._P[3, 3] = cfg.drift_rate_sd ** 2

    def predict(self, distance: float, dt: float = 0.0, p_OV: np.ndarray | None = None) -> None:
        """Odometry drift over ``distance`` m travelled and ``dt`` s since the last call; with
        the truck's position ``p_OV`` (m, in O), X_OP also turns about it by rate * dt."""
        c = self.cfg
        d, dt = max(float(distance), 0.0), max(float(dt), 0.0)
        q = (np.array([c.drift_xy_per_m, c.drift_xy_per_m, c.drift_yaw_per_m]) ** 2 * d
             + np.array([c.drift_xy_per_s, c.drift_xy_per_s, c.drift_yaw_per_s]) ** 2 * dt)
        P = self._P
        P[:3, :3] = self.est.cov  # (a caller may have set est.cov)
        if c.drift_rate_sd > 0.0 and p_OV is not None:
            a = self.rate * dt
            r = self.est.mean[:2] - np.asarray(p_OV, dtype=float)
            ca, sa = np.cos(a), np.sin(a)
            R = np.array([[ca, -sa], [sa, ca]])
            self.est.mean[:2] = np.asarray(p_OV, dtype=float) + R @ r
            self.est.mean[2] = float(wrap_angle(self.est.mean[2] + a))
            F = np.eye(4)
            F[:2, :2] = R
            F[:2, 3] = dt * np.array([-(R @ r)[1], (R @ r)[0]])
            F[2, 3] = dt
            P = F @ P @ F.T
            P[3, 3] += c.drift_rate_walk ** 2 * dt
        P[:3, :3] += np.diag(q)
        self._P = P
        self.est.cov = P[:3, :3].copy()

    def measurement_cov(self, R: np.ndarray) -> np.ndarray:
        c = self.cfg
        R = c.meas_inflation * np.asarray(R, dtype=float)
        floor = np.diag([c.meas_sd_min_xy ** 2, c.meas_sd_min_xy ** 2, c.meas_sd_min_yaw ** 2])
        return 0.5 * (R + R.T) + floor

    def mahalanobis2(self, z: np.ndarray, R: np.ndarray) -> float:
        nu = self._innovation(z)
        S = self.est.cov + self.measurement_cov(R)
        return float(nu @ np.linalg.solve(S, nu))

    def _innovation(self, z: np.ndarray) -> np.ndarray:
        nu = np.asarray(z, dtype=float) - self.est.mean
        nu[2] = float(wrap_angle(nu[2]))
        return nu

    def update(self, z: np.ndarray, R: np.ndarray, t: float) -> bool:
        """Fuse one detection z = X_OP (3) with covariance R (3x3) at time t; False (and
        counted) when the gate rejects it as an outlier."""
        Rm = self.measurement_cov(R)
        nu = self._innovation(z)
        P = self.est.cov
        S = P + Rm
        d2 = float(nu @ np.linalg.solve(S, nu))
        self.est.last_d2 = d2
        if not np.isfinite(d2) or d2 > self.cfg.gate_chi2:
            self.est.n_rejected += 1
            self.rejected_in_row += 1
            self.est.history.append((t, *np.asarray(z, dtype=float), False))
            if self.rejected_in_row >= self.cfg.reinit_after:
                self.reinitialize(z, Rm, t)
            return False
        self.rejected_in_row = 0
        P4 = self._P
        P4[:3, :3] = P
        K = np.linalg.solve(S.T, P4[:, :3].T).T  # P H^T S^-1, H = [I 0]
        x = K @ nu
        self.est.mean = self.est.mean + x[:3]
        self.est.mean[2] = float(wrap_angle(self.est.mean[2]))
        self.rate += float(x[3])
        I_KH = np.eye(4)
        I_KH[:, :3] -= K
        self._P = I_KH @ P4 @ I_KH.T + K @ Rm @ K.T  # Joseph form
        self.est.cov = self._P[:3, :3].copy()
        self.est.stamp = float(t)
        self.est.n_used += 1
        self.est.history.append((t, *np.asarray(z, dtype=float), True))
        return True

    def reinitialize(self, z: np.ndarray, R: np.ndarray, t: float) -> None:
        """Re-start the track on a detection (after ``reinit_after`` consistent rejections:
        the prior, or an early wrong detection, was far off)."""
        self.est.mean = np.array(z, dtype=float)
        self.est.cov = np.array(R, dtype=float) * 4.0
        self._P[:3, 3] = self._P[3, :3] = 0.0  # the drift rate kept, uncorrelated
        self._P[:3, :3] = self.est.cov
        self.est.stamp = float(t)
        self.rejected_in_row = 0
        self.reinits += 1


class PalletFilterSystem(LeafSystem):
    """Input ports ``detections`` (abstract PerceptionOutput) and ``estimated_state`` (11, in
    O); output ``pallet_estimate`` (abstract PalletEstimate). Periodic unrestricted update at
    ``period`` s with ``offset`` (after the perception's)."""

    def __init__(self, prior: Pose2, cfg: FilterConfig, period: float, offset: float):
        super().__init__()
        self.set_name("pallet_filter")
        self.filter = PalletPoseFilter(prior, cfg)
        self.DeclareAbstractInputPort("detections", AbstractValue.Make(PerceptionOutput()))
        self.DeclareVectorInputPort("estimated_state", NX)
        self._last = {"stamp": -np.inf, "p": None, "t": None}
        self._state = self.DeclareAbstractState(AbstractValue.Make(self._snapshot()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset, self._update)
        self.DeclareStateOutputPort("pallet_estimate", self._state)

    def _snapshot(self) -> PalletEstimate:
        e = self.filter.est
        return PalletEstimate(e.mean.copy(), e.cov.copy(), e.stamp, e.n_used, e.n_rejected,
                              e.last_d2, e.history)

    def _update(self, context, state) -> None:
        z = self.get_input_port(1).Eval(context)
        p = np.array([z[X], z[Y]])
        t = float(context.get_time())
        if self._last["p"] is not None:
            self.filter.predict(float(np.hypot(*(p - self._last["p"]))), t - self._last["t"], p)
        self._last["p"], self._last["t"] = p, t
        det: PerceptionOutput = self.get_input_port(0).Eval(context)
        if det.stamp > self._last["stamp"]:
            self._last["stamp"] = det.stamp
            # nearest (Mahalanobis) detection first: the others are other pallets or outliers
            if det.detections:
                zm, Rm, _pcp = min(det.detections,
                                   key=lambda d: self.filter.mahalanobis2(d[0], d[1]))
                self.filter.update(zm, Rm, det.stamp)
        state.get_mutable_abstract_state(int(self._state)).set_value(self._snapshot())
