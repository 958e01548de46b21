"""Summary, Markdown report and figures of a sweep, rebuilt from its Parquet dataset alone.

Rates are probabilities with exact Clopper–Pearson 95 % intervals (`stats.rate`):
- violation: the run left the ε-tube, or did not finish normally (overturn, mirror contact,
  caps, non-finite state: such runs count as violations and their errors are never averaged);
- spurious: the run made a transition outside the maneuver's intended sequence;
- abnormal: the run's status is not "finished".

Besides the grid's cells, the rates are given by sampled parameter: in equal-count bins of
each parameter drawn from a distribution (`sampled_bins`), pooled over the cells and the other
parameters, so that how the rates vary with each parameter is read from the report, not
worked out by hand from the dataset.
"""

from __future__ import annotations

import collections
import json
import math
import os

import numpy as np

from .config import DESIGN_AXES, SweepConfig
from .integrate import STATUS_NAMES
from .io import atomic_bytes
from .plots import save_figure
from .signals import NoisySensor
from .stats import rate, upper_bound

__all__ = ["build_summary", "write_report"]

#: What `write_report` and `write_claim_json` write into a sweep's directory (figures by
#: pattern); runner's --force removes them from a directory without a manifest.
OUTPUTS = ("summary.json", "report.md", "claim.json", "tube_error_hist.png",
           "rates_by_axis.png", "rates_by_sampled.png", "heatmap_*.png", "worst_run_*.png")


#: The dataset's columns the summary and the figures read, besides the grid's and the sampled
#: parameters' axes (a large
#: sweep's report loads only these: `runner.read_dataset(dir, columns=columns(cfg))`).
_COLUMNS = ("run", "cell", "status", "violation", "spurious", "err_x", "err_z", "err_theta",
            "tl_law_in_ff_steps", "mode_sequence", "spurious_kinds")
_STRINGS = ("mode_sequence", "spurious_kinds")


#: How many equal-count bins the report splits each sampled parameter into (quintiles).
N_BINS = 5


def columns(cfg: SweepConfig) -> list[str]:
    """The columns of a sweep's dataset that `write_report` reads."""
    axes = cfg.grid_axes + cfg.dist_axes
    return list(_COLUMNS) + [a.name for a in axes if a.name not in _COLUMNS]


def sampled_bins(values, n_bins: int = N_BINS):
    """(edges (m + 1,), index (runs,)): m <= n_bins equal-count bins of `values` (runs,),
    their edges the sample's quantiles j/m (the first its least value, the last its largest);
    a run is in bin i when edges[i] <= v < edges[i + 1], the last bin closed above. m is the
    number of distinct values where that is below n_bins (one bin for a constant). Values
    tied across a quantile make some bins empty ([t, t)), or hold more than their share."""
    v = np.asarray(values, float)
    if v.size == 0 or not np.isfinite(v).all():
        raise ValueError(f"sampled_bins: needs finite values, got {v.size} with "
                         f"{int((~np.isfinite(v)).sum())} not finite")
    m = max(1, min(n_bins, len(np.unique(v))))
    edges = np.quantile(v, np.linspace(0.0, 1.0, m + 1))
    return edges, np.searchsorted(edges[1:-1], v, side="right")


def _rates(m, **flags) -> dict:
    """{name: `stats.rate`} of each flag (runs,) bool over the runs where m (runs,) bool."""
    n = int(m.sum())
    return {name: rate(int(f[m].sum()), n) for name, f in flags.items()}


def _rates_by_sampled(cfg, d, viol, spur) -> dict:
    """{parameter: [{"low", "high", "runs", "violation", "spurious"}, ...]}: the rates in
    each non-empty bin of `sampled_bins`, for each parameter drawn from a distribution. d: the
    dataset's columns (runs,); viol, spur (runs,) bool: each run's violation and spurious
    transition."""
    out = {}
    for a in cfg.dist_axes:
        edges, idx = sampled_bins(d[a.name])
        rows = []
        for i in range(len(edges) - 1):
            m = idx == i
            if m.any():  # an empty bin (tied quantiles) has nothing to estimate: left out
                rows.append({"low": float(edges[i]), "high": float(edges[i + 1]),
                             "runs": int(m.sum()), **_rates(m, violation=viol, spurious=spur)})
        out[a.name] = rows
    return out


