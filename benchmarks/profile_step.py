"""Where a step of the sweep engine spends its time: XLA's own per-kernel timings of one chunk.

    python benchmarks/profile_step.py [--precision float32] [--batch 2048] [--t-final 0.5]
                                      [--devices 1] [--top 12] [--from-share 0]

Compiles the nominal take-off chunk (as throughput.py), runs it once warm, then once under
`jax.profiler` with a Perfetto trace, and reads the trace's events: each is one kernel ("thunk")
XLA's CPU runtime executed, a fused loop over the batch, a copy, a condition or a loop.
Self time is an event's duration less that of the events nested inside it. The profiler keeps
about a thousand steps' events, so a trace from the start never reaches a 2 s chunk's free
flight: `--from-share S` starts the trace once S of the plain call's wall time has passed (the
call already running), so that the profile is of the chunk's later steps (`--t-final 2.0
--from-share 0.7`: about its last 850 steps, the end of the lift-offs and the FF law's
flight), and the per-step figures are over the steps the trace holds (estimated as below).
Prints JSON lines (machine first):

- `profile`: run-steps, kernels per step (instructions of the compiled program; the
  runtime's "end: X" completion markers are timed apart) and how many of them are fused
  loops over the batch, µs per step, ns per run-step, the share of the time in kernels
  shorter than 2 µs (the per-kernel cost of the runtime, not the arithmetic), and the
  share of the steps the trace holds (the upper decile of the batched fusions' counts per
  step: those of the laws and modes the window reaches run once a step, the others never;
  under 1 the profiler dropped events, and the numbers are not to be read; a warning says
  so; the deciles go to stderr);
- `profile_class`: self time by kind of kernel and the layout of its output in memory: a
  fused loop over (B,) arrays, over run-major (B, k) arrays (B the major dimension: a run's
  k values side by side, so a component is a strided slice), over component-major ones (B
  minor), conditions, loops, copies, and the rest;
- `profile_phase`: self time by phase of the step (`integrate._run`'s named scopes: the
  sensor draws, the sample, the settle, the flow with its law(s) and the monitor's reading,
  the events, the monitor's update; the rest between them: `phase_of`), each kernel's
  completion marker counted in its time, and its kernels per step (the profile line's
  kind of count);
- `profile_top`: the kernels with the most self time, with their output shape, how many HLO
  operations each fuses, and the JAX operation it came from.

The timings come from the profiler, so they include its overhead (the wall time of the
traced call is printed beside that of the plain one). This is the measurement behind the
report's "what bounds the engine".
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def self_times(events):
    """{name: (self µs, count)} of complete ('X') trace events, nesting per thread by time."""
    by_thread = collections.defaultdict(list)
    for e in events:
        by_thread[(e.get("pid"), e.get("tid"))].append(e)
    self_us = collections.Counter()
    count = collections.Counter()
    for es in by_thread.values():
        es.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack = []
        for e in es:
            while stack and stack[-1]["ts"] + stack[-1]["dur"] <= e["ts"]:
                stack.pop()
            if stack:
                self_us[stack[-1]["name"]] -= e["dur"]
            self_us[e["name"]] += e["dur"]
            count[e["name"]] += 1
            stack.append(e)
    return {k: (self_us[k], count[k]) for k in count}


def hlo_index(text):
    """{instruction name: (output shape, opcode, op_name, fused op count)} of an HLO dump."""
    bodies = {}
    for m in re.finditer(r"^%([\w.\-]+) .*?^}", text, re.M | re.S):
        bodies[m.group(1)] = len(re.findall(r"= \S+ [a-z][\w\-]*\(", m.group(0)))
    out = {}
    inst = re.compile(r"^\s+(?:ROOT )?%([\w.\-]+) = (\(.*?\)|\S+) ([a-z][\w\-]*)\((.*)$", re.M)
    for m in inst.finditer(text):
        name, shape, op, rest = m.groups()
        calls = re.search(r"calls=%([\w.\-]+)", rest)
        op_name = re.search(r'op_name="([^"]*)"', rest)
        out[name] = (shape, op, op_name.group(1) if op_name else "",
                     bodies.get(calls.group(1), 0) if calls and op == "fusion" else 1)
    return out


#: the step's phases, as `integrate._run` names them (`jax.named_scope`), in step order
PHASES = ("draw", "sample", "settle", "flow", "events", "monitor")


def phase_of(op_name):
    """The step phase a kernel belongs to: the outermost of PHASES in its op_name's path,
    also as a transform writes it (`vmap(flow)`), so an event's own flow counts as
    "events"; else "between phases": the loops' and conditions' own kernels, the carry's
    copies, the status and finite checks, and any kernel XLA gives no op_name (a copy it
    inserts). A fusion carries its root instruction's op_name, so one that XLA fuses across
    a phase boundary counts wholly in its root's phase."""
    for part in op_name.split("/"):
        bare = re.sub(r"^(?:[\w.\-]+\()+|\)+$", "", part)  # vmap(jvp(flow)) -> flow
        if bare in PHASES:
            return bare
    return "between phases"


