"""Summary, Markdown report and figures of a sweep, rebuilt from its Parquet dataset alone.

Rates are probabilities with exact Clopper–Pearson 95 % intervals (`stats.rate`):
- violation: the run left the ε-tube, or did not finish normally (overturn, mirror contact,
  caps, non-finite state: such runs count as violations and their errors are never averaged);
- spurious: the run made a transition outside the maneuver's intended sequence;
- abnormal: the run's status is not "finished".
"""

from __future__ import annotations

import collections
import json
import math
import os

import numpy as np

from .config import SweepConfig
from .integrate import STATUS_NAMES
from .stats import rate

__all__ = ["build_summary", "write_report"]


def _cols(table):
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def _normalized_error(d, cfg):
    tol = cfg.tube
    return np.nanmax(np.stack([d["err_x"] / tol[0], d["err_z"] / tol[1],
                               d["err_theta"] / tol[2]]), axis=0)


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
                      "violation": rate(int(viol[m].sum()), int(m.sum())),
                      "spurious": rate(int(spur[m].sum()), int(m.sum())),
                      "abnormal": rate(int(abnormal[m].sum()), int(m.sum()))})
    kinds = collections.Counter()
    for s in d["spurious_kinds"]:
        for k in (s.split(";") if s else []):
            kinds[k] += 1
    norm = _normalized_error(d, cfg)
    finite = np.isfinite(norm)
    order = np.argsort(np.where(finite, -norm, -np.inf))
    worst_abn = [int(r) for r in d["run"][abnormal][:cfg.worst]]
    worst = [int(d["run"][i]) for i in order[:cfg.worst] if finite[i]]
    fin = d["err_x"][np.isfinite(d["err_x"])]
    summary = {
        "maneuver": cfg.maneuver, "runs": n, "cells": cfg.n_cells, "runs_per_cell": cfg.runs,
        "digest": cfg.digest(), "tube": dict(zip(("x", "z", "theta"), cfg.tube)),
        "overall": {"violation": rate(int(viol.sum()), n),
                    "spurious": rate(int(spur.sum()), n),
                    "abnormal": rate(int(abnormal.sum()), n),
                    "tl_law_in_ff": rate(int((d["tl_law_in_ff_steps"] > 0).sum()), n)},
        "status_counts": {STATUS_NAMES[s]: int(c) for s, c in
                          zip(*np.unique(d["status"], return_counts=True))},
        "mode_sequences": dict(collections.Counter(d["mode_sequence"]).most_common(10)),
        "spurious_kinds": dict(kinds.most_common()),
        "worst_runs_by_tube_error": worst,
        "abnormal_runs": worst_abn,
        "tube_error_quantiles": {
            q: float(np.quantile(norm[finite], q / 100)) if finite.any() else math.nan
            for q in (50, 90, 99, 100)},
        "err_x_max": float(fin.max()) if fin.size else math.nan,
        "cell_results": cells,
    }
    return summary


def _fmt_rate(r):
    return f"{r['p']:.4f} [{r['ci_low']:.4f}, {r['ci_high']:.4f}] ({r['k']}/{r['n']})"


def summary_table(summary) -> str:
    """The plain-text table the CLI prints at the end of a sweep."""
    lines = [f"{summary['maneuver']}: {summary['runs']} runs in {summary['cells']} cell(s)",
             f"{'cell':>5}  {'grid':<38} {'P(violation) [95% CI]':<36} "
             f"{'P(spurious) [95% CI]':<36}"]
    for c in summary["cell_results"]:
        g = ", ".join(f"{k}={v:g}" for k, v in c["grid"].items()) or "-"
        lines.append(f"{c['cell']:>5}  {g:<38} {_fmt_rate(c['violation']):<36} "
                     f"{_fmt_rate(c['spurious']):<36}")
    o = summary["overall"]
    lines.append(f"{'all':>5}  {'':<38} {_fmt_rate(o['violation']):<36} "
                 f"{_fmt_rate(o['spurious']):<36}")
    lines.append("status: " + ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items()))
    return "\n".join(lines)


