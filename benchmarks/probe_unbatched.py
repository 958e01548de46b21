"""A probe: what the tilt's law costs with the parameters a sweep does not vary held once for
the batch, instead of once per run.

    python benchmarks/probe_unbatched.py [--precision float32] [--batch 2048] [--t-final 1.0]
                                         [--repeats 8]

A sweep holds every leaf of the parameters and of the controller as a (B,) array, also those
its config does not vary (the vehicle, the nominal model, the controller's design), so that
under `vmap` everything that depends on them is computed for every run. The take-off's TL
references by inversion (θ*(t) and what eqs. 9-11 make of it) depend only on t and those
leaves. This probe builds the tilt's law floor (`_common.law_floor_compiled(cfg, "tl")`'s
rollout: the θ-only law with the sensor's reading of the state at the four RK4 stages and the
step's end, TL's flow, the projection onto the contact) twice: with the leaves batched, as
the engine has them, and with the unvaried ones unbatched (`in_axes=None`), so that XLA
computes what depends only on t and them once per stage. It checks that the two give the
same bits, then calls them in turns. Prints JSON lines (machine first): one `unbatched`
line per form and a `unbatched_ratio` line (batched / unbatched: above 1, unbatched is
faster). The engine itself is not changed by this probe.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from compare_revisions import add_chunk_arguments, check_chunk_arguments  # noqa: E402


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_chunk_arguments(ap, t_final=1.0, timed="timed calls of each form")
    args = ap.parse_args()
    check_chunk_arguments(args, "probe_unbatched.py")

    from quadhybrid import devices
    devices.configure(1)
    import _common  # noqa: E402  (after the device count is set)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax import lax

    from quadhybrid import integrate as I
    from quadhybrid import model
    from quadhybrid.control import THETA_ONLY
    from quadhybrid.model import TL, tl_state, to_com
    from quadhybrid.params import Params
    from quadhybrid.sweep import build_run_inputs

    B = args.batch
    cfg = _common.takeoff_config(B, precision=args.precision, t_final=args.t_final)
    dtype = jnp.float64 if args.precision == "float64" else jnp.float32
    params, ctrl, sensor, _, xi0, _, _, _ = jax.vmap(lambda i: build_run_inputs(cfg, i))(
        jnp.arange(B, dtype=jnp.int32))
    for leaf in jax.tree_util.tree_leaves((params.vehicle, params.nominal, ctrl)):
        if not np.all(np.asarray(leaf) == np.asarray(leaf)[:1]):
            raise SystemExit("probe_unbatched.py: the take-off config varies a vehicle, "
                             "nominal or design leaf; the probe holds them unbatched")
    xi0 = jax.vmap(lambda x, p: tl_state(x[0], x[1], x[4], x[5], p))(xi0, params)
    sim = I.make_config(cfg.t_final, cfg.dt, save=False)
    dt = jnp.asarray(cfg.dt, dtype)
    law, modes = THETA_ONLY, jnp.full((B,), TL, jnp.int32)
    cs = jax.vmap(lambda c, p, m, x: c.init(p, m, to_com(m, x, p)))(ctrl, params, modes, xi0)
    cs = cs._replace(phase=jnp.full((B,), law, jnp.int32))

    def make(unbatched):
        if unbatched:  # the unvaried leaves once (run 0's: all runs hold the same)
            p_axes = Params(vehicle=None, env=0, nominal=None)
            ctx_axes = I._Ctx(params=p_axes, controller=None, sensor=0, draw=0)
            first = lambda tree: jax.tree.map(lambda a: a[0], tree)  # noqa: E731
            p_in = Params(first(params.vehicle), params.env, first(params.nominal))
            c_in = first(ctrl)
        else:
            p_axes, ctx_axes, p_in, c_in = 0, I._CTX_AXES, params, ctrl

        def run(p, c, sens, xi, cs):
            ctx = I._Ctx(p, c, sens, jnp.zeros((B,), dtype))  # no noise: the law reads none
            law_of = jax.vmap(lambda cx, tt, m, x, u, s: I._output(cx, tt, m, x, u, s, law),
                              in_axes=(ctx_axes, None, 0, 0, 0, 0))

            def step(carry, k):
                xi, u = carry
                t = k.astype(dtype) * dt

                def f(tt, x):
                    uu = law_of(ctx, tt, modes, x, u, cs)
                    return jax.vmap(model.flow_tl, in_axes=(0, 0, p_axes))(x, uu, p)

                xi = jax.vmap(I._project, in_axes=(0, 0, p_axes))(
                    modes, I._rk4_stages(f, t, xi, dt), p)
                return (xi, law_of(ctx, t + dt, modes, xi, u, cs)), None

            u0 = jnp.full((B, 2), 0.5 * 9.81, dtype)
            return lax.scan(step, (xi, u0), jnp.arange(sim.n_steps, dtype=jnp.int32))[0]

        call_args = (p_in, c_in, sensor, xi0, cs)
        t0 = time.perf_counter()
        fn = jax.jit(run).lower(*call_args).compile()
        return fn, call_args, time.perf_counter() - t0

    _common.emit(_common.machine())
    forms = {name: make(name == "unbatched") for name in ("batched", "unbatched")}
    outs = {name: jax.block_until_ready(fn(*a)) for name, (fn, a, _) in forms.items()}
    same = all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(
        jax.tree_util.tree_leaves(outs["batched"]), jax.tree_util.tree_leaves(outs["unbatched"])))
    times = {name: [] for name in forms}
    for _ in range(args.repeats):
        for name, (fn, a, _) in forms.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*a))
            times[name].append(time.perf_counter() - t0)
    for name, (_, _, compile_s) in forms.items():
        t = times[name]
        _common.emit({"bench": "unbatched", "form": name, "precision": args.precision,
                      "batch": B, "t_final": args.t_final, "compile_s": compile_s,
                      "min_s": min(t), "median_s": statistics.median(t), "max_s": max(t),
                      "run_steps_per_s_at_min": B * sim.n_steps / min(t)})
    tb, tu = times["batched"], times["unbatched"]
    _common.emit({"bench": "unbatched_ratio", "precision": args.precision, "batch": B,
                  "same_bits": same, "min_ratio": min(tb) / min(tu),
                  "median_ratio": statistics.median(tb) / statistics.median(tu)})


if __name__ == "__main__":
    main()
