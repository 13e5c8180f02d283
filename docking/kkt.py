"""Banded LDL' of the interior point's KKT matrix (numba), with its inertia; and its library peer.

The matrix K = [W + Sigma + delta_w I, J'; J, -delta_c I] of :mod:`docking.ipm` is symmetric and
quasi-definite once W + Sigma + delta_w I is positive definite on the null space of J; in the
stage order of the interior point (every row after free variables it pivots on, the manoeuvre
time T last) it is banded except for T's row and column, and :class:`BandLdlKkt` factors it
without pivoting as K = L D L' with 1 x 1 pivots (static pivoting): the band in place (a
right-looking rank-1 update per column, each column's updates cut at its last nonzero), T's
pivot the Schur complement corner - b' A^-1 b of the border b. Sylvester's law of inertia gives
the inertia of K from the signs of D: the inertia correction of Waechter and Biegler (2006,
Sec. 3.1) reads it (n_+ = free variables, n_- = rows is the correct inertia). A pivot that is
not finite or not above PIVOT_REL x the largest entry of its row and column is a failure (the
caller raises delta_w / delta_c), as is a solve whose residual ratio stays above REFINE_TOL
after REFINE_STEPS of iterative refinement (as IPOPT refines its solves: static pivots lose
digits to growth that partial pivoting would not).

The library peer on the same matrices is :class:`BorderedBandedKkt`, LAPACK's banded LU with
partial pivoting (dgbtrf / dgbtrs) and the same Schur complement for the border, no inertia;
:func:`compare_factorizations` times both on logged KKT matrices (``bench ocp`` prints it).

Compiled once per machine (numba ``cache=True``); without numba, or with ``RLPF_NO_JIT=1``,
:data:`ENABLED` is False and the interior point uses the banded LU.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgbtrf, dgbtrs

from models.jit import AVAILABLE, jit

PIVOT_REL = 1e-13  # |d_k| <= this x max |K[:, k]|: a (numerically) zero pivot
REFINE_TOL = 1e-10  # |K x - b| <= this x (|b| + |K| |x|) (inf-norms; IPOPT: residual_ratio_max):
#   refined until it holds, else the solve fails. (A target of 1e-14, near the LU's accuracy,
#   gave the same iterates on bench ocp's N = 40 problems at ~0.1 ms more per refined solve)
REFINE_STEPS = 3  # iterative-refinement steps at most
ENABLED = AVAILABLE
# compiled whenever numba is installed (RLPF_NO_JIT only selects the LU path)
_jit = jit(always=True, error_model="numpy")


@_jit
def _assemble_band(use, slot, ends, vals, ab, bcol, colmax, kabs):
    """Lower band ab (nb, kl+1) (ab[j, i] = K[j+i, j]), the border column and the corner
    (returned) from the COO values ``vals[use]`` (the lower triangle; duplicates summed);
    slot[t]: flat band index, -2 - r for the border column's row r, -1 for the corner;
    ends[t]: the entry's column and row. colmax[j]: the largest |value| in row or column j of
    the band; kabs: the row sums of |values| (an upper bound of those of |K|)."""
    ab[:] = 0.0
    bcol[:] = 0.0
    colmax[:] = 0.0
    kabs[:] = 0.0
    flat = ab.ravel()
    corner = 0.0
    for t in range(use.shape[0]):
        v = vals[use[t]]
        a = abs(v)
        s = slot[t]
        j, i = ends[t, 0], ends[t, 1]
        kabs[i] += a
        if i != j:
            kabs[j] += a
        if s >= 0:
            flat[s] += v
            colmax[j] = max(colmax[j], a)
            colmax[i] = max(colmax[i], a)
        elif s == -1:
            corner += v
        else:
            bcol[-2 - s] += v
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
def _gather(srcs, part, idx, out):
    """out[t] = srcs[part[t]][idx[t]]: the COO values from the arrays they live in."""
    for t in range(part.shape[0]):
        out[t] = srcs[part[t]][idx[t]]


@_jit
def jt_times(vals, jidx, jr, jc, y, out):
    """out = J' y over the kept Jacobian entries (values vals[jidx], rows jr, columns jc)."""
    out[:] = 0.0
    for t in range(jidx.shape[0]):
        out[jc[t]] += vals[jidx[t]] * y[jr[t]]