def _cols(table):
    """The numeric columns as numpy arrays (no copy where Arrow allows); the string columns
    are left out (`_counts` reads them in Arrow, without a Python object per run)."""
    return {name: table.column(name).to_numpy(zero_copy_only=False)
            for name in table.column_names if name not in _STRINGS}


def _counts(column) -> list[tuple[str, int]]:
    """(value, runs) of a string column, each value once (a null as None), in the order of
    its first run: what `collections.Counter` over the column's values would hold."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    enc = pc.dictionary_encode(column, null_encoding="encode")
    n = np.bincount(enc.indices.to_numpy(), minlength=len(enc.dictionary))
    return [(v, int(c)) for v, c in zip(enc.dictionary.to_pylist(), n) if c]


def _normalized_error(d, cfg):
    tol = cfg.tube
    # the largest of the components that are numbers; NaN where none is (an abnormal run,
    # which the report counts apart), without nanmax's all-NaN warning
    return np.fmax(np.fmax(d["err_x"] / tol[0], d["err_z"] / tol[1]), d["err_theta"] / tol[2])


def build_summary(cfg: SweepConfig, table) -> dict:
    d = _cols(table)
    n = len(d["run"])
    viol = d["violation"].astype(bool)
    spur = d["spurious"] > 0
    abnormal = d["status"] != 0
    grid = cfg.grid_axes
    cells = []
    for c in range(cfg.n_cells):
        m = d["cell"] == c
        values = {a.name: float(d[a.name][m][0]) for a in grid} if m.any() else {}
        cells.append({"cell": c, "grid": values, "runs": int(m.sum()),
                      **_rates(m, violation=viol, spurious=spur, abnormal=abnormal)})
    kinds = collections.Counter()
    for s, c in _counts(table.column("spurious_kinds")):
        for k in (s.split(";") if s else []):
            kinds[k] += c
    sequences = collections.Counter(dict(_counts(table.column("mode_sequence"))))
    norm = _normalized_error(d, cfg)
    finite = np.isfinite(norm)
    # the finished runs by decreasing error (a stable sort: ties in run order); the abnormal
    # ones, whose error is NaN, are listed apart and must not take the places of these
    ranked = np.flatnonzero(finite)[np.argsort(-norm[finite], kind="stable")]
    worst_abn = [int(r) for r in d["run"][abnormal][:cfg.worst]]
    worst = [int(d["run"][i]) for i in ranked[:cfg.worst]]
    fin = d["err_x"][np.isfinite(d["err_x"])]
    summary = {
        "maneuver": cfg.maneuver, "runs": n, "cells": cfg.n_cells, "runs_per_cell": cfg.runs,
        "digest": cfg.digest(), "tube": dict(zip(("x", "z", "theta"), cfg.tube)),
        "overall": _rates(np.ones(n, bool), violation=viol, spurious=spur, abnormal=abnormal,
                          tl_law_in_ff=d["tl_law_in_ff_steps"] > 0),
        "status_counts": {STATUS_NAMES[s]: int(c) for s, c in
                          zip(*np.unique(d["status"], return_counts=True))},
        "mode_sequences": dict(sequences.most_common(10)),
        "spurious_kinds": dict(kinds.most_common()),
        "worst_runs_by_tube_error": worst,
        "abnormal_runs": worst_abn,
        "tube_error_quantiles": {
            q: float(np.quantile(norm[finite], q / 100)) if finite.any() else math.nan
            for q in (50, 90, 99, 100)},
        "err_x_max": float(fin.max()) if fin.size else math.nan,
        "cell_results": cells,
        "by_sampled_parameter": _rates_by_sampled(cfg, d, viol, spur),
    }
    return summary


def _fmt_rate(r):
    return f"{r['p']:.4f} [{r['ci_low']:.4f}, {r['ci_high']:.4f}] ({r['k']}/{r['n']})"


def summary_table(summary) -> str:
    """The plain-text table the CLI prints at the end of a sweep (its grid column as wide as
    its longest cell label, at least 38 characters)."""
    grids = [", ".join(f"{k}={v:g}" for k, v in c["grid"].items()) or "-"
             for c in summary["cell_results"]]
    w = max([38, *(len(g) for g in grids)])
    lines = [f"{summary['maneuver']}: {summary['runs']} runs in {summary['cells']} cell(s)",
             f"{'cell':>5}  {'grid':<{w}} {'P(violation) [95% CI]':<36} "
             f"{'P(spurious) [95% CI]':<36}"]
    for c, g in zip(summary["cell_results"], grids):
        lines.append(f"{c['cell']:>5}  {g:<{w}} {_fmt_rate(c['violation']):<36} "
                     f"{_fmt_rate(c['spurious']):<36}")
    o = summary["overall"]
    lines.append(f"{'all':>5}  {'':<{w}} {_fmt_rate(o['violation']):<36} "
                 f"{_fmt_rate(o['spurious']):<36}")
    lines.append("status: " + ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items()))
    return "\n".join(lines)


def _sampling_text(cfg) -> str:
    """How the runs were drawn, and what that means for the intervals."""
    dists = [a.name for a in cfg.dist_axes]
    if cfg.sampling == "random" or not dists:
        return ("Sampling: independent random draws per run (the intervals' assumption: "
                "independent runs).")
    what = {"sobol": "a scrambled Sobol' sequence", "lhs": "a Latin hypercube"}[cfg.sampling]
    text = (f"Sampling: {', '.join(dists)} from {what} of {cfg.runs} points, the same points "
            "in every cell. The runs are not independent, as the intervals assume: read them "
            "as nominal (a stratified design usually estimates a rate more tightly than "
            "independent draws, but not for every function of the parameters), and the "
            "cells' runs share their parameters.")
    if cfg.sampling == "sobol" and cfg.runs & (cfg.runs - 1):  # 1 = 2^0 included
        text += (f" {cfg.runs} is not a power of two: the points are the first {cfg.runs} "
                 f"of {1 << (cfg.runs - 1).bit_length()}, without the whole set's balance.")
    return text


def _markdown(cfg, summary, figures) -> str:
    o = summary["overall"]
    out = [f"# Sweep report: {cfg.maneuver}", "",
           f"{summary['runs']} runs, {summary['cells']} cell(s) × {cfg.runs}, seed {cfg.seed}, "
           f"{cfg.precision}, dt = {cfg.dt} s, t_final = {cfg.t_final} s. Config digest "
           f"`{summary['digest'][:16]}`.", "",
           *([] if not summary.get("stopped_after_chunks") else [
               "**A sequential claim sweep that stopped when its rule decided**, after "
               f"{summary['stopped_after_chunks'][0]} of its {summary['stopped_after_chunks'][1]} "
               "chunks (the verdict: claim.json): these are the runs it ran, not the config's "
               f"{cfg.total_runs}.", ""]),
           f"ε-tube: |x̃| ≤ {cfg.tube[0]} m, |z̃| ≤ {cfg.tube[1]} m, |θ̃| ≤ {cfg.tube[2]} rad "
           f"(t ≥ {cfg.tube_t_start} s). Probabilities with exact Clopper–Pearson 95 % "
           "intervals (two-sided: with 0 failures in n the upper end is 1 − 0.025^(1/n), "
           "≈ 3.7/n).", "", _sampling_text(cfg), "",
           "| rate | probability [95 % CI] (k/n) |", "| --- | --- |",
           f"| tube violation (or an abnormal stop) | {_fmt_rate(o['violation'])} |",
           f"| spurious transition | {_fmt_rate(o['spurious'])} |",
           f"| abnormal status | {_fmt_rate(o['abnormal'])} |",
           f"| TL law used in FF (Sec. VI) | {_fmt_rate(o['tl_law_in_ff'])} |", "",
           *([] if cfg.maneuver != "landing" else [
               "On a landing the supervisor may confirm the touchdown on a contact that the "
               f"foot switches sense within their {1000 * NoisySensor().contact_tol:g} mm "
               "(`NoisySensor.contact_tol`), a few steps before the true contact: those steps "
               "count as the TL law used in FF.", ""]),
           "## Per cell", "",
           "| cell | grid | P(violation) | P(spurious) | P(abnormal) |",
           "| --- | --- | --- | --- | --- |"]
    for c in summary["cell_results"]:
        g = ", ".join(f"{k} = {v:g}" for k, v in c["grid"].items()) or "-"
        out.append(f"| {c['cell']} | {g} | {_fmt_rate(c['violation'])} | "
                   f"{_fmt_rate(c['spurious'])} | {_fmt_rate(c['abnormal'])} |")
    by = summary["by_sampled_parameter"]
    if by:
        out += ["", "## By sampled parameter", "",
                f"Each parameter drawn from a distribution, in {N_BINS} equal-count bins (the "
                "sample's quantiles; fewer where it has fewer distinct values), pooled over "
                "the cells and the other parameters. Each interval is the exact one of its "
                "bin's count, on its own: the bins' edges come from the sample, a bin pools "
                "cells whose rates may differ, and the table holds many intervals at once, "
                "so read it as where the violations fall, not as a test of each bin (and "
                "under the sampling above).",
                "", "| parameter | range | runs | P(violation) | P(spurious) |",
                "| --- | --- | --- | --- | --- |"]
        for name, rows in by.items():
            out += [f"| {name} | [{r['low']:.4g}, {r['high']:.4g}"
                    f"{']' if i == len(rows) - 1 else ')'} | {r['runs']} | "
                    f"{_fmt_rate(r['violation'])} | {_fmt_rate(r['spurious'])} |"
                    for i, r in enumerate(rows)]
    out += ["", "## Transitions", "", "| mode sequence | runs |", "| --- | --- |"]
    out += [f"| {k or '(none)'} | {v} |" for k, v in summary["mode_sequences"].items()]
    out += ["", "Spurious transitions by kind: " + (", ".join(
        f"{k}: {v}" for k, v in summary["spurious_kinds"].items()) or "none") + ".", "",
        "Status: " + ", ".join(f"{k}: {v}" for k, v in summary["status_counts"].items()) + ".",
        "", "## Worst runs", "",
        "By normalized tube error max_i |e_i|/tol_i (replay with `quadhybrid replay DIR --run K`): "
        + (", ".join(str(r) for r in summary["worst_runs_by_tube_error"]) or "none") + "."]
    k, shown = summary["overall"]["abnormal"]["k"], summary["abnormal_runs"]
    if k:
        listed = ", ".join(map(str, shown))
        some = f"; the first {len(shown)}" if k > len(shown) else ""
        out.append(f"Abnormal runs: {k} in all" + (f"{some}: {listed}" if shown else "") + ".")
    q = summary["tube_error_quantiles"]
    out += ["", "Normalized tube error quantiles (finished runs): " + ", ".join(
        f"p{k} = {v:.3f}" for k, v in q.items()) + "."]
    if figures:
        out += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(out) + "\n"


def grid_rates(cell, val, sizes) -> np.ndarray:
    """(sizes[0], sizes[1]): the mean of `val` (runs,) over the runs of each pair of the first
    two grid axes' positions, pooled over the other axes' (NaN where no run is). `cell` (runs,)
    is the runs' cell, the row-major multi-index over the grid axes of lengths `sizes`."""
    if len(sizes) < 2:
        raise ValueError(f"grid_rates: needs two grid axes or more, got sizes {sizes}")
    pos = np.unravel_index(np.asarray(cell), sizes)
    hits, runs = np.zeros(sizes[:2]), np.zeros(sizes[:2])
    np.add.at(hits, (pos[0], pos[1]), np.asarray(val, float))
    np.add.at(runs, (pos[0], pos[1]), 1)
    return np.where(runs > 0, hits / np.maximum(runs, 1), np.nan)


