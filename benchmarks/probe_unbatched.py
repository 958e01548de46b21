"""A probe: what the tilt's law costs with the parameters a sweep does not vary given to the
program as (B,) arguments, held once for the batch, or built inside the program as the
engine's chunk builds them.

    python benchmarks/probe_unbatched.py [--precision float32] [--batch 2048] [--t-final 1.0]
                                         [--repeats 8]

The take-off's TL references by inversion (θ*(t) and what eqs. 9-11 make of it) depend only on
t and on leaves of the parameters and of the controller that the nominal take-off sweep does
not vary (the vehicle, the nominal model, the design). This probe builds the tilt's law floor
(the θ-only law with the sensor's reading of the state at the four RK4 stages and the step's
end, TL's flow, the projection onto the contact) in three forms:
- "batched": every leaf a (B,) argument of the program, so under `vmap` every run computes
  what depends on those leaves and t (the law floors took their inputs so before session 24);
- "unbatched": the unvaried leaves given once (`in_axes=None`), so that it is computed once
  for the batch;
- "in_program": the program builds its runs' inputs from their indices
  (`sweep.build_run_inputs`, as `sweep._make_chunk_fn` does): the unvaried leaves are then
  constants of the program, and XLA folds them.
The rollout is the law floor's arithmetic, not its program: TL's flow and the projection are
called directly (the law floor's `_flow_by_mode` and `_project_batch` put each mode under a
batch-level condition, all in TL here) and the first input is 0.5 × 9.81 N a rotor (the law
floor's 0.5 m g: m = 1 kg). It checks that "unbatched" gives "batched"'s bits (the same
arithmetic) and reports how far "in_program"'s final state is from "batched"'s, then calls the
three in turns. Prints JSON lines (machine first): one `unbatched` line per form and an
`unbatched_ratio` line (batched / unbatched and batched / in_program: above 1, the other form
is faster; in_program / unbatched: near 1 when the engine's form already computes the
references once).
"in_program"'s bits may differ in the last places: XLA folds the constants with its own
arithmetic. The engine is not changed by this probe.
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

    def make(form):  # "batched", "unbatched" or "in_program" (module docstring)
        if form == "unbatched":  # the unvaried leaves once (run 0's: all runs hold the same)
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

        def built(indices, sens, xi, cs):  # the engine's form: the inputs built in here
            p, c = jax.vmap(lambda i: build_run_inputs(cfg, i))(indices)[:2]
            return run(p, c, sens, xi, cs)

        if form == "in_program":
            target, call_args = built, (jnp.arange(B, dtype=jnp.int32), sensor, xi0, cs)
        else:
            target, call_args = run, (p_in, c_in, sensor, xi0, cs)
        t0 = time.perf_counter()
        fn = jax.jit(target).lower(*call_args).compile()
        return fn, call_args, time.perf_counter() - t0

    _common.emit(_common.machine())
    forms = {name: make(name) for name in ("batched", "unbatched", "in_program")}
    outs = {name: jax.block_until_ready(fn(*a)) for name, (fn, a, _) in forms.items()}
    same = all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(
        jax.tree_util.tree_leaves(outs["batched"]), jax.tree_util.tree_leaves(outs["unbatched"])))
    # in_program folds the constants with XLA's own arithmetic: the same rollout to rounding
    # (a wrong form would be off by the law's whole effect, θ of order 0.1 rad)
    dev = max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(
        jax.tree_util.tree_leaves(outs["batched"]),
        jax.tree_util.tree_leaves(outs["in_program"])))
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
    med = {name: statistics.median(t) for name, t in times.items()}
    low = {name: min(t) for name, t in times.items()}
    _common.emit({"bench": "unbatched_ratio", "precision": args.precision, "batch": B,
                  "unbatched_same_bits": same, "in_program_max_abs_dev": dev,
                  "batched_over_unbatched_min": low["batched"] / low["unbatched"],
                  "batched_over_unbatched_median": med["batched"] / med["unbatched"],
                  "batched_over_in_program_median": med["batched"] / med["in_program"],
                  "in_program_over_unbatched_median": med["in_program"] / med["unbatched"]})


if __name__ == "__main__":
    main()
