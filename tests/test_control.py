"""Maneuvers, controllers and the supervisor: the paper's take-off (Sec. VII), exact inversion,
the noise-robust supervisor (Sec. VI), landing, the ε-robustness check and sampled data.

Compiles cost ~20 s each: the tests share a handful of (controller, sensor, config) programs.
"""

import functools
import math
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

import quadhybrid as qh
from quadhybrid import control as C
from quadhybrid import maneuvers as M
from quadhybrid import model
from quadhybrid.signals import NoisySensor

P = qh.paper_params()
NOMINAL = P.replace(lam_x=0.5, lam_z=0.5, lam_h=8.0)  # plant equal to the controller's model
DT, T_TO, T_LAND = 1e-3, 2.0, 3.0
XI_LANDED = jnp.asarray([0.0, 0.0, float(model.contact_height(0.0, P)), 0, 0, 0])
XI_HOVER = jnp.asarray([0.0, 0.0, 1.5, 0, 0, 0])
# The take-off's ε-tube: the project's specification (the sweeps' default [tube], README), not
# the paper's, which gives no numbers. Here it bounds the paper's own take-off (true λ's
# against the nominal ones) as a regression check: a change that leaves it fails.
TUBE = {"x": 0.15, "z": 0.05, "theta": 0.15}


#: The batch of the batched take-off tests below; `takeoff` runs its one run in such a batch.
B_TO = 64


