"""Compiled evaluation of the vehicle equations for the OCP: f, Jacobian, contracted Hessians.

The collocation needs, at the 2N+1 knots and midpoints of every iteration, f(y) = d(z, s)/dt
(12) of y = (z[:11], w) (13), its Jacobian (12 x 13) and the contracted Hessian
d^2 (omega' f) / dy^2 (13 x 13). Evaluated in Python (:class:`docking.scalar.Jet`) these cost
most of an interior-point iteration. This module derives them once from the *same* equations
(:func:`docking.dynamics.dynamics_components` evaluated on Drake symbolic variables, the vehicle
parameters symbolic too, so one library serves every parameter set), differentiates and
eliminates common subexpressions with SymPy (``pydrake.symbolic.to_sympy``, ``sympy.diff``,
``sympy.cse``, ``sympy.ccode``), compiles the C with the system's C compiler and loads it with
``ctypes``. (Drake's own ``symbolic::CodeGen`` is C++-only: not bound in pydrake.)

The shared library is cached in ``$RLPF_DOCK_CACHE`` (default ``~/.cache/rlpf-dock``) under a
key of the equations' source, the generator and the SymPy version, so it is generated once per
change of the model (~3 s). Without a C compiler, or with ``RLPF_DOCK_NO_COMPILE=1``, the
collocation falls back to the Jet evaluation (same results, slower); :func:`kernels` says which.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import inspect
import logging
import os
import shutil
import subprocess
import sysconfig
import tempfile
import threading
from pathlib import Path

import numpy as np

from docking import dynamics as _dyn
from docking.dynamics import NU, NX, NY, NZ, VehicleParams

log = logging.getLogger(__name__)

PARAM_NAMES = tuple(f.name for f in dataclasses.fields(VehicleParams))
# no fused multiply-adds (GCC contracts a * b + c by default wherever the target has FMA, as
# every aarch64 CPU does): the same inputs give the same bits on every machine, as numba's
# kernels (no fastmath) do
CFLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
_LOCK = threading.Lock()
_STATE: dict = {}


class Kernels:
    """The compiled functions; arrays are C-contiguous float64, P points each."""

    def __init__(self, lib: ctypes.CDLL, path: Path):
        self.path = path
        dp = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
        for name, nargs in (("rlpf_f", 3), ("rlpf_fj", 4), ("rlpf_hess", 4)):
            fn = getattr(lib, name)
            fn.restype = None
            fn.argtypes = [ctypes.c_long] + [dp] * nargs
        self._f, self._fj, self._h = lib.rlpf_f, lib.rlpf_fj, lib.rlpf_hess
        self._rk4 = lib.rlpf_rk4_foh
        self._rk4.restype = None
        self._rk4.argtypes = [ctypes.c_long, ctypes.c_long, ctypes.c_double, dp, dp, dp, dp]

    def rk4_foh(self, z: np.ndarray, w0: np.ndarray, w1: np.ndarray, h: float, m: int,
                prm: np.ndarray) -> np.ndarray:
        """The 11 vehicle states (P, 11) after m classical RK4 steps of h (s) from z (P, 11)
        under inputs interpolated linearly from w0 to w1 (P, 2) over the m steps: every
        segment of a first-order-hold plan at once (the same operations, in the same order,
        as the numpy loop of ``docking.collocation.rk4_foh_numpy``: equal to the last bit)."""
        z = np.array(z, dtype=float, order="C")  # a copy: integrated in place
        w0 = np.ascontiguousarray(w0, dtype=float)
        w1 = np.ascontiguousarray(w1, dtype=float)
        self._rk4(z.shape[0], int(m), float(h), w0, w1, prm, z)
        return z

    @staticmethod
    def params_vector(params: VehicleParams) -> np.ndarray:
        return np.array([float(getattr(params, n)) for n in PARAM_NAMES])

    def f(self, y: np.ndarray, prm: np.ndarray) -> np.ndarray:
        """f (P, 12) at y (P, 13)."""
        y = np.ascontiguousarray(y, dtype=float)
        out = np.empty((y.shape[0], NZ))
        self._f(y.shape[0], y, prm, out)
        return out

    def f_and_jac(self, y: np.ndarray, prm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f (P, 12) and df/dy (P, 12, 13) at y (P, 13)."""
        y = np.ascontiguousarray(y, dtype=float)
        f = np.empty((y.shape[0], NZ))
        A = np.empty((y.shape[0], NZ, NY))
        self._fj(y.shape[0], y, prm, f, A)
        return f, A

    def hessian(self, y: np.ndarray, omega: np.ndarray, prm: np.ndarray) -> np.ndarray:
        """d^2 (omega' f) / dy^2 (P, 13, 13) at y (P, 13), weights omega (P, 12)."""
        y = np.ascontiguousarray(y, dtype=float)
        omega = np.ascontiguousarray(omega, dtype=float)
        H = np.empty((y.shape[0], NY, NY))
        self._h(y.shape[0], y, omega, prm, H)
        return H


