"""The automaton's maps against independent derivations: the Lagrangian (3), eq. (10), Sec. II-B."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import quadhybrid as qh
from quadhybrid import model

P64 = qh.paper_params(jnp.float64)
V = P64.vehicle
N = 256  # states per hypothesis example: one vmapped call each


def _random_tl_states(seed, n=N):
    rng = np.random.default_rng(seed)
    th = rng.uniform(-0.2, float(model.theta_max(V)) - 0.05, n)
    thd = rng.uniform(-3, 3, n)
    ad = rng.uniform(-2, 2, n)
    a = rng.uniform(-1, 1, n)
    u = rng.uniform(0, 15, (n, 2))
    z = 1.0 + float(V.ell) * np.sin(th + float(V.gamma))
    zd = thd * float(V.ell) * np.cos(th + float(V.gamma))
    xi = np.stack([a, ad, z, zd, th, thd], axis=1)
    return xi, u


def _lagrangian_solve(xi, u, lam_h):
    """Solve the 2x2 system (3) for (α̈, θ̈) with numpy: independent of eqs. (4)-(6)."""
    m, g, ell, lg, r, gam = (float(V.m), float(V.g), float(V.ell), float(V.l_g),
                             float(V.r), float(V.gamma))
    out = []
    for (a, ad, z, zd, th, thd), (f1, f2) in zip(xi, u):
        s, c = math.sin(th + gam), math.cos(th + gam)
        M = np.array([[m, m * ell * s], [m * ell * s, m * ell**2]])
        rhs = np.array([(f1 + f2) * math.sin(th) - lam_h * ad - m * ell * thd**2 * c,
                        (f1 + f2) * lg + (f1 - f2) * r - m * g * ell * c])
        out.append(np.linalg.solve(M, rhs))
    return np.array(out)


flow_b = jax.jit(jax.vmap(qh.flow, in_axes=(None, 0, 0, None)))


@given(seed=st.integers(0, 2**32 - 1))
def test_tl_flow_equals_lagrangian_solve(seed):
    xi, u = _random_tl_states(seed)
    got = np.asarray(flow_b(qh.TL, jnp.asarray(xi), jnp.asarray(u), P64))
    want = _lagrangian_solve(xi, u, float(P64.env.lam_h))
    # Both are O(1e1) double-precision evaluations of the same algebra: 1e-9 relative.
    np.testing.assert_allclose(got[:, 1], want[:, 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[:, 5], want[:, 1], rtol=1e-9, atol=1e-9)
    # ż follows the contact constraint z = β + ℓ sin(θ+γ): one product of O(1) float64
    # factors on either side, a few ulp (1e-16) apart; 1e-12 leaves a margin of ~1e4.
    zdot = xi[:, 5] * float(V.ell) * np.cos(xi[:, 4] + float(V.gamma))
    np.testing.assert_allclose(got[:, 2], zdot, rtol=1e-12, atol=1e-12)


@jax.jit
def _inversion_b(th, u):
    """For (N,) θ and (N, 2) u: (F_α, F_θ) (N,) each, the round trip (F1, F2) (N, 2), and
    G(θ), L(θ) (N, 2, 2) — one compiled program for every example."""
    fa, ft = jax.vmap(model.virtual_forces, in_axes=(0, 0, None))(th, u, V)
    back = jax.vmap(model.rotor_forces, in_axes=(0, 0, 0, None))(th, fa, ft, V)
    G = jax.vmap(model.g_matrix, in_axes=(0, None))(th, V)
    L = jax.vmap(model.l_matrix, in_axes=(0, None))(th, V)
    return fa, ft, back, G, L


@given(seed=st.integers(0, 2**32 - 1))
def test_inversion_10_round_trips(seed):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0.05, 1.2, N)  # away from θ = 0, where G(θ) is singular
    u = rng.uniform(0, 15, (N, 2))
    fa, ft, back, G, L = (np.asarray(a) for a in _inversion_b(jnp.asarray(th), jnp.asarray(u)))
    assert fa.shape == ft.shape == (N,) and back.shape == (N, 2)
    assert G.shape == L.shape == (N, 2, 2)
    # Conditioning of G ~ 1/sin θ >= 1/sin 0.05 = 20: 1e-10 absolute in N.
    np.testing.assert_allclose(back, u, rtol=0, atol=1e-10)
    # And (F_α, F_θ) = L⁻¹ G u, checked with numpy's matrix algebra on the stacked matrices;
    # L's condition number is O(10) on this range: 1e-10 relative.
    want = np.linalg.solve(L, (G @ u[:, :, None]))[:, :, 0]
    np.testing.assert_allclose(np.stack([fa, ft], axis=1), want, rtol=1e-10, atol=1e-12)


def test_rotor_forces_stay_finite_and_on_their_side_at_the_singularity():
    # eq. (10) divides by sin θ. A branch that evaluates it at θ = 0 unselected (a level
    # batch-mate's (α, θ) law) must give a finite value and a zero, not NaN, gradient through
    # the selecting where; within 1e-6 rad of 0 each side keeps the sign of F1 + F2 that
    # (F1 + F2) sin θ = m (F_α + ℓ sin(θ + γ) F_θ) gives it (positive F_α, F_θ: the sign of θ).
    def picked(th):
        return jnp.where(th > 0.1, model.rotor_forces(th, 1.0, 1.0, V).sum(), 0.0)

    assert float(jax.grad(picked)(0.0)) == 0.0
    for th in (-1e-7, -1e-3, 1e-7, 1e-3):
        f_sum = float(model.rotor_forces(th, 1.0, 1.0, V).sum())
        assert np.isfinite(f_sum) and np.sign(f_sum) == np.sign(th)


def test_f_theta_matches_eq11_and_ll_flow():
    th, u = 0.3, jnp.asarray([7.0, 4.0])
    fs, fd = 11.0, 3.0
    c = math.cos(0.3 + float(V.gamma))
    want = (fs * (float(V.l_g) - float(V.ell) * math.sin(0.3) * math.sin(0.3 + float(V.gamma)))
            + fd * float(V.r)) / (float(V.m) * float(V.ell) ** 2 * c**2)
    # float64, a dozen roundings of O(1) terms (1.1e-16 each): 1e-12 is a margin of ~1e4 ulp.
    assert float(model.virtual_forces(th, u, V)[1]) == pytest.approx(want, rel=1e-12)
    d = qh.flow(qh.LL, jnp.asarray([0.0, 2.0, 1.05, 0, 0, 0]), u, P64)
    # LL at θ = 0: α̈ = −λH α̇ / m = −20 (λH = 10, m = 1), products of small integers: exact
    np.testing.assert_allclose(d, [2.0, -10.0 * 2.0 / 1.0, 0, 0, 0, 0], rtol=1e-15, atol=0)


def test_ff_flow_eq2(dtype):
    p = qh.paper_params(dtype)
    xi = jnp.asarray([0.0, 1.0, 2.0, -1.0, 0.2, 0.5], dtype)
    u = jnp.asarray([6.0, 5.0], dtype)
    d = np.asarray(jax.jit(qh.flow)(qh.FF, xi, u, p))
    want = [1.0, (11 * math.sin(0.2) - 1.0) / 1.0, -1.0, 11 * math.cos(0.2) - 9.81 + 1.0, 0.5,
            1.0 * 0.5 / 0.5]
    # The rows subtract O(10) N terms (F cos θ ≈ 10.8, m g = 9.81) to O(1) results: the
    # absolute rounding is a few ulp of 10, 10·eps = 1.2e-6 (float32), 2.2e-15 (float64);
    # 1e-5 and 1e-12 leave that margin of ~8 and ~450 ulp.
    tol = 1e-5 if dtype == jnp.float32 else 1e-12
    np.testing.assert_allclose(d, want, rtol=tol, atol=tol)
    assert d.dtype == dtype


# --- Guards: truth table from Sec. II-B.5 (as read in MODEL_NOTES) ------------------------------

def _fz_zero_u(theta, extra_diff=0.0):
    """Inputs with F_Z = 0 at θ, F1 − F2 = extra_diff."""
    s = float(V.m * V.g) / math.cos(theta)
    return jnp.asarray([(s + extra_diff) / 2, (s - extra_diff) / 2])


@pytest.mark.parametrize("q_from,q_to,xi,u,expected", [
    # LL -> FF: F_Z >= 0
    (qh.LL, qh.FF, [0, 0, 1.0529, 0, 0, 0], [5.0, 5.0], True),
    (qh.LL, qh.FF, [0, 0, 1.0529, 0, 0, 0], [4.0, 4.0], False),
    # LL -> TL: F_τ >= 0; with F1 = F2, F_τ = ℓ_g F_Z (MODEL_NOTES): 0.3 * 0.19 > 0
    (qh.LL, qh.TL, [0, 0, 1.0529, 0, 0, 0], [5.0, 5.0], True),
    (qh.LL, qh.TL, [0, 0, 1.0529, 0, 0, 0], [4.0, 4.0], False),
    (qh.LL, qh.TL, [0, 0, 1.0529, 0, 0, 0], [4.0, 1.0], True),   # F_τ = 1.5 + 1.5 - 2.943 > 0
    # TL -> LL: θ <= 0 and F_τ < 0
    (qh.TL, qh.LL, [0, 0, 1.0529, 0, 0.0, 0], [1.0, 1.0], True),
    (qh.TL, qh.LL, [0, 0, 1.0529, 0, 0.1, 0], [1.0, 1.0], False),
    (qh.TL, qh.LL, [0, 0, 1.0529, 0, 0.0, 0], [6.0, 2.0], False),  # F_τ > 0
    # TL -> FF: F_Z >= 0
    (qh.TL, qh.FF, [0, 0, 1.1, 0, 0.2, 0], [5.2, 5.2], True),   # 10.4 cos 0.2 = 10.19 > 9.81
    (qh.TL, qh.FF, [0, 0, 1.1, 0, 0.2, 0], [4.9, 4.9], False),  # 9.8 cos 0.2 < 9.81
    # FF -> LL: θ = 0 (|θ| <= level_tol), z <= β + ℓ sin γ, F_Z < 0
    (qh.FF, qh.LL, [0, 0, 1.05, -1, 0.0, 0], [1.0, 1.0], True),
    (qh.FF, qh.LL, [0, 0, 1.05, -1, 0.01, 0], [1.0, 1.0], False),
    (qh.FF, qh.LL, [0, 0, 1.20, -1, 0.0, 0], [1.0, 1.0], False),
    (qh.FF, qh.LL, [0, 0, 1.05, -1, 0.0, 0], [6.0, 6.0], False),
    # FF -> TL: z <= β + ℓ sin(θ+γ), F_Z < 0
    # (its threshold at the micrometre: test_ff_to_tl_guard_switches_at_the_contact_height)
    (qh.FF, qh.TL, [0, 0, 1.20, -1, 0.1, 0], [1.0, 1.0], False),
    (qh.FF, qh.TL, [0, 0, 1.05, -1, 0.1, 0], [6.0, 6.0], False),
    # diagonal: never
    (qh.TL, qh.TL, [0, 0, 1.1, 0, 0.2, 0], [5.2, 5.2], False),
    # On the boundary F_Z = 0 (exactly: at θ = 0, F1 = F2 = m g / 2): the lift-off guards are
    # closed (F_Z >= 0), the contact guards open (F_Z < 0).
    (qh.LL, qh.FF, [0, 0, 1.0529, 0, 0, 0], _fz_zero_u(0.0), True),
    (qh.TL, qh.FF, [0, 0, 1.0529, 0, 0.0, 0], _fz_zero_u(0.0), True),
    (qh.FF, qh.LL, [0, 0, 1.05, -1, 0.0, 0], _fz_zero_u(0.0), False),
    (qh.FF, qh.TL, [0, 0, 1.0, -1, 0.0, 0], _fz_zero_u(0.0), False),
])
def test_guard_truth_table(q_from, q_to, xi, u, expected):
    xi, u = jnp.asarray(xi, jnp.float64), jnp.asarray(u, jnp.float64)
    assert bool(jax.jit(qh.guard)(q_from, q_to, xi, u, P64)) is expected


def test_ff_to_tl_guard_switches_at_the_contact_height():
    # FF -> TL: z <= β + ℓ sin(θ + γ) with F_Z < 0 (Sec. II-B.5), at θ = 0.1 rad: the height
    # from the paper's β, ℓ, γ in closed form, not the model's contact_height. 1 µm below is
    # in the guard, 1 µm above is not (1 µm is 10^10 times float64's rounding of a 1 m height).
    v = P64.vehicle
    z_contact = float(P64.env.beta) + float(v.ell) * math.sin(0.1 + float(v.gamma))
    for dz, expected in ((-1e-6, True), (1e-6, False)):
        xi = jnp.asarray([0, 0, z_contact + dz, -1, 0.1, 0], jnp.float64)
        u = jnp.asarray([1.0, 1.0], jnp.float64)  # F_Z < 0
        assert bool(jax.jit(qh.guard)(qh.FF, qh.TL, xi, u, P64)) is expected, dz


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64], ids=["f32", "f64"])
def test_the_contact_height_event_and_the_ff_tl_guard_agree_to_the_last_bit(dtype):
    # The engine localises FF -> TL on P2's height h2 and the guard reads z <= contact_height
    # (θ): at heights within a few ulp of the contact, h2 <= 0 must hold exactly where the
    # guard's height test does, else a step could cross one and not the other. z is set k
    # ulp (k = -4..4) from each θ's contact height; IEEE subtraction gives z − c <= 0 iff
    # z <= c, so the agreement is exact, with no tolerance.
    p = qh.paper_params(dtype)
    th = jnp.linspace(-0.6, 0.6, 257, dtype=dtype)
    c = jax.jit(jax.vmap(lambda t: model.contact_height(t, p)))(th)
    k = jnp.arange(-4, 5, dtype=dtype)
    z = jax.vmap(lambda ci: jax.vmap(
        lambda kk: ci + kk * (jnp.nextafter(ci, jnp.inf) - ci))(k))(c).reshape(-1)
    xi = jnp.stack([jnp.zeros_like(z), jnp.zeros_like(z), z, -jnp.ones_like(z),
                    jnp.repeat(th, k.size), jnp.zeros_like(z)], axis=1)

    @jax.jit
    def both(xi):
        h2 = jax.vmap(lambda x: model.foot_heights(x, p)[1][0])(xi)
        low = jax.vmap(lambda x: x[2] <= model.contact_height(x[4], p))(xi)
        return h2 <= 0, low

    event, guard = both(xi)
    assert 0 < int(guard.sum()) < guard.size  # both sides of the surface are sampled
    np.testing.assert_array_equal(event, guard)


def test_guard_vmaps_over_traced_modes():
    q_from = jnp.asarray([qh.LL, qh.LL, qh.TL, qh.FF])
    q_to = jnp.asarray([qh.FF, qh.TL, qh.FF, qh.LL])
    xi = jnp.asarray([[0, 0, 1.0529, 0, 0, 0]] * 4, jnp.float64)
    u = jnp.asarray([[5.0, 5.0]] * 4)
    got = jax.vmap(qh.guard, in_axes=(0, 0, 0, 0, None))(q_from, q_to, xi, u, P64)
    np.testing.assert_array_equal(got, [True, True, True, False])  # FF->LL needs F_Z < 0


# --- Resets (Sec. II-B.6) ------------------------------------------------------------------------

def _ff_energy(x_com, p):
    """Kinetic + potential energy with FF's inertia: m(ẋ²+ż²)/2 + Jθ̇²/2 + m g z."""
    v = p.vehicle
    return (0.5 * v.m * (x_com[1] ** 2 + x_com[3] ** 2) + 0.5 * v.J * x_com[5] ** 2
            + v.m * v.g * x_com[2])


