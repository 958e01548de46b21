"""The `quadhybrid` command line (the only place that reads argv and prints)."""

from __future__ import annotations

import argparse
import math
import os
import sys

__all__ = ["main"]


class UsageError(Exception):
    """Bad input from the user: printed as `error: ...`, exit code 2."""


def _setup_jax(precision: str):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    return jnp.float64 if precision == "float64" else jnp.float32


def _compile_cache() -> None:
    """Turn on JAX's persistent compilation cache, so that a sweep program compiled once (tens of
    seconds on a small CPU) is read back from disk by the next run of the same program: the
    static config (`SweepConfig.static_key`: all but the uncertainty axes, design.sigma2, seed,
    gains, run count, sampling, worst and claim) and devices, whatever the uncertainty spec,
    seed and gains (the sampled values, the seed and the gains enter as inputs:
    sweep.sweep_chunk_fn). The cache is keyed by the program, the XLA flags and the JAX version,
    so a hit runs the very same compiled code (the same bits). Where: QUADHYBRID_CACHE_DIR, else
    $XDG_CACHE_HOME/quadhybrid/xla (or ~/.cache/quadhybrid/xla); QUADHYBRID_CACHE_DIR=off turns
    it off. A JAX_COMPILATION_CACHE_DIR already set is left as it is. The cache directory must
    be writable by this user only: JAX loads what it finds there as code.

    Its `programs/` subdirectory keeps the sweep programs themselves, traced and lowered
    (`program_cache`): the chunk's and the single-run program of the report's worst-run
    plots and `replay --plot` (sweep.run_curves). A hit there skips tracing as well, about
    half of a cached sweep's start-up. With JAX_COMPILATION_CACHE_DIR set, no program is
    kept (each run traces)."""
    import os

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    where = os.environ.get("QUADHYBRID_CACHE_DIR")
    source = "QUADHYBRID_CACHE_DIR=" if where is not None else "the default cache directory "
    if where is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"),
                                                                ".cache")
        where = os.path.join(base, "quadhybrid", "xla")
    if where.strip().lower() in ("", "off", "0", "false", "none"):
        return
    where = os.path.abspath(os.path.expanduser(where))
    try:
        os.makedirs(where, mode=0o700, exist_ok=True)
    except OSError as err:
        raise UsageError(f"{source}{where}: cannot create the compilation cache there "
                         f"({err.strerror}); set QUADHYBRID_CACHE_DIR to another directory, "
                         "or to off") from None
    import jax

    jax.config.update("jax_compilation_cache_dir", where)
    from . import program_cache

    program_cache.set_directory(os.path.join(where, "programs"))
    # only programs that took a while to compile (the sweep's, the event path's), not every
    # small helper
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _positive(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}")
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be finite and > 0, got {text!r}")
        return value
    return parse


def _finite(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}")
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        return value
    return parse


def format_transitions(traj) -> list[str]:
    """Human-readable lines for a single run's transitions and status."""
    import numpy as np

    from .integrate import STATUS_NAMES
    from .model import MODE_NAMES

    tr = traj.transitions
    n = int(tr.count)
    kept = min(n, tr.t.shape[0])
    lines = []
    for i in range(kept):
        lines.append(f"  t = {float(tr.t[i]):.6f} s  {MODE_NAMES[int(tr.q_from[i])]} -> "
                     f"{MODE_NAMES[int(tr.q_to[i])]}")
    if n > kept:
        lines.append(f"  ... and {n - kept} more transitions")
    if n == 0:
        lines.append("  (no transition)")
    status = STATUS_NAMES[int(traj.status)]
    lines.append(f"status: {status} at t = {float(traj.t_stop):.6f} s")
    lines.append("final centre of mass (x, xdot, z, zdot, theta, thetadot): "
                 + np.array2string(np.asarray(traj.x_com[-1]), precision=5))
    return lines