def batch_keys(seed, n=B_TO):
    """Run i's key fold_in(key(seed), i), i < n: the keys simulate_batch gives by default
    (seed 0)."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))


def takeoff(params=P, sensor=NoisySensor(), ctrl=C.Takeoff(), **kw):
    """One take-off: run 0 of B_TO copies, with the key `qh.simulate` gives a single run
    (fold_in(key(0), 0)), so that it is the batched tests' compiled program (B_TO runs, one
    compile for all of them; a run does not depend on its batch-mates:
    test_a_run_does_not_depend_on_the_laws_or_modes_of_its_batch_mates)."""
    keys = batch_keys(0)
    tr = qh.simulate_batch(params, qh.LL, XI_LANDED, ctrl, T_TO, DT, sensor=sensor, keys=keys,
                           **kw)
    return jax.tree_util.tree_map(lambda a: a[0], tr)


def transitions(tr):
    n = int(tr.transitions.count)
    return [(int(a), int(b)) for a, b in zip(tr.transitions.q_from[:n], tr.transitions.q_to[:n])]


def phase_switches(tr):
    ph = np.asarray(tr.cstate.phase)
    t = np.asarray(tr.t)
    return [(float(t[i]), int(ph[i - 1]), int(ph[i])) for i in range(1, len(ph))
            if ph[i] != ph[i - 1]]


@pytest.fixture(scope="module")
def paper_takeoff():
    return takeoff()


def test_paper_takeoff_reproduces_sec_vii(paper_takeoff):
    tr = paper_takeoff
    assert int(tr.status) == qh.Status.FINISHED
    # LL -> TL at once (the tilt starts), TL -> FF once, nothing else.
    assert transitions(tr) == [(qh.LL, qh.TL), (qh.TL, qh.FF)]
    # The paper's times are read off its Fig. 2 ("around the 1.2 seconds mark", "around the
    # 0.8 seconds mark") and its maneuver's timing is not given beyond them: ±0.3 s (a
    # quarter of the 1.2 s maneuver) asks for the same sequence at the same scale, no more.
    t_ff = float(tr.transitions.t[1])
    assert abs(t_ff - 1.2) <= 0.3                        # Sec. VII: TL -> FF at ≈ 1.2 s
    sw = phase_switches(tr)
    assert [s[1:] for s in sw] == [(C.THETA_ONLY, C.ALPHA_THETA), (C.ALPHA_THETA, C.FREE_FLIGHT)]
    assert abs(sw[0][0] - 0.8) <= 0.3                    # θ-only -> (α, θ) switch at ≈ 0.8 s
    t = np.asarray(tr.t)
    x = np.asarray(tr.x_com[:, 0])
    k05 = int(0.5 / DT)
    # "x nearly constant until ≈ 0.5 s, then quadratic": moved < 1 cm by 0.5 s (the tube's x
    # is 15 cm: 1 cm is "nearly constant" at its scale), > 10 cm by 1.5 s (ten times that,
    # a clear departure), and accelerating from 0.5 s to 1.5 s (a quadratic fit's ẍ > 0).
    assert abs(x[k05] - x[0]) < 0.01 and x[int(1.5 / DT)] - x[0] > 0.1
    after = (t >= 0.5) & (t <= 1.5)
    assert 2 * np.polyfit(t[after], x[after], 2)[0] > 0
    # "F1 ≈ F2 in free flight": mean |F1 − F2| under 10 % of the mean rotor force (the paper
    # says "almost identical"; 10 % is far below the TL phase's |F1 − F2| ~ F1 + F2).
    ff = np.asarray(tr.mode) == qh.FF
    u = np.asarray(tr.u)[ff][100:]  # after the first 0.1 s of FF (the attitude transient)
    assert np.mean(np.abs(u[:, 0] - u[:, 1])) < 0.1 * np.mean(u)
    # "Once the free flight mode is attained the height follows a quadratic time evolution":
    # z rises, with z̈ > 0 at every step (finite differences of ż) and a quadratic fit's z̈
    # near the FF reference's a_z. The tube |z − z*| <= 0.05 m held over FF's τ ≈ 0.9 s
    # allows a mean z̈ error of about 2 · 0.05 / (τ²/2) ≈ 0.25 m/s²: 0.3.
    tf, z, zd = t[ff], np.asarray(tr.x_com[:, 2])[ff], np.asarray(tr.x_com[:, 3])[ff]
    assert z[-1] - z[0] > 0.1
    assert np.all(np.diff(zd) / np.diff(tf) > 0)
    zdd_fit = 2 * np.polyfit(tf, z, 2)[0]
    assert abs(zdd_fit - C.TakeoffDesign().az_ff) < 0.3


def test_the_flat_tilt_root_is_localised_closer_than_an_exact_newton_step(paper_takeoff):
    # The tilt's F_τ − tol rises like c (t − t0)³ from its root t0 (θ* starts with a C⁴ ramp):
    # a flat root, where 12 safeguarded Illinois iterations leave a wide bracket [a, b] and
    # the final Newton step from b decides the recorded time. On a triple root an exact
    # Newton step from b lands at t0 + (2/3) d, d = b − t0 (b − c d³ / (3 c d²)); the engine's
    # slope, the difference quotient over [b − w, b] with w = (b − a)/8, lands at
    # t0 + d (1 − 1/(3 − 3r + r²)), r = w/d: closer for every 0 < r < 3.
    # t0 is scipy's crossing (solve_ivp's terminal event on the same closed loop, rtol 1e-10:
    # the state does not move in LL, so the crossing is that of the input's F_τ(t), and both
    # differ by rounding only); [a, b] is the final bracket of the numpy port's copy of the
    # engine's search (benchmarks/peer_numpy.py, loc="engine", float64 like this run).
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
    import peer_numpy

    inp = {k: np.array([float(getattr(P.env, k))]) for k in ("lam_x", "lam_z", "lam_h", "beta")}
    inp["noise"] = np.zeros((1, 2))  # the paper's take-off: no sensor noise
    ref = peer_numpy.run_scipy(inp, DT, 2)
    assert tuple(ref["seq"][0][:1]) == ((qh.LL, qh.TL),), ref["seq"]
    t0 = float(ref["t"][0][0])
    brackets = []
    peer_numpy.run_numpy(inp, DT, 2, brackets=brackets)
    a, b = (float(v[0]) for v in brackets[0])
    assert a < t0 < b
    # The same run with 60 iterations (the safeguard halves the bracket at least every other
    # iteration: width <= 1 ms / 2^30 ≈ 1e-12 s) finds scipy's crossing: they evaluate F_τ(t)
    # by the same float64 operations (the scipy loop's callbacks are the port's code, which
    # copies the engine's arithmetic) and differ by rounding only (5e-16 s when this was
    # written). The bar, 1e-9 s, is a thousandth of the Newton bar below (~1e-6 s): t0 is
    # then exact enough to judge the engine's 12-iteration time against it.
    # The same operations means the library's cos, numpy's: at a triple root one ulp of F_τ
    # moves the root by about (ulp / c)^(1/3), and under float64's default, the polynomials
    # (quadhybrid.trig), the 60-iteration time was 1.5e-7 s off scipy's.
    with qh.trig.library(True):
        conv = takeoff(event_iters=60)
        twelve = takeoff()
    assert transitions(conv) == transitions(twelve) == transitions(paper_takeoff)
    assert abs(float(conv.transitions.t[0]) - t0) < 1e-9
    assert abs(float(twelve.transitions.t[0]) - t0) < (2 / 3) * (b - t0)


def test_paper_takeoff_stays_in_documented_tube(paper_takeoff):
    err, _, _ = C.tracking_errors(C.Takeoff(), paper_takeoff, P)
    err = np.abs(np.asarray(err))
    assert err[:, 0].max() <= TUBE["x"]
    assert err[:, 2].max() <= TUBE["z"]
    assert err[:, 4].max() <= TUBE["theta"]


def test_inversions_exact_on_nominal_plant():
    # Zero initial error, plant = nominal model: every phase's error is RK4 round-off. The
    # RK4 error of these smooth references is ~1e-12 at dt = 1e-3; 1e-9 leaves room.
    tr = takeoff(params=NOMINAL)
    err, _, u_ref = C.tracking_errors(C.Takeoff(), tr, NOMINAL)
    assert np.abs(np.asarray(err)).max() < 1e-9
    ff = np.asarray(tr.cstate.phase) == C.FREE_FLIGHT
    # In FF the input equals the inversion's u* (the feedback terms vanish). They are the
    # gains times the errors (eq. 17, σ linear near 0): per rotor |ΔF| <= ½ (K_P (K_D + 1 +
    # K2 (1 + K1)) + k1 + k2) max|e| = ½ (70 · 5 + 20) · 1e-9 ≈ 1.9e-7 N; twice that bounds the
    # sec²θ, 1/cos θ factors at the small θ of this flight.
    g = C.FFGains()
    gain = 0.5 * (g.KP * (g.KD + 1 + g.K2 * (1 + g.K1)) + g.k1 + g.k2)
    assert np.abs(np.asarray(tr.u - u_ref)[ff]).max() < 2 * gain * 1e-9
    sw = phase_switches(tr)
    assert [s[1:] for s in sw] == [(0, 1), (1, 2)]
    # The (α, θ) law takes over with its reference's u* continuing the θ-only one's (the
    # anchor's α̈*(t0), maneuvers.tl_alpha_acc): on this plant u = u*, so the step in u at
    # the switch is one sample's change of a smooth (C⁴) reference, like the steps before
    # it (1.5×: their change from one sample to the next is O(dt) relative; the anchor
    # that left out eq. (3)'s θ̈*, θ̇*² terms stepped by 75× them).
    i = int(np.searchsorted(np.asarray(tr.t), sw[0][0]))
    du = np.abs(np.diff(np.asarray(tr.u)[i - 3:i + 1], axis=0))  # the last is the switch's
    assert np.all(du[-1] <= 1.5 * du[:-1].max(axis=0))


def test_supervisor_bounded_noise_never_tl_in_ff_and_switches_once():
    # 64 noise draws with |n| <= σ1 = 0.9 < σ2 = 1.0 in one batched run.
    B = B_TO
    keys = batch_keys(7, B)
    sensor = NoisySensor(uniform=0.9)
    tr = qh.simulate_batch(P, qh.LL, XI_LANDED, C.Takeoff(), T_TO, DT, sensor=sensor, keys=keys)
    mode = np.asarray(tr.mode)
    phase = np.asarray(tr.cstate.phase)
    in_ff = mode == qh.FF
    assert in_ff.any(axis=1).all()                           # every run took off
    assert not np.any(in_ff & (phase != C.FREE_FLIGHT))      # TL law never in FF (Sec. VI)
    # The FF latch happens once and is never undone; the TL laws switch once before it.
    dphase = np.diff(phase, axis=1)
    assert np.all(dphase >= 0)
    assert np.all(np.asarray(tr.cstate.switches[:, -1]) == 2)
    assert np.all(np.asarray(tr.status) == qh.Status.FINISHED)
    # Different draws really differ (the noise is on): lift-off times spread.
    assert np.ptp(np.asarray(tr.transitions.t[:, 1])) > 0


def test_noise_is_reproducible_per_key():
    sensor = NoisySensor(uniform=0.5, gaussian=0.2, bias=0.1)
    n1 = sensor.noise(jax.random.key(3), jnp.float64)
    n2 = sensor.noise(jax.random.key(3), jnp.float64)
    n3 = sensor.noise(jax.random.key(4), jnp.float64)
    assert float(n1) == float(n2) != float(n3)
    # Bounded uniform: |n| <= σ1 over many draws; a bias shifts the mean.
    keys = jax.vmap(jax.random.key)(jnp.arange(4000))
    draws = np.asarray(jax.vmap(lambda k: NoisySensor(uniform=0.3).noise(k, jnp.float64))(keys))
    assert np.abs(draws).max() <= 0.3
    # ... and U(−0.3, 0.3) itself, not merely inside it (a one-sided or shrunken draw passes
    # the bound): Kolmogorov-Smirnov against the uniform, p > 1e-4 (a right draw fails one
    # run in 10⁴; U(0, 0.1), say, gives D ≈ 0.5, p ≈ 0); mean 0 within 4.5 standard errors
    # (0.3/√3/√4000 = 0.0027).
    from scipy import stats

    assert stats.kstest(draws, stats.uniform(-0.3, 0.6).cdf).pvalue > 1e-4
    assert abs(draws.mean()) < 4.5 * 0.3 / math.sqrt(3 * 4000)
    biased = np.asarray(jax.vmap(lambda k: NoisySensor(bias=0.25).noise(k, jnp.float64))(keys))
    np.testing.assert_array_equal(biased, 0.25)
    gauss = np.asarray(jax.vmap(lambda k: NoisySensor(gaussian=2.0).noise(k, jnp.float64))(keys))
    # Sample std of 4000 normals: relative standard error 1/sqrt(2·4000) ≈ 1.1 %; 5 % is 4.5 σ.
    assert abs(gauss.std() - 2.0) < 0.1


def _random_states(maneuver, dtype, B, seed, theta):
    """(rng, params, x_com (B, 6) around 1 m height with θ ~ N(theta[0], theta[1]), modes
    (B,), the maneuver's controller, its initial states (B,)) for checks of the controller's
    arithmetic on states off any trajectory."""
    rng = np.random.default_rng(seed)
    p = qh.paper_params(dtype)
    x = jnp.asarray(rng.normal(size=(B, 6)) * [0.1, 0.2, 0.1, 0.2, theta[1], 0.5]
                    + [0, 0, 1.0, 0, theta[0], 0], dtype)
    mode = jnp.asarray(rng.integers(0, 3, size=B), jnp.int32)
    ctrl = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype),
                                  C.Takeoff() if maneuver == "takeoff" else C.Landing())
    cs = jax.vmap(lambda xx: ctrl.init(p, qh.TL, xx))(x)
    return rng, p, x, mode, ctrl, cs


@pytest.mark.parametrize("maneuver", ["takeoff", "landing"])
def test_one_law_alone_equals_the_selected_output(maneuver, dtype):
    # The engine evaluates only the laws its batch is in (integrate.by_law); each must be the
    # same arithmetic as the full output, which selects the phase's law, for the output and
    # for the reference the tube is measured against. Equal to rounding: this process keeps
    # XLA's FMA contraction (the CLI turns it off), which rounds the two programs' products
    # differently, by an ulp of an intermediate here and there; 256 ulp of 1 bounds that
    # and is far below any difference between two laws.
    B = 256
    rng, p, x, mode, ctrl, cs = _random_states(maneuver, dtype, B, seed=1, theta=(0.25, 0.2))
    t = jnp.asarray(rng.uniform(0, 3, size=B), dtype)
    if maneuver == "takeoff":  # anchors away from zero, so that every law is exercised
        cs = cs._replace(alpha_anchor=cs.alpha_anchor + jnp.asarray([0.9, 0.01, 0, 0.2], dtype),
                         ff_anchor=cs.ff_anchor.at[:, 0].set(1.5))
        phases = [C.THETA_ONLY, C.ALPHA_THETA, C.FREE_FLIGHT]
    else:
        cs = cs._replace(touchdown=jnp.tile(jnp.asarray([1.0, 0.1, -0.2, 4.0, 0], dtype), (B, 1)))
        phases = [C.FREE_FLIGHT, C.TOUCHDOWN]
    meas = qh.Measurement(x_com=x, f_z=jnp.zeros((B,), dtype))

    def both(law):
        def one(tt, md, m, c, xx):
            kw = {} if law is None else {"law": law}
            return ctrl.output(tt, md, m, c, p, **kw), ctrl.reference(tt, c, xx, p, **kw)
        return jax.jit(jax.vmap(one))

    selected = both(None)  # one compiled program for every phase
    for k, ph in enumerate(phases):
        c = cs._replace(phase=jnp.full((B,), ph, jnp.int32))
        assert int(ctrl.law(jax.tree_util.tree_map(lambda a: a[0], c))) == k
        full, alone = selected(t, mode, meas, c, x), both(k)(t, mode, meas, c, x)
        tol = 256 * float(jnp.finfo(dtype).eps)
        for a, b in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(alone)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol)
        assert np.isfinite(np.asarray(full[0])).all()


@pytest.mark.parametrize("maneuver", ["takeoff", "landing"])
def test_the_batched_update_is_each_runs_update(maneuver, dtype):
    # The engine's main path updates the controllers through update_batch, which computes the
    # anchors (the take-off's (α, θ) and FF anchors, the landing's touchdown record) only when
    # some run of the batch switches. Its result must be `update`'s, run by run: the decisions
    # and counters exactly; an anchor a run sets to rounding (the two are separate programs,
    # and this process keeps XLA's FMA contraction: 256 ulp, as above); an anchor a run keeps
    # exactly, and every anchor exactly when no run of the batch switches (nothing computed).
    B = 64
    rng, p, x, mode, ctrl, cs = _random_states(maneuver, dtype, B, seed=3, theta=(0.2, 0.1))
    t = jnp.asarray(0.7, dtype)
    if maneuver == "takeoff":
        cs = cs._replace(phase=jnp.asarray(rng.integers(0, 3, size=B), jnp.int32))
        anchors = ("alpha_anchor", "ff_anchor")
    else:
        anchors = ("touchdown",)
    batched = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), ctrl)
    pb = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,)), p)
    f_z = jnp.asarray(rng.uniform(-3, 1, size=B), dtype)  # around −σ2 = −1 N
    none = -5.0 if maneuver == "takeoff" else 5.0  # no latch; θ_off < θ < θ_on: no switch
    batch_update = jax.jit(lambda c, *a: c.update_batch(t, *a))  # compiled once, called twice
    run_update = jax.jit(jax.vmap(lambda md, m, s, q: ctrl.update(t, md, m, s, q)))
    for fz, xx in ((f_z, x), (jnp.full((B,), none, dtype), x.at[:, 4].set(0.15))):
        meas = qh.Measurement(x_com=xx, f_z=fz)
        got = batch_update(batched, mode, meas, cs, pb)
        want = run_update(mode, meas, cs, pb)
        switched = np.asarray(got.switches != cs.switches)
        for f in got._fields:
            a, b = np.asarray(getattr(got, f)), np.asarray(getattr(want, f))
            if f not in anchors:
                np.testing.assert_array_equal(a, b, err_msg=f)
                continue
            old = np.asarray(getattr(cs, f))
            np.testing.assert_array_equal(a[~switched], old[~switched], err_msg=f)
            tol = 256 * float(jnp.finfo(dtype).eps)
            np.testing.assert_allclose(a, b, rtol=tol, atol=tol, err_msg=f)
        if fz is f_z:  # the mixed batch: some runs switch, some do not
            assert switched.any() and not switched.all()
        else:
            assert not switched.any()


def noisy_takeoffs(**kw):
    """The B_TO noisy take-offs (λH from 6 to 12, uniform noise 0.5 N, keys of seed 5) that
    several tests share, one compiled program; kw go to simulate_batch. Their runs under the
    same trigonometry choice and kw are simulated once (two tests read the default's, under
    the library's functions)."""
    key = (qh.trig.using_library(), tuple(sorted(kw.items())))
    if key not in _NOISY_TAKEOFFS:
        _NOISY_TAKEOFFS[key] = qh.simulate_batch(
            P.replace(lam_h=jnp.linspace(6.0, 12.0, B_TO)), qh.LL, XI_LANDED, C.Takeoff(), T_TO,
            DT, sensor=NoisySensor(uniform=0.5), keys=batch_keys(5), **kw)
    return _NOISY_TAKEOFFS[key]


_NOISY_TAKEOFFS: dict = {}


def test_float64_polynomial_trigonometry_gives_the_library_runs():
    # The shipped float64 programs trace the polynomial sin/cos (quadhybrid.trig, by
    # precision); this suite's other in-process tests trace the library's (conftest.py,
    # --trig). The same 64 noisy take-offs under both: every mode, phase, count, switch and
    # status equal; states and inputs within 1e-11: each sin, cos, exp and atan2 differs by a
    # few ulp of 1 between the two (each is within a few ulp of numpy's: test_trig.py), and
    # 2,000 steps of a few ulp each give ~1e-12 if the closed loop contracted nothing, which
    # leaves the inputs' gains a factor 10 (measured: 1.8e-15 and 5.2e-14). The lift-off, a
    # transversal crossing, and any later transition within 1e-9 s (measured: the same time).
    # The tilt's F_τ crosses zero at a flat triple root, where the recorded time is a Newton
    # point that the engine keeps only within a bracket's width w of the final bracket [a, b]
    # (integrate._localize), w <= 1 ms / 2^6 after 12 safeguarded iterations (a halving at
    # least every other): each time within 2 w of the root, so the two within 4 w = 6.25e-5 s,
    # and 7e-5 s with the root's own move (one ulp of F_τ there moves it by ~1e-7 s; measured:
    # 6.9e-7 s). (The library's runs are the other take-off tests' program.)
    with qh.trig.library(True):
        lib = noisy_takeoffs()
    with qh.trig.library(None):
        poly = noisy_takeoffs()
    assert poly.xi.dtype == jnp.float64
    n = np.asarray(lib.transitions.count)
    assert n.min() >= 2 and np.all(np.asarray(lib.transitions.q_to)[:, :2] == [qh.TL, qh.FF])
    t_lib, t_poly = np.asarray(lib.transitions.t), np.asarray(poly.transitions.t)
    assert np.max(np.abs(t_lib[:, 0] - t_poly[:, 0])) <= 7e-5       # the tilt, LL -> TL
    np.testing.assert_allclose(t_lib[:, 1:], t_poly[:, 1:], rtol=0, atol=1e-9)  # lift-off, ...
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(lib),
                            jax.tree_util.tree_leaves(poly)):
        name, x, y = jax.tree_util.keystr(path), np.asarray(x), np.asarray(y)
        if x.dtype.kind != "f":
            np.testing.assert_array_equal(x, y, err_msg=name)
        elif "transitions" not in name:
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-11, err_msg=name)


