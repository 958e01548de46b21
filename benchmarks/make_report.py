"""Regenerate benchmarks/REPORT.md (tables, plots, machine description) in one command:

    python benchmarks/make_report.py [--quick] [--million] [--from-results]

Runs throughput.py, peers.py, accuracy.py and scaling.py as subprocesses (so each gets its
own device configuration), keeps their JSON lines in benchmarks/results/ (not committed) and
writes REPORT.md and its figures in benchmarks/report/. --quick uses small batches and run
counts (minutes); --from-results re-renders from the kept JSON lines without running.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
FIGS = os.path.join(HERE, "report")

PROFILES = {
    "quick": {
        "throughput_1dev": ["--batches", "256", "1024", "4096", "--repeats", "2",
                            "--floor-forms", "engine", "scalar", "scalar_poly",
                            "--law-floors", "ff", "tl"],
        "throughput_2dev": ["--batches", "1024", "4096", "--repeats", "5", "--devices", "2",
                            "--no-floor", "--one-device-too"],
        "throughput_unroll": ["--batches", "1024", "--precision", "float32", "--unroll", "1",
                              "2", "--repeats", "2", "--no-floor"],
        "peers_f64": ["--precision", "float64", "--batch", "1024", "--scipy-runs", "2",
                      "--diffrax-batch", "1024", "--repeats", "2"],
        "peers_f32": ["--precision", "float32", "--batch", "1024", "--skip", "scipy",
                      "--diffrax-batch", "1024", "--repeats", "2"],
        # the engine on both cores (the CLI's default) against numpy on one, in one process
        "peers2_f64": ["--precision", "float64", "--batch", "2048", "--skip", "scipy",
                       "diffrax", "--devices", "2", "--repeats", "3"],
        "peers2_f32": ["--precision", "float32", "--batch", "2048", "--skip", "scipy",
                       "diffrax", "--devices", "2", "--repeats", "3"],
        "accuracy": ["--dts", "0.004", "0.002", "0.001", "--runs", "1", "--batch", "256",
                     "--event-iters", "1", "2", "4", "8", "12"],
        # three computed sizes (whole 4096-run chunks: 1, 2 and 4), so the largest checks
        # the line fitted through the other two (1000 and 4000 were both one chunk)
        "scaling": ["--runs", "1000", "8000", "16000", "--devices", "1", "2", "4",
                    "--device-runs", "4096"],
        "profile_f32": ["--precision", "float32", "--batch", "2048"],
        "profile_f64": ["--precision", "float64", "--batch", "2048"],
        "stretches_f32": ["--precision", "float32", "--batch", "2048"],
        "stretches_f64": ["--precision", "float64", "--batch", "2048"],
        "compile_1dev": ["--precision", "float32", "--batch", "1024", "--devices", "1"],
        "compile_2dev": ["--precision", "float32", "--batch", "1024", "--devices", "2"],
        "trig_f64": ["--precision", "float64", "--batch", "2048", "--law-floors", "tl", "ff"],
        "trig_f32": ["--precision", "float32", "--batch", "2048", "--law-floors", "tl", "ff"],
    },
    "full": {
        "throughput_1dev": ["--batches", "256", "1024", "4096", "16384", "65536",
                            "--repeats", "3", "--floor-forms", "engine", "scalar",
                            "scalar_poly", "--law-floors", "ff", "tl"],
        "throughput_2dev": ["--batches", "1024", "4096", "16384", "65536", "--repeats", "3",
                            "--devices", "2", "--no-floor", "--one-device-too"],
        "throughput_unroll": ["--batches", "4096", "--precision", "float32", "--unroll", "1",
                              "2", "4", "--repeats", "3", "--no-floor"],
        "peers_f64": ["--precision", "float64", "--batch", "4096", "--scipy-runs", "4",
                      "--diffrax-batch", "4096", "--repeats", "3"],
        "peers_f32": ["--precision", "float32", "--batch", "4096", "--skip", "scipy",
                      "--diffrax-batch", "4096", "--repeats", "3"],
        "peers2_f64": ["--precision", "float64", "--batch", "4096", "--skip", "scipy",
                       "diffrax", "--devices", "2", "--repeats", "3"],
        "peers2_f32": ["--precision", "float32", "--batch", "4096", "--skip", "scipy",
                       "diffrax", "--devices", "2", "--repeats", "3"],
        "accuracy": ["--dts", "0.004", "0.002", "0.001", "0.0005", "--runs", "2"],
        "scaling": ["--runs", "1000", "10000", "100000", "1000000", "--devices", "1", "2", "4"],
        "profile_f32": ["--precision", "float32", "--batch", "4096"],
        "profile_f64": ["--precision", "float64", "--batch", "4096"],
        "stretches_f32": ["--precision", "float32", "--batch", "4096"],
        "stretches_f64": ["--precision", "float64", "--batch", "4096"],
        "compile_1dev": ["--precision", "float32", "--batch", "4096", "--devices", "1"],
        "compile_2dev": ["--precision", "float32", "--batch", "4096", "--devices", "2"],
        "trig_f64": ["--precision", "float64", "--batch", "4096", "--law-floors", "tl", "ff"],
        "trig_f32": ["--precision", "float32", "--batch", "4096", "--law-floors", "tl", "ff"],
    },
}
SCRIPTS = {"throughput_1dev": "throughput.py", "throughput_2dev": "throughput.py",
           "throughput_unroll": "throughput.py", "peers_f64": "peers.py",
           "peers_f32": "peers.py", "peers2_f64": "peers.py", "peers2_f32": "peers.py",
           "accuracy": "accuracy.py", "scaling": "scaling.py",
           "scaling_1m": "scaling.py", "profile_f32": "profile_step.py",
           "profile_f64": "profile_step.py", "stretches_f32": "stretches.py",
           "stretches_f64": "stretches.py", "compile_1dev": "profile_compile.py",
           "compile_2dev": "profile_compile.py", "throughput_2dev_large": "throughput.py",
           "throughput_1m_before": "throughput.py", "throughput_1m_after": "throughput.py",
           "trig_f64": "probe_trig.py", "trig_f32": "probe_trig.py",
           "throughput_gpu": "throughput.py"}
# The 1,000,000-run sweep (6-9 min on 2 cores): --million adds it to a profile; its
# fitted prediction takes the two smaller points only. The throughput that predicts it, the
# sweep's program (float32, 4096-run chunks, 2 devices), is timed just before and just
# after it: this machine's speed moves by tens of per cent within half an hour, so a rate
# timed at another moment of the run predicts the machine of that moment.
_RATE_1M = ["--batches", "4096", "--precision", "float32", "--devices", "2", "--no-floor",
            "--repeats", "2"]
MILLION = {"throughput_1m_before": _RATE_1M,
           "scaling_1m": ["--runs", "4096", "16384", "1000000", "--devices"],
           "throughput_1m_after": _RATE_1M}
# The quick profile's large batches on both cores (about 20 min here; the full profile's
# throughput_2dev holds them): --large adds them.
LARGE = {"throughput_2dev_large": ["--batches", "16384", "65536", "--repeats", "2",
                                   "--devices", "2", "--no-floor"]}
THROUGHPUT_2DEV = ("throughput_2dev", "throughput_2dev_large")
# The throughput on a GPU (--gpu; throughput.py refuses to time it on a CPU). Sized for the
# device machine some sessions are lent (15 minutes of device time in all, its start-up
# included): four programs of the GPU's own batch sizes, each compiled apart, with the floor.
GPU = {"throughput_gpu": ["--batches", "16384", "131072", "--repeats", "3", "--require-gpu"]}
#: the sections measured on this report's CPU (the Machine section's lines count these)
CPU_SECTIONS = tuple(name for name in SCRIPTS if name not in GPU)
#: the trigonometry of a section whose machine line does not record it (before session 34,
#: the library's functions in both precisions)
TRIG_UNRECORDED = "library (not recorded, before session 34)"


def run_all(profile, million=False, only=None, large=False, gpu=False):
    """Run the profile's benchmarks (only those named in `only`, if given), each writing
    results/<name>.jsonl; a failed one stops the run and leaves the others' files as they
    were."""
    os.makedirs(RESULTS, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.path.dirname(HERE) + os.pathsep
               + os.environ.get("PYTHONPATH", ""))
    todo = {**PROFILES[profile], **(MILLION if million else {}),
            **(LARGE if large and profile == "quick" else {}), **(GPU if gpu else {})}
    for name in only or ():
        if name not in todo:
            raise SystemExit(f"make_report.py: --only {name!r} is not a benchmark of the "
                             f"{profile} profile (expected one of {', '.join(todo)})")
    for name, argv in todo.items():
        if only and name not in only:
            continue
        print(f"[make_report] {name}: {SCRIPTS[name]} {' '.join(argv)}", file=sys.stderr,
              flush=True)
        path = os.path.join(RESULTS, f"{name}.jsonl")
        with open(path + ".part", "w") as f:
            r = subprocess.run([sys.executable, os.path.join(HERE, SCRIPTS[name]), *argv],
                               stdout=f, stderr=subprocess.PIPE, env=env, text=True)
        if r.returncode != 0:
            print(r.stderr[-3000:], file=sys.stderr)
            os.remove(path + ".part")
            raise SystemExit(f"{name} failed (exit {r.returncode})")
        os.replace(path + ".part", path)


def load(name):
    path = os.path.join(RESULTS, f"{name}.jsonl")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.startswith("{")]


def rows(name, bench):
    return [r for r in load(name) if r.get("bench") == bench]


def written_line(names) -> str:
    """When each benchmark's JSON lines were written (its file's time, UTC), by day: a
    section rerun on its own (`--only`) shows here."""
    import time

    days = {}
    for name in names:
        path = os.path.join(RESULTS, f"{name}.jsonl")
        if os.path.exists(path):
            t = time.gmtime(os.path.getmtime(path))
            days.setdefault(time.strftime("%Y-%m-%d", t), []).append(
                f"{name} {time.strftime('%H:%M', t)}")
    return ("- each benchmark's JSON lines written (UTC, at its end): "
            + "; ".join(f"{d}: {', '.join(v)}" for d, v in sorted(days.items())))


def fmt(x, digits=3):
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _run_spread(r):
    """A row's timed call for a table: 'median (min–max)' [s], or the one time it has."""
    if r.get("run_s_median") is None:
        return fmt(r.get("run_s"))
    span = _span([r["run_s_min"], r["run_s_max"]])
    return f"{fmt(r['run_s_median'])} ({'min = max to 3 digits' if '–' not in span else span})"


