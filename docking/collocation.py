"""Hermite-Simpson collocation defects of the docking OCP with their first and second derivatives.

One implementation of the transcription, used by the Drake program (dense Jacobian chunks for
SNOPT/IPOPT, :mod:`docking.ocp`) and by the exact-Hessian interior point (sparse blocks,
:mod:`docking.ipm`). All quantities here are physical (SI); the callers scale.

Per segment k (zeta step h = 1/N, b = T h / 6, a = T h / 8), with the collocation state z (12:
the 11 vehicle states and the travelled distance s), input w (2) and f = dz/dt:

    zc = (z_k + z_k+1) / 2 + a (f_k - f_k+1),  wc = (w_k + w_k+1) / 2
    d_k = z_k+1 - z_k - b (f_k + 4 f(zc, wc) + f_k+1)

The knot variables of one knot are ordered (z (12), w (2)) = 14; f depends on y = (z[:11], w)
(13), not on s. First derivatives come from :class:`docking.scalar.Jet` (forward mode, exact).
The Hessian of the Lagrangian lambda' d is assembled by the chain rule from *contracted*
Hessians of f, H(y; omega) = d^2 (omega' f) / dy^2, at the knots and midpoints; those are forward
differences of the exact Jet gradients (relative error ~1e-6), one vectorized Jet evaluation of
all points and perturbations.
"""

from __future__ import annotations

import functools

import numpy as np

from docking import compiled
from docking.dynamics import (
    DELTA,
    FX,
    NU,
    NX,
    NY,
    NZ,
    PSI,
    VehicleParams,
    dynamics_components,
    travel_rate,
    vehicle_dynamics,
)
from docking.scalar import Jet
from models.jit import jit

NKV = NZ + NU  # variables of one knot: z (12) and w (2)
# position of the 13 arguments of f among the 14 knot variables (s, index 11, is not one)
Y_IN_KNOT = np.r_[np.arange(NX), NZ + np.arange(NU)]
_FD_STEP = 1e-6  # relative forward-difference step of the contracted Hessians
_HESS_DIRS = np.r_[np.arange(PSI, DELTA + 1), NX + FX]  # psi ... delta, fx
_jit = jit(always=True, error_model="numpy")


@functools.lru_cache(maxsize=64)
def _params_vector(params: VehicleParams) -> np.ndarray:
    v = compiled.Kernels.params_vector(params)
    v.flags.writeable = False
    return v


def f_and_jac(zk: np.ndarray, wk: np.ndarray, params: VehicleParams):
    """f (P, 12) = d(z, s)/dt at P points and its Jacobian (P, 12, 13) in y = (z[:11], w)."""
    k = compiled.kernels()
    if k is not None:
        return k.f_and_jac(np.concatenate([zk[:, :NX], wk], axis=1), _params_vector(params))
    return f_and_jac_jet(zk, wk, params)


def f_and_jac_jet(zk: np.ndarray, wk: np.ndarray, params: VehicleParams):
    """:func:`f_and_jac` by the Python Jet evaluation (the fallback, and its reference)."""
    P = zk.shape[0]
    seeds = Jet.seeds(np.concatenate([zk[:, :NX], wk], axis=1))
    comps = dynamics_components(seeds[:NX], seeds[NX:], params)
    comps.append(travel_rate(seeds[:NX], params))
    f = np.empty((P, NZ))
    A = np.empty((P, NZ, NY))
    for i, c in enumerate(comps):
        if isinstance(c, Jet):
            f[:, i] = c.v
            A[:, i, :] = c.g
        else:  # a constant component
            f[:, i] = c
            A[:, i, :] = 0.0
    return f, A


def f_values(zk: np.ndarray, wk: np.ndarray, params: VehicleParams) -> np.ndarray:
    """f (P, 12) = d(z, s)/dt at P points, plain floats (no derivatives)."""
    k = compiled.kernels()
    if k is not None:
        return k.f(np.concatenate([zk[:, :NX], wk], axis=1), _params_vector(params))
    zt, wt = zk[:, :NX].T, wk.T
    f = np.empty((zk.shape[0], NZ))
    f[:, :NX] = vehicle_dynamics(zt, wt, params).T
    f[:, NX] = travel_rate(zt, params)
    return f