def test_reset_ff_tl_keeps_contact_point_and_com():
    th = 0.15
    z = float(model.contact_height(th, P64))
    xi_ff = jnp.asarray([0.4, 0.7, z, -0.8, th, 0.3])
    xi_tl = qh.reset(qh.FF, qh.TL, xi_ff, jnp.zeros(2), P64)
    com = qh.to_com(qh.TL, xi_tl, P64)
    # Centre of mass and contact point in place (eq. 1): x = α − ℓ cos(θ+γ).
    np.testing.assert_allclose(np.asarray(com)[[0, 2, 4]], np.asarray(xi_ff)[[0, 2, 4]], atol=1e-12)
    # (every closed form here: a few roundings of O(1) float64 terms, so 1e-12 relative)
    assert float(xi_tl[0]) == pytest.approx(0.4 + float(V.ell) * math.cos(th + float(V.gamma)),
                                            rel=1e-12)
    # ż kept, θ̇⁺ = ż/(ℓ cos(θ+γ)), foot velocity α̇ continuous.
    assert float(xi_tl[3]) == pytest.approx(-0.8, rel=1e-12)
    assert float(xi_tl[5]) == pytest.approx(
        -0.8 / (float(V.ell) * math.cos(th + float(V.gamma))), rel=1e-12)
    foot_v = 0.7 - float(V.ell) * math.sin(th + float(V.gamma)) * 0.3
    assert float(xi_tl[1]) == pytest.approx(foot_v, rel=1e-12)
    # Energy change, measured with FF's energy: documented, not assumed to be a loss. Here θ̇
    # jumps from 0.3 to -2.7 rad/s, so the rotational energy Jθ̇²/2 grows by 0.5·0.5·(2.7²−0.3²).
    # Closed form of the jump (MODEL_NOTES): with s, c = sin, cos(θ+γ), θ̇⁺ = ż/(ℓ c), and the
    # foot's α̇ = ẋ − ℓ s θ̇ continuous, so ẋ⁺ = ẋ + ℓ s (θ̇⁺ − θ̇⁻); z, ż, θ unchanged, so
    # ΔE = J(θ̇⁺² − θ̇⁻²)/2 + m(ẋ⁺² − ẋ⁻²)/2.
    ell, s, c = float(V.ell), math.sin(th + float(V.gamma)), math.cos(th + float(V.gamma))
    thd1 = -0.8 / (ell * c)
    xd1 = 0.7 + ell * s * (thd1 - 0.3)
    assert float(com[1]) == pytest.approx(xd1, rel=1e-12)  # O(1) float64 arithmetic
    np.testing.assert_allclose(np.asarray(com)[[3, 5]], [-0.8, thd1], rtol=1e-12)
    e0 = _ff_energy(xi_ff, P64)
    e1 = _ff_energy(com, P64)
    want = 0.5 * float(V.J) * (thd1**2 - 0.3**2) + 0.5 * float(V.m) * (xd1**2 - 0.7**2)
    # E ≈ 11 J (m g z dominates) differenced to ΔE ≈ 2 J: 1e-12 of the terms, 1e-9 relative.
    assert float(e1 - e0) == pytest.approx(want, rel=1e-9)
    assert float(e1 - e0) > 0  # this touchdown *gains* FF energy (the paper's reset, MODEL_NOTES)


