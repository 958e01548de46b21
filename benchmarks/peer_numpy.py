"""Peer implementations of quadhybrid's nominal take-off closed loop, for the benchmarks: what a
user would write by hand, without JAX, to compare the engine against.

    run_numpy(inp, dt, n_steps, dtype=np.float64, loc="engine")
                                                       vectorized numpy, fixed-step RK4
    run_scipy(inp, dt, n_steps, rtol=1e-10, atol=1e-12, runs=None, guard_eps=None)
                                                       per-run loop, scipy solve_ivp (RK45)
    check(B=64, precision="float64", B_scipy=8, ...)   agreement with the engine (prints JSON)
    bench(batches=(1024, 4096), scipy_runs=4, ...)     timings (prints JSON)
    compare(ref, peer, idx=None)                       agreement of one peer with the engine

    python benchmarks/peer_numpy.py check [B] [precision] [B_scipy]
    python benchmarks/peer_numpy.py bench [B ...]

`inp` is what `_common.run_inputs(cfg, indices)` returns: lam_x, lam_z, lam_h, beta (B,) and the
force-sensor noise (B, n_steps), the exact noise the engine applies at sample k. Both runners
return {"err_max": (B, 3) [m, m, rad], "seq": [((from, to), ...) per run], "t": [[t, ...] per
run], "status": (B,)}, the quantities `_common.engine_metrics` gives for the engine.

One numpy port of the model (quadhybrid/model.py), the jets (maneuvers.py), the `Takeoff`
controller with its supervisor (control.py, TakeoffDesign defaults, sigma2 = 1), the sensor
(signals.NoisySensor: F^_Z = F_Z(theta, u_prev) + n) and the tube error (sweep.Metrics) is shared
by both runners. Every function takes scalars or arrays: a state `xi` has shape (6,) + batch (a
component axis first, runs last), an input `u` (2,) + batch. The closed loop is the engine's
(integrate.py) step for step:

  1. sample at t_k = k dt: the controller's update then output, with F^_Z = F_Z(theta, u_prev)
     + n_k, u_prev the input of the previous sample (or of the last jump's re-sample);
  2. settle the jumps that hold at t_k (`_instant`: the guards with the priorities and ground
     rules of integrate.py), each reset followed by a re-sample of the controller at that
     instant (same noise n_k, u_prev = the current input), up to 6 jumps;
  3. the tube error max |x_com - x_ref| on the tracked x, z, theta at t_k (after those jumps);
  4. flow over [t_k, t_k + dt] with the continuous law (controller output at every stage, its
     discrete state frozen) and a guard check at the end of the step.

What differs between the runners is step 4:

* run_numpy: one classical RK4 step of length dt for every run (masks select each run's mode),
  then the contact constraint re-imposed in TL/LL (z, z' from theta, theta'). Runs whose guard
  surfaces (`_surfaces`: LL: F_Z, F_tau, the torque about P1; TL: F_Z, -theta, theta - theta_max;
  FF: -lowest foot) read >= 0 at the step end are taken aside (fancy indexing) and the crossing
  is localised on the RK4 dense output tau -> RK4(xi_k, tau) (one RK4 step of length tau from
  the step start) by Illinois regula falsi (a bracketing secant). loc="engine" (default) does
  what the engine does: 12 safeguarded iterations, then one Newton step from the bracket's right
  end, its slope the engine's difference quotient over the last eighth of the final bracket.
  loc="converged" iterates to a bracket of 8 ulp and takes its right end: the true crossing of
  the RK4 dense output. Then the reset, the controller re-sampled, jumps settled and the rest of
  the step integrated in the new mode (RK4 of the remaining length), up to 3 events per step.
* run_scipy: one solve_ivp(RK45) call per sample interval [k dt, (k+1) dt) (the noise and the
  controller's discrete state change at samples), first_step = the interval, with the current
  mode's guard surfaces as terminal events (direction +1, scipy's own root finder); at an
  event: the reset, the re-sample, the settle, and a new solve_ivp call for the rest of the
  interval. The contact constraint is re-imposed at the end of each call (as the engine does
  after each RK4 step). RK45 accepts one 1 ms step per interval for any rtol in [1e-10, 1e-3]
  here, so the tolerance hardly matters: the default rtol = 1e-10, atol = 1e-12 gives tube
  errors within 1e-8 of the engine's (RK4, dt = 1 ms) and rtol = 1e-6 or 1e-3 the same.

Measured agreement with the engine (float64, 64 runs; scipy on 2): identical mode sequences
(all LL -> TL -> FF) and statuses; tube errors within 1.2e-15 (numpy, both localisations),
4.2e-9 (scipy); TL -> FF times identical (every lift-off is a jump at a sample instant: the
supervisor's latch switches to the FF law, which makes F_Z >= 0 at once). LL -> TL: F_tau - tol
grows like t^3 from 0 at t = 0 (the theta reference starts with a C4 smoothstep), a flat root;
loc="converged" and scipy find it at t = 1.4905e-5 s, the engine at 1.5165e-5 s (its Newton
step from the bracket's end on the flat root; 1.5489e-5 s before session 29, with the exact
slope), loc="engine" at 1.5001e-5 s (1.6e-7 s from the engine: on the flat root, F_tau near
its tolerance, rounding-level differences between the two implementations' surfaces move the
difference quotient; 7.8e-8 s apart before, the port's 5-point stencil against the engine's
jvp; median of 64 noise-free runs, benchmarks' nominal take-off). Before the port took
the engine's safeguard (bisect when an iteration does not halve the bracket) and its 12
iterations, loc="engine" was 6.5e-4 s late, like the engine before its safeguard. The state is
unaffected (theta would move by ~1e-15 rad in the meantime), the recorded time is not. In
float32 the crossing is at 11.5 ms (the torque tolerance scales with eps).

Noise-free parts of the engine that the take-off never exercises are still ported (FF
touchdowns, the TL -> LL impact rule, overturn and jump/event caps, status codes), but the
detected mode (`contact_mode`) is not: the Takeoff controller never reads it.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

__all__ = ["run_numpy", "run_scipy", "check", "bench", "Params", "Design"]

LL, TL, FF = 0, 1, 2
MODE_NAMES = ("LL", "TL", "FF")
THETA_ONLY, ALPHA_THETA, FREE_FLIGHT = 0, 1, 2
FINISHED, OVERTURNED, MIRROR_CONTACT, JUMP_CAP, EVENT_CAP, NONFINITE = range(6)
MAX_TRANSITIONS, MAX_JUMPS, MAX_EVENTS = 16, 6, 3
LOC_ITERS, LOC_ULPS = 60, 8
ENGINE_EVENT_ITERS = 12  # integrate.SimConfig.event_iters: safeguarded Illinois iterations
ENGINE_DIFF_FRACTION = 8  # integrate.DIFF_FRACTION: the Newton slope spans 1/8 of the bracket


# --- Parameters -------------------------------------------------------------------------------

class Params:
    """quadhybrid.params.paper_params() with the run's lam_x, lam_z, lam_h, beta: every field a
    0-d array of `dtype` except those four, which may be (B,) arrays."""

    PER_RUN = ("lam_x", "lam_z", "lam_h", "beta")

    def __init__(self, lam_x, lam_z, lam_h, beta, dtype=np.float64):
        f = lambda v: np.asarray(v, dtype)  # noqa: E731
        m, g, l_g, gamma = 1.0, 9.81, 0.3, math.radians(10.0)
        self.dtype = np.dtype(dtype)
        self.m, self.J, self.l_g, self.gamma, self.r = f(m), f(0.5), f(l_g), f(gamma), f(0.5)
        self.ell, self.g = f(l_g / math.cos(gamma)), f(g)
        self.f_min, self.f_max, self.level_tol = f(0.0), f(m * g), f(1e-3)
        self.lam_x, self.lam_z, self.lam_h, self.beta = f(lam_x), f(lam_z), f(lam_h), f(beta)
        self.lam_x0, self.lam_z0, self.lam_h0, self.beta_bar = f(0.5), f(0.5), f(8.0), f(1.02)
        self.theta_max = np.pi / 2 - self.gamma
        self.eps = np.finfo(self.dtype).eps
        #: the epsilon the guards' rounding tolerances scale with (`_torque_tol`, the contact
        #: screen): the precision's own, unless a reference of another precision's model
        #: sets it (run_numpy's and run_scipy's guard_eps)
        self.guard_eps = self.eps

    def sub(self, idx):
        """The parameters of the runs `idx` (an index array or an int)."""
        out = object.__new__(Params)
        out.__dict__.update(self.__dict__)
        for k in self.PER_RUN:
            a = self.__dict__[k]
            if a.ndim:
                out.__dict__[k] = a[idx]
        return out


class Design:
    """TakeoffDesign (sigma2 = 1), TLGains and FFGains defaults, cast to `dtype`."""

    def __init__(self, dtype=np.float64):
        f = lambda v: np.asarray(v, dtype)  # noqa: E731
        self.theta_bar, self.t_tilt, self.f_sum_tilt = f(0.3), f(1.4), f(5.0)
        self.theta_on, self.theta_off, self.t_ramp = f(0.2), f(0.12), f(1.2)
        self.fz_target, self.az_ff, self.t_fade, self.sigma2 = f(2.0), f(1.0), f(0.3), f(1.0)
        self.kp_alpha, self.kd_alpha = f(40.0), f(2.0)
        self.kp_theta, self.kd_theta = f(40.0), f(2.0)
        self.K1, self.K2, self.lam1, self.lam2 = f(2.0), f(1.0), f(0.2), f(3.0)
        self.KP, self.KD, self.k1, self.k2 = f(70.0), f(1.0), f(10.0), f(10.0)


def _st(*parts):
    """np.stack of broadcast scalars/arrays, in their (weakly promoted) common dtype."""
    p0 = parts[0]
    if isinstance(p0, np.ndarray) and all(
            isinstance(p, np.ndarray) and p.shape == p0.shape and p.dtype == p0.dtype
            for p in parts):
        return np.stack(parts)
    dt = np.result_type(*parts)
    return np.stack(np.broadcast_arrays(*[np.asarray(p, dt) if not isinstance(p, np.ndarray)
                                          else p for p in parts])).astype(dt, copy=False)


# --- Model (quadhybrid/model.py) ----------------------------------------------------------------

def force_z(th, u, P):
    return (u[0] + u[1]) * np.cos(th) - P.m * P.g


def torque_contact(th, u, P):
    return (u[0] + u[1]) * P.l_g + (u[0] - u[1]) * P.r - P.m * P.g * P.ell * np.cos(th + P.gamma)


def _safe_tl_angle(th, P):
    return np.where(th < P.theta_max, th, np.zeros_like(th))


def h_alpha(th, thd, ad, lam_h, P):
    c = np.cos(th + P.gamma)
    return P.g * np.tan(th + P.gamma) - P.ell / c * thd**2 - lam_h / (P.m * c**2) * ad


def h_theta(th, thd, ad, lam_h, P):
    c = np.cos(th + P.gamma)
    s = np.sin(th + P.gamma)
    return (-P.g / (P.ell * c) + np.tan(th + P.gamma) * thd**2
            + lam_h * s / (P.m * P.ell * c**2) * ad)


def f_theta_tl(th, f_sum, f_diff, P):
    c = np.cos(th + P.gamma)
    return ((f_sum * (P.l_g - P.ell * np.sin(th) * np.sin(th + P.gamma)) + f_diff * P.r)
            / (P.m * P.ell**2 * c**2))


def virtual_forces(th, u, P):
    f_sum, f_diff = u[0] + u[1], u[0] - u[1]
    c = np.cos(th + P.gamma)
    s = np.sin(th + P.gamma)
    f_theta = f_theta_tl(th, f_sum, f_diff, P)
    torque = f_sum * P.l_g + f_diff * P.r
    f_alpha = (f_sum * np.sin(th) - s / P.ell * torque) / (P.m * c**2)
    return f_alpha, f_theta


def rotor_forces(th, f_alpha, f_theta, P):
    th = np.where(np.abs(th) > 1e-6, th, np.where(th < 0, -1e-6, 1e-6))  # singular at 0
    ls = P.ell * np.sin(th + P.gamma)
    w1 = P.m * (f_alpha + ls * f_theta)
    w2 = P.m * (ls * f_alpha + P.ell**2 * f_theta)
    f_sum = w1 / np.sin(th)
    f_diff = (w2 - f_sum * P.l_g) / P.r
    return _st((f_sum + f_diff) / 2, (f_sum - f_diff) / 2)


def flow_ff(xi, u, P):
    _, xd, _, zd, th, thd = xi
    f_sum = u[0] + u[1]
    xdd = (f_sum * np.sin(th) - P.lam_x * xd) / P.m
    zdd = (f_sum * np.cos(th) - P.m * P.g - P.lam_z * zd) / P.m
    thdd = (u[0] - u[1]) * P.r / P.J
    return _st(xd, xdd, zd, zdd, thd, thdd)


def tl_accelerations(xi, u, P):
    ad, th, thd = xi[1], _safe_tl_angle(xi[4], P), xi[5]
    f_alpha, f_theta = virtual_forces(th, u, P)
    return f_alpha + h_alpha(th, thd, ad, P.lam_h, P), f_theta + h_theta(th, thd, ad, P.lam_h, P)


def flow_tl(xi, u, P):
    ad, thd = xi[1], xi[5]
    add, thdd = tl_accelerations(xi, u, P)
    th = _safe_tl_angle(xi[4], P)
    c, s = np.cos(th + P.gamma), np.sin(th + P.gamma)
    zd = P.ell * c * thd
    zdd = P.ell * (c * thdd - s * thd**2)
    return _st(ad, add, zd, zdd, thd, thdd)


def flow_ll(xi, u, P):
    ad = xi[1]
    zero = np.zeros_like(ad)
    return _st(ad, -P.lam_h * ad / P.m, zero, zero, zero, zero)


def flow(mode, xi, u, P):
    """The fused flow map: every run's own mode by select (as the engine's `flow_fused`);
    a mode's flow is only evaluated when some run is in it."""
    out = np.zeros_like(xi)
    for q, fn in ((LL, flow_ll), (TL, flow_tl), (FF, flow_ff)):
        sel = mode == q
        if np.any(sel):
            out = np.where(sel, fn(xi, u, P), out)
    return out