@_jit
def _factor(use, slot, ends, vals, ab, ab0, bcol, x2, d, last, colmax, lj, kabs, pivot_rel):
    """Assemble and factor: the band's L D L', x2 = A11^-1 bcol and the border's pivot (the
    Schur complement corner - bcol' x2). Returns (ok, corner, schur, number of positive
    pivots); not ok: a pivot not finite or below pivot_rel x its column's largest entry."""
    kl = ab.shape[1] - 1
    corner = _assemble_band(use, slot, ends, vals, ab, bcol, colmax, kabs)
    ab0[:] = ab
    if _band_ldl(ab, kl, d, last, colmax, pivot_rel, lj) >= 0:
        return False, corner, 0.0, 0
    x2[:] = bcol
    _band_solve(ab, d, last, x2)
    schur = corner
    scale = abs(corner)
    for j in range(bcol.shape[0]):
        schur -= bcol[j] * x2[j]
        scale = max(scale, abs(bcol[j]))
    if not (abs(schur) > pivot_rel * scale) or not np.isfinite(schur):
        return False, corner, schur, 0
    npos = 1 if schur > 0.0 else 0
    for j in range(d.shape[0]):
        if d[j] > 0.0:
            npos += 1
    return True, corner, schur, npos


@_jit
def _solve_bordered(ab, d, last, bcol, x2, schur, x):
    """x of K x = b (x holds b on entry), K factored by :func:`_factor`, elimination order."""
    nb = ab.shape[0]
    x1 = x[:nb]
    _band_solve(ab, d, last, x1)
    xb = x[nb]
    for j in range(nb):
        xb -= bcol[j] * x1[j]
    xb /= schur
    for j in range(nb):
        x1[j] -= x2[j] * xb
    x[nb] = xb


@_jit
def _residual(ab0, bcol, corner, x, b, r):
    """r = b - K x (elimination order, the unfactored band ab0); returns |r|_inf."""
    nb = ab0.shape[0]
    kl = ab0.shape[1] - 1
    r[:] = b
    xb = x[nb]
    for j in range(nb):
        xj = x[j]
        s = ab0[j, 0] * xj + bcol[j] * xb
        for i in range(1, min(kl, nb - 1 - j) + 1):
            a = ab0[j, i]
            if a != 0.0:
                r[j + i] -= a * xj
                s += a * x[j + i]
        r[j] -= s
        r[nb] -= bcol[j] * xj
    r[nb] -= corner * xb
    return np.max(np.abs(r))


