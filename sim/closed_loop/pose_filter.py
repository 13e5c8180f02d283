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

Association (the target's identity): of a scan's detections the one nearest to the track
(Mahalanobis) is fused only when it is unambiguous -- the next one inside the gate is
``ambiguity_ratio`` times farther (d^2); else nothing is fused and the scan counts as
ambiguous (``ambiguous_in_row``; the controller stops and, if it does not clear, refuses).
A target named "the nearest pallet" has no prior pose: it is acquired first (see
:meth:`PalletPoseFilter.acquire`), and the acquired detection is its prior from then on.
A track is started (its first detection) and re-started (``reinit_after`` rejections in a row)
only on a detection inside the gate of the target's prior (its pose and uncertainty as given,
with the odometry drift since added, not the drift rate's growth): never on a neighbour seen
better or seen while the target is not (bench row2 seed 86: the track's lateral sd grew from
0.18 to 0.29 m while only the neighbour, 1.04 m beside the target, was seen, and it was fused).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from docking.dynamics import NX, PSI, X, Y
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
    ambiguous_in_row: int = 0  # scans in a row whose nearest detection was ambiguous
    n_ambiguous: int = 0  # such scans in all
    reinits: int = 0
    acquired: bool = True  # False while a target named "the nearest pallet" is not yet
    # chosen (mean and cov are then meaningless)
    n_track_confirmed: int = 0  # of n_used: candidates of the laser's camera band (PCP 80-90 %)
    # fused because the confirmed track's gate holds them (FilterConfig.track_confirm)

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

    def __deepcopy__(self, memo) -> PalletEstimate:
        """Own arrays and history list; the history's records (tuples) are shared. (Drake
        copies abstract values around every update: a recursive copy of the growing history
        cost more than the filter.)"""
        return replace(self, mean=self.mean.copy(), cov=self.cov.copy(),
                       history=list(self.history))


class PalletPoseFilter:
    """The filter itself (no Drake): ``predict(distance)``, ``update(z, R, t) -> bool``."""

    def __init__(self, prior: Pose2 | None, cfg: FilterConfig,
                 prior_sd: tuple[float, float] | None = None):
        """``prior``: the target's pose in O (None: the nearest pallet, acquired from the
        first scans); ``prior_sd`` (m, rad) its 1-sigma uncertainty (default the config's
        ``prior_sd_xy``, ``prior_sd_yaw``)."""
        self.cfg = cfg
        self.rejected_in_row = 0
        self.seen: list = []  # while acquiring: (z, R, hits) per pallet seen
        self.scans_seen = 0  # scans with a detection while acquiring
        self.acquired_from: tuple | None = None  # (truck position, target's distance) then
        self.rival_hits = 0  # detections since of another pallet about as near from there
        self.prior_rivals = 0  # scans with a pallet the prior prefers to the track's
        sd_xy, sd_yaw = prior_sd if prior_sd is not None else (cfg.prior_sd_xy,
                                                               cfg.prior_sd_yaw)
        self.est = PalletEstimate(
            np.zeros(3) if prior is None else prior.to_array(),
            np.diag([sd_xy ** 2, sd_xy ** 2, sd_yaw ** 2]), acquired=prior is not None)
        self.prior_mean = self.est.mean.copy()  # the target as the user named it, with the
        self.prior_cov = self.est.cov.copy()  # odometry drift since: the re-start gate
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
        self.prior_cov = self.prior_cov + np.diag(q)

    def copy(self) -> PalletPoseFilter:
        """An independent copy (the system keeps one per Context state)."""
        new = object.__new__(PalletPoseFilter)
        new.__dict__.update(self.__dict__)
        new.est = self.est.__deepcopy__({})
        new._P = self._P.copy()
        new.prior_mean, new.prior_cov = self.prior_mean.copy(), self.prior_cov.copy()
        new.seen = list(self.seen)
        return new  # (acquired_from: replaced, never changed in place)

    def __deepcopy__(self, memo) -> PalletPoseFilter:
        return self.copy()  # (the config is shared: it is never changed)

    def prior_d2(self, z: np.ndarray, R: np.ndarray) -> float:
        """Mahalanobis d^2 of a detection to the target's prior (with the drift since)."""
        nu = np.asarray(z, dtype=float) - self.prior_mean
        nu[2] = float(wrap_angle(nu[2]))
        return float(nu @ np.linalg.solve(self.prior_cov + self.measurement_cov(R), nu))

    def associate(self, detections: list) -> tuple[int | None, bool]:
        """(index of the detection to fuse or None, ambiguous) among ``detections``
        [(z, R, ...)]: the nearest to the track, unless the next one inside the gate is
        less than ``ambiguity_ratio`` times farther (d^2)."""
        if not detections:
            return None, False
        d2 = np.array([self.mahalanobis2(d[0], d[1]) for d in detections])
        order = np.argsort(d2, kind="stable")
        best = int(order[0])
        if len(order) > 1:
            second = float(d2[order[1]])
            if second < self.cfg.gate_chi2 and \
                    second < self.cfg.ambiguity_ratio * max(float(d2[best]), 1.0):
                return None, True
        return best, False

    def acquire(self, detections: list, p_OV: np.ndarray, t: float) -> None:
        """One scan towards choosing the nearest pallet as the target. The detections within
        ``acquire_range`` of the truck (at ``p_OV``, m in O) are gathered into pallets (one
        per gate); from the ``acquire_scans``-th scan with any on, the pallets seen in two
        scans or more are ranked by distance: the nearest is the target when the next is
        ``nearest_margin`` m farther, else the scan is ambiguous (a pallet seen in single
        scans only, at range, still counts: the choice waits for it). The chosen pallet's
        last detection, its covariance inflated as a measurement, is the target's prior and
        the track's first detection."""
        c, e = self.cfg, self.est
        for z, R, *_ in detections:
            z = np.asarray(z, dtype=float)
            if np.hypot(*(z[:2] - p_OV)) <= c.acquire_range:
                self._gather(z, R)
        self.scans_seen += 1  # (step calls this only for a scan with detections)
        if self.scans_seen < c.acquire_scans or not self.seen:
            return
        d = np.array([np.hypot(*(g[0][:2] - p_OV)) for g in self.seen])
        hits = np.array([g[2] for g in self.seen])
        order = np.argsort(d, kind="stable")
        best = int(order[0])
        rivals = [k for k in order[1:] if d[k] - d[best] < c.nearest_margin]
        if hits[best] < 2 or rivals:
            e.ambiguous_in_row += bool(rivals)
            e.n_ambiguous += bool(rivals)
            return
        z, R, _ = self.seen[best]
        self.acquired_from = (np.array(p_OV, dtype=float), float(d[best]))
        cov = self.measurement_cov(R) * 4.0
        self.prior_mean, self.prior_cov = z.copy(), cov.copy()
        e.mean, e.cov, e.acquired, e.ambiguous_in_row = z.copy(), cov.copy(), True, 0
        self._P[:3, :3] = cov
        self._P[:3, 3] = self._P[3, :3] = 0.0
        e.stamp = float(t)
        e.n_used += 1
        e.history.append((t, *z, True))

    def _gather(self, z: np.ndarray, R: np.ndarray) -> None:
        """A detection into the pallet whose last detection's gate holds it (its latest
        pose and hits), or as a new pallet."""
        for k, (z0, R0, n) in enumerate(self.seen):
            nu = z - z0
            nu[2] = float(wrap_angle(nu[2]))
            S = self.measurement_cov(R) + self.measurement_cov(R0)
            if float(nu @ np.linalg.solve(S, nu)) < self.cfg.gate_chi2:
                self.seen[k] = (z, R, n + 1)
                return
        self.seen.append((z, R, 1))

    def step(self, detections: list, t: float, p_OV: np.ndarray | None = None,
             unconfirmed: list = ()) -> None:
        """Associate one scan's detections and fuse the target's (see the module); while the
        nearest pallet is being acquired (the truck at ``p_OV``), :meth:`acquire`.
        ``unconfirmed``: the scan's candidates in the laser's camera band (PCP 80-90 %, no
        camera's word), which only a confirmed track may take (:meth:`_track_confirmed`)."""
        if not self.est.acquired:
            if detections and p_OV is not None:
                self.acquire(detections, np.asarray(p_OV, dtype=float), t)
            return
        held = self._track_confirmed(detections, unconfirmed)
        pool = [*detections, *held]
        if not pool:
            return
        k, ambiguous = self.associate(pool)
        if self.acquired_from is not None:
            ambiguous = self._rival(pool, k) or ambiguous
        else:
            ambiguous = self._prior_rival(pool, k) or ambiguous
        e = self.est
        if ambiguous:
            e.ambiguous_in_row += 1
            e.n_ambiguous += 1
            return
        e.ambiguous_in_row = 0
        if self.update(pool[k][0], pool[k][1], t) and k >= len(detections):
            e.n_track_confirmed += 1

    def _track_confirmed(self, detections: list, unconfirmed: list) -> list:
        """The unconfirmed candidates a confirmed track takes in this scan: none of the
        accepted detections is inside the track's gate, the track has fused at least
        ``track_confirm`` detections, and the candidate lies inside both the track's gate and
        the target's prior gate. The laser alone leaves a pallet seen at PCP 80-90 % to the
        camera (the paper's rule against phantoms); a candidate at the pose a track of
        accepted detections holds is that pallet (M-of-N confirmation: bench row2 seed 111,
        an as-built EPAL within 1.2 m of the face at PCP 86-89 % in every scan, the track's
        lateral sd grew 4 -> 15 mm and the truck stopped, three times). Such a candidate never
        starts or re-starts a track and is never counted as a rejection."""
        gate, e = self.cfg.gate_chi2, self.est
        if not unconfirmed or self.cfg.track_confirm <= 0 or \
                e.n_used < self.cfg.track_confirm:
            return []
        if any(self.mahalanobis2(z, R) < gate for z, R, *_ in detections):
            return []
        return [d for d in unconfirmed if self.mahalanobis2(d[0], d[1]) < gate
                and self.prior_d2(d[0], d[1]) < gate]

    def _prior_rival(self, detections: list, k: int | None) -> bool:
        """For a named target: a detection the track does not take (not ``k``, or ``k`` when
        the track's gate rejects it) inside the target's prior gate whose prior d^2 is
        ``identity_margin`` below the track's own: the track may follow a neighbour that
        started it while the target was not seen (second-pallet fault, seed 125: a pallet
        1.2 m beside the target, at prior d^2 11.7, started the track; the target, seen from
        then on at prior d^2 3, was gated out, and the forks went into the neighbour). From
        the second such scan on, every scan is ambiguous: the controller stops and refuses
        (never a switch of the track, which a neighbour seen better must not cause)."""
        c = self.cfg
        if c.identity_margin <= 0.0 or self.est.n_used == 0 or self.prior_rivals >= 2:
            return self.prior_rivals >= 2
        track = self._track_prior_d2()
        for j, (z, R, *_) in enumerate(detections):
            if j == k and self.mahalanobis2(z, R) < c.gate_chi2:
                continue  # the one the track takes
            d2 = self.prior_d2(z, R)
            if d2 < c.gate_chi2 and d2 + c.identity_margin < track:
                self.prior_rivals += 1
                break
        return self.prior_rivals >= 2

    def _track_prior_d2(self) -> float:
        """The track's d^2 to the target's prior (both covariances)."""
        nu = self.est.mean - self.prior_mean
        nu[2] = float(wrap_angle(nu[2]))
        return float(nu @ np.linalg.solve(self.prior_cov + self.est.cov, nu))

    def _rival(self, detections: list, k: int | None) -> bool:
        """For an acquired "nearest pallet": a detection (not the target's ``k``, outside the
        prior's gate) of a pallet less than ``nearest_margin`` farther from where the target
        was chosen than the target was: a pallet not seen then (at range) may be the nearest.
        From its second such detection on, every scan is ambiguous (the controller stops)."""
        p0, d0 = self.acquired_from
        for j, (z, R, *_) in enumerate(detections):
            if j != k and self.prior_d2(z, R) > self.cfg.gate_chi2 and \
                    np.hypot(*(np.asarray(z[:2]) - p0)) < d0 + self.cfg.nearest_margin:
                self.rival_hits += 1
                break
        return self.rival_hits >= 2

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
        # every detection fused must lie inside the target's prior gate too (the prior with
        # the odometry drift since), as a re-start's must: the track's own covariance also
        # grows with the unobserved drift rate, and a pallet beside an unseen target must not
        # become the target through it (bench row2 seed 86 at the first detection; the
        # second-pallet fault, seeds 10 and 15, after a back-off)
        off_prior = self.prior_d2(z, R) > self.cfg.gate_chi2
        if not np.isfinite(d2) or d2 > self.cfg.gate_chi2 or off_prior:
            self.est.n_rejected += 1
            self.rejected_in_row += 1
            self.est.history.append((t, *np.asarray(z, dtype=float), False))
            if self.rejected_in_row >= self.cfg.reinit_after and \
                    self.prior_d2(z, R) < self.cfg.gate_chi2:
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
        self.est.reinits += 1


class PalletFilterSystem(LeafSystem):
    """Input ports ``detections`` (abstract PerceptionOutput) and ``estimated_state`` (11, in
    O); output ``pallet_estimate`` (abstract PalletEstimate). Periodic unrestricted update at
    ``period`` s with ``offset`` (after the perception's). The filter (belief, drift rate,
    counters) and the last odometry position and detection stamp are abstract state: a fresh
    Context starts from the prior."""

    def __init__(self, prior: Pose2 | None, cfg: FilterConfig, period: float, offset: float,
                 prior_sd: tuple[float, float] | None = None, tip_x: float = 0.0):
        """``tip_x``: m ahead of the truck's reference point, the point "the nearest pallet"
        is nearest to (the fork tips)."""
        super().__init__()
        self.tip_x = float(tip_x)
        self.set_name("pallet_filter")
        self.prototype = PalletPoseFilter(prior, cfg, prior_sd)
        self._det_port = self.DeclareAbstractInputPort("detections",
                                                       AbstractValue.Make(PerceptionOutput()))
        self._z_port = self.DeclareVectorInputPort("estimated_state", NX)
        self._filter = self.DeclareAbstractState(AbstractValue.Make(self.prototype.copy()))
        self._last = self.DeclareAbstractState(AbstractValue.Make(
            {"stamp": -np.inf, "p": None, "t": None}))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, offset, self._update)
        self._est_port = self.DeclareAbstractOutputPort(
            "pallet_estimate", lambda: AbstractValue.Make(self.prototype.est),
            self._calc_estimate, {self.abstract_state_ticket(self._filter)})

    def filter_of(self, context) -> PalletPoseFilter:
        """The filter in this system's ``context``."""
        return context.get_abstract_state(int(self._filter)).get_value()

    def _calc_estimate(self, context, out) -> None:
        e = self.filter_of(context).est
        out.set_value(replace(e, mean=e.mean.copy(), cov=e.cov.copy()))  # (history shared)

    def _update(self, context, state) -> None:
        z = self._z_port.Eval(context)
        p = np.array([z[X], z[Y]])
        t = float(context.get_time())
        filt = self.filter_of(context).copy()
        last = dict(context.get_abstract_state(int(self._last)).get_value())
        if last["p"] is not None:
            filt.predict(float(np.hypot(*(p - last["p"]))), t - last["t"], p)
        last["p"], last["t"] = p, t
        det: PerceptionOutput = self._det_port.Eval(context)
        if det.stamp > last["stamp"]:
            last["stamp"] = det.stamp
            tip = p + self.tip_x * np.array([np.cos(z[PSI]), np.sin(z[PSI])])
            filt.step(det.detections, det.stamp, tip, det.unconfirmed)
        state.get_mutable_abstract_state(int(self._filter)).set_value(filt)
        state.get_mutable_abstract_state(int(self._last)).set_value(last)