def test_a_run_does_not_depend_on_the_laws_or_modes_of_its_batch_mates():
    # The engine runs, per step, only the laws some run of the batch is in (integrate.by_law),
    # and, in the flow, only the modes (integrate._by_mode).
    # The same 32 take-offs beside two different sets of 32 others (another λH and other noise
    # keys, so the batch is mixed on other steps and in other laws) must come out bit for bit
    # the same: one compiled program, so only the batch's composition differs. In this process
    # XLA's FMA contraction is on, which would expose a run computed by a different branch.
    # (B_TO runs: the compiled program of the other take-off tests.)
    B = B_TO
    base, other = batch_keys(5, B), batch_keys(6, B)
    lam_h = jnp.linspace(6.0, 12.0, B)
    sensor = NoisySensor(uniform=0.5)

    def batch(keys, lh):
        return qh.simulate_batch(P.replace(lam_h=lh), qh.LL, XI_LANDED, C.Takeoff(), T_TO, DT,
                                 sensor=sensor, keys=keys)

    a = batch(base, lam_h)
    h = B // 2
    mixed_keys = jnp.concatenate([base[:h], other[h:]])
    b = batch(mixed_keys, jnp.concatenate([lam_h[:h], 12.0 - 0.4 * lam_h[h:]]))
    phase_a, phase_b = np.asarray(a.cstate.phase), np.asarray(b.cstate.phase)
    # The other runs really change the batch's law pattern (steps where the batch is mixed).
    mixed_a = (phase_a.min(axis=0) != phase_a.max(axis=0))
    mixed_b = (phase_b.min(axis=0) != phase_b.max(axis=0))
    assert mixed_a.any() and (mixed_a != mixed_b).any()
    mode_a, mode_b = np.asarray(a.mode), np.asarray(b.mode)
    mixed_a = (mode_a.min(axis=0) != mode_a.max(axis=0))
    mixed_b = (mode_b.min(axis=0) != mode_b.max(axis=0))
    assert mixed_a.any() and (mixed_a != mixed_b).any()
    for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(leaf_a)[:h], np.asarray(leaf_b)[:h])


