"""Host set-up for the sweep engine: how many CPU devices, and no fused multiply-add.

Call `configure()` before JAX's backend starts (the CLI and the benchmarks do; a program that
embeds quadhybrid may call it first thing). It does two things, each overridable:

- **One CPU device per core.** One XLA CPU device keeps about one core busy, so the host is
  split into `QUADHYBRID_CPU_DEVICES` (default: the core count) devices and a sweep's chunks
  are sharded over them. An explicit `--xla_force_host_platform_device_count` in XLA_FLAGS
  wins.
- **No FMA contraction on x86-64 CPUs** (`--xla_cpu_max_isa=AVX`). XLA contracts a*b + c
  into one fused multiply-add wherever the product and the sum land in the same fused kernel,
  and a program compiled for one device and one for several fuse differently (the
  several-device pipeline runs the SPMD partitioner first). An FMA rounds once where the
  separate operations round twice, so the same run gave different last bits on 1 and 4
  devices (README, "Determinism"). Capping the instruction set at AVX (no FMA3) makes every
  multiply and add round on its own, so the arithmetic no longer depends on fusion and the
  dataset is bit-identical for any device count. It costs nothing measurable here
  (benchmarks/throughput.py: 1.26 M vs 1.11 M run-steps/s float32, 0.75 M vs 0.71 M float64,
  2 devices). `QUADHYBRID_FMA=1`, or an explicit `--xla_cpu_max_isa` in XLA_FLAGS, keeps
  XLA's choice. Other CPUs (aarch64) and GPUs keep their FMAs: there the dataset is
  reproducible for a given device count, and may differ in the last bits across counts.
"""

from __future__ import annotations

import os
import platform
import sys

__all__ = ["configure", "NO_FMA_FLAG"]

NO_FMA_FLAG = "--xla_cpu_max_isa=AVX"


def _env_count(name: str, default: int) -> int:
    text = os.environ.get(name)
    if text is None:
        return default
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"{name}={text!r}: must be a whole number >= 1 (CPU devices)")
    return n


def configure(n_devices: int | None = None) -> None:
    """Set the CPU device count (n_devices, else QUADHYBRID_CPU_DEVICES, else the core count)
    and the no-FMA flag, unless XLA_FLAGS sets them or JAX's backend is already running (then
    the process keeps what it has).

    Before JAX is imported this imports nothing: the count goes into the environment's
    JAX_NUM_CPU_DEVICES, which JAX reads when it is imported (so the CLI's argparse answers,
    --help and its refusals, come without JAX's start-up); child processes inherit it, as they
    do XLA_FLAGS. With a count in XLA_FLAGS, JAX's own count is dropped (the environment's, or
    reset to JAX's default while the backend is not up), since JAX would let it win over the
    XLA flag."""
    flags = os.environ.get("XLA_FLAGS", "")
    if (platform.machine().lower() in ("x86_64", "amd64")
            and "xla_cpu_max_isa" not in flags and os.environ.get("QUADHYBRID_FMA") != "1"):
        os.environ["XLA_FLAGS"] = (flags + " " + NO_FMA_FLAG).strip()
    jax = sys.modules.get("jax")
    if "xla_force_host_platform_device_count" in flags:
        os.environ.pop("JAX_NUM_CPU_DEVICES", None)
        if jax is not None:
            try:
                jax.config.update("jax_num_cpu_devices", -1)  # JAX's default: the XLA flag's
            except RuntimeError:  # the backend is already up: keep it
                pass
        return
    n = max(1, n_devices or _env_count("QUADHYBRID_CPU_DEVICES", os.cpu_count() or 1))
    if jax is None:
        os.environ["JAX_NUM_CPU_DEVICES"] = str(n)
        return
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend is already up (an embedding program): keep it
        pass