def contact_height(th, P):
    return P.beta + P.ell * np.sin(th + P.gamma)


def foot_heights(xi, P):
    z, zd, th, thd = xi[2], xi[3], xi[4], xi[5]
    h1 = z - contact_height(-th, P)  # as model.foot_heights rounds them
    h1d = zd + P.ell * np.cos(P.gamma - th) * thd
    h2 = z - contact_height(th, P)
    h2d = zd - P.ell * np.cos(th + P.gamma) * thd
    return (h1, h1d), (h2, h2d)


def to_com(mode, xi, P):
    a, ad, z, zd, th, thd = xi
    x = a - P.ell * np.cos(th + P.gamma)
    xd = ad + P.ell * np.sin(th + P.gamma) * thd
    return np.where(mode == FF, xi, _st(x, xd, z, zd, th, thd))


def _to_contact(xi, P):
    x, xd, th, thd = xi[0], xi[1], xi[4], xi[5]
    return x + P.ell * np.cos(th + P.gamma), xd - P.ell * np.sin(th + P.gamma) * thd


def _r_to_ll(xi, P):
    zero = np.zeros_like(xi[0])
    z = P.beta + P.ell * np.sin(P.gamma) + zero
    return _st(xi[0], xi[1], z, zero, zero, zero)


def reset(q_from, q_to, xi, u, P):
    """reset_fused: R(q_from, q_to) with the alpha <-> x change (Sec. II-B.6)."""
    to_ff = to_com(TL, xi, P)
    to_ll = _r_to_ll(xi, P)
    a, ad = _to_contact(xi, P)
    ff_ll = _r_to_ll(_st(a, ad, xi[2], xi[3], xi[4], xi[5]), P)
    zd, th = xi[3], xi[4]
    thd = zd / (P.ell * np.cos(_safe_tl_angle(th, P) + P.gamma))
    ff_tl = _st(a, ad, contact_height(th, P), zd, th, thd)
    out = np.where(q_to == FF, to_ff, xi)
    out = np.where(q_to == LL, np.where(q_from == FF, ff_ll, to_ll), out)
    out = np.where((q_from == FF) & (q_to == TL), ff_tl, out)
    return np.where(q_from == q_to, xi, out)


