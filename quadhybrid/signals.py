"""The interfaces between the engine and what drives it: sensors and controllers.

A controller is a PyTree (its gains and references are leaves, its kind is the type), so the
compiled simulation is reused whenever only values change. It implements

    init(params, mode0, x_com0)                     -> cstate       (controller state, a PyTree)
    update(t, mode_detected, meas, cstate, params)  -> cstate       (discrete logic, at sample
                                                                      instants and after jumps)
    output(t, mode_detected, meas, cstate, params)  -> u = (F1, F2) (the continuous law, also at
                                                                      every Runge-Kutta stage)

and calling it, `controller(t, mode_detected, meas, cstate, params) -> (u, cstate)`, does both.
The engine clips u to [F_min, F_max].

A controller whose output selects among several laws (a hybrid controller's phases) may say so:
the class attribute `laws` (a static int, default 1), `law(cstate)` -> () int32 in [0, laws),
and `output(..., law=k)` evaluating law k alone. The engine's main path then evaluates, on each
step, only the laws some running run of its batch is in, each alone, and gives each run its own
law's result (`integrate.by_law`): one law on most steps instead of all of them.

A sensor maps the true hybrid state to what the controller sees:

    sensor.draw(key, dtype, n)                       -> draws (the randomness of n samples, a
                                                                PyTree with leading axis n)
    sensor(draw, t, mode, xi, u_prev, params)        -> (mode_detected, Measurement)

`key` is the run's PRNG key folded with the index of a block of `integrate.DRAW_BLOCK`
samples, so noise is reproducible per run and independent of the batch. The engine draws one
block at a time and reuses a sample's draw at every Runge-Kutta stage of that step (the noise
is held over the sample period). A sensor class whose measured state and detected mode are
functions of the true mode and state alone (the noise, if any, on F̂_Z only) says so with
`measures_state_exactly = True`, as PerfectSensor and NoisySensor do: the engine's carried
input (`Controller.output_reads_force`) relies on it, and is not used with any other sensor.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._pytree import pytree_dataclass
from .model import FF, LL, TL, foot_heights, force_z, to_com

__all__ = ["Measurement", "Controller", "ConstantInput", "constant_input", "PerfectSensor",
           "NoisySensor", "contact_mode"]


class Measurement(NamedTuple):
    """What the controller measures: the centre-of-mass state (x, ẋ, z, ż, θ, θ̇), shape (6,),
    and the force-sensor reading F̂_Z [N] (Sec. VI)."""

    x_com: jax.Array
    f_z: jax.Array


class Controller:
    """Base class of controllers; subclasses are `pytree_dataclass`es."""

    laws = 1  #: number of control laws `output` selects among (see the module docstring)

    #: Whether `output` reads the force measurement meas.f_z. Where it does not, the output
    #: at a time is a function of that time, the measured state, `output_state(cstate)` and
    #: the controller's and vehicle's parameters alone, and the engine takes a sample's output
    #: from the previous step's end point (the law at the same time and state, with the same
    #: output_state) instead of evaluating the law there again (`integrate`, "the input
    #: carried over").
    output_reads_force = True

    def output_state(self, cstate):
        """The part of `cstate` that `output`, `law` and `reference` read (a PyTree); an
        update that leaves it bit for bit as it was leaves the output as it was."""
        return cstate

    def law(self, cstate):
        """The index () int32 of the law `output` applies in controller state `cstate`."""
        return jnp.zeros((), jnp.int32)

    def init(self, params, mode0, x_com0):
        return ()

    def update(self, t, mode, meas, cstate, params):
        return cstate

    def update_batch(self, t, mode, meas, cstate, params):
        """`update` of every run of a batched controller (every leaf of self, mode, meas,
        cstate and params with a leading axis B; t shared). The engine's main path calls this:
        a controller whose update computes something that only its switches use (an anchor)
        overrides it to compute that under a batch-level condition (`lax.cond` on "some run
        switches"), each run's result the same as `update`'s."""
        return jax.vmap(lambda c, md, m, cs, p: c.update(t, md, m, cs, p))(
            self, mode, meas, cstate, params)

    def output(self, t, mode, meas, cstate, params):
        raise NotImplementedError

    def __call__(self, t, mode, meas, cstate, params):
        cstate = self.update(t, mode, meas, cstate, params)
        return self.output(t, mode, meas, cstate, params), cstate


@pytree_dataclass
class ConstantInput(Controller):
    """Open-loop constant rotor forces u = (F1, F2) [N], shape (2,)."""

    u: jax.Array

    def output(self, t, mode, meas, cstate, params):
        return jnp.asarray(self.u, params.dtype) + jnp.zeros_like(t)[None]


def constant_input(f1, f2, dtype=None) -> ConstantInput:
    """The open-loop controller that applies F1, F2 [N] for all time."""
    return ConstantInput(u=jnp.asarray([f1, f2], dtype))


@pytree_dataclass
class PerfectSensor:
    """Noise-free sensing: the detected mode is the true mode and F̂_Z = F_Z(θ, u_prev)."""

    measures_state_exactly = True  # (the module docstring)

    def draw(self, key, dtype, n=None):
        return ()

    def __call__(self, draw, t, mode, xi, u_prev, params):
        x_com = to_com(mode, xi, params)
        return mode, Measurement(x_com=x_com, f_z=force_z(x_com[4], u_prev, params))


def contact_mode(x_com, params, tol):
    """The mode the foot contact switches report: both feet within `tol` [m] of the ground ->
    LL, one -> TL, none -> FF."""
    (h1, _), (h2, _) = foot_heights(x_com, params)
    n = (h1 <= tol).astype(jnp.int32) + (h2 <= tol).astype(jnp.int32)
    return jnp.where(n == 2, LL, jnp.where(n == 1, TL, FF)).astype(jnp.int32)


@pytree_dataclass
class NoisySensor:
    """Force sensor with noise and foot contact switches (Sec. VI).

    F̂_Z = F_Z(θ, u_prev) + n, n = bias + uniform·U(−1, 1) + gaussian·N(0, 1) [N], drawn afresh
    at every sample from the run's key (the paper's assumption is |n| <= σ1: uniform = σ1,
    gaussian = bias = 0). The detected mode comes from the contact switches (`contact_mode`,
    noise-free, threshold contact_tol [m]); the true mode is never shown to the controller.
    All amplitudes are leaves: changing the noise kind does not recompile.
    """

    measures_state_exactly = True  # the noise is on F̂_Z only (the module docstring)

    uniform: float = 0.0
    gaussian: float = 0.0
    bias: float = 0.0
    contact_tol: float = 1e-3

    def noise(self, key, dtype, shape=()):
        """Noise samples n [N] of `shape`, independent draws from `key`."""
        ku, kg = jax.random.split(key)
        return (self.bias + self.uniform * jax.random.uniform(ku, shape, dtype, -1.0, 1.0)
                + self.gaussian * jax.random.normal(kg, shape, dtype))

    def draw(self, key, dtype, n=None):
        """The noise of n samples [N], shape (n,) (a scalar with n None)."""
        return self.noise(key, dtype, () if n is None else (n,))

    def draw_batch(self, keys, dtype, n):
        """`draw(keys[i], dtype, n)` for every run i of a batched sensor (leaves (B,)): (B, n).

        The same numbers; the Gaussian draws (the costlier half) are skipped, under a
        batch-level condition, when no run of the batch has a Gaussian part (its term is
        then 0 · N(0, 1) = 0)."""
        ku, kg = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
        u = jax.vmap(lambda k: jax.random.uniform(k, (n,), dtype, -1.0, 1.0))(ku)
        base = self.bias[:, None] + self.uniform[:, None] * u

        def gauss(base):
            return base + self.gaussian[:, None] * jax.vmap(
                lambda k: jax.random.normal(k, (n,), dtype))(kg)

        return jax.lax.cond(jnp.any(self.gaussian != 0), gauss, lambda base: base, base)

    def __call__(self, draw, t, mode, xi, u_prev, params):
        x_com = to_com(mode, xi, params)
        f_z = force_z(x_com[4], u_prev, params) + draw
        return contact_mode(x_com, params, self.contact_tol), Measurement(x_com=x_com, f_z=f_z)
