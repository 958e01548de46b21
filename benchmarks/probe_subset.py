"""A probe: does a program on one of a process's devices run as fast as in a process of its
own? `throughput.py --one-device-too` times the one-device chunk in the N-device process, so
its speed-up over one device is fair only if that program runs there as it runs alone.

    python benchmarks/probe_subset.py [--process-devices 1 2 4] [--batch 4096]
                                      [--precision float32] [--rounds 3] [--calls 3]

Each round starts one fresh process per count in --process-devices (the order rotated by one
each round), each making that many host CPU devices and timing the same one-device take-off
chunk (device 0; compiled in the process, JAX's persistent cache off as in every benchmark)
--calls times after one untimed call. Each count's time is the median of its rounds' medians,
and its time over the first count's is the median of the rounds' ratios: above 1 when the
program runs slower in a process with that many devices. Prints JSON lines (the first child's
machine line first).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def child(args):
    """In a fresh process: make the devices, compile and time the one-device chunk."""
    from quadhybrid.devices import configure

    configure(args.child)
    import _common as c
    import jax

    cfg = c.takeoff_config(args.batch, args.precision)
    compiled, _, _ = c.engine(cfg, 1)
    idx, u = c.chunk_args(cfg)
    med, lo, hi, _ = c.timed(lambda: jax.block_until_ready(compiled(idx, u)), args.calls,
                             warmup=1)
    print(json.dumps({"machine": c.machine(), "process_devices": len(jax.local_devices()),
                      "run_s_median": med, "run_s_min": lo, "run_s_max": hi}))


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--process-devices", type=int, nargs="+", default=[1, 2, 4],
                    help="host CPU device counts of the processes, the first the reference")
    ap.add_argument("--batch", type=int, default=4096, help="runs of the chunk")
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--rounds", type=int, default=3, help="rounds of one process per count")
    ap.add_argument("--calls", type=int, default=3, help="timed calls in each process")
    ap.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if (args.batch <= 0 or args.rounds <= 0 or args.calls <= 0
            or any(d <= 0 for d in args.process_devices)):
        raise SystemExit("probe_subset.py: --process-devices, --batch, --rounds and --calls "
                         f"must be positive, got {args.process_devices}, {args.batch}, "
                         f"{args.rounds}, {args.calls}")
    if args.child:
        return child(args)
    import _common as c

    counts = args.process_devices
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # configure() sets them
    times = {d: [] for d in counts}
    machine = None
    for r in range(args.rounds):
        for d in counts[r % len(counts):] + counts[:r % len(counts)]:
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", str(d),
                                "--batch", str(args.batch), "--precision", args.precision,
                                "--calls", str(args.calls)],
                               capture_output=True, text=True, env=env)
            if p.returncode != 0:
                raise SystemExit(f"probe_subset.py: the {d}-device process failed:\n"
                                 f"{p.stderr[-2000:]}")
            out = json.loads(p.stdout.strip().splitlines()[-1])
            if machine is None:
                machine = out["machine"]
                c.emit({"bench": "machine", **machine})
            times[d].append(out["run_s_median"])
            c.emit({"bench": "subset_call", "round": r, "process_devices": d,
                    "run_s_median": round(out["run_s_median"], 4),
                    "run_s_min": round(out["run_s_min"], 4),
                    "run_s_max": round(out["run_s_max"], 4),
                    "process_wall_s": round(time.perf_counter() - t0, 1)})
    first = times[counts[0]]
    for d in counts:
        c.emit({"bench": "subset", "precision": args.precision, "batch": args.batch,
                "process_devices": d, "rounds": args.rounds, "calls": args.calls,
                "run_s_median": round(statistics.median(times[d]), 4),
                f"over_{counts[0]}_device_process": round(statistics.median(
                    [a / b for a, b in zip(times[d], first)]), 3)})


if __name__ == "__main__":
    main()