def rk4_foh(z: np.ndarray, w0: np.ndarray, w1: np.ndarray, h: float, m: int,
            params: VehicleParams) -> np.ndarray:
    """The 11 vehicle states (P, 11) after m RK4 steps of h (s) from z (P, 11), the inputs
    linear from w0 to w1 (P, 2) over the m steps (every segment of a first-order-hold plan
    at once): the compiled kernels' loop, or :func:`rk4_foh_numpy` (bit-for-bit the same)."""
    k = compiled.kernels()
    if k is not None:
        return k.rk4_foh(z[:, :NX], w0, w1, h, m, _params_vector(params))
    return rk4_foh_numpy(z, w0, w1, h, m, params)


def rk4_foh_numpy(z: np.ndarray, w0: np.ndarray, w1: np.ndarray, h: float, m: int,
                  params: VehicleParams) -> np.ndarray:
    """:func:`rk4_foh` as a numpy loop over the m steps (the fallback, and its reference)."""
    z = np.array(z[:, :NX], dtype=float)

    def f(zz, ww):
        return f_values(zz, ww, params)[:, :NX]

    for i in range(m):
        wa = w0 + (w1 - w0) * (i / m)
        wm = w0 + (w1 - w0) * ((i + 0.5) / m)
        wb = w0 + (w1 - w0) * ((i + 1) / m)
        k1 = f(z, wa)
        k2 = f(z + 0.5 * h * k1, wm)
        k3 = f(z + 0.5 * h * k2, wm)
        k4 = f(z + h * k3, wb)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def contracted_hessian(y: np.ndarray, omega: np.ndarray, params: VehicleParams) -> np.ndarray:
    """H (P, 13, 13) = d^2 (omega' f) / dy^2 at the points y (P, 13) with weights omega (P, 12)."""
    k = compiled.kernels()
    if k is not None:
        return k.hessian(y, omega, _params_vector(params))
    return contracted_hessian_fd(y, omega, params)


def contracted_hessian_fd(y: np.ndarray, omega: np.ndarray,
                          params: VehicleParams) -> np.ndarray:
    """:func:`contracted_hessian` by forward differences of Jet gradients (the fallback).

    Only the 9 arguments f depends on nonlinearly matter (x and y do not enter f, v_delta and
    v_delta_cmd enter linearly: their rows and columns of H are zero). Forward differences of
    the exact Jet gradients in those 9 arguments, all points and directions in one Jet
    evaluation, symmetrized. (Second differences of the plain f were tried: faster, but
    ~3e-3 relative error.)"""
    P = y.shape[0]
    dirs = _HESS_DIRS
    nd = len(dirs)
    step = _FD_STEP * np.maximum(1.0, np.abs(y[:, dirs]))  # (P, nd)
    yp = np.repeat(y[:, None, :], nd + 1, axis=1)  # (P, nd + 1, 13): base + perturbed
    yp[:, 1 + np.arange(nd), dirs] += step
    yp = yp.reshape(-1, NY)
    args: list = list(yp.T)
    for i, jet in zip(dirs, Jet.seeds(yp[:, dirs]), strict=True):
        args[i] = jet
    comps = dynamics_components(args[:NX], args[NX:], params)
    comps.append(travel_rate(args[:NX], params))
    gw = np.zeros((yp.shape[0], nd))  # omega' (df/dy_dirs) at every point
    om = np.repeat(omega, nd + 1, axis=0)
    for i, comp in enumerate(comps):
        if isinstance(comp, Jet):
            gw += comp.g * om[:, i:i + 1]
    gw = gw.reshape(P, nd + 1, nd)
    Hd = (gw[:, 1:, :] - gw[:, :1, :]) / step[:, :, None]  # (P, nd, nd)
    H = np.zeros((P, NY, NY))
    H[:, dirs[:, None], dirs[None, :]] = 0.5 * (Hd + Hd.transpose(0, 2, 1))
    return H