def _cmd_drop(args) -> int:
    dtype = _setup_jax(args.precision)
    import jax.numpy as jnp
    import numpy as np

    import quadhybrid as qh
    from . import io

    _check_horizon(args)
    if args.out is not None:
        io.check_output_dir(args.out, force=args.force)
    _check_plot(args.plot, args.force)
    params = qh.validate_params(qh.paper_params(dtype))
    v = params.vehicle
    thrust = args.thrust * float(v.m * v.g)
    if not float(v.f_min) <= thrust / 2 <= float(v.f_max):
        raise UsageError(f"--thrust {args.thrust!r}: each rotor's force, {thrust / 2:.4g} N, must "
                         f"be in [F_min, F_max] = [{float(v.f_min):g}, {float(v.f_max):g}] N "
                         "(the engine clips it there)")
    xi0 = jnp.asarray([0.0, args.vx, args.height, 0.0, args.theta, 0.0], dtype)
    # the lower foot touches first: P2 at θ >= 0, its mirror P1 at θ < 0
    floor = float(qh.model.contact_height(abs(args.theta), params))
    if args.height <= floor:
        raise UsageError(f"--height {args.height!r} must be above the touchdown height "
                         f"{floor:.4f} m for theta {args.theta!r}")
    traj = qh.simulate(params, qh.FF, xi0, qh.constant_input(thrust / 2, thrust / 2, dtype),
                       args.t_final, args.dt)
    print(f"open-loop drop from z = {args.height} m, total thrust {thrust:.3f} N "
          f"({args.thrust:g} m g), dt = {args.dt} s, {args.precision}")
    print("mode transitions:")
    print("\n".join(format_transitions(traj)))
    # Open loop: no state reference (NaN), the input's reference is the applied constant.
    n = np.asarray(traj.t).shape[0]
    _write_run(args, traj, np.full((n, 6), np.nan), np.full((n, 2), thrust / 2), "drop")
    return 0


def _check_horizon(args, hold=None) -> None:
    """--t-final a whole number of --dt steps, and --hold (steps) no more than the run has,
    as a sweep config's sweep.t_final and sweep.hold are checked."""
    from .config import hold_fits, whole_steps

    n = whole_steps(args.t_final, args.dt, ("--t-final", "--dt"))
    if hold is not None:
        hold_fits(hold, n, ("--hold", "--t-final", "--dt"))


def _write_run(args, traj, x_ref, u_ref, title) -> None:
    """A single run's --out DIR (trajectory.csv, run.json) and --plot FILE (Fig. 2), both
    checked before the run (`io.check_output_dir`, `_check_plot`)."""
    from . import io

    if args.out is not None:
        io.save_trajectory(args.out, traj, x_ref, u_ref, vars(args))
        print(f"trajectory written to {args.out}/trajectory.csv (see README, 'Trajectory files')")
    if args.plot is not None:
        _plot(args.plot, traj, x_ref, u_ref, title)


def _plot(path, traj, x_ref, u_ref, title) -> None:
    """Fig. 2 of a run to the --plot FILE `path`."""
    from .plots import plot_fig2

    try:
        plot_fig2(traj, x_ref, u_ref, path, title=title)
    except OSError as err:  # checked before the run (`_check_plot`), but the disk decides
        raise UsageError(f"--plot {path!r}: cannot write it ({err.strerror or err})") from None
    print(f"figure written to {path}")


def _finite_nonneg(name):
    parse_f = _finite(name)

    def parse(text):
        value = parse_f(text)
        if value < 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {text!r}")
        return value
    return parse


def _noise_note(uniform, gaussian, bias, sigma2):
    """A line saying that the applied F_Z noise [N] is outside Sec. VI's hypothesis |n| <=
    σ1 < σ2 (so its guarantee against a spurious or chattering switch does not apply), or
    None when the noise is bounded below σ2. The run is still made: that is the experiment."""
    bound = uniform + abs(bias)
    if gaussian > 0:
        why = f"Gaussian noise (std {gaussian:g} N) is unbounded"
    elif bound >= sigma2:
        why = f"|n| reaches {bound:g} N (uniform {uniform:g} + |bias| {abs(bias):g})"
    else:
        return None
    return (f"note: {why}, not below sigma2 = {sigma2:g} N: Sec. VI's guarantee (|n| <= "
            "sigma1 < sigma2) does not cover this run")