def _figures(cfg, table, out_dir, summary) -> list[str]:
    """The figures (their file names): the tube errors' histogram, the rates over the grid
    (heatmaps, or one axis' rates: the summary's cells) and over each sampled parameter's bins
    (the summary's "by_sampled_parameter")."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = _cols(table)
    names = []
    norm = _normalized_error(d, cfg)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(norm[np.isfinite(norm)], bins=50, color="C0")
    ax.axvline(1.0, color="k", ls="--", lw=1, label="tube boundary")
    ax.set_xlabel("max_i |e_i| / tol_i")
    ax.set_ylabel("runs")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, os.path.join(out_dir, "tube_error_hist.png"))
    names.append("tube_error_hist.png")
    grid = cfg.grid_axes
    viol = d["violation"].astype(float)
    spur = (d["spurious"] > 0).astype(float)
    # A cell's grid position is its row-major multi-index over the grid axes
    # (sweep.sample_parameters), read from the `cell` column, never by matching axis values.
    sizes = tuple(len(a.values) for a in grid)
    if len(grid) >= 2:
        a, b = grid[0], grid[1]
        others = ", ".join(g.name for g in grid[2:])
        for label, val in (("violation", viol), ("spurious", spur)):
            M = grid_rates(d["cell"], val, sizes)
            fig, ax = plt.subplots(figsize=(5, 4))
            im = ax.imshow(M, origin="lower", aspect="auto", vmin=0, vmax=1, cmap="viridis")
            ax.set_xticks(range(len(b.values)), [f"{v:g}" for v in b.values])
            ax.set_yticks(range(len(a.values)), [f"{v:g}" for v in a.values])
            ax.set_xlabel(b.name)
            ax.set_ylabel(a.name)
            ax.set_title(f"P({label})" + (f", pooled over {others}" if others else ""))
            fig.colorbar(im)
            fig.tight_layout()
            name = f"heatmap_{label}.png"
            save_figure(fig, os.path.join(out_dir, name))
            names.append(name)
    elif len(grid) == 1:
        a = grid[0]  # one grid axis: cell i is its position i
        fig, ax = plt.subplots(figsize=(6, 3.5))
        _plot_rates(ax, a.values, summary["cell_results"], capsize=3)
        ax.set_xlabel(a.name)
        ax.set_ylabel("probability (95 % CI)")
        ax.legend()
        fig.tight_layout()
        save_figure(fig, os.path.join(out_dir, "rates_by_axis.png"))
        names.append("rates_by_axis.png")
    by_sampled = summary["by_sampled_parameter"]
    if by_sampled:
        fig, axes = plt.subplots(1, len(by_sampled), figsize=(3.2 * len(by_sampled) + 0.8, 3.2),
                                 squeeze=False, sharey=True)
        for ax, (name, rows) in zip(axes[0], by_sampled.items()):
            lo, hi = np.array([[r["low"], r["high"]] for r in rows]).T
            mid = (lo + hi) / 2
            _plot_rates(ax, mid, rows, xerr=[mid - lo, hi - mid], ls="none", capsize=2)
            ax.set_xlabel(name)
        axes[0][0].set_ylabel("probability (95 % CI)")
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        save_figure(fig, os.path.join(out_dir, "rates_by_sampled.png"))
        names.append("rates_by_sampled.png")
    return names


def _plot_rates(ax, x, rows, **style):
    """P(violation) and P(spurious) with their 95 % intervals at x (k,): rows, k dicts each
    holding the two `stats.rate`s (a cell's, a bin's); style: matplotlib's errorbar options."""
    # the spurious rate's markers hollow and larger, so that a violation rate it equals
    # (often both 0) still shows through
    for label, marks in (("violation", dict(marker="o")),
                         ("spurious", dict(marker="s", markersize=8, markerfacecolor="none"))):
        p = np.array([r[label]["p"] for r in rows])
        lo, hi = (np.array([r[label][e] for r in rows]) for e in ("ci_low", "ci_high"))
        ax.errorbar(x, p, yerr=[p - lo, hi - p], label=f"P({label})", **marks, **style)


