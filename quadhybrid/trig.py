"""sin, cos, tan, exp and atan2 for the engine: XLA's library functions, or explicit
polynomial arithmetic in jnp. By default the choice goes by precision: the library's in
float32, the polynomials in float64. QUADHYBRID_POLY_TRIG=0 in the environment (or
use_library(True)) takes the library's in both, =1 (use_library(False)) the polynomials.

Why float64 takes the polynomials: with XLA's library sin and cos the float64 engine runs
1.5-1.7x slower (a take-off chunk of 2048 runs, the two traced after jax.clear_caches() and
called in turns: benchmarks/probe_trig.py, session 34); the TL law's floor alone, 5x. In
float32 the polynomials gain little (the engine 1.08-1.13x faster; the TL law's floor 2.8x
faster, but the FF law's 0.75x as fast), and they cost compile time in both (a take-off
chunk program: 37-40 s instead of 21-23 s on 2 CPU cores), so float32 keeps the library's.

Written as multiplies and adds, a polynomial's result depends only on IEEE arithmetic, not on
how XLA implements its library functions (which changes with the XLA version and the
instruction set). They are not what makes a sweep independent of its device count: that was
FMA contraction, and the CLI turns it off (quadhybrid.devices; with it off the library
functions agree on 1 and 4 devices too).

Accuracy of exp (Cephes exp/expf, Cody–Waite reduction by ln 2): within 2 ulp (float64) and
1 ulp (float32); atan2 (Cephes atan/atanf with quadrant logic): 1 ulp and 3 ulp.
Accuracy of sin/cos: the kernels are fdlibm's (float64: __kernel_sin/__kernel_cos, degree 13/14 on
[−π/4, π/4]) and Cephes' (float32: sinf/cosf, degree 7/8), with a three-term reduction by π/2
that is exact for |x| < 2^20 rad (float64) and |x| < 2^9 rad (float32); within a few ulp of the
correctly rounded value there (tests/test_trig.py checks against numpy in float64 and the
float64 result for float32). Beyond that range accuracy degrades gracefully; a run at such
angles has long since overturned. inf and NaN give NaN. Derivatives are exact identities
(d sin = cos dx), through `jax.custom_jvp`.

`use_library(flag)` chooses at trace time (later traces only); `jit` keeps a jitted
function's traces per choice.
"""

from __future__ import annotations

import contextlib
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["sin", "cos", "tan", "sincos", "exp", "atan2", "use_library", "library",
           "using_library", "jit"]

_CHOICES = {"0": True, "1": False, "": None}  # QUADHYBRID_POLY_TRIG -> use_library's flag


def _from_environment():
    value = os.environ.get("QUADHYBRID_POLY_TRIG", "")
    if value not in _CHOICES:
        raise ValueError(f"QUADHYBRID_POLY_TRIG={value!r}: expected 0 (the library functions), "
                         "1 (the polynomials) or unset (by precision)")
    return _CHOICES[value]


_LIBRARY = _from_environment()


def use_library(flag) -> None:
    """Trace jnp's library functions (True), the polynomials (False) or choose by precision
    (None, the default: the library's in float32, the polynomials in float64); affects later
    traces only."""
    global _LIBRARY
    if flag not in (True, False, None):
        raise ValueError(f"use_library({flag!r}): expected True, False or None")
    _LIBRARY = flag


def using_library():
    """The choice later traces take: True, False or None (by precision); part of what a
    stored program depends on (program_cache.trace_settings)."""
    return _LIBRARY


def _library_for(dtype) -> bool:
    """Whether an array of dtype takes the library's function under the current choice."""
    if not jnp.issubdtype(dtype, jnp.floating):
        return True
    return dtype != jnp.float64 if _LIBRARY is None else _LIBRARY


@contextlib.contextmanager
def library(flag: bool):
    """`use_library(flag)` for the traces inside a `with` block, then the previous choice."""
    before = _LIBRARY
    use_library(flag)
    try:
        yield
    finally:
        use_library(before)


def jit(fn=None, **kwargs):
    """`jax.jit(fn, **kwargs)` whose traces are kept per choice of `use_library`, as a
    decorator too (`@jit` or `@jit(static_argnames=...)`).

    The engine jits its inner functions so that a program traces each once per signature
    (integrate.py). jax.jit's cache does not see this module's choice, so a plain jit traced
    under one choice would hand the same trace to a later program traced under the other:
    that program would hold both kinds of sin and cos. Here each choice has its own jit, of
    its own function object (JAX keeps traces per function, shared by the jits of one)."""
    if fn is None:
        return functools.partial(jit, **kwargs)

    def jitted_for(flag):
        @functools.wraps(fn)
        def traced(*args, **kw):
            return fn(*args, **kw)
        return jax.jit(traced, **kwargs)

    jitted = {flag: jitted_for(flag) for flag in (True, False, None)}

    @functools.wraps(fn)
    def call(*args, **kw):
        return jitted[_LIBRARY](*args, **kw)

    call._cache_size = lambda: jitted[_LIBRARY]._cache_size()  # the current choice's traces
    return call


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
    if _library_for(x.dtype):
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
    return jnp.sin(x) if _library_for(x.dtype) else sincos(x)[0]


def cos(x):
    """cos x (see the module docstring)."""
    x = jnp.asarray(x)
    return jnp.cos(x) if _library_for(x.dtype) else sincos(x)[1]