def _cmd_maneuver(args) -> int:
    dtype = _setup_jax(args.precision)
    import jax
    import jax.numpy as jnp
    import numpy as np

    import quadhybrid as qh
    from . import control as C
    from . import io
    from .signals import NoisySensor

    _check_horizon(args, args.hold)
    if args.out is not None:
        io.check_output_dir(args.out, force=args.force)
    _check_plot(args.plot, args.force)
    params = qh.paper_params(dtype)
    overrides = {k: getattr(args, k) for k in ("lam_x", "lam_z", "lam_h", "beta")
                 if getattr(args, k) is not None}
    params = qh.validate_params(params.replace(**overrides))
    sensor = NoisySensor(uniform=args.noise_uniform, gaussian=args.noise_gaussian,
                         bias=args.noise_bias)
    if args.maneuver == "takeoff":
        ctrl = C.Takeoff(design=C.TakeoffDesign(sigma2=args.sigma2))
        mode0, z0 = qh.LL, float(qh.model.contact_height(0.0, params))
    else:
        ctrl = C.Landing(design=C.LandingDesign(sigma2=args.sigma2))
        mode0, z0 = qh.FF, args.height
        floor = float(qh.model.contact_height(0.0, params))
        if z0 <= floor:
            raise UsageError(f"--height {z0!r} must be above the landed height {floor:.4f} m")
    xi0 = jnp.asarray([0.0, 0.0, z0, 0.0, 0.0, 0.0], dtype)
    traj = qh.simulate(params, mode0, xi0, ctrl, args.t_final, args.dt, sensor=sensor,
                       key=jax.random.key(args.seed), hold=args.hold, zoh=args.hold > 1)
    err, x_ref, u_ref = C.tracking_errors(ctrl, traj, params)
    print(f"{args.maneuver}: paper parameters, true lam_x={float(params.env.lam_x):g} "
          f"lam_z={float(params.env.lam_z):g} lam_h={float(params.env.lam_h):g} "
          f"beta={float(params.env.beta):g}; noise uniform={args.noise_uniform:g} "
          f"gaussian={args.noise_gaussian:g} bias={args.noise_bias:g} N; seed {args.seed}; "
          f"dt={args.dt} s; {args.precision}")
    note = _noise_note(args.noise_uniform, args.noise_gaussian, args.noise_bias, args.sigma2)
    if note:
        print(note)
    print("mode transitions:")
    print("\n".join(format_transitions(traj)))
    print("controller switches:")
    for t, a, b in io.phase_switches(traj):
        print(f"  t = {t:.3f} s  {C.PHASE_NAMES[a]} -> {C.PHASE_NAMES[b]}")
    status = int(traj.status)
    if status == qh.Status.NONFINITE:  # the errors before its last finite state mean nothing
        print("peak tracking errors: none (the run diverged: status nonfinite, above)")
    else:  # a run stopped early (overturned, ...): its errors before the stop, t < t_stop,
        # as the sweep's metrics take them (sweep.RunCurves.tube_errors)
        t = np.asarray(traj.t)
        upto = (t < float(traj.t_stop)) | (status == qh.Status.FINISHED)
        peak = np.abs(np.asarray(err)[upto]).max(axis=0)
        when = ("" if status == qh.Status.FINISHED
                else f" (up to the stop at {float(traj.t_stop):.3f} s)")
        print(f"peak tracking errors{when}: x {peak[0]:.4f} m, z {peak[2]:.4f} m, "
              f"theta {peak[4]:.4f} rad")
    _write_run(args, traj, x_ref, u_ref, args.maneuver)
    return 0


def _check_plot(path, force):
    """A --plot FILE that can be written, checked before anything runs: a format matplotlib
    writes, and no existing file replaced without --force."""
    if path is None:
        return
    import os

    from .plots import figure_format

    try:
        figure_format(path)
    except ValueError as e:
        raise UsageError(f"--plot {e}") from None
    if os.path.isdir(path):
        raise UsageError(f"--plot {path!r} is a directory")
    if os.path.exists(path) and not force:
        raise UsageError(f"--plot {path!r} exists: pass --force to overwrite it")
    from .io import check_writable

    try:
        check_writable(os.path.dirname(os.path.abspath(path)), f"--plot {path!r}")
    except ValueError as e:
        raise UsageError(str(e)) from None


def _seed(text):
    from .config import SEED_MAX

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be an integer, got {text!r}")
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"--seed must be in [0, {SEED_MAX}] (a 32-bit PRNG "
                                         f"seed), got {text!r}")
    return value


def _positive_int(name):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}")
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {text!r}")
        return value
    return parse


def _overrides(args) -> dict:
    """The [sweep] keys the command line sets (`--runs`, `--chunk`, `--seed`, `--precision`)."""
    return {k: getattr(args, k) for k in ("runs", "chunk", "seed", "precision")
            if getattr(args, k, None) is not None}


def _load_sweep_config(args):
    from .config import load_config

    cfg = load_config(args.config)
    over = _overrides(args)
    return cfg.with_overrides(**over) if over else cfg