def _worst_run_plots(cfg: SweepConfig, out_dir: str, runs) -> list[str]:
    """Tube plots of the given runs, re-simulated one by one with their trajectory kept."""
    from .plots import plot_tube
    from .sweep import run_curves

    names = []
    for k in runs:
        c = run_curves(cfg, k)
        name = f"worst_run_{k}.png"
        plot_tube(c, c.err, cfg.tube, os.path.join(out_dir, name), title=f"run {k}")
        names.append(name)
    return names


def _no_nan(x):
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_no_nan(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def strict_json(obj, default=float) -> bytes:
    """`obj` as strict JSON (NaN and ±inf, which JSON has no words for, written as null)."""
    return (json.dumps(_no_nan(obj), indent=2, default=default, allow_nan=False)
            + "\n").encode()


def write_report(cfg: SweepConfig, out_dir: str, table, stopped=None) -> dict:
    """Write summary.json, report.md and the figures; return the summary. stopped: (chunks
    present, chunks) of a sequential claim sweep that stopped when it decided (the summary's
    "stopped_after_chunks", and a line of report.md), else None."""
    summary = build_summary(cfg, table)
    if stopped is not None:
        summary["stopped_after_chunks"] = list(stopped)
    figures = _figures(cfg, table, out_dir, summary)
    figures += _worst_run_plots(cfg, out_dir, summary["worst_runs_by_tube_error"])
    atomic_bytes(os.path.join(out_dir, "summary.json"), strict_json(summary))
    atomic_bytes(os.path.join(out_dir, "report.md"),
                  _markdown(cfg, summary, figures).encode())
    return summary


# --- Claims ---------------------------------------------------------------------------------

def _claim_dict(res) -> dict:
    import dataclasses

    return dataclasses.asdict(res)  # strict_json writes its NaNs (no counterexample) as null


def write_claim_json(out_dir: str, res) -> None:
    """claim.json beside a claim sweep's data: the verdict of its acceptance rule."""
    atomic_bytes(os.path.join(out_dir, "claim.json"),
                  strict_json(_claim_dict(res), default=str))


def check_claims_output(out_dir: str, force: bool) -> None:
    """Refuse to overwrite an existing claims report (claims.md or claims.json) unless
    `force`."""
    from .io import check_output_dir

    check_output_dir(out_dir, force, ("claims.md", "claims.json"))


def _remove_claims_files(out_dir: str) -> None:
    """Remove what the claims report in `out_dir` wrote beside claims.md, as its claims.json
    lists it (its counterexamples' configs, the bisection figure), so that no stale file
    reads as the new report's; a file it does not list is left alone. Reached only where
    `check_claims_output` let the report be replaced (--force)."""
    try:
        with open(os.path.join(out_dir, "claims.json")) as f:
            old = json.load(f)
        names = [f"counterexample_{c['name']}.toml" for c in old.get("claims", [])
                 if c.get("counterexample") is not None]
        if old.get("bisections"):
            names.append("claims_bisection.png")
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return  # none there, or not one of ours: nothing is known to be ours
    for name in names:
        path = os.path.join(out_dir, os.path.basename(str(name)))
        if os.path.isfile(path):
            os.remove(path)


def _restriction_text(cfg) -> str:
    parts = []
    for a in cfg.axes:
        if a.kind == "fixed" and (a.name in DESIGN_AXES or (
                a.values[0] == 0.0 and a.name.startswith(("init", "noise")))):
            continue  # a fixed design choice is not part of the restriction set
        if a.kind == "fixed":
            parts.append(f"{a.name} = {a.values[0]:g}")
        elif a.kind == "grid":
            parts.append(f"{a.name} ∈ {{{', '.join(f'{v:g}' for v in a.values)}}}")
        elif a.dist == "uniform":
            parts.append(f"{a.name} ~ U[{a.args[0]:g}, {a.args[1]:g}]")
        else:
            parts.append(f"{a.name} ~ {a.dist}{tuple(round(x, 4) for x in a.args)}")
    return "; ".join(parts)


def write_claims_report(out_dir: str, results, bisections, profile) -> str:
    """claims.md (the table, the restriction estimates), claims.json, a replayable TOML per
    counterexample and a figure of the bisections; returns the path of claims.md."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .claims import PROPERTIES, claim_rule, format_bisection, replay_snippet
    from .runner import _versions

    os.makedirs(out_dir, exist_ok=True)
    _remove_claims_files(out_dir)
    lines = ["# The paper's claims, checked", "",
             f"Profile: **{profile['label']}** (`quadhybrid claims"
             f"{' --quick' if profile['label'] == 'quick' else ''}`). Each claim is a property "
             "of one closed-loop run (quadhybrid/claims.py) over a restriction set (its config "
             "in sweeps/claims/). Verdict: **fails** with a counterexample (the paper's claim "
             "is for every parameter in the set), **holds** when the one-sided "
             "Clopper–Pearson bound of P(violation), at the claim's confidence "
             "(`claim.confidence`), is below the claim's p_max, **inconclusive** otherwise "
             "(too few runs for p_max; the quick profile's 300 runs bound P below 1 % only, "
             "at 95 %).", "",
             "| claim | statement | restriction tested | runs | violations | P(violation) ≤ "
             "| verdict | counterexample |", "|---|---|---|---|---|---|---|---|"]
    out = {"profile": profile["label"], "claims": [], "bisections": [],
           "versions": _versions()}
    for cfg, r in results:
        rule = claim_rule(cfg)
        cx = "—"
        if r.counterexample is not None:
            name = f"counterexample_{r.name}.toml"
            atomic_bytes(os.path.join(out_dir, name),
                          replay_snippet(cfg, r.counterexample).encode())
            c = r.counterexample
            seq = c.get("mode_sequence") or "no transition"
            cx = (f"run {c['run']} ({seq}, status {c.get('status')}); "
                  f"[replay config]({name})")
        lines.append(f"| {r.name} | {PROPERTIES[r.property].statement} | "
                     f"{_restriction_text(cfg)} | {r.runs} | {r.violations} | {r.bound:.2g} "
                     f"at {100 * r.confidence:g} % (p_max {rule['p_max']:g}) | "
                     f"**{r.verdict}** | {cx} |")
        out["claims"].append(_claim_dict(r))
    if bisections:
        per_step = sorted({b["runs"] for _, b in bisections})
        bounds = ", ".join(f"{upper_bound(0, m, 0.95):.2g} with {m} runs" for m in per_step)
        lines += ["", "## Restriction estimates (bisection)", "",
                  "The largest restriction for which the claim held in every run of a "
                  "bisection step, with the paper's gains (assuming the property is monotone "
                  "in it). A step holds when none of its runs violates the property, which "
                  f"bounds P(violation) at that value only loosely (one-sided, 95 %: {bounds}), "
                  "and the values were picked by the search, with no correction for its "
                  "several steps: an estimate is a screening value, where to look, not a "
                  "verdict (the claim configs' sweeps give those).", "",
                  "| claim | estimate | steps (value: violations) |", "|---|---|---|"]
        fig, axes = plt.subplots(1, len(bisections), figsize=(3.2 * len(bisections), 2.8),
                                 squeeze=False)
        for ax, (cfg, b) in zip(axes[0], bisections):
            steps = ", ".join(f"{v:.4g}: {k}" for v, k in b["steps"])
            lines.append(f"| {cfg.name} | {format_bisection(b)} | {steps} |")
            vs = [v for v, _ in b["steps"]]
            ks = [k for _, k in b["steps"]]
            ax.scatter(vs, ks, c=["tab:green" if k == 0 else "tab:red" for k in ks])
            ax.set_title(cfg.name, fontsize=8)
            ax.set_xlabel(f"{b['axis']} ({b['kind']})", fontsize=8)
            ax.set_ylabel(f"violations / {b['runs']}", fontsize=8)
            out["bisections"].append({"claim": cfg.name, **b})
        fig.tight_layout()
        save_figure(fig, os.path.join(out_dir, "claims_bisection.png"))
        lines += ["", "![bisection steps](claims_bisection.png)"]
    v = out["versions"]
    lines += ["", f"quadhybrid {v.get('quadhybrid')}, JAX {v.get('jax')}, devices "
              f"{v.get('devices')}."]
    atomic_bytes(os.path.join(out_dir, "claims.json"),
                  strict_json(out, default=str))
    path = os.path.join(out_dir, "claims.md")
    atomic_bytes(path, ("\n".join(lines) + "\n").encode())
    return path
