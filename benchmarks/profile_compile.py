"""Where the compile time of a sweep program goes: tracing, lowering and XLA's own phases.

    python benchmarks/profile_compile.py [--precision float32] [--batch 1024] [--devices 1]

Traces, lowers and compiles the nominal take-off chunk (as throughput.py), each timed apart,
the compile under `jax.profiler` with a Perfetto trace, and reads from the trace the spans XLA
names for its phases. Prints JSON lines (machine first), one `profile_compile` line with, in
seconds:

- `trace_s`, `lower_s`, `compile_s`: JAX's tracing to a jaxpr, its lowering to StableHLO, and
  `compile()` (XLA), wall time, the compile's measured under the profiler;
- `xla_total_s`: the client's compile span (`PjRtCpuClient::Compile`);
- `spmd_partitioner_s`: the SPMD partitioner (`spmd-partitioner`, only with several devices:
  a `shard_map` over a 1-D mesh is partitioned even though its body is all manual), and of
  it `shardy_s`, the Shardy partitioner's own pass (`shardy-xla`; on one device XLA still
  emits it, as an empty span);
- `hlo_passes_s`: the HLO optimisation pipelines (`HLO passes through layout assignment`,
  `HLO passes after layout assignment`);
- `backend_s`: the CPU backend (`CpuCompiler::RunBackend`): the fused kernels' code
  generation and LLVM compile, the thunk sequence's emission; and of it `thunk_emit_s`
  (`ThunkEmitter::EmitEntryComputation`);
- `fusion_compile_thread_s`: the fused kernels' compiles (`FusionCompiler::Compile`) summed
  over the compile's threads, which run them in parallel, with `fusions`, their number.

The program is the one throughput.py times (`make_chunk_fn(cfg)`, the sampling inside it);
the CLI compiles the same simulation with the sampled values and the seed as inputs
(`sweep_chunk_fn`) and a small sampling program apart. JAX's persistent compilation cache
is turned off here, so a compile is always timed, not a cache read. Span names are XLA's
and may change between versions; a missing one is reported as null.
This is the measurement behind the report's "what bounds the compile".
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

#: JSON field -> the XLA trace spans (name prefixes) whose wall times it sums.
PHASES = {
    "xla_total_s": ("PjRtCpuClient::Compile",),
    "spmd_partitioner_s": ("spmd-partitioner",),
    "shardy_s": ("shardy-xla",),
    "hlo_passes_s": ("HLO passes through layout assignment", "HLO passes after layout assignment"),
    "backend_s": ("CpuCompiler::RunBackend",),
    "thunk_emit_s": ("ThunkEmitter::EmitEntryComputation",),
    "fusion_compile_thread_s": ("FusionCompiler::Compile",),
}


def phase_times(events):
    """{field of PHASES: seconds or None} and the number of fused-kernel compiles."""
    out = {}
    for field, names in PHASES.items():
        ds = [e["dur"] for e in events if e.get("ph") == "X" and "dur" in e
              and e["name"].startswith(names)]
        out[field] = round(sum(ds) / 1e6, 3) if ds else None
    out["fusions"] = sum(1 for e in events if e.get("ph") == "X"
                         and e["name"].startswith("FusionCompiler::Compile"))
    return out


def main():
    from profile_step import chunk_parser, profiled, takeoff_chunk

    args = chunk_parser(__doc__, batch=1024).parse_args()
    if args.batch <= 0 or args.devices <= 0:
        raise SystemExit("profile_compile.py: --batch and --devices must be positive, got "
                         f"{args.batch}, {args.devices}")

    import jax

    jax.config.update("jax_enable_compilation_cache", False)  # time a compile, not a read
    c, fn, _, idx, u = takeoff_chunk(args.precision, args.batch, args.devices)
    t0 = time.perf_counter()
    traced = fn.trace(idx, u)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compile_s, events = profiled(lowered.compile, "profile_compile.py")
    c.emit({"bench": "profile_compile", "precision": args.precision, "batch": idx.shape[0],
            "devices": len(jax.local_devices()), "trace_s": round(t1 - t0, 3),
            "lower_s": round(t2 - t1, 3), "compile_s": round(compile_s, 3), **phase_times(events)})


if __name__ == "__main__":
    main()
