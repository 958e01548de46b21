"""A probe: the engine under each trigonometry choice (trig.use_library), in one process.

    python benchmarks/probe_trig.py [--precision float64] [--batch 2048] [--t-final 2.0]
                                    [--choices library poly] [--law-floors tl ff]
                                    [--rounds 5]

For each choice in --choices ("library": XLA's sin, cos, exp, atan2; "poly": trig's
polynomials), after jax.clear_caches() so that nothing traced under another choice is reused,
it compiles the nominal take-off chunk (one device) and, with --law-floors, the law floors
(`_common.law_floor_compiled`) under that choice. Then it calls them all in turns
(`_common.in_turns`, --rounds timed rounds after one untimed), so each speed-up over the first
choice is the median of the rounds' ratios. Prints JSON lines: the machine, one line per
program (compile [s], ns per run-step median and min–max, speed-up over the first choice's
program of the same kind median and min–max), and for the engine chunks whether the choices
give the same transitions and status, with the largest difference of the tube errors.

Session 34 (benchmarks/HISTORY.md) chose trig's default by precision from it: the
polynomials in float64, the library's in float32.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _common as c  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

from quadhybrid import trig  # noqa: E402

CHOICES = {"library": True, "poly": False}


def same_engine_results(a, b):
    """(transitions and status equal, largest |Δ err_max|) of two engine chunks' outputs."""
    same = all(np.array_equal(np.asarray(a[k]), np.asarray(b[k]))
               for k in ("tr_from", "tr_to", "tr_count", "status"))
    return same, float(np.max(np.abs(np.asarray(a["err_max"], np.float64)
                                     - np.asarray(b["err_max"], np.float64))))


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--precision", default="float64", choices=["float32", "float64"])
    ap.add_argument("--batch", type=int, default=2048, help="runs of the chunk")
    ap.add_argument("--t-final", type=float, default=2.0, help="horizon [s]")
    ap.add_argument("--choices", nargs="+", default=list(CHOICES), choices=list(CHOICES))
    ap.add_argument("--law-floors", nargs="*", default=[], choices=list(c.LAW_FLOORS))
    ap.add_argument("--rounds", type=int, default=5, help="timed rounds in turns")
    args = ap.parse_args()
    if args.batch <= 0 or args.rounds <= 0 or not args.t_final > 0:
        raise SystemExit(f"probe_trig.py: --batch {args.batch}, --rounds {args.rounds} and "
                         f"--t-final {args.t_final} must be positive")
    from quadhybrid.devices import configure

    configure(1)  # as the CLI compiles (no FMA contraction), one device; before any is made
    if len(set(args.choices)) != len(args.choices):
        raise SystemExit(f"probe_trig.py: --choices {args.choices} names one twice")
    c.emit({"bench": "machine", **c.machine()})
    cfg = c.takeoff_config(args.batch, args.precision, t_final=args.t_final)
    calls, info = {}, {}
    for choice in args.choices:
        jax.clear_caches()  # jax.jit's caches do not see the choice (trig.jit)
        with trig.library(CHOICES[choice]):
            fn, sim, seconds = c.engine(cfg)
            progs = {"engine": (fn, c.chunk_args(cfg), sim.n_steps, seconds)}
            for which in args.law_floors:
                lf, largs, steps = c.law_floor_compiled(cfg, which)
                progs[f"law_floor_{which}"] = (lf, largs, steps, None)
        for kind, (f, a, steps, secs) in progs.items():
            name = f"{kind}/{choice}"
            calls[name] = lambda f=f, a=a: jax.block_until_ready(f(*a))
            info[name] = (kind, choice, steps, secs)
    res = c.in_turns(calls, repeats=args.rounds, warmup=1)
    first = args.choices[0]
    for name, (ts, _) in res.items():
        kind, choice, steps, secs = info[name]
        ratios = c.paired_ratios(ts, 1, res[f"{kind}/{first}"][0], 1)
        ns = [1e9 * t / (args.batch * steps) for t in ts]
        row = {"bench": "probe_trig", "program": kind, "choice": choice,
               "precision": args.precision, "batch": args.batch, "steps": steps,
               "rounds": args.rounds,
               "ns_per_run_step": statistics.median(ns), "ns_min": min(ns), "ns_max": max(ns),
               f"speedup_over_{first}": statistics.median(ratios),
               "speedup_min": min(ratios), "speedup_max": max(ratios)}
        if secs is not None:
            row["compile_s"] = secs
        if kind == "engine" and choice != first:
            row["same_transitions"], row["max_err_diff"] = same_engine_results(
                res[f"engine/{first}"][1], res[name][1])
        c.emit(row)


if __name__ == "__main__":
    main()
