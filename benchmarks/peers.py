"""The engine against its peers on the same noisy closed loop (the nominal take-off sweep),
same dt, same inputs (parameters and the exact force-sensor noise), same metrics, in one
process: (a) scipy solve_ivp per run in a Python loop, integrating between noise samples with
events and resets; (b) numpy vectorised over runs (hand-written fixed-step RK4); (c) diffrax,
vmapped, with its events and a restart loop. Agreement is checked first (mode sequences
equal, tube errors within tolerance), then runs/s are compared.

    python benchmarks/peers.py [--precision float64] [--batch 1024] [--scipy-runs 4]
                               [--diffrax-batch 256] [--repeats 3] [--devices 1]

Prints JSON lines: the machine, one agreement line per peer, one timing line per runner, and
the ratios engine runs/s / peer runs/s.

The engine, numpy and diffrax are timed in turns (`_common.in_turns`: every round calls each
once, the order rotated), and a speed-up over numpy or diffrax is the median of the rounds'
ratios (`speedup_paired_*` in the peer's line, with the min and max): this shared machine's
speed drifts over the minutes a table takes, which timing the runners one after the other
put into their ratio (session 29's float32 table: the engine's row ran at 4.26 M run-steps/s
where the throughput table had given 5.45-5.55 M minutes before).

In float32 the peers' agreement with the engine is not the whole question: a run whose
supervisor latches on a slowly rising, noisy F̂_Z can latch a few samples apart under two
float32 roundings of the same loop (the report's notes), so two float32 runners can differ by
more than either differs from the truth on most runs. So float32 also measures each runner
against the float64 solution of the same runs (the numpy port in float64 on the same inputs,
with float32's guard tolerances, the model the float32 runners simulate; the float64 table
checks the port against the float64 engine): one `accuracy_f64` line per runner, the numbers
"matched accuracy" is judged by (`make_report.as_accurate`; `--no-f64-reference` skips it).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--precision", default="float64", choices=["float32", "float64"],
                    help="precision of the engine and of every peer")
    ap.add_argument("--batch", type=int, default=1024,
                    help="runs of the engine and of the numpy port")
    ap.add_argument("--scipy-runs", type=int, default=4,
                    help="runs of the per-run scipy loop (its first runs of the batch)")
    ap.add_argument("--diffrax-batch", type=int, default=256,
                    help="runs of the vmapped diffrax peer")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed rounds after one untimed one, each calling the engine, numpy"
                         " and diffrax once, in turns (medians quoted; scipy's loop is timed"
                         " once, without one)")
    ap.add_argument("--scipy-rtol", type=float, default=1e-10,
                    help="solve_ivp's rtol (atol = rtol / 100)")
    ap.add_argument("--devices", type=int, default=1,
                    help="host CPU devices for the engine (the peers run on one core)")
    ap.add_argument("--t-final", type=float, default=2.0,
                    help="simulated seconds per run")
    ap.add_argument("--skip", nargs="*", default=[], choices=["scipy", "numpy", "diffrax"],
                    help="peers not to run")
    ap.add_argument("--no-f64-reference", action="store_true",
                    help="float32: skip measuring each runner against the float64 solution")
    args = ap.parse_args()
    import jax

    from quadhybrid.devices import configure

    configure(args.devices)  # as the CLI: this many CPU devices, no FMA contraction
    import _common as c
    import numpy as np
    import peer_numpy

    c.emit({"bench": "machine", **c.machine()})
    B = args.batch
    n_dev = len(jax.local_devices())
    cfg = c.takeoff_config(B, args.precision, t_final=args.t_final)
    n_steps = int(round(cfg.t_final / cfg.dt))
    inp = c.run_inputs(cfg, range(B))
    from quadhybrid.sweep import make_chunk_fn

    fn, _ = make_chunk_fn(cfg, n_dev)
    idx, u = c.chunk_args(cfg)
    compiled, t_compile = c.compile_timed(fn, idx, u)
    np_dtype = np.float64 if args.precision == "float64" else np.float32
    # The vectorised runners, timed in turns (`_common.in_turns`): each speed-up is the median
    # of the per-round ratios, so that the machine's drift over the minutes they take is in
    # neither runner's favour.
    calls = {"engine": lambda: jax.block_until_ready(compiled(idx, u))}
    runs = {"engine": B}
    if "numpy" not in args.skip:
        calls["numpy"] = lambda: peer_numpy.run_numpy(inp, cfg.dt, n_steps, dtype=np_dtype)
        runs["numpy"] = B
    if "diffrax" not in args.skip:
        import peer_diffrax

        Bd = min(args.diffrax_batch, B)
        sub = {key: (v[:Bd] if hasattr(v, "shape") and v.shape[:1] == (B,) else v)
               for key, v in inp.items()}
        dfn = peer_diffrax.make_diffrax(cfg)
        dargs = peer_diffrax.diffrax_inputs(sub, args.precision)
        t0 = time.perf_counter()
        dc = dfn.lower(*dargs).compile()
        dcomp = time.perf_counter() - t0
        calls["diffrax"] = (lambda: jax.block_until_ready(dc(*dargs))) \
            if args.precision == "float64" \
            else (lambda: jax.block_until_ready(peer_diffrax._X64Off(dc)(*dargs)))
        runs["diffrax"] = Bd
    timed = c.in_turns(calls, args.repeats, warmup=1)

    def spread(name):
        ts = timed[name][0]
        med = statistics.median(ts)
        return med, {"run_s_median": round(med, 4), "run_s_min": round(min(ts), 4),
                     "run_s_max": round(max(ts), 4), "runs_per_s": round(runs[name] / med, 2),
                     "run_steps_per_s": round(runs[name] * n_steps / med)}

    def paired(name):
        r = c.paired_ratios(timed["engine"][0], B, timed[name][0], runs[name])
        return {"speedup_paired_median": round(statistics.median(r), 3),
                "speedup_paired_min": round(min(r), 3), "speedup_paired_max": round(max(r), 3)}

    med, row = spread("engine")
    out = timed["engine"][1]
    ref = c.engine_metrics(out)
    rates = {"engine": B / med}
    c.emit({"bench": "peers", "runner": "engine", "precision": args.precision, "runs": B,
            "devices": n_dev, "compile_s": round(t_compile, 2), "rounds": args.repeats, **row})
    # Tolerances: the peers share the engine's arithmetic up to library trig and event
    # localisation, so float64 tube errors agree to ~1e-12 (numpy), ~1e-8 (scipy's RK45 at
    # rtol 1e-10 vs RK4 at dt), float32 to ~1e-6.
    tol = {"numpy": 1e-9 if args.precision == "float64" else 1e-4, "scipy": 1e-6,
           "diffrax": 1e-6 if args.precision == "float64" else 1e-4}

    metrics = {"engine": (ref, range(B))}  # each runner's metrics, for the float64 check

    def agree(name, peer, idx_runs):
        metrics[name] = (peer, idx_runs)
        a = peer_numpy.compare(ref, peer, idx_runs, tol[name])
        a["ok"] = peer_numpy.agrees(a, tol[name])
        a["tolerance"] = tol[name]
        c.emit({"bench": "agreement", "runner": name, **a})
        return a["ok"]

    if "numpy" in calls:
        ok = agree("numpy", timed["numpy"][1], range(B))
        med_n, row = spread("numpy")
        rates["numpy"] = B / med_n
        c.emit({"bench": "peers", "runner": "numpy", "precision": args.precision, "runs": B,
                **row, **paired("numpy"), "agrees": ok})
    if "scipy" not in args.skip:
        k = args.scipy_runs
        sub = {key: (v[:k] if hasattr(v, "shape") and v.shape[:1] == (B,) else v)
               for key, v in inp.items()}
        t0 = time.perf_counter()
        res = peer_numpy.run_scipy(sub, cfg.dt, n_steps, rtol=args.scipy_rtol,
                                   atol=args.scipy_rtol / 100)
        ts = time.perf_counter() - t0
        ok = agree("scipy", res, range(k))
        rates["scipy"] = k / ts
        # scipy's own share: the time inside solve_ivp less its callbacks (this port's numpy
        # code at one run). A loop whose own code cost nothing would still take that long, so
        # engine / (k / own) is a lower bound on the ratio for any user code around solve_ivp.
        own = res["solve_ivp_s"] - res["callbacks_s"]
        rates["scipy_machinery"] = k / own
        c.emit({"bench": "peers", "runner": "scipy", "precision": "float64", "runs": k,
                "rtol": args.scipy_rtol, "run_s": round(ts, 2),
                "runs_per_s": round(k / ts, 6), "nfev": res["nfev"],
                "solve_ivp_s": round(res["solve_ivp_s"], 4),
                "callbacks_s": round(res["callbacks_s"], 4),
                "solve_ivp_own_s": round(own, 4), "agrees": ok})
    if "diffrax" in calls:
        ok = agree("diffrax", peer_diffrax.diffrax_metrics(timed["diffrax"][1]), range(Bd))
        med_d, row = spread("diffrax")
        rates["diffrax"] = Bd / med_d
        c.emit({"bench": "peers", "runner": "diffrax", "precision": args.precision, "runs": Bd,
                "compile_s": round(dcomp, 2), **row, **paired("diffrax"), "agrees": ok})
    if args.precision == "float32" and not args.no_f64_reference:
        # The float64 solution of the same runs (their float32 inputs, exactly widened), by the
        # numpy port; every float32 runner against it, at the float32 tolerance.
        # The engine is measured on each peer's runs too (a peer may run the first few only).
        # The float32 model's guards: their rounding tolerances are float32's (a torque
        # within 64 eps m g ℓ lifts no foot), as accuracy.py's scipy reference takes them.
        truth = peer_numpy.run_numpy(inp, cfg.dt, n_steps, dtype=np.float64,
                                     guard_eps=float(np.finfo(np.float32).eps))
        sizes = sorted({len(i) for name, (_, i) in metrics.items() if name != "scipy"})
        rows = [("engine", ref, range(n)) for n in sizes] + [
            (name, m, i) for name, (m, i) in metrics.items() if name not in ("engine", "scipy")]
        for name, m, idx_runs in rows:  # scipy: a float64 runner, not measured here
            m = m if len(m["seq"]) == len(idx_runs) else {
                "seq": m["seq"][:len(idx_runs)], "t": m["t"][:len(idx_runs)],
                "err_max": m["err_max"][:len(idx_runs)], "status": m["status"][:len(idx_runs)]}
            a = peer_numpy.compare(truth, m, idx_runs, tol["numpy"])
            c.emit({"bench": "accuracy_f64", "runner": name, "tolerance": tol["numpy"], **a})
    c.emit({"bench": "ratios", "precision": args.precision,
            **{f"engine_over_{k}": paired(k)["speedup_paired_median"] if k in calls else
               round(rates["engine"] / v, 3) for k, v in rates.items() if k != "engine"}})


if __name__ == "__main__":
    main()
