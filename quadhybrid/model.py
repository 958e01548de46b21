"""The paper's hybrid automaton (Q, D, f, E, G, R) for the planar quadrotor (Sec. II).

Every function here is pure, `jit`- and `vmap`-able, works in float32 and float64 (the dtype of
its inputs), and takes the mode as a (possibly traced) integer. Mode dispatch uses `lax.switch`;
under `vmap` every branch then runs and the results are selected, so each branch is kept
NaN-safe (the double-`where` trick) for states outside its own domain.

Shapes, for one run: `xi` is (6,) in the mode's coordinates — FF: (x, ẋ, z, ż, θ, θ̇);
TL and LL: (α, α̇, z, ż, θ, θ̇) — and `u` = (F1, F2) is (2,) [N]. Batch with `vmap`.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from . import trig
from .params import Params, Vehicle

__all__ = [
    "LL", "TL", "FF", "MODE_NAMES",
    "force_z", "torque_contact", "h_alpha", "h_theta", "g_matrix", "l_matrix",
    "virtual_forces", "rotor_forces", "rotor_pair", "f_theta_tl",
    "flow", "flow_ff", "flow_tl", "flow_ll", "flow_fused", "guard", "reset", "reset_fused",
    "to_com", "contact_coordinates", "tl_state", "ll_state",
    "contact_height", "foot_heights", "theta_max",
]

#: Mode codes (Sec. II-B.1): landed, one contact (take-off and landing), free flight.
LL, TL, FF = 0, 1, 2
MODE_NAMES = ("LL", "TL", "FF")


def theta_max(v: Vehicle):
    """Upper end π/2 − γ of the TL domain D(TL) [rad]; reaching it is an overturn."""
    return jnp.pi / 2 - v.gamma


# --- The two guard functions (Sec. II-B.5) -------------------------------------------------

def force_z(theta, u, params: Params):
    """F_Z = (F1 + F2) cos θ − m g: net vertical force [N] (Sec. II-B.5)."""
    v = params.vehicle
    return (u[0] + u[1]) * trig.cos(theta) - v.m * v.g  # F_Z, Sec. II-B.5


def torque_contact(theta, u, params: Params):
    """F_τ = (F1 + F2) ℓ_g + (F1 − F2) r − m g ℓ cos(θ + γ): torque about P2 [N m]."""
    v = params.vehicle
    return (u[0] + u[1]) * v.l_g + (u[0] - u[1]) * v.r - v.m * v.g * v.ell * trig.cos(
        theta + v.gamma)  # F_tau, Sec. II-B.5


# --- TL dynamics: eqs. (4)-(6), (10), (11) -------------------------------------------------

def _safe_tl_angle(theta, v: Vehicle):
    """θ where it lies in D(TL), 0 elsewhere, so that 1/cos(θ+γ) stays finite (double where)."""
    return jnp.where(theta < theta_max(v), theta, jnp.zeros_like(theta))


def h_alpha(theta, theta_dot, alpha_dot, lam_h, v: Vehicle):
    """h_α of eq. (5) [m/s^2]."""
    c = trig.cos(theta + v.gamma)
    return (v.g * trig.tan(theta + v.gamma) - v.ell / c * theta_dot**2
            - lam_h / (v.m * c**2) * alpha_dot)  # eq. (5)


def h_theta(theta, theta_dot, alpha_dot, lam_h, v: Vehicle):
    """h_θ of eq. (6) [rad/s^2]."""
    c = trig.cos(theta + v.gamma)
    s = trig.sin(theta + v.gamma)
    return (-v.g / (v.ell * c) + trig.tan(theta + v.gamma) * theta_dot**2
            + lam_h * s / (v.m * v.ell * c**2) * alpha_dot)  # eq. (6)


def g_matrix(theta, v: Vehicle):
    """G(θ) of eq. (10), shape (2, 2)."""
    s = trig.sin(theta)
    return jnp.stack([jnp.stack([s, s]), jnp.stack([v.l_g + v.r, v.l_g - v.r])])  # eq. (10)


def l_matrix(theta, v: Vehicle):
    """L(θ) of eq. (10), shape (2, 2)."""
    ls = v.ell * trig.sin(theta + v.gamma)
    one = jnp.ones_like(ls)
    return v.m * jnp.stack([jnp.stack([one, ls]), jnp.stack([ls, v.ell**2 * one])])  # eq. (10)


def f_theta_tl(theta, f_sum, f_diff, v: Vehicle):
    """F_θ from (F1 + F2, F1 − F2), eq. (11) [rad/s^2]."""
    c = trig.cos(theta + v.gamma)
    return (f_sum * (v.l_g - v.ell * trig.sin(theta) * trig.sin(theta + v.gamma))
            + f_diff * v.r) / (v.m * v.ell**2 * c**2)  # eq. (11)


def virtual_forces(theta, u, v: Vehicle):
    """(F_α, F_θ) = L(θ)⁻¹ G(θ) (F1, F2), the inverse of eq. (10) [m/s^2, rad/s^2].

    Defined for every θ < π/2 − γ, also θ = 0 (only G is singular there, and G is not inverted).
    """
    f_sum, f_diff = u[0] + u[1], u[0] - u[1]
    c = trig.cos(theta + v.gamma)
    s = trig.sin(theta + v.gamma)
    f_theta = f_theta_tl(theta, f_sum, f_diff, v)
    # First row of L⁻¹G: (ℓ² (G u)_1 − ℓ s (G u)_2) / (m ℓ² c²)  (inverse of eq. 10)
    torque = f_sum * v.l_g + f_diff * v.r
    f_alpha = (f_sum * trig.sin(theta) - s / v.ell * torque) / (v.m * c**2)
    return f_alpha, f_theta


def rotor_pair(f_sum, f_diff):
    """(F1, F2) [N] from F1 + F2 and F1 − F2: ((Σ + Δ)/2, (Σ − Δ)/2), shape (2,) + the
    inputs' broadcast shape (a stack of the two rows).

    Written as Σ + (1, −1) Δ, not as a stack of two rows: XLA's CPU backend computes each row
    of a fused stack on its own, so both rows would recompute Σ and Δ, a controller law's
    whole arithmetic; broadcast, Σ and Δ are computed once (an expensive operation is not
    fused into a consumer that reads its elements more than once). The same bits: (−1) Δ is
    exact."""
    f_sum, f_diff = jnp.broadcast_arrays(f_sum, f_diff)
    sign = jnp.asarray([1.0, -1.0], jnp.result_type(f_sum, f_diff)).reshape(
        (2,) + (1,) * f_diff.ndim)
    return (f_sum + sign * f_diff) / 2


def rotor_forces(theta, f_alpha, f_theta, v: Vehicle):
    """(F1, F2) = G(θ)⁻¹ L(θ) (F_α, F_θ), eq. (10) [N]. Singular at θ = 0 (sin θ = 0): within
    1e-6 rad of it θ is taken at ±1e-6 rad, its own side, so the result stays finite (and its
    gradient, the double where) where a branch evaluates the law or the inversion at θ = 0
    unselected, e.g. the (α, θ) law of a batch-mate still level."""
    theta = jnp.where(jnp.abs(theta) > 1e-6, theta, jnp.where(theta < 0, -1e-6, 1e-6))
    ls = v.ell * trig.sin(theta + v.gamma)
    w1 = v.m * (f_alpha + ls * f_theta)           # (L Fv)_1 = (F1 + F2) sin θ
    w2 = v.m * (ls * f_alpha + v.ell**2 * f_theta)  # (L Fv)_2 = (F1+F2) ℓ_g + (F1-F2) r
    f_sum = w1 / trig.sin(theta)
    f_diff = (w2 - f_sum * v.l_g) / v.r
    return rotor_pair(f_sum, f_diff)  # eq. (10)


# --- Flow maps f(q, ξ, u) (Sec. II-B.3) ----------------------------------------------------

def flow_ff(xi, u, params: Params):
    """ξ̇ in FF, eq. (2); ξ = (x, ẋ, z, ż, θ, θ̇)."""
    v, e = params.vehicle, params.env
    _, xd, _, zd, th, thd = xi
    f_sum = u[0] + u[1]
    xdd = (f_sum * trig.sin(th) - e.lam_x * xd) / v.m               # eq. (2), first row
    zdd = (f_sum * trig.cos(th) - v.m * v.g - e.lam_z * zd) / v.m   # eq. (2), second row
    thdd = (u[0] - u[1]) * v.r / v.J                                # eq. (2), third row
    return jnp.stack([xd, xdd, zd, zdd, thd, thdd])


def tl_accelerations(xi, u, params: Params):
    """(α̈, θ̈) in TL from eq. (4): α̈ = F_α + h_α, θ̈ = F_θ + h_θ."""
    v, e = params.vehicle, params.env
    _, ad, _, _, th, thd = xi
    th = _safe_tl_angle(th, v)
    f_alpha, f_theta = virtual_forces(th, u, v)
    add = f_alpha + h_alpha(th, thd, ad, e.lam_h, v)  # eq. (4)
    thdd = f_theta + h_theta(th, thd, ad, e.lam_h, v)  # eq. (4)
    return add, thdd


def flow_tl(xi, u, params: Params):
    """ξ̇ in TL, eqs. (4)-(6); ξ = (α, α̇, z, ż, θ, θ̇) with z = β + ℓ sin(θ+γ) slaved to θ."""
    v = params.vehicle
    _, ad, _, _, th, thd = xi
    add, thdd = tl_accelerations(xi, u, params)
    th = _safe_tl_angle(th, v)
    zd, zdd = contact_rates(th, thd, v, thdd)
    return jnp.stack([ad, add, zd, zdd, thd, thdd])


def flow_ll(xi, u, params: Params):
    """ξ̇ in LL, eq. (7): m α̈ = −λH α̇; z, θ fixed."""
    v, e = params.vehicle, params.env
    ad = xi[1]
    zero = jnp.zeros_like(ad)
    return jnp.stack([ad, -e.lam_h * ad / v.m, zero, zero, zero, zero])  # eq. (7)


FLOWS = (flow_ll, flow_tl, flow_ff)  #: the flow maps indexed by mode (LL, TL, FF)


def flow(mode, xi, u, params: Params):
    """The flow map f(q, ξ, u) → ξ̇ (Sec. II-B.3), `mode` a traced or static int."""
    return lax.switch(mode, FLOWS, xi, u, params)


def flow_fused(mode, xi, u, params: Params):
    """`flow` as a select over all three modes: what `vmap` makes of the switch anyway, but a
    smaller program (no branch bodies) — the form the batched engine uses."""
    ll, tl, ff = (f(xi, u, params) for f in FLOWS)
    return jnp.where(mode == FF, ff, jnp.where(mode == TL, tl, ll))


# --- Geometry -------------------------------------------------------------------------------

def contact_height(theta, params: Params, beta=None):
    """Height β + ℓ sin(θ + γ) of the centre of mass with P2 on the ground [m] (Sec. II-A.2);
    beta [m] the ground's height (default the true one, params.env.beta)."""
    v = params.vehicle
    beta = params.env.beta if beta is None else beta
    return beta + v.ell * trig.sin(theta + v.gamma)