# --- Engine pieces (quadhybrid/integrate.py) -----------------------------------------------------

def _project(mode, xi, P):
    """Contact constraint (z, z') re-imposed in TL and LL (integrate._project)."""
    th, thd = xi[4], xi[5]
    tl = _st(xi[0], xi[1], contact_height(th, P), P.ell * np.cos(th + P.gamma) * thd, th, thd)
    zero = np.zeros_like(th)
    ll = _st(xi[0], xi[1], contact_height(zero, P), zero, zero, zero)
    return np.where(mode == TL, tl, np.where(mode == LL, ll, xi))


def _torque_tol(P):
    return 64 * P.guard_eps * P.m * P.g * P.ell


def _lowest_foot(xi, P):
    (h1, h1d), (h2, h2d) = foot_heights(xi, P)
    p2 = (h2 < h1) | ((h2 == h1) & (h2d <= h1d))
    return np.where(p2, h2, h1), np.where(p2, h2d, h1d), p2


def _torque_p1(th, u, P):
    """The torque about P1 that would lift P2: F_tau with the rotors swapped, theta negated."""
    return torque_contact(-th, u[::-1], P)


def _surfaces(mode, xi, u, P):
    """Guard surfaces (3,) + batch of each run's mode; an event is a value becoming >= 0."""
    th = xi[4]
    fz = force_z(th, u, P)
    ft = torque_contact(th, u, P) - _torque_tol(P)
    low, _, _ = _lowest_foot(xi, P)
    none = -np.ones_like(fz)
    ll = _st(fz, ft, _torque_p1(th, u, P) - _torque_tol(P))
    tl = _st(fz, -th, th - P.theta_max)
    ff = _st(-low, none, none)
    return np.where(mode == LL, ll, np.where(mode == TL, tl, ff))


def _ff_contact_target(xi, P):
    th = xi[4]
    level = np.abs(th) <= P.level_tol
    target = np.where(level, LL, TL)
    status = np.where(~level & (th < 0), MIRROR_CONTACT, FINISHED)
    return target, status


def _instant(mode, xi, u, P):
    """(target, status) of the guards holding at this instant, with the engine's priorities
    and ground rules (integrate._instant)."""
    th = xi[4]
    fz = force_z(th, u, P)
    tq = torque_contact(th, u, P)
    # LL: FF before TL; F_tau >= 0 read beyond rounding.
    ll_tl = (tq > _torque_tol(P)) | (th > 0)
    ll_target = np.where(fz >= 0, FF, np.where(ll_tl, TL, LL))
    # ... and tipping onto P1 (not modelled) ends the run
    ll_status = np.where((ll_target == LL) & (_torque_p1(th, u, P) > _torque_tol(P)),
                         MIRROR_CONTACT, FINISHED)
    # TL: FF before LL; the impact of P1 also when F_tau >= 0.
    _, thdd = tl_accelerations(xi, u, P)
    p1_down = (xi[5] < 0) | ((xi[5] <= 0) & (thdd < 0))
    tl_to_ll = ((th <= 0) & (tq < 0)) | ((th <= 0) & p1_down)
    tl_target = np.where(fz >= 0, FF, np.where(tl_to_ll, LL, TL))
    tl_status = np.where((tl_target == TL) & (th >= P.theta_max), OVERTURNED, FINISHED)
    # FF: the lower foot at the ground moving (or accelerating) into it.
    low, low_d, p2 = _lowest_foot(xi, P)
    acc = flow_ff(xi, u, P)
    low_dd = np.where(p2,
                      acc[3] - P.ell * (np.cos(th + P.gamma) * acc[5]
                                        - np.sin(th + P.gamma) * xi[5] ** 2),
                      acc[3] + P.ell * (np.cos(P.gamma - th) * acc[5]
                                        + np.sin(P.gamma - th) * xi[5] ** 2))
    eps = 64 * P.guard_eps
    tol = eps * (1 + np.abs(P.beta) + P.ell)
    v_tol = eps * (1 + np.abs(xi[3]) + P.ell * np.abs(xi[5]))
    into = (low <= tol) & ((low_d < -v_tol) | ((low_d <= v_tol) & (low_dd < 0)))
    c_target, c_status = _ff_contact_target(xi, P)
    ff_target = np.where(into & (c_status == FINISHED), c_target, FF)
    ff_status = np.where(into, c_status, FINISHED)
    target = np.where(mode == LL, ll_target, np.where(mode == TL, tl_target, ff_target))
    status = np.where(mode == TL, tl_status, np.where(mode == FF, ff_status, ll_status))
    return target, status


def _event_target(mode, idx, xi, P):
    c_target, c_status = _ff_contact_target(xi, P)
    ll_t = np.where(idx == 0, FF, np.where(idx == 1, TL, LL))
    ll_s = np.where(idx == 2, MIRROR_CONTACT, FINISHED)
    tl_t = np.where(idx == 0, FF, np.where(idx == 1, LL, TL))
    tl_s = np.where(idx == 2, OVERTURNED, FINISHED)
    target = np.where(mode == LL, ll_t, np.where(mode == TL, tl_t,
                                                np.where(c_status == 0, c_target, FF)))
    status = np.where(mode == TL, tl_s, np.where(mode == FF, c_status, ll_s))
    return target, status


# --- Jets (quadhybrid/maneuvers.py) -------------------------------------------------------------

_S = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
_S_INT = (_S, _S.integ(), _S.integ(2))
_S_COEF = {}  # (k, j, dtype) -> Horner coefficients, highest first
_S1_AT_1 = float(_S_INT[1](1.0))
_S_INT_D1_AT_1 = [float(p.deriv(1)(1.0)) for p in _S_INT]


def _coef(k, j, dtype):
    key = (k, j, dtype)
    if key not in _S_COEF:
        poly = _S_INT[k].deriv(j) if j else _S_INT[k]
        _S_COEF[key] = np.asarray(poly.coef[::-1], dtype)
    return _S_COEF[key]


def ramp_jet(tau, T, k=0):
    """Jet (5,) + shape of the k-th integral of the C4 smoothstep S(tau/T)."""
    s = np.clip(tau / T, 0.0, 1.0)
    dt = s.dtype
    jet = [T ** (k - j) * np.polyval(_coef(k, j, dt), s) for j in range(5)]
    e = np.maximum(tau - T, 0.0)
    if k >= 1:
        c1 = T ** (k - 1) * _S_INT_D1_AT_1[k]
        jet[0] = jet[0] + (c1 * e if k == 1 else _S1_AT_1 * T * e + 0.5 * e**2)
        if k == 2:
            jet[1] = jet[1] + e
    return _st(*jet)


def polynomial_jet(coefs, tau):
    # Same arithmetic as maneuvers.polynomial_jet (c * k * tau**0 is c * k, bit for bit).
    zero = np.zeros_like(tau)
    pw = {1: tau, 2: tau**2}
    out = []
    for j in range(5):
        val = zero
        for i, c in enumerate(coefs):
            if i == j:
                val = val + c * math.perm(i, j)
            elif i > j:
                val = val + c * math.perm(i, j) * pw[i - j]
        out.append(val + zero)
    return _st(*out)


