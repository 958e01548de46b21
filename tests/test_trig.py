"""The polynomial sin/cos/tan (quadhybrid/trig.py, opt-in) against numpy's libm."""

import jax
import jax.numpy as jnp
import numpy as np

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
    trig.use_library(False)
    try:
        g = jax.grad(trig.sin)(0.3)
        assert g == trig.cos(0.3)                      # d sin = cos dx, exactly
        assert np.isnan(float(trig.sin(jnp.inf))) and np.isnan(float(trig.cos(jnp.nan)))
        assert abs(float(trig.tan(0.7)) - np.tan(0.7)) <= 4 * np.spacing(1.0)
    finally:
        trig.use_library(True)
    assert float(trig.sin(0.3)) == float(jnp.sin(0.3))  # the default is the library's