def contact_rates(theta, theta_dot, v: Vehicle, theta_ddot=None):
    """ż [m/s] of the centre of mass with P2 on the ground, the rate of `contact_height`;
    with theta_ddot [rad/s²], (ż, z̈) [m/s, m/s²]. P1's, its mirror, at (−θ, −θ̇, −θ̈)."""
    c = trig.cos(theta + v.gamma)
    zd = v.ell * c * theta_dot  # ż = ℓ cos(θ+γ) θ̇ (Sec. II-A.2)
    if theta_ddot is None:
        return zd
    return zd, v.ell * (c * theta_ddot - trig.sin(theta + v.gamma) * theta_dot**2)


def tl_state(alpha, alpha_dot, theta, theta_dot, params: Params, beta=None):
    """The TL state ξ = (α, α̇, z, ż, θ, θ̇) (6,) with z, ż on the contact constraint:
    z = β + ℓ sin(θ+γ), ż = ℓ cos(θ+γ) θ̇ (Sec. II-A.2); beta as in `contact_height`."""
    zd = contact_rates(theta, theta_dot, params.vehicle)
    return jnp.stack([alpha, alpha_dot, contact_height(theta, params, beta), zd, theta, theta_dot])


def foot_heights(xi_ff, params: Params, xi_dot=None):
    """Heights above the ground of P1 and P2 for an FF state, and their rates [m, m/s].

    P2 = (x + ℓ cos(θ+γ), z − ℓ sin(θ+γ)); P1 is its mirror, (x − ℓ cos(γ−θ), z − ℓ sin(γ−θ)).
    Returns ((h1, h1_dot), (h2, h2_dot)); with xi_dot (6,), the FF state's rate (flow_ff),
    ((h1, h1_dot, h1_ddot), (h2, h2_dot, h2_ddot)), the accelerations in m/s².
    """
    v = params.vehicle
    _, _, z, zd, th, thd = xi_ff
    # z less the height it would have with the foot on the ground: h2 ≤ 0 exactly when
    # G(FF, TL)'s z ≤ contact_height(θ) holds (`guard`), so the event's sign and the guard's
    # agree; h1 is its mirror, P1's
    h1, h2 = z - contact_height(-th, params), z - contact_height(th, params)
    if xi_dot is None:
        return ((h1, zd - contact_rates(-th, -thd, v)),
                (h2, zd - contact_rates(th, thd, v)))
    zdd, thdd = xi_dot[3], xi_dot[5]  # the rates' time derivatives
    r1, r1d = contact_rates(-th, -thd, v, -thdd)
    r2, r2d = contact_rates(th, thd, v, thdd)
    return (h1, zd - r1, zdd - r1d), (h2, zd - r2, zdd - r2d)


