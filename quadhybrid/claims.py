"""The paper's robustness claims as executable properties, with a statistical acceptance rule.

A claim is a sweep config (the maneuver, the restriction set as uncertainty axes, the tube ε)
plus a *property*: a predicate that one closed-loop run satisfies or not, evaluated on the
sweep's per-run records (`runner.chunk_rows`, the Parquet columns). The properties:

  prop1_tl_tracking   Prop. 1: while the TL (α, θ) law is active (take-off, from its switch-on
                      to the supervisor's FF latch), the tracking error stays in the ε-tube,
                      θ < π/2 − γ − ε_θ, and the mode does not change (no lift-off before the
                      latch, nothing spurious, no overturn). A run that never switched the
                      law on gives no evidence for it and counts as a violation (its errors
                      under the law are NaN).
  prop2_ff_tracking   Prop. 2: in FF under eq. (17), the run stays in FF, the ε-tube holds after
                      the transient (tube.t_start) and the x error converges (final |x̃| <=
                      tube.x / 5).
  thm3_ff_law_in_tl   Thm. 3: with the FF law applied while still in TL (after the latch), θ̃
                      stays bounded: θ < π/2 − γ − ε_θ over the whole run (no overturn, with
                      margin ε_θ), and FF is reached. The theorem's bound on θ̃ is existential;
                      the ε-tube on θ̃ after lift-off is Prop. 2's business (drag mismatch
                      makes it fail, see the take-off sweeps).
  sec6_supervisor     Sec. VI: the TL law is never used in FF and the controller switches
                      exactly twice (θ-only → (α, θ) → FF, i.e. the FF switch happens once;
                      on a landing config, once: its touchdown latch), the latch included,
                      and the run finished (an abnormal stop is a violation, as everywhere).
  takeoff_transitions the take-off makes exactly LL→TL→FF, nothing spurious, no abnormal stop.
  landing_transitions the landing makes FF→TL→LL or FF→LL, nothing spurious, no abnormal stop.

Acceptance rule (as statistical model checkers use it): the claim "P(a run violates the
property) < p_max" is accepted at `confidence` when the one-sided Clopper–Pearson upper bound
of the violation probability is below p_max (with zero violations: n >= ln(1 − c)/ln(1 − p_max),
2995 runs for 1e-3 at 95 %). A single violating run is a counterexample to the claim as the
paper states it (for all parameters in the set), and the verdict is then "fails". Sequential
checking processes chunks in order and stops at the first counterexample or as soon as the
bound is reached. Pure logic here; running is `run_claim` (in-process) or `quadhybrid sweep`.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from .integrate import Status
from .stats import runs_for_bound, upper_bound

__all__ = ["QUICK", "FULL", "evaluate_dataset", "format_result", "format_bisection",
           "PROPERTIES", "Property", "property_holds", "verdict", "ClaimResult", "run_claim",
           "restricted", "bisect_restriction", "claim_rule", "replay_snippet"]


@dataclasses.dataclass(frozen=True)
class Property:
    name: str
    statement: str
    holds: Callable  # (rows: dict of (n,) arrays, cfg) -> (n,) bool
    maneuvers: tuple = ("takeoff",)  # the sweep.maneuver values it is a statement about


def _below_theta_limit(r, cfg):
    """max θ below the overturn angle π/2 − γ (`model.theta_max`) less the tube's θ margin;
    a run without a max θ (NaN) is not."""
    from .model import theta_max
    from .params import paper_params

    limit = float(theta_max(paper_params(**dict(cfg.vehicle)).vehicle)) - cfg.tube[2]
    return np.nan_to_num(np.asarray(r["max_theta"], float), nan=np.inf) < limit


def _finished(r):
    return np.asarray(r["status"]) == Status.FINISHED


def _p1(r, cfg):
    e = np.stack([np.asarray(r[f"err_tl_law_{c}"], float) for c in ("x", "z", "theta")], -1)
    in_tube = np.nan_to_num(np.max(e / np.asarray(cfg.tube), -1), nan=np.inf) <= 1
    t_to = np.nan_to_num(np.asarray(r["t_takeoff"], float), nan=np.inf)
    t_latch = np.nan_to_num(np.asarray(r["t_latch"], float), nan=np.inf)
    return (_finished(r) & in_tube & (np.asarray(r["spurious"]) == 0)
            & _below_theta_limit(r, cfg) & (t_to >= t_latch))


def _p2(r, cfg):
    fin = np.nan_to_num(np.asarray(r["final_err_x"], float), nan=np.inf)
    return (_finished(r) & (np.asarray(r["n_transitions"]) == 0) & ~np.asarray(r["violation"])
            & (fin <= cfg.tube[0] / 5))


def _t3(r, cfg):
    return (_finished(r) & np.isfinite(np.asarray(r["t_takeoff"], float))
            & _below_theta_limit(r, cfg))


def _s6(r, cfg):
    # The take-off switches θ-only → (α, θ) → FF (its FF latch once); the landing's one
    # switch is its touchdown latch. The latch itself must have happened: a take-off that goes
    # θ-only → (α, θ) → θ-only also switches twice.
    # A run that stopped abnormally (overturned, a cap, non-finite) gives no evidence for it.
    switches = 2 if cfg.maneuver == "takeoff" else 1
    return (_finished(r) & (np.asarray(r["tl_law_in_ff_steps"]) == 0)
            & (np.asarray(r["controller_switches"]) == switches)
            & np.isfinite(np.asarray(r["t_latch"], float)))


def _seq(allowed):
    def holds(r, cfg):
        seq = np.asarray([s in allowed for s in r["mode_sequence"]], bool)
        return _finished(r) & seq & (np.asarray(r["spurious"]) == 0)
    return holds


PROPERTIES = {p.name: p for p in (
    Property("prop1_tl_tracking", "Prop. 1: TL (α, θ) tracking stays in the ε-tube, "
             "θ < π/2 − γ − ε, no mode change", _p1),
    Property("prop2_ff_tracking", "Prop. 2: FF tracking: stays in FF, ε-tube after the "
             "transient, x error converges", _p2, ("landing",)),  # from hover: a landing's FF
    Property("thm3_ff_law_in_tl", "Thm. 3: the FF law in TL keeps θ̃ bounded "
             "(θ < π/2 − γ − ε), no overturn, FF reached", _t3),
    Property("sec6_supervisor", "Sec. VI: TL law never used in FF, the supervisor latches once "
             "(take-off: its FF switch, after the (α, θ) switch; landing: touchdown)",
             _s6, ("takeoff", "landing")),
    Property("takeoff_transitions", "take-off makes exactly LL→TL→FF", _seq({"LL>TL>FF"})),
    Property("landing_transitions", "landing makes FF→TL→LL or FF→LL",
             _seq({"FF>TL>LL", "FF>LL"}), ("landing",)),
)}


def property_holds(name: str, rows: dict, cfg) -> np.ndarray:
    """(n,) bool: which runs satisfy property `name`."""
    return np.asarray(PROPERTIES[name].holds(rows, cfg), bool)


def claim_rule(cfg) -> dict:
    """The [claim] section with its defaults: property, p_max, confidence, sequential."""
    d = {"property": None, "p_max": 1e-3, "confidence": 0.95, "sequential": False}
    d.update(dict(cfg.claim))
    return d


def decided(n: int, k: int, rule: dict) -> str | None:
    """The sequential rule after n runs with k violations: "counterexample", "bound reached"
    (zero violations and the one-sided bound below p_max) or None (go on)."""
    if k > 0:
        return "counterexample"
    if upper_bound(0, n, rule["confidence"]) < rule["p_max"]:
        return "bound reached"
    return None


def verdict(k: int, n: int, p_max: float, confidence: float) -> tuple[str, float]:
    """(verdict, one-sided upper bound of P(violation)): "fails" with a counterexample,
    "holds" when the bound is below p_max, else "inconclusive" (too few runs)."""
    bound = upper_bound(k, n, confidence)
    if k > 0:
        return "fails", bound
    return ("holds" if bound < p_max else "inconclusive"), bound


@dataclasses.dataclass
class ClaimResult:
    name: str
    property: str
    runs: int
    violations: int
    bound: float
    verdict: str
    stopped: str              # why it stopped: "bound reached", "counterexample", "runs done"
    counterexample: dict | None  # the first violating run's record (its sampled values, ...)
    confidence: float = 0.95  # of the one-sided bound (the claim's claim.confidence)


def run_claim(cfg, runs: int | None = None, sequential: bool | None = None,
              progress=None, n_devices: int | None = None) -> ClaimResult:
    """Check a claim config in-process, chunk by chunk (one compiled program per static config;
    the sampled values, the seed and the gains enter as inputs). runs defaults to what the
    bound needs (at least cfg.runs); sequential defaults to the config's rule."""
    import jax

    from .runner import chunk_rows
    from .sweep import sweep_chunk_fn

    rule = claim_rule(cfg)
    prop = rule["property"]
    if prop is None:
        raise ValueError("config has no [claim] section with a property")
    need = runs_for_bound(rule["p_max"], rule["confidence"])
    n_total = runs if runs is not None else max(need, cfg.runs)
    seq = rule["sequential"] if sequential is None else sequential
    n_dev = n_devices or len(jax.local_devices())
    fn, _ = sweep_chunk_fn(cfg, n_dev)  # the sweep's own sampling and program
    k = n = 0
    first = None
    stopped = "runs done"
    for start in range(0, n_total, cfg.chunk):
        idx = np.arange(start, min(start + cfg.chunk, n_total))
        m = len(idx)
        rows = chunk_rows(cfg, idx, fn(idx))
        ok = property_holds(prop, rows, cfg)
        if first is None and not ok.all():
            j = int(np.flatnonzero(~ok)[0])
            first = {c: (v[j].item() if hasattr(v[j], "item") else v[j]) for c, v in rows.items()}
        k += int((~ok).sum())
        n += m
        if progress is not None:
            progress(n, k)
        if seq and decided(n, k, rule):
            stopped = decided(n, k, rule)
            break
    v, bound = verdict(k, n, rule["p_max"], rule["confidence"])
    return ClaimResult(name=cfg.name or prop, property=prop, runs=n,
                       violations=k, bound=bound, verdict=v, stopped=stopped,
                       counterexample=first, confidence=rule["confidence"])


