"""Throughput of the sweep engine on the nominal take-off sweep (closed loop, sensor noise,
all metrics) next to the floor (bare FF RK4 rollout), versus batch size, precision, scan
unroll and device count; compile time apart.

    python benchmarks/throughput.py [--batches 256 1024 4096] [--precision float32 float64]
                                    [--unroll 1] [--devices N] [--one-device-too]
                                    [--also-devices K ...]
                                    [--t-final 2.0] [--repeats 3] [--require-gpu]

--devices N splits the host CPU into N XLA devices (one per core is the CLI's default) and
shards each chunk over them; with --one-device-too the same chunk is also compiled for one of
those devices and called in turns with the N-device program, and the row gets its speed-up
over one device (`over_one_device`, the median of the rounds' ratios) and whether their
results are equal bit for bit (`one_device_same_results`); the one-device program is also
timed at one device's share of the batch (B / N runs, in the same turns), which splits that
speed-up into the batch size's effect on one device and the split itself
(`one_device_fields`). --also-devices K... compiles the chunk for the first K of the N
devices too and calls it in the same turns (`over_K_devices`, the N-device speed-up over K
devices; no share). Prints one JSON object per line
(machine first); times are medians with min and max over the repeats, each call fenced by
block_until_ready; compile time is lower().compile() on its own. The engine and its floors
are called in turns (each round calls each once, the floors FLOOR_CALLS times), and each ratio
engine / floor is the median of the rounds' ratios. The ratio engine / floor is the cost per
run-step of the hybrid machinery (guards, events, supervisor, references, metrics).
--floor-forms engine scalar scalar_poly adds the same floor with the state as six (B,) arrays,
and with polynomial sin/cos: what the state layout and the trigonometry cost apart from the
hybrid machinery.
--law-floors ff tl (one device) adds the floor under the take-off's own FF and TL-tilt laws,
evaluated as the engine's flow evaluates them (four RK4 stages and the step's end), without
the sample, the supervisor, the noise, the guards, events or metrics
(benchmarks/_common.law_floor_compiled): engine / law floor is the cost of the hybrid
machinery beyond the controller, law floor / floor that of the controller.
On a GPU the script runs unchanged (the chunk on JAX's default device; --devices only splits
a CPU); --require-gpu refuses to time anything on a CPU.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

#: Calls of a floor in one round of the turns (a floor call takes tens of ms, the engine's
#: a second or more): the round's floor time is their mean.
FLOOR_CALLS = 3


def _same(a, b):
    """Whether two PyTrees of arrays have one structure and equal leaves bit for bit (NaN
    equal to NaN)."""
    import jax
    import numpy as np

    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return bool(ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
                                 for x, y in zip(la, lb, strict=True)))


def one_device_fields(ts, t_one, steps, t_compile_one, out, out_one, share=None):
    """The row's fields for the one-device program called in turns with the N-device one:
    ts and t_one their times [s] in each round, `steps` run-steps a call, out and out_one
    their last results (PyTrees of arrays, leading axis the runs). over_one_device is N
    devices' speed-up over one, the median of the rounds' ratios; one_device_same_results
    whether every output is equal bit for bit (NaN equal to NaN), as it must be without FMA
    contraction.

    share = (times [s] in each round, compile [s], last result): the one-device program at
    one device's share of the batch (its first B/N runs), in the same turns. Then
    share_over_full is one device's runs/s at the share over its runs/s at the whole batch
    (what the batch's size alone does on one device), split_over_share the N-device
    program's runs/s over the share's (N for a perfect split: N devices each running a
    share as fast as one device alone), both medians of the rounds' ratios, and
    share_same_results whether the share's results are the N-device program's first B/N."""
    import _common
    import jax

    med = statistics.median(t_one)
    f = {"one_device_compile_s": round(t_compile_one, 2),
         "one_device_run_s_median": round(med, 4),
         "one_device_run_steps_per_s": round(steps / med),
         "over_one_device": round(statistics.median(
             _common.paired_ratios(ts, steps, t_one, steps)), 3),
         "one_device_same_results": _same(out, out_one)}
    if share is not None:
        t_share, t_compile_share, out_share = share
        n = jax.tree_util.tree_leaves(out_share)[0].shape[0]
        runs = jax.tree_util.tree_leaves(out)[0].shape[0]
        f.update({
            "share_runs": n, "share_compile_s": round(t_compile_share, 2),
            "share_run_s_median": round(statistics.median(t_share), 4),
            "share_over_full": round(statistics.median(
                _common.paired_ratios(t_share, n, t_one, runs)), 3),
            "split_over_share": round(statistics.median(
                _common.paired_ratios(ts, runs, t_share, n)), 3),
            "share_same_results": _same(jax.tree_util.tree_map(lambda x: x[:n], out),
                                        out_share)})
    return f


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 1024, 4096],
                    help="runs per chunk (the vectorised axis), each timed apart")
    ap.add_argument("--precision", nargs="+", default=["float32", "float64"],
                    choices=["float32", "float64"],
                    help="float32 and/or float64")
    ap.add_argument("--unroll", type=int, nargs="+", default=[1],
                    help="lax.scan unroll factors of the step loop")
    ap.add_argument("--devices", type=int, default=1,
                    help="host CPU devices the chunk is sharded over (the CLI's default: "
                         "one per core)")
    ap.add_argument("--t-final", type=float, default=2.0,
                    help="simulated seconds per run (steps = t_final / dt, dt = 1 ms)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed rounds per point, after one untimed one, each calling the "
                         "engine and its floors in turns (the medians are quoted)")
    ap.add_argument("--no-floor", action="store_true",
                    help="skip the bare-FF floor")
    ap.add_argument("--floor-forms", nargs="+", default=["engine"],
                    choices=["engine", "scalar", "scalar_poly"],
                    help="the floor's formulations (benchmarks/_common.floor_compiled)")
    ap.add_argument("--law-floors", nargs="*", default=[], choices=["ff", "tl"],
                    help="floors under the engine's own laws (one device only)")
    ap.add_argument("--one-device-too", action="store_true",
                    help="with --devices N > 1: also the same chunk on one of the N devices, "
                         "called in turns with the N-device program")
    ap.add_argument("--also-devices", type=int, nargs="*", default=[],
                    help="with --devices N: also the chunk on the first K < N of the devices, "
                         "for each K given, called in turns with the N-device program")
    ap.add_argument("--require-gpu", action="store_true",
                    help="refuse, before timing anything, unless JAX's default backend is a "
                         "GPU (make_report's GPU section: no CPU rows under a GPU's heading)")
    args = ap.parse_args()
    if args.law_floors and args.devices != 1:
        raise SystemExit("throughput.py: --law-floors runs on one device (--devices 1), got "
                         f"--devices {args.devices}")
    if any(not 1 < k < args.devices for k in args.also_devices):
        raise SystemExit("throughput.py: --also-devices takes counts between 1 and --devices "
                         f"{args.devices} (exclusive; 1 is --one-device-too), got "
                         f"{args.also_devices}")
    if args.one_device_too and args.devices < 2:
        raise SystemExit("throughput.py: --one-device-too compares with --devices N > 1, got "
                         f"--devices {args.devices}")
    import jax

    from quadhybrid.devices import configure

    configure(args.devices)  # as the CLI: this many CPU devices, no FMA contraction
    if args.require_gpu and jax.default_backend() not in ("gpu", "cuda", "rocm"):
        raise SystemExit(f"throughput.py: --require-gpu, but JAX's default backend here is "
                         f"{jax.default_backend()!r} ({jax.devices()[0].device_kind}): "
                         "nothing timed")
    import _common as c
    import jax.numpy as jnp
    import numpy as np

    from quadhybrid.params import paper_params

    c.emit({"bench": "machine", **c.machine()})
    n_dev = len(jax.local_devices())
    for precision in args.precision:
        dtype = jnp.float64 if precision == "float64" else jnp.float32
        for B in args.batches:
            B = -(-B // n_dev) * n_dev
            cfg = c.takeoff_config(B, precision, t_final=args.t_final)
            from quadhybrid.sweep import make_chunk_fn

            idx = jnp.arange(B, dtype=jnp.int32)
            u = jnp.zeros((B, 0), dtype)
            # Every unroll's program compiled first, then all called in turns with the floors
            # (`_common.in_turns`): an unroll's speed-up over the first is the median of the
            # rounds' ratios, as engine / floor is, so the machine's drift is in no one's favour.
            progs = []
            for unroll in args.unroll:
                fn, sim = make_chunk_fn(cfg, n_dev, unroll=unroll)
                progs.append((unroll, *c.compile_timed(fn, idx, u)))
            calls = {("engine", un): (lambda cp=cp: jax.block_until_ready(cp(idx, u)))
                     for un, cp, _ in progs}
            if args.one_device_too:  # the first unroll's chunk on device 0 alone, in turns
                fn1, _ = make_chunk_fn(cfg, 1, unroll=args.unroll[0])
                one, t_compile_one = c.compile_timed(fn1, idx, u)
                calls["one_device"] = lambda one=one: jax.block_until_ready(one(idx, u))
                # and at one device's share of the batch, its first B / N runs
                h = B // n_dev
                half, t_compile_share = c.compile_timed(fn1, idx[:h], u[:h])
                calls["one_device_share"] = lambda half=half, h=h: jax.block_until_ready(
                    half(idx[:h], u[:h]))
            for k in args.also_devices:  # the chunk on the first k devices, in turns
                fk, _ = make_chunk_fn(cfg, k, unroll=args.unroll[0])
                ck, _ = c.compile_timed(fk, idx, u)
                calls[("devices", k)] = lambda ck=ck: jax.block_until_ready(ck(idx, u))
            floors, laws = [], []
            # A floor call is short (tens of ms): each round calls it FLOOR_CALLS times, its
            # time the mean.
            if not args.no_floor:
                p = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,)),
                                           paper_params(dtype))
                xi0 = jnp.asarray(np.tile([0.1, 0, 1.4, 0, 0.05, 0], (B, 1)), dtype)
                if n_dev > 1:  # the floor sharded like the engine's chunk
                    from jax.sharding import Mesh, NamedSharding, PartitionSpec
                    sh = NamedSharding(Mesh(np.asarray(jax.local_devices()), ("runs",)),
                                       PartitionSpec("runs"))
                    p, xi0 = jax.device_put((p, xi0), sh)
                for form in args.floor_forms:
                    fc = c.floor_compiled(sim.n_steps, cfg.dt, dtype, p, xi0, form)
                    key = "floor" if form == "engine" else f"floor_{form}"
                    calls[key] = (lambda fc=fc: [jax.block_until_ready(fc(p, xi0))
                                                 for _ in range(FLOOR_CALLS)][-1])
                    floors.append(key)
            for which in args.law_floors:
                lf, largs, lsteps = c.law_floor_compiled(cfg, which)
                key = f"law_floor_{which}"
                calls[key] = lambda lf=lf, largs=largs: jax.block_until_ready(lf(*largs))
                laws.append((key, lsteps))
            timed = c.in_turns(calls, args.repeats, warmup=1)
            steps = B * sim.n_steps
            ts_first = timed[("engine", args.unroll[0])][0]
            for unroll, _, t_compile in progs:
                ts = timed[("engine", unroll)][0]
                med, lo, hi = statistics.median(ts), min(ts), max(ts)
                row = {"bench": "throughput", "precision": precision, "batch": B,
                       "unroll": unroll, "devices": n_dev, "steps": sim.n_steps,
                       "compile_s": round(t_compile, 2), "run_s_median": round(med, 4),
                       "run_s_min": round(lo, 4), "run_s_max": round(hi, 4),
                       "run_steps_per_s": round(steps / med), "runs_per_s": round(B / med, 1),
                       "rounds": args.repeats}
                if args.one_device_too and unroll == args.unroll[0]:
                    row.update(one_device_fields(
                        ts, timed["one_device"][0], steps, t_compile_one,
                        timed[("engine", unroll)][1], timed["one_device"][1],
                        share=(timed["one_device_share"][0], t_compile_share,
                               timed["one_device_share"][1])))
                for k in (args.also_devices if unroll == args.unroll[0] else []):
                    tk, outk = timed[("devices", k)]
                    # N devices' speed-up over k of them, per round; their results equal
                    row[f"over_{k}_devices"] = round(statistics.median(
                        c.paired_ratios(ts, steps, tk, steps)), 3)
                    row[f"{k}_devices_run_s_median"] = round(statistics.median(tk), 4)
                    row[f"{k}_devices_same_results"] = _same(timed[("engine", unroll)][1],
                                                             outk)
                if unroll != args.unroll[0]:  # its speed-up over the first, per round
                    row[f"over_unroll_{args.unroll[0]}"] = round(statistics.median(
                        c.paired_ratios(ts, steps, ts_first, steps)), 3)
                    c.emit(row)
                    continue
                first = None
                for key in floors:
                    per = [t / FLOOR_CALLS for t in timed[key][0]]
                    fmed = statistics.median(per)
                    # engine / floor per round (the same run-steps): the median of the ratios
                    ratio = statistics.median(c.paired_ratios(per, steps, ts, steps))
                    row.update({f"{key}_run_steps_per_s": round(steps / fmed),
                                f"{key}_s_median": round(fmed, 4),
                                f"engine_over_{key}": round(ratio, 1)})
                    # the forms compute the same rollout: their final states agree
                    # (bit for bit without FMA but for the polynomial sin/cos)
                    end = np.asarray(timed[key][1])
                    if first is None:
                        first = end
                    else:
                        row[f"{key}_max_dev_from_{args.floor_forms[0]}"] = float(
                            np.max(np.abs(end - first)))
                for key, lsteps in laws:
                    lts = timed[key][0]
                    lmed = statistics.median(lts)
                    rate = B * lsteps / lmed
                    # the ratio per run-step, as engine / floor, per round
                    ratio = statistics.median(c.paired_ratios(lts, B * lsteps, ts, steps))
                    row.update({f"{key}_run_steps_per_s": round(rate),
                                f"{key}_s_median": round(lmed, 4),
                                f"engine_over_{key}": round(ratio, 2),
                                f"{key}_finite": bool(np.all(np.isfinite(
                                    np.asarray(timed[key][1][0]))))})
                c.emit(row)


if __name__ == "__main__":
    main()