def to_com(mode, xi, params: Params):
    """The centre-of-mass state (x, ẋ, z, ż, θ, θ̇) from a state in `mode`'s coordinates.

    Inverse of eq. (1): x = α − ℓ cos(θ+γ), ẋ = α̇ + ℓ sin(θ+γ) θ̇ in TL and LL.
    """
    v = params.vehicle
    a, ad, z, zd, th, thd = xi
    x = a - v.ell * trig.cos(th + v.gamma)       # eq. (1)
    xd = ad + v.ell * trig.sin(th + v.gamma) * thd
    contact = jnp.stack([x, xd, z, zd, th, thd])
    return jnp.where(mode == FF, xi, contact)


def contact_coordinates(x_com, params: Params):
    """(α, α̇) [m, m/s] of the foot P2 from a centre-of-mass state (x, ẋ, z, ż, θ, θ̇)."""
    v = params.vehicle
    x, xd, _, _, th, thd = x_com
    return (x + v.ell * trig.cos(th + v.gamma),              # eq. (1)
            xd - v.ell * trig.sin(th + v.gamma) * thd)


# --- Guards G(q1, q2) (Sec. II-B.5, read as in MODEL_NOTES) --------------------------------

def _false(xi, u, params):
    return jnp.zeros((), bool)


def _g_ll_tl(xi, u, params):
    return (torque_contact(xi[4], u, params) >= 0) | (xi[4] > 0)


