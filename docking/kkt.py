"""Sparse LDL^T of the interior point's KKT matrix (numba), with its inertia.

The matrix K = [W + Sigma + delta_w I, J'; J, -delta_c I] of :mod:`docking.ipm` is symmetric and
quasi-definite once W + Sigma + delta_w I is positive definite on the null space of J; in the
stage order of the interior point (a stage's free variables before the rows they pivot, the
manoeuvre time T last) it is factored without pivoting as K = L D L' with 1 x 1 pivots (static
pivoting). Sylvester's law of inertia gives the inertia of K from the signs of D: the inertia
correction of Waechter and Biegler (2006, Sec. 3.1) reads it (n_+ = free variables, n_- = rows
is the correct inertia). T's row and column are the last of L: its pivot is the Schur complement
of the rest (the border of :class:`docking.ipm.BorderedBandedKkt`), so it needs no separate step.

Algorithm: the up-looking sparse LDL' (row k of L by a sparse triangular solve with the rows
above; Davis, "Algorithm 849: A concise sparse Cholesky factorization package", ACM TOMS 31,
2005). The symbolic part (elimination tree, the pattern of every row of L, where each entry is
stored) is computed once per sparsity pattern; the numeric part is a compiled loop over it.
Pattern entries are only those that can be nonzero (``keep``); a pivot that is not finite or
smaller than PIVOT_REL x the largest entry of its column of K is a failure (the caller raises
delta_w / delta_c), as is a solve whose residual stays above REFINE_TOL after REFINE_STEPS of
iterative refinement (as IPOPT refines its solves). The library peer on the same matrices is
LAPACK's banded LU with partial pivoting (``BorderedBandedKkt``; :func:`compare_factorizations`).

Compiled once per machine (numba ``cache=True``); without numba, or with ``RLPF_NO_JIT=1``,
:data:`ENABLED` is False and the interior point uses the banded LU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

PIVOT_REL = 1e-13  # |d_k| <= this x max |K[:, k]|: a (numerically) zero pivot
REFINE_TOL = 1e-10  # |K x - b| <= this x (|b| + |K| |x|) (inf-norms; IPOPT: residual_ratio_max)
REFINE_STEPS = 3  # iterative-refinement steps before a solve is declared a failure
ENABLED = os.environ.get("RLPF_NO_JIT", "") not in ("1", "true", "yes")

try:  # pragma: no cover - import guard
    import numba
except ImportError:  # pragma: no cover
    numba = None
    ENABLED = False


def _jit(f):
    """Compiled (cached on disk) when numba is there; else the plain Python loop (slow)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(f) if numba is not None else f


@_jit
def _assemble_band(slot, ends, vals, ab, bcol, colmax):
    """Lower band ab (nb, kl+1) (ab[j, i] = K[j+i, j]), the border column and the corner
    (returned) from the COO values (duplicates summed); slot[e]: flat band index, -2 - r for
    the border column's row r, -1 for the corner, below -1 - nb for entries not used (the
    upper triangle). colmax[j]: the largest |COO value| in row or column j of the band."""
    ab[:] = 0.0
    bcol[:] = 0.0
    colmax[:] = 0.0
    nb = bcol.shape[0]
    flat = ab.ravel()
    corner = 0.0
    for e in range(slot.shape[0]):
        s = slot[e]
        if s >= 0:
            flat[s] += vals[e]
            a = abs(vals[e])
            j = ends[e, 0]
            if a > colmax[j]:
                colmax[j] = a
            i = ends[e, 1]
            if a > colmax[i]:
                colmax[i] = a
        elif s == -1:
            corner += vals[e]
        elif s >= -1 - nb:
            bcol[-2 - s] += vals[e]
    return corner