def _shape_cell(text):
    """An HLO output shape for a table: a condition's or loop's tuple by its length."""
    return text if not text.startswith("(") else f"tuple of {text.count('[')} arrays"


def _finish(fig, ax, name, xlabel, ylabel, alt):
    """Label, save to report/<name>.png and return the Markdown image line."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(FIGS, f"{name}.png"), dpi=110)
    plt.close(fig)
    return ["", f"![{alt}](report/{name}.png)"]


def throughput_rate(get=None, name="throughput_2dev"):
    """throughput.py's float32 runs/s for 4096-run chunks on 2 devices (the CLI sweeps'
    program, chunk and devices) in section `name`, or None if not measured. `get(name,
    bench)` gives the rows of a benchmark (the kept JSON lines by default)."""
    tp = [r for r in (get or rows)(name, "throughput")
          if r["precision"] == "float32" and r["batch"] == 4096]
    return tp[0]["runs_per_s"] if tp else None


def _bracket_how(before, after, pb=None, pa=None):
    """How the bracketed prediction is made, for a sentence: the rates [runs/s] timed just
    before and just after the sweep, and each one's prediction [s] where given."""
    at = [f"{x:,.0f} runs/s" + (f": {fmt(t, 4)} s" if t is not None else "")
          for x, t in ((before, pb), (after, pa))]
    return (f"the mean of the predictions from the rates timed just before ({at[0]}) and "
            f"just after ({at[1]}) the sweep")


def million_prediction(r, get=None):
    """The 1,000,000-run point's prediction from the throughput: {"pred", "ratio", "how",
    "rates"}. With the rates timed just before and just after the sweep, the mean of the two
    predictions (the sweep's time at the harmonic mean of the rates: half its runs on the
    machine of each end, to first order); without them, the throughput table's rate."""
    before, after = (throughput_rate(get, f"throughput_1m_{w}") for w in ("before", "after"))
    if before is not None and after is not None:
        (pb, _), (pa, _) = (predict_from_throughput(r, x) for x in (before, after))
        pred = round((pb + pa) / 2, 1)
        return {"pred": pred, "ratio": round(r["wall_s"] / pred, 3), "rates": (before, after),
                "how": _bracket_how(before, after, pb, pa)}
    rate = throughput_rate(get)
    pred, ratio = predict_from_throughput(r, rate)
    return {"pred": pred, "ratio": ratio, "rates": None,
            "how": "from the throughput table's rate"
                   + (f" ({rate:,.0f} runs/s)" if rate is not None else "")}