@pytest.mark.parametrize("maneuver", ["takeoff", "landing"])
def test_the_carried_input_is_the_law_evaluated_afresh(maneuver):
    # The engine takes a sample's output from the previous step's end point (the same law at
    # the same time and state) and the first RK4 stage's from the sample, evaluating the law
    # again only for runs whose update changed what it reads (a switch: the take-off's (α, θ)
    # switch and FF latch, the landing's touchdown latch), whose step ended in an event (the
    # take-off's tilt, the landing's touchdown) or whose state a jump at the sample moved
    # (integrate._run, "the input carried over"). Against the same runs with the law
    # evaluated afresh at every sample (SimConfig.carry_output=False): modes, phases, counts
    # and transitions exactly; every value to 256 ulp of its size or of 1 (states near 0),
    # since this process keeps XLA's FMA contraction, with which the end point's program may
    # round the law's products differently from the sample's (without it, as the CLI runs,
    # the same bits). A stale law, at a switch or after an event, moves them by far more.
    # The landing checks the carry through its FF approach and touchdown laws (each of its
    # switches falls at the sample after an event, which re-evaluates anyway).
    # (The carried runs are the other tests' compiled programs.)
    if maneuver == "takeoff":
        run = noisy_takeoffs
    else:
        def run(**kw):
            return qh.simulate(P, qh.FF, XI_HOVER, C.Landing(), T_LAND, DT, sensor=NoisySensor(),
                               **kw)
    a, b = run(), run(carry_output=False)
    assert int(np.min(np.asarray(a.cstate.switches)[..., -1])) >= (2 if maneuver == "takeoff"
                                                                    else 1)
    tol = 256 * float(jnp.finfo(jnp.float64).eps)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol)
        else:
            np.testing.assert_array_equal(x, y)