def _check_processes(args) -> None:
    """--num-processes, --process-id and --force, checked before anything starts."""
    if args.num_processes < 1:
        raise UsageError(f"--num-processes {args.num_processes} must be >= 1")
    if not 0 <= args.process_id < args.num_processes:
        raise UsageError(f"--process-id {args.process_id} must be in [0, --num-processes = "
                         f"{args.num_processes})")
    if args.force and args.num_processes > 1:
        raise UsageError(f"--force with --num-processes {args.num_processes}: every process "
                         "would discard the others' chunks; remove the directory (or run one "
                         "process with --force) first")


def _await_service(address: str, host: str, port: int, wait: float) -> None:
    """Return once something accepts a TCP connection at host:port (process 0's
    jax.distributed service), trying for `wait` seconds; else a UsageError naming
    --coordinator."""
    import socket
    import time

    deadline = time.monotonic() + wait
    while True:
        try:
            with socket.create_connection((host.strip("[]"), port),
                                          timeout=max(0.1, min(1.0, wait))):
                return
        except OSError as err:
            if time.monotonic() >= deadline:
                raise UsageError(
                    f"--coordinator {address!r}: nothing accepted a connection there in "
                    f"{wait:g} s ({err.strerror or err}): process 0 starts the service at "
                    "that address; is it running, and is the address the one it was given?"
                    ) from None
        time.sleep(0.2)


def _start_distributed(args) -> None:
    """jax.distributed for --coordinator: it must start before anything touches JAX's
    backend, and reading a config builds arrays, so `main` calls this before the command."""
    _check_processes(args)
    host, _, port = args.coordinator.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--coordinator {args.coordinator!r}: must be host:port (the address "
                         "of process 0's jax.distributed service, e.g. 10.0.0.1:1234)")
    import jax

    wait = args.coordinator_timeout or 300  # JAX's default
    # JAX waits for all the processes before it says anything, and when its wait runs out it
    # aborts the process (a fatal error of its coordination service, not an exception): a
    # process that joins first checks, within the same wait, that the service is there.
    print(f"joining jax.distributed at {args.coordinator} as process {args.process_id} of "
          f"{args.num_processes} (waiting for the others, up to {wait} s)", file=sys.stderr)
    if args.process_id != 0:
        _await_service(args.coordinator, host, int(port), wait)
    try:
        jax.distributed.initialize(args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id, initialization_timeout=wait)
    except Exception as err:  # noqa: BLE001 -- JAX's errors vary: name the option instead
        raise UsageError(f"--coordinator {args.coordinator!r}: jax.distributed could not start "
                         f"({type(err).__name__}: {err})") from None


def _cmd_sweep(args) -> int:
    cfg = _load_sweep_config(args)  # validated before anything is created
    _check_processes(args)
    own = os.path.join(args.out, "config.toml")
    if args.force and os.path.isfile(args.config) and os.path.exists(own) and os.path.samefile(
            args.config, own):
        # The config being swept is --out's config.toml: --force on another config's sweep
        # (or a broken manifest) removes that file before the sweep writes it again, and
        # command-line overrides rewrite it; either way the user's file would change.
        from .config import ConfigError
        from .runner import _manifest_digest

        try:
            other = _manifest_digest(args.out) not in (None, cfg.digest())
        except ConfigError:
            other = True
        over = [f"--{k}" for k in _overrides(args)]
        if other or over:
            why = (f"--out {args.out!r} holds another sweep, whose config.toml --force "
                   "discards" if other else f"{' '.join(over)} would be written into it")
            raise UsageError(f"--force would replace {args.config!r} itself, the config being "
                             f"swept: {why}; copy it out of the directory first")
    _setup_jax(cfg.precision)
    from . import claims, runner

    rule = claims.claim_rule(cfg) if cfg.claim else None
    stop = None
    if rule is not None and rule["sequential"]:
        if args.num_processes > 1:
            raise UsageError("a sequential claim sweep runs in one process (chunk order "
                             "decides where it stops)")
        seen = {"n": 0, "k": 0}

        def stop(rows):
            ok = claims.property_holds(rule["property"], rows, cfg)
            seen["n"] += len(ok)
            seen["k"] += int((~ok).sum())
            return claims.decided(seen["n"], seen["k"], rule) is not None

    ran, n_chunks = runner.run_sweep(cfg, args.out, force=args.force,
                                     process_id=args.process_id,
                                     num_processes=args.num_processes, n_devices=args.devices,
                                     stop=stop)
    have, n_chunks = runner.chunks_present(args.out, cfg)
    # A sequential claim sweep (one process) that returns before its last chunk has decided.
    stopped = have < n_chunks and stop is not None
    if stopped:
        print(f"{ran} chunk(s) run in {args.out}: the sequential rule decided after {have} of "
              f"{n_chunks} chunks, the rest are not needed")
    else:
        print(f"{ran} chunk(s) run, {n_chunks - ran} already done or left to other processes "
              f"({n_chunks} in all) in {args.out}")
    if have < n_chunks and not stopped:  # a verdict or a report of part of it would mislead
        print("other chunks are still missing: run `quadhybrid report DIR` once all are done")
        return 0
    return _write_report(cfg, args.out, (have, n_chunks) if stopped else None)


