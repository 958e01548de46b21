"""Parameters of the planar quadrotor, its environment and the controller's nominal model.

All three are NamedTuples, hence JAX PyTrees whose every field is a leaf: a scalar array, or a
batch of them (leading axis) when a sweep varies a parameter across runs. The true environment
(`Environment`) and the controller's knowledge of it (`Nominal`) are kept apart on purpose:
sweeps vary the former while the controller keeps the latter.

Units are SI throughout: kg, m, s, rad, N.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Vehicle", "Environment", "Nominal", "Params", "paper_params", "validate_params"]


class Vehicle(NamedTuple):
    """The rigid planar vehicle (Sec. II; values of Sec. VII in `paper_params`).

    m: mass [kg]; J: pitch inertia [kg m^2]; l_g: thrust lever arm about the contact point,
    ℓ cos γ [m]; gamma: angle γ of the segment P2→centre of mass with the body axis [rad];
    r: rotor arm [m]; ell: distance ℓ from P2 to the centre of mass [m]; g: gravity [m/s^2];
    f_min, f_max: bounds of each rotor force [N]; level_tol: |θ| below which a touchdown is
    "level" and both feet land at once (the paper's "θ = 0" of G(FF, LL)) [rad].
    """

    m: jax.Array
    J: jax.Array
    l_g: jax.Array
    gamma: jax.Array
    r: jax.Array
    ell: jax.Array
    g: jax.Array
    f_min: jax.Array
    f_max: jax.Array
    level_tol: jax.Array


class Environment(NamedTuple):
    """The true environment that drives the physics.

    lam_x, lam_z: first-order aerodynamic drag λx, λz [N s/m] (eq. 2); lam_h: ground friction
    λH [N s/m] (eqs. 3, 7); beta: ground height β [m].
    """

    lam_x: jax.Array
    lam_z: jax.Array
    lam_h: jax.Array
    beta: jax.Array


class Nominal(NamedTuple):
    """What the controller believes: λx0, λz0, λH0 [N s/m] and the upper bound β̄ of β [m]."""

    lam_x0: jax.Array
    lam_z0: jax.Array
    lam_h0: jax.Array
    beta_bar: jax.Array


class Params(NamedTuple):
    """Everything the model and the controllers read: vehicle, true environment, nominal model."""

    vehicle: Vehicle
    env: Environment
    nominal: Nominal

    @property
    def dtype(self):
        return jnp.result_type(self.vehicle.m)

    def astype(self, dtype) -> "Params":
        """The same parameters with every leaf cast to `dtype` (float32 or float64)."""
        _check_dtype(dtype)
        return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)

    def replace(self, **fields) -> "Params":
        """A copy with some leaves changed, addressed by field name (`lam_h=12.0`, `m=1.2`).
        Each field alone: unlike `paper_params(m=1.2)`, ℓ and F_max are not derived again."""
        parts = {"vehicle": self.vehicle, "env": self.env, "nominal": self.nominal}
        dtype = self.dtype
        for name, value in fields.items():
            for key, part in parts.items():
                if name in part._fields:
                    parts[key] = part._replace(**{name: jnp.asarray(value, dtype)})
                    break
            else:
                raise ValueError(f"unknown parameter {name!r}")
        return Params(**parts)


def _check_dtype(dtype) -> None:
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError(
            "dtype float64 needs JAX's 64-bit mode: call "
            "jax.config.update('jax_enable_x64', True) before creating arrays"
        )


#: The paper's vehicle (Sec. VII), Python floats, less the two fields the project derives.
_PAPER_GIVEN = dict(m=1.0, J=0.5, l_g=0.3, gamma=math.radians(10.0), r=0.5, g=9.81, f_min=0.0,
                    level_tol=1e-3)
PAPER_ENV = dict(lam_x=1.0, lam_z=1.0, lam_h=10.0, beta=1.0)
PAPER_NOMINAL = dict(lam_x0=0.5, lam_z0=0.5, lam_h0=8.0, beta_bar=1.02)


def vehicle_fields(**overrides) -> dict:
    """The paper's vehicle with `overrides` (Vehicle fields: floats or arrays), and the two
    fields the project derives (MODEL_NOTES), unless given: ℓ = ℓ_g / cos γ (the paper gives
    ℓ_g only) and F_max = m g per rotor (it gives no bound: thrust-to-weight ratio 2)."""
    v = _PAPER_GIVEN | {k: _wide(a) for k, a in overrides.items()}
    if "ell" not in overrides:
        g = v["gamma"]
        cos = math.cos if isinstance(g, float) else np.cos if isinstance(g, np.ndarray) else jnp.cos
        v["ell"] = v["l_g"] / cos(g)
    if "f_max" not in overrides:
        v["f_max"] = v["m"] * v["g"]
    return {k: v[k] for k in Vehicle._fields}  # in Vehicle's order


def _wide(a):
    """A concrete override in float64 (a Python float for a scalar), so that ℓ and F_max are
    derived in float64 whatever the override's own dtype; a traced one as it is."""
    if isinstance(a, jax.core.Tracer):
        return a
    a = np.asarray(a, np.float64)
    return float(a) if a.ndim == 0 else a


#: The paper's vehicle (Sec. VII) with the project's choices (`paper_params`), Python floats.
PAPER_VEHICLE = vehicle_fields()


def paper_params(dtype=jnp.float64, **overrides) -> Params:
    """The parameter set of the paper's Sec. VII, with the project's documented choices.

    The paper gives ℓ_g = 0.3 m but not ℓ: we read ℓ = ℓ_g / cos γ (MODEL_NOTES). It gives no
    rotor bounds: F_min = 0, F_max = m g per rotor (thrust-to-weight ratio 2). It gives no β̄: we
    take β̄ = β + 0.02 m. `overrides` replace fields by name (see `Params.replace`); ℓ and F_max
    follow an overridden ℓ_g, γ, m or g unless they are overridden too (`vehicle_fields`).
    """
    _check_dtype(dtype)

    def arrays(d):
        return {k: jnp.asarray(v, dtype) for k, v in d.items()}

    own = {k: v for k, v in overrides.items() if k in Vehicle._fields}
    rest = {k: v for k, v in overrides.items() if k not in Vehicle._fields}
    params = Params(vehicle=Vehicle(**arrays(vehicle_fields(**own))),
                    env=Environment(**arrays(PAPER_ENV)), nominal=Nominal(**arrays(PAPER_NOMINAL)))
    return params.replace(**rest) if rest else params


# (field, predicate, what it must be); predicates take numpy arrays, possibly batched.
_RULES = (
    ("vehicle.m", lambda p: p.vehicle.m > 0, "> 0"),
    ("vehicle.J", lambda p: p.vehicle.J > 0, "> 0"),
    ("vehicle.l_g", lambda p: p.vehicle.l_g > 0, "> 0"),
    ("vehicle.gamma", lambda p: (p.vehicle.gamma > 0) & (p.vehicle.gamma < math.pi / 2),
     "in (0, pi/2)"),
    ("vehicle.r", lambda p: p.vehicle.r > 0, "> 0"),
    ("vehicle.ell", lambda p: p.vehicle.ell > 0, "> 0"),
    ("vehicle.g", lambda p: p.vehicle.g > 0, "> 0"),
    ("vehicle.f_min", lambda p: p.vehicle.f_min >= 0, ">= 0"),
    ("vehicle.f_max", lambda p: p.vehicle.f_max >= p.vehicle.f_min, ">= vehicle.f_min"),
    ("vehicle.level_tol", lambda p: p.vehicle.level_tol > 0, "> 0"),
    ("env.lam_x", lambda p: p.env.lam_x >= 0, ">= 0"),
    ("env.lam_z", lambda p: p.env.lam_z >= 0, ">= 0"),
    ("env.lam_h", lambda p: p.env.lam_h >= 0, ">= 0"),
    ("nominal.lam_x0", lambda p: p.nominal.lam_x0 >= 0, ">= 0"),
    ("nominal.lam_z0", lambda p: p.nominal.lam_z0 >= 0, ">= 0"),
    ("nominal.lam_h0", lambda p: p.nominal.lam_h0 >= 0, ">= 0"),
)


def validate_params(params: Params) -> Params:
    """Check concrete parameters; raise `ValueError` naming the first bad field and its value.

    Call it at the edges (CLI, config loading), not inside traced code. Batched leaves are
    checked element-wise. Returns `params` unchanged so it can be used inline.
    """
    if not isinstance(params, Params):
        raise ValueError(f"expected quadhybrid.Params, got {type(params).__name__}")
    concrete = jax.tree_util.tree_map(np.asarray, params)
    for part in ("vehicle", "env", "nominal"):
        sub = getattr(concrete, part)
        for name, value in zip(sub._fields, sub):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{part}.{name} = {_show(value)}: must be finite")
    for field, rule, must in _RULES:
        ok = np.asarray(rule(concrete))
        if not np.all(ok):
            part, name = field.split(".")
            value = np.asarray(getattr(getattr(concrete, part), name))
            bad = value if value.ndim == 0 else value[~np.broadcast_to(ok, value.shape)][0]
            other = must.split()[-1]  # a rule against another field names it last: its value
            if other.startswith(("vehicle.", "env.", "nominal.")):
                o_part, o_name = other.split(".")
                ov = np.asarray(getattr(getattr(concrete, o_part), o_name))
                if ok.ndim:  # the same run's value as `bad`'s
                    ov = np.broadcast_to(ov, ok.shape)[~ok][0]
                must = f"{must} = {_show(ov)}"
            raise ValueError(f"{field} = {_show(bad)}: must be {must}")
    return params


def _show(value) -> str:
    """A value as its own dtype prints it shortest (float32's 0.1, not 0.10000000149011612:
    the value a config or option wrote, which it was rounded from)."""
    value = np.asarray(value)
    if value.ndim == 0:
        return _shortest(value)
    bad = value[~np.isfinite(value)] if not np.all(np.isfinite(value)) else value
    return _shortest(bad.flat[0]) + f" (in a batch of shape {value.shape})"


def _shortest(x) -> str:
    x = np.asarray(x)
    if x.dtype.kind != "f" or not np.isfinite(x):
        return repr(x.item())
    if x == 0 or 1e-4 <= abs(x) < 1e16:
        return np.format_float_positional(x[()], unique=True, trim="0")
    return np.format_float_scientific(x[()], unique=True, trim="-")