def restricted(cfg, axis: str, value: float, kind: str = "halfwidth", center: float = 0.0):
    """cfg with its restriction on `axis` set to `value`: kind "halfwidth" samples the axis
    uniformly on [center − value, center + value]; "value" fixes it at value; "upper" samples
    uniformly on [center, value]."""
    from .config import AXES, DESIGN_AXES, Axis

    if axis in DESIGN_AXES:
        raise ValueError(f"claims.restricted: {axis!r} is a design choice (config.DESIGN_AXES), "
                         "not part of a restriction set")
    if kind == "halfwidth":
        ax = Axis(axis, "dist", dist="uniform", args=(center - value, center + value)) \
            if value > 0 else Axis(axis, "fixed", values=(float(center),))
    elif kind == "upper":
        ax = Axis(axis, "dist", dist="uniform", args=(center, value)) if value > center \
            else Axis(axis, "fixed", values=(float(center),))
    else:
        ax = Axis(axis, "fixed", values=(float(value),))
    axes = tuple(ax if a.name == axis else a for a in cfg.axes)
    assert len(axes) == len(AXES)
    return dataclasses.replace(cfg, axes=axes)


def bisect_restriction(cfg, axis: str, lo: float, hi: float, *, kind="halfwidth", center=0.0,
                       runs=200, iters=5, progress=None) -> dict:
    """The largest restriction on `axis` for which the claim holds (no violation in `runs`
    runs), by bisection on [lo, hi] assuming monotonicity. Returns {'axis', 'kind', 'holds_at'
    (largest value tested that held, or None), 'fails_at' (smallest that failed, or None),
    'runs', 'steps': [(value, violations)]}."""
    prop = claim_rule(cfg)["property"]
    steps = []

    def check(v):
        r = run_claim(restricted(cfg, axis, v, kind, center), runs=runs, sequential=True)
        steps.append((float(v), r.violations))
        if progress is not None:
            progress(v, r.violations)
        return r.violations == 0

    good = lo if check(lo) else None
    if good is None:
        return {"axis": axis, "kind": kind, "property": prop, "holds_at": None, "fails_at": lo,
                "runs": runs, "steps": steps}
    bad = None if check(hi) else hi
    if bad is None:
        return {"axis": axis, "kind": kind, "property": prop, "holds_at": hi, "fails_at": None,
                "runs": runs, "steps": steps}
    for _ in range(iters):
        mid = 0.5 * (good + bad)
        if check(mid):
            good = mid
        else:
            bad = mid
    return {"axis": axis, "kind": kind, "property": prop, "holds_at": good, "fails_at": bad,
            "runs": runs, "steps": steps}