def ff_inversion(x_jet, z_jet, P):
    """(xi* (6,), u* (2,)) of the FF-single inversion (Sec. IV-B), nominal lam_x0, lam_z0."""
    x, xd, xdd, x3, x4 = x_jet
    z, zd, zdd, z3, z4 = z_jet
    N = P.m * xdd + P.lam_x0 * xd
    D = P.m * P.g + P.m * zdd + P.lam_z0 * zd
    Nd, Ndd = P.m * x3 + P.lam_x0 * xdd, P.m * x4 + P.lam_x0 * x3
    Dd, Ddd = P.m * z3 + P.lam_z0 * zdd, P.m * z4 + P.lam_z0 * z3
    th = np.arctan2(N, D)
    R = N**2 + D**2
    num = Nd * D - N * Dd
    thd = num / R
    thdd = ((Ndd * D - N * Ddd) * R - num * 2 * (N * Nd + D * Dd)) / R**2
    f_sum = D / np.cos(th)
    f_diff = P.J / P.r * thdd
    return _st(x, xd, z, zd, th, thd), _st((f_sum + f_diff) / 2, (f_sum - f_diff) / 2)


def f_diff_for_f_theta(th, f_sum, f_theta, P):
    """Eq. (11) solved for F1 - F2. The engine evaluates f_theta_tl(th, 1, 0) and
    f_theta_tl(th, 0, 1); these are the same numbers bit for bit (1 x = x, x + 0 = x)."""
    den = P.m * P.ell**2 * np.cos(th + P.gamma) ** 2
    per_sum = (P.l_g - P.ell * np.sin(th) * np.sin(th + P.gamma)) / den
    per_diff = P.r / den
    return (f_theta - per_sum * f_sum) / per_diff


def tl_inversion(alpha_jet, theta_jet, P):
    """TL-single (eqs. 8-10) with lam_h0: dict alpha (3,), theta (3,), f_alpha, f_theta, u."""
    a, th = alpha_jet[:3], theta_jet[:3]
    f_alpha = a[2] - h_alpha(th[0], th[1], a[1], P.lam_h0, P)
    f_theta = th[2] - h_theta(th[0], th[1], a[1], P.lam_h0, P)
    return dict(alpha=a, theta=th, f_alpha=f_alpha, f_theta=f_theta,
                u=rotor_forces(th[0], f_alpha, f_theta, P))


def tl_theta_only_inversion(theta_jet, f_sum, alpha_dot, P):
    th = theta_jet[:3]
    f_theta = th[2] - h_theta(th[0], th[1], alpha_dot, P.lam_h0, P)
    f_diff = f_diff_for_f_theta(th[0], f_sum, f_theta, P)
    zero = np.zeros_like(f_theta)
    return dict(alpha=_st(zero, alpha_dot, zero), theta=th, f_alpha=zero, f_theta=f_theta,
                u=_st((f_sum + f_diff) / 2, (f_sum - f_diff) / 2))


# --- The Takeoff controller (quadhybrid/control.py) -------------------------------------------

def contact_coordinates(x_com, P):
    x, xd, th, thd = x_com[0], x_com[1], x_com[4], x_com[5]
    return x + P.ell * np.cos(th + P.gamma), xd - P.ell * np.sin(th + P.gamma) * thd


def _sat(s):
    return np.clip(s, -1.0, 1.0)


def tl_theta_law(x_com, ref, f_sum, D, P):
    th, thd = x_com[4], x_com[5]
    f_theta = ref["f_theta"] - D.kp_theta * ((th - ref["theta"][0])
                                            + D.kd_theta * (thd - ref["theta"][1]))
    f_diff = f_diff_for_f_theta(th, f_sum, f_theta, P)
    return _st((f_sum + f_diff) / 2, (f_sum - f_diff) / 2)


def tl_alpha_theta_law(x_com, ref, D, P):
    a, ad = contact_coordinates(x_com, P)
    th, thd = x_com[4], x_com[5]
    f_alpha = ref["f_alpha"] - D.kp_alpha * ((a - ref["alpha"][0])
                                            + D.kd_alpha * (ad - ref["alpha"][1]))
    f_theta = ref["f_theta"] - D.kp_theta * ((th - ref["theta"][0])
                                            + D.kd_theta * (thd - ref["theta"][1]))
    return rotor_forces(th, f_alpha, f_theta, P)


def ff_law(x_com, ref_xi, ref_u, D, P):
    x, xd, z, zd, th, thd = x_com
    xs, xds, zs, zds, ths, thds = ref_xi
    u_star = (ref_u[0] + ref_u[1]) * np.cos(ths)
    v_star = ref_u[0] - ref_u[1]
    u_tilde = -D.k1 * (z - zs) - D.k2 * (zd - zds)
    xi2 = (xd - xds) + D.lam1 * _sat(D.K1 / D.lam1 * (x - xs))
    theta_out = D.lam2 * _sat(D.K2 / D.lam2 * xi2)
    v_tilde = -D.KP * (D.KD * (thd - thds) + np.tan(th) - np.tan(ths) + theta_out)
    u_cmd, v_cmd = u_star + u_tilde, v_star + v_tilde
    f_sum = u_cmd / np.cos(th)
    return _st((f_sum + v_cmd) / 2, (f_sum - v_cmd) / 2)


def _ff_anchored(anchor, t, P):
    t0, x0, xd0, z0, zd0, ax, az, jx, tj = anchor
    tau = t - t0
    e = np.exp(-tau / tj)
    fade = _st(tj * (0.5 * tau**2 - tj * tau + tj**2 * (1 - e)), tj * (tau - tj * (1 - e)),
               tj * (1 - e), e, -e / tj)
    x_jet = polynomial_jet((x0, xd0, 0.5 * ax), tau) + jx * fade
    return ff_inversion(x_jet, polynomial_jet((z0, zd0, 0.5 * az), tau), P)


def _ff_anchor(t, x_com, az, t_fade, P):
    x, xd, z, zd, th, thd = x_com
    Dn = P.m * P.g + P.m * az + P.lam_z0 * zd
    N = np.tan(th) * Dn
    ax = (N - P.lam_x0 * xd) / P.m
    Dd = P.lam_z0 * az
    Nd = (thd * (N**2 + Dn**2) + N * Dd) / Dn
    jx = (Nd - P.lam_x0 * ax) / P.m
    one = np.ones_like(t)
    return _st(t, x, xd, z, zd, ax, az * one, jx, t_fade * one)


def _com_of_tl_ref(ref, P):
    a, ad = ref["alpha"][0], ref["alpha"][1]
    th, thd = ref["theta"][0], ref["theta"][1]
    c, s = np.cos(th + P.gamma), np.sin(th + P.gamma)
    return _st(a - P.ell * c, ad + P.ell * s * thd, P.beta + P.ell * s, P.ell * c * thd, th, thd)


def _theta_jet(t, D):
    return D.theta_bar * ramp_jet(t, D.t_tilt, 0)


def _alpha_jet(anchor, t, D, P):
    t0, a0, ad0, acc0 = anchor
    tau = t - t0
    acc1 = (P.m * P.g + D.fz_target) * np.tan(D.theta_bar) / P.m
    return (polynomial_jet((a0, ad0, 0.5 * acc0), tau)
            + (acc1 - acc0) * ramp_jet(tau, D.t_ramp, 2))


def _references(t, cs, x_com, D, P, need=(True, True, True)):
    """(theta-only ref, (alpha, theta) ref, FF ref (xi*, u*)); the ones not in `need` are None."""
    r0 = r1 = r2 = None
    th = _theta_jet(t, D) if (need[0] or need[1]) else None
    if need[0]:
        _, ad = contact_coordinates(x_com, P)
        r0 = tl_theta_only_inversion(th, D.f_sum_tilt + np.zeros_like(ad), ad, P)
    if need[1]:
        r1 = tl_inversion(_alpha_jet(cs["alpha_anchor"], t, D, P), th, P)
    if need[2]:
        r2 = _ff_anchored(cs["ff_anchor"], t, P)
    return r0, r1, r2