def hs_midpoint(z0, z1, f0, f1, a):
    """Hermite-Simpson midpoint state zc = (z_k + z_k+1) / 2 + a (f_k - f_k+1), a = T h / 8
    (numpy rows or CasADi vectors: the one formula for every solver)."""
    return 0.5 * (z0 + z1) + a * (f0 - f1)


def hs_defect(z0, z1, f0, fc, f1, b):
    """Hermite-Simpson defect d_k = z_k+1 - z_k - b (f_k + 4 f_c + f_k+1), b = T h / 6."""
    return z1 - z0 - b * (f0 + 4.0 * fc + f1)


class HermiteSimpson:
    """Defects of N uniform segments in zeta and their derivatives, for one vehicle."""

    def __init__(self, N: int, params: VehicleParams):
        self.N = int(N)
        self.params = params
        self.h = 1.0 / self.N

    def evaluate(self, z: np.ndarray, w: np.ndarray, T: float, jac: bool = True) -> dict:
        """Defects d (n, 12) and, with ``jac``, the blocks dd_k/d(knot k) ``D0`` (n, 12, 14),
        dd_k/d(knot k+1) ``D1`` (n, 12, 14) and dd_k/dT ``DT`` (n, 12) of the n segments between
        the given knots z (n+1, 12), w (n+1, 2) (all N segments, or a consecutive chunk). The
        returned dict also keeps the intermediates the Lagrangian Hessian needs."""
        h, p = self.h, self.params
        a, b = T * h / 8.0, T * h / 6.0
        f, A = f_and_jac(z, w, p) if jac else (f_values(z, w, p), None)
        zc = hs_midpoint(z[:-1], z[1:], f[:-1], f[1:], a)
        wc = 0.5 * (w[:-1] + w[1:])
        fc, Ac = f_and_jac(zc, wc, p) if jac else (f_values(zc, wc, p), None)
        d = hs_defect(z[:-1], z[1:], f[:-1], fc, f[1:], b)
        if not jac:
            return {"d": d}
        n = z.shape[0] - 1  # segments given (all N, or a chunk of them)
        D0, D1 = np.empty((n, NZ, NKV)), np.empty((n, NZ, NKV))
        DT, vT = np.empty((n, NZ)), np.empty((n, NY))
        Jc0, Jc1 = np.empty((n, NY, NY)), np.empty((n, NY, NY))
        _defect_jacobians(f, A, fc, Ac, float(T), h, D0, D1, DT, Jc0, Jc1, vT)
        return {"d": d, "f": f, "A": A, "fc": fc, "Ac": Ac, "T": T,
                "y": np.concatenate([z[:, :NX], w], axis=1),
                "yc": np.concatenate([zc[:, :NX], wc], axis=1),
                "D0": D0, "D1": D1, "DT": DT, "Jc0": Jc0, "Jc1": Jc1, "vT": vT}

    def lagrangian_hessian(self, ev: dict, lam: np.ndarray):
        """Hessian of sum_k lam_k' d_k (physical), from an :meth:`evaluate` result with ``jac``.

        Returns ``Hkk`` (N+1, 14, 14) the knot diagonal blocks, ``Hk1`` (N, 14, 14) the blocks
        (knot k, knot k+1), ``HkT`` (N+1, 14) the cross terms with T and ``HTT`` (float)."""
        n, h = self.N, self.h
        lam = np.ascontiguousarray(lam, dtype=float)
        gphi = np.empty((n, NY))
        omega = np.empty((2 * n + 1, NZ))
        _hessian_weights(ev["Ac"], lam, float(ev["T"]), h, gphi, omega)
        y = np.concatenate([ev["y"], ev["yc"]], axis=0)
        Hall = contracted_hessian(y, omega, self.params)
        Hkk, Hk1 = np.empty((n + 1, NKV, NKV)), np.empty((n, NKV, NKV))
        HkT = np.empty((n + 1, NKV))
        HTT = _hessian_blocks(Hall, ev["A"], ev["Jc0"], ev["Jc1"], ev["vT"], lam, gphi,
                              float(ev["T"]), h, Hkk, Hk1, HkT)
        return Hkk, Hk1, HkT, HTT


