"""Planar dynamics of the three-wheel rear-steered forklift (derivation: docs/vehicle_model.md).

State z (11), SI units, pose in a fixed reference frame R (the start frame V0 in docking):

====  ========  =====  ==========================================================
 i    name      unit   meaning
====  ========  =====  ==========================================================
 0    x         m      position of the rear wheel centre (origin of V) in R
 1    y         m
 2    psi       rad    yaw of V in R, counter-clockwise
 3    u         m/s    velocity of V's origin along x_V (forward)
 4    v         m/s    velocity of V's origin along y_V (left)
 5    r         rad/s  yaw rate
 6    fy_r      N      lateral force of the rear tire (wheel frame, left positive)
 7    fy_fr     N      lateral force of the front-right tire (along y_V)
 8    fy_fl     N      lateral force of the front-left tire
 9    delta     rad    rear-wheel steer angle, positive turns the wheel left
10    v_delta   rad/s  steer rate
====  ========  =====  ==========================================================

Input w (2): ``v_delta_cmd`` (rad/s), the steer-rate command of the paper's lag
``tau_delta dv_delta/dt + v_delta = v_delta_cmd``, and ``fx`` (N), the total drive force of the
two front wheels (split equally), positive forward.

:func:`vehicle_dynamics` is written once against :func:`docking.scalar.ops` and therefore works
for float, numpy arrays of shape (11, P) (P points at once), ``AutoDiffXd``,
``pydrake.symbolic.Expression`` and :class:`docking.scalar.Jet`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from pydrake.symbolic import Expression, Variable
from pydrake.systems.framework import ContinuousStateIndex, LeafSystem

from docking.scalar import ops_for
from models.vehicle import GRAVITY, VehicleSpec

NX = 11
NU = 2
NZ = NX + 1  # the OCP's collocation state: the vehicle state and the travelled distance s
NY = NX + NU  # arguments of the vehicle equations f: the 11 states and the 2 inputs
X, Y, PSI, U, V, R, FYR, FYFR, FYFL, DELTA, VDELTA = range(NX)
VDCMD, FX = range(NU)
STATE_NAMES = ("x", "y", "psi", "u", "v", "r", "fy_r", "fy_fr", "fy_fl", "delta", "v_delta")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s", "N", "N", "N", "rad", "rad/s")
INPUT_NAMES = ("v_delta_cmd", "fx")
INPUT_UNITS = ("rad/s", "N")


@dataclass(frozen=True)
class VehicleParams:
    """The numbers the equations use, taken from a :class:`models.vehicle.VehicleSpec`."""

    m: float  # kg
    iz: float  # kg m^2 about the CoM
    xg: float  # m, CoM ahead of the rear wheel
    hg: float  # m, CoM height
    wheelbase: float  # m
    track: float  # m, front track
    tau_delta: float  # s
    B: float
    C: float
    mu: float
    E: float
    sigma: float  # m, relaxation length
    eps_v: float = 0.05  # m/s, low-speed regularization of slip angles and relaxation rates
    g: float = GRAVITY

    @staticmethod
    def from_spec(spec: VehicleSpec, eps_v: float = 0.05) -> VehicleParams:
        t = spec.tires
        return VehicleParams(
            m=spec.mass, iz=spec.yaw_inertia, xg=spec.com_x, hg=spec.com_height,
            wheelbase=spec.wheelbase, track=spec.front_track, tau_delta=spec.tau_delta,
            B=t.B, C=t.C, mu=t.mu, E=t.E, sigma=t.relaxation_length, eps_v=eps_v)

    def as_dict(self) -> dict:
        return asdict(self)


def magic_formula(alpha, fz, p: VehicleParams):
    """Steady-state lateral tire force (N), Pacejka: D sin(C atan(B a - E (B a - atan(B a))))
    with D = mu * fz; ``alpha`` slip angle (rad), ``fz`` normal load (N). Scalar-generic."""
    m = ops_for(alpha, fz)
    ba = p.B * alpha
    return p.mu * fz * m.sin(p.C * m.atan(ba - p.E * (ba - m.atan(ba))))


def _regularized_speed(vx, p: VehicleParams, m):
    """sqrt(vx^2 + eps^2): |vx| away from standstill, smooth and > 0 at standstill."""
    return m.sqrt(vx * vx + p.eps_v * p.eps_v)


def wheel_kinematics(z, p: VehicleParams):
    """Slip angles (rad) and regularized rolling speeds (m/s) of the rear, front-right and
    front-left wheels: ((a_r, a_fr, a_fl), (s_r, s_fr, s_fl)). Scalar-generic."""
    u, v, r, delta = z[U], z[V], z[R], z[DELTA]
    m = ops_for(u, v, r, delta)
    c, s = m.cos(delta), m.sin(delta)
    # rear wheel at V's origin: velocity (u, v) rotated into the wheel frame
    vx_r = u * c + v * s
    vy_r = v * c - u * s
    # front wheels at (L, -+t/2): velocity (u -+ ... , v + r L) with omega x p = (-r p_y, r p_x)
    half = 0.5 * p.track
    vx_fr = u + r * half
    vx_fl = u - r * half
    vy_f = v + r * p.wheelbase
    s_r = _regularized_speed(vx_r, p, m)
    s_fr = _regularized_speed(vx_fr, p, m)
    s_fl = _regularized_speed(vx_fl, p, m)
    # slip angle a = -atan(vy / |vx|), regularized: the force opposes the lateral sliding in
    # both travel directions and there is no 0/0 at standstill
    a_r = -m.atan(vy_r / s_r)
    a_fr = -m.atan(vy_f / s_fr)
    a_fl = -m.atan(vy_f / s_fl)
    return (a_r, a_fr, a_fl), (s_r, s_fr, s_fl)


def normal_loads(z, w, p: VehicleParams):
    """Normal loads (N) of the rear, front-right and front-left wheels: static split plus the
    quasi-static longitudinal transfer (a_x ~ fx/m) and lateral transfer on the front pair
    (a_y ~ u r). Scalar-generic."""
    wgt = p.m * p.g
    fz_f0 = wgt * p.xg / p.wheelbase
    dlong = p.m * p.hg / p.wheelbase * (w[FX] / p.m)
    dlat = p.m * p.hg / p.track * (z[U] * z[R])
    fz_r = (wgt - fz_f0) + dlong
    fz_f = fz_f0 - dlong
    return fz_r, 0.5 * fz_f + dlat, 0.5 * fz_f - dlat


def steady_tire_forces(z, w, p: VehicleParams):
    """Magic-formula (relaxed, steady-state) lateral forces (N) of the three tires."""
    (a_r, a_fr, a_fl), _ = wheel_kinematics(z, p)
    fz_r, fz_fr, fz_fl = normal_loads(z, w, p)
    return magic_formula(a_r, fz_r, p), magic_formula(a_fr, fz_fr, p), \
        magic_formula(a_fl, fz_fl, p)


def dynamics_components(z, w, p: VehicleParams) -> list:
    """The 11 components of dz/dt for one state (indexable of 11 scalars or rows) and input."""
    psi, u, v, r = z[PSI], z[U], z[V], z[R]
    fyr, fyfr, fyfl, delta, vdelta = z[FYR], z[FYFR], z[FYFL], z[DELTA], z[VDELTA]
    m = ops_for(psi, u, v, r, fyr, delta, w[FX])
    c, s = m.cos(delta), m.sin(delta)
    cp, sp = m.cos(psi), m.sin(psi)
    (a_r, a_fr, a_fl), (s_r, s_fr, s_fl) = wheel_kinematics(z, p)
    fz_r, fz_fr, fz_fl = normal_loads(z, w, p)
    # first-order relaxation towards the magic formula: dF/dt = |vx| / sigma (F_ss - F)
    dfyr = s_r / p.sigma * (magic_formula(a_r, fz_r, p) - fyr)
    dfyfr = s_fr / p.sigma * (magic_formula(a_fr, fz_fr, p) - fyfr)
    dfyfl = s_fl / p.sigma * (magic_formula(a_fl, fz_fl, p) - fyfl)
    # Newton-Euler about the CoM G = (xg, 0); (u, v) is the velocity of the rear wheel point
    fy_front = fyfr + fyfl
    sum_fx = w[FX] - fyr * s
    sum_fy = fyr * c + fy_front
    m_g = fy_front * (p.wheelbase - p.xg) - fyr * c * p.xg
    rdot = m_g / p.iz
    udot = sum_fx / p.m + r * v + r * r * p.xg
    vdot = sum_fy / p.m - r * u - p.xg * rdot
    return [
        u * cp - v * sp,
        u * sp + v * cp,
        r,
        udot,
        vdot,
        rdot,
        dfyr,
        dfyfr,
        dfyfl,
        vdelta,
        (w[VDCMD] - vdelta) / p.tau_delta,
    ]


def vehicle_dynamics(state, input, params: VehicleParams) -> np.ndarray:
    """dz/dt (11,) for state z (11,) and input w = (v_delta_cmd, fx) (2,).

    Works for float, AutoDiffXd and symbolic entries (object arrays) and, vectorized, for float
    arrays of shape (11, P) and (2, P) (returns (11, P)).
    """
    comps = dynamics_components(state, input, params)
    if isinstance(state, np.ndarray) and state.dtype != object and state.ndim == 2:
        return np.stack([np.broadcast_to(c, state.shape[1:]) for c in comps])
    try:
        return np.array(comps, dtype=float)
    except TypeError:
        return np.array([Expression(c) if isinstance(c, Variable) else c for c in comps],
                        dtype=object)


def travel_rate(z, p: VehicleParams, eps: float = 1e-3):
    """ds/dt (m/s) of the rear wheel, sqrt(u^2 + v^2 + eps^2) - eps, smooth at standstill."""
    m = ops_for(z[U], z[V])
    return m.sqrt(z[U] * z[U] + z[V] * z[V] + eps * eps) - eps


def kinematic_state(x: float, y: float, psi: float, u: float, delta: float,
                    p: VehicleParams) -> np.ndarray:
    """A consistent state for steady rolling without tire slip at steer delta: r = -u tan(delta)/L,
    v = -r L (the front-axle midpoint has no lateral velocity), tire forces from the formula."""
    r = -u * np.tan(delta) / p.wheelbase
    z = np.array([x, y, psi, u, -r * p.wheelbase, r, 0.0, 0.0, 0.0, delta, 0.0])
    z[FYR:FYFL + 1] = steady_tire_forces(z, np.zeros(NU), p)
    return z


class ForkliftPlant(LeafSystem):
    """Drake system of :func:`vehicle_dynamics` (double): input port ``command`` (v_delta_cmd rad/s,
    fx N), continuous state z (11), output port ``state``.

    ``compiled`` (default): dz/dt from the C kernel :mod:`docking.compiled` generates from
    :func:`dynamics_components` (the same equations, ~20x cheaper per evaluation than the
    Python scalar code); the Python evaluation when the kernel is unavailable (no C compiler,
    ``RLPF_DOCK_NO_COMPILE=1``) or ``compiled=False``. The two agree to rounding (test)."""

    def __init__(self, params: VehicleParams, compiled: bool = True):
        super().__init__()
        self.params = params
        self._kernel = None
        if compiled:
            from docking.compiled import kernels  # (imports this module: not at the top)

            k = kernels()
            if k is not None:
                import ctypes

                # the kernel's rlpf_f called on fixed buffers by raw pointer: numpy's
                # ndpointer checks and .ctypes lookups cost ~30 us a call, the evaluation
                # itself ~2 us. The buffers are scratch of one evaluation (written before
                # each call, read right after: no state; one simulation at a time per plant)
                self._kernel = ctypes.CDLL(str(k.path)).rlpf_f
                self._kernel.restype = None
                self._kernel.argtypes = [ctypes.c_long] + [ctypes.c_void_p] * 3
                self._prm = k.params_vector(params)
                self._y, self._f = np.zeros(NX + NU), np.zeros(NX + 1)  # (f: dz/dt, ds/dt)
                self._ptrs = (self._y.ctypes.data, self._prm.ctypes.data, self._f.ctypes.data)
        self.DeclareContinuousState(NX)
        self._command = self.DeclareVectorInputPort("command", NU)
        self.DeclareStateOutputPort("state", ContinuousStateIndex(0))

    @property
    def compiled(self) -> bool:
        """Whether dz/dt comes from the compiled kernel."""
        return self._kernel is not None

    def DoCalcTimeDerivatives(self, context, derivatives):
        z = context.get_continuous_state_vector().CopyToVector()
        w = self._command.Eval(context)
        if self._kernel is not None:
            self._y[:NX], self._y[NX:] = z, w
            self._kernel(1, *self._ptrs)
            dz = self._f[:NX]
        else:
            dz = vehicle_dynamics(z, w, self.params)
        derivatives.get_mutable_vector().SetFromVector(dz)


__all__ = [
    "ForkliftPlant", "VehicleParams", "dynamics_components", "kinematic_state",
    "magic_formula", "normal_loads", "steady_tire_forces", "travel_rate", "vehicle_dynamics",
    "wheel_kinematics",
]
