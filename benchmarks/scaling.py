"""Scaling through the sweep CLI: wall time and peak RSS versus the number of runs (time
should be linear, memory flat), and versus the number of host CPU devices.

    python benchmarks/scaling.py [--runs 1000 10000 100000] [--devices 1 2 4]
                                 [--device-runs 4000] [--device-rounds 3] [--chunk 4096]

Each point is a fresh `python -m quadhybrid.cli sweep` process on the nominal take-off sweep
(float32) into a temporary directory, with the CLI's persistent compilation cache in a fresh
directory shared by the points (so compile time, reported by the first point, does not
pollute the others: they measure what a user's later sweeps cost); peak RSS
is the child's ru_maxrss (os.wait4). Predicted time = fixed cost + computed runs / marginal
rate, fitted on the points but the largest (when there are three or more, so the largest
checks the prediction); computed runs count the padded last chunk. The device counts'
sweeps are run in turns (one untimed round that compiles each count's program, then
--device-rounds rounds of one sweep per count, the order rotated); each count's wall time is
the median of its rounds, and its speed-up over the first count (`over_<first>_devices`)
the median of the rounds' ratios. Prints JSON lines.

The issue's 1,000,000-run check: `python benchmarks/scaling.py --runs 4096 16384 1000000
--devices` (about half an hour on 2 cores).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def sweep(cfg_text, runs, chunk, env, tmp):
    path = os.path.join(tmp, f"cfg_{runs}.toml")
    with open(path, "w") as f:
        f.write(cfg_text)
    out = os.path.join(tmp, f"out_{runs}_{time.time_ns()}")
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as logf:  # a file, not a pipe: a long log cannot block
        p = subprocess.Popen([sys.executable, "-m", "quadhybrid.cli", "sweep", path, "--out",
                              out, "--runs", str(runs), "--chunk", str(chunk)],
                             stdout=logf, stderr=subprocess.STDOUT, env=env)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t0
        logf.seek(0)
        log = logf.read().decode()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"sweep of {runs} runs failed:\n{log}")
    return wall, ru.ru_maxrss / 1024  # MiB (Linux reports KiB)


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, nargs="+", default=[1000, 10000, 100000],
                    help="run counts of the CLI sweeps (two CPU devices)")
    ap.add_argument("--devices", type=int, nargs="*", default=[1, 2, 4],
                    help="host CPU device counts, each a sweep of --device-runs runs (none: skip)")
    ap.add_argument("--device-runs", type=int, default=4000,
                    help="runs of each device-count sweep")
    ap.add_argument("--device-rounds", type=int, default=3,
                    help="timed rounds of the device-count sweeps, called in turns")
    ap.add_argument("--chunk", type=int, default=4096,
                    help="the sweeps' chunk size")
    args = ap.parse_args()
    if (min(args.runs) <= 0 or args.device_runs <= 0 or args.device_rounds <= 0
            or args.chunk <= 0 or any(d <= 0 for d in args.devices)):
        raise SystemExit("scaling.py: --runs, --devices, --device-runs, --device-rounds and "
                         f"--chunk must be positive, got {args.runs}, {args.devices}, "
                         f"{args.device_runs}, {args.device_rounds}, {args.chunk}")
    import _common as c

    c.emit({"bench": "machine", **c.machine()})
    cfg_text = c.TAKEOFF.format(runs=1000, chunk=args.chunk, seed=0, precision="float32",
                                t_final=2.0, dt=0.001)
    with tempfile.TemporaryDirectory() as tmp:
        # The CLI's own compilation cache, in a fresh directory: the first point compiles,
        # the others read it back, as a user's second sweep does.
        env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        env["QUADHYBRID_CACHE_DIR"] = os.path.join(tmp, "cache")
        # Warm the cache (compile) with the default device count.
        wall0, rss0 = sweep(cfg_text, min(args.chunk, args.runs[0]), args.chunk, env, tmp)
        c.emit({"bench": "scaling_warmup", "runs": min(args.chunk, args.runs[0]),
                "wall_s": round(wall0, 2), "peak_rss_mib": round(rss0)})
        points = []
        for n in sorted(args.runs):
            wall, rss = sweep(cfg_text, n, args.chunk, env, tmp)
            points.append((n, wall))
            c.emit({"bench": "scaling_runs", "runs": n, "chunk": args.chunk,
                    "wall_s": round(wall, 2), "peak_rss_mib": round(rss),
                    "runs_per_s": round(n / wall, 1)})
        # Fit wall = fixed + computed / rate, where computed counts the padded last chunk
        # (every chunk is computed at full width), on every point but the largest when there
        # are three or more: the largest then checks the prediction (issue 5: within ±20 %).
        def computed(n):
            return math.ceil(n / args.chunk) * args.chunk

        distinct = list({computed(n): (n, w) for n, w in reversed(points)}.values())[::-1]
        fit = distinct[:-1] if len(distinct) >= 3 else distinct  # one point per computed size
        if len(fit) >= 2:
            (n0, w0), (n1, w1) = fit[0], fit[-1]
            rate = (computed(n1) - computed(n0)) / (w1 - w0)
            fixed = w0 - computed(n0) / rate
            for n, w in points:
                pred = fixed + computed(n) / rate
                c.emit({"bench": "scaling_prediction", "runs": n, "wall_s": round(w, 2),
                        "predicted_s": round(pred, 2), "ratio": round(w / pred, 3),
                        "marginal_runs_per_s": round(rate, 1), "fixed_s": round(fixed, 2),
                        "fitted": (n, w) in fit})
            if points[-1][0] < 1_000_000:
                c.emit({"bench": "scaling_extrapolation", "runs": 1_000_000,
                        "predicted_s": round(fixed + computed(1_000_000) / rate, 1)})
        # The device counts in turns (`_common.in_turns`): one untimed round compiles each
        # count's program into the cache, then every round runs one sweep of each count, the
        # order rotated, and each count's speed-up over the first is the median of the
        # rounds' ratios (a sweep takes seconds, the machine's speed drifts over minutes).
        if args.devices:
            rss = {}

            def call(d):
                def run():
                    wall, peak = sweep(cfg_text, args.device_runs, args.chunk,
                                       dict(env, QUADHYBRID_CPU_DEVICES=str(d)), tmp)
                    rss.setdefault(d, []).append(peak)
                    return wall
                return run
            warmup = 1  # the untimed round: each count's first sweep compiles
            timed = c.in_turns({d: call(d) for d in args.devices}, args.device_rounds,
                               warmup=warmup)
            first = timed[args.devices[0]][0]
            for d in args.devices:
                ts = timed[d][0]
                med = statistics.median(ts)
                c.emit({"bench": "scaling_devices", "devices": d, "runs": args.device_runs,
                        "wall_s": round(med, 2), "wall_s_min": round(min(ts), 2),
                        "wall_s_max": round(max(ts), 2),
                        "runs_per_s": round(args.device_runs / med, 1),
                        # the highest of the timed sweeps (the untimed first one compiles)
                        "peak_rss_mib": round(max(rss[d][warmup:])), "rounds": args.device_rounds,
                        f"over_{args.devices[0]}_devices": round(statistics.median(
                            c.paired_ratios(ts, args.device_runs, first, args.device_runs)),
                            3)})

if __name__ == "__main__":
    main()