def _phases(cs):
    ph = cs["phase"]
    return tuple(bool(np.any(ph == q)) for q in (THETA_ONLY, ALPHA_THETA, FREE_FLIGHT))


def ctrl_init(x_com0, D, P):
    z = np.zeros_like(x_com0[0])
    i0 = np.zeros(z.shape, np.int32)
    return dict(phase=i0, alpha_anchor=_st(z, z, z, z),
                ff_anchor=_ff_anchor(z, x_com0, D.az_ff, D.t_fade, P),
                switches=i0.copy(), chatter=i0.copy(), raw=np.zeros(z.shape, bool),
                t_latch=z + np.inf)


def ctrl_update(t, x_com, f_z, cs, D, P):
    """Takeoff.update: the Sec. VI supervisor (latch on F^_Z >= -sigma2), theta hysteresis."""
    th = x_com[4]
    ph = cs["phase"]
    raw = f_z >= -D.sigma2
    latch = (ph != FREE_FLIGHT) & raw
    to_at = (ph == THETA_ONLY) & (th >= D.theta_on) & ~latch
    to_th = (ph == ALPHA_THETA) & (th <= D.theta_off) & ~latch
    phase = np.where(latch, FREE_FLIGHT, np.where(
        to_at, ALPHA_THETA, np.where(to_th, THETA_ONLY, ph))).astype(np.int32)
    alpha_anchor = cs["alpha_anchor"]
    if np.any(to_at):
        a, ad = contact_coordinates(x_com, P)
        # Takeoff._anchors / maneuvers.tl_alpha_acc: the alpha acceleration that continues
        # the theta-only reference's u* (eq. 4 with lam_h0)
        th_ref = _theta_jet(t, D)
        u_ref = tl_theta_only_inversion(th_ref, D.f_sum_tilt + np.zeros_like(ad), ad, P)["u"]
        acc0 = (virtual_forces(th_ref[0], u_ref, P)[0]
                + h_alpha(th_ref[0], th_ref[1], ad, P.lam_h0, P))
        alpha_anchor = np.where(to_at, _st(t, a, ad, acc0), alpha_anchor)
    ff_anchor = cs["ff_anchor"]
    if np.any(latch):
        ff_anchor = np.where(latch, _ff_anchor(t, x_com, D.az_ff, D.t_fade, P), ff_anchor)
    latched = ph == FREE_FLIGHT
    return dict(phase=phase, alpha_anchor=alpha_anchor, ff_anchor=ff_anchor,
                switches=cs["switches"] + (phase != ph).astype(np.int32),
                chatter=cs["chatter"] + (latched & (raw != cs["raw"])).astype(np.int32),
                raw=raw, t_latch=np.where(latch, t, cs["t_latch"]))


def ctrl_output(t, x_com, cs, D, P):
    """Takeoff.output clipped to [F_min, F_max] (the engine's _clip); only the laws of the
    phases present in the batch are evaluated."""
    need = _phases(cs)
    r0, r1, r2 = _references(t, cs, x_com, D, P, need)
    ph = cs["phase"]
    u = None
    for q, ok in zip((THETA_ONLY, ALPHA_THETA, FREE_FLIGHT), need):
        if not ok:
            continue
        if q == THETA_ONLY:
            uq = tl_theta_law(x_com, r0, D.f_sum_tilt, D, P)
        elif q == ALPHA_THETA:
            uq = tl_alpha_theta_law(x_com, r1, D, P)
        else:
            uq = ff_law(x_com, r2[0], r2[1], D, P)
        u = uq if u is None else np.where(ph == q, uq, u)
    return np.clip(u, P.f_min, P.f_max)


def ctrl_reference(t, cs, x_com, D, P):
    """Takeoff.reference: (x_com*, tracked) of the active phase (theta-only: x not tracked)."""
    need = _phases(cs)
    r0, r1, r2 = _references(t, cs, x_com, D, P, need)
    ph = cs["phase"]
    xi = np.zeros_like(x_com)
    if need[0]:
        c0 = _com_of_tl_ref(r0, P)
        c0[0], c0[1] = x_com[0], x_com[1]
        xi = np.where(ph == THETA_ONLY, c0, xi)
    if need[1]:
        xi = np.where(ph == ALPHA_THETA, _com_of_tl_ref(r1, P), xi)
    if need[2]:
        xi = np.where(ph == FREE_FLIGHT, r2[0], xi)
    tracked_x = ph != THETA_ONLY
    return xi, tracked_x


def tube_error(t, cs, mode, xi, D, P):
    """|x_com - x_ref| on x, z, theta (3,) + batch, 0 where untracked (sweep.Metrics)."""
    x_com = to_com(mode, xi, P)
    ref, tracked_x = ctrl_reference(t, cs, x_com, D, P)
    e = x_com[[0, 2, 4]] - ref[[0, 2, 4]]
    e[0] = np.where(tracked_x, e[0], 0.0)
    return np.abs(e)


# --- The shared discrete logic: sample, jumps ------------------------------------------------

def _sel(pred, a, b):
    return {k: np.where(pred, a[k], b[k]) for k in a}


def _take(S, idx):
    """The sub-state of the runs idx (last axis of every array; the dict cs recursively)."""
    return {k: (_take(v, idx) if isinstance(v, dict) else v[..., idx]) for k, v in S.items()}


def _put(S, idx, sub):
    for k, v in sub.items():
        if isinstance(v, dict):
            _put(S[k], idx, v)
        else:
            S[k][..., idx] = v


def _u_cont(t, mode, xi, cs, D, P):
    """The continuous law's input at (t, xi) with the discrete state cs frozen."""
    return ctrl_output(t, to_com(mode, xi, P), cs, D, P)


def _sample(S, t, D, P):
    """Controller update then output at a sample instant (F^_Z with u_prev = S['u'])."""
    x_com = to_com(S["mode"], S["xi"], P)
    f_z = force_z(x_com[4], S["u"], P) + S["noise"]
    cs = ctrl_update(t, x_com, f_z, S["cs"], D, P)
    return ctrl_output(t, x_com, cs, D, P), cs


def _apply(S, t, target, status, active, D, P, tr):
    """integrate._apply: take the jump (reset, record, re-sample) or set the status."""
    move = active & (target != S["mode"]) & (status == FINISHED)
    stop = active & (status != FINISHED)
    if np.any(move):
        xi_out = np.where(move, reset(S["mode"], target, S["xi"], S["u"], P), S["xi"])
        mode = np.where(move, target, S["mode"])
        tb = np.broadcast_to(t, move.shape)
        for i in np.nonzero(move)[0]:
            tr[S["ridx"][i]].append((float(tb[i]), int(S["mode"][i]), int(target[i])))
        S["xi"], S["mode"] = xi_out, mode
        u, cs = _sample(S, t, D, P)
        S["u"] = np.where(move, u, S["u"])
        S["cs"] = _sel(move, cs, S["cs"])
    if np.any(stop):
        S["status"] = np.where(stop, status, S["status"])
        S["t_stop"] = np.where(stop, t, S["t_stop"])
    return bool(np.any(move | stop))


def _settle(S, t, D, P, tr):
    """integrate._settle: the jumps that hold at instant t, up to MAX_JUMPS."""
    for _ in range(MAX_JUMPS):
        target, status = _instant(S["mode"], S["xi"], S["u"], P)
        if not _apply(S, t, target, status, S["status"] == FINISHED, D, P, tr):
            break
    target, status = _instant(S["mode"], S["xi"], S["u"], P)
    pending = (S["status"] == FINISHED) & ((target != S["mode"]) | (status != 0))
    S["status"] = np.where(pending, JUMP_CAP, S["status"])
    S["t_stop"] = np.where(pending, t, S["t_stop"])


def _needs_settle(S, P):
    target, status = _instant(S["mode"], S["xi"], S["u"], P)
    return (S["status"] == FINISHED) & ((target != S["mode"]) | (status != 0))