def _write_report(cfg, out_dir: str, stopped=None, res=None) -> int:
    """The report of a whole sweep, or (stopped = (chunks present, chunks)) of a sequential
    claim sweep that stopped when it decided, which it says; a claim sweep's verdict
    (claim.json, `res` if the caller evaluated it already) first."""
    from . import claims, report, runner

    if cfg.claim:
        res = res or claims.evaluate_dataset(cfg, runner.read_dataset(out_dir, cfg=cfg))
        report.write_claim_json(out_dir, res)
        print(claims.format_result(res))
    if stopped is not None:
        print(f"note: a sequential claim sweep that stopped after {stopped[0]} of {stopped[1]} "
              "chunks (its verdict: claim.json); the report covers the runs it ran",
              file=sys.stderr)
    summary = report.write_report(
        cfg, out_dir, runner.read_dataset(out_dir, columns=report.columns(cfg), cfg=cfg),
        stopped)
    print(report.summary_table(summary))
    print(f"report: {out_dir}/report.md, data: {out_dir}/parts/*.parquet")
    return 0


def _cmd_claims(args) -> int:
    _setup_jax("float64")
    import os

    from . import claims, report
    from .config import load_config

    if not os.path.isdir(args.dir):
        raise UsageError(f"--dir {args.dir!r}: no such directory of claim configs")
    files = sorted(f for f in os.listdir(args.dir) if f.endswith(".toml"))
    if args.only:
        unknown = sorted(set(args.only) - {f[:-5] for f in files})
        if unknown:
            raise UsageError(f"--only {' '.join(unknown)}: no such claim in {args.dir!r} (its "
                             f"claims: {', '.join(f[:-5] for f in files) or 'none'})")
        files = [f for f in files if f[:-5] in args.only]
    if not files:
        raise UsageError(f"--dir {args.dir!r}: no claim configs (*.toml) to check")
    cfgs = [(f[:-5], load_config(os.path.join(args.dir, f))) for f in files]
    for name, cfg in cfgs:
        if not cfg.claim:
            raise UsageError(f"{args.dir}/{name}.toml has no [claim] section")
    report.check_claims_output(args.out, args.force)
    profile = claims.QUICK if args.quick else claims.FULL
    results, bisections = [], []
    for name, cfg in cfgs:
        cfg = cfg.replace(name=name)
        print(f"[claims] {name}: checking ({profile['label']} profile)", file=sys.stderr,
              flush=True)
        res = claims.run_claim(cfg, runs=profile["runs"](cfg))
        results.append((cfg, res))
        print(claims.format_result(res), flush=True)
        rule = claims.claim_rule(cfg)
        if "restrict_axis" in rule and not args.no_bisect:
            lo, hi = rule["restrict_search"]
            b = claims.bisect_restriction(
                cfg, rule["restrict_axis"], lo, hi, kind=rule["restrict_kind"],
                center=rule["restrict_center"], runs=profile["bisect_runs"],
                iters=profile["bisect_iters"])
            bisections.append((cfg, b))
            print("  " + claims.format_bisection(b), flush=True)
    path = report.write_claims_report(args.out, results, bisections, profile)
    print(f"\n{'claim':<22} {'runs':>6} {'violations':>10} {'P(violation) <=':>16}  verdict")
    for _, r in results:
        print(f"{r.name:<22} {r.runs:>6} {r.violations:>10} {r.bound:>16.3g}  {r.verdict}")
    print(f"claims report: {path}")
    return 0


