"""Sweep configuration files (TOML, read with the standard library's `tomllib`).

A config is validated completely before anything runs or is written: an unknown key, a wrong
type, NaN, an inverted range or an impossible design raises `ConfigError` naming the key path
and the value. The schema (every section but [sweep] is optional):

    [sweep]       maneuver = "takeoff" | "landing"; runs (per grid cell; at most 2**31 - 1 in
                  all, `RUNS_MAX`); chunk (runs per part file; at most 10**6 chunks); seed;
                  precision = "float32" | "float64"; t_final [s]; dt [s]; hold (steps);
                  worst (runs to replay for the report's tube plots); sampling =
                  "random" | "sobol" | "lhs" (how distributions are sampled)
    [tube]        x, z, theta: per-component tolerances [m, m, rad]; t_start [s]: the tube is
                  checked for t >= t_start. A run leaves the tube when max_i |e_i| / tol_i > 1
                  (the weighted max-norm) on a component its controller tracks.
    [vehicle]     overrides of quadhybrid.Vehicle fields (paper values by default)
    [nominal]     overrides of lam_x0, lam_z0, lam_h0, beta_bar
    [design]      overrides of the maneuver's design (TakeoffDesign / LandingDesign fields),
                  plus sigma1: the noise bound of Sec. VI the design assumes (σ2 > σ1 > 0 is
                  required; the noise actually applied may exceed it, on purpose). sigma2,
                  the supervisor's threshold, may be a grid axis too ({values = [...]} or
                  {linspace = [a, b, n]}, every value > sigma1; not a distribution): like the
                  uncertainty axes it is an input of the compiled program (`DESIGN_AXES`)
    [gains]       overrides of the TL gains (kp_alpha, kd_alpha, kp_theta, kd_theta) and the
                  FF gains of eq. (17) (K1, K2, lam1, lam2, KP, KD, k1, k2): numbers, inputs
                  of the compiled program (`sweep.with_seed`), so other gains compile nothing
    [initial]     height [m] (landing: the hover height the approach starts from);
                  theta [rad] (take-off: start tilted on the foot P2 in TL at rest, with
                  design.theta_start = theta so that θ* is held there; 0: start landed)
    [uncertainty] lam_x, lam_z, lam_h, beta, noise_uniform, noise_gaussian, noise_bias, and the
                  initial errors init_x, init_z [m], init_theta [rad], init_theta_dot [rad/s]
                  (added to the initial state after the controller has anchored its reference
                  at the nominal one; in TL init_x moves the foot and z follows the contact):
                  each a number (fixed), {values = [...]} or {linspace = [a, b, n]} (a grid
                  axis), or {dist = "uniform", low, high} | {dist = "normal", mean, std} |
                  {dist = "truncnormal", mean, std, low, high} (sampled per run).
    [claim]       property (a name of quadhybrid.claims.PROPERTIES), p_max (default 1e-3),
                  confidence (0.95), sequential (false): the statistical acceptance rule of a
                  claim sweep (see quadhybrid.claims); its bound counts independent runs, so
                  a config with a [claim] must sample at random (sweep.sampling), from one
                  restriction set (no grid axis), and the property must be one of its
                  maneuver's (`claims.Property.maneuvers`)

Every number must be finite in the sweep's precision, and a nonzero one normal (1e300 and
1e-50 are refused in float32).

Grid axes form a Cartesian product of cells (the [uncertainty] axes in the order above, then
design.sigma2: `AXES`, the last varying fastest); each cell gets `runs` Monte-Carlo runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib

__all__ = ["ConfigError", "SweepConfig", "Axis", "load_config", "parse_config", "AXES",
           "DESIGN_AXES", "UNCERTAINTY_AXES"]

AXES = ("lam_x", "lam_z", "lam_h", "beta", "noise_uniform", "noise_gaussian", "noise_bias",
        "init_x", "init_z", "init_theta", "init_theta_dot", "sigma2")
INIT_AXES = AXES[7:11]
#: Axes given in [design], not [uncertainty]: the supervisor threshold σ2 [N] of Sec. VI, a
#: number or a grid (a design choice, not sampled). An input of the program like the
#: uncertainty axes, so a grid over it, or a sweep under another σ2, compiles no new simulation
#: program (only the small sampler, which holds the grid's values).
DESIGN_AXES = ("sigma2",)
UNCERTAINTY_AXES = tuple(a for a in AXES if a not in DESIGN_AXES)


def axis_path(name: str) -> str:
    """The config key of axis `name`: `design.sigma2` or `uncertainty.<name>`."""
    return f"{'design' if name in DESIGN_AXES else 'uncertainty'}.{name}"
_NONNEG_AXES = {"lam_x", "lam_z", "lam_h", "noise_uniform", "noise_gaussian"}
_MANEUVERS = ("takeoff", "landing")
_DEFAULT_AXIS = {"lam_x": 1.0, "lam_z": 1.0, "lam_h": 10.0, "beta": 1.0,
                 "noise_uniform": 0.0, "noise_gaussian": 0.0, "noise_bias": 0.0,
                 "init_x": 0.0, "init_z": 0.0, "init_theta": 0.0, "init_theta_dot": 0.0}
_GAINS = ("kp_alpha", "kd_alpha", "kp_theta", "kd_theta",
          "K1", "K2", "lam1", "lam2", "KP", "KD", "k1", "k2")


class ConfigError(ValueError):
    """A bad sweep config: the message names the key path and the value."""


@dataclasses.dataclass(frozen=True)
class Axis:
    """One uncertain quantity: kind "fixed" (value), "grid" (values) or "dist" (dist, args)."""

    name: str
    kind: str
    values: tuple = ()
    dist: str = ""
    args: tuple = ()


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A validated sweep config (`load_config`, `parse_config`; the TOML schema is this
    module's docstring): hashable, static. maneuver "takeoff" | "landing"; runs per cell;
    chunk (runs per compiled call); seed; precision "float32" | "float64"; t_final [s] and
    dt [s] (a whole number of steps); hold (steps between controller samples); worst (runs
    the report replays); sampling "random" | "sobol" | "lhs"; tube (x [m], z [m], θ [rad])
    half-widths, checked from tube_t_start [s]; vehicle, nominal, design, gains: (field,
    value) pairs of the parameter and controller PyTrees (SI units); sigma1 [N] the noise
    bound the design assumes; height [m] the landing's hover height; theta0 [rad] the
    take-off's initial tilt; axes: one `Axis` per entry of AXES (the uncertain λx, λz, λH,
    β, the noise, the initial errors and design.sigma2)."""

    maneuver: str
    runs: int
    chunk: int
    seed: int
    precision: str
    t_final: float
    dt: float
    hold: int
    worst: int
    sampling: str
    tube: tuple          # (x, z, theta) tolerances
    tube_t_start: float
    vehicle: tuple       # ((field, value), ...)
    nominal: tuple
    design: tuple
    sigma1: float
    height: float
    axes: tuple          # Axis per AXES entry
    source: str = ""     # the TOML text, kept for the output directory
    gains: tuple = ()    # ((field, value), ...) of TLGains / FFGains
    theta0: float = 0.0  # take-off: initial tilt [rad] (0: landed)
    claim: tuple = ()    # ((key, value), ...) of the [claim] section
    name: str = ""       # [sweep] name (a label for reports)

    def axis(self, name) -> Axis:
        return self.axes[AXES.index(name)]

    def static_key(self) -> str:
        """Digest of what the compiled simulation depends on: everything but the axes (the
        uncertainty's and design.sigma2, `DESIGN_AXES`), the seed, the controller's gains, the
        run count and the claim rule (those enter as traced values or host logic:
        `sweep.with_seed`)."""
        d = self.normalized()
        for k in ("axes", "seed", "gains", "runs", "claim", "worst", "sampling", "name"):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()

    @property
    def grid_axes(self):
        return tuple(a for a in self.axes if a.kind == "grid")

    @property
    def dist_axes(self):
        """The axes drawn from a distribution, per run (in AXES's order)."""
        return tuple(a for a in self.axes if a.kind == "dist")

    @property
    def n_cells(self) -> int:
        return math.prod(len(a.values) for a in self.grid_axes)

    @property
    def total_runs(self) -> int:
        return self.n_cells * self.runs

    def normalized(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source")
        d["results_version"] = RESULTS_VERSION
        d["vehicle"] = _effective_vehicle(self.vehicle)
        return d

    def digest(self) -> str:
        """SHA-256 of the normalized config: two configs with the same digest give the same
        results (chunk size included, since part files are per chunk)."""
        text = json.dumps(self.normalized(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def replace(self, **kw) -> "SweepConfig":
        out = dataclasses.replace(self, **kw)
        _check_sweep_numbers(out)
        return out

    def with_overrides(self, **kw) -> "SweepConfig":
        """This config with [sweep] keys set from a command line (`--runs`, `--chunk`,
        `--seed`, `--precision`): each checked as the file's value would be, and the TOML
        text (`source`, kept in the output directory as config.toml) rewritten to hold them,
        so that the directory's config is the sweep it holds (`report`, `replay`)."""
        for k, v in kw.items():
            if k not in _OVERRIDABLE:
                raise ConfigError(f"--{k}: not a [sweep] key a command line may set")
            if k == "precision":
                _one_of("--precision", v, ("float32", "float64"), "must be 'float32' or 'float64'")
            else:
                _number(f"--{k}", v, positive=k != "seed", nonneg=True, integer=True)
                if k == "seed" and v > SEED_MAX:
                    raise _err("--seed", v, f"must be <= {SEED_MAX} (a 32-bit PRNG seed)")
        want = dataclasses.replace(self, **kw)
        cannot = ConfigError(f"cannot write {', '.join('--' + k for k in kw)} into this "
                             "config's text (its [sweep] keys are not each on a line of "
                             "their own under a [sweep] header: an inline table?); set them "
                             "in the file instead")
        text = _set_sweep_keys(self.source, kw)
        try:
            tomllib.loads(text)
        except tomllib.TOMLDecodeError:  # a layout _set_sweep_keys does not handle
            raise cannot from None
        try:  # checks it all; a key the command line set is named as its option
            got = parse_config(text, "the config with the command line's values")
        except ConfigError as err:
            msg = str(err)
            for k in kw:
                msg = re.sub(rf"\bsweep\.{k}\b", f"--{k}", msg)
            raise ConfigError(msg) from None
        if got.normalized() != want.normalized():  # another layout it does not handle
            raise cannot
        return got


def _err(path, value, must):
    return ConfigError(f"{path} = {value!r}: {must}")


def _one_of(path, value, options, must=None):
    """value, if it is one of the strings `options` (a list or a table given there is an
    error too, not a TypeError); else a ConfigError naming path and value."""
    if not isinstance(value, str) or value not in options:
        raise _err(path, value, must or f"must be one of {', '.join(options)}")
    return value


def _number(path, value, *, positive=False, nonneg=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(path, value, "must be a number" if not integer else "must be an integer")
    if integer and not isinstance(value, int):
        raise _err(path, value, "must be an integer")
    if not math.isfinite(value):
        raise _err(path, value, "must be finite")
    if positive and value <= 0:
        raise _err(path, value, "must be > 0")
    if nonneg and value < 0:
        raise _err(path, value, "must be >= 0")
    return value


def _table(path, value):
    if not isinstance(value, dict):
        raise _err(path, value, "must be a table")
    return value


def _known(path, table, allowed):
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{path}.{key}: unknown key (allowed: {', '.join(sorted(allowed))})")


_TRUNC_STD = 8  # a truncnormal's interval within this many std of its mean (ndtr(−8) = 6e-16)


def _axis(name, value, section="uncertainty") -> Axis:
    path = f"{section}.{name}"
    nonneg = name in _NONNEG_AXES
    if section == "design" and isinstance(value, dict) and "dist" in value:
        raise _err(path, value, "is a design choice: a number or a grid ({values=[...]}, "
                   "{linspace=[a, b, n]}), not a distribution")
    forms = ("a number, {values=[...]} or {linspace=[a, b, n]}" if section == "design" else
             "a number, {values=[...]}, {linspace=[a, b, n]} or {dist=...}")
    if isinstance(value, list):  # a bare list: the grid form was likely meant
        raise _err(path, value, f"must be {forms} (a grid of these values: "
                   f"{{ values = {value!r} }})")
    if not isinstance(value, dict):
        v = _number(path, value, nonneg=nonneg)
        return Axis(name, "fixed", values=(float(v),))
    if "values" in value:
        _known(path, value, {"values"})
        vals = value["values"]
        if not isinstance(vals, list) or not vals:
            raise _err(f"{path}.values", vals, "must be a non-empty list of numbers")
        out = tuple(float(_number(f"{path}.values[{i}]", v, nonneg=nonneg))
                    for i, v in enumerate(vals))
        for i, v in enumerate(out):
            if v in out[:i]:
                raise _err(f"{path}.values[{i}]", v, "repeats an earlier value (two grid "
                           "cells would be one)")
        return Axis(name, "grid", values=out)
    if "linspace" in value:
        _known(path, value, {"linspace"})
        ls = value["linspace"]
        if not isinstance(ls, list) or len(ls) != 3:
            raise _err(f"{path}.linspace", ls, "must be [start, stop, count]")
        a = _number(f"{path}.linspace[0]", ls[0], nonneg=nonneg)
        b = _number(f"{path}.linspace[1]", ls[1], nonneg=nonneg)
        n = _number(f"{path}.linspace[2]", ls[2], positive=True, integer=True)
        if b < a:
            raise _err(f"{path}.linspace", ls, "is an inverted range (stop < start)")
        if b == a and n > 1:
            raise _err(f"{path}.linspace", ls, "repeats one value (start = stop, count > 1)")
        vals = (a,) if n == 1 else tuple(a + (b - a) * i / (n - 1) for i in range(n))
        return Axis(name, "grid", values=tuple(float(v) for v in vals))
    if "dist" in value:
        dist = value["dist"]
        keys = {"uniform": ("low", "high"), "normal": ("mean", "std"),
                "truncnormal": ("mean", "std", "low", "high")}
        _one_of(f"{path}.dist", dist, keys)
        _known(path, value, {"dist", *keys[dist]})
        args = {}
        for k in keys[dist]:
            if k not in value:
                raise ConfigError(f"{path}.{k}: missing (dist = {dist!r} needs "
                                  f"{', '.join(keys[dist])})")
            args[k] = float(_number(f"{path}.{k}", value[k]))
        if "std" in args and args["std"] <= 0:
            raise _err(f"{path}.std", args["std"], "must be > 0")
        if "low" in args and not args["low"] < args["high"]:
            raise _err(f"{path}.low", args["low"], f"must be < high = {args['high']!r} "
                       "(inverted range)")
        if nonneg and "low" in args and args["low"] < 0:
            raise _err(f"{path}.low", args["low"], "must be >= 0")
        if nonneg and dist == "normal":
            raise ConfigError(f"{path}.dist = 'normal': {name} must be >= 0; use truncnormal")
        if dist == "truncnormal":
            m, sd, lo, hi = (args[k] for k in keys[dist])
            far = max(lo - m, m - hi, 0.0) / sd
            if far > _TRUNC_STD:
                raise ConfigError(
                    f"{path}: [low, high] = [{lo!r}, {hi!r}] lies {far:.3g} std from mean = "
                    f"{m!r} (at most {_TRUNC_STD} allowed): the distribution is all at one end "
                    "there; use a uniform, or a mean and std that reach the interval")
        return Axis(name, "dist", dist=dist, args=tuple(args[k] for k in keys[dist]))
    raise _err(path, value, f"must be {forms}")


#: Raised whenever a change of the model, the engine or the controllers changes what a config's
#: runs give, or the columns they are written in. It is part of every digest
#: (`SweepConfig.normalized`), so a directory swept before such a change is refused ("a
#: different config") instead of resumed with its old chunks pooled with new ones. 2: the
#: take-off's (α, θ) anchor (session 11); 3: design.sigma2 an axis, a column of the dataset;
#: t_tl_law and err_tl_law_* NaN ("never") for a run that never had the (α, θ) law on, where
#: they read 0; saturation_fraction NaN for a stopped run and blind to the steps in LL (where a
#: landing ramps its rotors to F_min = 0 by design; a take-off's first steps too) (session 37;
#: the runs themselves are unchanged); 4: a run in LL whose torque about P1 would lift P2 stops
#: with MIRROR_CONTACT, where it was held in LL (session 38; no run of the shipped sweeps meets
#: it, a landing with attitude errors at touchdown can: 10 of 200 with init_x ±0.3 m and
#: init_theta ±0.1 rad, all of them violations before, FF→TL→FF→LL).
RESULTS_VERSION = 4

def _effective_vehicle(vehicle: tuple) -> tuple:
    """The [vehicle] overrides with the derived ℓ and F_max they change (`vehicle_fields`),
    so the digest names the vehicle simulated: a config that overrides m, g, ℓ_g or γ alone
    (which left ℓ and F_max at the paper's until they followed) gets a digest of its own,
    while the digest of every other config stays as it was."""
    from .params import PAPER_VEHICLE, vehicle_fields

    given = dict(vehicle)
    v = vehicle_fields(**given)
    derived = {k: v[k] for k in ("ell", "f_max") if k not in given and v[k] != PAPER_VEHICLE[k]}
    return tuple(sorted((given | derived).items()))


#: The largest seed. Sweeps run with JAX's 64-bit mode, where key(seed) takes 64 bits; without
#: it JAX keeps 32 (key(2**32) is key(0)), so a seed is held to 32 bits everywhere.
SEED_MAX = 2**32 - 1


#: The most runs a sweep holds: a run's index is a 32-bit integer in the engine's programs
#: (sweep._sample_runs), and so is the run count a cell's index divides it by (the sampler's
#: `index // runs`), so both stay below 2**31; a larger sweep would repeat runs.
RUNS_MAX = 2**31 - 1
#: The most chunks a sweep holds: each is a part file in the output directory, which the
#: runner lists and checks at every start.
CHUNKS_MAX = 10**6


#: The largest chunk a sweep of fewer runs may ask for (the rows beyond its runs are padding
#: the engine computes and drops; the benchmarks' largest chunk): a larger one is refused
#: rather than allocated.
CHUNK_PAD_MAX = 65536

#: The most steps a run takes: the engine's step index is a 32-bit integer.
STEPS_MAX = 2**31 - 1


def whole_steps(t_final: float, dt: float, names=("sweep.t_final", "sweep.dt")) -> int:
    """The steps of a run, t_final / dt [s / s], if that is a whole number; else a
    ConfigError naming both (`names`), since the engine would round the horizon to whole
    steps and end the runs elsewhere than asked. "Whole" to 8 ulp of the quotient: t_final
    and dt are each within half an ulp of the decimal values written, and the division adds
    half an ulp, so two values that divide give an integer within about 2 ulp (at most 1 ulp
    over the pairs tried: tests/test_sweep.py's and about 19,000 decimal multiples of dt from
    1e-5 to 0.1); a quotient further off, by more than 8 ulp of the run's length, is
    rejected."""
    q = t_final / dt
    if not math.isfinite(q) or q > STEPS_MAX:
        raise ConfigError(f"{names[0]} = {t_final!r}, {names[1]} = {dt!r}: {q:.4g} steps, "
                          f"more than a run may take, {STEPS_MAX} (2**31 - 1: the engine "
                          "counts steps in 32-bit integers)")
    n = round(q)
    if n < 1:
        raise _err(names[0], t_final, f"must be >= {names[1]} = {dt!r}")
    if abs(q - n) > 8 * 2.0**-52 * q:
        raise _err(names[0], t_final, f"must be a whole number of steps of {names[1]} = "
                   f"{dt!r} ({t_final!r} / {dt!r} = {q:.6g}; the runs would end at "
                   f"{n * dt:.6g} s)")
    return n


def hold_fits(hold: int, n_steps: int,
              names=("sweep.hold", "sweep.t_final", "sweep.dt")) -> None:
    """A ConfigError naming `names` unless the controller's sample period, hold (steps), is
    at most the run's n_steps: a longer one would never sample after t = 0."""
    if hold > n_steps:
        raise _err(names[0], hold, f"must be <= the run's steps, {names[1]} / {names[2]} = "
                   f"{n_steps} (the controller would never act)")


def _check_sweep_numbers(cfg: "SweepConfig", swept: bool = False):
    """swept: the config of a directory swept already, whose horizon may predate the
    whole-steps check (its runs ended at round(t_final / dt) steps, as they always did)."""
    if cfg.t_final < cfg.dt:
        raise _err("sweep.t_final", cfg.t_final, f"must be >= sweep.dt = {cfg.dt!r}")
    if not swept:
        whole_steps(cfg.t_final, cfg.dt)
    if cfg.chunk < 1:
        raise _err("sweep.chunk", cfg.chunk, "must be >= 1")
    if cfg.chunk > max(cfg.total_runs, CHUNK_PAD_MAX) and not swept:  # (a directory swept
        # before the bound is still read)
        raise _err("sweep.chunk", cfg.chunk, f"is more than the sweep's {cfg.total_runs} runs "
                   f"and than {CHUNK_PAD_MAX}: a chunk is computed whole, its unused rows "
                   f"padded, and its memory grows with it; use a chunk <= {cfg.total_runs}")
    if cfg.runs < 1:
        raise _err("sweep.runs", cfg.runs, "must be >= 1")
    if cfg.total_runs > RUNS_MAX:
        raise _err("sweep.runs", cfg.runs, f"gives {cfg.total_runs} runs over {cfg.n_cells} "
                   f"grid cell(s); a sweep holds at most {RUNS_MAX} (2**31 - 1: a run's index "
                   "is a 32-bit integer)")
    if -(-cfg.total_runs // cfg.chunk) > CHUNKS_MAX:
        raise _err("sweep.chunk", cfg.chunk, f"splits the {cfg.total_runs} runs into more than "
                   f"{CHUNKS_MAX} chunks (one part file each); use a larger chunk")
    if not 0 <= cfg.seed <= SEED_MAX:
        raise _err("sweep.seed", cfg.seed, f"must be in [0, {SEED_MAX}] (a 32-bit PRNG seed)")
    hold_fits(cfg.hold, round(cfg.t_final / cfg.dt))
    _check_representable(cfg)
    if cfg.tube_t_start >= cfg.t_final:
        raise _err("tube.t_start", cfg.tube_t_start, f"must be < sweep.t_final = "
                   f"{cfg.t_final!r} (the tube would never be checked)")


#: the largest finite and the smallest normal number of each precision (numpy's finfo(...)
#: max and tiny)
_FINITE_MAX = {"float32": 3.4028234663852886e38, "float64": 1.7976931348623157e308}
_NORMAL_MIN = {"float32": 1.1754943508222875e-38, "float64": 2.2250738585072014e-308}


def _check_representable(cfg: "SweepConfig"):
    """Every number the runs compute with must be finite in the sweep's precision: 1e300 is a
    float64 but float32's inf, and a run on it would only say `nonfinite`; and a nonzero one
    must not vanish: 1e-50 is float32's 0 (XLA's CPU flushes subnormals to zero too)."""
    big, tiny = _FINITE_MAX[cfg.precision], _NORMAL_MIN[cfg.precision]
    tube = dict(zip(("x", "z", "theta"), cfg.tube), t_start=cfg.tube_t_start)
    named = [("sweep.t_final", cfg.t_final), ("sweep.dt", cfg.dt),
             ("initial.height", cfg.height), ("design.sigma1", cfg.sigma1),
             *((f"tube.{k}", v) for k, v in tube.items()),
             *((f"{section}.{k}", v) for section in ("vehicle", "nominal", "design", "gains")
               for k, v in getattr(cfg, section))]
    named += [(axis_path(a.name), list(a.values) if a.kind != "dist" else list(a.args))
              for a in cfg.axes]
    for path, value in named:
        values = value if isinstance(value, list) else [value]
        if any(isinstance(v, (int, float)) and abs(v) > big for v in values):
            raise _err(path, value, f"is beyond the range of sweep.precision = "
                       f"{cfg.precision!r} (|x| <= {big:.3g}): it would run as inf")
        if any(isinstance(v, (int, float)) and 0 < abs(v) < tiny for v in values):
            raise _err(path, value, f"is below the normal range of sweep.precision = "
                       f"{cfg.precision!r} (|x| >= {tiny:.3g}, or 0): it would run as 0")


_OVERRIDABLE = ("runs", "chunk", "seed", "precision")

# Design fields that must be > 0 (durations, thresholds, the tilt) or >= 0; the rest are free.
_DESIGN_POSITIVE = {"theta_bar", "t_tilt", "f_sum_tilt", "theta_on", "t_ramp", "t_fade",
                    "sigma2", "t_accel", "t_unload"}
_DESIGN_NONNEG = {"theta_off", "theta_start", "theta_acc", "v_descent"}  # v̄z = 0: hover


def _check_design(design_cls, given: dict) -> None:
    for k, v in given.items():
        if k in _DESIGN_POSITIVE and v <= 0:
            raise _err(f"design.{k}", v, "must be > 0")
        if k in _DESIGN_NONNEG and v < 0:
            raise _err(f"design.{k}", v, "must be >= 0")
    d = dataclasses.replace(design_cls(), **given)
    if hasattr(d, "theta_on"):
        if not d.theta_off < d.theta_on:
            raise ConfigError(f"design.theta_off = {d.theta_off!r}: must be < design.theta_on = "
                              f"{d.theta_on!r} (the hysteresis of the θ-only ↔ (α, θ) switch)")
        if not d.theta_on < d.theta_bar:
            raise ConfigError(f"design.theta_on = {d.theta_on!r}: must be < design.theta_bar = "
                              f"{d.theta_bar!r} (θ* rises to θ̄: the (α, θ) law would never "
                              "take over)")


def _axis_range(a: Axis) -> tuple:
    """(lowest, highest) value an axis can give; a normal one counted to 6 std."""
    if a.kind in ("fixed", "grid"):
        return min(a.values), max(a.values)
    if a.dist == "normal":
        mean, std = a.args
        return mean - 6 * std, mean + 6 * std
    return a.args[-2], a.args[-1]  # uniform, truncnormal: (low, high)


def _check_hover_height(height, axes, vehicle: dict, nominal: dict) -> None:
    """A landing starts in FF with both feet above the highest ground it may meet: the
    lowest start (initial.height plus init_z's lowest value) above β̄, or the β axis's upper
    end if higher, plus the lower foot's depth ℓ sin(γ + |θ0|) at the largest initial tilt."""
    from .params import PAPER_NOMINAL, vehicle_fields

    v = vehicle_fields(**vehicle)
    rng = {a.name: _axis_range(a) for a in axes}
    beta_hi = max((PAPER_NOMINAL | nominal)["beta_bar"], rng["beta"][1])
    tilt = max(abs(t) for t in rng["init_theta"])
    dz = rng["init_z"][0]
    floor = beta_hi + v["ell"] * math.sin(v["gamma"] + tilt)
    if not height + dz > floor:
        start = f"initial.height + init_z = {height:g} + ({dz:g}) m" if dz else "it"
        raise _err("initial.height", height, f"must be above the landed height {floor:.4g} m "
                   f"(ground up to β = {beta_hi:g} m, plus ℓ sin(γ + {tilt:g} rad)); {start} "
                   "is not")


def _set_sweep_keys(text: str, values: dict) -> str:
    """`text` with the [sweep] table's keys in `values` set to them (each old line of those
    keys dropped, the new ones written under the table's header, marked as set on the command
    line); a config without a [sweep] header is returned unchanged (parse_config refuses it)."""
    keys = "|".join(map(re.escape, values))
    lines, out, table = text.splitlines(), [], None
    for line in lines:
        head = re.match(r"\s*\[\s*([A-Za-z0-9_.\"' -]+?)\s*\]\s*(#.*)?$", line)
        if head:
            table = head.group(1)
        if table == "sweep" and not head and re.match(rf"\s*([\"']?)({keys})\1\s*=", line):
            continue
        out.append(line)
        if head and table == "sweep":
            out += [f"{k} = {json.dumps(v)}  # set on the command line (--{k})"
                    for k, v in values.items()]
    return "\n".join(out) + "\n"


def parse_config(text: str, source_name: str = "config", swept: bool = False) -> SweepConfig:
    """Parse and validate a sweep config from TOML text (swept: a swept directory's,
    `_check_sweep_numbers`)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source_name}: not valid TOML: {e}") from None
    _known("config", raw, {"sweep", "tube", "vehicle", "nominal", "design", "gains", "initial",
                           "uncertainty", "claim"})
    if "sweep" not in raw:
        raise ConfigError("sweep: missing section [sweep]")
    sw = _table("sweep", raw["sweep"])
    _known("sweep", sw, {"maneuver", "runs", "chunk", "seed", "precision", "t_final", "dt",
                         "hold", "worst", "sampling", "name"})
    maneuver = _one_of("sweep.maneuver", sw.get("maneuver", "takeoff"), _MANEUVERS)
    precision = _one_of("sweep.precision", sw.get("precision", "float32"),
                        ("float32", "float64"), "must be 'float32' or 'float64'")
    sampling = _one_of("sweep.sampling", sw.get("sampling", "random"),
                       ("random", "sobol", "lhs"), "must be 'random', 'sobol' or 'lhs'")
    runs = _number("sweep.runs", sw.get("runs", 1000), positive=True, integer=True)
    chunk = _number("sweep.chunk", sw.get("chunk", 1024), positive=True, integer=True)
    seed = _number("sweep.seed", sw.get("seed", 0), nonneg=True, integer=True)
    t_final = _number("sweep.t_final", sw.get("t_final", 2.0 if maneuver == "takeoff" else 3.0),
                      positive=True)
    dt = _number("sweep.dt", sw.get("dt", 1e-3), positive=True)
    hold = _number("sweep.hold", sw.get("hold", 1), positive=True, integer=True)
    worst = _number("sweep.worst", sw.get("worst", 3), nonneg=True, integer=True)
    name = sw.get("name", "")
    if not isinstance(name, str):
        raise _err("sweep.name", name, "must be a string")

    tube = _table("tube", raw.get("tube", {}))
    _known("tube", tube, {"x", "z", "theta", "t_start"})
    tol = tuple(float(_number(f"tube.{k}", tube.get(k, d), positive=True))
                for k, d in (("x", 0.15), ("z", 0.05), ("theta", 0.15)))
    t_start = float(_number("tube.t_start", tube.get("t_start", 0.0), nonneg=True))

    from .control import LandingDesign, TakeoffDesign
    from .params import Nominal, Vehicle

    def overrides(section, fields):
        tab = _table(section, raw.get(section, {}))
        _known(section, tab, set(fields))
        return tuple((k, float(_number(f"{section}.{k}", v))) for k, v in sorted(tab.items()))

    vehicle = overrides("vehicle", Vehicle._fields)
    nominal = overrides("nominal", Nominal._fields)
    design_cls = TakeoffDesign if maneuver == "takeoff" else LandingDesign
    design_fields = [f.name for f in dataclasses.fields(design_cls)]
    dtab = dict(_table("design", raw.get("design", {})))
    sigma1 = float(_number("design.sigma1", dtab.pop("sigma1", 0.5), positive=True))
    raw_sigma2 = dtab.pop("sigma2", design_cls().sigma2)
    sigma2 = _axis("sigma2", raw_sigma2, "design")
    for i, v in enumerate(sigma2.values):
        if not v > sigma1:
            if isinstance(raw_sigma2, dict) and "linspace" in raw_sigma2:
                where = f"design.sigma2.linspace = {raw_sigma2['linspace']!r}: its value {v!r}"
            else:
                where = ("design.sigma2" + (f".values[{i}]" if sigma2.kind == "grid" else "")
                         + f" = {v!r}")
            raise ConfigError(f"{where}: must be > design.sigma1 = {sigma1!r} "
                              "(Sec. VI: σ2 > σ1 > 0)")
    design = overrides_from(dtab, "design", [f for f in design_fields if f != "sigma2"])
    _check_design(design_cls, dict(design))
    gains = overrides("gains", _GAINS)
    for k, v in gains:
        if v < 0:
            raise _err(f"gains.{k}", v, "must be >= 0")
    init = _table("initial", raw.get("initial", {}))
    if maneuver == "takeoff" and "height" in init:
        raise _err("initial.height", init["height"], "is the landing's hover height: a take-off "
                   "starts on the ground (its height follows the contact; initial.theta tilts "
                   "it)")
    _known("initial", init, {"theta"} if maneuver == "takeoff" else {"height"})
    height = float(_number("initial.height", init.get("height", 1.5), positive=True))
    theta0 = float(_number("initial.theta", init.get("theta", 0.0), nonneg=True))
    if theta0 >= 1.2:
        raise _err("initial.theta", theta0, "must be < 1.2 rad (below the overturn angle)")
    if theta0 > 0 and "theta_start" not in dict(design):
        design = tuple(sorted(design + (("theta_start", theta0),)))

    unc = _table("uncertainty", raw.get("uncertainty", {}))
    for n in DESIGN_AXES:
        if n in unc:
            raise _err(f"uncertainty.{n}", unc[n], f"is a design choice: give it in [design] "
                       f"(design.{n}: a number or a grid)")
    _known("uncertainty", unc, set(UNCERTAINTY_AXES))
    axes = tuple(_axis(n, unc.get(n, _DEFAULT_AXIS[n])) for n in UNCERTAINTY_AXES) + (sigma2,)
    assert tuple(a.name for a in axes) == AXES
    # Initial errors that the starting mode cannot carry: landed, only the position moves; in
    # TL, z is fixed by the contact.
    if maneuver == "takeoff":
        banned = ("init_z", "init_theta", "init_theta_dot") if theta0 == 0 else ("init_z",)
        for a in axes:
            if a.name in banned and not (a.kind == "fixed" and a.values[0] == 0.0):
                start = ("landed (initial.theta = 0)" if theta0 == 0
                         else "in TL (z follows the contact)")
                raise ConfigError(
                    f"uncertainty.{a.name}: must be 0 for a take-off starting {start}")
    if maneuver == "landing":
        _check_hover_height(height, axes, dict(vehicle), dict(nominal))
    claim = (_parse_claim(_table("claim", raw.get("claim", {})), maneuver) if "claim" in raw
             else ())
    if claim and sampling != "random":
        raise _err("sweep.sampling", sampling, "must be 'random' in a config with a [claim] "
                   "(its bound counts independent runs; quasi-random points are not)")
    for a in axes if claim else ():
        if a.kind == "grid" and len(a.values) > 1:
            raise _err(axis_path(a.name), list(a.values), "is a grid, in a config with a "
                       "[claim]: a claim's bound counts independent draws from one restriction "
                       "set, and a grid's runs are not (`quadhybrid claims` would draw them "
                       "from its first cell alone); give one value or a distribution, or one "
                       "claim config per value")

    cfg = SweepConfig(maneuver=maneuver, runs=runs, chunk=chunk, seed=seed, precision=precision,
                      t_final=float(t_final), dt=float(dt), hold=hold, worst=worst,
                      sampling=sampling, tube=tol, tube_t_start=t_start, vehicle=vehicle,
                      nominal=nominal, design=design, sigma1=sigma1, height=height, axes=axes,
                      source=text, gains=gains, theta0=theta0, claim=claim, name=name)
    _check_sweep_numbers(cfg, swept)
    # The physical parameters themselves (negative mass, γ outside (0, π/2), ...).
    from .params import paper_params, validate_params
    import jax.numpy as jnp

    try:
        p = paper_params(jnp.float32, **dict(vehicle), **dict(nominal))
        validate_params(p)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return cfg


def _parse_claim(tab: dict, maneuver: str) -> tuple:
    from .claims import PROPERTIES

    _known("claim", tab, {"property", "p_max", "confidence", "sequential", "restrict_axis",
                          "restrict_kind", "restrict_center", "restrict_search"})
    prop = _one_of("claim.property", tab.get("property"), PROPERTIES)
    if maneuver not in PROPERTIES[prop].maneuvers:
        raise _err("claim.property", prop, f"is a statement about a "
                   f"{' or a '.join(PROPERTIES[prop].maneuvers)}, and this config's "
                   f"sweep.maneuver = {maneuver!r}")
    p_max = float(_number("claim.p_max", tab.get("p_max", 1e-3), positive=True))
    if p_max >= 1:
        raise _err("claim.p_max", p_max, "must be < 1")
    conf = float(_number("claim.confidence", tab.get("confidence", 0.95), positive=True))
    if conf >= 1:
        raise _err("claim.confidence", conf, "must be < 1")
    seq = tab.get("sequential", False)
    if not isinstance(seq, bool):
        raise _err("claim.sequential", seq, "must be true or false")
    out = [("property", prop), ("p_max", p_max), ("confidence", conf), ("sequential", seq)]
    orphans = sorted(k for k in tab if k.startswith("restrict_") and k != "restrict_axis")
    if orphans and "restrict_axis" not in tab:
        raise ConfigError(f"claim.{orphans[0]}: needs claim.restrict_axis (the axis whose "
                          "restriction it describes)")
    if "restrict_axis" in tab:
        ax = _one_of("claim.restrict_axis", tab["restrict_axis"], UNCERTAINTY_AXES)
        kind = _one_of("claim.restrict_kind", tab.get("restrict_kind", "halfwidth"),
                       ("halfwidth", "value", "upper"), "must be 'halfwidth', 'value' or 'upper'")
        center = float(_number("claim.restrict_center", tab.get("restrict_center", 0.0)))
        srch = tab.get("restrict_search")
        if not isinstance(srch, list) or len(srch) != 2:
            raise _err("claim.restrict_search", srch, "must be [low, high]")
        lo = _number("claim.restrict_search[0]", srch[0])
        hi = _number("claim.restrict_search[1]", srch[1])
        if not lo < hi:
            raise _err("claim.restrict_search", srch, "is an inverted range (high <= low)")
        out += [("restrict_axis", ax), ("restrict_kind", kind), ("restrict_center", center),
                ("restrict_search", (float(lo), float(hi)))]
    return tuple(out)


def overrides_from(table: dict, section: str, fields) -> tuple:
    _known(section, table, set(fields))
    return tuple((k, float(_number(f"{section}.{k}", v))) for k, v in sorted(table.items()))


def _decode(data: bytes, path: str) -> str:
    try:  # a leading byte-order mark (some Windows editors write one) is not TOML: dropped
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ConfigError(f"config file {path!r}: not UTF-8 text ({e})") from None


def load_config(path: str, swept: bool = False) -> SweepConfig:
    """Read and validate a sweep config file; a missing file is a ConfigError naming it.
    swept: the config.toml of a swept directory (`parse_config`)."""
    try:
        with open(path, "rb") as f:
            text = _decode(f.read(), path)
    except FileNotFoundError:
        raise ConfigError(f"config file {path!r} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path!r} is a directory") from None
    try:
        return parse_config(text, path, swept)
    except ConfigError as e:  # name the file (a claims run reads several)
        msg = str(e)
        raise ConfigError(msg if msg.startswith(path) else f"{path}: {msg}") from None