def _init_state(inp, dtype, P, D, B):
    z = np.zeros(B, dtype)
    xi0 = _st(z, z, contact_height(z, P), z, z, z)
    mode = np.full(B, LL, np.int32)
    xi = _project(mode, xi0, P)
    cs = ctrl_init(to_com(mode, xi, P), D, P)
    u = _u_cont(z, mode, xi, cs, D, P)  # the engine's initial output (u_prev = 0, unused)
    return dict(mode=mode, xi=xi, u=u, cs=cs, status=np.zeros(B, np.int32),
                t_stop=np.zeros(B, dtype), ridx=np.arange(B), noise=np.zeros(B, dtype))


def _result(err_max, tr, status):
    seq = [tuple((a, b) for _, a, b in r[:MAX_TRANSITIONS]) for r in tr]
    times = [[t for t, _, _ in r[:MAX_TRANSITIONS]] for r in tr]
    return {"err_max": err_max, "seq": seq, "t": times, "status": status}


# --- (a) vectorized numpy, fixed-step RK4 ---------------------------------------------------

def _rk4(mode, t, xi, h, cs, D, P, compact=False):
    """One classical RK4 step of length h (scalar or per run) with the controller evaluated
    at every stage; compact=True is the engine's event-path arithmetic (stage loop)."""
    def f(tt, x):
        return flow(mode, x, _u_cont(tt, mode, x, cs, D, P), P)

    if compact:
        acc = np.zeros_like(xi)
        k = np.zeros_like(xi)
        for c, b in ((0.0, 1 / 6), (0.5, 2 / 6), (0.5, 2 / 6), (1.0, 1 / 6)):
            k = f(t + c * h, xi + (c * h) * k)
            acc = acc + np.asarray(b, xi.dtype) * k
        return _project(mode, xi + h * acc, P)
    k1 = f(t, xi)
    k2 = f(t + h / 2, xi + (h / 2) * k1)
    k3 = f(t + h / 2, xi + (h / 2) * k2)
    k4 = f(t + h, xi + h * k3)
    return _project(mode, xi + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4), P)


def _localize(S, t, xi, h, fb, D, P, loc="engine", brackets=None):
    """Earliest tau in [0, h] where a surface of each run's mode crosses 0, the surface index
    and the state there, on g(tau) = max surfaces(RK4(xi, tau)) (the RK4 dense output from the
    step start), by Illinois regula falsi (bracketing secant with the Illinois halving).

    loc="engine": the engine's scheme: 12 Illinois iterations, each a bisection where the one
    before did not halve the bracket (the engine's safeguard), then one Newton step from the
    bracket's right end b on the first surface that holds at b, its slope the difference
    quotient over the final bracket's last eighth, [b - width / 8, b] (the engine's value;
    until session 29 the engine took a jvp, the port a 5-point central difference), kept if
    it lands within one bracket width of the bracket. loc="converged": the same safeguarded Illinois
    iterated until the bracket is below LOC_ULPS ulp (at most LOC_ITERS iterations; the
    safeguard keeps it from stalling on a flat root); tau = its right end (g >= 0 there).
    A surface already >= 0 at tau = 0 gives tau = 0 (the engine's start test). The index is the
    first surface that holds at the bracket's right end (_surfaces' priority order).
    brackets: a list to which the final bracket (t + a, t + b) of each call is appended.
    """
    mode, cs = S["mode"], S["cs"]

    def g_vec(tau):
        x = _rk4(mode, t, xi, tau, cs, D, P, compact=True)
        return _surfaces(mode, x, _u_cont(t + tau, mode, x, cs, D, P), P), x

    fa = np.max(_surfaces(mode, xi, _u_cont(t, mode, xi, cs, D, P), P), axis=0)
    start_active = fa >= 0
    a, b = np.zeros_like(h), h.copy()
    side = np.zeros(h.shape, np.int32)
    w_prev = 4 * h  # the bracket's width before the last iteration (the engine's safeguard)
    tol = LOC_ULPS * P.eps * np.maximum(h, np.abs(t))
    iters = ENGINE_EVENT_ITERS if loc == "engine" else LOC_ITERS
    for _ in range(iters):
        if loc != "engine" and np.all((b - a <= tol) | start_active):
            break
        denom = fb - fa
        c_rf = np.where(denom > 0, (a * fb - b * fa) / np.where(denom > 0, denom, 1),
                        0.5 * (a + b))
        # the engine's safeguard: bisect when the last iteration did not halve the bracket
        inside = (c_rf > a) & (c_rf < b) & (b - a <= 0.5 * w_prev)
        cc = np.where(inside, c_rf, 0.5 * (a + b))
        fc = np.max(g_vec(cc)[0], axis=0)
        w_prev = b - a
        right = fc >= 0
        fa, fb = (np.where(right, np.where(side == 1, fa / 2, fa), fc),
                  np.where(right, fc, np.where(side == -1, fb / 2, fb)))
        a, b = np.where(right, a, cc), np.where(right, cc, b)
        side = np.where(right, 1, -1).astype(np.int32)
    zero = np.zeros_like(b)
    a, b = np.where(start_active, zero, a), np.where(start_active, zero, b)
    if brackets is not None:
        brackets.append((t + a, t + b))
    gb, x = g_vec(b)
    hit = gb >= 0
    idx = np.argmax(hit, axis=0)
    if loc != "engine":
        return b, idx, x
    cols = np.arange(b.shape[0])
    # the slope: the engine's difference quotient over [b - width / 8, b]
    width = b - a
    b_m = b - width / ENGINE_DIFF_FRACTION
    d = b - b_m
    gm = g_vec(b_m)[0][idx, cols]
    gi = gb[idx, cols]
    gdot = (gi - gm) / np.where(d > 0, d, 1)
    good = np.isfinite(gdot) & (np.abs(gdot) > 0) & (d > 0)
    tau_n = b - gi / np.where(good, gdot, 1)
    use = good & (tau_n >= a - width) & (tau_n <= b + width) & ~start_active
    tau = np.clip(np.where(use, tau_n, b), zero, h)
    if np.any(tau != b):
        x = np.where(tau != b, _rk4(mode, t, xi, tau, cs, D, P, compact=True), x)
    return tau, idx, x


def _event_step(S, t, dt, D, P, tr, loc, brackets=None):
    """integrate._event_step for the runs of S (all had a surface >= 0 at the step end)."""
    n = S["mode"].shape[0]
    dtype = S["xi"].dtype
    t_s = np.full(n, t, dtype)
    xi_s = S["xi"].copy()
    h = np.full(n, dt, dtype)
    done = S["status"] != FINISHED
    xi_end = xi_s.copy()
    for _ in range(MAX_EVENTS):
        active = ~done & (S["status"] == FINISHED)
        if not np.any(active):
            break
        cand = _rk4(S["mode"], t_s, xi_s, h, S["cs"], D, P, compact=True)
        s = _surfaces(S["mode"], cand, _u_cont(t_s + h, S["mode"], cand, S["cs"], D, P), P)
        hit = active & np.any(s >= 0, axis=0)
        finish = active & ~hit
        xi_end = np.where(finish, cand, xi_end)
        done = done | finish
        if not np.any(hit):
            continue
        j = np.nonzero(hit)[0]
        H, Pj = _take(S, j), P.sub(j)
        tau, idx, xe = _localize(H, t_s[j], xi_s[:, j], h[j], np.max(s[:, j], axis=0),
                                 D, Pj, loc, brackets)
        te = t_s[j] + tau
        target, status = _event_target(H["mode"], idx, xe, Pj)
        H["xi"] = xe
        _apply(H, te, target, status, H["status"] == FINISHED, D, Pj, tr)
        _settle(H, te, D, Pj, tr)
        _put(S, j, H)
        stopped = H["status"] != FINISHED
        xi_end[:, j[stopped]] = H["xi"][:, stopped]
        done[j[stopped]] = True
        t_s[j], xi_s[:, j], h[j] = te, H["xi"], h[j] - tau
    cap = ~done & (S["status"] == FINISHED)
    S["status"] = np.where(cap, EVENT_CAP, S["status"])
    S["t_stop"] = np.where(cap, t + dt, S["t_stop"])
    S["xi"] = np.where(cap, xi_s, xi_end)