# --- the chain rule of the defects' derivatives (compiled loops over the segments) --------------
@_jit
def _defect_jacobians(f, A, fc, Ac, T, h, D0, D1, DT, Jc0, Jc1, vT):
    """Fill D0, D1 (n, 12, 14), DT (n, 12) and the midpoint's Jacobians Jc0, Jc1 (n, 13, 13)
    (yc = (zc[:11], wc) in y_k, y_k+1) and vT = dyc/dT (n, 13), from f, A = df/dy at the knots
    (n+1) and fc, Ac at the midpoints (n) of segments of zeta step h (a = T h / 8, b = T h / 6):
    dd_k/dy_k = -b (A_k + 4 Ac_k Jc0_k) - [I 0], dd_k/dy_k+1 = -b (A_k+1 + 4 Ac_k Jc1_k) + [I 0],
    dd_k/dT = -(h / 6) (f_k + 4 fc_k + f_k+1) - 4 b Ac_k vT_k."""
    n = Ac.shape[0]
    a, b = T * h / 8.0, T * h / 6.0
    for k in range(n):
        for i in range(NY):
            for j in range(NY):
                e = 0.5 if i == j else 0.0
                if i < NX:
                    Jc0[k, i, j] = e + a * A[k, i, j]
                    Jc1[k, i, j] = e - a * A[k + 1, i, j]
                else:
                    Jc0[k, i, j] = e
                    Jc1[k, i, j] = e
            vT[k, i] = (h / 8.0) * (f[k, i] - f[k + 1, i]) if i < NX else 0.0
        for i in range(NZ):
            s_t = 0.0
            for q in range(NY):
                s_t += Ac[k, i, q] * vT[k, q]
            DT[k, i] = -(h / 6.0) * (f[k, i] + 4.0 * fc[k, i] + f[k + 1, i]) - 4.0 * b * s_t
            for j in range(NY):
                s0 = 0.0
                s1 = 0.0
                for q in range(NY):
                    s0 += Ac[k, i, q] * Jc0[k, q, j]
                    s1 += Ac[k, i, q] * Jc1[k, q, j]
                jk = j if j < NX else j + 1  # the knot variable of argument j
                D0[k, i, jk] = -b * (A[k, i, j] + 4.0 * s0)
                D1[k, i, jk] = -b * (A[k + 1, i, j] + 4.0 * s1)
            D0[k, i, NX] = 0.0  # (f does not depend on s)
            D1[k, i, NX] = 0.0
            D0[k, i, i] -= 1.0
            D1[k, i, i] += 1.0


@_jit
def _hessian_weights(Ac, lam, T, h, gphi, omega):
    """gphi (n, 13) = Ac_k' lam_k, the gradient of lam' f at the midpoints; omega (2n+1, 12)
    the weights of the contracted Hessians: at the knots -b lam -+ 4 a b gphi through zc's
    dependence on f_k, f_k+1 (both segments of a knot summed); at the midpoints -4 b lam."""
    n = Ac.shape[0]
    a, b = T * h / 8.0, T * h / 6.0
    omega[:] = 0.0
    for k in range(n):
        for j in range(NY):
            s = 0.0
            for i in range(NZ):
                s += Ac[k, i, j] * lam[k, i]
            gphi[k, j] = s
        for i in range(NZ):
            g = 4.0 * a * b * gphi[k, i] if i < NX else 0.0
            omega[k, i] += -b * lam[k, i] - g
            omega[k + 1, i] += -b * lam[k, i] + g
            omega[n + 1 + k, i] = -4.0 * b * lam[k, i]


@_jit
def _hessian_blocks(Hall, A, Jc0, Jc1, vT, lam, gphi, T, h, Hkk, Hk1, HkT):
    """The knot blocks Hkk (n+1, 14, 14), the (k, k+1) blocks Hk1 (n, 14, 14), the T cross
    terms HkT (n+1, 14); returns HTT. Hall (2n+1, 13, 13): the contracted Hessians at the
    knots, then Mc at the midpoints (of -4 b lam' f(yc)), chained through Jc0, Jc1 and vT."""
    Mv = np.empty((Jc0.shape[0], NY))
    _knot_blocks(Hall, Jc0, Jc1, vT, Hkk, Hk1, Mv)
    return _time_terms(A, Jc0, Jc1, vT, lam, gphi, Mv, T, h, HkT)


