"""Scalar-generic math for the vehicle equations.

The equations in :mod:`docking.dynamics` are written once against the small set of functions
below (``sin``, ``cos``, ``atan``, ``sqrt``, ``tanh``). :func:`ops` picks the implementation for
the scalar at hand:

* ``float`` and float ``numpy`` arrays (vectorized over knots): numpy;
* ``AutoDiffXd`` and ``pydrake.symbolic.Expression`` / ``Variable``: :mod:`pydrake.math`, which
  overloads every function for both;
* CasADi ``SX`` / ``MX`` symbols: :mod:`casadi`'s functions (the IPOPT peer of the OCP,
  :mod:`docking.casadi_ipopt`, builds its problem from the same equations on them);
* :class:`Jet`: a vectorized forward-mode dual number (values ``(P,)``, gradients ``(P, K)``)
  that evaluates the same equations at P points at once together with their Jacobian in K local
  variables. The optimal control problem uses it to build analytic Jacobians with a handful of
  numpy calls instead of one AutoDiffXd evaluation per knot.
"""

from __future__ import annotations

import numpy as np
import pydrake.math as dmath

_SEED_CACHE: dict[tuple[int, int], list[np.ndarray]] = {}


class Jet:
    """Forward-mode dual number over P points: value ``v`` (P,), gradient ``g`` (P, K)."""

    __slots__ = ("v", "g")
    __array_priority__ = 1000  # make numpy defer to Jet's reflected operators

    def __init__(self, v: np.ndarray, g: np.ndarray):
        self.v = v
        self.g = g

    # arithmetic ------------------------------------------------------------------------------
    def __add__(self, o):
        if isinstance(o, Jet):
            return Jet(self.v + o.v, self.g + o.g)
        return Jet(self.v + o, self.g)

    __radd__ = __add__

    def __sub__(self, o):
        if isinstance(o, Jet):
            return Jet(self.v - o.v, self.g - o.g)
        return Jet(self.v - o, self.g)

    def __rsub__(self, o):
        return Jet(o - self.v, -self.g)

    def __neg__(self):
        return Jet(-self.v, -self.g)

    def __mul__(self, o):
        if isinstance(o, Jet):
            return Jet(self.v * o.v, self.g * o.v[:, None] + o.g * self.v[:, None])
        if isinstance(o, np.ndarray):
            return Jet(self.v * o, self.g * o[:, None])
        return Jet(self.v * o, self.g * o)

    __rmul__ = __mul__

    def __truediv__(self, o):
        if isinstance(o, Jet):
            q = self.v / o.v
            return Jet(q, (self.g - o.g * q[:, None]) / o.v[:, None])
        if isinstance(o, np.ndarray):
            return Jet(self.v / o, self.g / o[:, None])
        return Jet(self.v / o, self.g / o)

    def __rtruediv__(self, o):
        q = o / self.v
        return Jet(q, self.g * (-q / self.v)[:, None])

    # functions -------------------------------------------------------------------------------
    def _chain(self, value: np.ndarray, dvalue: np.ndarray) -> Jet:
        return Jet(value, self.g * dvalue[:, None])

    def sin(self) -> Jet:
        return self._chain(np.sin(self.v), np.cos(self.v))

    def cos(self) -> Jet:
        return self._chain(np.cos(self.v), -np.sin(self.v))

    def atan(self) -> Jet:
        return self._chain(np.arctan(self.v), 1.0 / (1.0 + self.v * self.v))

    def sqrt(self) -> Jet:
        s = np.sqrt(self.v)
        return self._chain(s, 0.5 / s)

    def tanh(self) -> Jet:
        t = np.tanh(self.v)
        return self._chain(t, 1.0 - t * t)

    @staticmethod
    def seeds(values: np.ndarray) -> list[Jet]:
        """Independent variables: ``values`` (P, K) -> K Jets with unit gradients. The unit
        gradient arrays are cached and shared (no Jet operation writes into its operands)."""
        p, k = values.shape
        grads = _SEED_CACHE.get((p, k))
        if grads is None:
            eye = np.eye(k)
            grads = [np.ascontiguousarray(np.broadcast_to(eye[i], (p, k))) for i in range(k)]
            for g in grads:
                g.flags.writeable = False
            _SEED_CACHE[(p, k)] = grads
        return [Jet(values[:, i], grads[i]) for i in range(k)]

    @staticmethod
    def constant(values: np.ndarray, k: int) -> Jet:
        return Jet(np.asarray(values, dtype=float), np.zeros((len(values), k)))


def _namespace(name: str, mod) -> type:
    """The math namespace of one scalar family: its sin, cos, atan, sqrt and tanh."""
    fns = {"sin": mod.sin, "cos": mod.cos, "atan": getattr(mod, "atan", None) or mod.arctan,
           "sqrt": mod.sqrt, "tanh": mod.tanh}
    return type(name, (), {k: staticmethod(f) for k, f in fns.items()})


_JetOps = _namespace("_JetOps", Jet)
_NumpyOps = _namespace("_NumpyOps", np)
_DrakeOps = _namespace("_DrakeOps", dmath)


_CASADI_OPS: list = []


def _casadi_ops() -> type:
    """The CasADi namespace, built on first use (casadi is imported only when its symbols are)."""
    if not _CASADI_OPS:
        import casadi

        _CASADI_OPS.append(_namespace("_CasadiOps", casadi))
    return _CASADI_OPS[0]


def ops(x):
    """The math namespace for scalar (or vectorized) ``x``: float/ndarray, AutoDiffXd/symbolic,
    CasADi symbols or :class:`Jet`."""
    if isinstance(x, Jet):
        return _JetOps
    if isinstance(x, float | int | np.floating | np.ndarray):
        return _NumpyOps
    if type(x).__module__.startswith("casadi"):
        return _casadi_ops()
    return _DrakeOps


def ops_for(*xs):
    """The math namespace for a mix of scalars: the most general type among ``xs`` wins."""
    best = _NumpyOps
    for x in xs:
        o = ops(x)
        if o is _JetOps:
            return o
        if o is not _NumpyOps:
            best = o
    return best