@_jit
def _band_ldl(ab, kl, d, last, colmax, pivot_rel, lj):
    """In-place L D L' of the lower band (no pivoting): ab[j, 1:] becomes column j of L,
    d the pivots, last[j] the offset of column j's last nonzero (lj: work, kl+1). Returns -1
    or the first column whose pivot is not finite or below pivot_rel x colmax[j]."""
    nb = ab.shape[0]
    for j in range(nb):
        dj = ab[j, 0]
        if not (abs(dj) > pivot_rel * colmax[j]) or not np.isfinite(dj):
            return j
        d[j] = dj
        lo = 0
        for i in range(1, min(kl, nb - 1 - j) + 1):
            if ab[j, i] != 0.0:
                lo = i
        last[j] = lo
        inv = 1.0 / dj
        for i in range(1, lo + 1):
            lj[i] = ab[j, i] * inv
            ab[j, i] = lj[i]
        for k in range(1, lo + 1):  # rank-1 update of the columns j+1 .. j+lo
            lk = lj[k]
            if lk != 0.0:
                f = lk * dj
                for i in range(k, lo + 1):
                    ab[j + k, i - k] -= lj[i] * f
    return -1


@_jit
def _band_solve(ab, d, last, b):
    """x of L D L' x = b for the factored band (b overwritten with x)."""
    nb = ab.shape[0]
    for j in range(nb):
        bj = b[j]
        if bj != 0.0:
            for i in range(1, last[j] + 1):
                b[j + i] -= ab[j, i] * bj
    for j in range(nb):
        b[j] /= d[j]
    for j in range(nb - 1, -1, -1):
        s = b[j]
        for i in range(1, last[j] + 1):
            s -= ab[j, i] * b[j + i]
        b[j] = s


@_jit
def _residual(ab, kl, bcol, corner, x, b, r):
    """r = b - K x for K of the band ab (unfactored copy), border column bcol and corner, all
    in the elimination order; returns (|r|_inf, max row sum of |K| x |x|_inf)."""
    nb = ab.shape[0]
    r[:] = b
    kabs = np.zeros(nb + 1)
    xb = x[nb]
    for j in range(nb):
        xj = x[j]
        s = ab[j, 0] * xj + bcol[j] * xb
        kabs[j] += abs(ab[j, 0]) + abs(bcol[j])
        for i in range(1, min(kl, nb - 1 - j) + 1):
            a = ab[j, i]
            if a != 0.0:
                r[j + i] -= a * xj
                s += a * x[j + i]
                kabs[j + i] += abs(a)
                kabs[j] += abs(a)
        r[j] -= s
        r[nb] -= bcol[j] * xj
        kabs[nb] += abs(bcol[j])
    r[nb] -= corner * xb
    kabs[nb] += abs(corner)
    return np.max(np.abs(r)), np.max(kabs) * np.max(np.abs(x))


@dataclass
class Inertia:
    """Numbers of positive, negative and zero (failed) pivots of the last factorization."""

    pos: int
    neg: int
    zero: int