def test_reset_to_ll_and_to_ff_keep_points():
    th = 0.2
    z = float(model.contact_height(th, P64))
    thd = 0.1 / (float(V.ell) * math.cos(th + float(V.gamma)))
    xi_tl = jnp.asarray([0.5, 0.3, z, 0.1, th, thd])
    # TL -> FF: centre of mass and its velocity unchanged (a change of coordinates only).
    # Here and below the values are O(1) in float64, computed by a few operations each: a few
    # ulp (2e-16) apart, so 1e-14 allows ~50 ulp.
    xi_ff = qh.reset(qh.TL, qh.FF, xi_tl, jnp.zeros(2), P64)
    np.testing.assert_allclose(xi_ff, qh.to_com(qh.TL, xi_tl, P64), atol=1e-14)
    # TL -> LL: contact point P2 in place, z to the landed height, rates zero.
    xi_ll = qh.reset(qh.TL, qh.LL, xi_tl, jnp.zeros(2), P64)
    z_ll = 1 + float(V.ell) * math.sin(float(V.gamma))
    np.testing.assert_allclose(xi_ll, [0.5, 0.3, z_ll, 0, 0, 0], atol=1e-14)
    # FF -> LL at θ = 0: α = x + ℓ cos γ, α̇ = ẋ, the impact removes ż (inelastic).
    xi = jnp.asarray([0.1, 0.4, 1.05, -1.0, 0.0, 0.0])
    # The reset R(*, LL) = (α, α̇, z_landed, 0, 0, 0): z onto β + ℓ sin γ, ż, θ, θ̇ zero.
    ll = qh.reset(qh.FF, qh.LL, xi, jnp.zeros(2), P64)
    np.testing.assert_allclose(
        ll, [0.1 + float(V.ell) * math.cos(float(V.gamma)), 0.4, z_ll, 0, 0, 0],
        rtol=0, atol=1e-14)  # O(1) values: a few ulp
    # LL -> TL identity.
    np.testing.assert_array_equal(qh.reset(qh.LL, qh.TL, ll, jnp.zeros(2), P64), ll)


