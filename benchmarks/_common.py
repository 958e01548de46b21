"""Shared inputs of the benchmarks: the nominal take-off sweep config, its per-run inputs as
plain numpy arrays (what a peer implementation receives) and the engine's own metrics.

Every peer gets exactly the engine's sampled parameters and force-sensor noise: the noise of
run i at sample k is integrate.sensor_draws(sensor_i, sim_key_i, n_steps)[k], as the engine
draws it, held constant over the step [k dt, (k+1) dt).
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)
# A benchmark times its compiles: never a read from a persistent cache (JAX_COMPILATION_CACHE_DIR
# in the environment would turn one on). The CLI's subprocesses (scaling.py) keep theirs.
jax.config.update("jax_enable_compilation_cache", False)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from quadhybrid.config import parse_config  # noqa: E402
from quadhybrid.integrate import sensor_draws  # noqa: E402
from quadhybrid.sweep import build_run_inputs, make_chunk_fn  # noqa: E402

TAKEOFF = """
[sweep]
maneuver = "takeoff"
runs = {runs}
chunk = {chunk}
seed = {seed}
precision = "{precision}"
t_final = {t_final}
dt = {dt}
[tube]
x = 0.15
z = 0.05
theta = 0.15
[design]
sigma1 = 0.5
sigma2 = 1.0
[uncertainty]
lam_x = {{ dist = "uniform", low = 0.5, high = 1.5 }}
lam_z = {{ dist = "uniform", low = 0.5, high = 1.5 }}
lam_h = {{ dist = "uniform", low = 6.0, high = 12.0 }}
beta = {{ dist = "uniform", low = 0.98, high = 1.02 }}
noise_uniform = 0.5
"""


def takeoff_config(runs, precision="float32", t_final=2.0, dt=0.001, chunk=None, seed=0):
    """The nominal take-off sweep (noisy closed loop, |n| <= 0.5 N < sigma2 = 1 N)."""
    return parse_config(TAKEOFF.format(runs=runs, chunk=chunk or runs, seed=seed,
                                       precision=precision, t_final=t_final, dt=dt))


def run_inputs(cfg, indices):
    """Per-run inputs as numpy arrays: lam_x, lam_z, lam_h, beta (B,), noise (B, n_steps) [N],
    and the shared paper parameters/design as a dict of Python floats."""
    n_steps = int(round(cfg.t_final / cfg.dt))

    def one(i):
        params, ctrl, sensor, mode0, xi0, _, key, s = build_run_inputs(cfg, i)
        return s, sensor_draws(sensor, key, n_steps, xi0.dtype)

    s, noise = jax.jit(jax.vmap(one))(jnp.asarray(indices, jnp.int32))
    out = {k: np.asarray(v) for k, v in s.items()}
    out["noise"] = np.asarray(noise)
    return out


def engine(cfg, n_devices=1):
    """(compiled chunk fn, SimConfig, compile time [s]): the engine's sweep program for
    chunks of cfg.chunk, compiled for the indices and (B, 0) placeholder `chunk_args`
    gives."""
    fn, sim = make_chunk_fn(cfg, n_devices)
    compiled, seconds = compile_timed(fn, *chunk_args(cfg))
    return compiled, sim, seconds


def chunk_args(cfg):
    """(indices (B,) int32, u (B, 0)) of a chunk of cfg.chunk runs in cfg's precision."""
    dtype = jnp.float64 if cfg.precision == "float64" else jnp.float32
    return jnp.arange(cfg.chunk, dtype=jnp.int32), jnp.zeros((cfg.chunk, 0), dtype)


def engine_metrics(out):
    """The comparable metrics of an engine chunk: err_max (B, 3) [m, m, rad], mode sequences
    (list of tuples of (from, to)), transition times (list of lists)."""
    out = jax.device_get(out)
    seqs, times = [], []
    for i in range(out["tr_count"].shape[0]):
        n = min(int(out["tr_count"][i]), out["tr_t"].shape[1])
        seqs.append(tuple((int(out["tr_from"][i, j]), int(out["tr_to"][i, j])) for j in range(n)))
        times.append([float(out["tr_t"][i, j]) for j in range(n)])
    return {"err_max": np.asarray(out["err_max"]), "seq": seqs, "t": times,
            "status": np.asarray(out["status"])}


def compile_timed(fn, *args):
    """(fn.lower(*args).compile(), its wall time [s]): a compile timed on its own."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def timed(fn, repeats=3, warmup=0):
    """Median, min, max wall time [s] of fn() over `repeats` calls (fn blocks itself), after
    `warmup` untimed calls (a compiled program's first call also pays for its buffers)."""
    ts = []
    res = None
    for _ in range(warmup):
        fn()
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts), max(ts), res


