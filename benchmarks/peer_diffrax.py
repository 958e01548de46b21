"""Peer implementation of the nominal take-off closed loop with diffrax, for the benchmarks.

What a diffrax user who has the model in JAX would write: quadhybrid's physics (`flow_fused`,
`reset_fused`, the guard surfaces `_surfaces` and the instant guards `_instant`), its `Takeoff`
controller (init / update / output / reference) and the noisy force sensor's reading, but the
time integration and the event detection and localisation are diffrax's:

* an outer `lax.scan` over the samples k (t_k = k dt): the controller is sampled there (update
  then output, with the force-sensor noise of sample k, held until t_{k+1}); the jumps that
  hold at t_k are taken (`_settle`, a bounded loop of guard checks and resets);
* within [t_k, t_k + dt]: `diffrax.diffeqsolve` with a classical RK4 (diffrax has none built
  in: `RK4` below is an `AbstractERK` with the classical Butcher tableau and its third-order
  continuous extension as dense output), `ConstantStepSize` with dt0 = dt (one step), the
  controller's continuous law evaluated in the vector field at every stage, and a
  `diffrax.Event` whose condition is max of the guard surfaces of the current mode (the event
  when it becomes > 0: `direction=True`), localised by `optimistix.Newton` on the dense output;
* on an event: the reset of the crossed guard, the jumps of that instant, then `diffeqsolve`
  is restarted from the event time to t_{k+1} in the new mode: the hybrid restart loop
  (a `lax.while_loop` of at most `max_events` solves per sample interval, as the engine's
  max_events: a run still crossing guards after that stops with EVENT_CAP);
* the whole run is `jax.vmap`ped over runs and `jax.jit`ted.

Like the engine, the contact constraint is re-imposed (`_project`) on the state at the end of
each solve. Metrics: err_max = max over the sample instants (after the jumps there) of
|x_com − x_ref| on the tracked components x, z, θ; the transition buffer (time, from, to,
count) — the same keys as the engine's chunk output, so `_common.engine_metrics` reads both.

Agreement with the engine (nominal sweep, seed 0): identical mode sequences (LL→TL→FF), TL→FF
times identical (they fall on sample instants, after the supervisor's FF latch), err_max
within ~3e-14 (float64) / ~2e-6 (float32). The LL→TL guard starts tangentially,
F_τ − tol ≈ c t³ − 4e-14 N m over the first step, so its root (1.49e-5 s in float64) is defined
only to ~1e-8 s; diffrax's Newton finds it (but never meets its 1e-12 tolerance: 256
iterations, `n_root_fail` counts it); the engine's 12 safeguarded Illinois iterations plus one
Newton step end within ~6e-7 s of it (its iterations before the safeguard, 8 then, ended near
2h/3 = 6.7e-4 s, where F_τ is already ~3e-9 N m).

    python benchmarks/peer_diffrax.py [--batch 32] [--precision float64] [--big 256]
                                      [--engine-big] [--root-finder newton|bisection]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import jax

jax.config.update("jax_enable_x64", True)
import diffrax  # noqa: E402
import equinox.internal as eqxi  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402
from jax import lax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import _common  # noqa: E402

from quadhybrid.control import Takeoff, TakeoffDesign  # noqa: E402
from quadhybrid.integrate import Status, _event_target, _instant, _project, _surfaces  # noqa: E402
from quadhybrid.model import flow_fused, force_z, reset_fused, to_com  # noqa: E402
from quadhybrid.params import paper_params  # noqa: E402
from quadhybrid.signals import Measurement, NoisySensor, contact_mode  # noqa: E402

__all__ = ["RK4", "RK4Dense", "make_diffrax", "diffrax_inputs", "diffrax_metrics", "check"]


# --- Classical RK4 as a diffrax solver --------------------------------------------------------

class RK4Dense(diffrax.AbstractLocalInterpolation):
    """Dense output of classical RK4: its third-order continuous extension
    y(t0 + θh) = y0 + Σ b_i(θ) k_i (k_i = h f_i), b1 = θ − 3θ²/2 + 2θ³/3,
    b2 = b3 = θ² − 2θ³/3, b4 = −θ²/2 + 2θ³/3 (Hairer, Nørsett, Wanner I, II.6).

    diffrax's `ThirdOrderHermitePolynomialInterpolation.from_k` would take k4 as h f(t1, y1),
    which holds only for FSAL tableaus; for RK4 it is f(t1, y0 + h k3) and the interpolant
    would be second order only.
    """

    t0: Any
    t1: Any
    y0: Any
    k: Any

    def __init__(self, *, t0, t1, y0, y1, k):
        del y1
        self.t0 = t0
        self.t1 = t1
        self.y0 = y0
        self.k = k

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return self.evaluate(t1) - self.evaluate(t0)
        th = (t0 - self.t0) / (self.t1 - self.t0)
        th2, th3 = th * th, th * th * th
        mid = th2 - 2 * th3 / 3
        b = jnp.stack([th - 1.5 * th2 + 2 * th3 / 3, mid, mid, -0.5 * th2 + 2 * th3 / 3])
        return jax.tree_util.tree_map(
            lambda y0, k: y0 + jnp.tensordot(b.astype(k.dtype), k, axes=1), self.y0, self.k)


_RK4_TABLEAU = diffrax.ButcherTableau(
    c=np.array([0.5, 0.5, 1.0]),
    b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    b_error=np.zeros(4),  # no embedded method: constant steps only
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
)


class RK4(diffrax.AbstractERK):
    """The classical 4th-order Runge-Kutta method (not FSAL; no error estimate: use it with
    `diffrax.ConstantStepSize`)."""

    tableau: ClassVar[diffrax.ButcherTableau] = _RK4_TABLEAU
    interpolation_cls: ClassVar[Any] = RK4Dense

    def order(self, terms):
        del terms
        return 4


# --- The per-run closed loop ------------------------------------------------------------------

class _Tr(NamedTuple):
    t: jax.Array
    q_from: jax.Array
    q_to: jax.Array
    count: jax.Array


class _Run(NamedTuple):
    mode: jax.Array
    xi: jax.Array
    u: jax.Array
    cs: Any
    status: jax.Array
    tr: _Tr


def _record(tr: _Tr, t, q_from, q_to, do):
    n = tr.count
    cap = tr.t.shape[0]
    keep = do & (n < cap)
    i = jnp.minimum(n, cap - 1)
    return _Tr(t=tr.t.at[i].set(jnp.where(keep, t, tr.t[i])),
               q_from=tr.q_from.at[i].set(jnp.where(keep, q_from, tr.q_from[i])),
               q_to=tr.q_to.at[i].set(jnp.where(keep, q_to, tr.q_to[i])),
               count=n + do.astype(n.dtype))


def _sel(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def make_diffrax(cfg, *, max_events=3, max_jumps=6, max_transitions=16, root_finder="newton",
                 root_tol=None, batch_fastpath=True):
    """The jitted, vmapped diffrax peer of the nominal take-off sweep `cfg`.

    Returns fn(lam_x, lam_z, lam_h, beta, noise) -> dict of per-run arrays, the inputs being
    (B,) and (B, n_steps) arrays of cfg's dtype (see `diffrax_inputs`); the dict holds
    err_max (B, 3), tr_t (B, M), tr_from, tr_to (B, M) int32, tr_count, status (B,) int32,
    and n_solves (B,) (diffeqsolve calls made) — the engine's keys, read by `diffrax_metrics`.

    root_finder: "newton" (optimistix.Newton) or "bisection" (optimistix.Bisection); root_tol:
    (rtol, atol), default 1e-12 (float64) or 1e-6 (float32). batch_fastpath: take the jumps of
    a sample instant under a batch-level `lax.cond` (equinox's `unvmap_any`, the device
    diffrax itself uses for its root-find fast path) instead of every run every step.
    """
    if cfg.maneuver != "takeoff":
        raise ValueError("the diffrax peer implements the take-off sweep only")
    if cfg.hold != 1:
        raise ValueError("the diffrax peer implements the continuous law (hold = 1) only")
    dtype = jnp.float64 if cfg.precision == "float64" else jnp.float32
    dt = float(cfg.dt)
    n_steps = int(round(cfg.t_final / cfg.dt))
    M = max_transitions
    base = paper_params(dtype, **dict(cfg.vehicle), **dict(cfg.nominal))
    sigma2 = cfg.axis("sigma2")
    if sigma2.kind != "fixed":
        raise ValueError("the diffrax peer takes one design.sigma2, not a grid")
    design = TakeoffDesign(**dict(cfg.design), sigma2=sigma2.values[0])
    ctrl = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), Takeoff(design=design))
    contact_tol = NoisySensor().contact_tol
    tube_t_start = float(cfg.tube_t_start)
    if root_tol is None:
        root_tol = (1e-12, 1e-12) if dtype == jnp.float64 else (1e-6, 1e-6)
    if root_finder == "newton":
        rf = optx.Newton(rtol=root_tol[0], atol=root_tol[1])
    elif root_finder == "bisection":
        rf = optx.Bisection(rtol=root_tol[0], atol=root_tol[1])
    else:
        raise ValueError(f"root_finder must be 'newton' or 'bisection', got {root_finder!r}")
    i32 = lambda a: jnp.asarray(a, jnp.int32)  # noqa: E731

    # Sensor and controller (what the controller sees: the COM state, the contact switches,
    # F̂_Z = F_Z(θ, u_prev) + n with the noise n of the current sample).
    def sense(p, mode, xi, u_prev, n):
        x_com = to_com(mode, xi, p)
        f_z = force_z(x_com[4], u_prev, p) + n
        return contact_mode(x_com, p, contact_tol), Measurement(x_com=x_com, f_z=f_z)

    def clip(u, p):
        return jnp.clip(u, p.vehicle.f_min, p.vehicle.f_max)

    def output(p, t, mode, xi, u_prev, cs, n):
        md, meas = sense(p, mode, xi, u_prev, n)
        return clip(ctrl.output(t, md, meas, cs, p), p)

    def sample(p, t, mode, xi, u_prev, cs, n):
        md, meas = sense(p, mode, xi, u_prev, n)
        cs = ctrl.update(t, md, meas, cs, p)
        return clip(ctrl.output(t, md, meas, cs, p), p), cs

    # Jumps: reset, record, controller update at the jump (continuous law).
    def apply(p, run: _Run, t, xi, target, status, active, n):
        move = active & (target != run.mode) & (status == Status.FINISHED)
        stop = active & (status != Status.FINISHED)
        xi_out = jnp.where(move, reset_fused(run.mode, target, xi, run.u, p), xi)
        mode = jnp.where(move, target, run.mode)
        tr = _record(run.tr, t, run.mode, target, move)
        u, cs = sample(p, t, mode, xi_out, run.u, run.cs, n)
        u, cs = _sel(move, (u, cs), (run.u, run.cs))
        return run._replace(mode=mode, xi=xi_out, u=u, cs=cs, tr=tr,
                            status=jnp.where(stop, status, run.status))

    def settle(p, run: _Run, t, n):
        def body(_, run):
            target, status = _instant(run.mode, run.xi, run.u, p)
            return apply(p, run, t, run.xi, target, status, run.status == Status.FINISHED, n)

        run = lax.fori_loop(0, max_jumps, body, run)
        target, status = _instant(run.mode, run.xi, run.u, p)
        pending = (run.status == Status.FINISHED) & ((target != run.mode) | (status != 0))
        return run._replace(status=jnp.where(pending, Status.JUMP_CAP, run.status))

    def needs_settle(p, run: _Run):
        target, status = _instant(run.mode, run.xi, run.u, p)
        return (run.status == Status.FINISHED) & ((target != run.mode) | (status != 0))

    # diffrax: the flow of the current mode, its guard surfaces as one event condition.
    def vector_field(t, y, args):
        p, mode, u_prev, cs, n = args
        return flow_fused(mode, y, output(p, t, mode, y, u_prev, cs, n), p)

    def guard(t, y, args, **kwargs):
        p, mode, u_prev, cs, n = args
        return jnp.max(_surfaces(mode, y, output(p, t, mode, y, u_prev, cs, n), p))

    term = diffrax.ODETerm(vector_field)
    solver = RK4()
    event = diffrax.Event(guard, root_finder=rf, direction=True)
    step = diffrax.ConstantStepSize()
    dt0 = jnp.asarray(dt, dtype)

    def solve(p, run: _Run, t0, t1, n):
        sol = diffrax.diffeqsolve(
            term, solver, t0, t1, dt0, run.xi, args=(p, run.mode, run.u, run.cs, n),
            stepsize_controller=step, event=event, saveat=diffrax.SaveAt(t1=True),
            max_steps=4, throw=False)
        hit = sol.result == diffrax.RESULTS.event_occurred
        return sol.ts[-1], sol.ys[-1], hit, sol.result

    def simulate(lam_x, lam_z, lam_h, beta, noise):
        p = base.replace(lam_x=lam_x, lam_z=lam_z, lam_h=lam_h, beta=beta)
        zero = jnp.zeros((), dtype)
        xi0 = jnp.stack([zero, zero, p.env.beta + p.vehicle.ell * jnp.sin(p.vehicle.gamma),
                         zero, zero, zero])
        mode0 = i32(0)  # LL
        cs0 = ctrl.init(p, mode0, to_com(mode0, xi0, p))
        u0 = output(p, zero, mode0, xi0, jnp.zeros((2,), dtype), cs0, noise[0])
        tr0 = _Tr(t=jnp.zeros((M,), dtype), q_from=jnp.zeros((M,), jnp.int32),
                  q_to=jnp.zeros((M,), jnp.int32), count=i32(0))
        run0 = _Run(mode=mode0, xi=_project(mode0, xi0, p), u=u0, cs=cs0, status=i32(0),
                    tr=tr0)

        def interval(carry, k):
            run, err_max, n_solves, n_fail = carry
            t = k.astype(dtype) * dt0
            t1 = t + dt0
            n = noise[k]
            live = run.status == Status.FINISHED
            # 1. sample
            u, cs = sample(p, t, run.mode, run.xi, run.u, run.cs, n)
            run = run._replace(u=jnp.where(live, u, run.u), cs=_sel(live, cs, run.cs))
            # 2. the jumps of this instant
            if batch_fastpath:
                run = lax.cond(eqxi.unvmap_any(needs_settle(p, run)),
                               lambda r: settle(p, r, t, n), lambda r: r, run)
            else:
                run = settle(p, run, t, n)
            # metrics at the sample instant, after its jumps
            x_com = to_com(run.mode, run.xi, p)
            ref, _, tracked = ctrl.reference(t, run.cs, x_com, p)
            e = jnp.abs(jnp.where(tracked, x_com - ref, 0.0)[jnp.asarray([0, 2, 4])])
            check = (run.status == Status.FINISHED) & (t >= tube_t_start)
            err_max = jnp.where(check, jnp.maximum(err_max, e), err_max)

            # 3. flow to t1, restarting diffeqsolve after each event (the hybrid loop)
            def cond(c):
                i, run, t_s, done, _, _ = c
                return (~done) & (i < max_events)

            def body(c):
                i, run, t_s, done, ns, nf = c
                active = run.status == Status.FINISHED
                te, ye, ev, result = solve(p, run, t_s, t1, n)
                ye = _project(run.mode, ye, p)
                # an event whose root find did not converge still ends the solve early (at
                # the root finder's last iterate): count it, and handle it as an event
                ok = (result == diffrax.RESULTS.successful) | ev
                hit = active & (result != diffrax.RESULTS.successful)
                run_flow = _sel(active, run._replace(xi=ye), run)

                def on_event(run):
                    # which surface: the largest at the event (the one that crossed 0)
                    u_e = output(p, te, run.mode, ye, run.u, run.cs, n)
                    target, status = _event_target(run.mode, jnp.argmax(
                        _surfaces(run.mode, ye, u_e, p)), ye, p)
                    run_e = settle(p, apply(p, run, te, ye, target, status, hit, n), te, n)
                    return _sel(hit, run_e, run_flow)

                # the reset and jumps only when some run of the batch has an event
                run = lax.cond(eqxi.unvmap_any(hit), on_event, lambda r: run_flow, run)
                stopped = hit & (run.status != Status.FINISHED)
                done = done | ~active | ~hit | stopped
                return (i + 1, run, jnp.where(hit, te, t1), done, ns + active.astype(ns.dtype),
                        nf + (active & ~ok).astype(nf.dtype))

            _, run, _, done, n_solves, n_fail = lax.while_loop(
                cond, body, (i32(0), run, t, ~live, n_solves, n_fail))
            cap = (~done) & (run.status == Status.FINISHED)
            run = run._replace(status=jnp.where(cap, Status.EVENT_CAP, run.status))
            bad = ~jnp.all(jnp.isfinite(run.xi)) & (run.status == Status.FINISHED)
            run = run._replace(status=jnp.where(bad, Status.NONFINITE, run.status))
            return (run, err_max, n_solves, n_fail), None

        (run, err_max, n_solves, n_fail), _ = lax.scan(
            interval, (run0, jnp.zeros((3,), dtype), i32(0), i32(0)),
            jnp.arange(n_steps, dtype=jnp.int32))
        return dict(err_max=err_max, tr_t=run.tr.t, tr_from=run.tr.q_from, tr_to=run.tr.q_to,
                    tr_count=run.tr.count, status=run.status, n_solves=n_solves,
                    n_root_fail=n_fail)

    fn = jax.jit(jax.vmap(simulate))
    return fn if dtype == jnp.float64 else _X64Off(fn)


class _X64Off:
    """A jitted function traced with 64-bit mode off. diffrax 0.7.2's event root find has
    `lax.cond(mask, value_fn, lambda: 0.0)` (diffrax/_integrate.py, `_call_real`): with
    jax_enable_x64 on (the benchmarks' setting, for the float64 engine) the Python 0.0 is
    float64 and a float32 condition does not trace (cond branches of unequal dtypes)."""

    def __init__(self, fn):
        self.fn = fn

    def __call__(self, *args):
        with jax.enable_x64(False):
            return self.fn(*args)

    def lower(self, *args):
        with jax.enable_x64(False):
            return self.fn.lower(*args)


def diffrax_inputs(inp, precision="float64"):
    """The peer's positional inputs (lam_x, lam_z, lam_h, beta, noise) from
    `_common.run_inputs`, as device arrays of the precision's dtype."""
    dtype = jnp.float64 if precision == "float64" else jnp.float32
    return tuple(jnp.asarray(inp[k], dtype) for k in ("lam_x", "lam_z", "lam_h", "beta", "noise"))


def diffrax_metrics(out):
    """The peer's output in `_common.engine_metrics`' format: err_max, seq, t, status."""
    return _common.engine_metrics({k: out[k] for k in
                                   ("err_max", "tr_t", "tr_from", "tr_to", "tr_count", "status")})


def _compare(me, md):
    B = len(me["seq"])
    same = [me["seq"][i] == md["seq"][i] for i in range(B)]
    intended = ((0, 1), (1, 2))
    names = ("LL", "TL", "FF")
    dts, by_kind = [], {}
    for i in range(B):
        if not same[i]:
            continue
        for (a, b), te, td in zip(me["seq"][i], me["t"][i], md["t"][i]):
            dts.append(abs(te - td))
            key = f"{names[a]}>{names[b]}"
            by_kind[key] = max(by_kind.get(key, 0.0), abs(te - td))
    de = np.abs(me["err_max"] - md["err_max"])
    return {
        "same_sequence": sum(same) / B,
        "intended_engine": sum(s == intended for s in me["seq"]) / B,
        "intended_diffrax": sum(s == intended for s in md["seq"]) / B,
        "max_dt_transition": max(dts) if dts else float("nan"),
        "max_dt_by_kind": by_kind,
        "max_derr": de.max(axis=0).tolist(),
        "max_rel_derr": (de / np.abs(me["err_max"])).max(axis=0).tolist(),
        "status_engine": np.bincount(me["status"], minlength=6).tolist(),
        "status_diffrax": np.bincount(md["status"], minlength=6).tolist(),
    }


def check(B=32, precision="float64", big=256, repeats=2, engine_big=False, **options):
    """Engine vs diffrax peer on the same B runs (agreement, compile times, runs/s); then
    runs/s of the peer at batch `big` (and of the engine too with engine_big, timed
    alternately with the peer). `options` go to `make_diffrax`."""
    cfg = _common.takeoff_config(B, precision)
    inp = _common.run_inputs(cfg, range(B))
    args = diffrax_inputs(inp, precision)
    f_eng, _, t_eng = _common.engine(cfg)
    idx = jnp.arange(B, dtype=jnp.int32)
    u = jnp.zeros((B, 0), args[0].dtype)
    t_run_eng, _, _, out_e = _common.timed(lambda: jax.block_until_ready(f_eng(idx, u)),
                                           repeats)
    me = _common.engine_metrics(out_e)

    fn = make_diffrax(cfg, **options)
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    t_compile = time.perf_counter() - t0
    t_run, _, _, out_d = _common.timed(lambda: jax.block_until_ready(compiled(*args)), repeats)
    md = diffrax_metrics(out_d)
    res = {"bench": "peer_diffrax_check", "precision": precision, "batch": B,
           **_compare(me, md),
           "diffrax_solves_per_run": float(np.mean(np.asarray(out_d["n_solves"]))),
           "diffrax_root_failures": int(np.sum(np.asarray(out_d["n_root_fail"]))),
           "engine_compile_s": round(t_eng, 2), "diffrax_compile_s": round(t_compile, 2),
           "engine_runs_per_s": round(B / t_run_eng, 2),
           "diffrax_runs_per_s": round(B / t_run, 2)}
    _common.emit(res)
    if big:
        cfg2 = _common.takeoff_config(big, precision)
        args2 = diffrax_inputs(_common.run_inputs(cfg2, range(big)), precision)
        fn2 = make_diffrax(cfg2, **options)
        t0 = time.perf_counter()
        c2 = fn2.lower(*args2).compile()
        tc2 = time.perf_counter() - t0
        extra = {}
        if engine_big:
            fe2, _, te2 = _common.engine(cfg2)
            idx2 = jnp.arange(big, dtype=jnp.int32)
            u2 = jnp.zeros((big, 0), args2[0].dtype)
            jax.block_until_ready(fe2(idx2, u2))
            td, tg = [], []
            for _ in range(repeats):  # alternate, so both see the same machine load
                td.append(_common.timed(lambda: jax.block_until_ready(c2(*args2)), 1)[0])
                tg.append(_common.timed(lambda: jax.block_until_ready(fe2(idx2, u2)), 1)[0])
            t_run2, lo, hi = float(np.median(td)), min(td), max(td)
            out2 = c2(*args2)
            extra = {"engine_compile_s": round(te2, 2),
                     "engine_runs_per_s": round(big / float(np.median(tg)), 2)}
        else:
            t_run2, lo, hi, out2 = _common.timed(lambda: jax.block_until_ready(c2(*args2)),
                                                 repeats)
        _common.emit({"bench": "peer_diffrax_throughput", "precision": precision,
                      "batch": big, "diffrax_compile_s": round(tc2, 2),
                      "run_s_median": round(t_run2, 3), "run_s_min": round(lo, 3),
                      "run_s_max": round(hi, 3), "diffrax_runs_per_s": round(big / t_run2, 2),
                      **extra,
                      "status": np.bincount(np.asarray(out2["status"]), minlength=6).tolist()})
    return res


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32,
                    help="runs of the agreement check")
    ap.add_argument("--big", type=int, default=256, help="second batch size for runs/s (0: none)")
    ap.add_argument("--precision", default="float64", choices=["float32", "float64"],
                    help="precision of both")
    ap.add_argument("--root-finder", default="newton", choices=["newton", "bisection"],
                    help="optimistix root finder of the events")
    ap.add_argument("--repeats", type=int, default=2,
                    help="timed calls per point")
    ap.add_argument("--engine-big", action="store_true", help="time the engine at --big too")
    args = ap.parse_args()
    _common.emit(_common.machine())
    check(args.batch, args.precision, args.big, args.repeats, engine_big=args.engine_big,
          root_finder=args.root_finder)


if __name__ == "__main__":
    main()