def test_tl_flow_outside_its_domain_is_taken_at_theta_zero():
    # Under vmap every mode's flow runs on every state (flow_fused): TL's, with its 1/cos(θ+γ),
    # sees FF states far outside D(TL). model._safe_tl_angle evaluates it at θ = 0 there, so
    # its value and gradient stay finite whatever the FF state's θ. (At the θ of these
    # states the unguarded flow would be finite too, cos(θ+γ) never rounding to 0, so the
    # guard's specified value is what is checked, and the gradient through the select.)
    u = jnp.asarray([5.0, 5.0])
    for th in (float(model.theta_max(V)), 2.0, 4.0):
        xi = jnp.asarray([0.1, 0.3, 3.0, 0.2, th, 0.5])
        at_zero = xi.at[4].set(0.0)
        np.testing.assert_array_equal(model.flow_tl(xi, u, P64), model.flow_tl(at_zero, u, P64))
        fused = jax.grad(lambda x: jnp.sum(model.flow_fused(qh.FF, x, u, P64)))(xi)
        ff = jax.grad(lambda x: jnp.sum(model.flow_ff(x, u, P64)))(xi)
        np.testing.assert_array_equal(fused, ff)  # the unselected branches add exact zeros


# --- Contact switches (signals.contact_mode) against the geometry --------------------------------