def in_turns(calls, repeats=3, warmup=1):
    """{name: (times [s], last result)} of each fn() of `calls` ({name: fn}, each blocking),
    called in turns: `warmup` untimed rounds, then `repeats` timed rounds in which every fn is
    called once, the order rotated by one each round (round r starts at the r-th name).

    A ratio of two runners is then taken per round (`paired_ratios`): on a shared machine the
    speed drifts over minutes, and runners timed one after the other (all of one, then all of
    the next) put that drift into their ratio; in turns both see the same minutes."""
    names = list(calls)
    out = {k: ([], None) for k in names}
    for _ in range(warmup):
        for k in names:
            calls[k]()
    for r in range(repeats):
        for k in names[r % len(names):] + names[:r % len(names)]:
            t0 = time.perf_counter()
            res = calls[k]()
            dt = time.perf_counter() - t0
            out[k] = (out[k][0] + [dt], res)
    return out


def paired_ratios(t_fast, n_fast, t_slow, n_slow):
    """Per round of `in_turns`: the first runner's runs/s (n_fast runs in t_fast[i] s) over
    the second's (n_slow in t_slow[i] s), a list as long as the rounds."""
    if len(t_fast) != len(t_slow):
        raise ValueError(f"paired_ratios: {len(t_fast)} rounds against {len(t_slow)}")
    return [(n_fast / a) / (n_slow / b) for a, b in zip(t_fast, t_slow)]


def cpu_model():
    """The CPU's model name, family and model numbers from /proc/cpuinfo (Linux), else
    platform's processor or machine: the absolute rates are this machine's, so the report
    names it (the same 2-core kind of machine has come with different CPUs)."""
    try:
        with open("/proc/cpuinfo") as f:
            info = dict(line.split(":", 1) for line in f.read().split("\n\n")[0].splitlines()
                        if ":" in line)
        info = {k.strip(): v.strip() for k, v in info.items()}
        return (f"{info['model name']} (family {info.get('cpu family', '?')}, "
                f"model {info.get('model', '?')})")
    except (OSError, KeyError):
        return platform.processor() or platform.machine()


def machine():
    dev = jax.devices()[0]
    return {"device_kind": dev.device_kind, "platform": dev.platform,
            "devices": len(jax.devices()), "jax": jax.__version__,
            "cpu": platform.machine(), "cpu_model": cpu_model(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "trig": trig_choice(),
            "xla_flags": os.environ.get("XLA_FLAGS", "")}  # the CLI's no-FMA cap among them


def trig_choice():
    """The trigonometry later traces take (quadhybrid.trig): "by precision" (the default:
    the library's in float32, the polynomials in float64), "library" or "polynomials"."""
    from quadhybrid import trig

    return {None: "by precision", True: "library", False: "polynomials"}[trig.using_library()]


def emit(obj):
    print(json.dumps(obj), flush=True)


FLOOR_FORMS = ("engine", "scalar", "scalar_poly")


def floor_compiled(n_steps, dt, dtype, params, xi0, form="engine"):
    """The floor: the bare FF rollout, RK4 of eq. (2) (model.flow_ff) under a PD hover law,
    no guards, no supervisor, no metrics, compiled for params (leaves (B,)) and xi0 (B, 6):
    fn(params, xi0) -> final state (B, 6).

    form "engine": the engine's formulation (per-run function of the state vector (6,),
    vmapped over the batch, lax.scan over the steps, nothing stored), so engine / floor is
    the cost of the hybrid machinery. "scalar": the same arithmetic with the scan carrying
    the state as six (B,) arrays, one per component (model.flow_ff's vector is unstacked at
    once, and XLA folds the stack away). "scalar_poly": that, with trig's polynomial sin/cos
    (trig.library(False) while tracing). The two scalar forms measure what the state
    layout and the library trigonometry cost on this machine. "engine" and "scalar" take
    the trigonometry chosen when called (by default by precision: in float64 the
    polynomials, so "scalar" and "scalar_poly" are then the same program)."""
    from jax import lax

    from quadhybrid import model
    from quadhybrid import trig

    if form not in FLOOR_FORMS:
        raise ValueError(f"floor form {form!r}: expected one of {FLOOR_FORMS}")
    h = jnp.asarray(dt, dtype)

    def hover(xi, p):
        v = p.vehicle
        x, xd, z, zd, th, thd = xi
        f_sum = (v.m * v.g - 4.0 * (z - 1.5) - 3.0 * zd) / trig.cos(th)
        f_diff = -(20.0 * th + 4.0 * thd + 0.2 * xd + 0.05 * x)
        return jnp.stack([(f_sum + f_diff) / 2, (f_sum - f_diff) / 2])

    def f(p, x):  # x: a (6,) vector or a tuple of six scalars, like the result
        k = model.flow_ff(x, hover(x, p), p)
        return k if form == "engine" else tuple(k[i] for i in range(6))

    def rk4(p, x):
        tm = jax.tree_util.tree_map
        k1 = f(p, x)
        k2 = f(p, tm(lambda a, b: a + h / 2 * b, x, k1))
        k3 = f(p, tm(lambda a, b: a + h / 2 * b, x, k2))
        k4 = f(p, tm(lambda a, b: a + h * b, x, k3))
        return tm(lambda a, b1, b2, b3, b4: a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4),
                  x, k1, k2, k3, k4)

    if form == "engine":
        def run(p, xi):
            return lax.scan(lambda x, _: (rk4(p, x), None), xi, None, length=n_steps)[0]

        fn = jax.jit(jax.vmap(run))
    else:
        def batch(p, xi0):
            cols = tuple(xi0[:, i] for i in range(6))
            out = lax.scan(lambda x, _: (jax.vmap(rk4)(p, x), None), cols, None,
                           length=n_steps)[0]
            return jnp.stack(out, axis=-1)

        fn = jax.jit(batch)
    # trigonometry is chosen at trace time: the polynomials, or the caller's choice
    with trig.library(False) if form == "scalar_poly" else contextlib.nullcontext():
        return fn.lower(params, xi0).compile()