@_jit
def _solve(ab, ab0, d, last, bcol, x2, schur, corner, kabs, order, rhs, out, steps, tol):
    """out (caller's order) of K out = rhs; with steps > 0 iterative refinement until the
    residual ratio |r| / (|b| + |K| |x|) is below tol (at most ``steps``; out = nan when it
    stays above). Returns the last residual ratio (0 without refinement)."""
    n = order.shape[0]
    b = np.empty(n)
    for k in range(n):
        b[k] = rhs[order[k]]
    x = b.copy()
    _solve_bordered(ab, d, last, bcol, x2, schur, x)
    ratio = 0.0
    if steps > 0:
        r = np.empty(n)
        bnorm = np.max(np.abs(b))
        kmax = np.max(kabs)
        for step in range(steps + 1):
            ratio = _residual(ab0, bcol, corner, x, b, r) / (bnorm + kmax * np.max(np.abs(x)))
            if ratio <= tol or step == steps:
                break
            _solve_bordered(ab, d, last, bcol, x2, schur, r)
            x += r
        if not ratio <= tol:
            x[:] = np.nan
    for k in range(n):
        out[order[k]] = x[k]
    return ratio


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
    the last pivot. Built once per sparsity pattern; :meth:`factor` takes the values, or
    :meth:`factor_sources` the arrays they are in (``sources`` = (part, idx) of every entry:
    value e is srcs[part[e]][idx[e]]; no concatenated copy)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, order: np.ndarray,
                 sources: tuple[np.ndarray, np.ndarray] | None = None):
        n = len(order)
        inv = np.empty(n, dtype=np.int64)
        inv[order] = np.arange(n)
        self.rows, self.cols = rows, cols  # the pattern (for the peer on the same matrices)
        r, c = inv[rows], inv[cols]
        nb = n - 1
        lower = r >= c
        band = lower & (r < nb)
        self.kl = int(np.max(r[band] - c[band])) if np.any(band) else 0
        slot = np.full(len(rows), -3 - nb, dtype=np.int64)  # not used: the upper triangle
        slot[band] = c[band] * (self.kl + 1) + (r[band] - c[band])
        col = lower & (r == nb) & (c < nb)  # border row = border column (symmetric)
        slot[col] = -2 - c[col]
        slot[lower & (r == nb) & (c == nb)] = -1
        self._use = np.flatnonzero(slot > -3 - nb).astype(np.int64)  # the lower triangle
        if sources is not None:  # the used entries' sources, and their values in order
            self._part = np.asarray(sources[0], np.int64)[self._use]
            self._idx = np.asarray(sources[1], np.int64)[self._use]
            self._sources = (np.asarray(sources[0], np.int64),
                             np.asarray(sources[1], np.int64))
            self._used_vals = np.zeros(len(self._use))
            self._iota = np.arange(len(self._use), dtype=np.int64)
        self._slot = slot[self._use]
        self._ends = np.stack([c, r], axis=1)[self._use].astype(np.int64)
        self.size, self.order, self.inv = n, np.asarray(order, np.int64), inv
        self.ab = np.zeros((nb, self.kl + 1))
        self._ab0 = np.zeros_like(self.ab)
        self._corner = 0.0
        self.bcol, self.x2 = np.zeros(nb), np.zeros(nb)
        self.d, self.last = np.zeros(nb), np.zeros(nb, np.int64)
        self._colmax = np.zeros(nb)
        self._lj = np.zeros(self.kl + 1)
        self._kabs = np.zeros(n)
        self.schur = 0.0
        self.residual_ratio = 0.0  # of the last refined solve
        self.inertia = Inertia(0, 0, n)

    def factor(self, vals: np.ndarray) -> bool:
        """Factor K(vals); False when a pivot is (numerically) zero (``inertia.zero`` = 1)."""
        vals = np.ascontiguousarray(vals, dtype=float)
        ok, self._corner, self.schur, npos = _factor(
            self._use, self._slot, self._ends, vals, self.ab, self._ab0, self.bcol, self.x2, self.d,
            self.last, self._colmax, self._lj, self._kabs, PIVOT_REL)
        self.inertia = Inertia(npos, self.size - npos, 0) if ok else Inertia(0, 0, 1)
        return bool(ok)

    def factor_sources(self, srcs: tuple[np.ndarray, ...]) -> bool:
        """:meth:`factor` of the values srcs[part[e]][idx[e]] (``sources`` of the constructor;
        srcs: contiguous float arrays)."""
        _gather(srcs, self._part, self._idx, self._used_vals)
        ok, self._corner, self.schur, npos = _factor(
            self._iota, self._slot, self._ends, self._used_vals, self.ab, self._ab0, self.bcol,
            self.x2, self.d, self.last, self._colmax, self._lj, self._kabs, PIVOT_REL)
        self.inertia = Inertia(npos, self.size - npos, 0) if ok else Inertia(0, 0, 1)
        return bool(ok)

    def values_of(self, srcs: tuple[np.ndarray, ...]) -> np.ndarray:
        """The COO values (all entries) of srcs, e.g. for :func:`compare_factorizations`."""
        out = np.empty(len(self._sources[0]))
        _gather(srcs, self._sources[0], self._sources[1], out)
        return out

    def solve(self, rhs: np.ndarray, refine: bool = False) -> np.ndarray:
        """Solution in the caller's (unordered) indexing; with ``refine`` iterative refinement
        until the residual test holds (non-finite values when it does not)."""
        out = np.empty(self.size)
        self.residual_ratio = _solve(
            self.ab, self._ab0, self.d, self.last, self.bcol, self.x2, self.schur,
            self._corner, self._kabs, self.order, np.ascontiguousarray(rhs, dtype=float), out,
            REFINE_STEPS if refine else 0, REFINE_TOL)
        return out


