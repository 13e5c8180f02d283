"""Odometry with realistic drift: the controller's state estimate in the odometry frame O.

The front load wheels give the forward speed (with a scale error and noise), a gyro the yaw
rate (with a bias and noise), the steer encoder delta and its rate. The pose of V integrates
the velocity of V's origin, (u, -r L) in V (the front-axle midpoint does not slide sideways),
at ``rate_hz``. O coincides with W at the start (the estimate starts at the true pose); the
drift grows with distance and time. The estimated 11-state fills v, r and the tire forces from
steady rolling (what the controller's model predicts for the measured u, r, delta).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from docking.dynamics import DELTA, FYFL, FYR, NU, NX, PSI, VDELTA, R, U, V, VehicleParams, X, Y
from docking.dynamics import steady_tire_forces as _steady
from models.frames import Pose2
from sim.closed_loop.config import OdometryConfig
from sim.closed_loop.noise import RngState

# discrete state layout
OX, OY, OPSI, OU, OR, ODELTA, OVDELTA, ODIST = range(8)


class OdometrySystem(LeafSystem):
    """Input port ``plant_state`` (11, true); output ports ``estimated_state`` (11, in O) and
    ``X_OV`` (3: x, y, yaw); periodic discrete update at ``cfg.rate_hz``.

    ``params`` are the controller's (nominal) parameters: wheelbase for the kinematics, tire
    data for the steady tire forces of the estimate."""

    def __init__(self, params: VehicleParams, cfg: OdometryConfig, X_OV0: np.ndarray,
                 seed: int = 0, faults=None):
        """``faults``: a :class:`sim.closed_loop.faults.FaultPlan` (wheel slip, pose jump)."""
        super().__init__()
        self.set_name("odometry")
        self.params, self.cfg, self.faults = params, cfg, faults
        self.dt = 1.0 / cfg.rate_hz
        self._z_port = self.DeclareVectorInputPort("plant_state", NX)
        x0 = np.zeros(8)
        x0[[OX, OY, OPSI]] = X_OV0
        self._x = self.DeclareDiscreteState(x0)
        # the noise generator is state too: a fresh Context starts from the seed
        self._rng = self.DeclareAbstractState(AbstractValue.Make(
            RngState.seeded([seed, 0x0D0])))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.dt, 0.0, self._update)
        self.DeclareVectorOutputPort("estimated_state", NX, self._calc_state,
                                     {self.discrete_state_ticket(self._x)})
        self.DeclareVectorOutputPort("X_OV", 3, self._calc_pose,
                                     {self.discrete_state_ticket(self._x)})

    def _update(self, context, state) -> None:
        z = self._z_port.Eval(context)
        c = self.cfg
        rng = context.get_abstract_state(int(self._rng)).get_value().generator()
        s = np.array(context.get_discrete_state(self._x).value(), dtype=float)
        t = float(context.get_time())
        slip = 1.0 if self.faults is None else self.faults.speed_factor(t)
        u = z[U] * (1.0 + c.speed_scale_error) * slip + c.speed_noise * rng.standard_normal()
        r = z[R] + c.yaw_rate_bias + c.yaw_rate_noise * rng.standard_normal()
        v = -r * self.params.wheelbase
        psi_mid = s[OPSI] + 0.5 * self.dt * r
        cp, sp = np.cos(psi_mid), np.sin(psi_mid)
        s[OX] += self.dt * (u * cp - v * sp)
        s[OY] += self.dt * (u * sp + v * cp)
        s[OPSI] += self.dt * r
        s[OU], s[OR] = u, r
        s[ODELTA] = z[DELTA] + c.steer_noise * rng.standard_normal()
        s[OVDELTA] = z[VDELTA]
        s[ODIST] += self.dt * abs(u)
        jump = None if self.faults is None else self.faults.jump_between(t, t + self.dt)
        if jump is not None:  # the odometry pose jumps (by jump, in V)
            s[[OX, OY, OPSI]] = (Pose2(s[OX], s[OY], s[OPSI]) @ jump).to_array()
        state.get_mutable_discrete_state().get_mutable_vector(int(self._x)).SetFromVector(s)
        state.get_mutable_abstract_state(int(self._rng)).set_value(RngState.of(rng))

    def _calc_state(self, context, out: BasicVector) -> None:
        s = context.get_discrete_state(self._x).value()
        out.SetFromVector(estimate_from_odometry(s, self.params))

    def _calc_pose(self, context, out: BasicVector) -> None:
        s = context.get_discrete_state(self._x).value()
        out.SetFromVector(np.array([s[OX], s[OY], s[OPSI]]))


def estimate_from_odometry(s: np.ndarray, params: VehicleParams) -> np.ndarray:
    """The 11-state estimate from the odometry state (steady rolling for v and tire forces)."""
    z = np.zeros(NX)
    z[X], z[Y], z[PSI] = s[OX], s[OY], s[OPSI]
    z[U], z[R] = s[OU], s[OR]
    z[V] = -s[OR] * params.wheelbase
    z[DELTA], z[VDELTA] = s[ODELTA], s[OVDELTA]
    z[FYR:FYFL + 1] = _steady(z, np.zeros(NU), params)
    return z