def tan(x):
    """tan x as sin x / cos x (library or polynomial sin and cos).

    Not the library tan: the equations take tan of angles whose sin and cos they also use, so
    the quotient shares them (XLA's common-subexpression elimination) and costs a divide;
    XLA's float32 tan on the CPU costs about five float32 sines.
    """
    s, c = sincos(jnp.asarray(x))
    return s / c


# Cephes exp (float64: Padé form, |r| <= ln2/2) and expf (float32: degree-5 polynomial).
_LN2 = {True: (6.93145751953125e-1, 1.42860682030941723212e-6),
        False: (0.693359375, -2.12194440e-4)}
_EXP_P64 = (1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1)
_EXP_Q64 = (3.00198505138664455042e-6, 2.52448340349684104192e-3, 2.27265548208155028766e-1,
            2.00000000000000000009e0)
_EXP_P32 = (1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2,
            1.6666665459e-1, 5.0000001201e-1)


def _polevl(z, coefs):
    """Horner with the coefficients from the highest power down (Cephes' order)."""
    return _horner(z, coefs[::-1])


def _exp_poly(x):
    wide = x.dtype == jnp.float64
    lo, hi = (-708.0, 709.0) if wide else (-87.0, 88.0)
    xc = jnp.clip(jnp.where(jnp.isnan(x), 0, x), lo, hi)
    k = jnp.floor(xc * 1.4426950408889634 + 0.5)  # 1 / ln 2
    r = (xc - k * _LN2[wide][0]) - k * _LN2[wide][1]
    z = r * r
    if wide:
        px = r * _polevl(z, _EXP_P64)
        y = 1 + 2 * (px / (_polevl(z, _EXP_Q64) - px))
    else:
        y = _polevl(r, _EXP_P32) * z + r + 1
    # y * 2^k in two exact halves (k may reach -1022 / 127, beyond one normal power of two).
    ki = k.astype(jnp.int32)
    k1 = ki // 2
    y = y * _pow2(k1, x.dtype) * _pow2(ki - k1, x.dtype)
    y = jnp.where(x < lo - 50, 0, jnp.where(x > hi, jnp.inf, y))
    return jnp.where(jnp.isnan(x), x, y)


def _pow2(k, dtype):
    """2**k as a float of dtype, for integer k in the normal exponent range."""
    if dtype == jnp.float64:
        bits = (k.astype(jnp.int64) + 1023) << 52
        return jax.lax.bitcast_convert_type(bits, jnp.float64)
    return jax.lax.bitcast_convert_type((k + 127) << 23, jnp.float32)


@jax.custom_jvp
def _exp_p(x):
    return _exp_poly(x)


@_exp_p.defjvp
def _exp_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = _exp_p(x)
    return y, y * dx


def exp(x):
    """e**x (library exp, or Cephes' exp as polynomial arithmetic)."""
    x = jnp.asarray(x)
    if _library_for(x.dtype):
        return jnp.exp(x)
    return _exp_p(x)


# Cephes atan (float64: rational form, with the π/4 and π/2 reductions) and atanf (float32).
_ATAN_P64 = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
             -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q64 = (1.0, 2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
             4.853903996359136964868e2, 1.945506571482613964425e2)
_ATAN_P32 = (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1)
_MOREBITS = 6.123233995736765886130e-17


def _atan_nonneg(a):
    """atan(a) for a >= 0 (inf allowed)."""
    wide = a.dtype == jnp.float64
    big = a > 2.41421356237309504880                            # tan(3π/8)
    mid = ~big & (a > (0.66 if wide else 0.4142135623730950))   # tan(π/8) in Cephes' atanf
    r = jnp.where(big, -1 / jnp.where(big, a, 1), jnp.where(mid, (a - 1) / (a + 1), a))
    y0 = jnp.where(big, np.pi / 2, jnp.where(mid, np.pi / 4, 0.0)).astype(a.dtype)
    z = r * r
    if wide:
        p = z * _polevl(z, _ATAN_P64) / _polevl(z, _ATAN_Q64)
        extra = jnp.where(big, _MOREBITS, jnp.where(mid, 0.5 * _MOREBITS, 0.0))
        return y0 + ((r * p + r) + extra)
    return y0 + (_polevl(z, _ATAN_P32) * z * r + r)


def _atan2_poly(y, x):
    ay, ax = jnp.abs(y), jnp.abs(x)
    both_inf = jnp.isinf(ay) & jnp.isinf(ax)
    q = jnp.where(both_inf, 1, ay / jnp.where((ax == 0) & (ay == 0), 1, ax))
    a = _atan_nonneg(q)                      # atan(|y|/|x|) in [0, π/2]
    a = jnp.where(jnp.signbit(x), np.pi - a, a)
    a = jnp.where((ay == 0) & ~jnp.signbit(x), 0, a)
    return jnp.where(jnp.signbit(y), -a, a).astype(y.dtype)


@jax.custom_jvp
def _atan2_p(y, x):
    return _atan2_poly(y, x)


@_atan2_p.defjvp
def _atan2_jvp(primals, tangents):
    (y, x), (dy, dx) = primals, tangents
    return _atan2_p(y, x), (x * dy - y * dx) / (x * x + y * y)


def atan2(y, x):
    """The angle of (x, y) in (−π, π] (library arctan2, or Cephes' atan with quadrants)."""
    y, x = jnp.asarray(y), jnp.asarray(x)
    dtype = jnp.result_type(y, x)
    if _library_for(dtype):
        return jnp.arctan2(y, x)
    return _atan2_p(y.astype(dtype), x.astype(dtype))