@_jit
def _knot_blocks(Hall, Jc0, Jc1, vT, Hkk, Hk1, Mv):
    """Hkk = the knots' Hessians + Jc0' Mc Jc0 (segment after) + Jc1' Mc Jc1 (segment
    before), Hk1 = Jc0' Mc Jc1, and Mv = Mc vT (n, 13) for :func:`_time_terms`."""
    n = Jc0.shape[0]
    Hkk[:] = 0.0
    MJ0 = np.empty((NY, NY))
    MJ1 = np.empty((NY, NY))
    for k in range(n + 1):
        for i in range(NY):
            for j in range(NY):
                Hkk[k, _knot(i), _knot(j)] = Hall[k, i, j]
    Hk1[:] = 0.0
    for k in range(n):
        Mc = Hall[n + 1 + k]
        for i in range(NY):
            mv = 0.0
            for j in range(NY):
                s0 = 0.0
                s1 = 0.0
                for q in range(NY):
                    s0 += Mc[i, q] * Jc0[k, q, j]
                    s1 += Mc[i, q] * Jc1[k, q, j]
                MJ0[i, j] = s0
                MJ1[i, j] = s1
                mv += Mc[i, j] * vT[k, j]
            Mv[k, i] = mv
        for i in range(NY):
            for j in range(NY):
                h00 = 0.0
                h01 = 0.0
                h11 = 0.0
                for q in range(NY):
                    h00 += Jc0[k, q, i] * MJ0[q, j]
                    h01 += Jc0[k, q, i] * MJ1[q, j]
                    h11 += Jc1[k, q, i] * MJ1[q, j]
                Hkk[k, _knot(i), _knot(j)] += h00
                Hkk[k + 1, _knot(i), _knot(j)] += h11
                Hk1[k, _knot(i), _knot(j)] = h01


@_jit
def _time_terms(A, Jc0, Jc1, vT, lam, gphi, Mv, T, h, HkT):
    """HkT (n+1, 14), the knots' cross terms with T (through b = T h / 6, a = T h / 8 and
    vT), and the returned HTT."""
    n = Jc0.shape[0]
    b = T * h / 6.0
    bp, ap = h / 6.0, h / 8.0  # db/dT, da/dT
    HkT[:] = 0.0
    htt = 0.0
    for k in range(n):
        for j in range(NY):
            la0 = 0.0
            la1 = 0.0
            for i in range(NZ):
                la0 += lam[k, i] * A[k, i, j]
                la1 += lam[k, i] * A[k + 1, i, j]
            ga0 = 0.0
            ga1 = 0.0
            jg0 = 0.0
            jg1 = 0.0
            jm0 = 0.0
            jm1 = 0.0
            for i in range(NY):
                if i < NX:
                    ga0 += gphi[k, i] * A[k, i, j]
                    ga1 += gphi[k, i] * A[k + 1, i, j]
                jg0 += Jc0[k, i, j] * gphi[k, i]
                jg1 += Jc1[k, i, j] * gphi[k, i]
                jm0 += Jc0[k, i, j] * Mv[k, i]
                jm1 += Jc1[k, i, j] * Mv[k, i]
            HkT[k, _knot(j)] += -bp * la0 - 4.0 * bp * jg0 - 4.0 * b * ap * ga0 + jm0
            HkT[k + 1, _knot(j)] += -bp * la1 - 4.0 * bp * jg1 + 4.0 * b * ap * ga1 + jm1
        for i in range(NY):
            htt += -8.0 * bp * gphi[k, i] * vT[k, i] + vT[k, i] * Mv[k, i]
    return htt


@_jit
def _knot(j):
    """The knot variable (0..13) of argument j (0..12) of f: s (11) is not one."""
    return j if j < NX else j + 1


__all__ = ["NKV", "NY", "NZ", "HermiteSimpson", "contracted_hessian", "contracted_hessian_fd",
           "f_and_jac", "f_and_jac_jet", "f_values", "hs_defect", "hs_midpoint", "rk4_foh",
           "rk4_foh_numpy"]