def _feet_heights_by_rotation(x_com, beta, ell, gam):
    """Heights above the ground of P1, P2 from the body-frame feet (∓ℓ cos γ, −ℓ sin γ)
    (Fig. 1: the gear below the centre of mass, symmetric) rotated by the pitch θ (θ > 0
    lowers P2, the foot at +x): an independent route to model.foot_heights."""
    z, th = x_com[:, 2], x_com[:, 4]
    feet = np.array([[-ell * math.cos(gam), -ell * math.sin(gam)],
                     [ell * math.cos(gam), -ell * math.sin(gam)]])  # P1, P2 (x, z) in body
    # rotation of the (x, z) plane by −θ (clockwise for θ > 0): z-row (−sin θ, cos θ)
    dz = -np.sin(th)[:, None] * feet[None, :, 0] + np.cos(th)[:, None] * feet[None, :, 1]
    return z[:, None] + dz - beta  # (n, 2): P1, P2


def test_foot_heights_rates_and_accelerations_are_the_rotated_feet_derivatives():
    # An independent route: the feet rotated by θ (as in _feet_heights_by_rotation, here in
    # jnp), along the curve
    # z(t) = z + ż t + z̈ t²/2, θ(t) likewise, differentiated once and twice at t = 0 by
    # nested jvp; model.foot_heights' rates and accelerations are written by hand.
    beta, ell, gam = float(P64.env.beta), float(V.ell), float(V.gamma)
    rng = np.random.default_rng(5)
    n = 64
    xi = jnp.asarray(np.stack([rng.normal(size=n), rng.normal(size=n), rng.uniform(0.9, 1.5, n),
                               rng.normal(size=n), rng.uniform(-1.0, 1.0, n),
                               rng.normal(size=n)], axis=1))
    xi_dot = jnp.asarray(rng.normal(size=(n, 6)))
    feet = jnp.asarray([[-ell * math.cos(gam), -ell * math.sin(gam)],
                        [ell * math.cos(gam), -ell * math.sin(gam)]])  # P1, P2 in body

    def heights_at(t, x, xd):
        z = x[2] + x[3] * t + xd[3] * t**2 / 2
        th = x[4] + x[5] * t + xd[5] * t**2 / 2
        return z - jnp.sin(th) * feet[:, 0] + jnp.cos(th) * feet[:, 1] - beta  # (2,)

    def derivs(x, xd):
        d1 = lambda t: jax.jvp(lambda s: heights_at(s, x, xd), (t,), (1.0,))[1]  # noqa: E731
        return heights_at(0.0, x, xd), d1(0.0), jax.jvp(d1, (0.0,), (1.0,))[1]

    want = jax.vmap(derivs)(xi, xi_dot)  # each (n, 2): P1, P2
    got = jax.vmap(lambda x, xd: model.foot_heights(x, P64, xd))(xi, xi_dot)
    for k in range(3):  # height, rate, acceleration; float64 rounding of O(1) terms
        np.testing.assert_allclose(got[0][k], want[k][:, 0], rtol=0, atol=1e-13)
        np.testing.assert_allclose(got[1][k], want[k][:, 1], rtol=0, atol=1e-13)
    # without xi_dot: the heights and rates alone, the same values
    two = jax.vmap(lambda x: model.foot_heights(x, P64))(xi)
    for foot in range(2):
        for k in range(2):
            np.testing.assert_array_equal(two[foot][k], got[foot][k])


