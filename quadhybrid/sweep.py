"""The Monte-Carlo sweep engine: sampling, per-run metrics, and one compiled chunk function.

Pure numerical core (no files of its own; `program_cache`'s store, off unless the CLI turns it
on, is the one exception, as JAX's compilation cache is JAX's): `make_chunk_fn(cfg)` returns a
jitted function of the global run indices of one chunk (shape (B,)) and, for quasi-random
sampling, their unit-cube points (B, d), returning per-run metric arrays. Each run's PRNG key
is fold_in(key(seed), run index) and everything about a run is computed from it and its index
alone, so results do not depend on the chunk size, the position in the chunk or the number of
devices. No trajectory is kept.
The CLI runs its chunks through `sweep_chunk_fn`: the runs' uncertain values are sampled by a
small program of their own (`make_sampler`) and enter the simulation program as inputs
(`make_chunk_fn(..., given=True)`), with the seed and the controller's gains (`with_seed`), so
that program depends on the static config alone, not on the uncertainty spec, design.sigma2,
the seed or the gains; it runs as a
`jax.export.Exported`, which `program_cache` may keep on disk, so that a later process neither
traces nor compiles it. `run_curves` re-simulates one run of a sweep with its trajectory kept
(the report's worst-run plots, `replay --plot`) the same way.

Runs are laid out cell-major: run i belongs to grid cell i // runs and is the (i % runs)-th
Monte-Carlo sample of that cell.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr, ndtri

from .config import AXES, SweepConfig
from .control import (ALPHA_THETA, FREE_FLIGHT, FFGains, Landing, LandingDesign, Takeoff,
                      TakeoffDesign, TLGains, tracking_errors)
from .integrate import (RunState, SimConfig, Status, Transitions, _run, any_last, max_last,
                        simulate)
from . import program_cache, trig
from .model import FF, LL, TL, contact_height, force_z, foot_heights, to_com
from .params import paper_params
from .signals import NoisySensor

__all__ = ["Metrics", "make_chunk_fn", "sweep_chunk_fn", "make_sampler", "sample_parameters",
           "build_run_inputs", "with_seed", "gain_values", "SEED", "GAINS", "qmc_table",
           "run_curves", "RunCurves",
           "intended_sequences", "analyse_transitions", "METRIC_COLUMNS"]


def _dtype(cfg: SweepConfig):
    return jnp.float64 if cfg.precision == "float64" else jnp.float32


def qmc_table(cfg: SweepConfig) -> np.ndarray | None:
    """Unit-cube points (runs, d) for the distribution axes, shared by every cell (Sobol or LHS
    from scipy.stats.qmc, scrambled with the seed); None for plain random sampling."""
    d = len(cfg.dist_axes)
    if cfg.sampling == "random" or d == 0:
        return None
    from scipy.stats import qmc

    if cfg.sampling == "sobol":
        m = max(0, math.ceil(math.log2(cfg.runs)))
        pts = qmc.Sobol(d, scramble=True, seed=cfg.seed).random_base2(m)[: cfg.runs]
    else:
        pts = qmc.LatinHypercube(d, seed=cfg.seed).random(cfg.runs)
    return np.asarray(pts)


def _transform(axis, u):
    """Inverse CDF of an axis' distribution at u in (0, 1)."""
    if axis.dist == "uniform":
        lo, hi = axis.args
        return lo + (hi - lo) * u
    if axis.dist == "normal":
        mean, std = axis.args
        return mean + std * ndtri(u)
    mean, std, lo, hi = axis.args  # truncnormal
    if lo > mean:  # an upper tail: its mirror image, where ndtr keeps its relative precision
        a, b = ndtr((mean - hi) / std), ndtr((mean - lo) / std)
        return jnp.clip(mean - std * ndtri(b - u * (b - a)), lo, hi)
    a, b = ndtr((lo - mean) / std), ndtr((hi - mean) / std)
    return jnp.clip(mean + std * ndtri(a + u * (b - a)), lo, hi)


