"""Two revisions of the engine timed side by side in one process: the nominal take-off chunk
program of each (as throughput.py builds it, one device), called in turns.

    python benchmarks/compare_revisions.py REV_A REV_B [--precision float32] [--batch 2048]
                                           [--t-final 2.0] [--repeats 8] [--config FILE]

A revision is anything `git archive` takes (a commit, a tag, HEAD~1), or `.` for the working
tree as it is. This machine's speed drifts by tens of per cent within minutes, so two rates
measured one after the other can mislead; called in turns, the two programs meet the same
drift, and their fastest calls are compared. `--config FILE` times the chunk program of a sweep
config instead (a landing, say), with runs = chunk = --batch and the file's precision and end
time. Each revision's program is traced and exported
(`jax.export`) in a subprocess that imports that revision's quadhybrid (from `git archive`
into a temporary directory), with the same config text, so only the programs differ; this
process compiles and runs both. Prints JSON lines (machine first): one `revision` line per
revision (its export's wall time: the subprocess's start, tracing and lowering; the compile
of the exported program; min, median and max seconds per call; run-steps/s at the fastest
call) and a
`revision_ratio` line (A's fastest call over B's: above 1, B is faster).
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

# Run in the revision's tree (its quadhybrid first on sys.path): trace the chunk program of
# the config text in argv[1] and write its serialized export to argv[2].
EXPORT = """
import sys
from quadhybrid import devices
devices.configure(1)
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
from quadhybrid.config import parse_config
from quadhybrid.sweep import make_chunk_fn
import dataclasses
cfg = parse_config(open(sys.argv[1], encoding="utf-8").read())
if len(sys.argv) > 3:  # the batch: runs = chunk
    cfg = dataclasses.replace(cfg, runs=int(sys.argv[3]), chunk=int(sys.argv[3]))
fn, _ = make_chunk_fn(cfg, 1)
dt = jnp.float64 if cfg.precision == "float64" else jnp.float32
exp = jax.export.export(fn)(jax.ShapeDtypeStruct((cfg.chunk,), jnp.int32),
                            jax.ShapeDtypeStruct((cfg.chunk, 0), dt))