def test_contact_mode_counts_the_feet_within_tol():
    from quadhybrid.signals import contact_mode

    beta, ell, gam = float(P64.env.beta), float(V.ell), float(V.gamma)
    tol = 1e-3
    rng = np.random.default_rng(0)
    n = 512
    th = rng.choice([0.0, 1e-4, -1e-4, 0.2, -0.2, 0.6], n) * rng.uniform(0.5, 1.0, n)
    # The lower foot's height: on the ground, within tol, just outside it, or well above.
    low = rng.choice([0.0, 0.5 * tol, 0.99 * tol, 1.01 * tol, 2 * tol, 0.3], n)
    z = beta + ell * np.sin(gam + np.abs(th)) + low
    x = np.stack([rng.normal(size=n), rng.normal(size=n), z, rng.normal(size=n), th,
                  rng.normal(size=n)], axis=1)
    h = _feet_heights_by_rotation(x, beta, ell, gam)
    np.testing.assert_allclose(h.min(axis=1), low, rtol=0, atol=1e-12)  # the geometry above
    on = (h <= tol).sum(axis=1)
    want = np.where(on == 2, qh.LL, np.where(on == 1, qh.TL, qh.FF))
    got = np.asarray(jax.jit(jax.vmap(lambda xx: contact_mode(xx, P64, tol)))(jnp.asarray(x)))
    np.testing.assert_array_equal(got, want)
    # Not vacuous: every mode occurs, on both sides of tol (P1 and P2 low: θ < 0 and θ > 0).
    assert {int(q) for q in want} == {qh.LL, qh.TL, qh.FF}
    assert ((want == qh.TL) & (th > 0)).any() and ((want == qh.TL) & (th < 0)).any()
    # Hand cases: landed level -> LL; tilted on P2 -> TL; 1 cm up and level -> FF.
    hand = jnp.asarray([[0, 0, beta + ell * math.sin(gam), 0, 0, 0],
                        [0, 0, beta + ell * math.sin(gam + 0.2), 0, 0.2, 0],
                        [0, 0, beta + ell * math.sin(gam) + 0.01, 0, 0, 0]], jnp.float64)
    got = [int(contact_mode(xx, P64, tol)) for xx in hand]
    assert got == [qh.LL, qh.TL, qh.FF]
