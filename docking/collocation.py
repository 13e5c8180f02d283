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
    PSI,
    VehicleParams,
    dynamics_components,
    travel_rate,
    vehicle_dynamics,
)
from docking.scalar import Jet

NZ = NX + 1  # collocation state: the vehicle state and the travelled distance s
NY = NX + NU  # arguments of f: 11 states and 2 inputs
NKV = NZ + NU  # variables of one knot: z (12) and w (2)
# position of the 13 arguments of f among the 14 knot variables (s, index 11, is not one)
Y_IN_KNOT = np.r_[np.arange(NX), NZ + np.arange(NU)]
_FD_STEP = 1e-6  # relative forward-difference step of the contracted Hessians
_HESS_DIRS = np.r_[np.arange(PSI, DELTA + 1), NX + FX]  # psi ... delta, fx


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
        out = {"d": d, "f": f, "A": A, "fc": fc, "Ac": Ac, "T": T,
               "y": np.concatenate([z[:, :NX], w], axis=1),
               "yc": np.concatenate([zc[:, :NX], wc], axis=1)}
        n = z.shape[0] - 1  # segments given (all N, or a chunk of them)
        # yc = (zc[:11], wc) as a function of y_k and y_k+1: Jc0, Jc1 (N, 13, 13)
        eye = np.eye(NY)
        Jc0 = np.broadcast_to(0.5 * eye, (n, NY, NY)).copy()
        Jc1 = Jc0.copy()
        Jc0[:, :NX, :] += a * A[:-1, :NX, :]
        Jc1[:, :NX, :] -= a * A[1:, :NX, :]
        vT = np.zeros((n, NY))  # dyc/dT
        vT[:, :NX] = (h / 8.0) * (f[:-1, :NX] - f[1:, :NX])
        D0 = np.zeros((n, NZ, NKV))
        D1 = np.zeros((n, NZ, NKV))
        D0[:, :, Y_IN_KNOT] = -b * (A[:-1] + 4.0 * Ac @ Jc0)
        D1[:, :, Y_IN_KNOT] = -b * (A[1:] + 4.0 * Ac @ Jc1)
        D0[:, :, :NZ] -= np.eye(NZ)
        D1[:, :, :NZ] += np.eye(NZ)
        DT = -(h / 6.0) * (f[:-1] + 4.0 * fc + f[1:]) - 4.0 * b * np.einsum("kij,kj->ki", Ac, vT)
        out.update(D0=D0, D1=D1, DT=DT, Jc0=Jc0, Jc1=Jc1, vT=vT)
        return out

    def lagrangian_hessian(self, ev: dict, lam: np.ndarray):
        """Hessian of sum_k lam_k' d_k (physical), from an :meth:`evaluate` result with ``jac``.

        Returns ``Hkk`` (N+1, 14, 14) the knot diagonal blocks, ``Hk1`` (N, 14, 14) the blocks
        (knot k, knot k+1), ``HkT`` (N+1, 14) the cross terms with T and ``HTT`` (float)."""
        n, h, p = self.N, self.h, self.params
        T, A, Ac = ev["T"], ev["A"], ev["Ac"]
        Jc0, Jc1, vT = ev["Jc0"], ev["Jc1"], ev["vT"]
        a, b = T * h / 8.0, T * h / 6.0
        bp, ap = h / 6.0, h / 8.0  # db/dT, da/dT
        gphi = np.einsum("kij,ki->kj", Ac, lam)  # grad of lam' f at the midpoints (N, 13)
        gpad = np.zeros((n, NZ))
        gpad[:, :NX] = gphi[:, :NX]
        # knot weights: -b lam from the f_k terms, +-4ab g through zc's dependence on f_k, f_k+1
        omega = np.zeros((n + 1, NZ))
        omega[:-1] += -b * lam - 4.0 * a * b * gpad
        omega[1:] += -b * lam + 4.0 * a * b * gpad
        y = np.concatenate([ev["y"], ev["yc"]], axis=0)
        Hall = contracted_hessian(y, np.concatenate([omega, -4.0 * b * lam], axis=0), p)
        Hy = Hall[:n + 1]
        Mc = Hall[n + 1:]  # Hessian of -4 b lam' f(yc) in yc
        Jc0t, Jc1t = Jc0.transpose(0, 2, 1), Jc1.transpose(0, 2, 1)
        H00 = Jc0t @ Mc @ Jc0
        H01 = Jc0t @ Mc @ Jc1
        H11 = Jc1t @ Mc @ Jc1
        Hy[:-1] += H00
        Hy[1:] += H11
        Hkk = np.zeros((n + 1, NKV, NKV))
        Hkk[:, Y_IN_KNOT[:, None], Y_IN_KNOT[None, :]] = Hy
        Hk1 = np.zeros((n, NKV, NKV))
        Hk1[:, Y_IN_KNOT[:, None], Y_IN_KNOT[None, :]] = H01
        # cross terms with T
        Mv = np.einsum("kij,kj->ki", Mc, vT)
        lamA0 = np.einsum("ki,kij->kj", lam, A[:-1])
        lamA1 = np.einsum("ki,kij->kj", lam, A[1:])
        gA0 = np.einsum("ki,kij->kj", gphi[:, :NX], A[:-1, :NX, :])
        gA1 = np.einsum("ki,kij->kj", gphi[:, :NX], A[1:, :NX, :])
        t0 = (-bp * lamA0 - 4.0 * bp * np.einsum("kji,kj->ki", Jc0, gphi)
              - 4.0 * b * ap * gA0 + np.einsum("kji,kj->ki", Jc0, Mv))
        t1 = (-bp * lamA1 - 4.0 * bp * np.einsum("kji,kj->ki", Jc1, gphi)
              + 4.0 * b * ap * gA1 + np.einsum("kji,kj->ki", Jc1, Mv))
        HkT = np.zeros((n + 1, NKV))
        HkT[:-1, Y_IN_KNOT] += t0
        HkT[1:, Y_IN_KNOT] += t1
        HTT = float(np.sum(-8.0 * bp * np.einsum("ki,ki->k", gphi, vT)
                           + np.einsum("ki,ki->k", vT, Mv)))
        return Hkk, Hk1, HkT, HTT


__all__ = ["NKV", "NY", "NZ", "HermiteSimpson", "contracted_hessian", "contracted_hessian_fd",
           "f_and_jac", "f_and_jac_jet", "f_values", "hs_defect", "hs_midpoint", "rk4_foh",
           "rk4_foh_numpy"]