class BorderedBandedKkt:
    """LU of a sparse matrix that is banded in a given order except for its last row and
    column (the border): LAPACK's banded LU (gbtrf/gbtrs, partial pivoting) of the band and a
    Schur complement for the border. Built once per sparsity pattern (entries given as COO
    rows/cols; duplicates are summed); :meth:`factor` takes the values."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, order: np.ndarray):
        self.rows, self.cols = rows, cols
        size = len(order)
        inv = np.empty(size, dtype=int)
        inv[order] = np.arange(size)
        r, c = inv[rows], inv[cols]
        b = size - 1
        self.size = size
        self.in_band = (r < b) & (c < b)
        self.in_col = (r < b) & (c == b)  # border column
        self.in_row = (r == b) & (c < b)  # border row
        self.in_corner = (r == b) & (c == b)
        rb, cb = r[self.in_band], c[self.in_band]
        self.kl = int(np.max(rb - cb)) if rb.size else 0
        self.ku = int(np.max(cb - rb)) if rb.size else 0
        nrow = 2 * self.kl + self.ku + 1  # gbtrf storage with room for the fill of pivoting
        self.shape = (nrow, b)
        self.band_flat = (self.kl + self.ku + rb - cb) * b + cb
        self.col_idx, self.row_idx = r[self.in_col], c[self.in_row]
        self.order = order
        self.inv = inv
        self.inertia = None  # partial pivoting: no inertia

    def factor(self, vals: np.ndarray) -> bool:
        b = self.size - 1
        ab = np.bincount(self.band_flat, weights=vals[self.in_band],
                         minlength=self.shape[0] * b).reshape(self.shape)
        self.lub, self.piv, info = dgbtrf(ab, self.kl, self.ku)
        if info != 0:
            return False
        self.bcol = np.bincount(self.col_idx, weights=vals[self.in_col], minlength=b)
        self.brow = np.bincount(self.row_idx, weights=vals[self.in_row], minlength=b)
        corner = float(np.sum(vals[self.in_corner]))
        self.x2 = self._band_solve(self.bcol)
        self.schur = corner - float(self.brow @ self.x2)
        return self.schur != 0.0 and bool(np.isfinite(self.schur))

    def _band_solve(self, rhs: np.ndarray) -> np.ndarray:
        x, info = dgbtrs(self.lub, self.kl, self.ku, rhs, self.piv)
        return x

    def solve(self, rhs: np.ndarray, refine: bool = False) -> np.ndarray:
        """Solution in the caller's (unordered) indexing (partial pivoting: no refinement)."""
        rp = rhs[self.order]
        x1 = self._band_solve(rp[:-1])
        xb = (rp[-1] - float(self.brow @ x1)) / self.schur
        out_p = np.concatenate([x1 - self.x2 * xb, [xb]])
        out = np.empty_like(out_p)
        out[self.order] = out_p
        return out


def compare_factorizations(matrices: list[tuple[object, np.ndarray]], repeats: int = 3,
                           seed: int = 0) -> dict:
    """The LDL' and its library peer, LAPACK's banded LU (partial pivoting), on the same KKT
    matrices ((factorization object, values) as logged by the interior point): medians of
    the factor + solve time of each (s, the best of ``repeats``), their ratio, the largest
    relative difference of the solutions for a random right-hand side, and how many the
    LDL' refused (a zero pivot) where the LU did not."""
    rng = np.random.default_rng(seed)
    peers: dict[int, tuple[BandLdlKkt, BorderedBandedKkt]] = {}
    t_ldl, t_lu, diff, refused = [], [], [], 0
    for kkt, vals in matrices:
        if id(kkt) not in peers:
            peers[id(kkt)] = (BandLdlKkt(kkt.rows, kkt.cols, kkt.order),
                              BorderedBandedKkt(kkt.rows, kkt.cols, kkt.order))
        ldl, lu = peers[id(kkt)]
        b = rng.normal(size=ldl.size)
        sols = []
        for f, times, refine in ((ldl, t_ldl, True), (lu, t_lu, False)):
            best = np.inf
            for _ in range(repeats):
                t0 = time.perf_counter()
                ok = f.factor(vals)
                x = f.solve(b, refine=refine) if ok else None
                best = min(best, time.perf_counter() - t0)
            times.append(best)
            sols.append(x)
        if sols[1] is not None and sols[0] is None:
            refused += 1
        elif sols[0] is not None and sols[1] is not None:
            diff.append(float(np.max(np.abs(sols[0] - sols[1]))
                              / max(float(np.max(np.abs(sols[1]))), 1e-300)))
    med_ldl, med_lu = float(np.median(t_ldl)), float(np.median(t_lu))
    return {"matrices": len(matrices), "ldl_s": med_ldl, "lu_s": med_lu,
            "ratio": med_ldl / med_lu, "max_rel_diff": max(diff, default=float("nan")),
            "ldl_refused": refused}


def warm_up() -> None:
    """Load (or compile, once per machine) the kernels now, e.g. before timed solves: a 3 x 3
    quasi-definite system [2 1 0; 1 -1 1; 0 1 3] with the border last."""
    rows, cols = np.array([0, 0, 1, 1, 1, 2, 2]), np.array([0, 1, 0, 1, 2, 1, 2])
    kkt = BandLdlKkt(rows, cols, np.arange(3))
    if kkt.factor(np.array([2.0, 1.0, 1.0, -1.0, 1.0, 1.0, 3.0])):
        kkt.solve(np.ones(3), refine=True)


__all__ = ["ENABLED", "BandLdlKkt", "BorderedBandedKkt", "Inertia", "compare_factorizations",
           "jt_times", "warm_up"]