def _g_ll_ff(xi, u, params):
    return force_z(xi[4], u, params) >= 0


def _g_tl_ll(xi, u, params):
    return (xi[4] <= 0) & (torque_contact(xi[4], u, params) < 0)


def _g_tl_ff(xi, u, params):
    return force_z(xi[4], u, params) >= 0


def _g_ff_ll(xi, u, params):
    level = jnp.abs(xi[4]) <= params.vehicle.level_tol
    low = xi[2] <= contact_height(0.0, params)  # the landed height β + ℓ sin γ
    return level & low & (force_z(xi[4], u, params) < 0)


def _g_ff_tl(xi, u, params):
    # The garbled line of the paper read as z <= β + ℓ sin(θ+γ) ∧ F_Z < 0 (MODEL_NOTES).
    return (xi[2] <= contact_height(xi[4], params)) & (force_z(xi[4], u, params) < 0)


_GUARDS = (
    _false, _g_ll_tl, _g_ll_ff,
    _g_tl_ll, _false, _g_tl_ff,
    _g_ff_ll, _g_ff_tl, _false,
)


def guard(q_from, q_to, xi, u, params: Params):
    """Whether (ξ, u) lies in the guard set G(q_from, q_to) of Sec. II-B.5 (bool; False if equal).

    `xi` is in q_from's coordinates and is assumed to lie in the domain D(q_from). These are
    the sets as the paper states them; the engine's jump rules (`integrate._instant`) build on
    them and differ where rounding or the model's gaps demand (MODEL_NOTES): G(LL, TL)'s
    F_τ >= 0 is read beyond rounding there (F_τ > 64 ulp of m g ℓ), and TL -> LL
    also takes the impact of P1 with F_τ >= 0.
    """
    return lax.switch(q_from * 3 + q_to, _GUARDS, xi, u, params)


