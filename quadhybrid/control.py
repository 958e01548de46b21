"""Per-mode control laws (Sec. V), the supervisor (Sec. VI) and the transition maneuvers.

Laws (pure functions of the measured centre-of-mass state and a reference):
- `tl_theta_law`: the TL θ-controller (Sec. V-B): F_θ = F_θ* − K_Pθ(θ̃ + K_Dθ θ̃̇) (eqs. 13, 15),
  F1 − F2 from eq. (11) at the measured θ, F1 + F2 the design input.
- `tl_alpha_theta_law`: the TL (α, θ)-controller (eqs. 13-15), (F1, F2) = G⁻¹L(F_α, F_θ)
  at the measured θ (eq. 10).
- `ff_law`: the FF controller of eq. (17) with nested saturations σ = clip to [−1, 1].

Controllers (PyTrees, see `signals.py` for the interface):
- `Takeoff`: LL→TL→FF. θ-only TL law while θ < θ_on, (α, θ) law above it (hysteresis: back
  below θ_off), and the FF law once F̂_Z >= −σ2 (latched: Sec. VI). Anchors: when the (α, θ)
  law is entered, α* starts at the measured (α, α̇) and α̈* ramps (C⁴) from the value that keeps
  F1 + F2 continuous to the one that puts F_Z* at `fz_target` > 0 (the TL→FF approach,
  Sec. IV-C); when the FF law is latched, x*, z* start at the measured (x, ẋ, z, ż) with
  constant accelerations: a_z the design's, a_x the one that makes θ* equal the measured θ.
- `Landing`: FF→TL→LL (or FF→LL). FF law on the FF→TL approach of Sec. IV-D (θ* = 0, x* = x̄,
  ż* ramped to −v̄z); once a foot contact is detected and F̂_Z < −σ2 (latched), the TL→LL
  approach of Sec. IV-E: θ* driven down with θ̈* < 0 by the θ-only law in TL, and the thrust
  ramped to zero (F1 = F2 in LL, so F_τ = ℓ_g F_Z < 0: no re-tilt).

Phase codes (the controller switch the supervisor reports): 0 TL θ-only, 1 TL (α, θ), 2 FF,
3 touchdown (landing's TL/LL phase).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from . import trig
from ._pytree import pytree_dataclass
from .maneuvers import (FFRef, TLRef, f_diff_for_f_theta, ff_accelerations_for,
                        ff_inversion, force_z_bounds, polynomial_jet, ramp_jet,
                        robustness_margins, smoothstep, tl_alpha_acc, tl_inversion,
                        tl_theta_only_inversion)
from .model import (FF, TL, contact_coordinates, contact_height, rotor_forces, rotor_pair,
                    tl_state, to_com)
from .params import Params
from .signals import Controller

__all__ = [
    "TLGains", "FFGains", "tl_theta_law", "tl_alpha_theta_law", "ff_law",
    "TakeoffDesign", "Takeoff", "TakeoffState", "LandingDesign", "Landing", "LandingState",
    "THETA_ONLY", "ALPHA_THETA", "FREE_FLIGHT", "TOUCHDOWN", "PHASE_NAMES",
    "Robustness", "takeoff_robustness", "landing_robustness", "tracking_errors",
]

THETA_ONLY, ALPHA_THETA, FREE_FLIGHT, TOUCHDOWN = 0, 1, 2, 3
PHASE_NAMES = ("TL theta-only", "TL (alpha, theta)", "FF", "touchdown")


def _f(x, like):
    return jnp.asarray(x, jnp.result_type(like))


def _by_law(ctrl, cs, law, of):
    """of(k) for the static law k, or, with law None, every law's of(k) selected by
    ctrl.law(cs) (leaf by leaf; the selected values are the same bits as of(k) alone)."""
    if law is not None:
        return of(law)
    outs = [of(k) for k in range(ctrl.laws)]
    idx = ctrl.law(cs)
    sel = outs[-1]
    for k in range(ctrl.laws - 2, -1, -1):
        sel = jax.tree_util.tree_map(lambda a, b, k=k: jnp.where(idx == k, a, b), outs[k], sel)
    return sel


@pytree_dataclass
class TLGains:
    """TL gains (Sec. VII: K_P = 40, K_D = 2 for both α and θ)."""

    kp_alpha: float = 40.0
    kd_alpha: float = 2.0
    kp_theta: float = 40.0
    kd_theta: float = 2.0


@pytree_dataclass
class FFGains:
    """FF gains of eq. (17) (Sec. VII)."""

    K1: float = 2.0
    K2: float = 1.0
    lam1: float = 0.2
    lam2: float = 3.0
    KP: float = 70.0
    KD: float = 1.0
    k1: float = 10.0
    k2: float = 10.0


def _sat(s):
    """The saturation σ of eq. (17): clip to [−1, 1]."""
    return jnp.clip(s, -1.0, 1.0)


def tl_theta_law(x_com, ref: TLRef, f_sum, gains: TLGains, params: Params):
    """TL θ-controller (Sec. V-B): u = (F1, F2) [N]."""
    th, thd = x_com[4], x_com[5]
    f_theta = ref.f_theta - gains.kp_theta * ((th - ref.theta[0])
                                              + gains.kd_theta * (thd - ref.theta[1]))  # (15)
    f_diff = f_diff_for_f_theta(th, f_sum, f_theta, params)  # eq. (11) at the real θ
    return rotor_pair(f_sum, f_diff)


def tl_alpha_theta_law(x_com, ref: TLRef, gains: TLGains, params: Params):
    """TL (α, θ)-controller (eqs. 13-15): u = (F1, F2) [N]."""
    a, ad = contact_coordinates(x_com, params)
    th, thd = x_com[4], x_com[5]
    f_alpha = ref.f_alpha - gains.kp_alpha * ((a - ref.alpha[0])
                                              + gains.kd_alpha * (ad - ref.alpha[1]))  # (15)
    f_theta = ref.f_theta - gains.kp_theta * ((th - ref.theta[0])
                                              + gains.kd_theta * (thd - ref.theta[1]))  # (15)
    return rotor_forces(th, f_alpha, f_theta, params.vehicle)  # eq. (10)


def ff_law(x_com, ref: FFRef, gains: FFGains, params: Params):
    """FF controller of eq. (17): u = (F1, F2) [N]."""
    x, xd, z, zd, th, thd = x_com
    xs, xds, zs, zds, _, thds = ref.xi
    u_star = (ref.u[0] + ref.u[1]) * ref.cos_theta
    v_star = ref.u[0] - ref.u[1]
    u_tilde = -gains.k1 * (z - zs) - gains.k2 * (zd - zds)                     # eq. (17)
    xi2 = (xd - xds) + gains.lam1 * _sat(gains.K1 / gains.lam1 * (x - xs))    # eq. (17)
    theta_out = gains.lam2 * _sat(gains.K2 / gains.lam2 * xi2)                # eq. (17)
    v_tilde = -gains.KP * (gains.KD * (thd - thds) + trig.tan(th) - ref.tan_theta
                           + theta_out)                                        # eq. (17)
    u_cmd, v_cmd = u_star + u_tilde, v_star + v_tilde
    f_sum = u_cmd / trig.cos(th)            # u = (F1 + F2) cos θ, v = F1 − F2 (Sec. V-C)
    return rotor_pair(f_sum, v_cmd)


def _ff_anchored(anchor, t, params):
    """FF reference from anchor = (t0, x, ẋ, z, ż, a_x, a_z, j_x, T_j):
    z* = z0 + ż0 τ + a_z τ²/2 and x* with ẍ*(τ) = a_x + j_x T_j (1 − e^{−τ/T_j}), so the
    initial jerk j_x fades over T_j (C∞; τ = t − t0)."""
    t0, x0, xd0, z0, zd0, ax, az, jx, tj = anchor
    tau = t - t0
    e = trig.exp(-tau / tj)
    # (∫∫, ∫, 1) of T(1 − e^{−τ/T}) as T (a + b (1 − e)), then e^{−τ/T} and its rate: the
    # broadcast (1 − e) keeps the exponential out of the stack's rows (as model.rotor_pair)
    zero = jnp.zeros_like(tau)
    a = jnp.stack([0.5 * tau**2 - tj * tau, tau, zero])
    b = jnp.stack(jnp.broadcast_arrays(tj**2, -tj, jnp.ones_like(tau)))
    fade = jnp.concatenate([tj * (a + b * (1 - e)), jnp.stack([e, -e / tj])])
    x_jet = polynomial_jet((x0, xd0, 0.5 * ax), tau) + jx * fade
    return ff_inversion(x_jet, polynomial_jet((z0, zd0, 0.5 * az), tau), params)


def _ff_anchor(t, x_com, az, t_fade, params):
    """Anchor an FF reference at the measured state with θ*(t0) = θ and θ̇*(t0) = θ̇: its a_x
    and initial jerk j_x from `ff_accelerations_for` (Sec. IV-B), z* quadratic (a_z)."""
    x, xd, z, zd, th, thd = x_com
    ax, jx = ff_accelerations_for(th, thd, xd, zd, az, params)
    one = jnp.ones_like(t)
    return jnp.stack([t, x, xd, z, zd, ax, az * one, jx, t_fade * one])


def _com_of_tl_ref(ref: TLRef, params: Params, beta=None):
    """The centre-of-mass state of a TL reference (eq. 1); z on the ground at beta [m], by
    default the true one (for plots)."""
    return to_com(TL, tl_state(ref.alpha[0], ref.alpha[1], ref.theta[0], ref.theta[1], params,
                               beta), params)


def _where_some(pred_b, fn, otherwise):
    """fn() if some run of the batch has pred_b (B,) bool, else `otherwise` (a batch-level
    condition: a step where no run switches skips fn, and the selects in it). fn() and
    otherwise: the same PyTree structure; fn() equals `otherwise` in the rows where pred_b
    does not hold."""
    return lax.cond(jnp.any(pred_b), lambda _: fn(), lambda o: o, otherwise)


# --- Take-off ------------------------------------------------------------------------------

@pytree_dataclass
class TakeoffDesign:
    """Design of the take-off transition maneuver (defaults reproduce Sec. VII's landmarks).

    theta_bar [rad]: the tilt θ* is driven to (C⁴ rise over t_tilt [s]) from theta_start [rad]
    (0: from the ground; theta_bar with the vehicle started tilted in TL: θ* = θ̄ held);
    f_sum_tilt [N]: (F1 + F2)* while tilting (θ-only law's design input);
    theta_on, theta_off [rad]: hysteresis of the θ-only ↔ (α, θ) switch;
    t_ramp [s]: duration of the α̈* ramp of the TL→FF approach;
    fz_target [N]: F_Z* the approach ends at (entry into G(TL, FF) with that margin);
    az_ff [m/s^2]: vertical acceleration of the FF reference; t_fade [s]: time over which the
    FF reference's initial pitch rate (anchored to the measured θ̇) fades; sigma2 [N]: the
    supervisor threshold σ2.
    """

    theta_bar: float = 0.3
    t_tilt: float = 1.4
    f_sum_tilt: float = 5.0
    theta_on: float = 0.2
    theta_off: float = 0.12
    t_ramp: float = 1.2
    fz_target: float = 2.0
    az_ff: float = 1.0
    t_fade: float = 0.3
    sigma2: float = 1.0
    theta_start: float = 0.0


class TakeoffState(NamedTuple):
    phase: jax.Array        # () int32: THETA_ONLY, ALPHA_THETA or FREE_FLIGHT
    alpha_anchor: jax.Array  # (4,) t0, α, α̇, α̈*(t0) at the (α, θ) switch
    ff_anchor: jax.Array    # (9,) t0, x, ẋ, z, ż, a_x, a_z, j_x, T_j at the FF latch
    switches: jax.Array     # () int32 controller switches so far
    chatter: jax.Array      # () int32 flips of the raw supervisor test F̂_Z >= −σ2 after the latch
    raw: jax.Array          # () bool the last raw supervisor test
    t_latch: jax.Array      # () time of the FF latch [s] (inf before)


@pytree_dataclass
class Takeoff(Controller):
    """The take-off controller (LL→TL→FF) with the Sec. VI supervisor."""

    design: TakeoffDesign = TakeoffDesign()
    tl_gains: TLGains = TLGains()
    ff_gains: FFGains = FFGains()

    def theta_jet(self, t):
        d = self.design
        return ((d.theta_bar - d.theta_start) * ramp_jet(t, d.t_tilt, 0)
                + polynomial_jet((_f(d.theta_start, t),), t))

    def _acc_final(self, params):
        v = params.vehicle
        d = self.design
        # θ* = θ̄ constant: (F1 + F2)* sin θ̄ = m α̈* + λH0 α̇*, so α̈* = (m g + F_Z*) tan θ̄ / m
        # reaches F_Z* >= fz_target (friction only adds).
        return (v.m * v.g + d.fz_target) * trig.tan(d.theta_bar) / v.m

    def alpha_jet(self, anchor, t, params):
        t0, a0, ad0, acc0 = anchor
        tau = t - t0
        acc1 = self._acc_final(params)
        return (polynomial_jet((a0, ad0, 0.5 * acc0), tau)
                + (acc1 - acc0) * ramp_jet(tau, self.design.t_ramp, 2))

    laws = 3  # THETA_ONLY, ALPHA_THETA, FREE_FLIGHT: the phase is the law's index
    output_reads_force = False  # the supervisor (update) reads F̂_Z; the laws do not

    def law(self, cs: TakeoffState):
        return cs.phase

    def output_state(self, cs: TakeoffState):
        return cs.phase, cs.alpha_anchor, cs.ff_anchor

    def _reference_of(self, k, t, cs: TakeoffState, x_com, params: Params):
        """The reference of law k (a static int) at time t."""
        if k == THETA_ONLY:
            _, ad = contact_coordinates(x_com, params)
            return tl_theta_only_inversion(self.theta_jet(t), _f(self.design.f_sum_tilt, t), ad,
                                           params)
        if k == ALPHA_THETA:
            return tl_inversion(self.alpha_jet(cs.alpha_anchor, t, params), self.theta_jet(t),
                                params)
        return _ff_anchored(cs.ff_anchor, t, params)

    def init(self, params, mode0, x_com0):
        z = jnp.zeros_like(x_com0[0])
        i0 = jnp.zeros((), jnp.int32)
        return TakeoffState(phase=i0, alpha_anchor=jnp.stack([z, z, z, z]),
                            ff_anchor=_ff_anchor(z, x_com0, _f(self.design.az_ff, z),
                                                 _f(self.design.t_fade, z), params),
                            switches=i0, chatter=i0, raw=jnp.zeros((), bool),
                            t_latch=z + jnp.inf)

    def _switch(self, meas, cs: TakeoffState):
        """(raw, latch, to_at, phase): the supervisor test, the FF latch, the θ-only → (α, θ)
        switch and the next phase."""
        d = self.design
        th = meas.x_com[4]
        raw = meas.f_z >= -d.sigma2                   # Sec. VI supervisor test
        latch = (cs.phase != FREE_FLIGHT) & raw
        to_at = (cs.phase == THETA_ONLY) & (th >= d.theta_on) & ~latch
        to_th = (cs.phase == ALPHA_THETA) & (th <= d.theta_off) & ~latch
        phase = jnp.where(latch, FREE_FLIGHT, jnp.where(
            to_at, ALPHA_THETA, jnp.where(to_th, THETA_ONLY, cs.phase))).astype(jnp.int32)
        return raw, latch, to_at, phase

    def _anchors(self, t, meas, params):
        """The (α, θ) and FF anchors (4,), (9,) a switch at t would set."""
        d = self.design
        x_com = meas.x_com
        # (α, θ) anchor: start at the measured foot state, with the α̈*(t0) that continues the
        # θ-only reference's u* (both rotors: eqs. 8-10 then give it back).
        a, ad = contact_coordinates(x_com, params)
        r = self._reference_of(THETA_ONLY, t, None, x_com, params)
        acc0 = tl_alpha_acc(self.theta_jet(t), r.u, ad, params)
        return (jnp.stack([t, a, ad, acc0]),
                _ff_anchor(t, x_com, _f(d.az_ff, t), _f(d.t_fade, t), params))

    def _keep(self, switch, new, cs: TakeoffState):
        """The anchors after the update: `new` ones where the switch sets them."""
        _, latch, to_at, _ = switch
        return (jnp.where(to_at, new[0], cs.alpha_anchor),
                jnp.where(latch, new[1], cs.ff_anchor))

    def _next(self, t, cs: TakeoffState, switch, anchors):
        raw, latch, to_at, phase = switch
        alpha_anchor, ff_anchor = anchors
        latched = cs.phase == FREE_FLIGHT
        return TakeoffState(
            phase=phase, alpha_anchor=alpha_anchor, ff_anchor=ff_anchor,
            switches=cs.switches + (phase != cs.phase).astype(jnp.int32),
            chatter=cs.chatter + (latched & (raw != cs.raw)).astype(jnp.int32),
            raw=raw, t_latch=jnp.where(latch, t, cs.t_latch))

    def update(self, t, mode, meas, cs: TakeoffState, params):
        sw = self._switch(meas, cs)
        return self._next(t, cs, sw, self._keep(sw, self._anchors(t, meas, params), cs))

    def update_batch(self, t, mode, meas, cs: TakeoffState, params):
        """`update` of a batch, the anchors computed only on the steps where some run switches
        (they are most of the update's cost, and a run switches a few times a run)."""
        vm = jax.vmap
        sw = vm(lambda c, m, s: c._switch(m, s))(self, meas, cs)
        anchors = _where_some(sw[1] | sw[2], lambda: vm(
            lambda c, m, p, w, s: c._keep(w, c._anchors(t, m, p), s))(self, meas, params, sw, cs),
            (cs.alpha_anchor, cs.ff_anchor))
        return vm(lambda c, s, w, a: c._next(t, s, w, a))(self, cs, sw, anchors)

    def _output_of(self, k, t, meas, cs: TakeoffState, params):
        ref = self._reference_of(k, t, cs, meas.x_com, params)
        if k == THETA_ONLY:
            return tl_theta_law(meas.x_com, ref, _f(self.design.f_sum_tilt, t), self.tl_gains,
                                params)
        if k == ALPHA_THETA:
            return tl_alpha_theta_law(meas.x_com, ref, self.tl_gains, params)
        return ff_law(meas.x_com, ref, self.ff_gains, params)

    def output(self, t, mode, meas, cs: TakeoffState, params, law=None):
        """u (2,) [N] of the phase's law; law=k (static) evaluates law k alone."""
        return _by_law(self, cs, law, lambda k: self._output_of(k, t, meas, cs, params))

    def _reference_com(self, k, t, cs: TakeoffState, x_com, params):
        r = self._reference_of(k, t, cs, x_com, params)
        if k == THETA_ONLY:  # α is not tracked: x*, ẋ* are reported as the measured ones
            tracked = jnp.asarray([False, False, True, True, True, True])
            return (_com_of_tl_ref(r, params).at[0].set(x_com[0]).at[1].set(x_com[1]), r.u,
                    tracked)
        xi = _com_of_tl_ref(r, params) if k == ALPHA_THETA else r.xi
        return xi, r.u, jnp.ones(6, bool)

    def reference(self, t, cs: TakeoffState, x_com, params, law=None):
        """(x_com* (6,), u* (2,), tracked (6,) bool) of the active phase, for plots and tubes.

        In the θ-only phase α is not tracked: x*, ẋ* are reported as the measured ones.
        law=k (static) evaluates phase k's alone.
        """
        return _by_law(self, cs, law, lambda k: self._reference_com(k, t, cs, x_com, params))


# --- Landing -------------------------------------------------------------------------------

@pytree_dataclass
class LandingDesign:
    """Design of the landing maneuver (FF→TL→LL, or FF→LL when θ* = 0).

    v_descent [m/s]: v̄z of Sec. IV-D, reached by a C⁴ ramp over t_accel [s];
    sigma2 [N]: F̂_Z must read below −σ2 (with a detected contact) to confirm touchdown;
    theta_acc [rad/s^2] (≥ 0): the magnitude of θ̈* = −theta_acc of the TL→LL approach
    (Sec. IV-E); t_unload [s]: thrust ramp
    to zero after touchdown.
    """

    v_descent: float = 0.5
    t_accel: float = 0.5
    sigma2: float = 1.0
    theta_acc: float = 4.0
    t_unload: float = 0.4


class LandingState(NamedTuple):
    phase: jax.Array         # () int32: FREE_FLIGHT or TOUCHDOWN
    start: jax.Array         # (3,) t0, x̄, z0 of the approach
    touchdown: jax.Array     # (5,) t_c, θ, θ̇, F1 + F2 at touchdown, unused
    switches: jax.Array
    chatter: jax.Array
    raw: jax.Array
    t_latch: jax.Array


@pytree_dataclass
class Landing(Controller):
    """The landing controller: FF→TL approach (Sec. IV-D), then TL→LL (Sec. IV-E) and unload."""

    design: LandingDesign = LandingDesign()
    tl_gains: TLGains = TLGains()
    ff_gains: FFGains = FFGains()

    def approach(self, start, t, params):
        d = self.design
        t0, xbar, z0 = start
        tau = t - t0
        z_jet = polynomial_jet((z0,), tau) - d.v_descent * ramp_jet(tau, d.t_accel, 1)
        return ff_inversion(polynomial_jet((xbar,), tau), z_jet, params)

    def init(self, params, mode0, x_com0):
        z = jnp.zeros_like(x_com0[0])
        i0 = jnp.zeros((), jnp.int32)
        return LandingState(phase=jnp.asarray(FREE_FLIGHT, jnp.int32),
                            start=jnp.stack([z, x_com0[0], x_com0[2]]),
                            touchdown=jnp.zeros(5, z.dtype), switches=i0, chatter=i0,
                            raw=jnp.zeros((), bool), t_latch=z + jnp.inf)

    def _switch(self, mode, meas, cs: LandingState):
        """(raw, latch): the supervisor's touchdown test and the touchdown latch."""
        raw = (mode != FF) & (meas.f_z < -self.design.sigma2)
        return raw, (cs.phase == FREE_FLIGHT) & raw

    def _anchors(self, t, meas, cs: LandingState, params):
        """The touchdown record (5,) a latch at t would set: t_c, θ, θ̇, F1 + F2 of the
        approach's reference, 0."""
        ref = self.approach(cs.start, t, params)
        x_com = meas.x_com
        return jnp.stack([t, x_com[4], x_com[5], ref.u[0] + ref.u[1], jnp.zeros_like(t)])

    def _keep(self, switch, td, cs: LandingState):
        """The touchdown record after the update: `td` where the latch sets it."""
        return jnp.where(switch[1], td, cs.touchdown)

    def _next(self, t, cs: LandingState, switch, td):
        raw, latch = switch
        phase = jnp.where(latch, TOUCHDOWN, cs.phase).astype(jnp.int32)
        latched = cs.phase == TOUCHDOWN
        return LandingState(
            phase=phase, start=cs.start, touchdown=td,
            switches=cs.switches + latch.astype(jnp.int32),
            chatter=cs.chatter + (latched & (raw != cs.raw)).astype(jnp.int32),
            raw=raw, t_latch=jnp.where(latch, t, cs.t_latch))

    def update(self, t, mode, meas, cs: LandingState, params):
        sw = self._switch(mode, meas, cs)
        return self._next(t, cs, sw, self._keep(sw, self._anchors(t, meas, cs, params), cs))

    def update_batch(self, t, mode, meas, cs: LandingState, params):
        """`update` of a batch, the touchdown record (the approach's reference) computed only
        on the steps where some run latches."""
        vm = jax.vmap
        sw = vm(lambda c, md, m, s: c._switch(md, m, s))(self, mode, meas, cs)
        td = _where_some(sw[1], lambda: vm(
            lambda c, m, s, p, w: c._keep(w, c._anchors(t, m, s, p), s))(self, meas, cs, params,
                                                                         sw), cs.touchdown)
        return vm(lambda c, s, w, a: c._next(t, s, w, a))(self, cs, sw, td)

    def _touchdown_refs(self, t, cs: LandingState, x_com, params):
        d = self.design
        t_c, th_c, thd_c, f_c, _ = cs.touchdown
        tau = jnp.maximum(t - t_c, 0.0)
        f_sum = f_c * (1.0 - smoothstep(tau, d.t_unload))
        theta_jet = polynomial_jet((th_c, thd_c, -0.5 * d.theta_acc), t - t_c)
        _, ad = contact_coordinates(x_com, params)
        return tl_theta_only_inversion(theta_jet, f_sum, ad, params), f_sum

    laws = 2  # 0: the FF approach; 1: touchdown (TL/LL)
    output_reads_force = False  # the supervisor (update) reads F̂_Z; the laws do not

    def law(self, cs: LandingState):
        return (cs.phase == TOUCHDOWN).astype(jnp.int32)

    def output_state(self, cs: LandingState):
        return cs.phase, cs.start, cs.touchdown

    def _output_of(self, k, t, mode, x_com, cs: LandingState, params):
        if k == 0:
            return ff_law(x_com, self.approach(cs.start, t, params), self.ff_gains, params)
        r_tl, f_sum = self._touchdown_refs(t, cs, x_com, params)
        u_tl = tl_theta_law(x_com, r_tl, f_sum, self.tl_gains, params)
        return jnp.where(mode == TL, u_tl, jnp.stack([f_sum / 2, f_sum / 2]))

    def output(self, t, mode, meas, cs: LandingState, params, law=None):
        """u (2,) [N] of the phase's law; law=k (static) evaluates law k alone."""
        return _by_law(self, cs, law, lambda k: self._output_of(k, t, mode, meas.x_com, cs, params))

    def _reference_com(self, k, t, cs: LandingState, x_com, params):
        if k == 0:
            ref = self.approach(cs.start, t, params)
            return ref.xi, ref.u, jnp.ones(6, bool)
        # After touchdown nothing is tracked against a reference: the TL→LL approach drives
        # θ* below 0 on purpose and the landed vehicle rests at θ = 0; the landing's outcome
        # is judged by its transitions and final state instead.
        r_tl, f_sum = self._touchdown_refs(t, cs, x_com, params)
        landed = _com_of_tl_ref(r_tl, params).at[0].set(x_com[0]).at[1].set(x_com[1])
        return landed, jnp.stack([f_sum / 2, f_sum / 2]), jnp.zeros(6, bool)

    def reference(self, t, cs: LandingState, x_com, params, law=None):
        """(x_com* (6,), u* (2,), tracked (6,) bool): the approach until touchdown (all tracked),
        then the touchdown phase's θ reference, for plots only (nothing tracked); law=k
        (static) evaluates phase k's alone."""
        return _by_law(self, cs, law, lambda k: self._reference_com(k, t, cs, x_com, params))


# --- ε-robustness of the designed maneuvers (Sec. IV) ----------------------------------------

class Robustness(NamedTuple):
    """Margins (> 0 is robust) of a maneuver's nominal reference, per guard, over time.

    t: (m,) times [s] (m = 3n for the take-off: its θ-only, approach and FF parts, n each; m =
    n for the landing); margins: name -> (m,) (inf where the guard does not apply); reach: the
    margin of the approach's entry into its target guard at its end ([N]; a landing that never
    comes down, a hover, gives the height still to go [m], < 0: only the sign is compared);
    ok: all margins > 0.
    """

    t: jax.Array
    margins: dict
    reach: jax.Array
    ok: jax.Array


def _margins_along(mode, theta, u, z, eps, params):
    return jax.vmap(lambda th, uu, zz: robustness_margins(mode, th, uu, zz, eps, params))(
        theta, u, z)


def _verdict(t, margins, reach):
    ok = jnp.asarray(reach > 0)
    for m in margins.values():
        ok = ok & jnp.all(m > 0)
    return Robustness(t=t, margins=margins, reach=reach, ok=ok)


def _first(mask):
    """(index of mask's first True, or its last index if none; whether any) for a (n,) mask:
    where a check's approach ends."""
    hit = jnp.any(mask)
    return jnp.where(hit, jnp.argmax(mask), mask.shape[0] - 1), hit


def _until(margins, k_end):
    """The margins with the grid times after index k_end left out (inf): past the approach's
    end."""
    after = jnp.arange(next(iter(margins.values())).shape[0]) > k_end
    return {k: jnp.where(after, jnp.inf, m) for k, m in margins.items()}


def _cat(*parts):
    return {k: jnp.concatenate([p[k] for p in parts]) for k in parts[0]}


def takeoff_robustness(ctrl: "Takeoff", params: Params, eps=(0.02, 0.05, 0.1), n=200):
    """ε-robustness of the take-off's nominal reference (α̇ = 0 at the (α, θ) anchor).

    TL part (θ-only tilt, then the (α, θ) approach): actuator limits, no lift-off before the
    approach (−F_Z over the ε-ball), no return to LL once θ* > ε_θ; `reach`: the ε-ball around
    the approach's end inside G(TL, FF) (min F_Z). FF part (1 s after): stays airborne.
    eps = (ε_z [m], ε_θ [rad], ε_F [N]).
    """
    d = ctrl.design
    dtype = params.dtype
    grid = jnp.linspace(0.0, 1.0, n, dtype=dtype)
    t_tilt = jnp.asarray(d.t_tilt, dtype)
    # θ*(t_on) = θ_on: the (α, θ) law takes over there.
    tt = grid * t_tilt
    t_on = tt[jnp.argmax(jax.vmap(lambda s: ctrl.theta_jet(s)[0])(tt) >= d.theta_on)]
    zero = jnp.zeros((), dtype)
    tA = grid * t_on
    refA = jax.vmap(lambda s: tl_theta_only_inversion(ctrl.theta_jet(s), _f(d.f_sum_tilt, s),
                                                      zero, params))(tA)
    r_on = tl_theta_only_inversion(ctrl.theta_jet(t_on), _f(d.f_sum_tilt, t_on), zero, params)
    anchor = jnp.stack([t_on, zero, zero, tl_alpha_acc(ctrl.theta_jet(t_on), r_on.u, zero,
                                                       params)])
    tB = t_on + grid * d.t_ramp
    refB = jax.vmap(lambda s: tl_inversion(ctrl.alpha_jet(anchor, s, params),
                                           ctrl.theta_jet(s), params))(tB)
    zA = contact_height_nominal(refA.theta[:, 0], params)
    zB = contact_height_nominal(refB.theta[:, 0], params)
    mA = _margins_along(TL, refA.theta[:, 0], refA.u, zA, eps, params)
    mB = _margins_along(TL, refB.theta[:, 0], refB.u, zB, eps, params)
    mB["stay_on_ground"] = jnp.full_like(tB, jnp.inf)  # the approach is meant to leave
    tilted = refA.theta[:, 0] > eps[1]
    mA["stay_tilted"] = jnp.where(tilted, mA["stay_tilted"], jnp.inf)
    # Entry into G(TL, FF): the first grid time the whole ε-ball has F_Z > 0 (its min over
    # the ball); the approach (and its limits) ends there. reach: that min F_Z there (> 0; the
    # margin at the first grid time inside, so it scales with the grid's step), or, if the
    # ball never lies in G(TL, FF) within t_ramp, its largest min F_Z (<= 0).
    fz_min = jax.vmap(lambda th, uu: force_z_bounds(th, uu, eps, params)[0])(
        refB.theta[:, 0], refB.u)
    entered = fz_min > 0
    k_end, hit = _first(entered)
    reach = jnp.where(hit, fz_min[k_end], jnp.max(fz_min))
    mB = _until(mB, k_end)
    endB = jax.tree_util.tree_map(lambda a: a[k_end], refB)
    t_end = tB[k_end]
    # FF part: anchored at the approach's end (COM state of the reference there, on β̄ like
    # the TL part's heights).
    com = _com_of_tl_ref(endB, params, params.nominal.beta_bar)
    ff_anchor = _ff_anchor(t_end, com, _f(d.az_ff, t_end), _f(d.t_fade, t_end), params)
    tC = t_end + grid
    refC = jax.vmap(lambda s: _ff_anchored(ff_anchor, s, params))(tC)
    mC = _margins_along(FF, refC.xi[:, 4], refC.u, refC.xi[:, 2], eps, params)
    return _verdict(jnp.concatenate([tA, tB, tC]), _cat(mA, mB, mC), reach)


def landing_robustness(ctrl: "Landing", params: Params, z0=1.5, eps=(0.02, 0.05, 0.1), n=200):
    """ε-robustness of the landing approach from hover at z0 [m] (Sec. IV-D).

    Until the reference comes within 2 ε_z of the highest possible ground's contact height
    (β̄): stays airborne; until it reaches that height: upright and within actuator limits;
    `reach`: at touchdown the ε-ball lies in {F_Z < 0} (−max F_Z [N]), so the contact is a
    landing and not a touch-and-go (a hover: β̄'s contact height − z0 [m]).
    """
    d, dtype = ctrl.design, params.dtype
    start = jnp.asarray([0.0, 0.0, z0], dtype)
    z_contact = contact_height_nominal(0.0, params)  # landed on β̄
    # The window: z* falls by v (τ − t_accel/2) once the descent is ramped in, so it reaches
    # the contact by t_accel + Δz / v; a hover (v = 0) never does, and is checked over
    # t_accel + 1 s. The check ends at the first grid time at or below the contact.
    v_d = jnp.asarray(d.v_descent, dtype)
    span = d.t_accel + jnp.where(v_d > 0, (z0 - z_contact) / jnp.where(v_d > 0, v_d, 1), 1)
    t = jnp.linspace(0.0, 1.0, n, dtype=dtype) * span
    ref = jax.vmap(lambda s: ctrl.approach(start, s, params))(t)
    m = _margins_along(FF, ref.xi[:, 4], ref.u, ref.xi[:, 2], eps, params)
    # Airborne is required while z* > contact + 2 ε_z, the ball (z* ± ε_z) a ball's width
    # clear of the highest ground; below, the approach is meant to touch it.
    m["stay_airborne"] = jnp.where(ref.xi[:, 2] > z_contact + 2 * eps[0], m["stay_airborne"],
                                   jnp.inf)
    touched = ref.xi[:, 2] <= z_contact
    k_end, hit = _first(touched)
    m = _until(m, k_end)
    end = jax.tree_util.tree_map(lambda a: a[k_end], ref)
    # reach: at touchdown −max F_Z over the ball; never down: the height still to go (< 0)
    reach = jnp.where(hit, robustness_margins(
        TL, end.xi[4], end.u, end.xi[2], eps, params)["stay_on_ground"], z_contact - end.xi[2])
    return _verdict(t, m, reach)


def contact_height_nominal(theta, params: Params):
    """β̄ + ℓ sin(θ + γ): the contact height the controller must assume (β <= β̄)."""
    return contact_height(theta, params, params.nominal.beta_bar)


@trig.jit
def tracking_errors(ctrl, traj, params: Params):
    """Tracking errors of a simulated single run: (err (n+1, 6), x_ref (n+1, 6), u_ref (n+1, 2)).

    err = x_com − x_com* on the components the active phase tracks, 0 elsewhere (see the
    controllers' `reference`). Compiled (once per controller type and trajectory length):
    op by op, the reference of every law at every sample took seconds.
    """
    ref = jax.vmap(lambda t, cs, x: ctrl.reference(t, cs, x, params))(
        traj.t, traj.cstate, traj.x_com)
    x_ref, u_ref, tracked = ref
    err = jnp.where(tracked, traj.x_com - x_ref, 0.0)
    return err, x_ref, u_ref