def sample_parameters(cfg: SweepConfig, index, u_qmc=None):
    """The uncertain quantities of run `index` (a scalar int): dict axis name -> value."""
    dtype = _dtype(cfg)
    key = jax.random.fold_in(jax.random.key(cfg.seed), index)
    cell = index // cfg.runs
    out = {}
    # Grid axes: row-major multi-index of the cell, in AXES order.
    sizes = [len(a.values) for a in cfg.grid_axes]
    strides = [math.prod(sizes[i + 1:]) for i in range(len(sizes))]
    g = 0
    d = 0
    eps = jnp.finfo(dtype).eps
    for k, axis in enumerate(cfg.axes):
        if axis.kind == "fixed":
            out[axis.name] = jnp.asarray(axis.values[0], dtype)
        elif axis.kind == "grid":
            pos = (cell // strides[g]) % sizes[g]
            out[axis.name] = jnp.asarray(axis.values, dtype)[pos]
            g += 1
        else:
            if u_qmc is None:
                u = jax.random.uniform(jax.random.fold_in(key, 1000 + k), (), dtype)
            else:
                u = u_qmc[d].astype(dtype)
            out[axis.name] = _transform(axis, jnp.clip(u, eps, 1 - eps))
            d += 1
    return out


def build_run_inputs(cfg: SweepConfig, index, u_qmc=None, sampled=None, seed=None, gains=None):
    """(params, controller, sensor, mode0, xi0, dxi0, sim key, sampled dict) of run `index`;
    `sampled` (axis name -> value) replaces the config's sampling when given, `seed` (a
    uint32 scalar, traced or not) the config's seed in the run's key, `gains` (every field of
    TLGains and FFGains -> value, traced or not: `gain_values`) the config's gains."""
    dtype = _dtype(cfg)
    s = sample_parameters(cfg, index, u_qmc) if sampled is None else {
        k: jnp.asarray(v, dtype) for k, v in sampled.items()}
    base = paper_params(dtype, **dict(cfg.vehicle), **dict(cfg.nominal))
    params = base.replace(lam_x=s["lam_x"], lam_z=s["lam_z"], lam_h=s["lam_h"], beta=s["beta"])
    sensor = NoisySensor(uniform=s["noise_uniform"], gaussian=s["noise_gaussian"],
                         bias=s["noise_bias"])
    design = dict(cfg.design, sigma2=s["sigma2"])  # σ2: an axis (config.DESIGN_AXES)
    g = dict(cfg.gains) if gains is None else gains
    tl_gains = TLGains(**{k: v for k, v in g.items() if k in _TL_GAINS})
    ff_gains = FFGains(**{k: v for k, v in g.items() if k not in _TL_GAINS})
    zero = jnp.zeros((), dtype)
    th0 = zero
    if cfg.maneuver == "takeoff":
        ctrl = Takeoff(design=TakeoffDesign(**design), tl_gains=tl_gains, ff_gains=ff_gains)
        th0 = jnp.asarray(cfg.theta0, dtype)
        mode0 = TL if cfg.theta0 > 0 else LL
        z0 = contact_height(th0, params)
    else:
        ctrl = Landing(design=LandingDesign(**design), tl_gains=tl_gains, ff_gains=ff_gains)
        mode0 = FF
        z0 = jnp.asarray(cfg.height, dtype)
    ctrl = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), ctrl)
    xi0 = jnp.stack([zero, zero, z0, zero, th0, zero])
    dxi0 = jnp.stack([s["init_x"], zero, s["init_z"], zero, s["init_theta"], s["init_theta_dot"]])
    seed = cfg.seed if seed is None else seed
    sim_key = jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), index), 0)
    return params, ctrl, sensor, mode0, xi0, dxi0, sim_key, s


#: The key of a program's inputs (`with_seed`) that holds the seed, beside the axis names.
SEED = "seed"


#: The key of a program's inputs (`with_seed`) that holds the controller's gains.
GAINS = "gains"


def gain_values(cfg: SweepConfig) -> dict:
    """Every field of TLGains and FFGains -> its value (Python floats): the defaults (Sec. VII),
    with the config's [gains] over them."""
    defaults = {**dataclasses.asdict(TLGains()), **dataclasses.asdict(FFGains())}
    given = dict(cfg.gains)
    return {k: float(given.get(k, v)) for k, v in defaults.items()}