def test_engine_reads_the_documented_noise_stream():
    # A controller that keeps what its force sensor read: in LL at θ = 0 under constant
    # forces, F̂_Z − F_Z is the noise of each sample, which must be sample k of
    # integrate.sensor_draws (blocks of DRAW_BLOCK draws; 150 steps end inside a block).
    from quadhybrid._pytree import pytree_dataclass
    from quadhybrid.integrate import DRAW_BLOCK, sensor_draws

    @pytree_dataclass
    class Recorder(qh.ConstantInput):
        def init(self, params, mode0, x_com0):
            return jnp.zeros((), x_com0.dtype)

        def update(self, t, mode, meas, cstate, params):
            return meas.f_z

    u = jnp.asarray([1.0, 1.0])  # F_Z = 2 − m g < 0, F_τ < 0: stays landed
    sensor = NoisySensor(uniform=0.5, gaussian=0.2, bias=0.1)
    key = jax.random.key(11)
    n = 150
    tr = qh.simulate(P, qh.LL, XI_LANDED, Recorder(u=u), n * DT, DT, sensor=sensor, key=key)
    assert int(tr.transitions.count) == 0
    read = np.asarray(tr.cstate[:-1]) - float(model.force_z(0.0, u, P))
    expected = np.asarray(sensor_draws(sensor, key, n, jnp.float64))
    # f_z = F_Z + n, then minus F_Z: exact to a few ulp of |F_Z| ≈ 2.8 N.
    np.testing.assert_allclose(read, expected, rtol=0, atol=1e-14)
    assert len(np.unique(expected)) == n and np.abs(expected - 0.1).max() <= 0.5 + 0.2 * 6
    # Block b is drawn from fold_in(key, b): its first sample is the block's first entry.
    b1 = np.asarray(sensor.draw(jax.random.fold_in(key, 1), jnp.float64, DRAW_BLOCK))
    np.testing.assert_array_equal(expected[DRAW_BLOCK:2 * DRAW_BLOCK], b1)


@pytest.mark.parametrize("gaussian", [(0.0, 0.0, 0.0), (0.0, 0.3, 0.0)], ids=["off", "mixed"])
def test_batched_draws_are_the_per_run_draws(gaussian):
    # The engine draws a batch's noise through NoisySensor.draw_batch, which skips the Gaussian
    # draws when no run has a Gaussian part: its numbers must be each run's own draw, exactly
    # (with the Gaussian part off, 0 · N adds an exact zero).
    dtype = jnp.float64
    sensors = NoisySensor(uniform=jnp.asarray([0.5, 0.2, 0.0], dtype),
                          gaussian=jnp.asarray(gaussian, dtype),
                          bias=jnp.asarray([0.1, 0.0, -0.2], dtype),
                          contact_tol=jnp.full((3,), 1e-3, dtype))
    keys = batch_keys(5, 3)
    batched = np.asarray(jax.jit(lambda s, k: s.draw_batch(k, dtype, 64))(sensors, keys))
    alone = np.asarray(jax.jit(jax.vmap(lambda s, k: s.draw(k, dtype, 64)))(sensors, keys))
    np.testing.assert_array_equal(batched, alone)
    np.testing.assert_array_equal(batched[2], -0.2)  # run 2: bias only, no random part


def test_nominal_landing_ends_landed_at_rest():
    tr = qh.simulate(P, qh.FF, XI_HOVER, C.Landing(), T_LAND, DT, sensor=NoisySensor())
    assert int(tr.status) == qh.Status.FINISHED
    tl = transitions(tr)
    assert tl in ([(qh.FF, qh.LL)], [(qh.FF, qh.TL), (qh.TL, qh.LL)])  # no bounce
    assert int(tr.mode[-1]) == qh.LL
    # Landed, the reset set z, ż, θ, θ̇ exactly, and α̇ decays as exp(−λH t / m) = exp(−10 t)
    # (eq. 7): after the ≈ 1.85 s landed, a touchdown α̇ below 0.1 m/s is below 1e-9 m/s.
    np.testing.assert_allclose(np.asarray(tr.xi[-1, 1:]), [0, float(XI_LANDED[2]), 0, 0, 0],
                               atol=1e-9)
    # The landing's θ* is 0 throughout (Sec. IV-D): |θ| stays inside the take-off's own θ tube
    # (0.15 rad, the documented tracking bound), far from the overturn at π/2 − γ.
    assert float(np.max(np.abs(tr.x_com[:, 4]))) < TUBE["theta"]
    # Touchdown when z* reaches the landed height: the C⁴ ramp to v̄z = 0.5 m/s over 0.5 s
    # covers 0.125 m (the symmetric smoothstep averages 1/2), the rest of the 1.5 − z_landed
    # at 0.5 m/s. The z-tube's 0.05 m at 0.5 m/s is 0.1 s either side.
    drop = 1.5 - float(XI_LANDED[2])
    t_expected = 0.5 + (drop - 0.125) / 0.5
    assert abs(float(tr.transitions.t[0]) - t_expected) < 0.1, t_expected