# --- Resets R(q1, q2) (Sec. II-B.6) ---------------------------------------------------------

def _r_identity(xi, u, params):
    return xi


def ll_state(alpha, alpha_dot, params: Params):
    """The LL state (α, α̇, z, 0, 0, 0) (6,), z on the landed height β + ℓ sin γ [m]."""
    zero = jnp.zeros_like(alpha)
    return jnp.stack([alpha, alpha_dot, contact_height(zero, params), zero, zero, zero])


def _r_to_ll(xi, u, params):
    return ll_state(xi[0], xi[1], params)  # R(*, LL) (Sec. II-B.6)


def _r_ff_ll(xi, u, params):
    a, ad = contact_coordinates(xi, params)
    return _r_to_ll(xi.at[0].set(a).at[1].set(ad), u, params)


def _r_ff_tl(xi, u, params):
    # R(FF, TL): α from eq. (1), foot velocity α̇ continuous, ż kept, θ̇⁺ = ż / (ℓ cos(θ+γ))
    # (the contact's ż = ℓ cos(θ+γ) θ̇ solved for θ̇: ∂z/∂θ is `contact_rates` at θ̇ = 1);
    # z projected on the contact constraint (it differs by the localisation error only).
    v = params.vehicle
    _, _, _, zd, th, _ = xi
    a, ad = contact_coordinates(xi, params)
    thd = zd / contact_rates(_safe_tl_angle(th, v), 1.0, v)
    return jnp.stack([a, ad, contact_height(th, params), zd, th, thd])


def _r_to_ff(xi, u, params):
    # R(*, FF): x = α − ℓ cos(θ+γ), ẋ = α̇ + ℓ sin(θ+γ) θ̇; z, ż, θ, θ̇ kept.
    return to_com(TL, xi, params)


_RESETS = (
    _r_identity, _r_identity, _r_to_ff,
    _r_to_ll, _r_identity, _r_to_ff,
    _r_ff_ll, _r_ff_tl, _r_identity,
)


def reset(q_from, q_to, xi, u, params: Params):
    """The reset map R(q_from, q_to, ξ, u) → ξ⁺ of Sec. II-B.6, including the α ↔ x change."""
    return lax.switch(q_from * 3 + q_to, _RESETS, xi, u, params)


def reset_fused(q_from, q_to, xi, u, params: Params):
    """`reset` as a select over the distinct maps (the batched engine's form)."""
    to_ff = _r_to_ff(xi, u, params)
    to_ll = _r_to_ll(xi, u, params)
    ff_ll = _r_ff_ll(xi, u, params)
    ff_tl = _r_ff_tl(xi, u, params)
    out = jnp.where(q_to == FF, to_ff, xi)
    out = jnp.where(q_to == LL, jnp.where(q_from == FF, ff_ll, to_ll), out)
    out = jnp.where((q_from == FF) & (q_to == TL), ff_tl, out)
    return jnp.where(q_from == q_to, xi, out)