open(sys.argv[2], "wb").write(exp.serialize())
"""


def add_chunk_arguments(ap, t_final=2.0, repeats=8, timed="timed calls of each program"):
    """The take-off chunk's options these side-by-side tools share: --precision, --batch,
    --t-final [s] and --repeats."""
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"])
    ap.add_argument("--batch", type=int, default=2048, help="runs per chunk")
    ap.add_argument("--t-final", type=float, default=t_final, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=repeats, help=timed)


def check_chunk_arguments(args, script, dt=0.001):
    """Refuse a batch or a repeat count below 1, or an end time that is not finite or holds
    no step of dt [s] (NaN and inf included)."""
    if (args.batch < 1 or args.repeats < 1 or not math.isfinite(args.t_final)
            or not args.t_final >= dt):
        raise SystemExit(f"{script}: --batch and --repeats must be >= 1, --t-final finite "
                         f"and >= dt = {dt} s (got {args.batch}, {args.repeats}, "
                         f"{args.t_final})")


def tree_of(rev, root, into):
    """A directory holding revision `rev`'s tracked files (`.`: the working tree itself)."""
    if rev == ".":
        return root
    os.makedirs(into)
    archive = subprocess.run(["git", "-C", root, "archive", rev], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", into], input=archive, check=True)
    return into


def export(tree, config_path, out_path, batch=None):
    """Trace and export the chunk program of the config at config_path with the quadhybrid of
    `tree`, into out_path (runs = chunk = batch, when given)."""
    env = dict(os.environ, PYTHONPATH=tree)
    extra = [] if batch is None else [str(batch)]
    r = subprocess.run([sys.executable, "-c", EXPORT, config_path, out_path, *extra], cwd=tree,
                       env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"compare_revisions.py: exporting from {tree} failed:\n{r.stderr}")


def main():
    ap = argparse.ArgumentParser(  # no abbreviations: --config checks the options' full names
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False)
    ap.add_argument("revisions", nargs=2, metavar="REV", help="two revisions (`.`: the tree)")
    add_chunk_arguments(ap)
    ap.add_argument("--config", metavar="FILE",
                    help="a sweep config (TOML, random sampling) instead of the nominal "
                         "take-off: its chunk program with runs = chunk = --batch, its own "
                         "precision and t_final")
    args = ap.parse_args()
    if args.config is not None:
        given = [a for a in sys.argv[1:] if a.split("=")[0] in ("--precision", "--t-final")]
        if given:
            raise SystemExit(f"compare_revisions.py: --config takes the precision and the end "
                             f"time from its file; drop {', '.join(given)}")
        from quadhybrid.config import ConfigError, load_config
        try:
            file_cfg = load_config(args.config)
        except (ConfigError, OSError) as e:
            raise SystemExit(f"compare_revisions.py: --config {args.config}: {e}")
        if file_cfg.sampling != "random":  # the programs take no quasi-random points here
            raise SystemExit(f"compare_revisions.py: --config {args.config}: sampling = "
                             f"{file_cfg.sampling!r}; only random sampling is supported")
        args.precision, args.t_final = file_cfg.precision, file_cfg.t_final
    check_chunk_arguments(args, "compare_revisions.py",
                          0.001 if args.config is None else file_cfg.dt)

    from quadhybrid import devices
    devices.configure(1)
    import _common  # noqa: E402  (after the device count is set)
    import jax
    import jax.numpy as jnp

    root = subprocess.run(["git", "-C", os.path.dirname(os.path.abspath(__file__)),
                           "rev-parse", "--show-toplevel"], check=True, capture_output=True,
                          text=True).stdout.strip()
    if args.config is None:
        text = _common.TAKEOFF.format(runs=args.batch, chunk=args.batch, seed=0,
                                      precision=args.precision, t_final=args.t_final, dt=0.001)
        dt_s = 0.001
    else:
        text, dt_s = file_cfg.source, file_cfg.dt  # the file's TOML text, as load_config read it
    _common.emit(_common.machine())
    progs = []
    with tempfile.TemporaryDirectory() as tmp:
        config_path = os.path.join(tmp, "config.toml")
        with open(config_path, "w", encoding="utf-8") as f:
            f.write(text)
        for i, rev in enumerate(args.revisions):
            tree = tree_of(rev, root, os.path.join(tmp, f"tree{i}"))
            path = os.path.join(tmp, f"program{i}.bin")
            t0 = time.perf_counter()
            export(tree, config_path, path, args.batch)
            export_s = time.perf_counter() - t0
            with open(path, "rb") as f:
                exp = jax.export.deserialize(bytearray(f.read()))
            dt = jnp.float64 if args.precision == "float64" else jnp.float32
            call_args = (jnp.arange(args.batch, dtype=jnp.int32), jnp.zeros((args.batch, 0), dt))
            t0 = time.perf_counter()
            compiled = jax.jit(exp.call).lower(*call_args).compile()
            compile_s = time.perf_counter() - t0
            jax.block_until_ready(compiled(*call_args))  # the first call also pays for buffers
            progs.append((rev, (export_s, compile_s), compiled, call_args, []))
    for _ in range(args.repeats):
        for _, _, compiled, call_args, times in progs:
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*call_args))
            times.append(time.perf_counter() - t0)
    steps = int(round(args.t_final / dt_s))
    what = {} if args.config is None else {"config": args.config}
    for rev, (export_s, compile_s), _, _, times in progs:
        _common.emit({"bench": "revision", **what, "revision": rev, "precision": args.precision,
                      "batch": args.batch, "t_final": args.t_final, "export_s": export_s,
                      "compile_s": compile_s, "min_s": min(times),
                      "median_s": statistics.median(times), "max_s": max(times),
                      "run_steps_per_s_at_min": args.batch * steps / min(times)})
    (a, *_, ta), (b, *_, tb) = progs
    _common.emit({"bench": "revision_ratio", **what, "a": a, "b": b, "precision": args.precision,
                  "batch": args.batch, "a_min_over_b_min": min(ta) / min(tb),
                  "a_median_over_b_median": statistics.median(ta) / statistics.median(tb)})


if __name__ == "__main__":
    main()
