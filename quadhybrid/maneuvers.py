"""Reference maneuvers by model inversion (Sec. IV).

Each reference is a pure function of time (and of the anchor it was started from), carried as a
*jet*: the value and its time derivatives up to order 4 (shape (5,)), in closed form for the
C⁴ smoothstep and polynomial profiles used here. (Nested `jax.jvp` gives the same numbers —
`derivatives`, used by the tests — but its program doubles with each order, and the controller
is traced at every Runge-Kutta stage.) Single maneuvers here:

- FF-single (Sec. IV-B): from x*(t), z*(t) to θ*, F1* + F2*, F1* − F2* (λz0 in the
  denominator: the paper's λx0 there is a typo, MODEL_NOTES).
- TL-single (eqs. 8-10): from θ*(t), α*(t) to F_α*, F_θ*, then (F1*, F2*) by G⁻¹L; and the
  θ-only variant (eq. 11) with (F1 + F2)* a design input, for θ near 0 where G is singular.

The transition maneuvers (take-off, landing) are built in `control.py` from these, the
approach designs (`TakeoffDesign`, `LandingDesign`) and anchors taken at each switch.
Times in s, angles in rad, forces in N; every function takes scalars (vmap for batches).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import trig
from .model import (FF, TL, contact_height, f_theta_tl, force_z, h_alpha, h_theta, rotor_forces,
                    rotor_pair, torque_contact, virtual_forces)
from .params import Params

__all__ = [
    "ramp_jet", "smoothstep", "polynomial_jet", "derivatives",
    "FFRef", "ff_inversion", "ff_accelerations_for",
    "TLRef", "tl_inversion", "tl_theta_only_inversion",
    "tl_alpha_acc", "f_diff_for_f_theta",
    "robustness_margins", "force_z_bounds", "ff_numerator_denominator",
]

# 9th-order smoothstep S(s), s in [0, 1]: S(0) = 0, S(1) = 1, derivatives 1-4 vanish at both
# ends, so profiles built from it are C⁴ (Sec. IV-B asks C⁴ x*, z*).
_S = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
_S_INT = (_S, _S.integ(), _S.integ(2))  # S, ∫S, ∫∫S (from 0)
ORDER = 4  # derivatives carried by a jet


def _polyval(poly, s):
    return jnp.polyval(jnp.asarray(poly.coef[::-1], dtype=jnp.result_type(s)), s)


def ramp_jet(tau, T, k: int = 0):
    """Jet (value and derivatives 1..4 in τ, shape (5,)) of the k-th integral of S(τ/T).

    k = 0: the C⁴ step from 0 (τ <= 0) to 1 (τ >= T); k = 1: a unit velocity ramped in;
    k = 2: a unit acceleration ramped in. Beyond T the k-th integral continues as the
    polynomial of degree k that the vanishing derivatives of S at 1 leave.
    """
    s = jnp.clip(tau / T, 0.0, 1.0)
    poly = _S_INT[k]
    jet = [T ** (k - j) * _polyval(poly.deriv(j) if j else poly, s) for j in range(ORDER + 1)]
    e = jnp.maximum(tau - T, 0.0)
    if k >= 1:
        c1 = T ** (k - 1) * float(_S_INT[k].deriv(1)(1.0))  # the (k-1)-th integral at T
        jet[0] = jet[0] + (c1 * e if k == 1 else float(_S_INT[1](1.0)) * T * e + 0.5 * e**2)
        if k == 2:
            jet[1] = jet[1] + e
    return jnp.stack(jet)


def smoothstep(tau, T):
    """S(τ/T) clipped to [0, 1]: the C⁴ step from 0 (τ <= 0) to 1 (τ >= T)."""
    return ramp_jet(tau, T, 0)[0]


def polynomial_jet(coefs, tau):
    """Jet (5,) of Σ c_i τ^i for a short tuple of coefficients (low order first)."""
    out = []
    for j in range(ORDER + 1):
        val = jnp.zeros_like(tau)
        for i, c in enumerate(coefs):
            if i >= j:
                val = val + c * math.perm(i, j) * tau ** (i - j)
        out.append(val)
    return jnp.stack(out)


def derivatives(f, t, order: int):
    """(f(t), f'(t), ..., f^(order)(t)) of a scalar function by nested jvp.

    Exact but costly to trace (the program doubles per order): the engine uses jets, and the
    tests use this as the independent check of them.
    """
    fns = [f]
    for _ in range(order):
        prev = fns[-1]
        fns.append(lambda tt, prev=prev: jax.jvp(prev, (tt,), (jnp.ones_like(tt),))[1])
    return tuple(fn(t) for fn in fns)


# --- FF-single (Sec. IV-B) ---------------------------------------------------------------------

class FFRef(NamedTuple):
    """FF reference at one time: state ξ* = (x, ẋ, z, ż, θ, θ̇)* (6,), θ̈*, u* = (F1*, F2*),
    and cos θ*, tan θ* (from the inversion's N, D without trigonometry: eq. 17 uses tan θ*,
    Sec. V-C's u* = (F1* + F2*) cos θ* uses cos θ*)."""

    xi: jax.Array
    theta_dd: jax.Array
    u: jax.Array
    cos_theta: jax.Array
    tan_theta: jax.Array


def ff_numerator_denominator(xd, xdd, zd, zdd, params: Params):
    """N = m ẍ* + λx0 ẋ*, D = m g + m z̈* + λz0 ż* [N] of Sec. IV-B's θ* = atan2(N, D)."""
    v, n = params.vehicle, params.nominal
    N = v.m * xdd + n.lam_x0 * xd                     # Sec. IV-B numerator
    D = v.m * v.g + v.m * zdd + n.lam_z0 * zd         # Sec. IV-B denominator (λz0: typo fixed)
    return N, D


def ff_inversion(x_jet, z_jet, params: Params) -> FFRef:
    """Invert eq. (2) along C⁴ x*(t), z*(t) given as jets (5,) (Sec. IV-B), nominal λx0, λz0.

    θ* = atan2(N, D), N = m ẍ* + λx0 ẋ*, D = m g + m z̈* + λz0 ż*;  F1* + F2* = D / cos θ*;
    F1* − F2* = (J / r) θ̈*, with θ̇*, θ̈* by the chain rule of atan2.
    """
    v, n = params.vehicle, params.nominal
    x, xd, xdd, x3, x4 = x_jet
    z, zd, zdd, z3, z4 = z_jet
    N, D = ff_numerator_denominator(xd, xdd, zd, zdd, params)
    Nd, Ndd = v.m * x3 + n.lam_x0 * xdd, v.m * x4 + n.lam_x0 * x3
    Dd, Ddd = v.m * z3 + n.lam_z0 * zdd, v.m * z4 + n.lam_z0 * z3
    th = trig.atan2(N, D)                            # Sec. IV-B, θ*
    R = N**2 + D**2
    num = Nd * D - N * Dd
    thd = num / R
    thdd = ((Ndd * D - N * Ddd) * R - num * 2 * (N * Nd + D * Dd)) / R**2
    f_sum = jnp.sqrt(R)     # Sec. IV-B, F1* + F2* = D / cos θ*, and cos atan2(N, D) = D / √R
    f_diff = v.J / v.r * thdd                         # Sec. IV-B, F1* − F2*
    return FFRef(xi=jnp.stack([x, xd, z, zd, th, thd]), theta_dd=thdd,
                 u=rotor_pair(f_sum, f_diff),
                 cos_theta=D / f_sum, tan_theta=N / D)


def ff_accelerations_for(theta, theta_dot, xd, zd, zdd, params: Params):
    """ẍ* [m/s²] and x⃛* [m/s³] that give θ* = theta [rad] and θ̇* = theta_dot [rad/s] at
    ẋ* = xd, ż* = zd [m/s], z̈* = zdd [m/s²] and z⃛* = 0: `ff_inversion`'s equations (Sec.
    IV-B, nominal λx0, λz0) solved the other way. N = D tan θ*; N = m ẍ* + λx0 ẋ* solved
    for ẍ*; θ̇* = (Ṅ D − N Ḋ)/(N² + D²) solved for Ṅ, with Ḋ = λz0 z̈*; Ṅ = m x⃛* + λx0 ẍ*
    solved for x⃛*. Needs D > 0 and |θ| < π/2 (else atan2(N, D) is θ ± π)."""
    v, n = params.vehicle, params.nominal
    D = ff_numerator_denominator(xd, jnp.zeros_like(xd), zd, zdd, params)[1]
    N = trig.tan(theta) * D                          # Sec. IV-B, tan θ* = N / D
    xdd = (N - n.lam_x0 * xd) / v.m                  # Sec. IV-B numerator, for ẍ*
    Dd = n.lam_z0 * zdd                              # Ḋ at z⃛* = 0
    Nd = (theta_dot * (N**2 + D**2) + N * Dd) / D    # Sec. IV-B, θ̇* by atan2's chain rule
    return xdd, (Nd - n.lam_x0 * xdd) / v.m          # Ṅ = m x⃛* + λx0 ẍ*, for x⃛*


# --- TL-single (Sec. IV-A) -----------------------------------------------------------------

class TLRef(NamedTuple):
    """TL reference at one time: (α, α̇, α̈)*, (θ, θ̇, θ̈)*, virtual inputs and u* = (F1*, F2*)."""

    alpha: jax.Array      # (3,) α*, α̇*, α̈*
    theta: jax.Array      # (3,) θ*, θ̇*, θ̈*
    f_alpha: jax.Array
    f_theta: jax.Array
    u: jax.Array


def tl_inversion(alpha_jet, theta_jet, params: Params) -> TLRef:
    """Eqs. (8)-(10) along α*, θ* given as jets (at least 3 entries; θ* ≠ 0), with λH0."""
    v, lam = params.vehicle, params.nominal.lam_h0
    a, th = alpha_jet[:3], theta_jet[:3]
    f_alpha = a[2] - h_alpha(th[0], th[1], a[1], lam, v)  # eq. (8)
    f_theta = th[2] - h_theta(th[0], th[1], a[1], lam, v)  # eq. (9)
    u = rotor_forces(th[0], f_alpha, f_theta, v)           # eq. (10)
    return TLRef(alpha=a, theta=th, f_alpha=f_alpha, f_theta=f_theta, u=u)


def tl_theta_only_inversion(theta_jet, f_sum, alpha_dot, params: Params) -> TLRef:
    """The θ-only TL reference (Sec. IV-A, eq. 11): (F1 + F2)* = f_sum is a design input.

    F_θ* from eq. (9) needs α̇*, which the paper leaves "dependent on (F1 + F2)*": we use the
    α̇ given (the controller passes the measured one), which makes the θ inversion exact on
    the nominal plant. (F1 − F2)* then solves eq. (11).
    """
    v, lam = params.vehicle, params.nominal.lam_h0
    th = theta_jet[:3]
    f_theta = th[2] - h_theta(th[0], th[1], alpha_dot, lam, v)  # eq. (9)
    f_diff = f_diff_for_f_theta(th[0], f_sum, f_theta, params)
    u = rotor_pair(f_sum, f_diff)
    zero = jnp.zeros_like(f_theta)
    return TLRef(alpha=jnp.stack([zero, alpha_dot, zero]), theta=th, f_alpha=zero,
                 f_theta=f_theta, u=u)


def tl_alpha_acc(theta_jet, u, alpha_dot, params: Params):
    """α̈ [m/s^2] of the nominal TL model (eq. 4, λH0) at θ*, θ̇* = theta_jet[:2] under u (2,):
    the α̈* with which an α-reference continues a TL reference whose input is u (eq. 8 solved
    for α̈*, so that eqs. (8)-(10) give u back)."""
    v, lam = params.vehicle, params.nominal.lam_h0
    f_alpha, _ = virtual_forces(theta_jet[0], u, v)
    return f_alpha + h_alpha(theta_jet[0], theta_jet[1], alpha_dot, lam, v)  # eq. (4)


def f_diff_for_f_theta(theta, f_sum, f_theta, params: Params):
    """F1 − F2 that gives F_θ at angle θ with F1 + F2 = f_sum: eq. (11) solved for F1 − F2."""
    v = params.vehicle
    per_sum = f_theta_tl(theta, jnp.ones_like(f_sum), jnp.zeros_like(f_sum), v)
    per_diff = f_theta_tl(theta, jnp.zeros_like(f_sum), jnp.ones_like(f_sum), v)
    return (f_theta - per_sum * f_sum) / per_diff  # eq. (11) is linear in (F1+F2, F1−F2)


# --- ε-robustness check (Sec. IV) ----------------------------------------------------------

def _ball_points(theta, u, eps, v):
    """The points of the ε-ball |δθ| <= eps_θ, |δF1|, |δF2| <= eps_F around (θ, u) where the
    guard functions take their extremes: (θ (24,), u (24, 2)).

    F_Z and F_τ are affine in (F1, F2), so over the forces their extremes are at the box's
    four corners. In θ, F_Z's cos θ peaks at θ = 0 and F_τ's −cos(θ + γ) at θ = −γ, and the
    lower foot's depth ℓ sin(γ + |θ|) at |θ| = π/2 − γ; elsewhere they are monotone, so their
    extremes over the ball's θ interval are at its two ends or at those points, where the
    interval holds them (each clipped into it). Every θ is paired with every corner."""
    eps_th, eps_f = eps[1], eps[2]
    lo, hi = theta - eps_th, theta + eps_th
    one = jnp.ones_like(theta)
    inner = jnp.stack([0 * one, -v.gamma * one, (jnp.pi / 2 - v.gamma) * one,
                       (v.gamma - jnp.pi / 2) * one])
    thetas = jnp.concatenate([jnp.stack([lo, hi]), jnp.clip(inner, lo, hi)])
    signs = jnp.asarray(np.array(np.meshgrid([-1, 1], [-1, 1])).reshape(2, -1).T,
                        dtype=jnp.result_type(theta))
    th_c = jnp.repeat(thetas, signs.shape[0])
    u_c = u[None, :] + eps_f * jnp.tile(signs, (thetas.shape[0], 1))
    return th_c, u_c


def force_z_bounds(theta, u, eps, params: Params):
    """(min, max) of F_Z [N] over the ε-ball around (θ, u) (`_ball_points`); eps as in
    `robustness_margins`."""
    th_c, u_c = _ball_points(theta, u, eps, params.vehicle)
    fz = jax.vmap(force_z, in_axes=(0, 0, None))(th_c, u_c, params)
    return jnp.min(fz), jnp.max(fz)


def robustness_margins(mode, theta, u, z, eps, params: Params):
    """Margins of the ε-ball around a reference point against the guards that must not fire.

    For the reference (z*, θ*, F1*, F2*) at one time in `mode`, the worst value over the ball
    |δθ|, |δF1|, |δF2| <= eps[θ, F], |δz| <= eps[z], with the ground at its highest (β = β̄,
    the worst case of β <= β̄), of each guard function that must keep its sign (> 0 is robust):

      TL-single:  −F_Z (no lift-off), and θ or F_τ (no TL -> LL: the complement of
                  G(TL, LL) = {θ <= 0 ∧ F_τ < 0} is θ > 0 ∨ F_τ >= 0, where Sec. IV-A prints
                  F_τ < 0);
      FF-single:  height of the lower foot above β̄, or F_Z (either keeps FF); upright:
                  π/2 − |θ| (eq. 17's domain);
      all:        F_max − F_i and F_i − F_min (actuator limits).

    eps = (eps_z [m], eps_theta [rad], eps_f [N]).
    Returns a dict name -> margin (scalar; vmap over time for a profile), each the worst over
    the points where the guard functions take their extremes on the ball (`_ball_points`):
    exact for −F_Z, the actuator limits and, for |θ| <= π/2 − γ (D(TL)), staying airborne
    (where F_Z and the clearance rise and fall together); staying tilted is the conservative
    max(min θ, min F_τ) <= min over the ball of max(θ, F_τ).
    """
    v, nom = params.vehicle, params.nominal
    eps_z, eps_th, eps_f = eps
    th_c, u_c = _ball_points(theta, u, eps, v)
    fz = jax.vmap(force_z, in_axes=(0, 0, None))(th_c, u_c, params)
    ft = jax.vmap(torque_contact, in_axes=(0, 0, None))(th_c, u_c, params)
    beta_hi = nom.beta_bar
    # the lower foot: P2 at θ >= 0, its mirror P1 at θ < 0 (at the depth ℓ sin(γ + |θ|))
    clearance = (z - eps_z) - contact_height(jnp.abs(th_c), params, beta_hi)
    out = {
        "f_min": jnp.min(u) - eps_f - v.f_min,
        "f_max": v.f_max - (jnp.max(u) + eps_f),
    }
    tl = {"stay_on_ground": -jnp.max(fz),
          # complement of G(TL, LL) = {θ <= 0 ∧ F_τ < 0}: θ > 0 ∨ F_τ >= 0
          "stay_tilted": jnp.maximum(theta - eps_th, jnp.min(ft))}
    ff = {"stay_airborne": jnp.min(jnp.maximum(clearance, fz)),
          # eq. (17) sets F1 + F2 = u / cos θ and regulates tan θ: a reference that turns over
          # (|θ*| >= π/2, θ* = atan2(N, D) with D <= 0: a descent faster than gravity) is no
          # flight it can track
          "upright": math.pi / 2 - (jnp.abs(theta) + eps_th)}
    for name in ("stay_on_ground", "stay_tilted", "stay_airborne", "upright"):
        val = tl.get(name, ff.get(name))
        applies = (mode == TL) if name in tl else (mode == FF)
        out[name] = jnp.where(applies, val, jnp.inf)
    return out