def _cmd_report(args) -> int:
    _setup_jax("float64")
    from . import claims, runner

    cfg = runner.load_output_config(args.dir)
    have, n_chunks = runner.chunks_present(args.dir, cfg)
    # Part of a sequential claim sweep is whole if its rule decided on the chunks there.
    res = None
    if 0 < have < n_chunks and cfg.claim and claims.claim_rule(cfg)["sequential"]:
        res = claims.evaluate_dataset(cfg, runner.read_dataset(args.dir, cfg=cfg))
    stopped = res is not None and res.stopped != "runs done"
    if have < n_chunks and not stopped:
        raise UsageError(f"{args.dir!r} holds {have} of the sweep's {n_chunks} chunks: a report "
                         "of part of a sweep would read as the whole; finish the sweep first "
                         "(rerun it on the directory, or let every process finish)")
    return _write_report(cfg, args.dir, (have, n_chunks) if stopped else None, res)


def _cmd_replay(args) -> int:
    import math

    from . import runner

    cfg = runner.load_output_config(args.dir)
    _check_plot(args.plot, args.force)
    _setup_jax(cfg.precision)
    import jax
    import numpy as np

    from .sweep import run_curves, sweep_chunk_fn

    if not 0 <= args.run < cfg.total_runs:
        raise UsageError(f"--run {args.run} is not a run of this sweep (0..{cfg.total_runs - 1})")
    stored = runner.read_run(args.dir, cfg, args.run)
    if stored is None:
        raise UsageError(f"--run {args.run}: its chunk has not been run yet")
    # The sweep's own program, the same chunk width, filled with copies of run K. Any device
    # count gives the same bits when FMA contraction is off on both sides (quadhybrid.devices).
    import os

    from .devices import NO_FMA_FLAG

    versions = (runner._read_manifest(args.dir) or {}).get("versions")
    # a manifest without its versions (written by hand, say): the sweep's flags unknown
    swept_flags = versions.get("xla_flags", "") if isinstance(versions, dict) else ""
    if NO_FMA_FLAG not in swept_flags or NO_FMA_FLAG not in os.environ.get("XLA_FLAGS", ""):
        print(f"note: the sweep or this replay ran without {NO_FMA_FLAG} (FMA contraction on): "
              "continuous metrics may differ in the last bits")
    fn, _ = sweep_chunk_fn(cfg, len(jax.local_devices()))
    out = fn(np.full(cfg.chunk, args.run))
    again = {k: v[0] for k, v in runner.chunk_rows(cfg, np.asarray([args.run]), out).items()}
    diff = []
    for k, v in stored.items():
        w = again[k]
        w = w.item() if hasattr(w, "item") else w
        same = (v == w) or (isinstance(v, float) and isinstance(w, float)
                            and math.isnan(v) and math.isnan(w))
        if not same:
            diff.append(f"{k}: stored {v!r}, replayed {w!r}")
    print(f"run {args.run} (cell {stored['cell']}): " + ", ".join(
        f"{k}={stored[k]:.6g}" for k in ("lam_x", "lam_z", "lam_h", "beta", "noise_uniform",
                                          "sigma2")))
    print(f"  mode sequence {stored['mode_sequence']}, spurious {stored['spurious']}, "
          f"violation {stored['violation']}, err x/z/theta {stored['err_x']:.4g} "
          f"{stored['err_z']:.4g} {stored['err_theta']:.4g}")
    if diff:
        print("replayed metrics differ:\n  " + "\n  ".join(diff))
        return 1
    print("replayed metrics identical to the stored ones (bit for bit)")
    if args.plot:
        print("drawing the run: a single-run simulation (its curves may differ from the "
              "batched metrics in the last bits)")
        c = run_curves(cfg, args.run)
        e = c.tube_errors(cfg.tube_t_start)
        print(f"  the drawn run's largest tube errors x/z/theta: {e[0]:.9g} {e[1]:.9g} "
              f"{e[2]:.9g}")
        _plot(args.plot, c, c.x_ref, c.u_ref, f"run {args.run}")
    return 0


def _run_outputs(p) -> None:
    """A single-run command's --plot, --out and --force (`_write_run`)."""
    p.add_argument("--plot", metavar="FILE", help="draw Fig. 2 (x, z and F1, F2) to FILE")
    p.add_argument("--out", metavar="DIR", help="save the trajectory in DIR")
    p.add_argument("--force", action="store_true",
                   help="overwrite DIR's trajectory and the --plot FILE")