def replay_snippet(cfg, record: dict) -> str:
    """A TOML config that reproduces one run exactly: the claim's config with every axis fixed
    at the run's sampled values; its run `record['run']` is the run (same index, same noise
    key), so `quadhybrid sweep` then `quadhybrid replay DIR --run K` re-simulates it."""
    from .config import DESIGN_AXES, UNCERTAINTY_AXES

    k = int(record["run"])
    lines = [f"# counterexample: run {k} of property {claim_rule(cfg)['property']}",
             "[sweep]", f'maneuver = "{cfg.maneuver}"', f"runs = {k + 1}", f"chunk = {cfg.chunk}",
             f"seed = {cfg.seed}", f'precision = "{cfg.precision}"',
             f"t_final = {cfg.t_final!r}", f"dt = {cfg.dt!r}", f"hold = {cfg.hold}",
             "[tube]", f"x = {cfg.tube[0]!r}", f"z = {cfg.tube[1]!r}",
             f"theta = {cfg.tube[2]!r}", f"t_start = {cfg.tube_t_start!r}"]
    for sec, items in (("vehicle", cfg.vehicle), ("nominal", cfg.nominal),
                       ("gains", cfg.gains)):
        if items:
            lines.append(f"[{sec}]")
            lines += [f"{a} = {b!r}" for a, b in items]
    lines += ["[design]", f"sigma1 = {cfg.sigma1!r}"] + [f"{a} = {b!r}" for a, b in cfg.design]
    lines += [f"{a} = {float(record[a])!r}" for a in DESIGN_AXES]
    lines += ["[initial]", f"theta = {cfg.theta0!r}" if cfg.maneuver == "takeoff"
              else f"height = {cfg.height!r}"]
    lines.append("[uncertainty]")
    lines += [f"{a} = {float(record[a])!r}" for a in UNCERTAINTY_AXES]
    return "\n".join(lines) + "\n"