def with_seed(cfg: SweepConfig, sampled: dict) -> dict:
    """The inputs of a `make_chunk_fn(..., given=True)` program (and of `run_curves`'s): the
    sampled values (axis name -> (B,) or scalar), the config's seed under `SEED`, as uint32
    of their shape, and the controller's gains under `GAINS` (`gain_values`, each of that
    shape, in the sweep's precision). As inputs, not constants of the program, the seed and
    the gains leave a sweep's compiled program the same for every seed and gain
    (`SweepConfig.static_key`): a sweep of the same config under another seed, or with other
    gains, compiles nothing. key(uint32 s) is key(s) for every seed the config allows (32
    bits), so the runs are those of the seed as a constant; and a gain as an input is the
    same number the controller held as a constant (`jnp.asarray(value, dtype)`)."""
    shape = np.shape(next(iter(sampled.values())))
    dtype = _dtype(cfg)
    return {**sampled, SEED: jnp.full(shape, cfg.seed, jnp.uint32),
            GAINS: {k: jnp.full(shape, v, dtype) for k, v in gain_values(cfg).items()}}


def _split_seed(inputs: dict):
    """(sampled values, seed, gains) of a given=True program's inputs (`with_seed`)."""
    for key in (SEED, GAINS):
        if key not in inputs:
            raise ValueError(f"the program's inputs hold no {key!r}: build them with "
                             "sweep.with_seed(cfg, sampled)")
    return ({k: v for k, v in inputs.items() if k not in (SEED, GAINS)}, inputs[SEED],
            inputs[GAINS])


_TL_GAINS = ("kp_alpha", "kd_alpha", "kp_theta", "kd_theta")


class _Acc(NamedTuple):
    err_max: jax.Array     # (3,) max |e| of x, z, θ on tracked components, t >= t_start
    err_final: jax.Array   # (3,)
    t_violate: jax.Array   # first time max_i |e_i|/tol_i > 1 (inf if never)
    sat_steps: jax.Array   # steps off LL with a rotor at F_min or F_max (landed: 0 by design)
    min_fz_ground: jax.Array   # min over ground steps (LL/TL) of −F_Z [N]: margin to lift-off
    min_clearance: jax.Array   # min over FF steps of the lowest foot's height [m]
    tl_in_ff: jax.Array        # steps in FF (true mode) with a TL law selected (Sec. VI)
    theta_max: jax.Array       # max θ over the run [rad] (the TL domain ends at π/2 − γ)
    err_tl_law: jax.Array      # (3,) max |e| while the TL (α, θ) law is active (Prop. 1)