def _markdown(cfg, summary, figures) -> str:
    o = summary["overall"]
    out = [f"# Sweep report: {cfg.maneuver}", "",
           f"{summary['runs']} runs, {summary['cells']} cell(s) × {cfg.runs}, seed {cfg.seed}, "
           f"{cfg.precision}, dt = {cfg.dt} s, t_final = {cfg.t_final} s. Config digest "
           f"`{summary['digest'][:16]}`.", "",
           f"ε-tube: |x̃| ≤ {cfg.tube[0]} m, |z̃| ≤ {cfg.tube[1]} m, |θ̃| ≤ {cfg.tube[2]} rad "
           f"(t ≥ {cfg.tube_t_start} s). Probabilities with exact Clopper–Pearson 95 % "
           "intervals; with 0 failures the upper end is the rule-of-three bound.", "",
           "| rate | probability [95 % CI] (k/n) |", "| --- | --- |",
           f"| tube violation | {_fmt_rate(o['violation'])} |",
           f"| spurious transition | {_fmt_rate(o['spurious'])} |",
           f"| abnormal status | {_fmt_rate(o['abnormal'])} |",
           f"| TL law used in FF (Sec. VI) | {_fmt_rate(o['tl_law_in_ff'])} |", "",
           "## Per cell", "",
           "| cell | grid | P(violation) | P(spurious) | P(abnormal) |",
           "| --- | --- | --- | --- | --- |"]
    for c in summary["cell_results"]:
        g = ", ".join(f"{k} = {v:g}" for k, v in c["grid"].items()) or "-"
        out.append(f"| {c['cell']} | {g} | {_fmt_rate(c['violation'])} | "
                   f"{_fmt_rate(c['spurious'])} | {_fmt_rate(c['abnormal'])} |")
    out += ["", "## Transitions", "", "| mode sequence | runs |", "| --- | --- |"]
    out += [f"| {k or '(none)'} | {v} |" for k, v in summary["mode_sequences"].items()]
    out += ["", "Spurious transitions by kind: " + (", ".join(
        f"{k}: {v}" for k, v in summary["spurious_kinds"].items()) or "none") + ".", "",
        "Status: " + ", ".join(f"{k}: {v}" for k, v in summary["status_counts"].items()) + ".",
        "", "## Worst runs", "",
        "By normalized tube error max_i |e_i|/tol_i (replay with `quadhybrid replay DIR --run K`): "
        + (", ".join(str(r) for r in summary["worst_runs_by_tube_error"]) or "none") + "."]
    if summary["abnormal_runs"]:
        out.append("Abnormal runs: " + ", ".join(map(str, summary["abnormal_runs"])) + ".")
    q = summary["tube_error_quantiles"]
    out += ["", "Normalized tube error quantiles (finished runs): " + ", ".join(
        f"p{k} = {v:.3f}" for k, v in q.items()) + "."]
    if figures:
        out += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(out) + "\n"


def _figures(cfg, table, out_dir) -> list[str]:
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
    fig.savefig(os.path.join(out_dir, "tube_error_hist.png"), dpi=100)
    plt.close(fig)
    names.append("tube_error_hist.png")
    grid = cfg.grid_axes
    viol = d["violation"].astype(float)
    spur = (d["spurious"] > 0).astype(float)
    if len(grid) >= 2:
        a, b = grid[0], grid[1]
        for label, val in (("violation", viol), ("spurious", spur)):
            M = np.full((len(a.values), len(b.values)), np.nan)
            for i, va in enumerate(a.values):
                for j, vb in enumerate(b.values):
                    m = np.isclose(d[a.name], va) & np.isclose(d[b.name], vb)
                    if m.any():
                        M[i, j] = val[m].mean()
            fig, ax = plt.subplots(figsize=(5, 4))
            im = ax.imshow(M, origin="lower", aspect="auto", vmin=0, vmax=1, cmap="viridis")
            ax.set_xticks(range(len(b.values)), [f"{v:g}" for v in b.values])
            ax.set_yticks(range(len(a.values)), [f"{v:g}" for v in a.values])
            ax.set_xlabel(b.name)
            ax.set_ylabel(a.name)
            ax.set_title(f"P({label})")
            fig.colorbar(im)
            fig.tight_layout()
            name = f"heatmap_{label}.png"
            fig.savefig(os.path.join(out_dir, name), dpi=100)
            plt.close(fig)
            names.append(name)
    elif len(grid) == 1:
        a = grid[0]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for label, val in (("violation", viol), ("spurious", spur)):
            p, lo, hi = [], [], []
            for va in a.values:
                m = np.isclose(d[a.name], va)
                r = rate(int(val[m].sum()), int(m.sum()))
                p.append(r["p"])
                lo.append(r["ci_low"])
                hi.append(r["ci_high"])
            ax.errorbar(a.values, p, yerr=[np.subtract(p, lo), np.subtract(hi, p)],
                        marker="o", capsize=3, label=f"P({label})")
        ax.set_xlabel(a.name)
        ax.set_ylabel("probability (95 % CI)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, "rates_by_axis.png"), dpi=100)
        plt.close(fig)
        names.append("rates_by_axis.png")
    return names


def _worst_run_plots(cfg: SweepConfig, out_dir: str, runs) -> list[str]:
    """Tube plots of the given runs, re-simulated one by one with their trajectory kept."""
    import jax.numpy as jnp

    from .control import tracking_errors
    from .integrate import simulate
    from .plots import plot_tube
    from .sweep import build_run_inputs, qmc_table

    qt = qmc_table(cfg)
    names = []
    for k in runs:
        u = None if qt is None else jnp.asarray(qt[k % cfg.runs])
        params, ctrl, sensor, mode0, xi0, key, _ = build_run_inputs(cfg, jnp.asarray(k), u)
        traj = simulate(params, mode0, xi0, ctrl, cfg.t_final, cfg.dt, sensor=sensor, key=key,
                        hold=cfg.hold, zoh=cfg.hold > 1)
        err, _, _ = tracking_errors(ctrl, traj, params)
        name = f"worst_run_{k}.png"
        plot_tube(traj, err, cfg.tube, os.path.join(out_dir, name), title=f"run {k}")
        names.append(name)
    return names


def write_report(cfg: SweepConfig, out_dir: str, table) -> dict:
    """Write summary.json, report.md and the figures; return the summary."""
    from .runner import _atomic_bytes

    summary = build_summary(cfg, table)
    figures = _figures(cfg, table, out_dir)
    figures += _worst_run_plots(cfg, out_dir, summary["worst_runs_by_tube_error"])
    _atomic_bytes(os.path.join(out_dir, "summary.json"),
                  (json.dumps(summary, indent=2, default=float) + "\n").encode())
    _atomic_bytes(os.path.join(out_dir, "report.md"),
                  _markdown(cfg, summary, figures).encode())
    return summary
