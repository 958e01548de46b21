"""The `quadhybrid` command line (the only place that reads argv and prints)."""

from __future__ import annotations

import argparse
import math
import sys

__all__ = ["main"]


class UsageError(Exception):
    """Bad input from the user: printed as `error: ...`, exit code 2."""


def _setup_jax(precision: str):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    return jnp.float64 if precision == "float64" else jnp.float32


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

    import quadhybrid as qh

    params = qh.validate_params(qh.paper_params(dtype))
    thrust = args.thrust * float(params.vehicle.m * params.vehicle.g)
    xi0 = jnp.asarray([0.0, args.vx, args.height, 0.0, args.theta, 0.0], dtype)
    floor = float(qh.model.contact_height(args.theta, params))
    if args.height <= floor:
        raise UsageError(f"--height {args.height!r} must be above the touchdown height "
                         f"{floor:.4f} m for theta {args.theta!r}")
    traj = qh.simulate(params, qh.FF, xi0, qh.constant_input(thrust / 2, thrust / 2, dtype),
                       args.t_final, args.dt)
    print(f"open-loop drop from z = {args.height} m, total thrust {thrust:.3f} N "
          f"({args.thrust:g} m g), dt = {args.dt} s, {args.precision}")
    print("mode transitions:")
    print("\n".join(format_transitions(traj)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="quadhybrid",
        description="Batch Monte-Carlo robustness analysis of hybrid quadrotor take-off and "
                    "landing control.")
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
    drop.add_argument("--t-final", type=_positive("--t-final"), default=2.0, help="[s]")
    drop.add_argument("--dt", type=_positive("--dt"), default=1e-3, help="step [s]")
    drop.add_argument("--precision", choices=("float32", "float64"), default="float64")
    drop.set_defaults(func=_cmd_drop)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