class BandLdlKkt:
    """L D L' of a symmetric matrix given by COO entries (both triangles; duplicates summed)
    that is banded in the elimination order ``order`` except for its last unknown (the
    border, T): the band by :func:`_band_ldl`, the border by its Schur complement, which is
    the last pivot. Built once per sparsity pattern; :meth:`factor` takes the values."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, order: np.ndarray):
        n = len(order)
        inv = np.empty(n, dtype=np.int64)
        inv[order] = np.arange(n)
        r, c = inv[rows], inv[cols]
        nb = n - 1
        lower = r >= c
        band = lower & (r < nb)
        self.kl = int(np.max(r[band] - c[band])) if np.any(band) else 0
        slot = np.full(len(rows), -3 - nb, dtype=np.int64)  # not used: the upper triangle
        slot[band] = c[band] * (self.kl + 1) + (r[band] - c[band])
        self._ends = np.stack([c, r], axis=1).astype(np.int64)
        col = lower & (r == nb) & (c < nb)  # border row = border column (symmetric)
        slot[col] = -2 - c[col]
        slot[lower & (r == nb) & (c == nb)] = -1
        self.size, self.order, self.inv, self._slot = n, np.asarray(order, np.int64), inv, slot
        self.ab = np.zeros((nb, self.kl + 1))
        self._ab0 = np.zeros_like(self.ab)
        self._corner = 0.0
        self.bcol, self.x2 = np.zeros(nb), np.zeros(nb)
        self.d, self.last = np.zeros(nb), np.zeros(nb, np.int64)
        self._colmax = np.zeros(nb)
        self._lj = np.zeros(self.kl + 1)
        self.schur = 0.0
        self.inertia = Inertia(0, 0, n)

    def factor(self, vals: np.ndarray) -> bool:
        """Factor K(vals); False when a pivot is (numerically) zero (``inertia.zero`` = 1)."""
        vals = np.ascontiguousarray(vals, dtype=float)
        corner = _assemble_band(self._slot, self._ends, vals, self.ab, self.bcol, self._colmax)
        self._ab0[:] = self.ab  # for the residuals of iterative refinement
        self._corner = corner
        bad = _band_ldl(self.ab, self.kl, self.d, self.last, self._colmax, PIVOT_REL,
                        self._lj)
        self.inertia = Inertia(0, 0, 1)
        if bad >= 0:
            return False
        self.x2[:] = self.bcol
        _band_solve(self.ab, self.d, self.last, self.x2)
        self.schur = corner - float(self.bcol @ self.x2)
        scale = max(abs(corner), float(np.max(np.abs(self.bcol), initial=0.0)))
        if not (abs(self.schur) > PIVOT_REL * scale) or not np.isfinite(self.schur):
            return False
        npos = int(np.count_nonzero(self.d > 0.0)) + (self.schur > 0.0)
        self.inertia = Inertia(npos, self.size - npos, 0)
        return True

    def _solve_permuted(self, rp: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(rp, dtype=float).copy()
        x1 = x[:-1]
        _band_solve(self.ab, self.d, self.last, x1)
        xb = (x[-1] - float(self.bcol @ x1)) / self.schur
        x1 -= self.x2 * xb
        x[-1] = xb
        return x

    def solve(self, rhs: np.ndarray, refine: bool = False) -> np.ndarray:
        """Solution in the caller's (unordered) indexing; with ``refine`` iterative refinement
        until the residual test holds (non-finite values when it does not)."""
        bp = np.ascontiguousarray(rhs[self.order], dtype=float)
        xp = self._solve_permuted(bp)
        if refine:
            xp = self._refine(bp, xp)
        out = np.empty(self.size)
        out[self.order] = xp
        return out

    def _refine(self, bp: np.ndarray, xp: np.ndarray) -> np.ndarray:
        """Iterative refinement of xp against K(vals) (both in the elimination order)."""
        r = np.empty(self.size)
        bnorm = float(np.max(np.abs(bp), initial=0.0))
        for _ in range(REFINE_STEPS + 1):
            res, scale = _residual(self._ab0, self.kl, self.bcol, self._corner, xp, bp, r)
            if res <= REFINE_TOL * (bnorm + scale):
                return xp
            xp = xp + self._solve_permuted(r)
        return np.full(self.size, np.nan)


def warm_up() -> None:
    """Load (or compile, once per machine) the kernels now, e.g. before timed solves: a 3 x 3
    quasi-definite system [2 1 0; 1 -1 1; 0 1 3] with the border last."""
    rows, cols = np.array([0, 0, 1, 1, 1, 2, 2]), np.array([0, 1, 0, 1, 2, 1, 2])
    kkt = BandLdlKkt(rows, cols, np.arange(3))
    if kkt.factor(np.array([2.0, 1.0, 1.0, -1.0, 1.0, 1.0, 3.0])):
        kkt.solve(np.ones(3), refine=True)


__all__ = ["ENABLED", "BandLdlKkt", "Inertia", "warm_up"]