def _symbolic_equations():
    """f (12 SymPy expressions) of the symbols yv0..yv12 and p_<parameter>, from
    :func:`docking.dynamics.dynamics_components` and :func:`~docking.dynamics.travel_rate`."""
    import sympy as sp
    from pydrake.symbolic import Expression, Variable, to_sympy

    prm = VehicleParams(**{n: Expression(Variable(f"p_{n}")) for n in PARAM_NAMES})
    ye = [Expression(Variable(f"yv{i}")) for i in range(NY)]
    comps = _dyn.dynamics_components(ye[:NX], ye[NX:], prm)
    comps.append(_dyn.travel_rate(ye[:NX], prm))
    fs = [to_sympy(c if isinstance(c, Expression) else Expression(c)) for c in comps]
    # to_sympy may suffix a variable's name with its id: map every symbol back to the C name
    names = {f"yv{i}" for i in range(NY)} | {f"p_{n}" for n in PARAM_NAMES}
    rename = {}
    for s in set().union(*(e.free_symbols for e in fs)):
        base = s.name if s.name in names else s.name.rsplit("_", 1)[0]
        if base not in names:
            raise RuntimeError(f"unexpected symbol {s.name} in the vehicle equations")
        rename[s] = sp.Symbol(base)
    return [e.xreplace(rename) for e in fs]


def _derivatives(fs: list) -> tuple[list, dict]:
    """df/dy (row-major 12 x 13) and the upper triangle's nonzeros {(i, j): expr} of
    d^2 (w' f) / dy^2, w = (w0..w11)."""
    import sympy as sp

    ys = [sp.Symbol(f"yv{i}") for i in range(NY)]
    om = [sp.Symbol(f"w{i}") for i in range(NZ)]
    jac = [sp.diff(fi, yj) for fi in fs for yj in ys]
    grad = [sp.diff(sum(o * fi for o, fi in zip(om, fs, strict=True)), yj) for yj in ys]
    hess = {(i, j): sp.diff(grad[i], ys[j]) for i in range(NY) for j in range(i, NY)}
    return jac, {k: e for k, e in hess.items() if e != 0}


def _c_body(exprs: list, outputs: list[str]) -> str:
    """C statements assigning ``outputs`` from ``exprs`` after common subexpressions."""
    import sympy as sp

    reps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t"))
    lines = [f"    const double {s} = {sp.ccode(e, standard='C99')};" for s, e in reps]
    lines += [f"    {o} = {sp.ccode(e, standard='C99')};"
              for o, e in zip(outputs, reduced, strict=True)]
    return "\n".join(lines)


def generate_source() -> str:
    """C source of ``rlpf_f``, ``rlpf_fj`` and ``rlpf_hess`` from the symbolic equations."""
    fs = _symbolic_equations()
    jac, hess = _derivatives(fs)
    unpack = "\n".join([f"    const double yv{i} = yk[{i}];" for i in range(NY)]
                       + [f"    const double p_{n} = prm[{k}];" for k, n in enumerate(PARAM_NAMES)])
    unpack_w = "\n".join(f"    const double w{i} = wk[{i}];" for i in range(NZ))
    f_out = [f"fk[{i}]" for i in range(NZ)]
    j_out = [f"Ak[{i * NY + j}]" for i in range(NZ) for j in range(NY)]
    h_out = [f"Hk[{i * NY + j}]" for i, j in hess]
    mirror = "\n".join(f"    Hk[{j * NY + i}] = Hk[{i * NY + j}];" for i, j in hess if i != j)
    return "\n".join([
        "/* generated by docking/compiled.py from docking/dynamics.py: do not edit */",
        "#include <math.h>", "#include <string.h>", "",
        "static inline void eval_f(const double *yk, const double *prm, double *fk) {",
        unpack, _c_body(fs, f_out), "}", "",
        "static inline void eval_fj(const double *yk, const double *prm, double *fk, "
        "double *Ak) {", unpack, _c_body(fs + jac, f_out + j_out), "}", "",
        "static inline void eval_h(const double *yk, const double *wk, const double *prm, "
        "double *Hk) {", unpack, unpack_w, f"    memset(Hk, 0, sizeof(double) * {NY * NY});",
        _c_body(list(hess.values()), h_out), mirror, "}", "",
        _LOOPS.format(NY=NY, NZ=NZ, NX=NX, NU=NU, NZNY=NZ * NY, NYNY=NY * NY)])