def test_landing_approach_exact_on_nominal_plant():
    tr = qh.simulate(NOMINAL, qh.FF, XI_HOVER, C.Landing(), T_LAND, DT, sensor=NoisySensor())
    err, _, _ = C.tracking_errors(C.Landing(), tr, NOMINAL)
    before = np.asarray(tr.mode) == qh.FF
    assert np.abs(np.asarray(err)[before]).max() < 1e-9


# --- References (independent oracle: nested jvp) ------------------------------------------------

_RAMP_BATCH = 64  # (τ, T) pairs per hypothesis example: one compiled call each


@functools.partial(jax.jit, static_argnums=2)
def _ramp_jets_and_oracle(t, T, k):
    """ramp_jet (B, 5) and the nested-jvp derivatives of its value (B, 5), vmapped."""
    def one(tt, TT):
        return M.ramp_jet(tt, TT, k), jnp.stack(
            M.derivatives(lambda s: M.ramp_jet(s, TT, k)[0], tt, 4))
    return jax.vmap(one)(t, T)


@given(st.lists(st.tuples(st.floats(-0.3, 1.5), st.floats(0.2, 1.0)),
                min_size=_RAMP_BATCH, max_size=_RAMP_BATCH), st.integers(0, 2))
def test_ramp_jets_equal_nested_jvp(pairs, k):
    t, T = np.asarray(pairs).T
    # At exactly τ = 0 or τ = T the oracle differentiates clip/maximum at their kink (JAX
    # takes the average of the one-sided slopes there); the profile itself is C⁴.
    away = (np.abs(t) > 1e-6) & (np.abs(t - T) > 1e-6)
    # and some point inside the ramp, where the jet is not a constant's or a polynomial tail's
    assume((away & (t > 0) & (t < T)).any())
    jet, want = _ramp_jets_and_oracle(jnp.asarray(t), jnp.asarray(T), k)
    # Degree-9 polynomial in t/T with T >= 0.2: derivatives up to 4 scale as T^-4 <= 625;
    # float64 evaluation keeps 1e-9 relative.
    np.testing.assert_allclose(np.asarray(jet)[away], np.asarray(want)[away], rtol=1e-9,
                               atol=1e-9)


def test_ff_inversion_jets_equal_nested_jvp():
    x_fn = lambda t: 0.3 * jnp.sin(2 * t) + 0.1 * t**3  # noqa: E731
    z_fn = lambda t: 1.0 + 0.2 * jnp.cos(3 * t) + t**2  # noqa: E731
    t = jnp.asarray(0.4)
    ref = M.ff_inversion(jnp.stack(M.derivatives(x_fn, t, 4)),
                         jnp.stack(M.derivatives(z_fn, t, 4)), P)
    v, n = P.vehicle, P.nominal

    def theta(s):
        _, xd, xdd = M.derivatives(x_fn, s, 2)
        _, zd, zdd = M.derivatives(z_fn, s, 2)
        return jnp.arctan2(v.m * xdd + n.lam_x0 * xd, v.m * v.g + v.m * zdd + n.lam_z0 * zd)

    th = M.derivatives(theta, t, 2)
    # float64: the closed-form inversion against nested jvp's of atan2 (hundreds of roundings
    # of O(1)-O(10) terms, 1e-15 each): 1e-10 leaves a margin of ~1e4.
    np.testing.assert_allclose([ref.xi[4], ref.xi[5], ref.theta_dd], th, rtol=1e-10)
    # And the inputs reproduce eq. (2) with the nominal drag: the plant's FF flow at (ξ*, u*)
    # gives the reference's accelerations.
    acc = qh.flow(qh.FF, ref.xi, ref.u, NOMINAL)
    np.testing.assert_allclose([acc[1], acc[3], acc[5]],
                               [M.derivatives(x_fn, t, 2)[2], M.derivatives(z_fn, t, 2)[2],
                                th[2]], rtol=1e-10, atol=1e-10)


_ANCHOR_BATCH = 64  # measured states per hypothesis example: one compiled call each


@functools.partial(jax.jit, static_argnums=3)
def _anchored_at_start(t0, x_com, az, dtype):
    """The FF reference a switch at t0 [s] anchors at x_com (B, 6), read at t0: ξ* (B, 6)."""
    p = qh.paper_params(dtype)
    anchor = jax.vmap(lambda t, x, a: C._ff_anchor(t, x, a, jnp.asarray(0.3, dtype), p))(
        t0, x_com, az)
    return jax.vmap(lambda a, t: C._ff_anchored(a, t, p).xi)(anchor, t0)


@given(seed=st.integers(0, 2**32 - 1))
def test_the_ff_anchor_continues_the_measured_state_and_attitude(seed):
    # The take-off's FF reference starts where the vehicle is, with θ*(t0) = θ and θ̇*(t0) = θ̇
    # (control._ff_anchor: a_x and the initial jerk solved from Sec. IV-B's inversion). Read
    # back through ff_inversion at t0, the whole state (x, ẋ, z, ż, θ, θ̇) must come back, in
    # both precisions, for any a_z. Oracle: the anchor's definition (the measured state).
    # Tolerances: D = m g + m a_z + λz0 ż is 7.3-12.3 N here, so R = N² + D² ≥ 53 N² and
    # θ̇ R ≤ ~670 (3 · 12.3² / cos² 0.6); the round trip (N = D tan θ, Ṅ from θ̇ R, then atan2
    # and its chain rule) rounds about ten terms of up to θ̇ R before dividing by R:
    # ~10 · 670/53 ≈ 125 ε on θ̇, 2.8e-14 in float64 and 1.5e-5 in float32, so 1e-13 and 2e-5
    # (over 200 seeds the largest error was 8 ε64 and 6 ε32 on θ̇ near 3 rad/s, 1 ε on θ, none
    # on the rest).
    # t0 [s], x, ẋ, z, ż, θ, θ̇ (m, m/s, rad, rad/s), a_z [m/s²]: a batch per example
    rows = np.random.default_rng(seed).uniform([0, -1, -1, 0.5, -1, -0.6, -3, -2],
                                               [3, 1, 1, 2.0, 1, 0.6, 3, 2],
                                               size=(_ANCHOR_BATCH, 8))
    t0, x, az = rows[:, 0], rows[:, 1:7], rows[:, 7]
    for dtype, tol in ((jnp.float64, 1e-13), (jnp.float32, 2e-5)):
        xi = _anchored_at_start(jnp.asarray(t0, dtype), jnp.asarray(x, dtype),
                                jnp.asarray(az, dtype), dtype)
        assert xi.dtype == dtype
        np.testing.assert_allclose(np.asarray(xi, np.float64), x.astype(dtype),
                                   rtol=tol, atol=tol, err_msg=str(dtype))


