"""What a step of the take-off chunk costs along the maneuver, stretch by stretch, beside the
floors under its own laws.

    python benchmarks/stretches.py [--precision float32] [--batch 2048] [--devices 1]
                                   [--ends 0.008 0.5 1.0 1.5 2.0] [--repeats 5]

A profile (profile_step.py) holds only the chunk's first steps, and the take-off's steps
differ along it: the tilt in TL under the θ-only law (with, at 0.0115 s, the one step where
every run crosses F_τ = 0 at once), the lift-offs (the runs of a batch leave the ground over
a few hundred steps around 1.1 s: two laws, two modes and an event on most steps), then free
flight under the FF law. This compiles the nominal take-off chunk once for each end time in
--ends (as throughput.py: the same program but for its step count) and times each (medians
over --repeats calls). A stretch's cost is the difference of two consecutive chunks' times,
per step and per run-step: the steps the shorter chunk runs are the same steps of the longer
one (the same runs, the same noise), and a chunk's fixed cost (its launch, the set-up, the
metrics' final reduction) cancels, except in the first stretch, which holds it (the default
first end, 8 ms, comes before the float32 tilt at 11.5 ms; float64's tilt is at 15 µs, in
it). A chunk's last block of 64 steps also runs the steps past its end as skipped steps (a
condition each, a few µs), which the differences count in. On one device it also times the
floors under the take-off's FF and
TL-tilt laws (`_common.law_floor_compiled`, as throughput.py --law-floors) at the same batch,
so the engine's steady stretches can be read against the law they run.

Prints JSON lines (machine first): one `stretch_chunk` line per end time (its compile and run
times), one `stretch` line per stretch [start, end) with µs per step, ns per run-step and the
transitions in it (tilts LL → TL and lift-offs TL → FF, among the first max_transitions of
each run, and the runs whose supervisor latched the FF law), and one `stretch_law_floor` line
per law floor with ns per run-step.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main():
    from profile_step import takeoff_chunk

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--batch", type=int, default=2048, help="runs per chunk")
    ap.add_argument("--devices", type=int, default=1,
                    help="host CPU devices the chunk is sharded over")
    ap.add_argument("--ends", type=float, nargs="+", default=[0.008, 0.5, 1.0, 1.5, 2.0],
                    help="end times of the chunks [s], increasing; the stretches lie between")
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per chunk")
    args = ap.parse_args()
    ends = args.ends
    if (args.batch <= 0 or args.devices <= 0 or args.repeats <= 0 or not ends
            or any(e <= 0 for e in ends) or any(b <= a for a, b in zip(ends, ends[1:]))):
        raise SystemExit("stretches.py: --batch, --devices and --repeats must be positive and "
                         f"--ends positive and increasing, got {args.batch}, {args.devices}, "
                         f"{args.repeats}, {ends}")
    import jax
    import numpy as np

    from quadhybrid.model import FF, LL, TL

    # the devices, the machine line and the first chunk; then the same chunk at each end time
    c, fn, sim, idx, u = takeoff_chunk(args.precision, args.batch, args.devices, ends[0])
    n_dev = len(jax.local_devices())
    B = idx.shape[0]
    times = []
    for end in ends:
        if end != ends[0]:
            fn, sim = c.make_chunk_fn(c.takeoff_config(B, args.precision, t_final=end), n_dev)
        t0 = time.perf_counter()
        compiled = fn.lower(idx, u).compile()
        t_compile = time.perf_counter() - t0
        med, lo, hi, out = c.timed(lambda: jax.block_until_ready(compiled(idx, u)),
                                   args.repeats, warmup=1)
        times.append((sim.n_steps, med))
        c.emit({"bench": "stretch_chunk", "precision": args.precision, "batch": B,
                "devices": n_dev, "t_final": end, "steps": sim.n_steps,
                "compile_s": round(t_compile, 2), "run_s_median": round(med, 4),
                "run_s_min": round(lo, 4), "run_s_max": round(hi, 4)})
    # what happens in each stretch, from the longest chunk's transitions and latch times: the
    # tilts (LL -> TL), the lift-offs (TL -> FF) and the supervisor's latches of the FF law
    out = jax.device_get(out)
    tr_t, tr_from, tr_to = (np.asarray(out[k]) for k in ("tr_t", "tr_from", "tr_to"))
    kept = np.arange(tr_t.shape[1])[None, :] < np.asarray(out["tr_count"])[:, None]
    t_latch = np.asarray(out["t_latch"])

    def count(lo, hi, frm=None, to=None):
        if frm is None:
            return int(np.sum((t_latch >= lo) & (t_latch < hi)))
        return int(np.sum(kept & (tr_from == frm) & (tr_to == to) & (tr_t >= lo) & (tr_t < hi)))

    prev_steps, prev_s, start = 0, 0.0, 0.0
    for end, (steps, s) in zip(ends, times):
        n = steps - prev_steps
        c.emit({"bench": "stretch", "precision": args.precision, "batch": B, "devices": n_dev,
                "start": start, "end": end, "steps": n,
                "us_per_step": round((s - prev_s) / n * 1e6, 1),
                "ns_per_run_step": round((s - prev_s) / (n * B) * 1e9, 1),
                "tilts": count(start, end, LL, TL), "lift_offs": count(start, end, TL, FF),
                "ff_latches": count(start, end), "holds_fixed_cost": start == 0.0})
        prev_steps, prev_s, start = steps, s, end
    if n_dev == 1:
        cfg = c.takeoff_config(B, args.precision, t_final=ends[-1])
        for which in c.LAW_FLOORS:
            lf, largs, lsteps = c.law_floor_compiled(cfg, which)
            med, lo, hi, _ = c.timed(lambda: jax.block_until_ready(lf(*largs)), args.repeats,
                                     warmup=1)
            c.emit({"bench": "stretch_law_floor", "precision": args.precision, "batch": B,
                    "law": which, "steps": lsteps,
                    "ns_per_run_step": round(med / (lsteps * B) * 1e9, 1)})


if __name__ == "__main__":
    main()
