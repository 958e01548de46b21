"""Parameter PyTrees: the paper's values and validation errors that name the field."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import quadhybrid as qh


def test_paper_values_sec_vii():
    p = qh.paper_params()
    v, e, n = p.vehicle, p.env, p.nominal
    assert (float(v.m), float(v.J), float(v.l_g), float(v.r)) == (1.0, 0.5, 0.3, 0.5)
    assert float(v.gamma) == pytest.approx(math.radians(10))
    assert float(v.ell) == pytest.approx(0.3 / math.cos(math.radians(10)))  # MODEL_NOTES
    assert (float(e.lam_x), float(e.lam_z), float(e.lam_h), float(e.beta)) == (1, 1, 10, 1)
    assert (float(n.lam_x0), float(n.lam_z0), float(n.lam_h0)) == (0.5, 0.5, 8.0)
    assert float(n.beta_bar) >= float(e.beta)


def test_dtypes_and_replace():
    p32 = qh.paper_params(jnp.float32)
    assert all(a.dtype == jnp.float32 for a in (p32.vehicle.m, p32.env.beta, p32.nominal.lam_h0))
    p = qh.paper_params().replace(lam_h=12.0, m=1.5)
    assert float(p.env.lam_h) == 12.0 and float(p.vehicle.m) == 1.5
    with pytest.raises(ValueError, match="unknown parameter 'mass'"):
        qh.paper_params().replace(mass=1.0)
    with pytest.raises(ValueError, match="float32 or float64"):
        qh.paper_params(jnp.int32)


def test_overridden_vehicle_keeps_its_derived_fields():
    # ℓ = ℓ_g / cos γ and F_max = m g (the project's choices, MODEL_NOTES) follow an override
    # of what they derive from, unless overridden themselves; the paper's values otherwise.
    v = qh.paper_params(l_g=0.4, gamma=0.2, m=2.0).vehicle
    assert float(v.ell) == pytest.approx(0.4 / math.cos(0.2), rel=1e-15)
    assert float(v.f_max) == pytest.approx(2.0 * 9.81, rel=1e-15)
    v = qh.paper_params(gamma=0.2, ell=0.35, m=2.0, f_max=15.0).vehicle
    assert (float(v.ell), float(v.f_max)) == (0.35, 15.0)
    assert float(qh.paper_params(g=10.0).vehicle.f_max) == 10.0
    # Derived in float64, then rounded once to the dtype, whatever the override's own dtype.
    v = qh.paper_params(jnp.float32, gamma=0.2).vehicle
    assert v.ell.dtype == jnp.float32 and v.ell == np.float32(0.3 / math.cos(0.2))
    g32 = np.float32(0.2)
    assert float(qh.paper_params(gamma=g32).vehicle.ell) == 0.3 / math.cos(float(g32))


@pytest.mark.parametrize("field,value,message", [
    ("m", -1.0, r"vehicle\.m = -1\.0: must be > 0"),
    ("J", 0.0, r"vehicle\.J = 0\.0: must be > 0"),
    ("gamma", 2.0, r"vehicle\.gamma = 2\.0: must be in \(0, pi/2\)"),
    ("gamma", 0.0, r"vehicle\.gamma = 0\.0"),
    ("f_min", 20.0, r"vehicle\.f_max = 9\.81: must be >= vehicle\.f_min = 20\.0$"),
    ("lam_h", -0.1, r"env\.lam_h = -0\.1: must be >= 0"),
    ("lam_z0", -2.0, r"nominal\.lam_z0 = -2\.0"),
    ("beta", float("nan"), r"env\.beta = nan: must be finite"),
    ("r", float("inf"), r"vehicle\.r = inf: must be finite"),
])
def test_validation_names_field_and_value(field, value, message):
    with pytest.raises(ValueError, match=message):
        qh.validate_params(qh.paper_params().replace(**{field: value}))


def test_validation_shows_a_float32_value_as_written():
    # float32(-0.1) is -0.10000000149011612 as a Python float: the message gives the
    # shortest decimal that rounds to it in float32, the value the config or option wrote
    p = qh.paper_params(jnp.float32).replace(lam_h=-0.1, m=1.2)
    with pytest.raises(ValueError, match=r"env\.lam_h = -0\.1: must be >= 0$"):
        qh.validate_params(p)
    with pytest.raises(ValueError, match=r"vehicle\.l_g = -9\.8e-05: must be > 0"):
        qh.validate_params(qh.paper_params(jnp.float32).replace(l_g=-9.8e-5))


def test_validation_of_batched_leaves():
    p = qh.paper_params()
    p = p._replace(env=p.env._replace(lam_x=jnp.asarray([1.0, -3.0, 2.0])))
    with pytest.raises(ValueError, match=r"env\.lam_x = -3\.0"):
        qh.validate_params(p)
    ok = p._replace(env=p.env._replace(lam_x=jnp.asarray([1.0, 3.0])))
    assert qh.validate_params(ok) is ok
    assert np.asarray(ok.env.lam_x).shape == (2,)
