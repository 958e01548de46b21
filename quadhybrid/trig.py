"""sin, cos, tan for the engine: XLA's library calls by default, or explicit polynomial
arithmetic in jnp (opt-in: QUADHYBRID_POLY_TRIG=1 in the environment, or use_library(False)).

Why the polynomials exist: XLA compiles its library sin/cos differently in single- and
multi-device programs, which makes continuous metrics depend in the last bits on the device
count (README, "Determinism"). Written as multiplies and adds after a Cody–Waite range
reduction they give the same bits in any program (a 16-run take-off on 1 and 4 devices:
every output identical). They are not the default because they cost compile time (a sweep
program: 55 s instead of 31 s on 2 CPU cores) for an 8 % faster run, and because exp and
atan2 (the FF reference, eq. 12's θ*) remain library calls with the same last-bit effect
(seen once in 48 runs on 4 devices), so the opt-in is not yet a guarantee.

Accuracy: the kernels are fdlibm's (float64: __kernel_sin/__kernel_cos, degree 13/14 on
[−π/4, π/4]) and Cephes' (float32: sinf/cosf, degree 7/8), with a three-term reduction by π/2
that is exact for |x| < 2^20 rad (float64) and |x| < 2^9 rad (float32); within a few ulp of the
correctly rounded value there (tests/test_trig.py checks against numpy in float64 and the
float64 result for float32). Beyond that range accuracy degrades gracefully; a run at such
angles has long since overturned. inf and NaN give NaN. Derivatives are exact identities
(d sin = cos dx), through `jax.custom_jvp`.

`use_library(flag)` chooses at trace time (later traces only).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sin", "cos", "tan", "sincos", "use_library"]

_LIBRARY = os.environ.get("QUADHYBRID_POLY_TRIG", "0") != "1"


def use_library(flag: bool) -> None:
    """Trace jnp's library sin/cos (True, the default) or the polynomials (False); affects
    later traces only."""
    global _LIBRARY
    _LIBRARY = bool(flag)


# π/2 split in three parts whose leading parts have trailing zero bits (k * part exact).
_PIO2_64 = (1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624879595063154e-21)
_PIO2_32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
# fdlibm __kernel_sin / __kernel_cos (float64), on |r| <= π/4.
_S64 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
        2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C64 = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
        -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
# Cephes sinf / cosf (float32).
_S32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_C32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)


def _horner(z, coefs):
    acc = jnp.asarray(coefs[-1], z.dtype)
    for c in coefs[-2::-1]:
        acc = acc * z + c
    return acc


def _sincos_poly(x):
    wide = x.dtype == jnp.float64
    pio2 = _PIO2_64 if wide else _PIO2_32
    k = jnp.round(x * (2 / np.pi))
    r = ((x - k * pio2[0]) - k * pio2[1]) - k * pio2[2]
    z = r * r
    s = r + r * z * _horner(z, _S64 if wide else _S32)
    c = 1 - 0.5 * z + z * z * _horner(z, _C64 if wide else _C32)
    q = jnp.where(jnp.isfinite(k), k, 0).astype(jnp.int32) & 3
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


def sincos(x):
    """(sin x, cos x) of a floating array (any shape)."""
    x = jnp.asarray(x)
    if _LIBRARY or not jnp.issubdtype(x.dtype, jnp.floating):
        return jnp.sin(x), jnp.cos(x)
    return _sincos_p(x)


@jax.custom_jvp
def _sincos_p(x):
    return _sincos_poly(x)


@_sincos_p.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_p(x)
    return (s, c), (c * dx, -s * dx)


def sin(x):
    """sin x (see the module docstring)."""
    x = jnp.asarray(x)
    return jnp.sin(x) if _LIBRARY else sincos(x)[0]


def cos(x):
    """cos x (see the module docstring)."""
    x = jnp.asarray(x)
    return jnp.cos(x) if _LIBRARY else sincos(x)[1]


def tan(x):
    """tan x (library tan, or sin x / cos x from the polynomials)."""
    x = jnp.asarray(x)
    if _LIBRARY:
        return jnp.tan(x)
    s, c = sincos(x)
    return s / c