def classify(name, shape, op, batch):
    """Kind of kernel and the layout of its output in memory, with B the per-device batch: a
    two-dimensional output is run-major when B is its major (outer) dimension, so a run's k
    values lie side by side, and component-major when B is its minor one ({…} in HLO lists
    the dimensions minor first)."""
    if name.startswith("end: "):
        return "runtime: kernel completion"
    if op in ("conditional", "while", "call"):
        return op
    if op == "copy" or op.startswith("copy"):
        return "copy"
    m = re.match(r"\w+\[([\d,]*)\](?:\{([\d,]*)\})?", shape)
    if op != "fusion" or m is None:
        return "other"
    d = [int(x) for x in m.group(1).split(",") if x]
    minor_first = [int(x) for x in (m.group(2) or "").split(",") if x] or list(
        range(len(d)))[::-1]  # no layout given: row-major
    if d == [batch]:
        return "fusion (B,)"
    if len(d) == 2 and batch in d:
        b = d.index(batch)
        return ("fusion, component-major (B minor)" if minor_first[0] == b
                else "fusion, run-major (B major)")
    if batch in d:
        return "fusion, other batched"
    return "fusion, unbatched (scalars, counters)"


def takeoff_chunk(precision, batch, devices, t_final=2.0):
    """Make `devices` host devices, print the machine line; the nominal take-off chunk:
    (_common, its jitted chunk function, SimConfig, indices (B,), u (B, 0)), B = `batch`
    rounded up to a multiple of the devices."""
    from quadhybrid.devices import configure

    configure(devices)
    import _common as c
    import jax

    c.emit({"bench": "machine", **c.machine()})
    n_dev = len(jax.local_devices())
    B = -(-batch // n_dev) * n_dev
    cfg = c.takeoff_config(B, precision, t_final=t_final)
    fn, sim = c.make_chunk_fn(cfg, n_dev)
    return (c, fn, sim, *c.chunk_args(cfg))


def profiled(call, who, after_s=0.0, wait=None):
    """Run call() under `jax.profiler` with a Perfetto trace: (its wall time [s], the trace's
    events); `who` names the script in the error if this JAX build writes no such trace.

    after_s > 0: call() only dispatches (JAX runs it asynchronously) and wait(its result)
    blocks; the trace starts after_s seconds into the call, and the wall time is the call's."""
    import jax

    with tempfile.TemporaryDirectory() as tmp:
        if after_s > 0:
            t0 = time.perf_counter()
            out = call()
            time.sleep(max(0.0, after_s - (time.perf_counter() - t0)))
            if all(x.is_ready() for x in jax.tree_util.tree_leaves(out)):
                raise SystemExit(f"{who}: the call ended before the trace was to start "
                                 f"({after_s:.2f} s into it); use a smaller --from-share")
            jax.profiler.start_trace(tmp, create_perfetto_trace=True)
            wait(out)
        else:
            jax.profiler.start_trace(tmp, create_perfetto_trace=True)
            t0 = time.perf_counter()
            call()
        wall = time.perf_counter() - t0
        jax.profiler.stop_trace()
        files = glob.glob(os.path.join(tmp, "**", "*perfetto_trace.json.gz"), recursive=True)
        if not files:
            raise SystemExit(f"{who}: the profiler wrote no Perfetto trace under {tmp}; this "
                             "JAX build cannot be profiled this way")
        with gzip.open(files[0]) as f:
            trace = json.load(f)
    return wall, trace["traceEvents"] if isinstance(trace, dict) else trace


def chunk_parser(doc, batch):
    """An argument parser whose --help prints `doc`, with the take-off chunk's options
    (`takeoff_chunk`'s): --precision, --batch (default `batch`) and --devices. Shared with
    profile_compile.py."""
    ap = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--precision", default="float32", choices=["float32", "float64"],
                    help="precision of the program")
    ap.add_argument("--batch", type=int, default=batch,
                    help="runs per chunk")
    ap.add_argument("--devices", type=int, default=1,
                    help="host CPU devices the chunk is sharded over")
    return ap