@dataclasses.dataclass(frozen=True)
class Metrics:
    """The per-run monitor the engine updates every step (batched).

    Static configuration only, hashed by value (it is a static argument of the engine's
    jitted `integrate._observe`): tol, the tube's (x, z, θ) half-widths [m, m, rad], and
    t_start [s], the time the tube is checked from. The controller and the states it reads
    are the methods' (traced) arguments."""

    tol: tuple
    t_start: float

    def init(self, runs, params):
        B = runs.xi.shape[0]
        dt = runs.xi.dtype
        inf = jnp.full((B,), jnp.inf, dt)
        return _Acc(err_max=jnp.zeros((B, 3), dt), err_final=jnp.zeros((B, 3), dt),
                    t_violate=inf, sat_steps=jnp.zeros((B,), jnp.int32), min_fz_ground=inf,
                    min_clearance=inf, tl_in_ff=jnp.zeros((B,), jnp.int32), theta_max=-inf,
                    err_tl_law=jnp.zeros((B, 3), dt))

    def observe(self, law, t, ctrl, run: RunState, params):
        """What step k's accumulators read of one run at the step start t (`run` is the state
        there, after this instant's jumps), with the reference of law `law` (a static int, or
        None: the run's own): tube errors (x, z, θ) (3,), F_Z [N], the lower foot's height [m],
        saturation (bool) and θ [rad].

        The engine evaluates it in the flow's law branch (integrate.by_law), where the
        reference at t is the one the first Runge-Kutta stage computes anyway."""
        x_com = to_com(run.mode, run.xi, params)
        ref, _, tracked = (ctrl.reference(t, run.cstate, x_com, params) if law is None else
                           ctrl.reference(t, run.cstate, x_com, params, law=law))
        e = jnp.where(tracked, x_com - ref, 0.0)[0:5:2]  # (x, z, θ): a slice, not a gather
        fz = force_z(x_com[4], run.u, params)
        (h1, _), (h2, _) = foot_heights(x_com, params)
        v = params.vehicle
        sat = any_last((run.u <= v.f_min) | (run.u >= v.f_max))
        return e, fz, jnp.minimum(h1, h2), sat, x_com[4]

    def update(self, acc: _Acc, k, t, before, after, params, observed):
        """The accumulators after step k; `observed`: `observe` of every run of the batch
        (batched), which the engine takes in the flow's law branch."""
        dtype = after.xi.dtype
        t_new = t  # the step's start: `before` is the state there, after this instant's jumps
        tol = jnp.asarray(self.tol, dtype)
        e, fz, low, sat, th = observed
        live = before.status == Status.FINISHED
        check = live & (t_new >= self.t_start)
        ae = jnp.abs(e)
        err_max = jnp.where(check[:, None], jnp.maximum(acc.err_max, ae), acc.err_max)
        out = max_last(ae / tol) > 1
        t_violate = jnp.where(check & out & ~jnp.isfinite(acc.t_violate), t_new, acc.t_violate)
        ground = (before.mode != FF) & live
        air = (before.mode == FF) & live
        return _Acc(
            err_max=err_max,
            err_final=jnp.where(live[:, None], ae, acc.err_final),
            t_violate=t_violate,
            sat_steps=acc.sat_steps + (sat & live & (before.mode != LL)).astype(jnp.int32),
            min_fz_ground=jnp.where(ground, jnp.minimum(acc.min_fz_ground, -fz),
                                    acc.min_fz_ground),
            min_clearance=jnp.where(air, jnp.minimum(acc.min_clearance, low), acc.min_clearance),
            tl_in_ff=acc.tl_in_ff + (air & (before.cstate.phase != FREE_FLIGHT)).astype(jnp.int32),
            theta_max=jnp.where(live, jnp.maximum(acc.theta_max, th), acc.theta_max),
            err_tl_law=jnp.where((live & (before.cstate.phase == ALPHA_THETA))[:, None],
                                 jnp.maximum(acc.err_tl_law, ae), acc.err_tl_law),
        )


METRIC_COLUMNS = (
    "run", "cell", "sample", *AXES, "status", "t_stop",
    "err_x", "err_z", "err_theta", "t_violate", "violation",
    "final_err_x", "final_err_z", "final_err_theta",
    "n_transitions", "mode_sequence", "spurious", "t_first_spurious", "spurious_kinds",
    "t_takeoff", "t_touchdown", "t_landed", "controller_switches", "supervisor_chatter",
    "saturation_fraction", "min_fz_margin_ground", "min_clearance_air", "tl_law_in_ff_steps",
    "max_theta", "err_tl_law_x", "err_tl_law_z", "err_tl_law_theta", "t_tl_law", "t_latch",
)


def _t_tl_law(cs):
    """Time the TL (α, θ) law was (last) switched on (take-off; inf if never or for a
    landing). The take-off starts in the θ-only law and latches FF at most once, so the law
    was switched on if the run switched more often than its latch alone."""
    if hasattr(cs, "alpha_anchor"):
        latched = jnp.isfinite(cs.t_latch).astype(cs.switches.dtype)
        return jnp.where(cs.switches > latched, cs.alpha_anchor[..., 0], jnp.inf)
    return jnp.full(cs.t_latch.shape, jnp.inf, cs.t_latch.dtype)


_PROGRAMS: dict = {}


