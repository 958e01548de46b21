"""Accuracy versus cost: what the default dt and the event-localisation settings buy.

    python benchmarks/accuracy.py [--dts 0.004 0.002 0.001 0.0005] [--runs 2] [--batch 256]
                                  [--event-iters 1 2 4 8 12]

(a) Event localisation: the open-loop level drop with linear drag has a closed-form
    touchdown time (brentq on the exact z(t), 1e-15); the engine's touchdown time error as dt
    varies, float64 and float32; and at the default dt (1 ms), as the event localisation's
    safeguarded Illinois iterations before its final Newton step (SimConfig.event_iters,
    default 12) vary.
(b) The closed loop: the noise-free nominal take-off (the sweep's program, all metrics)
    against a tight scipy reference (benchmarks/peer_numpy.run_scipy: RK45 at rtol 1e-10
    between samples, guards as events, their rounding tolerances those of the engine's
    precision): max tube error per component and the transition times, as dt (= the sample
    period) varies; with the engine's run-steps/s at that dt.
Prints JSON lines.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def drop_touchdown(z0, thrust, p):
    from scipy.optimize import brentq

    m, g = float(p.vehicle.m), float(p.vehicle.g)
    lam_z = float(p.env.lam_z)
    v_inf = (thrust - m * g) / lam_z
    z_landed = float(p.env.beta) + float(p.vehicle.ell) * math.sin(float(p.vehicle.gamma))
    z = lambda t: z0 + v_inf * t - v_inf * (m / lam_z) * (1 - math.exp(-lam_z * t / m))  # noqa
    return brentq(lambda t: z(t) - z_landed, 0.0, 10.0, xtol=1e-15, rtol=1e-15)


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dts", type=float, nargs="+", default=[0.004, 0.002, 0.001, 0.0005],
                    help="step sizes (and sample periods) [s]")
    ap.add_argument("--runs", type=int, default=2, help="closed-loop runs against scipy")
    ap.add_argument("--batch", type=int, default=256, help="batch for the engine's timing")
    ap.add_argument("--precision", nargs="+", default=["float64", "float32"],
                    choices=["float32", "float64"],
                    help="engine precisions (the scipy reference is float64)")
    ap.add_argument("--event-iters", type=int, nargs="*", default=[1, 2, 4, 8, 12],
                    help="event_iters settings for the drop's touchdown at dt = 1 ms")
    ap.add_argument("--skip-closed-loop", action="store_true",
                    help="only the open-loop drop (a)")
    args = ap.parse_args()
    from quadhybrid.devices import configure

    configure(1)  # as the CLI compiles (no FMA contraction: the sweeps' bits), one device
    import _common as c
    import jax
    import jax.numpy as jnp
    import numpy as np

    import quadhybrid as qh

    c.emit({"bench": "machine", **c.machine()})
    for precision in args.precision:
        dtype = jnp.float64 if precision == "float64" else jnp.float32
        p = qh.paper_params(dtype)
        z0, thrust = 1.6, 0.4 * float(p.vehicle.m) * float(p.vehicle.g)
        t_ref = drop_touchdown(z0, thrust, p)
        def touchdown(dt, **options):
            """The drop's engine touchdown time against the closed form: a row's fields."""
            tr = qh.simulate(p, qh.FF, jnp.asarray([0, 0.3, z0, 0, 0, 0], dtype),
                             qh.constant_input(thrust / 2, thrust / 2, dtype), 1.0, dt,
                             **options)
            t_c = float(tr.transitions.t[0])
            return {"precision": precision, "dt": dt, **options, "t_touchdown": t_c,
                    "t_reference": t_ref, "abs_error_s": abs(t_c - t_ref)}

        for dt in args.dts:
            c.emit({"bench": "accuracy_event", **touchdown(dt)})
        for iters in args.event_iters:
            c.emit({"bench": "accuracy_event_iters", **touchdown(0.001, event_iters=iters)})
    if args.skip_closed_loop:
        return
    import peer_numpy

    for precision in args.precision:
        dtype = jnp.float64 if precision == "float64" else jnp.float32
        for dt in args.dts:
            cfg = c.takeoff_config(args.batch, precision, dt=dt).replace()
            from quadhybrid.config import Axis

            cfg = __import__("dataclasses").replace(cfg, axes=tuple(
                Axis(a.name, "fixed", values=(0.0,)) if a.name == "noise_uniform" else a
                for a in cfg.axes))
            n_steps = int(round(cfg.t_final / dt))
            inp = c.run_inputs(cfg, range(args.runs))
            t0 = time.perf_counter()
            # the guards' rounding tolerances of the engine's precision (run_scipy's docstring)
            ref = peer_numpy.run_scipy(inp, dt, n_steps, guard_eps=float(jnp.finfo(dtype).eps))
            t_scipy = time.perf_counter() - t0
            compiled, sim, t_compile = c.engine(cfg)
            idx = jnp.arange(args.batch, dtype=jnp.int32)
            u = jnp.zeros((args.batch, 0), dtype)
            med, _, _, out = c.timed(lambda: jax.block_until_ready(compiled(idx, u)), 2,
                                     warmup=1)
            eng = c.engine_metrics(out)
            a = peer_numpy.compare(eng, ref, range(args.runs))
            err_rel = (np.abs(eng["err_max"][:args.runs] - ref["err_max"])
                       / np.abs(ref["err_max"])).max(axis=0)
            c.emit({"bench": "accuracy_closed_loop", "precision": precision, "dt": dt,
                    "runs": args.runs, "same_sequence": a["same_sequence"],
                    "max_dt_transition": a["max_dt_by_kind"],
                    "max_abs_err_diff": a["max_derr"],
                    "max_rel_err_diff": dict(zip(("x", "z", "theta"), err_rel.tolist())),
                    "err_max_reference": ref["err_max"][0].tolist(),
                    "engine_run_steps_per_s": round(args.batch * n_steps / med),
                    "engine_compile_s": round(t_compile, 1),
                    "scipy_s_per_run": round(t_scipy / args.runs, 2)})


if __name__ == "__main__":
    main()