def run_numpy(inp, dt, n_steps, dtype=np.float64, loc="engine", guard_eps=None,
              brackets=None):
    """The closed loop in vectorized numpy (runs on the last axis), fixed-step RK4 of step dt
    with event localisation on the RK4 dense output. Returns err_max (B, 3), seq, t, status.
    guard_eps: as run_scipy's (the guards' rounding tolerances of another precision's model,
    e.g. float32's in a float64 reference of float32 runs; the event localisation keeps
    dtype's own). brackets: a list that collects each event search's final bracket
    (`_localize`)."""
    dtype = np.dtype(dtype)
    B = np.asarray(inp["lam_x"]).shape[0]
    P = Params(inp["lam_x"], inp["lam_z"], inp["lam_h"], inp["beta"], dtype)
    if guard_eps is not None:
        P.guard_eps = dtype.type(guard_eps)
    D = Design(dtype)
    noise = np.ascontiguousarray(np.asarray(inp["noise"], dtype)[:, :n_steps].T)  # (n, B)
    dt = dtype.type(dt)
    tr = [[] for _ in range(B)]
    err_max = np.zeros((3, B), dtype)
    with np.errstate(all="ignore"):
        S = _init_state(inp, dtype, P, D, B)
        for k in range(n_steps):
            t = dtype.type(k) * dt
            S["noise"] = noise[k]
            live = S["status"] == FINISHED
            # 1. sample
            u, cs = _sample(S, t, D, P)
            if np.all(live):
                S["u"], S["cs"] = u, cs
            else:
                S["u"] = np.where(live, u, S["u"])
                S["cs"] = _sel(live, cs, S["cs"])
            # 2. settle this instant's jumps (runs that need it only)
            need = _needs_settle(S, P)
            if np.any(need):
                j = np.nonzero(need)[0]
                H = _take(S, j)
                _settle(H, t, D, P.sub(j), tr)
                _put(S, j, H)
            # 3. tube error at the step start, after the jumps
            check = S["status"] == FINISHED
            e = tube_error(t, S["cs"], S["mode"], S["xi"], D, P)
            err_max = np.where(check, np.maximum(err_max, e), err_max)
            # 4. flow, guard check at the step end, events
            xi0 = S["xi"]
            cand = _rk4(S["mode"], t, xi0, dt, S["cs"], D, P)
            s = _surfaces(S["mode"], cand, _u_cont(t + dt, S["mode"], cand, S["cs"], D, P), P)
            event = np.any(s >= 0, axis=0) & (S["status"] == FINISHED)
            if np.any(event):
                j = np.nonzero(event)[0]
                H = _take(S, j)
                _event_step(H, t, dt, D, P.sub(j), tr, loc, brackets)
                _put(S, j, H)
                xi_new = np.where(event, S["xi"], cand)
            else:
                xi_new = cand
            xi_new = np.where(live, xi_new, xi0)
            finite = np.all(np.isfinite(xi_new), axis=0)
            bad = ~finite & (S["status"] == FINISHED)
            S["xi"] = np.where(finite, xi_new, xi0)
            if np.any(bad):
                S["status"] = np.where(bad, NONFINITE, S["status"])
                S["t_stop"] = np.where(bad, t + dt, S["t_stop"])
    return _result(err_max.T.copy(), tr, S["status"])


# --- (b) scipy solve_ivp, one run at a time ------------------------------------------------------

_SURFACES_OF = {LL: (0, 1, 2), TL: (0, 1, 2), FF: (0,)}  # the live entries of _surfaces per mode


def run_scipy(inp, dt, n_steps, rtol=1e-10, atol=1e-12, runs=None, guard_eps=None):
    """The closed loop run by run with scipy.integrate.solve_ivp (RK45): one call per sample
    interval [k dt, (k+1) dt), the mode's guard surfaces as terminal events (direction +1), a
    restart after each reset. `runs`: the indices of inp to run (default all). Returns err_max
    (len(runs), 3), seq, t, status, like run_numpy.

    guard_eps: the machine epsilon the guards' rounding tolerances scale with (a torque
    within 64 eps m g ℓ is zero, `_torque_tol`), float64's by default. The engine's are its
    precision's, so a reference for a float32 run passes float32's: the take-off's F_τ − tol
    rises like t³ from t = 0, and the lift-off of the first foot moves from 1.5e-5 s
    (float64's tolerance) to 11.5 ms (float32's)."""
    from scipy.integrate import solve_ivp

    dtype = np.dtype(np.float64)
    lam = {k: np.asarray(inp[k], dtype) for k in Params.PER_RUN}
    noise_all = np.asarray(inp["noise"], dtype)
    runs = range(lam["lam_x"].shape[0]) if runs is None else list(runs)
    D = Design(dtype)
    err_all, tr_all, status_all, nfev = [], [], [], 0
    # wall time inside solve_ivp, and inside its callbacks (rhs, event surfaces: this port's
    # numpy code at one run), so that scipy's own share of the loop can be quoted apart
    clock = {"solve_ivp": 0.0, "callbacks": 0.0}

    def timed_cb(f):
        def wrapped(*a):
            t0 = time.perf_counter()
            try:
                return f(*a)
            finally:
                clock["callbacks"] += time.perf_counter() - t0
        return wrapped
    with np.errstate(all="ignore"):
        for i in runs:
            P = Params(*(lam[k][i:i + 1] for k in Params.PER_RUN), dtype)
            if guard_eps is not None:
                P.guard_eps = dtype.type(guard_eps)
            S = _init_state(None, dtype, P, D, 1)
            tr = [[]]
            err_max = np.zeros((3, 1), dtype)
            for k in range(n_steps):
                t = dtype.type(k) * dt
                S["noise"] = noise_all[i, k:k + 1]
                if S["status"][0] != FINISHED:
                    break
                S["u"], S["cs"] = _sample(S, t, D, P)
                if _needs_settle(S, P)[0]:
                    _settle(S, t, D, P, tr)
                if S["status"][0] == FINISHED:
                    err_max = np.maximum(err_max, tube_error(t, S["cs"], S["mode"], S["xi"], D, P))
                t_s, t_end = t, dtype.type(k + 1) * dt
                for n_ev in range(MAX_EVENTS + 1):
                    if S["status"][0] != FINISHED or not t_end > t_s:
                        break
                    if n_ev == MAX_EVENTS:
                        S["status"][:] = EVENT_CAP
                        S["t_stop"][:] = t_end
                        break
                    mode, cs = S["mode"].copy(), S["cs"]

                    @timed_cb
                    def rhs(tt, y, mode=mode, cs=cs, P=P):
                        x = y.reshape(6, 1)
                        return flow(mode, x, _u_cont(tt, mode, x, cs, D, P), P)[:, 0]

                    def surface(j, mode=mode, cs=cs, P=P):
                        @timed_cb
                        def g(tt, y):
                            x = y.reshape(6, 1)
                            return float(_surfaces(mode, x, _u_cont(tt, mode, x, cs, D, P),
                                                   P)[j, 0])
                        g.terminal, g.direction = True, 1
                        return g

                    js = _SURFACES_OF[int(mode[0])]
                    t0 = time.perf_counter()
                    sol = solve_ivp(rhs, (t_s, t_end), S["xi"][:, 0], method="RK45", rtol=rtol,
                                    atol=atol, events=[surface(j) for j in js],
                                    first_step=t_end - t_s)
                    clock["solve_ivp"] += time.perf_counter() - t0
                    nfev += sol.nfev
                    if sol.status != 1:
                        S["xi"] = _project(mode, sol.y[:, -1:], P)
                        break
                    te, n = min((float(tev[0]), n) for n, tev in enumerate(sol.t_events)
                                if len(tev))
                    xe = _project(mode, sol.y_events[n][0].reshape(6, 1), P)
                    target, status = _event_target(mode, np.asarray([js[n]]), xe, P)
                    S["xi"] = xe
                    te_a = np.asarray([te], dtype)
                    _apply(S, te_a, target, status, S["status"] == FINISHED, D, P, tr)
                    _settle(S, te_a, D, P, tr)
                    t_s = dtype.type(te)
                if not np.all(np.isfinite(S["xi"])):
                    S["status"][:] = NONFINITE
            err_all.append(err_max[:, 0])
            tr_all.append(tr[0])
            status_all.append(int(S["status"][0]))
    out = _result(np.asarray(err_all).reshape(-1, 3), tr_all, np.asarray(status_all))
    out["nfev"] = nfev
    out["solve_ivp_s"], out["callbacks_s"] = clock["solve_ivp"], clock["callbacks"]
    return out