#: Profiles of `quadhybrid claims`: runs per claim (sequential) and the bisection's size.
QUICK = {"label": "quick", "runs": lambda cfg: 300, "bisect_runs": 50, "bisect_iters": 4}
FULL = {"label": "full", "runs": lambda cfg: None, "bisect_runs": 300, "bisect_iters": 6}


def evaluate_dataset(cfg, table) -> ClaimResult:
    """The claim's verdict on a sweep's records (a pyarrow Table or dict of columns), in run
    order; with a sequential rule, only the runs up to the decision count."""
    from .runner import table_columns

    rows = (table_columns(table) if hasattr(table, "column")
            else {c: np.asarray(v) for c, v in table.items()})
    rule = claim_rule(cfg)
    ok = property_holds(rule["property"], rows, cfg)
    n = len(ok)
    k = int((~ok).sum())
    stopped = "runs done"
    if rule["sequential"]:
        # `decided` replayed at each chunk's end (the last may be short), as the sweep's stop
        # applies it, over the runs 0, 1, ... present without a gap (a directory swept past
        # its decision reads as stopped there).
        run = np.asarray(rows["run"])
        gap = np.flatnonzero(run != np.arange(n))
        whole = int(gap[0]) if len(gap) else n
        bad = np.cumsum(~ok)
        for e in range(cfg.chunk, cfg.total_runs + cfg.chunk, cfg.chunk):
            e = min(e, cfg.total_runs)
            if e > whole:
                break
            d = decided(e, int(bad[e - 1]), rule)
            if d is not None:
                stopped, n, k = d, e, int(bad[e - 1])
                break
    first = None
    if k:
        j = int(np.flatnonzero(~ok)[0])
        first = {c: (v[j].item() if hasattr(v[j], "item") else v[j]) for c, v in rows.items()}
    v, bound = verdict(k, n, rule["p_max"], rule["confidence"])
    return ClaimResult(name=cfg.name or rule["property"], property=rule["property"], runs=n,
                       violations=k, bound=bound, verdict=v, stopped=stopped,
                       counterexample=first, confidence=rule["confidence"])


def format_result(r: ClaimResult) -> str:
    # "of the property": a claim sweep's table below this line counts the tube's violations
    s = (f"{r.name}: {r.verdict} — {r.violations} violation(s) of the property in {r.runs} "
         f"runs, P(property violated) <= {r.bound:.3g} ({100 * r.confidence:g} % one-sided "
         "CP), stopped: "
         f"{r.stopped}")
    if r.counterexample is not None:
        c = r.counterexample
        s += (f"\n  counterexample: run {c['run']}: " + ", ".join(
            f"{a}={c[a]:.4g}" for a in ("lam_x", "lam_z", "lam_h", "beta", "noise_uniform",
                                          "init_x", "init_z", "init_theta", "init_theta_dot",
                                          "sigma2")
            if a in c) + f"; sequence {c.get('mode_sequence') or 'no transition'}, status "
            f"{c.get('status')}")
    return s


def format_bisection(b: dict) -> str:
    what = {"halfwidth": "half-width", "value": "value", "upper": "upper end"}[b["kind"]]
    if b["holds_at"] is None:
        return f"restriction {b['axis']} {what}: fails already at {b['fails_at']:.4g}"
    if b["fails_at"] is None:
        return (f"restriction {b['axis']} {what}: holds over the whole search range "
                f"(up to {b['holds_at']:.4g})")
    return (f"restriction {b['axis']} {what}: largest holding value in "
            f"[{b['holds_at']:.4g}, {b['fails_at']:.4g}) ({b['runs']} runs per step)")