def make_sampler(cfg: SweepConfig):
    """The sweep's sampling of a chunk, jitted: (indices (B,) int32, u_qmc (B, d)) -> dict
    axis name -> (B,) values (`sample_parameters` per run; u_qmc the runs' rows of
    `qmc_table`, d = 0 for plain random sampling), every value in the sweep's precision, so
    the simulation program's signature does not depend on the distributions. Small: it alone
    is compiled per uncertainty spec (design.sigma2's included)."""
    dtype = _dtype(cfg)

    def one(i, u):  # in the sweep's dtype (a truncnormal's CDF bounds are float64 constants)
        s = sample_parameters(cfg, i, u if u.shape[-1] else None)  # d = 0: plain random
        return {k: v.astype(dtype) for k, v in s.items()}

    return jax.jit(jax.vmap(one))


def sweep_chunk_fn(cfg: SweepConfig, n_devices: int = 1):
    """(run, SimConfig): run(indices (n,) ints, 1 <= n <= width) -> the per-run output
    dict (host arrays, their first n rows those of the sweep's runs `indices`: the chunk is
    padded with copies of the last run to one fixed width, cfg.chunk rounded up to a multiple
    of n_devices, so every chunk runs the same compiled program). Their uncertain values are sampled
    by `make_sampler`, then enter the simulation program as inputs (`make_chunk_fn`,
    given=True) with the seed and the gains (`with_seed`), so that program is compiled once
    per static config (`static_key`): sweeps that differ only in their uncertainty axes,
    design.sigma2, gains, run counts, sampling or seed share it, in this
    process and through a persistent compilation cache. The CLI's sweep, resume and replay go
    through here."""
    sim = make_chunk_fn(cfg, n_devices, given=True)[1]
    sampler = make_sampler(cfg)
    table = qmc_table(cfg)
    width = -(-cfg.chunk // n_devices) * n_devices  # every device gets an equal share
    static = cfg.static_key()
    call = []  # the chunk program, found on the first chunk: every chunk of the sweep runs it

    def run(indices):
        idx = np.asarray(indices, np.int64)
        if not 1 <= len(idx) <= width:
            raise ValueError(f"a chunk holds 1..{width} runs, not {len(idx)}")
        idx = np.concatenate([idx, np.full(width - len(idx), idx[-1])])
        i, s = _sample_runs(cfg, sampler, table, idx)
        if not call:
            key = (static, n_devices, program_cache.trace_settings())
            if key not in _CALLS:  # the program of this key's settings (make_chunk_fn's memo)
                prog = make_chunk_fn(cfg, n_devices, given=True)[0]
                _CALLS[key] = _exported_call(prog, (i, s), n_devices, static)
            call.append(_CALLS[key])
        return jax.device_get(call[0](i, s))

    return run, sim


def _sample_runs(cfg: SweepConfig, sampler, table, idx):
    """(indices (n,) int32, inputs): runs `idx` (host ints) sampled as the sweep samples them,
    by `sampler` (make_sampler) from their rows of `table` (qmc_table), the inputs a dict of
    (n,) values by axis name, the seed, (n,) uint32 under `SEED`, and the gains under
    `GAINS` (`with_seed`)."""
    u = np.zeros((len(idx), 0)) if table is None else table[np.asarray(idx) % cfg.runs]
    i = jnp.asarray(idx, jnp.int32)
    return i, with_seed(cfg, sampler(i, jnp.asarray(u, _dtype(cfg))))


class RunCurves(NamedTuple):
    """Run k of a sweep re-simulated with its trajectory kept (host arrays, n_steps + 1 rows,
    t = j dt): what the replay's and the report's figures draw (`plots` reads t, x_com, u,
    transitions and the controller's phase, as of a `Trajectory`).

    t (n+1,) [s]; mode (n+1,) int; phase (n+1,) int, the controller's; x_com (n+1, 6) centre
    of mass (x, ẋ, z, ż, θ, θ̇); u (n+1, 2) rotor forces [N]; transitions (`Transitions`);
    status () (`integrate.Status`) and t_stop () [s]; err, x_ref (n+1, 6) and u_ref (n+1, 2):
    `control.tracking_errors` of the run.
    """

    t: np.ndarray
    mode: np.ndarray
    phase: np.ndarray
    x_com: np.ndarray
    u: np.ndarray
    transitions: Transitions
    status: np.ndarray
    t_stop: np.ndarray
    err: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray

    def tube_errors(self, t_start: float = 0.0) -> np.ndarray:
        """The largest |error| of x, z and θ (3,) over the samples t_start <= t < t_stop: what
        the sweep's err_x, err_z, err_theta hold for the run (`Metrics`)."""
        m = (self.t >= t_start) & (self.t < self.t_stop)
        return np.max(np.abs(self.err[m][:, [0, 2, 4]]), axis=0, initial=0.0)


def run_curves(cfg: SweepConfig, k: int) -> RunCurves:
    """Sweep run k's curves (`RunCurves`): its uncertain values sampled as the sweep samples
    them (`make_sampler`), then one run simulated with its trajectory kept. Like the chunk
    program, the simulation program takes the sampled values, the seed and the gains as
    inputs and
    depends on the static config alone; it runs through the same exported path
    (`_exported_call`), so a process that finds it in `program_cache`'s store does not trace
    it (the report's
    worst-run figures and `replay --plot` both come here). A single run's program, not the
    chunk's: its curves may differ from the sweep's batched metrics in the last bits."""
    digest = cfg.digest()
    if digest not in _SAMPLERS:  # a sweep's several worst runs: one sampling program
        _SAMPLERS[digest] = (make_sampler(cfg), qmc_table(cfg))
    i, s = _sample_runs(cfg, *_SAMPLERS[digest], [k])
    i, s = i[0], jax.tree_util.tree_map(lambda v: v[0], s)  # the run's scalars
    static = cfg.static_key()
    key = (static, "curves", program_cache.trace_settings())
    if key not in _CALLS:
        _CALLS[key] = _exported_call(_make_curves_fn(cfg), (i, s), 1, static, "curves")
    c = jax.device_get(_CALLS[key](i, s))
    return RunCurves(t=c["t"], mode=c["mode"], phase=c["phase"], x_com=c["x_com"], u=c["u"],
                     transitions=Transitions(t=c["tr_t"], q_from=c["tr_from"],
                                             q_to=c["tr_to"], count=c["tr_count"]),
                     status=c["status"], t_stop=c["t_stop"], err=c["err"], x_ref=c["x_ref"],
                     u_ref=c["u_ref"])


def _make_curves_fn(cfg: SweepConfig):
    lib = trig.using_library()  # as in _make_chunk_fn

    def curves(index, inputs):
        sampled, seed, gains = _split_seed(inputs)
        with trig.library(lib):
            params, ctrl, sensor, mode0, xi0, dxi0, key, _ = build_run_inputs(
                cfg, index, sampled=sampled, seed=seed, gains=gains)
            traj = simulate(params, mode0, xi0, ctrl, cfg.t_final, cfg.dt, sensor=sensor,
                            key=key, dxi0=dxi0, hold=cfg.hold, zoh=cfg.hold > 1)
            err, x_ref, u_ref = tracking_errors(ctrl, traj, params)
        tr = traj.transitions
        return dict(t=traj.t, mode=traj.mode, phase=traj.cstate.phase, x_com=traj.x_com,
                    u=traj.u, tr_t=tr.t, tr_from=tr.q_from, tr_to=tr.q_to, tr_count=tr.count,
                    status=traj.status, t_stop=traj.t_stop, err=err, x_ref=x_ref, u_ref=u_ref)

    return jax.jit(curves)


#: (static key, devices or "curves", trace settings) -> an exported program's jitted call
_CALLS: dict = {}
#: config digest -> (make_sampler's program, qmc_table) for run_curves
_SAMPLERS: dict = {}


def _exported_call(prog, args, n_devices: int, static_key: str, name: str | None = None):
    """`prog` run through `jax.export`: exported (or read back from `program_cache`'s store,
    untraced), then called under `jit`, lowered and compiled here (a stored program that
    fails to, a damaged module say, is replaced by a fresh trace; the first call reuses the
    compile). Every sweep takes this one path, store or not, so its compiled program is the
    same whether a process traced it or read it back (test_sweep.test_a_second_run_reads_...).
    XLA compiles the exported module as `prog`'s own: the take-off and landing sweeps of
    test_sweep gave the same Parquet bytes through `prog` itself, on one and two devices,
    when this path came in (parts now also record their device count in their metadata, so
    across device counts it is their columns that are the same)."""
    name = name or f"chunk{n_devices}"
    exp, stored = program_cache.exported(prog, args, name, static_key)
    call = _call_exported(exp, n_devices)
    if stored:
        try:
            call.lower(*args).compile()  # kept by jit for the first call
        except Exception as err:  # noqa: BLE001 -- the store's file, not this sweep, is bad
            warnings.warn(f"the stored program {name} does not lower or compile here "
                          f"({type(err).__name__}: {err}); tracing it again",
                          program_cache.ProgramCacheWarning, stacklevel=2)
            exp, _ = program_cache.exported(prog, args, name, static_key, fresh=True)
            call = _call_exported(exp, n_devices)
    return call


def _call_exported(exp, n_devices: int):
    def local(*a):  # named as `prog`'s body, so the compile cache's entries keep its name
        return exp.call(*a)

    if n_devices == 1:
        return jax.jit(local)
    from jax.sharding import NamedSharding, PartitionSpec as P

    runs = NamedSharding(_runs_mesh(n_devices), P("runs"))
    return jax.jit(local, in_shardings=runs, out_shardings=runs)


def _runs_mesh(n_devices: int):
    """The 1-D mesh ("runs") of the first `n_devices` local devices."""
    from jax.sharding import Mesh

    return Mesh(np.asarray(jax.local_devices()[:n_devices]), ("runs",))


def make_chunk_fn(cfg: SweepConfig, n_devices: int = 1, given: bool = False, unroll: int = 1):
    """The compiled chunk function: (indices (B,), u_qmc (B, d)) -> dict of per-run arrays;
    u_qmc holds the quasi-random points of the runs (d = 0 for plain random sampling).

    given=True: the function takes (indices (B,), inputs) instead, `inputs` a dict axis name
    -> (B,) values (every name of AXES), the seed, (B,) uint32, and the controller's gains
    (`with_seed`), so the uncertainty, the seed and the gains enter as traced values: configs
    that differ only in their axes, seed or gains share one compiled program
    (`SweepConfig.static_key`; the claims' bisections and property tests rely on it). Run
    i's key is still fold_in(key(seed), i) (its noise key
    fold_in(run key, 0), `build_run_inputs`), so a run given its sampled values equals the
    sweep's run i.

    With n_devices > 1 the chunk is split over a 1-D mesh of the local devices with
    `shard_map`, each device running its share with its own (local) event conditions.
    """
    if given:
        key = (cfg.static_key(), n_devices, unroll, program_cache.trace_settings())
        if key not in _PROGRAMS:
            _PROGRAMS[key] = _make_chunk_fn(cfg, n_devices, True, unroll)
        return _PROGRAMS[key]
    return _make_chunk_fn(cfg, n_devices, False, unroll)


def _make_chunk_fn(cfg: SweepConfig, n_devices: int, given: bool, unroll: int = 1):
    sim_cfg = SimConfig(dt=cfg.dt, n_steps=int(round(cfg.t_final / cfg.dt)), hold=cfg.hold,
                        zoh=cfg.hold > 1, save=False, unroll=unroll)

    use_qmc = not given and qmc_table(cfg) is not None
    lib = trig.using_library()  # traced with the functions chosen now, whenever it is traced

    def local(indices, u_qmc):
        with trig.library(lib):
            return _local(indices, u_qmc)

    def _local(indices, u_qmc):
        B = indices.shape[0]
        if given:  # u_qmc is the dict of sampled values, the seed and the gains (`with_seed`)
            vals, seeds, gains = _split_seed(u_qmc)
            inputs = jax.vmap(lambda i, s, sd, g: build_run_inputs(
                cfg, i, sampled=s, seed=sd, gains=g))(indices, vals, seeds, gains)
        elif not use_qmc:  # u_qmc is a (B, 0) placeholder
            inputs = jax.vmap(lambda i: build_run_inputs(cfg, i))(indices)
        else:
            inputs = jax.vmap(lambda i, u: build_run_inputs(cfg, i, u))(indices, u_qmc)
        params, ctrl, sensor, mode0, xi0, dxi0, keys, sampled = inputs
        mode0 = jnp.broadcast_to(jnp.asarray(mode0, jnp.int32), (B,))
        monitor = Metrics(tuple(cfg.tube), float(cfg.tube_t_start))
        runs, acc, _ = _run(sim_cfg, params, mode0, xi0, ctrl, sensor, keys, monitor, dxi0)
        tr = runs.transitions
        return dict(
            sampled=sampled, status=runs.status, t_stop=runs.t_stop,
            err_max=acc.err_max, err_final=acc.err_final, t_violate=acc.t_violate,
            sat_steps=acc.sat_steps, min_fz_ground=acc.min_fz_ground,
            min_clearance=acc.min_clearance, tl_in_ff=acc.tl_in_ff, theta_max=acc.theta_max,
            err_tl_law=acc.err_tl_law, t_latch=runs.cstate.t_latch,
            t_tl_law=_t_tl_law(runs.cstate),
            tr_t=tr.t, tr_from=tr.q_from, tr_to=tr.q_to,
            tr_count=tr.count, switches=runs.cstate.switches, chatter=runs.cstate.chatter,
        )

    if n_devices == 1:
        return jax.jit(local), sim_cfg
    # Several devices: a 1-D mesh; each device runs its share with its own (local) event
    # conditions. XLA fuses this program differently from the one-device program, so its
    # results equal one device's bit for bit only without FMA contraction (quadhybrid.devices;
    # README, "Determinism").
    from jax.sharding import PartitionSpec as P

    fn = jax.shard_map(local, mesh=_runs_mesh(n_devices), in_specs=(P("runs"), P("runs")),
                       out_specs=P("runs"), check_vma=False)
    return jax.jit(fn), sim_cfg


def intended_sequences(maneuver: str):
    """The transition sequences a maneuver is meant to make (any other transition is spurious)."""
    if maneuver == "takeoff":
        return (((LL, TL), (TL, FF)),)
    return (((FF, TL), (TL, LL)), ((FF, LL),))


def analyse_transitions(maneuver, t, q_from, q_to, count):
    """Host-side analysis of one run's transition buffer.

    Returns (mode sequence string, spurious count, time of the first spurious transition,
    spurious kinds "A>B;..."), matching greedily against each intended sequence and keeping
    the best. Transitions beyond the buffer are counted as spurious.
    """
    from .model import MODE_NAMES

    n = min(int(count), len(t))
    pairs = [(int(q_from[i]), int(q_to[i])) for i in range(n)]
    best = None
    for seq in intended_sequences(maneuver):
        pos, spur, t_first, kinds = 0, 0, math.inf, []
        for i, pr in enumerate(pairs):
            if pos < len(seq) and pr == seq[pos]:
                pos += 1
            else:
                spur += 1
                t_first = min(t_first, float(t[i]))
                kinds.append(f"{MODE_NAMES[pr[0]]}>{MODE_NAMES[pr[1]]}")
        missing = len(seq) - pos
        score = (spur, missing)
        if best is None or score < best[0]:
            best = (score, spur, t_first, kinds)
    _, spur, t_first, kinds = best
    spur += int(count) - n
    modes = [MODE_NAMES[pairs[0][0]]] + [MODE_NAMES[b] for _, b in pairs] if pairs else []
    seq = ">".join(modes) if modes else ""
    if int(count) > n:
        seq += ">..."
    return seq, spur, t_first, ";".join(kinds)


def first_time(t, q_from, q_to, count, pred):
    """Time of the first kept transition (a, b) with pred(a, b), else inf."""
    n = min(int(count), len(t))
    for i in range(n):
        if pred(int(q_from[i]), int(q_to[i])):
            return float(t[i])
    return math.inf