def predict_from_throughput(r, rate):
    """A CLI point's wall time predicted from the throughput: its fitted fixed cost plus the
    computed runs (whole chunks of 4096) at `rate` runs/s; (prediction [s], wall /
    prediction), or (None, None) without a rate."""
    if rate is None:
        return None, None
    pred = r["fixed_s"] + -(-r["runs"] // 4096) * 4096 / rate
    return round(pred, 1), round(r["wall_s"] / pred, 3)


def _verdict(value, target, at_least=True, strict=False):
    """'met', or 'missed by F×' with F the factor between `value` and `target` (3
    significant digits, so a miss is not rounded into a pass). `at_least`: the target is a
    floor (value ≥ target), else a ceiling (value ≤ target, or < with `strict`)."""
    if value is None:
        return "not measured"
    if at_least:
        if value >= target:
            return "met"
        return "missed (nothing measured)" if value <= 0 else f"missed by {target / value:.3g}×"
    if value < target or (value == target and not strict):
        return "met"
    return f"missed by {value / target:.3g}×"


def speedup(peer_rows, runner):
    """The engine's runs/s over the runner's, from one peers run's rows, as both the peers
    table and the targets read it: the median of the ratios of rounds timed in turns where
    the runner's row has it (`speedup_paired_median`, peers.py), else the ratio of the two
    rows' runs/s; or None."""
    by = {r["runner"]: r for r in peer_rows}
    eng, other = by.get("engine"), by.get(runner)
    if not eng or not other or not other.get("runs_per_s"):
        return None
    if other.get("speedup_paired_median"):
        return other["speedup_paired_median"]
    return eng["runs_per_s"] / other["runs_per_s"]


def scipy_own_bound(peer_rows):
    """The engine's runs/s over the rate of solve_ivp's own work alone (the scipy loop's time
    inside solve_ivp less its callbacks), or None where the scipy row lacks the split."""
    by = {r["runner"]: r for r in peer_rows}
    eng, sc = by.get("engine"), by.get("scipy")
    if not eng or not sc or not sc.get("solve_ivp_own_s"):
        return None
    return eng["runs_per_s"] * sc["solve_ivp_own_s"] / sc["runs"]


def as_accurate(engine, peer):
    """Whether the engine is at least as accurate as a peer against the float64 solution of
    the same runs (their `accuracy_f64` rows), by every measure the rows hold: no more runs
    that differ from it, a per-run tube-error difference no larger at the median, the 99th
    percentile and the largest, and no larger transition-time difference. Then a speed-up
    over that peer is one at matched accuracy even where the two float32 runners differ from
    each other beyond the tolerance. Rows without these measures (older ones) never pass."""
    from peer_numpy import largest  # a NaN one

    def measures(a, missing_dt):
        q = a.get("derr_run_quantiles") or {}
        dt = a.get("max_dt_transition")  # None: no transition compared
        return (a.get("runs_beyond_tol"), q.get("50"), q.get("99"),
                largest(a["max_derr"].values()), missing_dt if dt is None else dt)

    # a transition time compared on one side only counts against the engine, either side
    both = engine.get("max_dt_transition") is None and peer.get("max_dt_transition") is None
    e, p = measures(engine, 0.0 if both else math.inf), measures(peer, 0.0)
    # a NaN measure (a tube error NaN on one side only) compares False: never as accurate
    return (engine["runs"] == peer["runs"] and None not in e + p
            and all(x <= y for x, y in zip(e, p)))


def fmt_e(x):
    """A small difference for a table: 5.6e-07, or — where it is missing."""
    return "—" if x is None else f"{x:.1e}"


def _times(x):
    """A speed-up for a table: 4260 → '4.26e+03×', 6.3 → '6.3×'."""
    return f"{fmt(float(x))}×" if x >= 100 else f"{x:.1f}×"


def _span(xs, digits=3, form=None):
    """'lo–hi' of a list of numbers, or one number if they are all the same; `form` formats
    each (3 significant digits by default)."""
    form = form or (lambda x: fmt(float(x), digits))
    lo, hi = form(min(xs)), form(max(xs))
    return lo if lo == hi else f"{lo}–{hi}"


def targets(get=None):
    """The targets of issue 5, each measured from this report's results: a list of
    (target, measured, verdict) strings. `get(name, bench)` gives the rows of a benchmark
    (the kept JSON lines by default); a target whose benchmark is missing says "not
    measured". A speed-up is one peers run's (`speedup`: the median of the ratios of
    rounds timed in turns, or of two rows' runs/s in results from before session 30), read
    only where the peer agreed with the engine (a peer that disagreed, or whose
    agreement is not recorded, gets no verdict). Rates take the best batch (what the engine
    reaches), compile times the slowest (every sweep config must compile in time), the
    floor ratio the median over the batches (engine and floor are timed one after the
    other, so a single batch's ratio carries the machine's drift)."""
    get = get or rows
    out = []

    def peer(name, runner):
        """(engine runs/s over the runner's, agreement ok or None, engine's devices, engine
        runs, runner runs) of one peers run; the first is None if either is missing."""
        pr = get(name, "peers")
        ratio = speedup(pr, runner)
        if ratio is None:
            return None, None, None, None, None
        by = {r["runner"]: r for r in pr}
        ag = [r["ok"] for r in get(name, "agreement") if r["runner"] == runner]
        return (ratio, ag[0] if ag else None, by["engine"].get("devices", 1),
                by["engine"].get("runs"), by[runner].get("runs"))

    def peer_row(target, name, runner, goal, label):
        ratio, ok, dev, n_eng, n_peer = peer(name, runner)
        if ratio is None:
            return (target, "—", "not measured")
        measured = (f"{_times(ratio)} ({label}; the engine on {dev} "
                    f"device{'s' if dev != 1 else ''}, {n_eng} runs; {runner} {n_peer} runs)")
        if ok is None:
            return (target, measured, "not settled: the agreement check is not recorded")
        if not ok:
            truth = against_f64(name, runner)
            if truth is None:
                return (target, measured, f"not settled: {runner}'s metrics differ from the "
                        "engine's beyond the tolerance (the notes say why)")
            (e, p), tol = truth, truth[0]["tolerance"]
            def said(a):
                q = a.get("derr_run_quantiles") or {}
                return (f"{a['runs_beyond_tol']} of {a['runs']} runs beyond it, per-run Δ "
                        f"{fmt_e(q.get('50'))} median, {fmt_e(q.get('99'))} at the 99th "
                        f"percentile, {max(a['max_derr'].values()):.1e} at most")

            measured += (f"; the two differ beyond {tol:g}; against the float64 solution of "
                         f"the same runs the engine has {said(e)}, {runner} {said(p)}")
            if not as_accurate(e, p):
                return (target, measured, f"not settled: the engine is less accurate than "
                        f"{runner} against the float64 solution")
        return (target, measured, _verdict(ratio, goal))

    def against_f64(name, runner):
        """(the engine's, the runner's) `accuracy_f64` rows on the same runs, or None."""
        acc = get(name, "accuracy_f64")
        p = [r for r in acc if r["runner"] == runner]
        e = [r for r in acc if r["runner"] == "engine" and p and r["runs"] == p[0]["runs"]]
        return (e[0], p[0]) if e and p else None

    row = peer_row("≥ 1000× the per-run scipy loop (runs/s)", "peers_f64", "scipy", 1000,
                   "float64")
    bound = [scipy_own_bound(get("peers_f64", "peers"))]
    if bound[0] and row[1] != "—":
        verdict = row[2]
        if verdict == "met" and bound[0] < 1000:
            verdict = ("met against this loop, not against every one: with its own code free, "
                       f"solve_ivp's work alone would put it at {_times(bound[0])}")
        row = (row[0], f"{row[1]}; {_times(bound[0])} against solve_ivp's own work alone, a "
               "bound for any user code around it", verdict)
    out.append(row)
    for prec, tgt, both, single in (("float32", 10, "peers2_f32", "peers_f32"),
                                    ("float64", 5, "peers2_f64", "peers_f64")):
        row = peer_row(f"≥ {tgt}× numpy vectorised ({prec}, both cores in use: the engine on "
                       "two devices, numpy single-threaded on one core)", both, "numpy", tgt,
                       prec)
        one = peer(single, "numpy")[0]
        if one is not None and row[1] != "—":
            row = (row[0], f"{row[1]}; {_times(one)} with the engine on one device", row[2])
        out.append(row)
    for prec, name in (("float64", "peers_f64"), ("float32", "peers_f32")):
        out.append(peer_row(f"ahead of diffrax ({prec}, matched accuracy)", name, "diffrax",
                            1, prec))
    t1 = get("throughput_1dev", "throughput")
    fr = [r for r in t1 if r.get("engine_over_floor")]
    if fr:
        # each precision apart (its floor and engine both change with it): a median over
        # both would lie between them, outside either's range
        said, verdicts = [], []
        for prec in ("float32", "float64"):
            fl = [r["engine_over_floor"] for r in fr if r["precision"] == prec]
            if not fl:
                continue
            med = statistics.median(fl)
            batches = [r["batch"] for r in fr if r["precision"] == prec]
            said.append(f"{prec}: {fmt(med)}× median, {_span(fl)}× over the batches "
                        f"{min(batches):,}–{max(batches):,}")
            verdicts.append((_verdict(med, 3, at_least=False), prec))
        verdict = ("not measured" if not verdicts else
                   "met" if all(v == "met" for v, _ in verdicts) else
                   ", ".join(f"{v} ({prec})" for v, prec in verdicts))
        out.append(("engine ≤ 3× the bare-FF floor per run-step (the floor in the engine's "
                    "formulation)", "; ".join(said) + " (one device)", verdict))
    else:
        out.append(("engine ≤ 3× the bare-FF floor per run-step", "—", "not measured"))
    t2 = [r for name in THROUGHPUT_2DEV for r in get(name, "throughput")]
    for prec, tgt in (("float32", 30e6), ("float64", 10e6)):
        rs = [r["run_steps_per_s"] for r in t2 if r["precision"] == prec]
        devs = sorted({r.get("devices") for r in t2 if r["precision"] == prec} - {None})
        on = f"{'/'.join(map(str, devs)) or '2'} devices"
        out.append((f"≥ {tgt / 1e6:.0f} M run-steps/s, {prec} ({on})",
                    f"{_span(rs, form=lambda x: f'{x / 1e6:.2f}')} M over the batches (the "
                    "verdict takes the best)" if rs else "—",
                    _verdict(max(rs), tgt) if rs else "not measured"))
    big = [r for r in get("scaling_1m", "scaling_prediction") if r["runs"] == 1_000_000]
    if big:
        r = big[0]
        rss = [x["peak_rss_mib"] for x in get("scaling_1m", "scaling_runs")
               if x["runs"] == 1_000_000 and x.get("peak_rss_mib") is not None]
        mp = million_prediction(r, get)
        pred, ratio = mp["pred"], mp["ratio"]
        checks = {"memory": None if not rss else rss[0] < 2048,
                  "time": None if ratio is None else abs(ratio - 1) <= 0.2}
        missed = [k for k, ok in checks.items() if ok is False]
        unmeasured = [k for k, ok in checks.items() if ok is None]
        verdict = ("missed: " + ", ".join(missed) if missed else
                   "not measured: " + ", ".join(unmeasured) if unmeasured else "met")
        out.append(("1,000,000-run sweep through the CLI: peak RSS < 2 GiB, time within "
                    "±20 % of the throughput's prediction",
                    f"{r['wall_s']:.0f} s against {fmt(pred, 4)} s predicted, {mp['how']} "
                    f"(ratio {fmt(ratio)}; the CLI points' own fit: ratio "
                    f"{fmt(r.get('ratio'))}), "
                    f"peak RSS {rss[0] if rss else '—'} MiB", verdict))
    else:
        out.append(("1,000,000-run sweep through the CLI", "—", "not measured (--million)"))
    comp = {d: [r["compile_s"] for r in t if r.get("compile_s") is not None]
            for d, t in ((1, t1), (2, t2))}
    allc = comp[1] + comp[2]
    verdict = "not measured"
    if allc:
        verdict = _verdict(max(allc), 20, at_least=False, strict=True)
        if verdict != "met":
            verdict += f" (the slowest; {sum(c < 20 for c in allc)} of {len(allc)} under 20 s)"
    out.append(("compile time of a sweep config < 20 s",
                "; ".join(f"{_span(c)} s on {d} device{'s' if d > 1 else ''}"
                          for d, c in comp.items() if c) or "—", verdict))
    return out


def _cores_line():
    """The machine's core count as the sections recorded it when measured (older results did
    not record it: then the rendering machine's, said so)."""
    counts = {name: m[0]["cpu_count"] for name in CPU_SECTIONS
              if (m := [r for r in load(name) if r.get("bench") == "machine"])
              and m[0].get("cpu_count")}
    with_lines = [name for name in CPU_SECTIONS if load(name)]
    if not counts:
        return (f"- {os.cpu_count()} cores (counted when rendering: the results did not "
                "record it); the CLI runs one XLA CPU device per core by default.")
    n = ", ".join(str(c) for c in sorted(set(counts.values())))
    rest = len(with_lines) - len(counts)
    return (f"- {n} cores (recorded by {len(counts)} of the {len(with_lines)} sections; "
            f"{'the others predate the record' if rest else 'all of them'}); the CLI runs one "
            "XLA CPU device per core by default.")


def gpu_section(machine_rows, gpu_rows):
    """The lines of the GPU's throughput table (`throughput.py --require-gpu` on a GPU:
    results/throughput_gpu.jsonl, brought back from the machine that ran it), or the line
    saying how to measure it."""
    command = "`python benchmarks/make_report.py --quick --gpu --only throughput_gpu`"
    head = ["", "## On a GPU (`benchmarks/throughput.py --require-gpu`)", ""]
    if not gpu_rows:
        return head + [f"Not measured: no GPU was lent to a session so far. {command} on a "
                       "machine with one measures it (throughput.py refuses to time this "
                       "section on a CPU)."]
    m = (machine_rows or [{}])[0]
    out = head + [f"The same throughput script and take-off sweep on {m.get('device_kind')} "
                  f"({m.get('platform')}; JAX {m.get('jax')}, Python {m.get('python')}, "
                  f"host CPU {m.get('cpu_model', m.get('cpu'))}, {m.get('cpu_count')} cores; "
                  f"trigonometry {m.get('trig', TRIG_UNRECORDED)}), by {command}. The "
                  "CPU's targets above are not judged on it.", "",
                  "| precision | batch | compile [s] | run [s]: median (min–max) | run-steps/s "
                  "| runs/s | floor run-steps/s | engine / floor |",
                  "|---|---|---|---|---|---|---|---|"]
    for r in gpu_rows:
        out.append(f"| {r['precision']} | {r['batch']} | {r['compile_s']} | {_run_spread(r)} | "
                   f"{r['run_steps_per_s']:,} | {r['runs_per_s']} | "
                   f"{fmt(r.get('floor_run_steps_per_s'))} | {fmt(r.get('engine_over_floor'))} |")
    return out


def trig_section(trig_rows):
    """The lines of the trigonometry table (`probe_trig.py` rows), or [] without rows."""
    if not trig_rows:
        return []
    out = ["", "## The trigonometry's choice (`benchmarks/probe_trig.py`)", "",
           "The take-off chunk (one device) and the law floors compiled under each choice of "
           "`quadhybrid.trig` (XLA's library sin, cos, exp and atan2, or the polynomials), "
           "each traced after `jax.clear_caches()`, and called in turns; each speed-up is the "
           "median of the rounds' ratios over the library's program of the same kind. The "
           "default takes the polynomials in float64 and the library's functions in float32 "
           "(session 34, from this probe).", "",
           "| precision | batch | program | choice | compile [s] | ns per run-step: median "
           "(min–max) | × the library's | same transitions; max Δ tube error |",
           "|---|---|---|---|---|---|---|---|"]
    for r in trig_rows:
        same = ("—" if "same_transitions" not in r else
                f"{'yes' if r['same_transitions'] else 'NO'}; {fmt_e(r['max_err_diff'])}")
        out.append(f"| {r['precision']} | {r['batch']} | {r['program'].replace('_', ' ')} | "
                   f"{r['choice']} | {fmt(r.get('compile_s'))} | "
                   f"{r['ns_per_run_step']:,.0f} "
                   f"({_span([r['ns_min'], r['ns_max']], form=lambda x: f'{x:,.0f}')}) | "
                   f"{fmt(r.get('speedup_over_library'))} "
                   f"({_span([r['speedup_min'], r['speedup_max']])}) | {same} |")
    return out


def render(profile):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(FIGS, exist_ok=True)
    out = ["# Benchmark report", "",
           f"Profile: {profile} (`python benchmarks/make_report.py"
           f"{' --quick' if profile == 'quick' else ''}"
           f"{' --million' if rows('scaling_1m', 'scaling_prediction') else ''}"
           f"{' --large' if profile == 'quick' and rows(*LARGE, 'throughput') else ''}` runs "
           "every section below). A section rerun alone (`--only NAME`) replaces only its own "
           "rows, so the sections may come from different runs: the Machine section gives the "
           "time each section's rows were written. "
           "Times are medians over repeats, with their min–max where the table has room (all "
           "of them in the JSON lines, benchmarks/results/, which are not committed), except "
           "the scipy loop and the CLI's scaling points, each one timed run, and a row of two "
           "repeats, whose median is their mean; compile "
           "is timed apart; the ratios of a table come from one process run on the same "
           "inputs.", ""]
    mach = (load("throughput_1dev") or [{}])[0]
    out += ["## Machine", "", f"- device: {mach.get('device_kind')} ({mach.get('platform')}), "
            f"JAX {mach.get('jax')}, Python {mach.get('python')}, CPU {mach.get('cpu')}"
            f"{', ' + mach['cpu_model'] if mach.get('cpu_model') else ''}",
            f"- trigonometry (quadhybrid.trig): {mach.get('trig', TRIG_UNRECORDED)}",
            _cores_line()]
    # Sections run on another CPU (results kept from another session's machine), or under
    # another trigonometry, say so.
    unrecorded = "CPU not recorded"
    machines = {name: m[0] for name in CPU_SECTIONS
                if (m := [r for r in load(name) if r.get("bench") == "machine"])}
    cpu_of = {name: m.get("cpu_model", unrecorded) for name, m in machines.items()}
    for field, missing, what, after in (
            ("cpu_model", unrecorded, "different (or unrecorded) CPUs", ""),
            ("trig", TRIG_UNRECORDED, "different trigonometry choices",
             " (a float32 program is the same under both: the library's functions)")):
        groups = {}
        for name, m in machines.items():
            groups.setdefault(m.get(field, missing), []).append(name)
        if len(groups) > 1:
            out += [f"- the sections' JSON lines come from {what}: "
                    + "; ".join(f"{k}: {', '.join(v)}" for k, v in groups.items()) + after]
    out += [written_line(SCRIPTS), ""]
    # The verdicts and what bounds each miss first; the tables they come from after them.
    out += ["## Targets of issue 5, measured in this report", "",
            "Each verdict is computed from the tables below (`make_report.targets`); the "
            "notes after this table say what bounds each miss and what was tried.", "",
            "| target | measured | verdict |", "|---|---|---|"]
    out += [f"| {t} | {m} | {v} |" for t, m, v in targets()]
    notes = os.path.join(HERE, "REPORT_NOTES.md")
    if os.path.exists(notes):
        with open(notes) as f:
            out += ["", f.read().strip()]
    out += [""]

    def other_cpu(name):
        """A line for a table whose JSON lines come from another CPU than the Machine
        section's, or []."""
        cpu = cpu_of.get(name, unrecorded)
        if cpu == mach.get("cpu_model", unrecorded):
            return []
        return [f"Run on another CPU than the Machine section's: {cpu}; its ratios are from "
                "one process run on it.", ""]
    # Throughput.
    t1 = rows("throughput_1dev", "throughput")
    t2 = sorted((r for name in THROUGHPUT_2DEV for r in rows(name, "throughput")),
                key=lambda r: (r["precision"] != "float32", r["batch"]))
    out += ["## Throughput of the sweep engine (nominal take-off sweep, noisy closed loop, "
            "all metrics)", "",
            "| precision | batch | devices | compile [s] | run [s]: median (min–max) | "
            "run-steps/s | runs/s | floor run-steps/s | engine / floor |",
            "|---|---|---|---|---|---|---|---|---|"]
    for r in t1 + t2:
        out.append(f"| {r['precision']} | {r['batch']} | {r['devices']} | {r['compile_s']} | "
                   f"{_run_spread(r)} | {r['run_steps_per_s']:,} | {r['runs_per_s']} | "
                   f"{fmt(r.get('floor_run_steps_per_s'))} | {fmt(r.get('engine_over_floor'))} |")
    pair = [r for r in t2 if r.get("over_one_device") is not None]
    if pair:
        def pair_row(r):
            same = ("equal bit for bit" if r.get("one_device_same_results")
                    else "NOT equal")
            text = (f"{r['precision']}, {r['batch']} runs: {r['over_one_device']}× "
                    f"(one device {r['one_device_run_steps_per_s']:,} run-steps/s, compile "
                    f"{r['one_device_compile_s']} s; results {same})")
            if r.get("share_runs"):
                share = ("equal" if r.get("share_same_results") else "NOT equal")
                text += (f" ≈ {r['share_over_full']}× from the batch's size (one device at "
                         f"{r['share_runs']} runs against {r['batch']}) and "
                         f"{r['split_over_share']}× from the split (its results {share} to "
                         "the first runs')")
            return text
        out += ["", f"{pair[0]['devices']} devices against one, in turns (`--one-device-too`: "
                "the same chunk also compiled for one of the process's devices, and at one "
                "device's share of the batch, and the programs called in turns, each speed-up "
                "the median of the rounds' ratios; the one-device rows above come from another "
                "process, at another time: the Machine section gives when). The speed-up is "
                "the product of what one device gains from running a share of the batch "
                "instead of the whole and of the split's "
                f"({pair[0]['devices']}× for a perfect split, each device running its share "
                "as fast as one device alone), each the median of its own rounds' ratios, so "
                "the product is near the speed-up (within a few per cent), not equal to it: "
                + "; ".join(pair_row(r) for r in pair) + "."]
    tu = rows("throughput_unroll", "throughput")
    if tu:
        def unroll_row(r):
            over = [(k, v) for k, v in r.items() if k.startswith("over_unroll_")]
            paired = (f", {over[0][1]}× unroll {over[0][0].split('_')[-1]}'s speed (the median"
                      " of the rounds' ratios, the programs called in turns)" if over else "")
            return (f"unroll {r['unroll']}: {r['run_steps_per_s']:,} run-steps/s, compile "
                    f"{r['compile_s']} s{paired}")
        out += ["", "Scan unroll (float32, one device): "
                + "; ".join(unroll_row(r) for r in tu) + "."]
    if t1:
        fig, ax = plt.subplots(figsize=(5, 3.2))
        for prec in ("float32", "float64"):
            for rs, lab in ((t1, "1 device"), (t2, "2 devices")):
                pts = [(r["batch"], r["run_steps_per_s"]) for r in rs if r["precision"] == prec]
                if pts:
                    ax.plot(*zip(*pts), marker="o", label=f"{prec}, {lab}")
            pts = [(r["batch"], r["floor_run_steps_per_s"]) for r in t1
                   if r["precision"] == prec and r.get("floor_run_steps_per_s")]
            if pts:
                ax.plot(*zip(*pts), ls="--", marker=".", label=f"floor {prec}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        out += _finish(fig, ax, "throughput", "batch (runs per call)", "run-steps / s",
                       "throughput vs batch")
    ff = [r for r in t1 if r.get("floor_scalar_run_steps_per_s")
          and r.get("floor_run_steps_per_s")]
    if ff:
        out += ["", "The floor in three formulations (one device): the engine's (a per-run "
                "function of the state vector, vmapped), the same arithmetic with the state "
                "as six (B,) arrays, and that with polynomial sin/cos "
                "(`_common.floor_compiled`):", "",
                "| precision | batch | engine's form | six (B,) arrays | and polynomial "
                "sin/cos | engine / best floor |", "|---|---|---|---|---|---|"]
        for r in ff:
            best = max(r["floor_run_steps_per_s"], r["floor_scalar_run_steps_per_s"],
                       r.get("floor_scalar_poly_run_steps_per_s") or 0)
            poly = r.get("floor_scalar_poly_run_steps_per_s")
            out.append(f"| {r['precision']} | {r['batch']} | {r['floor_run_steps_per_s']:,} | "
                       f"{r['floor_scalar_run_steps_per_s']:,} | "
                       f"{'—' if poly is None else f'{poly:,}'} | "
                       f"{best / r['run_steps_per_s']:.0f} |")
    lf = [r for r in t1 if r.get("law_floor_ff_run_steps_per_s")
          or r.get("law_floor_tl_run_steps_per_s")]
    if lf:
        out += ["", "The floor under the take-off's own laws (one device, "
                "`_common.law_floor_compiled`): the FF law of eq. (17) in FF, and the TL θ-law "
                "of the tilt in TL, each on its reference and the sensor's reading of the "
                "state, evaluated as the engine's flow evaluates it (at the four RK4 stages "
                "and the step's end), without the sample, the supervisor, the noise (only the "
                "supervisor reads F̂_Z), the guards, events or metrics. Law floor / bare floor "
                "is what the "
                "paper's controller costs beyond a hover law; engine / law floor, what the "
                "hybrid machinery and the take-off's other phases cost beyond one law (a "
                "non-finite end state would be marked †):", "",
                "| precision | batch | bare floor | FF law | TL tilt law | engine | FF law / "
                "floor | TL law / floor | engine / FF law | engine / TL law |",
                "|---|---|---|---|---|---|---|---|---|---|"]

        def law(r, k):
            v = r.get(f"law_floor_{k}_run_steps_per_s")
            mark = "" if r.get(f"law_floor_{k}_finite", True) else " †"
            return "—" if v is None else f"{v:,}{mark}"

        def over(a, b):
            return "—" if not (a and b) else f"{a / b:.1f}"

        for r in lf:
            fl = r.get("floor_run_steps_per_s")
            ff_, tl_ = (r.get(f"law_floor_{k}_run_steps_per_s") for k in ("ff", "tl"))
            fl_s = "—" if fl is None else f"{fl:,}"
            out.append(f"| {r['precision']} | {r['batch']} | {fl_s} | {law(r, 'ff')} | "
                       f"{law(r, 'tl')} | {r['run_steps_per_s']:,} | {over(fl, ff_)} | "
                       f"{over(fl, tl_)} | {over(r.get('engine_over_law_floor_ff'), 1)} | "
                       f"{over(r.get('engine_over_law_floor_tl'), 1)} |")
    out += gpu_section(rows("throughput_gpu", "machine"), rows("throughput_gpu", "throughput"))
    # Where a step's time goes.
    prof = [(rows(n, "profile"), rows(n, "profile_class"), rows(n, "profile_top"))
            for n in ("profile_f32", "profile_f64")]
    if any(p for p, _, _ in prof):
        out += ["", "## Where a step's time goes (`benchmarks/profile_step.py`)", "",
                "XLA's own per-kernel timings of the first "
                f"{prof[0][0][0]['steps'] if prof[0][0] else '?'} steps of one traced "
                "take-off chunk (one device; they hold the take-off's one event step, where "
                "every run tilts at once: at 0.0115 s in float32, 1.5e-5 s in float64, "
                "the guards' tolerances scaling with the precision): every kernel the CPU runtime "
                "executed, self time (nested kernels subtracted); the profiler adds to the "
                "wall time (the JSON lines give both walls).", "",
                "| precision | batch | kernels per step | of them fused loops over the batch | "
                "µs per step | ns per run-step | time in kernels < 2 µs | time in the "
                "runtime's completion markers | steps the trace holds |",
                "|---|---|---|---|---|---|---|---|---|"]
        for p, _, _ in prof:
            for r in p:
                out.append(f"| {r['precision']} | {r['batch']} | {r['kernels_per_step']} | "
                           f"{fmt(r.get('batched_fusions_per_step'))} | "
                           f"{r['us_per_step']} | {r['ns_per_run_step']} | "
                           f"{r['share_in_kernels_under_2us']:.0%} | "
                           + (f"{r['share_in_completion_markers']:.0%} |"
                              if "share_in_completion_markers" in r else "— |")
                           + f" {fmt(r.get('recorded_share_of_steps'))} |")
        phases = [rows(n, "profile_phase") for n in ("profile_f32", "profile_f64")]
        if any(phases):
            out += ["", "By phase of the step (the scopes `integrate._run` names; an event's "
                    "own flow and jumps count as the events'; the loops', conditions' and "
                    "carry's own kernels, and copies XLA names no op for, as between phases; "
                    "a fusion counts in its root's phase), ns per run-step and share:", "",
                    "| phase | " + " | ".join(f"{ph[0]['precision']}: ns per run-step (share)"
                                             f" | kernels per step" for ph in phases if ph)
                    + " |", "|---|" + "---|---|" * sum(1 for ph in phases if ph)]
            by_name = [{r["phase"]: r for r in ph} for ph in phases if ph]
            for name in dict.fromkeys(r["phase"] for ph in phases for r in ph):
                cells = [f"{d[name]['ns_per_run_step']} ({d[name]['share']:.0%}) | "
                         f"{d[name]['kernels_per_step']}" if name in d else "— | —"
                         for d in by_name]
                out.append(f"| {name} | " + " | ".join(cells) + " |")
        for p, cls, top in prof:
            if not cls:
                continue
            out += ["", f"{cls[0]['precision']}, by kind of kernel and the layout of its "
                    "output:", "", "| kernel | share | per step | µs each |",
                    "|---|---|---|---|"]
            out += [f"| {r['class']} | {r['share']:.1%} | {r['per_step']} | {r['us_each']} |"
                    for r in cls]
            out += ["", "| top kernels | output | fused ops | share | µs each | per step | "
                    "from |", "|---|---|---|---|---|---|---|"]
            out += [f"| {r['kernel']} | `{_shape_cell(r['shape'])}` | {r['fused_ops']} | "
                    f"{r['share']:.1%} | "
                    f"{r['us_each']} | {r['per_step']} | `{r['from']}` |" for r in top]
    # The step's cost along the maneuver.
    st = [(rows(n, "stretch"), rows(n, "stretch_law_floor"))
          for n in ("stretches_f32", "stretches_f64")]
    if any(s_ for s_, _ in st):
        out += ["", "## A step's cost along the take-off (`benchmarks/stretches.py`)", "",
                "The take-off chunk compiled for each end time and timed (one device); a "
                "stretch's cost is the difference between two consecutive chunks, whose common "
                "steps are the same runs with the same noise. Beside it, its cost over the "
                "floors under the take-off's own laws at the same batch (the throughput "
                "section's law floors), and what happens in the stretch (transitions of the "
                "batch's runs: tilts LL → TL, lift-offs TL → FF; runs whose supervisor latched "
                "the FF law). The first stretch also holds the chunk's fixed cost (its launch, "
                "set-up and final reduction; marked *). The chunks and the law floors are "
                "compiled first and called in turns, so a stretch is the difference of its two "
                "chunks' times within one round, and its ratio to a law floor is taken within "
                "one round: each figure is the median of the rounds, ns per run-step with the "
                "rounds' min–max (a law floor whose end state was not finite would be marked "
                "†):", "",
                "| precision | batch | stretch [s] | µs per step | ns per run-step | "
                "× FF law floor | × TL law floor | tilts | lift-offs | FF latches |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for stretch, floors in st:
            finite = {f["law"]: f.get("finite", True) for f in floors}

            def over(r, law):
                mark = "" if finite.get(law, True) else " †"
                return f"{fmt(r.get(f'over_law_floor_{law}'))}{mark}"
            for r in stretch:
                mark = " *" if r.get("holds_fixed_cost") else ""
                spread = (f" ({r['ns_per_run_step_min']:,}–{r['ns_per_run_step_max']:,})"
                          if "ns_per_run_step_min" in r else "")
                out.append(f"| {r['precision']} | {r['batch']} | "
                           f"{r['start']:g}–{r['end']:g}{mark} | {r['us_per_step']:,} | "
                           f"{r['ns_per_run_step']:,}{spread} | {over(r, 'ff')} | "
                           f"{over(r, 'tl')} | {r['tilts']} | "
                           f"{r['lift_offs']} | {r['ff_latches']} |")
        floors = [f for _, fs in st for f in fs]
        if floors:
            out += ["", "Law floors at the same batch, ns per run-step: " + "; ".join(
                f"{f['precision']} {'FF law' if f['law'] == 'ff' else 'TL tilt law'} "
                f"{f['ns_per_run_step']:,}" for f in floors) + "."]
    # Where the compile's time goes.
    comp = rows("compile_1dev", "profile_compile") + rows("compile_2dev", "profile_compile")
    if comp:
        out += ["", "## Where the compile's time goes (`benchmarks/profile_compile.py`)", "",
                "The take-off chunk (throughput.py's program) traced, lowered and compiled, "
                "each timed apart, with JAX's compilation cache off; XLA's "
                "phases are the spans it names in a profiler trace of `compile()` (wall "
                "seconds; the backend's fused-kernel compiles run on several threads, so "
                "their summed time is not a share of its wall time).", "",
                "| precision | batch | devices | trace | lower | compile | of it: SPMD "
                "partitioner (Shardy's pass) | HLO passes | backend | of it: thunk emission "
                "| fused kernels' compiles, summed over threads (kernels) |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]

        def s1(x):
            return "—" if x is None else f"{x:.1f}"

        for r in comp:
            spmd = ("—" if r["spmd_partitioner_s"] is None else
                    f"{s1(r['spmd_partitioner_s'])} ({s1(r['shardy_s'])})")
            out.append(f"| {r['precision']} | {r['batch']} | {r['devices']} | "
                       f"{s1(r['trace_s'])} | {s1(r['lower_s'])} | {s1(r['compile_s'])} | "
                       f"{spmd} | {s1(r['hlo_passes_s'])} | {s1(r['backend_s'])} | "
                       f"{s1(r['thunk_emit_s'])} | "
                       f"{s1(r['fusion_compile_thread_s'])} ({r['fusions']}) |")
    # The trigonometry's choice.
    out += trig_section(rows("trig_f64", "probe_trig") + rows("trig_f32", "probe_trig"))
    # Peers.
    out += ["", "## Against the peers (same closed loop, dt, inputs and metrics)", "",
            "The engine, numpy and diffrax are called in turns (`peers.py`: each round calls "
            "each runner once, in an order rotated from round to round), and the engine's "
            "speed-up over a runner is the median of the rounds' ratios of runs/s, with their "
            "min–max (a table whose peer rows lack them is from before session 30, when the "
            "runners were timed one after the other and the speed-up was the ratio of the "
            "medians); scipy's loop is timed once.", ""]
    for name in ("peers_f64", "peers_f32", "peers2_f64", "peers2_f32"):
        pr = rows(name, "peers")
        if not pr:
            continue
        ag = {r["runner"]: r for r in rows(name, "agreement")}
        n_dev = pr[0].get("devices", 1)
        where = "" if n_dev == 1 else (f", the engine on {n_dev} devices (the peers on one "
                                       "core)")
        out += [f"### {pr[0]['precision']}{where}", "", *other_cpu(name),
                "| runner | runs | run [s]: median (min–max) | runs/s | run-steps/s | "
                "agrees with the engine (sequences, max Δ tube error) | engine speed-up |",
                "|---|---|---|---|---|---|---|"]
        for r in pr:
            a = ag.get(r["runner"])
            agree = "—" if a is None else (
                f"{'yes' if a['ok'] else 'NO'}: {a['same_sequence']:.0%} same sequences, "
                f"max Δ {max(a['max_derr'].values()):.1e} (tol {a['tolerance']:g})")
            sp = None if r["runner"] == "engine" else speedup(pr, r["runner"])
            cells = (f"| {r['runner']} | {r['runs']} | {_run_spread(r)} | {r['runs_per_s']} | "
                     f"{fmt(r.get('run_steps_per_s'))} | {agree} |")
            if sp and r.get("speedup_paired_min") is not None:
                sp_cell = (f"{_times(sp)} ({_times(r['speedup_paired_min'])}–"
                           f"{_times(r['speedup_paired_max'])} over the rounds)")
            else:
                sp_cell = _times(sp) if sp else "—"
            out.append(f"{cells} {sp_cell} |")
        acc = rows(name, "accuracy_f64")
        if acc:
            out += ["", "Each float32 runner against the float64 solution of the same runs (the "
                    "numpy port in float64 on the same inputs, exactly widened, with float32's "
                    "guard tolerances: the float32 model; the float64 table above checks the "
                    "port against the float64 engine), at the float32 tolerance: two float32 "
                    "runners can differ from each other by more than either differs from this "
                    "(a supervisor's latch on a slowly rising, noisy F̂_Z a few samples apart)."
                    " A run differs when a tube error is apart by more than the tolerance, or "
                    "its mode sequence or status is another. A speed-up over a peer that "
                    "differs from the engine beyond the tolerance counts as one at matched "
                    "accuracy where the engine is at least as accurate as the peer here by "
                    "every column (`make_report.as_accurate`):", "",
                    "| runner | runs | same sequences | runs that differ | per-run Δ tube error: "
                    "median, 99th percentile | max Δ tube error (x, z, θ) | max Δ transition "
                    "time [s] |", "|---|---|---|---|---|---|---|"]
            for a in acc:
                d = ", ".join(f"{v:.1e}" for v in a["max_derr"].values())
                q = a.get("derr_run_quantiles") or {}
                out.append(f"| {a['runner']} | {a['runs']} | {a['same_sequence']:.0%} | "
                           f"{a['runs_beyond_tol']} (tol {a['tolerance']:g}) | "
                           f"{fmt_e(q.get('50'))}, {fmt_e(q.get('99'))} | {d} | "
                           f"{fmt_e(a.get('max_dt_transition'))} |")
        sc = [r for r in pr if r["runner"] == "scipy"]
        if sc and sc[0].get("solve_ivp_own_s") is not None:
            r, bound = sc[0], scipy_own_bound(pr)
            out += ["", f"scipy at rtol {r['rtol']:g} (atol rtol / 100), timed once over its "
                    f"{r['runs']} runs: {r['nfev']:,} evaluations of the rate. Of its "
                    f"{r['run_s']:.2f} s, {r['solve_ivp_s']:.2f} s were inside solve_ivp, "
                    f"{r['callbacks_s']:.2f} s of them in its callbacks (the rate and the event "
                    "surfaces: the numpy port's code at one run, which a hand-written scalar "
                    "loop could make cheaper). solve_ivp's own work alone, "
                    f"{r['solve_ivp_own_s']:.2f} s, bounds any loop around it at this rtol: "
                    f"the engine is {_times(bound)} that bound." if bound else ""]
        out.append("")
    # Accuracy.
    ev = rows("accuracy", "accuracy_event")
    cl = rows("accuracy", "accuracy_closed_loop")
    if ev:
        out += ["## Accuracy versus cost", "", "Event localisation (open-loop drop, exact "
                "touchdown time by brentq):", "", "| precision | dt [s] | |Δ t_touchdown| [s] |",
                "|---|---|---|"]
        out += [f"| {r['precision']} | {r['dt']} | {r['abs_error_s']:.2e} |" for r in ev]
    ei = rows("accuracy", "accuracy_event_iters")
    if ei:
        out += ["", "The same touchdown at dt = 1 ms as the event localisation's safeguarded "
                "Illinois iterations before its final Newton step vary (`SimConfig.event_iters`"
                ", the engine's default 12):", "",
                "| precision | event_iters | |Δ t_touchdown| [s] |", "|---|---|---|"]
        out += [f"| {r['precision']} | {r['event_iters']} | {r['abs_error_s']:.2e} |"
                for r in ei]
    if cl:
        n_cl = sorted({r.get("runs") for r in cl if r.get("runs")})
        out += ["", "Closed loop (noise-free take-off) against scipy RK45 at rtol 1e-10 "
                "between samples, same sample period"
                f"{f', over {_span(n_cl)} run(s) each' if n_cl else ''}:", "",
                "| precision | dt [s] | same sequence | max rel. Δ tube error (x, z, θ) | "
                "max Δ transition time [s] | engine run-steps/s |", "|---|---|---|---|---|---|"]
        for r in cl:
            rel = ", ".join(f"{v:.1e}" for v in r["max_rel_err_diff"].values())
            dts = ", ".join(f"{k} {v:.1e}" for k, v in r["max_dt_transition"].items())
            out.append(f"| {r['precision']} | {r['dt']} | {r['same_sequence']:.0%} | {rel} | "
                       f"{dts} | {r['engine_run_steps_per_s']:,} |")
        fig, ax = plt.subplots(figsize=(5, 3.2))
        for prec in ("float64", "float32"):
            pts = [(r["dt"], max(r["max_rel_err_diff"].values())) for r in cl
                   if r["precision"] == prec]
            if pts:
                ax.loglog(*zip(*pts), marker="o", label=f"tube error, {prec}")
            pts = [(r["dt"], r["abs_error_s"]) for r in ev if r["precision"] == prec]
            if pts:
                ax.loglog(*zip(*pts), marker="s", ls="--", label=f"touchdown time [s], {prec}")
        out += _finish(fig, ax, "accuracy", "dt [s]", "error vs reference", "accuracy vs dt")
    # Scaling.
    sr = rows("scaling", "scaling_runs")
    if sr:
        pred = {r["runs"]: r for r in rows("scaling", "scaling_prediction")}
        out += ["", "## Scaling through the CLI (float32 take-off sweep)", "",
                "| runs | wall [s] | predicted [s] (fit: a point the fit passes through) | "
                "peak RSS [MiB] | runs/s |",
                "|---|---|---|---|---|"]
        for r in sr:
            p = pred.get(r["runs"], {})
            fitted = " (fit)" if p.get("fitted") else ""
            out.append(f"| {r['runs']:,} | {r['wall_s']} | {fmt(p.get('predicted_s'))}{fitted}"
                       f" | {r['peak_rss_mib']} | {r['runs_per_s']} |")
        wu = rows("scaling", "scaling_warmup")
        fit = [r for r in rows("scaling", "scaling_prediction") if r["fitted"]]
        if wu and fit:
            out.append(f"\nThe first sweep compiles: {wu[0]['runs']:,} runs took "
                       f"{wu[0]['wall_s']} s. Every later one reads the sweep's traced "
                       "program from the CLI's store and the compiled programs from the "
                       "persistent compilation cache (the CLI's own, "
                       "`QUADHYBRID_CACHE_DIR`), which leaves a fixed cost of "
                       f"{fit[0]['fixed_s']} s (start-up, the sampling program, tracing the "
                       "worst-run replays' program to find it in the cache until session "
                       "20 stored it too, the report and its plots) and "
                       f"{fit[0]['marginal_runs_per_s']:,} runs/s after it.")
        ex = rows("scaling", "scaling_extrapolation")
        if ex and not rows("scaling_1m", "scaling_prediction"):  # measured below instead
            out.append(f"\nExtrapolated 1,000,000 runs: {ex[0]['predicted_s']:.0f} s.")
        sd = rows("scaling", "scaling_devices")
        if sd:
            over = next((k for k in sd[0] if k.startswith("over_")), None)
            base = over.split("_")[1] if over else None
            out += ["", "The device counts' sweeps, each a fresh CLI process on a warm cache"
                    + (f", called in turns ({sd[0].get('rounds')} rounds, the order rotated; "
                       f"the speed-up over {base} device(s) is the median of the rounds' "
                       "ratios)" if over else "") + ":", "",
                    "| host CPU devices | runs | wall [s]: median (min–max) | runs/s | "
                    f"× {base or 1} device(s) |", "|---|---|---|---|---|"]
            def wall(r):
                return (f"{r['wall_s']} ({r['wall_s_min']}–{r['wall_s_max']})"
                        if "wall_s_min" in r else f"{r['wall_s']}")
            out += [f"| {r['devices']} | {r['runs']} | {wall(r)} | "
                    f"{r['runs_per_s']} | {fmt(r.get(over)) if over else '—'} |" for r in sd]
        # the --million section's points too (its largest: the 1,000,000-run sweep), drawn
        # apart: the two sections are two runs of the CLI, at two moments of the machine
        fig, ax = plt.subplots(figsize=(5, 3.2))
        for name, series, style in (("scaling", sr, "-"),
                                    ("--million", rows("scaling_1m", "scaling_runs"), "--")):
            pts = sorted((r for r in series if r.get("peak_rss_mib") is not None),
                         key=lambda r: r["runs"])
            if not pts:
                continue
            ax.loglog([r["runs"] for r in pts], [r["wall_s"] for r in pts], style, marker="o",
                      color="C0", label=f"wall [s] ({name})")
            ax.loglog([r["runs"] for r in pts], [r["peak_rss_mib"] for r in pts], style,
                      marker="s", color="C1", label=f"peak RSS [MiB] ({name})")
        out += _finish(fig, ax, "scaling", "runs", "", "scaling")
    big = rows("scaling_1m", "scaling_prediction")
    if big:
        # The throughput's prediction: the CLI's fixed cost (the fit's) plus the computed runs
        # (whole chunks of 4096) at the rate throughput.py measured for the same program
        # (float32, 4096 runs a chunk, 2 devices, 2000 steps a run), timed just before and
        # just after the sweep (`million_prediction`).
        rates = million_prediction(big[0], rows)["rates"]
        if rates is None:
            rate = throughput_rate(rows)
            how = f"the throughput table's, {rate:,.0f} runs/s" if rate else "not measured"
            drift = ""
        else:
            how = _bracket_how(*rates) + ", its time at their harmonic mean"
            drift = f" The rate after the sweep was {rates[1] / rates[0]:.2f}× the rate before it."
        out += ["", "### The 1,000,000-run sweep (`make_report.py --million`)", "",
                "Two predictions: fitted on the two smaller CLI points (fixed cost + computed "
                "runs / marginal rate, the padded last chunk counted), and from the throughput "
                "(the same fixed cost + computed runs at throughput.py's float32 rate for "
                f"4096-run chunks on 2 devices: {how}); the largest point checks "
                f"them.{drift}", "",
                "| runs | wall [s] | fitted prediction [s] | wall / fitted | throughput "
                "prediction [s] | wall / throughput | peak RSS [MiB] | fitted |",
                "|---|---|---|---|---|---|---|---|"]
        rss = {r["runs"]: r["peak_rss_mib"] for r in rows("scaling_1m", "scaling_runs")}
        for r in big:
            m = million_prediction(r, rows)
            pt, rt = m["pred"], m["ratio"]
            out.append(f"| {r['runs']:,} | {r['wall_s']} | {r['predicted_s']} | {r['ratio']} | "
                       f"{fmt(pt, 4)} | {fmt(rt)} | {rss.get(r['runs'], '—')} | "
                       f"{'yes' if r['fitted'] else 'no'} |")
    out += ["", "## History", "",
            "What each session measured, changed and tried, with the tables of its time: "
            "[HISTORY.md](HISTORY.md)."]
    with open(os.path.join(HERE, "REPORT.md"), "w") as f:
        f.write("\n".join(out) + "\n")
    print(os.path.join(HERE, "REPORT.md"))


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="the quick profile: small batches and run counts")
    ap.add_argument("--from-results", action="store_true",
                    help="render from the JSON lines kept in benchmarks/results/, running nothing")
    ap.add_argument("--million", action="store_true",
                    help="also run the 1,000,000-run sweep through the CLI (≈ 30 min here)")
    ap.add_argument("--large", action="store_true",
                    help="quick profile: also the 2-device throughput at batches 16384 and "
                         "65536 (≈ 20 min here)")
    ap.add_argument("--gpu", action="store_true",
                    help="also the throughput on a GPU (throughput_gpu; refused on a CPU)")
    ap.add_argument("--only", nargs="+", metavar="NAME",
                    help="run only these benchmarks (e.g. profile_f32 throughput_1dev), then "
                         "render from their new and the others' kept results")
    args = ap.parse_args()
    profile = "quick" if args.quick else "full"
    if args.from_results and args.only:
        raise SystemExit("make_report.py: --from-results runs nothing; drop --only")
    if not args.from_results:
        run_all(profile, args.million, args.only, args.large, args.gpu)
    render(profile)


if __name__ == "__main__":
    main()