# the P-point entry points around the per-point functions
_LOOPS = """void rlpf_f(long P, const double *y, const double *prm, double *f) {{
    for (long k = 0; k < P; ++k) eval_f(y + k * {NY}, prm, f + k * {NZ});
}}

void rlpf_fj(long P, const double *y, const double *prm, double *f, double *A) {{
    for (long k = 0; k < P; ++k) eval_fj(y + k * {NY}, prm, f + k * {NZ}, A + k * {NZNY});
}}

void rlpf_hess(long P, const double *y, const double *w, const double *prm, double *H) {{
    for (long k = 0; k < P; ++k) eval_h(y + k * {NY}, w + k * {NZ}, prm, H + k * {NYNY});
}}

/* m RK4 steps of h per point under inputs linear from w0 to w1; z (P x {NX}) in place */
static inline void stage(const double *z, const double *dz, double c, const double *w,
                         const double *prm, double *k) {{
    double y[{NY}], f[{NZ}];
    for (int i = 0; i < {NX}; ++i) y[i] = dz ? z[i] + c * dz[i] : z[i];
    for (int i = 0; i < {NU}; ++i) y[{NX} + i] = w[i];
    eval_f(y, prm, f);
    for (int i = 0; i < {NX}; ++i) k[i] = f[i];
}}

void rlpf_rk4_foh(long P, long m, double h, const double *w0, const double *w1,
                  const double *prm, double *z) {{
    const double hh = 0.5 * h, h6 = h / 6.0;
    for (long p = 0; p < P; ++p) {{
        double *zp = z + p * {NX};
        const double *a = w0 + p * {NU}, *b = w1 + p * {NU};
        for (long s = 0; s < m; ++s) {{
            double wa[{NU}], wm[{NU}], wb[{NU}], k1[{NX}], k2[{NX}], k3[{NX}], k4[{NX}];
            const double fa = (double)s / (double)m, fm = ((double)s + 0.5) / (double)m;
            const double fb = (double)(s + 1) / (double)m;
            for (int i = 0; i < {NU}; ++i) {{
                wa[i] = a[i] + (b[i] - a[i]) * fa;
                wm[i] = a[i] + (b[i] - a[i]) * fm;
                wb[i] = a[i] + (b[i] - a[i]) * fb;
            }}
            stage(zp, 0, 0.0, wa, prm, k1);
            stage(zp, k1, hh, wm, prm, k2);
            stage(zp, k2, hh, wm, prm, k3);
            stage(zp, k3, h, wb, prm, k4);
            for (int i = 0; i < {NX}; ++i)
                zp[i] = zp[i] + h6 * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i]);
        }}
    }}
}}
"""


def _cache_key() -> str:
    import sympy

    h = hashlib.sha256()
    generator = [inspect.getsource(f) for f in (_symbolic_equations, _derivatives, _c_body,
                                                 generate_source)]
    for part in (inspect.getsource(_dyn), *generator, _LOOPS, sympy.__version__,
                 ",".join(PARAM_NAMES), " ".join(CFLAGS)):
        h.update(part.encode())
    return h.hexdigest()[:16]


def _compiler() -> str | None:
    cc = os.environ.get("CC") or (sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(cc) or shutil.which("cc") or shutil.which("gcc")


def _build(cache: Path) -> Path:
    """Generate and compile the library into ``cache`` (atomically: a concurrent process
    building the same key finds either nothing or the complete file)."""
    cc = _compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC)")
    cache.mkdir(parents=True, exist_ok=True)
    key = _cache_key()
    lib = cache / f"rlpf_vehicle_{key}.so"
    if lib.exists():
        return lib
    src = generate_source()
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        c_file = Path(tmp) / "vehicle.c"
        c_file.write_text(src)
        out = Path(tmp) / "vehicle.so"
        cmd = [cc, *CFLAGS, "-o", str(out), str(c_file), "-lm"]
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if run.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {run.stderr[-2000:]}")
        (cache / f"rlpf_vehicle_{key}.c").write_text(src)
        os.replace(out, lib)
    return lib


def kernels() -> Kernels | None:
    """The compiled kernels (built on first use), or None: compilation disabled
    (``RLPF_DOCK_NO_COMPILE=1``) or failed (logged once; the Jet evaluation is used)."""
    if os.environ.get("RLPF_DOCK_NO_COMPILE", "") not in ("", "0"):
        return None
    with _LOCK:
        if "kernels" not in _STATE:
            cache = Path(os.environ.get("RLPF_DOCK_CACHE")
                         or Path.home() / ".cache" / "rlpf-dock")
            try:
                path = _build(cache)
                _STATE["kernels"] = Kernels(ctypes.CDLL(str(path)), path)
            except (OSError, RuntimeError, subprocess.SubprocessError) as e:
                log.warning("compiled vehicle kernels unavailable, using the Python (Jet) "
                            "evaluation: %s", e)
                _STATE["kernels"] = None
        return _STATE["kernels"]


__all__ = ["Kernels", "PARAM_NAMES", "generate_source", "kernels"]
