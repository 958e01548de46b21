"""Throughput of the sweep engine on the nominal take-off sweep (closed loop, sensor noise,
all metrics): run-steps/s and runs/s versus batch size and precision, compile time apart.

    python benchmarks/throughput.py [--batches 256 1024 4096] [--precision float32 float64]
                                    [--t-final 2.0] [--repeats 3]

Prints one JSON object per line (device kind first); times are medians with min and max over
the repeats, each call fenced by block_until_ready.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

from quadhybrid.config import parse_config  # noqa: E402
from quadhybrid.sweep import make_chunk_fn  # noqa: E402

CONFIG = """
[sweep]
maneuver = "takeoff"
runs = {runs}
chunk = {runs}
precision = "{precision}"
t_final = {t_final}
dt = 0.001
[design]
sigma1 = 0.5
sigma2 = 1.0
[uncertainty]
lam_x = {{ dist = "uniform", low = 0.5, high = 1.5 }}
lam_z = {{ dist = "uniform", low = 0.5, high = 1.5 }}
lam_h = {{ dist = "uniform", low = 6.0, high = 12.0 }}
noise_uniform = 0.5
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 1024, 4096])
    ap.add_argument("--precision", nargs="+", default=["float32", "float64"])
    ap.add_argument("--t-final", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    dev = jax.devices()[0]
    print(json.dumps({"device_kind": dev.device_kind, "platform": dev.platform,
                      "devices": len(jax.devices()), "jax": jax.__version__}), flush=True)
    for precision in args.precision:
        for B in args.batches:
            cfg = parse_config(CONFIG.format(runs=B, precision=precision, t_final=args.t_final))
            n_dev = len(jax.local_devices())
            fn, sim = make_chunk_fn(cfg, n_dev)
            dtype = jnp.float64 if precision == "float64" else jnp.float32
            idx = jnp.arange(B, dtype=jnp.int32)
            u = jnp.zeros((B, 0), dtype)
            t0 = time.perf_counter()
            compiled = jax.jit(fn).lower(idx, u).compile()
            t_compile = time.perf_counter() - t0
            times = []
            for r in range(args.repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(compiled(idx + r * B, u))
                times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            steps = B * sim.n_steps
            print(json.dumps({
                "bench": "throughput", "precision": precision, "batch": B,
                "steps": sim.n_steps, "compile_s": round(t_compile, 2),
                "run_s_median": round(med, 4), "run_s_min": round(min(times), 4),
                "run_s_max": round(max(times), 4),
                "run_steps_per_s": round(steps / med), "runs_per_s": round(B / med, 1),
            }), flush=True)


if __name__ == "__main__":
    main()