def _version() -> str:
    """This package's version and the installed JAX's, read without importing JAX."""
    from importlib import metadata

    from . import __version__

    def installed(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    return f"quadhybrid {__version__} (jax {installed('jax')}, jaxlib {installed('jaxlib')})"


class _Version(argparse.Action):
    """--version, worked out only when asked for (reading the distributions' metadata takes
    tens of ms, which every other command would pay)."""

    def __call__(self, parser, namespace, values, option_string=None):
        try:
            print(_version(), flush=True)
        except BrokenPipeError:  # `quadhybrid --version | true`: as main's commands
            parser.exit(_reader_gone())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quadhybrid",
        description="Batch Monte-Carlo robustness analysis of hybrid quadrotor take-off and "
                    "landing control.")
    parser.add_argument("--version", action=_Version, nargs=0,
                        help="print the package's and the installed JAX's versions and exit")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("simulate", help="simulate one run and print its mode transitions")
    simsub = sim.add_subparsers(dest="maneuver", required=True)
    drop = simsub.add_parser("drop", help="open-loop drop under constant thrust (no controller)")
    drop.add_argument("--height", type=_positive("--height"), default=2.0,
                      help="initial height of the centre of mass [m] (default 2)")
    drop.add_argument("--thrust", type=_finite("--thrust"), default=0.4,
                      help="total thrust as a multiple of m g, split equally (default 0.4)")
    drop.add_argument("--theta", type=_finite("--theta"), default=0.0,
                      help="initial pitch [rad] (default 0)")
    drop.add_argument("--vx", type=_finite("--vx"), default=0.5,
                      help="initial horizontal velocity [m/s] (default 0.5)")
    drop.add_argument("--t-final", type=_positive("--t-final"), default=2.0,
                      help="[s] (default 2)")
    drop.add_argument("--dt", type=_positive("--dt"), default=1e-3,
                      help="step [s] (default 0.001)")
    drop.add_argument("--precision", choices=("float32", "float64"), default="float64",
                      help="(default float64)")
    _run_outputs(drop)
    drop.set_defaults(func=_cmd_drop)
    for name, helptext in (("takeoff", "closed-loop take-off LL -> TL -> FF (Sec. VII)"),
                           ("landing", "closed-loop landing FF -> TL -> LL (or FF -> LL)")):
        m = simsub.add_parser(name, help=helptext)
        m.add_argument("--lam-x", type=_finite_nonneg("--lam-x"), help="true λx [N s/m] (1)")
        m.add_argument("--lam-z", type=_finite_nonneg("--lam-z"), help="true λz [N s/m] (1)")
        m.add_argument("--lam-h", type=_finite_nonneg("--lam-h"), help="true λH [N s/m] (10)")
        m.add_argument("--beta", type=_finite("--beta"), help="true ground height β [m] (1)")
        m.add_argument("--noise-uniform", type=_finite_nonneg("--noise-uniform"), default=0.0,
                       help="σ1 of the bounded uniform F_Z noise [N] (default 0)")
        m.add_argument("--noise-gaussian", type=_finite_nonneg("--noise-gaussian"),
                       default=0.0,
                       help="standard deviation of Gaussian F_Z noise [N] (default 0)")
        m.add_argument("--noise-bias", type=_finite("--noise-bias"), default=0.0,
                       help="constant F_Z sensor bias [N] (default 0)")
        m.add_argument("--sigma2", type=_positive("--sigma2"), default=1.0,
                       help="supervisor threshold σ2 [N] (1)")
        m.add_argument("--seed", type=_seed, default=0, help="PRNG seed of the noise (0)")
        t_final = 2.0 if name == "takeoff" else 3.0
        m.add_argument("--t-final", type=_positive("--t-final"), default=t_final,
                       help=f"[s] (default {t_final:g})")
        m.add_argument("--dt", type=_positive("--dt"), default=1e-3,
                       help="step [s] (default 0.001)")
        m.add_argument("--hold", type=_positive_int("--hold"), default=1,
                       help="controller sample period in steps (zero-order hold if > 1; "
                            "default 1)")
        if name == "landing":
            m.add_argument("--height", type=_positive("--height"), default=1.5,
                           help="initial hover height of the centre of mass [m] (default 1.5)")
        m.add_argument("--precision", choices=("float32", "float64"), default="float64",
                       help="(default float64)")
        _run_outputs(m)
        m.set_defaults(func=_cmd_maneuver, maneuver=name)

    sw = sub.add_parser("sweep", help="run a Monte-Carlo sweep from a TOML config")
    sw.add_argument("config", help="sweep config (TOML), e.g. sweeps/quickstart.toml")
    sw.add_argument("--out", required=True, help="output directory (resumed if it exists)")
    sw.add_argument("--runs", type=_positive_int("--runs"),
                    help="runs per cell (overrides the config's)")
    sw.add_argument("--chunk", type=_positive_int("--chunk"),
                    help="runs per compiled call (overrides the config's)")
    sw.add_argument("--seed", type=int, help="PRNG seed (overrides the config's)")
    sw.add_argument("--precision", choices=("float32", "float64"),
                    help="overrides the config's (default float32)")
    sw.add_argument("--devices", type=_positive_int("--devices"),
                    help="local devices to shard each chunk over (default: all)")
    sw.add_argument("--process-id", type=int, default=0, help="this process's share")
    sw.add_argument("--num-processes", type=int, default=1, help="processes sharing --out")
    sw.add_argument("--coordinator", help="host:port of jax.distributed (several hosts)")
    sw.add_argument("--coordinator-timeout", type=_positive_int("--coordinator-timeout"),
                    metavar="SECONDS",
                    help="with --coordinator: how long to wait for the service and the other "
                         "processes (default 300, JAX's)")
    sw.add_argument("--force", action="store_true",
                    help="discard a different config's sweep in --out (its manifest, config, "
                    "parts, report and figures; other files stay)")
    sw.set_defaults(func=_cmd_sweep)

    cl = sub.add_parser("claims", help="check the paper's claims statistically and write "
                                       "claims.md")
    cl.add_argument("--quick", action="store_true",
                    help="the quick profile: 300 runs per claim, short bisections (minutes)")
    cl.add_argument("--dir", default="sweeps/claims", help="claim configs (default "
                                                             "sweeps/claims)")
    cl.add_argument("--out", default="results/claims", help="output directory (default "
                                                              "results/claims)")
    cl.add_argument("--only", nargs="+", help="claim names to check (file stems)")
    cl.add_argument("--no-bisect", action="store_true", help="skip the restriction estimates")
    cl.add_argument("--force", action="store_true", help="overwrite an existing claims.md")
    cl.set_defaults(func=_cmd_claims)
    rep = sub.add_parser("report", help="rebuild a sweep's report and figures from its data")
    rep.add_argument("dir", help="the sweep's output directory (its --out)")
    rep.set_defaults(func=_cmd_report)

    rp = sub.add_parser("replay", help="re-simulate one run of a sweep exactly")
    rp.add_argument("dir", help="the sweep's output directory (its --out)")
    rp.add_argument("--run", type=int, required=True, help="global run index")
    rp.add_argument("--plot", metavar="FILE", help="draw the run (Fig. 2 style)")
    rp.add_argument("--force", action="store_true", help="overwrite the --plot FILE")
    rp.set_defaults(func=_cmd_replay)
    return parser


