"""The polynomial sin/cos/tan (quadhybrid/trig.py, opt-in) against numpy's libm."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _jaxprs import equations
from quadhybrid import trig


def test_polynomial_sincos_within_a_few_ulp():
    x = np.linspace(-40.0, 40.0, 400_001)
    s, c = jax.jit(trig._sincos_poly)(jnp.asarray(x))
    # float64: fdlibm's kernels after a 3-part reduction by π/2: within 2 ulp of 1.
    ulp = np.spacing(1.0)
    assert np.max(np.abs(np.asarray(s) - np.sin(x))) <= 2 * ulp
    assert np.max(np.abs(np.asarray(c) - np.cos(x))) <= 2 * ulp
    # float32 against the float64 truth: Cephes' kernels, within 2 float32 ulp of 1.
    x32 = x.astype(np.float32)
    s, c = jax.jit(trig._sincos_poly)(jnp.asarray(x32))
    ulp32 = float(np.spacing(np.float32(1.0)))
    ref = x32.astype(np.float64)
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(ref))) <= 2 * ulp32
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(ref))) <= 2 * ulp32


def test_polynomial_derivative_is_the_exact_identity_and_switch_works():
    with trig.library(False):
        g = jax.grad(trig.sin)(0.3)
        assert g == trig.cos(0.3)                      # d sin = cos dx, exactly
        assert np.isnan(float(trig.sin(jnp.inf))) and np.isnan(float(trig.cos(jnp.nan)))
        assert abs(float(trig.tan(0.7)) - np.tan(0.7)) <= 4 * np.spacing(1.0)


def test_by_precision_float32_takes_the_library_and_float64_the_polynomials():
    # The primitives traced tell the choice (the values alone agree to an ulp and could not
    # tell the two apart); a jitted function keeps a trace per choice (trig.jit), so after the
    # library's trace of it, the by-precision float64 trace is still the polynomials'.
    lib = {"sin", "cos", "exp", "atan2"}
    x32, x64 = jnp.asarray(0.3, jnp.float32), jnp.asarray(0.3, jnp.float64)
    f = trig.jit(lambda x: (trig.sin(x), trig.cos(x), trig.exp(x), trig.atan2(x, x)))
    with trig.library(True):
        assert lib <= _primitives(f, x64)
    with trig.library(None):
        assert lib <= _primitives(f, x32)
        assert not _primitives(f, x64) & lib
        assert not _primitives(trig.tan, x64) & (lib | {"tan"})
        s64 = f(x64)
    # the float64 polynomials agree with numpy's library values to a few ulp (module docstring)
    for got, want in zip(s64, (np.sin(0.3), np.cos(0.3), np.exp(0.3), np.arctan2(0.3, 0.3))):
        assert abs(float(got) - want) <= 4 * np.spacing(want)


def test_a_choice_other_than_the_three_is_refused(monkeypatch):
    with pytest.raises(ValueError, match="use_library"):
        trig.use_library("yes")
    monkeypatch.setenv("QUADHYBRID_POLY_TRIG", "true")
    with pytest.raises(ValueError, match="QUADHYBRID_POLY_TRIG='true'"):
        trig._from_environment()
    for value, flag in (("0", True), ("1", False), ("", None)):
        monkeypatch.setenv("QUADHYBRID_POLY_TRIG", value)
        assert trig._from_environment() is flag


def _primitives(fn, *args):
    """The primitives of fn's jaxpr, nested ones too."""
    return {e.primitive.name for e in equations(fn, *args)}


def test_the_switch_chooses_what_is_traced():
    # What each choice traces: the library's primitives, or none of them (the polynomials
    # are arithmetic only). The values alone could not tell the two apart (they agree to an
    # ulp), so the jaxpr does.
    x = jnp.asarray(0.3)
    with trig.library(True):
        assert {"sin", "cos", "exp", "atan2"} <= (
            _primitives(trig.sin, x) | _primitives(trig.cos, x) | _primitives(trig.exp, x)
            | _primitives(trig.atan2, x, x))
    with trig.library(False):
        for fn, args in ((trig.sin, (x,)), (trig.cos, (x,)), (trig.tan, (x,)),
                         (trig.exp, (x,)), (trig.atan2, (x, x))):
            assert not _primitives(fn, *args) & {"sin", "cos", "tan", "exp", "atan2"}, fn


def _ulp_error(got, ref, dtype):
    """|got − ref| in units of dtype's spacing at ref (ref in float64, the better value)."""
    return np.abs(np.asarray(got, np.float64) - ref) / np.spacing(np.abs(ref).astype(dtype))


def test_polynomial_exp_within_cephes_accuracy():
    x = np.concatenate([np.linspace(-700.0, 700.0, 200_001), np.linspace(-3.0, 3.0, 100_001)])
    # Cephes exp: ~1 ulp after Cody–Waite reduction by ln 2; the bound is 2 ulp (float64).
    assert _ulp_error(jax.jit(trig._exp_poly)(jnp.asarray(x)), np.exp(x), np.float64).max() <= 2
    x32 = x[np.abs(x) < 87].astype(np.float32)
    got = jax.jit(trig._exp_poly)(jnp.asarray(x32))
    assert got.dtype == jnp.float32
    assert _ulp_error(got, np.exp(x32.astype(np.float64)), np.float32).max() <= 1
    edge = np.asarray(jax.jit(trig._exp_poly)(jnp.asarray([-np.inf, np.inf, np.nan, -800.0])))
    assert edge[0] == 0 and edge[1] == np.inf and np.isnan(edge[2]) and edge[3] == 0


def test_polynomial_atan2_within_cephes_accuracy_in_every_quadrant():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(200_000) * 10.0 ** rng.uniform(-3, 3, 200_000)
    x = rng.standard_normal(200_000) * 10.0 ** rng.uniform(-3, 3, 200_000)
    ref = np.arctan2(y, x)
    assert _ulp_error(jax.jit(trig._atan2_poly)(jnp.asarray(y), jnp.asarray(x)), ref,
                      np.float64).max() <= 2
    y32, x32 = y.astype(np.float32), x.astype(np.float32)
    ref32 = np.arctan2(y32.astype(np.float64), x32.astype(np.float64))
    assert _ulp_error(jax.jit(trig._atan2_poly)(jnp.asarray(y32), jnp.asarray(x32)), ref32,
                      np.float32).max() <= 4  # Cephes atanf: ~2 ulp, plus the rounded y/x
    # Signs, axes and infinities as numpy's (IEEE) atan2.
    ys = np.asarray([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, 0.0, 1.0])
    xs = np.asarray([0.0, 0.0, 0.0, 0.0, np.inf, -np.inf, -1.0, np.inf])
    np.testing.assert_array_equal(np.asarray(jax.jit(trig._atan2_poly)(ys, xs)),
                                  np.arctan2(ys, xs))


def test_polynomial_exp_atan2_derivatives_are_the_exact_identities():
    with trig.library(False):
        assert jax.grad(trig.exp)(0.3) == trig.exp(0.3)
        gy, gx = jax.grad(trig.atan2, argnums=(0, 1))(0.3, -0.7)
        assert gy == -0.7 / (0.7**2 + 0.3**2) and gx == -0.3 / (0.7**2 + 0.3**2)