def test_tl_inversion_reproduces_eq4_on_nominal_plant():
    a_jet = M.polynomial_jet((0.1, 0.3, 0.4), jnp.asarray(0.2))
    th_jet = M.polynomial_jet((0.25, 0.1, -0.3), jnp.asarray(0.2))
    ref = M.tl_inversion(a_jet, th_jet, P)
    th, thd, ad = th_jet[0], th_jet[1], a_jet[1]
    xi = jnp.asarray([a_jet[0], ad, float(model.contact_height(th, P)), 0.0, th, thd])
    acc = qh.flow(qh.TL, xi, ref.u, NOMINAL)
    # float64: the inversion (8)-(10) and the flow (4) are each tens of roundings of O(1)-O(10)
    # terms (1e-15 each, G⁻¹ well conditioned away from θ = 0): 1e-10 leaves a margin of ~1e4.
    np.testing.assert_allclose([acc[1], acc[5]], [a_jet[2], th_jet[2]], rtol=1e-10)


# --- ε-robustness check -------------------------------------------------------------------------

def test_robustness_check_accepts_default_designs_and_flags_bad_ones():
    takeoff = C.takeoff_robustness(C.Takeoff(), P)
    assert bool(takeoff.ok)
    # reach is the ball's min F_Z where it first lies in G(TL, FF): > 0, and no more than the
    # largest F_Z within the actuator limits, which the approach keeps up to there
    # (2 F_max − m g = 9.81 N at most; a max over the whole approach, limits broken, was 76 N).
    v = P.vehicle
    assert 0 < float(takeoff.reach) <= 2 * float(v.f_max) - float(v.m) * float(v.g)
    assert bool(C.landing_robustness(C.Landing(), P).ok)
    # Too small α̈* to leave TL within the approach: never enters G(TL, FF).
    weak = C.takeoff_robustness(C.Takeoff(design=C.TakeoffDesign(fz_target=-8.0, t_ramp=0.3)), P)
    assert not bool(weak.ok) and float(weak.reach) < 0
    # F_Z* = −λz0 v̄z too close to 0 at touchdown for the ε-ball (2 ε_F = 0.2 N > 0.05 N).
    slow = C.landing_robustness(C.Landing(design=C.LandingDesign(v_descent=0.1)), P)
    assert not bool(slow.ok) and float(slow.reach) < 0
    # Closed form: at the end of an approach (θ* = 0, z̈* = 0, ż* = −v̄z) the inversion gives
    # F1* + F2* = m g − λz0 v̄z, and the worst point of the ε-ball is θ = 0, where cos θ peaks
    # (not a corner |δθ| = ε_θ), with δF1 = δF2 = +ε_F: F_Z = −λz0 v̄z + 2 ε_F, so the reach
    # −max F_Z is λz0 v̄z − 2 ε_F: 0.05 N at v̄z = 0.5, and −0.01 N at v̄z = 0.38, which the
    # corners alone (9.81 − 9.82 cos 0.05 = +0.0023 N) would accept. 1e-12 N: float64 rounding
    # of O(10) N terms.
    lam_z0 = float(P.nominal.lam_z0)
    for v_descent in (C.LandingDesign().v_descent, 0.38):
        got = C.landing_robustness(C.Landing(design=C.LandingDesign(v_descent=v_descent)), P)
        want = lam_z0 * v_descent - 2 * 0.1
        assert float(got.reach) == pytest.approx(want, abs=1e-12)
        assert bool(got.ok) == (want > 0)


def test_robustness_check_follows_the_design_it_is_given():
    n = 200  # the checks' grid: t holds the TL tilt, the (α, θ) approach, then FF, n each
    # A tilt that starts at θ* = θ_on: the (α, θ) law takes over at once, so its approach
    # starts at t = 0 (the check read the switch time off a tilt from 0 before).
    d = C.TakeoffDesign()
    early = C.takeoff_robustness(C.Takeoff(design=C.TakeoffDesign(theta_start=d.theta_on)), P)
    assert float(early.t[n]) == 0.0
    # A hover (v̄z = 0) never lands: a finite check that fails, its reach the height still to
    # go, β̄ + ℓ sin γ − z0 (z* = z0 throughout; 1e-12: float64 rounding of 1.5 m).
    hover = C.landing_robustness(C.Landing(design=C.LandingDesign(v_descent=0.0)), P, z0=1.5)
    assert all(bool(jnp.all(~jnp.isnan(m))) for m in hover.margins.values())
    want = float(P.nominal.beta_bar) + float(P.vehicle.ell) * math.sin(float(P.vehicle.gamma))
    assert not bool(hover.ok)
    assert float(hover.reach) == pytest.approx(want - 1.5, abs=1e-12)
    # A descent ramped in faster than gravity: z̈* < −g − λz0 ż*/m somewhere, so D < 0 and
    # θ* = atan2(N, D) turns over to π. D is taken here from z*'s second differences (a second
    # method to the inversion's jets); the check must fail it on `upright` exactly there.
    fast = C.Landing(design=C.LandingDesign(v_descent=2.0, t_accel=0.3))
    got = C.landing_robustness(fast, P)
    t = np.asarray(got.t)
    h = 1e-4
    z = lambda s: np.asarray(jax.vmap(  # noqa: E731
        lambda s: fast.approach(jnp.asarray([0.0, 0.0, 1.5]), s, P).xi[2])(jnp.asarray(s)))
    zd, zdd = (z(t + h) - z(t - h)) / (2 * h), (z(t + h) - 2 * z(t) + z(t - h)) / h**2
    D = float(P.vehicle.m) * (float(P.vehicle.g) + zdd) + float(P.nominal.lam_z0) * zd
    up = np.asarray(got.margins["upright"])
    assert not bool(got.ok) and (D < -0.5).any()
    # the second differences' error, O(h² z⁽⁴⁾) ~ 1e-4 N, is far inside the 0.5 N kept apart
    assert (up[D < -0.5] < 0).all() and (up[D > 0.5] > 0).all()