LAW_FLOORS = ("ff", "tl")


def law_floor_compiled(cfg, which):
    """The floor under the engine's own controller: the nominal take-off's law `which`, "ff"
    (the FF law of eq. 17 on its reference by inversion, Sec. IV-B, in FF) or "tl" (the TL
    θ-law of Sec. V-B on the θ-only reference, eqs. 9 and 11: the tilt, in TL), with the
    sensor's reading of the state, evaluated as the engine's main path evaluates it in its
    flow: at the four RK4 stages (integrate._rk4_batch, the flow mode by mode and the
    projection onto the contact) and at the step's end (integrate._input_at, where the engine
    evaluates the guard surfaces; here it is carried, and returned, so that it is computed).
    Left out: the sample (the engine evaluates the law once more a step there, with the
    controller's update, the supervisor; here the state is held in that law), the noise (it
    enters only F̂_Z, which only the supervisor reads: none is drawn), the settle, the guard
    surfaces, the events and the metrics. cfg: a take-off sweep config; its chunk is the
    batch B. Returns (compiled fn, args, steps): fn(*args) -> (final state (B, 6), last
    input (B, 2), initial state (B, 6)) after `steps` = t_final / dt steps.

    Like the engine's chunk program (sweep._make_chunk_fn), the program builds its runs'
    inputs itself from their indices (args = (indices,)): the leaves the config does not vary
    (the vehicle, the nominal model, the design) are then constants of the program, which
    XLA folds, so that in float32 what depends on them and t alone (the TL references by
    inversion) is computed once for the batch (in float64 `probe_unbatched.py` did not see
    the folding). Given as arguments instead, every run computes them; before session 24 the
    law floors took them so (benchmarks/HISTORY.md, session 24, measures the difference).

    engine / law floor is what the hybrid machinery (the sample and its extra law
    evaluation, the supervisor, the guards, the events, the metrics) and the take-off's other
    phases cost beyond one law; law floor / bare floor, what the paper's controller costs
    beyond a hover law."""
    from jax import lax

    from quadhybrid import integrate as I
    from quadhybrid.control import FREE_FLIGHT, THETA_ONLY
    from quadhybrid.model import FF, TL, tl_state, to_com

    if which not in LAW_FLOORS:
        raise ValueError(f"law floor {which!r}: expected one of {LAW_FLOORS}")
    B = cfg.chunk
    dtype = jnp.float64 if cfg.precision == "float64" else jnp.float32
    mode, law = (FF, FREE_FLIGHT) if which == "ff" else (TL, THETA_ONLY)
    sim = I.make_config(cfg.t_final, cfg.dt, save=False)
    dt = jnp.asarray(cfg.dt, dtype)

    def run(indices):
        params, ctrl, sensor, _, xi0, _, _, _ = jax.vmap(
            lambda i: build_run_inputs(cfg, i))(indices)
        # the state the law starts from at t = 0: FF 0.3 m up, level (the lift-off's state,
        # roughly); TL on the foot P2 at θ = 0, at rest (where the tilt starts)
        if which == "ff":
            xi = xi0.at[:, 2].add(0.3)
        else:
            xi = jax.vmap(lambda x, p: tl_state(x[0], x[1], x[4], x[5], p))(xi0, params)
        modes = jnp.full((B,), mode, jnp.int32)
        cs = jax.vmap(lambda c, p, m, x: c.init(p, m, to_com(m, x, p)))(ctrl, params, modes, xi)
        cs = cs._replace(phase=jnp.full((B,), law, jnp.int32))
        live = jnp.ones((B,), bool)
        ctx = I._Ctx(params, ctrl, sensor, jnp.zeros((B,), dtype))  # no noise (see above)

        def step(carry, k):
            xi, u = carry
            t = k.astype(dtype) * dt
            xi = I._rk4_batch(sim, ctx, modes, live, t, xi, dt, u, cs, law)
            u = jax.vmap(lambda c, m, x, u, s: I._input_at(sim, c, t + dt, m, x, u, s, law),
                         in_axes=(I._CTX_AXES, 0, 0, 0, 0))(ctx, modes, xi, u, cs)
            return (xi, u), None

        u0 = jax.vmap(lambda p: jnp.full((2,), 0.5 * p.vehicle.m * p.vehicle.g, dtype))(params)
        end, u_end = lax.scan(step, (xi, u0), jnp.arange(sim.n_steps, dtype=jnp.int32))[0]
        return end, u_end, xi

    args = (jnp.arange(B, dtype=jnp.int32),)
    return jax.jit(run).lower(*args).compile(), args, sim.n_steps
