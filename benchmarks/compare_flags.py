"""XLA compiler options measured on the engine's program, side by side in one process: its
compile time and its calls under each set of options, the first set the baseline.

    python benchmarks/compare_flags.py [--precision float32] [--batch 2048] [--t-final 2.0]
                                       [--repeats 8] [--compiles 2] SET [SET ...]

Each SET is a comma-separated list of XLA debug options, `name=value` (for example
`xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_RUNTIME`), or `-` for none; the first SET is the
baseline. The nominal take-off chunk program (as throughput.py builds it, one device) is
traced and exported once, in a subprocess (compare_revisions.py's), and this process compiles
that same program once per SET, passing the options to XLA for that compile alone
(`Lowered.compile(compiler_options=...)`, on top of the engine's own XLA_FLAGS, which include
quadhybrid.devices' no-FMA flag), with JAX's compilation cache off. The compiles run in turns
`--compiles` times, and the executables are then called in turns `--repeats` times, so that
every SET meets the machine's drift (tens of per cent within minutes here) alike. Prints JSON
lines: one `options` line per SET (its compile times, its calls' min, median and max, whether
its outputs are the baseline's bits) and one `options_ratio` line per SET (the baseline's
fastest compile and call, and median call, over this SET's: above 1, the SET is faster).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from compare_revisions import add_chunk_arguments, check_chunk_arguments, export  # noqa: E402


def parse_set(text):
    """`name=value,...` -> {name: value}, values as XLA's option parser takes them (true and
    false as bools, whole numbers as ints, anything else a string); `-` -> {}."""
    if text.strip() in ("-", ""):
        return {}
    options = {}
    for item in text.split(","):
        name, sep, value = item.strip().partition("=")
        if not sep or not name.startswith("xla_"):
            raise SystemExit(f"compare_flags.py: {item!r}: expected name=value, name an XLA "
                             "debug option (xla_...)")
        low = value.strip().lower()
        if low in ("true", "false"):
            options[name] = low == "true"
        else:
            try:
                options[name] = int(value)
            except ValueError:
                options[name] = value.strip()
    return options


def digest(out):
    import jax
    import numpy as np

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(out):
        h.update(np.asarray(leaf).tobytes())
    return h.hexdigest()


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sets", nargs="+", metavar="SET",
                    help="XLA options name=value,... ('-': none); the first is the baseline")
    add_chunk_arguments(ap, timed="timed calls of each executable")
    ap.add_argument("--compiles", type=int, default=2, help="timed compiles of each SET")
    args = ap.parse_args()
    check_chunk_arguments(args, "compare_flags.py")
    if args.compiles < 1:
        raise SystemExit(f"compare_flags.py: --compiles must be >= 1 (got {args.compiles})")
    sets = [(text, parse_set(text)) for text in args.sets]
    seen = [text for text, _ in sets]
    for text in seen:
        if seen.count(text) > 1:  # the results are keyed by the SET's text
            raise SystemExit(f"compare_flags.py: SET {text!r} given twice; a SET against "
                             "itself would be timed as one executable")

    from quadhybrid import devices
    devices.configure(1)
    import _common  # noqa: E402  (after the device count is set)
    import jax
    import jax.numpy as jnp

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    text = _common.TAKEOFF.format(runs=args.batch, chunk=args.batch, seed=0,
                                  precision=args.precision, t_final=args.t_final, dt=0.001)
    machine = _common.machine()
    machine["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    _common.emit(machine)
    with tempfile.TemporaryDirectory() as tmp:
        config_path = os.path.join(tmp, "config.toml")
        with open(config_path, "w") as f:
            f.write(text)
        path = os.path.join(tmp, "program.bin")
        export(root, config_path, path)
        with open(path, "rb") as f:
            exp = jax.export.deserialize(bytearray(f.read()))
    dt = jnp.float64 if args.precision == "float64" else jnp.float32
    call_args = (jnp.arange(args.batch, dtype=jnp.int32), jnp.zeros((args.batch, 0), dt))
    lowered = jax.jit(exp.call).lower(*call_args)
    compiled, compile_s = {}, {text: [] for text, _ in sets}
    for _ in range(args.compiles):
        for text, options in sets:
            # Each compile afresh: JAX's caches cleared, and options passed as a dict, also
            # the baseline's empty one (with None, a Lowered keeps its first executable).
            jax.clear_caches()
            t0 = time.perf_counter()
            try:
                compiled[text] = lowered.compile(compiler_options=options)
            except Exception as err:  # noqa: BLE001 -- XLA names the option and the value
                raise SystemExit(f"compare_flags.py: {text!r}: {err}") from None
            compile_s[text].append(time.perf_counter() - t0)
    digests = {text: digest(jax.block_until_ready(compiled[text](*call_args)))
               for text, _ in sets}  # the first call also pays for buffers
    times = {text: [] for text, _ in sets}
    for _ in range(args.repeats):
        for text, _ in sets:
            t0 = time.perf_counter()
            jax.block_until_ready(compiled[text](*call_args))
            times[text].append(time.perf_counter() - t0)
    steps = int(round(args.t_final / 0.001))
    base = sets[0][0]
    for text, options in sets:
        t = times[text]
        _common.emit({"bench": "options", "set": text, "options": options,
                      "precision": args.precision, "batch": args.batch,
                      "t_final": args.t_final, "compile_s": compile_s[text],
                      "min_s": min(t), "median_s": statistics.median(t), "max_s": max(t),
                      "run_steps_per_s_at_min": args.batch * steps / min(t),
                      "same_bits_as_baseline": digests[text] == digests[base]})
    for text, _ in sets[1:]:
        _common.emit({"bench": "options_ratio", "baseline": base, "set": text,
                      "precision": args.precision, "batch": args.batch,
                      "compile_min_ratio": min(compile_s[base]) / min(compile_s[text]),
                      "call_min_ratio": min(times[base]) / min(times[text]),
                      "call_median_ratio": (statistics.median(times[base])
                                            / statistics.median(times[text]))})


if __name__ == "__main__":
    main()
