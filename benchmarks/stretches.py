"""What a step of the take-off chunk costs along the maneuver, stretch by stretch, beside the
floors under its own laws.

    python benchmarks/stretches.py [--precision float32] [--batch 2048] [--devices 1]
                                   [--ends 0.008 0.5 1.0 1.5 2.0] [--repeats 9]

A profile (profile_step.py) holds only the chunk's first steps, and the take-off's steps
differ along it: the tilt in TL under the θ-only law (with, at 0.0115 s, the one step where
every run crosses F_τ = 0 at once), the lift-offs (the runs of a batch leave the ground over
a few hundred steps around 1.1 s: two laws, two modes and an event on most steps), then free
flight under the FF law. This compiles the nominal take-off chunk once for each end time in
--ends (as throughput.py: the same program but for its step count), then calls every chunk in
turns, --repeats rounds (`_common.in_turns`). A stretch's cost is the difference of two
consecutive chunks' times within one round, per step and per run-step, its median over the
rounds given with their min and max: the steps the shorter chunk runs are the same steps of
the longer one (the same runs, the same noise), and a chunk's fixed cost (its launch, the
set-up, the metrics' final reduction) cancels, except in the first stretch, which holds it
(the default first end, 8 ms, comes before the float32 tilt at 11.5 ms; float64's tilt is at
15 µs, in it). A chunk's last block of 64 steps also runs the steps past its end as skipped
steps (a condition each, a few µs), which the differences count in. On one device the floors
under the take-off's FF and TL-tilt laws (`_common.law_floor_compiled`, as throughput.py
--law-floors) at the same batch are called in the same turns, and each stretch's cost over
each law floor is the median of the rounds' ratios, so the engine's steady stretches can be
read against the law they run.

Prints JSON lines (machine first): one `stretch_chunk` line per end time (its compile and run
times), one `stretch` line per stretch [start, end) with µs per step, ns per run-step and the
transitions in it (tilts LL → TL and lift-offs TL → FF, among the first max_transitions of
each run, and the runs whose supervisor latched the FF law) and its ratios to the law floors
(`over_law_floor_ff`, `over_law_floor_tl`), and one `stretch_law_floor` line per law floor with
ns per run-step.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def stretch_ns(chunks, batch):
    """ns per run-step of each stretch in each round: chunks is [(steps, [time of each round
    [s]])] for the chunks in increasing length, each round's times from one round of
    `_common.in_turns`; stretch k lies between chunk k-1 (nothing, for k = 0) and chunk k, and
    its cost in a round is the difference of its two chunks' times in that round."""
    out, prev_steps, prev_ts = [], 0, None
    for steps, ts in chunks:
        base = prev_ts or [0.0] * len(ts)
        n = steps - prev_steps
        out.append([(b - a) / (n * batch) * 1e9 for a, b in zip(base, ts, strict=True)])
        prev_steps, prev_ts = steps, ts
    return out


def stretch_costs(chunks, batch, law_ns=None):
    """Each stretch's cost from its chunks' times in turns: chunks as for `stretch_ns`, law_ns
    {law: [ns per run-step of that law floor in each round]}; a list of dicts, one per
    stretch: its steps, µs per step and ns per run-step (the median over the rounds, the
    latter with the rounds' min and max), and `over_law_floor_<law>`, the median over the
    rounds of the stretch's ns per run-step over the law floor's in the same round."""
    out, prev_steps = [], 0
    for (steps, _), ns in zip(chunks, stretch_ns(chunks, batch), strict=True):
        med = statistics.median(ns)
        row = {"steps": steps - prev_steps, "us_per_step": round(med * batch / 1e3, 1),
               "ns_per_run_step": round(med, 1), "ns_per_run_step_min": round(min(ns), 1),
               "ns_per_run_step_max": round(max(ns), 1)}
        for law, per in (law_ns or {}).items():
            row[f"over_law_floor_{law}"] = round(statistics.median(
                [a / b for a, b in zip(ns, per, strict=True)]), 2)
        out.append(row)
        prev_steps = steps
    return out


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
    ap.add_argument("--repeats", type=int, default=9,
                    help="timed rounds (each calls every chunk and law floor once)")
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

    # the devices, the machine line and the first chunk; then the same chunk at each end time.
    # Every chunk (and, on one device, every law floor) is compiled first and then all are
    # called in turns (`_common.in_turns`): a stretch's cost is the difference of its two
    # chunks' times within one round, and its ratio to a law floor is taken within the same
    # round, so the machine's drift over the minutes of the run enters no difference (timed
    # one chunk after the other, a drift between two calls larger than a stretch's cost gave a
    # negative stretch in session 32).
    c, fn, sim, idx, u = takeoff_chunk(args.precision, args.batch, args.devices, ends[0])
    n_dev = len(jax.local_devices())
    B = idx.shape[0]
    calls, chunks = {}, []
    for end in ends:
        if end != ends[0]:
            fn, sim = c.make_chunk_fn(c.takeoff_config(B, args.precision, t_final=end), n_dev)
        compiled, t_compile = c.compile_timed(fn, idx, u)
        chunks.append((end, sim.n_steps, t_compile))
        calls[("chunk", end)] = lambda cp=compiled: jax.block_until_ready(cp(idx, u))
    laws = []
    if n_dev == 1:
        cfg = c.takeoff_config(B, args.precision, t_final=ends[-1])
        for which in c.LAW_FLOORS:
            lf, largs, lsteps = c.law_floor_compiled(cfg, which)
            calls[("law", which)] = lambda lf=lf, largs=largs: jax.block_until_ready(lf(*largs))
            laws.append((which, lsteps))
    timed = c.in_turns(calls, args.repeats, warmup=1)
    for end, steps, t_compile in chunks:
        ts = timed[("chunk", end)][0]
        c.emit({"bench": "stretch_chunk", "precision": args.precision, "batch": B,
                "devices": n_dev, "t_final": end, "steps": steps,
                "compile_s": round(t_compile, 2), "run_s_median": round(statistics.median(ts), 4),
                "run_s_min": round(min(ts), 4), "run_s_max": round(max(ts), 4),
                "rounds": args.repeats})
    out = timed[("chunk", ends[-1])][1]
    # a law floor's ns per run-step, round by round
    law_ns = {which: [t / (lsteps * B) * 1e9 for t in timed[("law", which)][0]]
              for which, lsteps in laws}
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

    costs = stretch_costs([(steps, timed[("chunk", end)][0]) for end, steps, _ in chunks], B,
                          law_ns)
    start = 0.0
    for (end, _, _), cost in zip(chunks, costs):
        c.emit({"bench": "stretch", "precision": args.precision, "batch": B, "devices": n_dev,
                "start": start, "end": end, **cost,
                "tilts": count(start, end, LL, TL), "lift_offs": count(start, end, TL, FF),
                "ff_latches": count(start, end), "holds_fixed_cost": start == 0.0,
                "rounds": args.repeats})
        start = end
    for which, lsteps in laws:
        c.emit({"bench": "stretch_law_floor", "precision": args.precision, "batch": B,
                "law": which, "steps": lsteps,
                "ns_per_run_step": round(statistics.median(law_ns[which]), 1),
                "ns_per_run_step_min": round(min(law_ns[which]), 1),
                "ns_per_run_step_max": round(max(law_ns[which]), 1),
                "finite": bool(np.all(np.isfinite(np.asarray(
                    jax.tree_util.tree_leaves(timed[("law", which)][1])[0]))))})

if __name__ == "__main__":
    main()
