"""The event-accurate integrator against closed forms, convergence order, gradients and batching.

Compiles are the cost here (a few seconds each): tests share one configuration (DT, T) and the
open-loop controller type, so most calls reuse a compiled simulation.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import quadhybrid as qh
from quadhybrid import model

DT, T = 1e-3, 1.2
P = qh.paper_params(jnp.float64)
V, E = P.vehicle, P.env
M, G, ELL, GAM = float(V.m), float(V.g), float(V.ell), float(V.gamma)
Z_LANDED = float(E.beta) + ELL * math.sin(GAM)
THRUST = 0.4 * M * G  # total, below the weight: the vehicle falls and stays landed


def drop_closed_form(z0, vx0, thrust=THRUST, lam_x=1.0, lam_z=1.0, lam_h=10.0, beta=1.0):
    """Exact solution of the level drop: FF (eq. 2 with θ = 0), touchdown, then LL (eq. 7)."""
    v_inf = (thrust - M * G) / lam_z
    z = lambda t: z0 + v_inf * t + (0 - v_inf) * (M / lam_z) * (1 - math.exp(-lam_z * t / M))  # noqa
    x = lambda t: vx0 * (M / lam_x) * (1 - math.exp(-lam_x * t / M))  # noqa: E731
    xd = lambda t: vx0 * math.exp(-lam_x * t / M)  # noqa: E731
    z_landed = beta + ELL * math.sin(GAM)
    t_c = brentq(lambda t: z(t) - z_landed, 0.0, 10.0, xtol=1e-15, rtol=1e-15)
    a_c, ad_c = x(t_c) + ELL * math.cos(GAM), xd(t_c)

    def alpha(t):
        return a_c + ad_c * (M / lam_h) * (1 - math.exp(-lam_h * (t - t_c) / M))

    return t_c, z, x, alpha


def _drop(params=P, z0=2.0, vx0=0.5, dt=DT, t_final=T, theta0=0.0, thrust=THRUST, **kw):
    xi0 = jnp.asarray([0.0, vx0, z0, 0.0, theta0, 0.0], params.dtype)
    ctrl = qh.constant_input(thrust / 2, thrust / 2, params.dtype)
    return qh.simulate(params, qh.FF, xi0, ctrl, t_final, dt, **kw)


@pytest.fixture(scope="module")
def drop64():
    return _drop()


def test_level_drop_matches_closed_form(drop64):
    tr = drop64
    t_c, z, x, alpha = drop_closed_form(2.0, 0.5)
    assert int(tr.status) == qh.Status.FINISHED
    assert int(tr.transitions.count) == 1
    assert (int(tr.transitions.q_from[0]), int(tr.transitions.q_to[0])) == (qh.FF, qh.LL)
    # Event localisation: the issue asks <= 1e-9 s in float64; RK4's own error on this smooth,
    # slow (λ/m = 1 s^-1) motion is ~1e-13 at dt = 1e-3, so the bound is the localisation's.
    assert abs(float(tr.transitions.t[0]) - t_c) < 1e-9
    k = int(0.5 / DT)  # before touchdown: FF closed form, RK4 global error O(dt^4) ~ 1e-13
    np.testing.assert_allclose(tr.x_com[k, [0, 2]], [x(0.5), z(0.5)], atol=1e-10)
    # After it: LL at rest vertically, sliding with friction (eq. 7).
    final = np.asarray(tr.xi[-1])
    np.testing.assert_allclose(final[2:], [Z_LANDED, 0, 0, 0], atol=1e-12)
    # α error: velocity ~0.3 m/s times event-time error 1e-9, plus RK4 at λH dt = 1e-2.
    assert final[0] == pytest.approx(alpha(T), abs=1e-8)
    # The ground is never passed through.
    assert float(np.min(tr.x_com[:, 2])) >= Z_LANDED - 1e-12


def test_sliding_in_ll_matches_closed_form():
    xi0 = jnp.asarray([0.2, 1.5, Z_LANDED, 0, 0, 0])
    ctrl = qh.constant_input(THRUST / 2, THRUST / 2)
    tr = qh.simulate(P, qh.LL, xi0, ctrl, T, DT)
    assert int(tr.transitions.count) == 0
    t = np.asarray(tr.t)
    lam = float(E.lam_h)
    want = 0.2 + 1.5 * (M / lam) * (1 - np.exp(-lam * t / M))
    # RK4 with λH dt / m = 1e-2: global error ~ (1e-2)^4 / 120 per unit ~ 1e-10.
    np.testing.assert_allclose(tr.xi[:, 0], want, atol=1e-9)


def test_lateral_drag_decay_in_ff():
    # Hover thrust at θ = 0: z constant, ẋ decays with λx (eq. 2). RK4's global error here is
    # O(dt⁴ (λx/m)⁵) ~ 1e-13 (as in the level drop): 1e-12.
    tr = _drop(vx0=1.0, thrust=M * G)
    assert int(tr.transitions.count) == 0
    t = np.asarray(tr.t)
    np.testing.assert_allclose(tr.x_com[:, 1], np.exp(-float(E.lam_x) * t / M), atol=1e-12)
    np.testing.assert_allclose(tr.x_com[:, 2], 2.0, atol=1e-12)


def test_convergence_order_four_between_and_across_events():
    dts = (0.04, 0.02, 0.01)
    t_final = 1.2
    lam = dict(lam_x=3.0, lam_z=3.0, lam_h=10.0)  # faster dynamics: errors well above roundoff
    p = P.replace(**lam)
    t_c, z, x, alpha = drop_closed_form(2.0, 0.5, **lam)
    assert t_c < 0.8
    err_ff, err_ev = [], []
    for dt in dts:
        tr = _drop(params=p, dt=dt, t_final=t_final)
        k = int(round(0.4 / dt))  # t = 0.4 s, before touchdown
        err_ff.append(abs(float(tr.x_com[k, 2]) - z(0.4)))
        err_ev.append(abs(float(tr.xi[-1, 0]) - alpha(t_final)))
    slope_ff = np.polyfit(np.log(dts), np.log(err_ff), 1)[0]
    slope_ev = np.polyfit(np.log(dts), np.log(err_ev), 1)[0]
    # Classical RK4: order 4. A fit over a factor 4 in dt: ±0.5 covers the pre-asymptotic terms.
    assert 3.5 < slope_ff < 4.5, (err_ff, slope_ff)
    assert 3.5 < slope_ev < 4.5, (err_ev, slope_ev)


def test_touchdown_time_and_final_state_gradients_match_finite_differences():
    def outputs(theta):  # theta = (λz, β) -> (touchdown time, final α)
        p = P.replace(lam_z=theta[0], beta=theta[1])
        tr = _drop(params=p)
        return jnp.stack([tr.transitions.t[0], tr.xi[-1, 0]])

    theta = jnp.asarray([1.0, 1.0])
    jac = np.asarray(jax.jit(jax.jacrev(outputs))(theta))  # reverse mode: rows are jax.grad's
    f = outputs  # not under a jit of its own: each call runs drop64's compiled program
    h = 1e-5
    for i in range(2):
        d = jnp.zeros(2).at[i].set(h)
        fd = (np.asarray(f(theta + d)) - np.asarray(f(theta - d))) / (2 * h)
        # Central differences: truncation O(h^2) ~ 1e-10, roundoff ~ 1e-16 / h ~ 1e-11, and the
        # event time's residual ~1e-12 / h: 1e-6 relative is a conservative bound.
        np.testing.assert_allclose(jac[:, i], fd, rtol=1e-6, atol=1e-9)
    # And physics: a higher ground is met sooner; exactly dt_c/dβ = 1 / ż(t_c) (ż < 0). ż by
    # a central difference with h = 1e-7 s: truncation z''' h² / 6 ~ 1e-14 and rounding
    # 1e-16 / h ~ 1e-9 relative, so rel=1e-6 is the jacobian's own bound above.
    t_c, z, _, _ = drop_closed_form(2.0, 0.5)
    zd = (z(t_c + 1e-7) - z(t_c - 1e-7)) / 2e-7
    assert jac[0, 1] == pytest.approx(1 / zd, rel=1e-6)
    assert jac[0, 0] > 0  # more drag, slower fall, later touchdown


def test_touchdown_time_derivative_is_the_crossings_even_from_a_wide_bracket():
    # The event time's derivative is the implicit function theorem's, −(∂g/∂p)/ġ, taken at
    # the Newton point τ (integrate._newton_point). With 2 Illinois iterations instead of 12
    # the bracket's right end b stays ~1e-5 s from the crossing; taken at b, the derivative
    # was off by g's curvature times that, 3.5e-4 relative here (and by 2.7e-6 under JAX
    # 0.12.1 even at 12 iterations, where its final bracket ended farther from the root).
    # At τ, within O((b − τ)²) of the crossing, it is about as far off as τ itself: τ is 4.7e-8
    # s from the closed form's crossing (t_c ~ 0.77 s) and dt_c/dβ = 1 / ż(t_c) within 5.5e-8
    # relative; 1e-6 is the 12-iteration test's bar above.
    def touchdown(beta):
        return _drop(params=P.replace(beta=beta), event_iters=2).transitions.t[0]

    t, dt_dbeta = jax.jit(lambda b: jax.jvp(touchdown, (b,), (jnp.ones_like(b),)))(
        jnp.asarray(1.0))
    t_c, z, _, _ = drop_closed_form(2.0, 0.5)
    assert abs(float(t) - t_c) < 1e-7  # the wide bracket's Newton point (12 iterations: 6e-15)
    zd = (z(t_c + 1e-7) - z(t_c - 1e-7)) / 2e-7  # as in the test above
    assert float(dt_dbeta) == pytest.approx(1 / zd, rel=1e-6)


def test_vmap_equals_loop_and_batch_equals_loop():
    lam_z = jnp.asarray([0.5, 1.0, 2.0])
    z0 = jnp.asarray([1.5, 2.0, 2.5])

    def one(lz, z):
        return _drop(params=P.replace(lam_z=lz), z0=z, t_final=T)

    loop = [one(lz, z) for lz, z in zip(lam_z, z0)]
    vm = jax.vmap(one)(lam_z, z0)
    xi0 = jnp.stack([jnp.asarray([0.0, 0.5, z, 0.0, 0.0, 0.0]) for z in z0])
    pb = P._replace(env=P.env._replace(lam_z=lam_z))
    ctrl = qh.constant_input(THRUST / 2, THRUST / 2)
    batch = qh.simulate_batch(pb, qh.FF, xi0, ctrl, T, DT)
    for i, ref in enumerate(loop):
        # Same arithmetic in a different program layout: XLA may fuse differently; 1e-12.
        np.testing.assert_allclose(vm.xi[i], ref.xi, atol=1e-12)
        np.testing.assert_allclose(batch.xi[i], ref.xi, atol=1e-12)
        np.testing.assert_allclose(batch.transitions.t[i], ref.transitions.t, atol=1e-12)


def test_jit_equals_eager():
    args = dict(z0=Z_LANDED + 2e-4, vx0=0.5)  # touches down within 10 steps
    a = _drop(**args)  # jit: the shared program's T (its first 10 steps are compared)
    b = _drop(jit=False, t_final=0.01, **args)  # eager: 10 steps
    assert int(a.transitions.count) == int(b.transitions.count) == 1  # touchdown, then landed
    assert float(a.transitions.t[0]) == pytest.approx(float(b.transitions.t[0]), abs=1e-13)
    # Eager runs op by op, jit fuses: XLA may contract a·b + c into an FMA in one and not the
    # other, a last-bit difference per operation. 10 RK4 steps (plus the event) are a few
    # hundred roundings of values |ξ| <= 2.1, each <= 2.2e-16 · 2.1: well under 1e-13.
    np.testing.assert_allclose(a.xi[:len(b.xi)], b.xi, rtol=0, atol=1e-13)


def test_float32_agrees_with_float64(drop64):
    tr = _drop(params=qh.paper_params(jnp.float32))
    assert tr.xi.dtype == jnp.float32
    assert int(tr.transitions.count) == 1
    # float32 resolves t ~ 1 s to 6e-8 s; the localisation and 1200 RK4 steps add rounding of
    # a few ulp each: 1e-5 s and 1e-5 m (positions x, z, θ).
    assert float(tr.transitions.t[0]) == pytest.approx(float(drop64.transitions.t[0]), abs=1e-5)
    pos, vel = [0, 2, 4], [1, 3, 5]
    np.testing.assert_allclose(tr.x_com[:, pos], drop64.x_com[:, pos], rtol=0, atol=1e-5)
    # Velocities: after touchdown ẋ decays at λH/m instead of λx/m, so a touchdown δt later
    # shifts ẋ by (λH − λx)/m · |ẋ| · δt <= 9 s⁻¹ · 0.5 m/s · 1e-5 s = 4.5e-5 m/s; ż and θ̇
    # are 0 in LL and FF's own rounding is at the positions' scale: 5e-5 m/s (rad/s).
    np.testing.assert_allclose(tr.x_com[:, vel], drop64.x_com[:, vel], rtol=0, atol=5e-5)


def test_no_retrace_when_only_values_change(drop64):
    from quadhybrid.integrate import _simulate_batch_jit

    before = _simulate_batch_jit._cache_size()
    _drop(params=P.replace(lam_z=1.3, beta=0.9), z0=2.2, vx0=-0.1)
    _drop(params=P.replace(lam_h=3.0), thrust=0.3 * M * G)
    assert _simulate_batch_jit._cache_size() == before


# --- Guard priorities, tolerances and status codes --------------------------------------------

def _transitions(tr):
    n = int(tr.transitions.count)
    return [(int(a), int(b)) for a, b in zip(tr.transitions.q_from[:n], tr.transitions.q_to[:n])]


def test_priority_from_ll_ff_before_tl():
    # F1 = F2 > m g / 2: F_Z > 0 and F_τ = ℓ_g F_Z > 0 hold together; FF wins (MODEL_NOTES).
    xi0 = jnp.asarray([0.0, 0.0, Z_LANDED, 0, 0, 0])
    tr = qh.simulate(P, qh.LL, xi0, qh.constant_input(5.5, 5.5), T, DT)
    assert _transitions(tr) == [(qh.LL, qh.FF)]
    assert float(tr.transitions.t[0]) == 0.0


def test_tilt_with_f1_above_f2():
    # F1 > F2 with F_Z < 0 and F_τ > 0: LL -> TL, and it stays in TL (F_Z only falls with θ)
    # until it tips over at θ_max, never lifting off. (Going on to FF needs rising thrust: the
    # closed loop's take-off, tested in test_control.)
    xi0 = jnp.asarray([0.0, 0.0, Z_LANDED, 0, 0, 0])
    tr = qh.simulate(P, qh.LL, xi0, qh.constant_input(6.0, 3.0), T, DT)
    assert _transitions(tr) == [(qh.LL, qh.TL)]
    assert int(tr.mode[-1]) == qh.TL and float(tr.xi[-1, 4]) > 0
    assert int(tr.status) == qh.Status.OVERTURNED


def test_level_tolerance_decides_ll_or_tl():
    tol = float(V.level_tol)
    inside = _drop(theta0=0.5 * tol, t_final=T)
    assert _transitions(inside) == [(qh.FF, qh.LL)]
    outside = _drop(theta0=3 * tol, t_final=T)
    tr = _transitions(outside)
    # P2 lands first, the impact's spin θ̇⁺ = ż/(ℓ cos) < 0 brings P1 down: TL then LL.
    assert tr[:2] == [(qh.FF, qh.TL), (qh.TL, qh.LL)]
    assert int(outside.mode[-1]) == qh.LL


def test_mirror_contact_is_flagged():
    th = 0.05
    tr = _drop(theta0=-th, t_final=T)
    assert int(tr.status) == qh.Status.MIRROR_CONTACT
    # Closed form: θ = −0.05 stays (F1 = F2, θ̇ = 0), so the vertical thrust is THRUST cos θ and
    # P1 meets the ground where z = β + ℓ sin(γ + |θ|) (foot height z − ℓ sin(γ − θ) − β = 0):
    # the level drop's solution with that force and that contact height. The run stops at the
    # localised contact: 1e-9 s, the event localisation's bound (test_level_drop_...).
    beta_eff = float(E.beta) + ELL * (math.sin(GAM + th) - math.sin(GAM))
    t_c, _, _, _ = drop_closed_form(2.0, 0.5, thrust=THRUST * math.cos(th), beta=beta_eff)
    assert float(tr.t_stop) == pytest.approx(t_c, abs=1e-9)
    assert np.all(np.isfinite(tr.xi))


def test_tipping_onto_p1_from_ll_is_flagged_at_the_torques_root():
    # From LL with F1 = 0 and F2 = c t rising (F2 > F1): F_Z = c t − m g < 0 and the torque
    # about P2, c t (ℓ_g − r) − m g ℓ cos γ, stay negative, but the torque about P1 (its
    # mirror: rotors swapped), c t (ℓ_g + r) − m g ℓ cos γ, crosses zero at
    # t* = m g ℓ cos γ / (c (ℓ_g + r)): P2 would lift and the vehicle pivot on P1, which the
    # model does not hold (MODEL_NOTES). The run must stop there flagged, not stay in LL.
    from quadhybrid._pytree import pytree_dataclass

    @pytree_dataclass
    class RampF2(qh.ConstantInput):
        def output(self, t, mode, meas, cstate, params):
            return jnp.stack([jnp.zeros_like(t), self.u[1] * t])

    c = 5.0  # N/s: F2 stays below F_max = m g over the run (t* ≈ 0.74 s)
    xi0 = jnp.asarray([0.0, 0.0, Z_LANDED, 0, 0, 0])
    tr = qh.simulate(P, qh.LL, xi0, RampF2(u=jnp.asarray([0.0, c])), T, DT)
    t_star = M * G * ELL * math.cos(GAM) / (c * (float(V.l_g) + float(V.r)))
    assert int(tr.status) == qh.Status.MIRROR_CONTACT
    assert int(tr.transitions.count) == 0
    # the event localisation's bound (test_level_drop_matches_closed_form), plus the torque
    # tolerance's 64 ulp of m g ℓ, which shifts the root by ~1e-14 s
    assert float(tr.t_stop) == pytest.approx(t_star, abs=1e-9)
    # A constant F2 > F1 at rest: flagged at t = 0 (the torque about P1 is 1.06 N m).
    at_once = qh.simulate(P, qh.LL, xi0, qh.constant_input(0.0, 5.0), T, DT)
    assert int(at_once.status) == qh.Status.MIRROR_CONTACT and float(at_once.t_stop) == 0.0


def test_clip_saturates_at_the_rotor_limits():
    from quadhybrid.integrate import _clip

    f_min, f_max = float(V.f_min), float(V.f_max)
    u = jnp.asarray([[f_min - 1.0, 5.0], [f_max + 2.0, f_max], [3.0, -7.0]])
    np.testing.assert_array_equal(_clip(u, P), [[f_min, 5.0], [f_max, f_max], [3.0, f_min]])


def test_open_loop_commands_beyond_the_limits_are_clipped_in_the_run():
    # 15 N per rotor > F_max = m g: the engine applies F_max, so the vehicle climbs with total
    # thrust 2 m g: z = z0 + v∞ (t − (m/λz)(1 − e^{−λz t/m})), v∞ = (2 m g − m g)/λz (eq. 2).
    f_max, lam_z = float(V.f_max), float(E.lam_z)
    up = _drop(thrust=30.0)
    np.testing.assert_array_equal(np.asarray(up.u), f_max)
    assert int(up.transitions.count) == 0
    t = np.asarray(up.t)
    v_inf = (2 * f_max - M * G) / lam_z
    want = 2.0 + v_inf * (t - (M / lam_z) * (1 - np.exp(-lam_z * t / M)))
    # RK4 global error O(dt^4) ~ 1e-13 on this smooth motion (as in the level drop): 1e-10.
    np.testing.assert_allclose(up.x_com[:, 2], want, rtol=0, atol=1e-10)
    # −5 N per rotor < F_min = 0: free fall with drag, touching down at the closed form's time
    # of the drop with zero thrust (1e-9 s: the event localisation's bound).
    down = _drop(thrust=-10.0)
    np.testing.assert_array_equal(np.asarray(down.u), float(V.f_min))
    t_c, _, _, _ = drop_closed_form(2.0, 0.5, thrust=0.0)
    assert _transitions(down) == [(qh.FF, qh.LL)]
    assert float(down.transitions.t[0]) == pytest.approx(t_c, abs=1e-9)


def test_touch_and_go_is_an_impact_then_lift_off():
    # Falling at 2 m/s with thrust above the weight: at the ground F_Z >= 0, but the ground is
    # not passed through: FF -> LL (impact) and LL -> FF at once (MODEL_NOTES).
    xi0 = jnp.asarray([0.0, 0.0, Z_LANDED + 0.02, -2.0, 0.0, 0.0])
    tr = qh.simulate(P, qh.FF, xi0, qh.constant_input(5.5, 5.5), T, DT)
    assert _transitions(tr)[:2] == [(qh.FF, qh.LL), (qh.LL, qh.FF)]
    t = np.asarray(tr.transitions.t[:2])
    assert t[0] == t[1]
    assert float(np.min(tr.x_com[:, 2])) >= Z_LANDED - 1e-12
    assert float(tr.x_com[-1, 2]) > Z_LANDED  # it lifts off again


def test_overturn_is_flagged():
    xi0 = jnp.asarray([0.0, 0.0, Z_LANDED, 0, 0, 0])
    tr = qh.simulate(P, qh.LL, xi0, qh.constant_input(9.0, 0.0), 1.2, DT)
    assert int(tr.status) == qh.Status.OVERTURNED
    n = np.searchsorted(np.asarray(tr.t), float(tr.t_stop))
    # The TL flow is singular at θ_max (1/cos(θ+γ) -> inf, θ̇ large): localisation there is
    # coarser than elsewhere; 1e-4 rad still places the stop at the domain's edge (θ_max is
    # 1.4 rad, and θ̇ reaches ~100 rad/s there: 0.1 rad in a 1 ms step, so 1e-4 rad places
    # the stop within a thousandth of the last step's motion; it was 3e-6 rad when written).
    assert float(tr.xi[n, 4]) == pytest.approx(float(model.theta_max(V)), abs=1e-4)


def test_jump_cap_on_endless_chain():
    # LL sliding backwards with F_τ just >= 0: LL -> TL, but in TL the friction coupling gives
    # θ̈ = (F_τ + λH ℓ sin γ α̇)/(m ℓ² cos² γ) < 0 at θ = 0: P1 strikes again, LL, TL, ...
    f_sum = 9.0
    diff = (M * G * ELL * math.cos(GAM) - f_sum * float(V.l_g)) / float(V.r) + 1e-6
    xi0 = jnp.asarray([0.0, -2.0, Z_LANDED, 0, 0, 0])
    tr = qh.simulate(P, qh.LL, xi0, qh.constant_input((f_sum + diff) / 2, (f_sum - diff) / 2),
                     T, DT)
    assert int(tr.status) == qh.Status.JUMP_CAP
    assert float(tr.t_stop) == 0.0


def test_event_cap_when_a_step_needs_more_event_rounds_than_allowed():
    # The level drop's touchdown step takes two event rounds: to the touchdown, then the rest
    # of the step in LL. With max_events = 1 the run ends there with EVENT_CAP at the step's
    # end, having taken the touchdown at its closed-form time; with 2 it finishes.
    t_c, _, _, _ = drop_closed_form(2.0, 0.5)
    capped = _drop(max_events=1)
    assert int(capped.status) == qh.Status.EVENT_CAP
    k = math.ceil(t_c / DT)  # the step that holds the touchdown
    assert float(capped.t_stop) == pytest.approx(k * DT, abs=1e-12)
    assert int(capped.transitions.count) == 1
    # event localisation to 1e-9 s (as in test_level_drop_matches_closed_form)
    assert float(capped.transitions.t[0]) == pytest.approx(t_c, abs=1e-9)
    two = _drop(max_events=2)
    assert int(two.status) == qh.Status.FINISHED
    assert int(two.transitions.count) == 1


def test_nonfinite_input_is_flagged_not_returned():
    tr = _drop(thrust=float("nan"), t_final=T)
    assert int(tr.status) == qh.Status.NONFINITE
    assert np.all(np.isfinite(tr.xi))


def test_the_screened_guard_check_agrees_with_the_full_one_where_it_decides():
    # The main path checks the guards at every step without the accelerations (θ̈, the lower
    # foot's); where its `undecided` flag is False its answer must be the full check's. States
    # drawn at and near the ground, with velocities exactly zero and at rounding scale, where
    # the accelerations decide, and forces on both sides of every guard.
    from quadhybrid.integrate import _instant

    rng = np.random.default_rng(3)
    n = 4096
    mode = rng.integers(0, 3, n)
    th = rng.choice([0.0, -1e-12, 0.05, -0.05, 0.3, 1.2], n) * (rng.random(n) < 0.8)
    thd = rng.choice([0.0, 1e-14, -1e-14, 0.5, -0.5], n)
    zd = rng.choice([0.0, 1e-14, -1e-14, 0.2, -0.2], n)
    beta = float(E.beta)
    z_ff = beta + ELL * np.sin(GAM + np.abs(th)) + rng.choice([0.0, 1e-15, 1e-3, -1e-3], n)
    z = np.where(mode == qh.FF, z_ff, beta + ELL * np.sin(th + GAM))
    xi = np.stack([rng.normal(size=n), rng.normal(size=n), z, zd, th, thd], axis=1)
    u = rng.uniform(0.0, 0.8 * M * G, (n, 2))
    args = (jnp.asarray(mode, jnp.int32), jnp.asarray(xi), jnp.asarray(u))
    full = jax.jit(jax.vmap(lambda m, x, u: _instant(m, x, u, P)))(*args)
    screened = jax.jit(jax.vmap(lambda m, x, u: _instant(m, x, u, P, True)))(*args)
    decided = ~np.asarray(screened[2])
    differ = np.zeros(n, bool)
    for a, b in zip(full, screened[:2]):
        differ |= np.asarray(a) != np.asarray(b)
    assert differ.any()  # the accelerations matter somewhere: a screen without the flag fails
    for a, b in zip(full, screened[:2]):
        np.testing.assert_array_equal(np.asarray(a)[decided], np.asarray(b)[decided])
    # not vacuous: guards fire, in every mode, and some states are left to the full check
    fired = np.asarray(full[0]) != mode
    assert all(fired[mode == m].any() and (~fired[mode == m]).any() for m in range(3))
    assert 0 < (~decided).sum() < n // 2


def test_the_rare_paths_compute_exactly_the_selected_runs_group_by_group():
    # `_on_runs` (the settle and event paths) gathers the runs that need the rare path into
    # groups, computes them and scatters them back; every other row keeps `out`. Checked
    # against a plain per-row loop: none, one, a full group, several groups with a partial
    # last one, and all rows. rtol 1e-15 (a few ulp): the rows' arithmetic is the loop's, up
    # to XLA's sine against libm's in the last bit.
    from quadhybrid.integrate import _on_runs

    B, G = 11, 4
    x = jnp.linspace(0.3, 1.3, B)
    y = jnp.arange(B, dtype=jnp.float64)

    def fn(a, b):  # per run: two outputs, one a (2,) row
        return a * a + b, jnp.stack([jnp.sin(a), b - 1])

    out = (jnp.full(B, -7.0), jnp.zeros((B, 2)))
    f = jax.jit(lambda pred, x, y: _on_runs(pred, jax.vmap(fn), (x, y), out, G))
    rng = np.random.default_rng(0)
    for rows in ([], [5], [0, 3, 6, 10], sorted(rng.choice(B, 7, replace=False)), range(B)):
        pred = np.zeros(B, bool)
        pred[list(rows)] = True
        got = f(jnp.asarray(pred), x, y)
        want0, want1 = np.full(B, -7.0), np.zeros((B, 2))
        for i in np.flatnonzero(pred):
            a, b = float(x[i]), float(y[i])
            want0[i], want1[i] = a * a + b, (math.sin(a), b - 1)
        np.testing.assert_allclose(np.asarray(got[0]), want0, rtol=1e-15, atol=0)
        np.testing.assert_allclose(np.asarray(got[1]), want1, rtol=1e-15, atol=0)
    # Reverse mode goes through it (the engine's event-time gradients need it):
    # d/dx_i sum(out0) = 2 x_i on the selected rows, 0 elsewhere.
    pred = jnp.asarray(np.isin(np.arange(B), [1, 2, 7, 8, 9]))
    g = jax.grad(lambda x: jnp.sum(_on_runs(pred, jax.vmap(fn), (x, y), out, G)[0]))(x)
    np.testing.assert_allclose(np.asarray(g), np.where(np.asarray(pred), 2 * np.asarray(x), 0.0),
                               rtol=1e-15)


def test_the_mode_by_mode_batch_forms_give_each_live_run_its_own_modes_values():
    # The main path's guard surfaces, projection onto the contact and every-step guard screen
    # go mode by mode under batch-level conditions (integrate._by_mode), where the per-run
    # form (the event path's, the peers') computes all three modes and selects. Each live run
    # must get its own mode's values, whichever modes its batch-mates are in: batches with
    # one, two and three modes present, against the per-run form.
    from quadhybrid import integrate as I

    B = 48
    rng = np.random.default_rng(3)
    Pb = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + jnp.shape(a)), P)
    xi = np.stack([rng.uniform(-1, 1, B), rng.uniform(-1, 1, B),
                   Z_LANDED + rng.choice([0.0, 0.02, -0.02, 0.5], B), rng.uniform(-1, 1, B),
                   rng.uniform(-0.2, 1.2, B), rng.uniform(-2, 2, B)], 1)
    # A quarter of the rows at rest on a foot (θ̇ = ż = 0, z on the contact height of θ): in
    # TL with θ <= 0, or in FF at the ground, the screen cannot decide without accelerations
    rest = rng.random(B) < 0.25
    xi[rest, 3], xi[rest, 4], xi[rest, 5] = 0.0, rng.uniform(-0.2, 0.05, rest.sum()), 0.0
    xi[rest, 2] = float(E.beta) + ELL * np.sin(xi[rest, 4] + GAM)
    u = rng.uniform(0.0, 0.8 * M * G, (B, 2))

    @jax.jit
    def both(modes, live, xi, u):
        xi = jax.vmap(I._project)(modes, xi, Pb)  # contact states on their constraint
        runs = I.RunState(mode=modes, xi=xi, u=u, cstate=None,
                          status=jnp.where(live, 0, int(I.Status.OVERTURNED)), t_stop=None,
                          transitions=None)
        xi2 = xi + 1e-3  # off the constraint, to project
        batch = (I._surfaces_batch(modes, live, xi, u, Pb), I._project_batch(modes, live, xi2, Pb),
                 *I._screen_batch(runs, Pb))
        per_run = (jax.vmap(I._surfaces)(modes, xi, u, Pb), jax.vmap(I._project)(modes, xi2, Pb),
                   *jax.vmap(lambda r, p: I._needs_settle(r, r.xi, p, True))(runs, Pb))
        return batch, per_run

    needs, undecided = [], []
    for present in ((qh.FF,), (qh.LL, qh.TL), (qh.LL, qh.TL, qh.FF)):
        modes = rng.choice(present, B).astype(np.int32)
        live = rng.random(B) < 0.8
        batch, per_run = both(jnp.asarray(modes), jnp.asarray(live), jnp.asarray(xi),
                              jnp.asarray(u))
        for got, want in zip(batch[:2], per_run[:2]):
            # the same arithmetic, in other fusions: FMA contraction (on in this process, off
            # in the CLI's) may round an a·b + c apart, by an ulp of the terms (forces ~ m g)
            np.testing.assert_allclose(np.asarray(got)[live], np.asarray(want)[live],
                                       rtol=1e-14, atol=1e-14 * M * G)
        for got, want in zip(batch[2:], per_run[2:]):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
        # a non-live run in a mode no live run is in: no event (the surfaces' fill, -1)
        absent = ~live & ~np.isin(modes, modes[live])
        assert np.all(np.asarray(batch[0])[absent] == -1.0)
        needs.append(np.asarray(batch[2])[live])
        undecided.append(np.asarray(batch[3])[live])
    # the screen decided both ways, and left some runs undecided, so that neither comparison
    # is of all-False arrays
    assert all(n.any() and not n.all() for n in needs), needs
    assert all(d.any() and not d.all() for d in undecided), undecided


def test_the_short_axis_reductions_equal_numpys():
    # any_last / max_last unroll a short last axis into elementwise ors and maxima (and keep
    # the reduction past integrate._UNROLLED): the same values as numpy's, NaN included.
    from quadhybrid.integrate import _UNROLLED, any_last, max_last

    rng = np.random.default_rng(5)
    for k in (0, 1, 2, 3, 9, _UNROLLED, _UNROLLED + 1, 40):
        x = rng.random((7, k)) < 0.15
        np.testing.assert_array_equal(np.asarray(any_last(jnp.asarray(x))), x.any(-1))
        if k:
            y = rng.standard_normal((7, k))
            y[0, rng.integers(k)] = np.nan
            np.testing.assert_array_equal(np.asarray(max_last(jnp.asarray(y))), np.max(y, -1))