def test_robustness_ball_reaches_the_lower_foot_on_either_side():
    # An FF reference hovering at θ* = −0.1 rad, 1 mm above where the ε-ball's lowest foot
    # would touch the highest ground: P1, the lower foot at θ < 0, at the depth
    # ℓ sin(γ + |θ* − ε_θ|) (P2's, ℓ sin(γ + θ), is shallower there). Its height margin is
    # +1 mm, and with F_Z < 0 (hover thrust less 1 N) the airborne margin is that height.
    # Its mirror, θ* = +0.1 rad, has P2 lowest at the same depth ℓ sin(γ + θ* + ε_θ): the same
    # margin (float64 rounding of the same terms).
    v, eps = P.vehicle, (0.02, 0.05, 0.1)
    z = (float(P.nominal.beta_bar) + float(v.ell) * math.sin(float(v.gamma) + 0.15)
         + eps[0] + 1e-3)
    u = jnp.full(2, (float(v.m) * float(v.g) - 1.0) / 2)
    for th in (-0.1, 0.1):
        got = M.robustness_margins(qh.FF, jnp.asarray(th), u, jnp.asarray(z), eps, P)
        assert float(got["stay_airborne"]) == pytest.approx(1e-3, abs=1e-12), th


def test_ball_extremes_match_a_dense_grid_over_the_ball():
    # A second method for the ε-ball's worst cases: a 201 x 21 x 21 grid over (δθ, δF1, δF2),
    # at reference points whose θ interval holds 0 (F_Z's peak), −γ (F_τ's) or neither, and
    # near overturn (the lower foot's deepest point, |θ| = π/2 − γ). The exact extremes are
    # never beaten by the grid (1e-12: float64 rounding of O(10) terms) and the grid comes
    # within its resolution of them: a θ step of 5e-4 rad misses a smooth peak by at most
    # (F1 + F2) (2.5e-4)²/2 < 1e-6 N, ℓ (2.5e-4)²/2 < 1e-8 m (tolerance 1e-5). A corner-only
    # worst case misses F_Z's peak at θ = 0 by (F1 + F2)(1 − cos ε_θ) ≈ 0.012 N.
    v, eps = P.vehicle, (0.02, 0.05, 0.1)
    rng = np.random.default_rng(0)
    theta_max = math.pi / 2 - float(v.gamma)
    thetas = np.array([0.0, 0.03, -0.04, 0.3, -float(v.gamma) + 0.02, -0.5, theta_max - 0.02,
                       -theta_max + 0.01])
    u = rng.uniform(0.5, 4.5, (thetas.size, 2))  # F_Z < 0 everywhere on the ball (u sum < m g)
    # and one whose F_τ, least at θ = −γ inside its interval, stays above θ − ε_θ, so that
    # staying tilted is min F_τ alone: (6 + 3 − 0.2) l_g + (6 − 3 − 0.2) r − m g ℓ = 1.05 N m
    thetas, u = np.append(thetas, -float(v.gamma) + 0.02), np.vstack([u, [6.0, 3.0]])
    n_tilted = 0
    z = 1.5
    d = np.linspace(-1, 1, 201)[:, None, None] * eps[1]
    df = np.linspace(-1, 1, 21) * eps[2]
    m, g, ell, gam = (float(v.m), float(v.g), float(v.ell), float(v.gamma))
    l_g, r = float(v.l_g), float(v.r)
    for th, (f1, f2) in zip(thetas, u):
        t = th + d
        s_ = (f1 + df[None, :, None]) + (f2 + df[None, None, :])
        dif = (f1 + df[None, :, None]) - (f2 + df[None, None, :])
        fz = s_ * np.cos(t) - m * g
        ft = s_ * l_g + dif * r - m * g * ell * np.cos(t + gam)  # F_τ (Sec. II-B.5)
        if ft.min() > th - eps[1]:  # then staying tilted is min F_τ alone (the max's 2nd term)
            n_tilted += 1
            tilted = M.robustness_margins(qh.TL, jnp.asarray(th), jnp.asarray([f1, f2]),
                                          jnp.asarray(z), eps, P)["stay_tilted"]
            assert (float(tilted) <= ft.min() + 1e-12
                    and ft.min() - float(tilted) < 1e-5), th  # m g ℓ (2.5e-4)²/2 < 1e-6 N m
        clear = (z - eps[0]) - float(P.nominal.beta_bar) - ell * np.sin(gam + np.abs(t))
        lo, hi = M.force_z_bounds(jnp.asarray(th), jnp.asarray([f1, f2]), eps, P)
        got = M.robustness_margins(qh.FF, jnp.asarray(th), jnp.asarray([f1, f2]),
                                   jnp.asarray(z), eps, P)["stay_airborne"]
        assert float(hi) >= fz.max() - 1e-12 and float(hi) - fz.max() < 1e-5, th
        assert float(lo) <= fz.min() + 1e-12 and fz.min() - float(lo) < 1e-5, th
        # F_Z < 0 on the whole ball, so staying airborne is the lower foot's clearance alone
        assert fz.max() < 0
        assert float(got) <= clear.min() + 1e-12 and clear.min() - float(got) < 1e-5, th
    assert n_tilted >= 1


def test_sampled_data_controller_holds_input():
    # Zero-order hold at 100 Hz (every 10 steps): u is constant between samples and the
    # take-off still goes LL -> TL -> FF.
    tr = takeoff(hold=10, zoh=True)
    u = np.asarray(tr.u)
    k = np.arange(len(u) - 1)
    same = np.all(u[1:] == u[:-1], axis=1)
    sample = (k + 1) % 10 == 0  # u[k + 1] is a new sample's
    assert np.all(same[~sample])  # held over the whole run
    # ... and updated at the samples: the references vary with t, so (nearly) every sample's
    # u is new; a controller that never updated would hold one u throughout.
    assert (~same[sample]).sum() >= 0.9 * sample.sum()
    assert transitions(tr) == [(qh.LL, qh.TL), (qh.TL, qh.FF)]
