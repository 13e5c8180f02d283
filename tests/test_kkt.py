"""The interior point's KKT factorizations (docking/kkt.py): the banded LDL' with its inertia and
its peer, LAPACK's banded LU, on random banded, bordered, quasi-definite systems."""

from __future__ import annotations

import numpy as np
import pytest

from docking import kkt as K
from docking.kkt import BandLdlKkt, BorderedBandedKkt, compare_factorizations

pytestmark = pytest.mark.skipif(not K.ENABLED, reason="numba kernels disabled")


def _quasi_definite(rng, n_var: int, n_row: int, bw: int, delta: float, shift: float = 0.0,
                    equal_rows: bool = False):
    """[H J'; J -delta I] with H banded (+ shift I: negative shifts make it indefinite), J
    banded, the last variable (the border) coupled to everything; returned as a dense matrix
    in a shuffled indexing with its elimination order (variables and rows interleaved so
    that every row follows the variables it pivots on) and the number of variables.
    ``equal_rows``: rows 2 and 3 of J equal (singular when delta = 0)."""
    H = np.zeros((n_var, n_var))
    for i in range(n_var):
        for j in range(max(0, i - bw), i + 1):
            H[i, j] = H[j, i] = rng.normal()
    H += (2.0 * bw + shift) * np.eye(n_var)
    H[-1, :] = H[:, -1] = rng.normal(size=n_var)
    H[-1, -1] = 4.0 * n_var
    J = np.zeros((n_row, n_var))
    per = n_var // n_row
    for r in range(n_row):
        lo = r * per
        J[r, lo:lo + per + 1] = rng.normal(size=len(J[r, lo:lo + per + 1]))
        J[r, lo] += 3.0
    J[:, -1] = rng.normal(size=n_row)
    if equal_rows:
        J[3] = J[2]
    A = np.block([[H, J.T], [J, -delta * np.eye(n_row)]])
    inter = []
    for r in range(n_row):  # the variables of row r's block, then row r
        inter += list(range(r * per, min((r + 1) * per + 1, n_var - 1)))
        inter.append(n_var + r)
    seen, order = set(), []
    for i in inter + list(range(n_var - 1)):
        if i not in seen:
            seen.add(i)
            order.append(i)
    order.append(n_var - 1)
    perm = rng.permutation(len(A))  # a shuffled caller's indexing
    M = np.empty_like(A)
    M[np.ix_(perm, perm)] = A
    return M, perm[np.array(order)], n_var


def _coo(M):
    r, c = np.nonzero(M)
    return r, c, M[r, c]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ldl_solves_bordered_quasi_definite_systems(seed):
    rng = np.random.default_rng(seed)
    M, order, _ = _quasi_definite(rng, 80, 30, 4, 1e-8)
    r, c, v = _coo(M)
    kkt = BandLdlKkt(r, c, order)
    assert kkt.factor(v)
    b = rng.normal(size=len(M))
    x_ref = np.linalg.solve(M, b)
    for refine in (False, True):
        x = kkt.solve(b, refine=refine)
        rel = np.max(np.abs(M @ x - b)) / (np.max(np.abs(b)) + np.max(np.abs(M).sum(1))
                                           * np.max(np.abs(x)))
        assert rel < 1e-10
        assert np.max(np.abs(x - x_ref)) < 1e-8 * np.max(np.abs(x_ref))


@pytest.mark.parametrize("shift", [0.0, -12.0])
def test_ldl_inertia_matches_the_eigenvalues(shift):
    """Sylvester's law: the signs of D are those of the eigenvalues (a negative shift of H
    gives wrong inertia, which the interior point corrects)."""
    rng = np.random.default_rng(3)
    M, order, n_var = _quasi_definite(rng, 60, 20, 3, 1e-6, shift=shift)
    r, c, v = _coo(M)
    kkt = BandLdlKkt(r, c, order)
    assert kkt.factor(v)
    ev = np.linalg.eigvalsh(M)
    assert (kkt.inertia.pos, kkt.inertia.neg, kkt.inertia.zero) == (
        int(np.sum(ev > 0)), int(np.sum(ev < 0)), 0)
    if shift == 0.0:
        assert (kkt.inertia.pos, kkt.inertia.neg) == (n_var, 20)
    else:
        assert kkt.inertia.pos < n_var


def test_ldl_refuses_a_singular_matrix():
    """Two equal rows of J and no regularization: a zero pivot, factor says so."""
    rng = np.random.default_rng(4)
    M, order, _ = _quasi_definite(rng, 40, 10, 3, 0.0, equal_rows=True)
    assert np.linalg.matrix_rank(M) == len(M) - 1
    r, c, v = _coo(M)
    kkt = BandLdlKkt(r, c, order)
    assert not kkt.factor(v)
    assert kkt.inertia.zero > 0


def test_compare_factorizations_agree_on_the_same_matrices():
    rng = np.random.default_rng(5)
    M, order, _ = _quasi_definite(rng, 80, 30, 4, 1e-8)
    r, c, v = _coo(M)
    kkt = BandLdlKkt(r, c, order)
    out = compare_factorizations([(kkt, v), (kkt, 1.5 * v)], repeats=1)
    assert out["matrices"] == 2 and out["ldl_refused"] == 0
    assert out["max_rel_diff"] < 1e-8
    assert out["ratio"] > 0.0
    lu = BorderedBandedKkt(r, c, order)
    assert lu.factor(v) and lu.inertia is None