def main():
    ap = chunk_parser(__doc__, batch=2048)
    ap.add_argument("--t-final", type=float, default=0.5,
                    help="simulated seconds of the profiled chunk")
    ap.add_argument("--top", type=int, default=12,
                    help="how many of the costliest kernels to list")
    ap.add_argument("--from-share", type=float, default=0.0,
                    help="start the trace once this share of the plain call's wall time has "
                         "passed (0: from the start)")
    args = ap.parse_args()
    if args.batch <= 0 or args.t_final <= 0 or args.devices <= 0:
        raise SystemExit("profile_step.py: --batch, --t-final and --devices must be positive, "
                         f"got {args.batch}, {args.t_final}, {args.devices}")
    if not 0 <= args.from_share < 1:  # NaN included
        raise SystemExit(f"profile_step.py: --from-share must be in [0, 1), got {args.from_share}")
    import jax

    c, fn, sim, idx, u = takeoff_chunk(args.precision, args.batch, args.devices, args.t_final)
    n_dev = len(jax.local_devices())
    B = idx.shape[0]
    compiled = fn.lower(idx, u).compile()
    index = hlo_index(compiled.as_text())
    jax.block_until_ready(compiled(idx, u))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(idx, u))
    plain = time.perf_counter() - t0
    if args.from_share > 0:
        traced, events = profiled(lambda: compiled(idx, u), "profile_step.py",
                                  args.from_share * plain, jax.block_until_ready)
    else:
        traced, events = profiled(lambda: jax.block_until_ready(compiled(idx, u)),
                                  "profile_step.py")
    # kernels only: the runtime's own spans and Python frames (names with '$') are containers
    # Python frames ('$…'), the client's and the executor's spans contain the kernels;
    # "end: X" marks the runtime's completion of kernel X (counted apart)
    kernels = [e for e in events if e.get("ph") == "X" and "dur" in e
               and not e["name"].startswith(("$", "ThunkExecutor", "CommonPjRt", "Pjit"))]
    if not kernels:
        raise SystemExit("profile_step.py: the trace holds no kernel of the program")
    st = self_times(kernels)
    total = sum(v for v, _ in st.values())
    B_dev = B // n_dev
    # kernels: the events that are instructions of the compiled program (not the runtime's
    # completion markers, nor spans the HLO does not name)
    prog = {name: vk for name, vk in st.items() if name in index}
    short = sum(v for v, k in prog.values() if v / k < 2.0)
    batched_k = [k for name, (_, k) in prog.items() if index[name][1] == "fusion"
                 and re.search(rf"[\[,]{B_dev}[\],]", index[name][0])]
    batched = sum(batched_k)
    # The batched fusions of the laws and modes the window reaches run once a step, those of
    # the others (the FF law's, in the take-off's first steps) never, so the upper decile of
    # their counts per step is the share of the steps the trace holds: 1.0, unless the
    # profiler dropped events (its buffer holds a few hundred thousand; then the numbers are
    # not to be read). (The median was used until the FF law's fusions outnumbered them.)
    # A trace from a later point holds the chunk's last steps: as many as that decile's count.
    per = sorted(k / (sim.n_steps * n_dev) for k in batched_k)
    recorded = round(per[(9 * len(per)) // 10], 3) if per else None
    print("profile_step.py: batched fusions' runs per step, deciles:",
          [round(per[(i * len(per)) // 10], 2) for i in range(10)], file=sys.stderr)
    n = sim.n_steps if args.from_share == 0 or not recorded else recorded * sim.n_steps
    span_s = (max(e["ts"] + e["dur"] for e in kernels) - min(e["ts"] for e in kernels)) / 1e6
    if args.from_share > 0:
        print(f"profile_step.py: the trace holds about the last {n:.0f} of "
              f"{sim.n_steps} steps", file=sys.stderr)
        if span_s < 0.9 * (traced - args.from_share * plain):  # events missing at its end
            print(f"profile_step.py: the trace's kernels span {span_s:.2f} s of the "
                  f"{traced - args.from_share * plain:.2f} s traced (the profiler dropped "
                  "events); use a larger --from-share", file=sys.stderr)
    elif recorded is not None and recorded < 0.95:
        print(f"profile_step.py: the trace holds only {recorded:.0%} of the steps (the "
              "profiler dropped events); use a shorter --t-final", file=sys.stderr)
    c.emit({"bench": "profile", "precision": args.precision, "batch": B, "devices": n_dev,
            "steps": sim.n_steps, "from_share": args.from_share, "steps_traced": round(n),
            "wall_s_plain": round(plain, 4), "wall_s_traced": round(traced, 4),
            "kernels_per_step": round(sum(k for _, k in prog.values()) / n / n_dev, 1),
            "batched_fusions_per_step": round(batched / n / n_dev, 1),
            "us_per_step": round(total / n / n_dev, 1),
            "recorded_share_of_steps": recorded,
            "ns_per_run_step": round(total * 1e3 / (n * B), 1),
            "share_in_kernels_under_2us": round(short / total, 3),
            "share_in_completion_markers": round(sum(
                v for name, (v, _) in st.items() if name.startswith("end: ")) / total, 3)})
    classes = collections.defaultdict(lambda: [0.0, 0])
    for name, (v, k) in st.items():
        shape, op, _, _ = index.get(name, ("", "other", "", 0))
        cl = classify(name, shape, op, B_dev)
        classes[cl][0] += v
        classes[cl][1] += k
    for cl, (v, k) in sorted(classes.items(), key=lambda kv: -kv[1][0]):
        c.emit({"bench": "profile_class", "precision": args.precision, "class": cl,
                "share": round(v / total, 3), "per_step": round(k / n / n_dev, 1),
                "us_each": round(v / k, 2)})
    # a phase's time holds its kernels' completion markers; its count, its kernels alone
    # (as the profile line's kernels per step)
    phases = collections.defaultdict(lambda: [0.0, 0])
    for name, (v, k) in st.items():
        target = name[len("end: "):] if name.startswith("end: ") else name
        ph = phase_of(index.get(target, ("", "", "", 0))[2])
        phases[ph][0] += v
        if name in index:
            phases[ph][1] += k
    for ph in PHASES + ("between phases",):
        v, k = phases.get(ph, (0.0, 0))
        c.emit({"bench": "profile_phase", "precision": args.precision, "phase": ph,
                "share": round(v / total, 3), "kernels_per_step": round(k / n / n_dev, 1),
                "us_per_step": round(v / n / n_dev, 1),
                "ns_per_run_step": round(v * 1e3 / (n * B), 1)})
    for name, (v, k) in sorted(st.items(), key=lambda kv: -kv[1][0])[:args.top]:
        shape, op, op_name, size = index.get(name, ("?", "?", "", 0))
        c.emit({"bench": "profile_top", "precision": args.precision, "kernel": name,
                "shape": shape, "fused_ops": size, "share": round(v / total, 4),
                "us_each": round(v / k, 1), "per_step": round(k / n / n_dev, 2),
                "from": re.sub(r"(jit\(local\)/|closed_call/)", "", op_name)[-90:]})


if __name__ == "__main__":
    main()