def _reader_gone() -> int:
    """The reader of the output went away (`quadhybrid ... | head`): no error message, and the
    exit status of a process that SIGPIPE ended (128 + 13), as a shell pipeline's commands
    give. What was written to files is whole (io.atomic_bytes)."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error
    except (OSError, ValueError, AttributeError):  # a stdout without a descriptor
        pass
    return 141


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Before anything touches JAX (reading a config builds arrays, which starts the backend).
    from .devices import configure

    try:
        configure()  # one CPU device per core, no FMA contraction (bit-identical for any count)
        _compile_cache()
        if getattr(args, "coordinator_timeout", None) and not args.coordinator:
            raise UsageError(f"--coordinator-timeout {args.coordinator_timeout}: only with "
                             "--coordinator")
        if getattr(args, "coordinator", None):
            _start_distributed(args)
        rc = args.func(args)
        sys.stdout.flush()  # here, so that a closed pipe is met inside this try
        return rc
    except BrokenPipeError:
        return _reader_gone()
    except (UsageError, ValueError, OSError) as err:  # OSError: a file or directory's (named)
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # Every file appears whole (io.atomic_bytes): what was written stays and is complete.
        hint = (" the chunks written are kept: run the same command again to resume"
                if args.func is _cmd_sweep else "")
        print(f"interrupted;{hint}" if hint else "interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