# --- Agreement with the engine, timings ----------------------------------------------------------

def _emit(obj):
    print(json.dumps(obj), flush=True)


def compare(ref, peer, idx=None, tol=None):
    """Agreement of a peer's metrics with the engine's (`_common.engine_metrics`) on the runs
    idx of ref (default: the first len(peer['seq'])). tol: also count the runs that differ
    (`runs_beyond_tol`: a tube error apart by more than tol in some component, NaN on one side
    only included, or another mode sequence or status), and give the quantiles of the per-run
    difference (`derr_run_quantiles`, the largest component's, 50th and 99th percentile)."""
    n = len(peer["seq"])
    idx = list(range(n)) if idx is None else list(idx)
    same = [peer["seq"][j] == ref["seq"][i] for j, i in enumerate(idx)]
    dts, dts_kind = [], {}
    for j, i in enumerate(idx):
        if same[j]:
            for (a, b), tp, te in zip(peer["seq"][j], peer["t"][j], ref["t"][i]):
                d = abs(tp - te)
                dts.append(d)
                key = f"{MODE_NAMES[a]}>{MODE_NAMES[b]}"
                dts_kind[key] = max(dts_kind.get(key, 0.0), d)
    a, b = np.asarray(peer["err_max"]), np.asarray(ref["err_max"])[idx]
    derr = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b))  # NaN on both sides: equal
    same_status = np.asarray(peer["status"]) == np.asarray(ref["status"])[idx]
    extra = {}
    if tol is not None:
        run_d = derr.max(axis=1)
        differ = ~(run_d <= tol) | ~np.asarray(same, bool) | ~same_status
        extra = {"runs_beyond_tol": int(np.sum(differ)),
                 "derr_run_quantiles": {str(q): float(np.quantile(run_d, q / 100))
                                        for q in (50, 99)}}
    return {"runs": n, "same_sequence": sum(same) / n, **extra,
            "max_dt_transition": max(dts) if dts else None,
            "max_dt_by_kind": dts_kind,
            "max_derr": dict(zip(("x", "z", "theta"), derr.max(axis=0).tolist())),
            "same_status": bool(np.all(same_status))}


def largest(values) -> float:
    """The largest of `values`, NaN if any is NaN (Python's max skips a NaN that is not
    first: max([1e-9, nan, 2e-9]) is 2e-9)."""
    return float(np.max(np.asarray(list(values), float)))


def agrees(a: dict, tol: float) -> bool:
    """Whether a `compare` result is agreement: every run's mode sequence and status the
    engine's, and every tube error within tol of it (a NaN on one side only is a
    difference, never within tol)."""
    return bool(a["same_sequence"] == 1.0 and a["same_status"]
                and largest(a["max_derr"].values()) <= tol)


def check(B=64, precision="float64", B_scipy=8, rtol=1e-10, atol=1e-12):
    """Run the engine, run_numpy (both localisations) and run_scipy (first B_scipy runs) on the
    same inputs and print their agreement (JSON lines). Returns the dict of results."""
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    import _common as c
    import jax.numpy as jnp

    cfg = c.takeoff_config(B, precision)
    inp = c.run_inputs(cfg, range(B))
    fn, sim, t_compile = c.engine(cfg)
    dtype = np.float64 if precision == "float64" else np.float32
    out = fn(jnp.arange(B, dtype=jnp.int32), jnp.zeros((B, 0), dtype))
    ref = c.engine_metrics(out)
    seqs = {s for s in ref["seq"]}
    res = {"engine": {"runs": B, "precision": precision, "compile_s": round(t_compile, 1),
                      "sequences": sorted(map(str, seqs)),
                      "t_LL_TL": sorted({t[0] for t in ref["t"]})[:3]}}
    _emit({"check": "engine", **res["engine"]})
    for loc in ("engine", "converged"):
        t0 = time.perf_counter()
        peer = run_numpy(inp, sim.dt, sim.n_steps, dtype, loc=loc)
        r = compare(ref, peer)
        r["wall_s"] = round(time.perf_counter() - t0, 2)
        r["t_LL_TL"] = sorted({t[0] for t in peer["t"]})[:3]
        res[f"numpy_{loc}"] = r
        _emit({"check": f"numpy loc={loc}", "precision": precision, **r})
    if B_scipy:
        t0 = time.perf_counter()
        peer = run_scipy(inp, sim.dt, sim.n_steps, rtol=rtol, atol=atol, runs=range(B_scipy))
        r = compare(ref, peer)
        r["wall_s"] = round(time.perf_counter() - t0, 2)
        r["rtol"], r["atol"] = rtol, atol
        r["t_LL_TL"] = sorted({t[0] for t in peer["t"]})[:3]
        res["scipy"] = r
        _emit({"check": "scipy RK45", "precision": "float64", **r})
    return res


def bench(batches=(1024, 4096), scipy_runs=4, precision="float64", t_final=2.0, dt=1e-3,
          rtol=1e-10, atol=1e-12):
    """Timings of run_numpy (runs/s, run-steps/s per batch size) and run_scipy (runs/s), one
    call each, on the take-off sweep's inputs (JSON lines)."""
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    import _common as c

    dtype = np.float64 if precision == "float64" else np.float32
    out = []
    n_steps = int(round(t_final / dt))
    for B in batches:
        cfg = c.takeoff_config(B, precision, t_final=t_final, dt=dt)
        inp = c.run_inputs(cfg, range(B))
        t0 = time.perf_counter()
        run_numpy(inp, dt, n_steps, dtype)
        wall = time.perf_counter() - t0
        r = {"bench": "numpy", "precision": precision, "batch": B, "steps": n_steps,
             "run_s": round(wall, 2), "runs_per_s": round(B / wall, 1),
             "run_steps_per_s": round(B * n_steps / wall)}
        out.append(r)
        _emit(r)
    if scipy_runs:
        cfg = c.takeoff_config(scipy_runs, "float64", t_final=t_final, dt=dt)
        inp = c.run_inputs(cfg, range(scipy_runs))
        t0 = time.perf_counter()
        sp = run_scipy(inp, dt, n_steps, rtol=rtol, atol=atol)
        wall = time.perf_counter() - t0
        r = {"bench": "scipy", "precision": "float64", "batch": scipy_runs, "steps": n_steps,
             "rtol": rtol, "atol": atol, "run_s": round(wall, 2),
             "runs_per_s": round(scipy_runs / wall, 3),
             "run_steps_per_s": round(scipy_runs * n_steps / wall), "nfev": sp["nfev"]}
        out.append(r)
        _emit(r)
    return out


if __name__ == "__main__":
    cmd = sys.argv[1] if len(sys.argv) > 1 else "check"
    if cmd == "check":
        a = sys.argv[2:]
        check(int(a[0]) if a else 64, a[1] if len(a) > 1 else "float64",
              int(a[2]) if len(a) > 2 else 8)
    elif cmd == "bench":
        check_b = [int(x) for x in sys.argv[2:]] or [1024, 4096]
        bench(check_b)
    else:
        raise SystemExit(__doc__)
