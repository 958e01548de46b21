"""Files at the edge: trajectory files and output-directory safety (no numerical code here)."""

from __future__ import annotations

import errno
import json
import os
import tempfile

import numpy as np

__all__ = ["atomic_bytes", "check_output_dir", "save_trajectory", "phase_switches",
           "TRAJECTORY_COLUMNS"]

#: Columns of trajectory.csv, one row per sample t = k dt.
TRAJECTORY_COLUMNS = ("t", "mode", "phase", "x", "xdot", "z", "zdot", "theta", "thetadot",
                      "F1", "F2", "x_ref", "z_ref", "theta_ref", "F1_ref", "F2_ref")


def check_output_dir(path: str, force: bool = False,
                     results=("trajectory.csv", "run.json")) -> None:
    """Refuse to write into a directory that already holds one of `results` (a file name or
    a tuple of them: what the command writes there), unless `force`; and a path that cannot
    be a directory."""
    for result in (results,) if isinstance(results, str) else results:
        if os.path.exists(os.path.join(path, result)) and not force:
            raise ValueError(f"--out {path!r} already holds {result}: pass --force to "
                             "overwrite it")
    if not path:
        raise ValueError("--out '': must name a directory")
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"--out {path!r} exists and is not a directory")
    check_writable(path, f"--out {path!r}")


def check_writable(path: str, what: str) -> None:
    """Refuse a directory `path` that this process could not make or write in (`what` opens
    the error: the option and its value): the nearest existing directory on its way (it, or
    the one it would be made in) must be a directory it may write in, where an empty
    directory can be made and removed (`.tmp-probe-*`, gone at once). Checked before a
    command runs, so that it does not fail after the work."""
    up = os.path.abspath(path)
    while not os.path.lexists(up) and os.path.dirname(up) != up:
        up = os.path.dirname(up)
    if os.path.islink(up) and not os.path.exists(up):
        raise ValueError(f"{what}: {up!r} is a symbolic link to nothing, so it cannot be made")
    if os.path.exists(up) and not os.path.isdir(up):
        raise ValueError(f"{what}: {up!r} is not a directory, so it cannot be made")
    if not os.access(up, os.W_OK | os.X_OK):
        raise ValueError(f"{what}: {up!r} is not writable by this user")
    # The permission bits do not tell all: root passes them on /proc and /sys, and a
    # root-squashed network mount refuses what they allow. So make something there.
    try:
        probe = tempfile.mkdtemp(dir=up, prefix=".tmp-probe-")
    except OSError as err:
        raise ValueError(f"{what}: nothing can be made in {up!r} ({err.strerror or err})") \
            from None
    try:
        os.rmdir(probe)
    except OSError as err:
        raise ValueError(f"{what}: {probe!r}, made to check {up!r}, cannot be removed "
                         f"({err.strerror or err})") from None


_NO_LINKS = (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS)
_UMASK = []


def _file_mode() -> int:
    """0o666 less the process's umask (read once): what `open` would give a new file."""
    if not _UMASK:
        _UMASK.append(os.umask(0o022))
        os.umask(_UMASK[0])
    return 0o666 & ~_UMASK[0]


def atomic_bytes(path: str, data: bytes, exclusive: bool = False) -> bool:
    """Write `data` to `path` so that no reader ever sees part of it: written to a temporary
    `.tmp-*` file beside it (removed whatever happens), then renamed over `path`.

    exclusive: only if `path` does not exist yet, returning False when it does (the file is
    hard-linked in, which fails on an existing name; where the file system has no hard
    links, a `.tmp-*.lock` directory made beside it decides which writer goes first).
    Otherwise `path` is replaced and True returned.
    """
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), _file_mode())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if not exclusive:
            os.replace(tmp, path)
            return True
        try:
            os.link(tmp, path)
            return True
        except FileExistsError:
            return False
        except OSError as e:
            if e.errno not in _NO_LINKS:
                raise
        lock = os.path.join(d, f".tmp-{os.path.basename(path)}.lock")
        try:
            os.mkdir(lock)
        except FileExistsError:
            return False
        try:
            if os.path.exists(path):
                return False
            os.replace(tmp, path)
            return True
        finally:
            os.rmdir(lock)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def phase_switches(traj):
    """[(t, from_phase, to_phase)] of a single run's controller (a `Trajectory`'s
    cstate.phase, or the `phase` of a `sweep.RunCurves`); [] for a controller without a
    `phase` field (open loop)."""
    ph = getattr(traj, "phase", None)
    if ph is None:
        ph = getattr(traj.cstate, "phase", None)
    if ph is None:
        return []
    ph = np.asarray(ph)
    t = np.asarray(traj.t)
    return [(float(t[i]), int(ph[i - 1]), int(ph[i])) for i in range(1, len(ph))
            if ph[i] != ph[i - 1]]


def save_trajectory(path: str, traj, x_ref, u_ref, options: dict) -> None:
    """Write trajectory.csv (TRAJECTORY_COLUMNS) and run.json (options, transitions, status)."""
    from .integrate import STATUS_NAMES
    from .model import MODE_NAMES

    os.makedirs(path, exist_ok=True)
    x = np.asarray(traj.x_com)
    t = np.asarray(traj.t)
    # The controller's phase; -1 for an open-loop run (no phase: `simulate drop`).
    phase = np.asarray(getattr(traj.cstate, "phase", np.full(t.shape, -1)))
    cols = [t, np.asarray(traj.mode), phase,
            *x.T, *np.asarray(traj.u).T, np.asarray(x_ref)[:, 0], np.asarray(x_ref)[:, 2],
            np.asarray(x_ref)[:, 4], *np.asarray(u_ref).T]
    data = np.column_stack(cols)
    lines = [",".join(TRAJECTORY_COLUMNS)]
    lines += [",".join(f"{v:.10g}" for v in row) for row in data]
    tr = traj.transitions
    n = min(int(tr.count), tr.t.shape[0])
    meta = {
        "options": {k: v for k, v in options.items() if k != "func"},
        "status": STATUS_NAMES[int(traj.status)],
        "t_stop": float(traj.t_stop),
        "transitions": [{"t": float(tr.t[i]), "from": MODE_NAMES[int(tr.q_from[i])],
                         "to": MODE_NAMES[int(tr.q_to[i])]} for i in range(n)],
        "columns": list(TRAJECTORY_COLUMNS),
    }
    atomic_bytes(os.path.join(path, "run.json"), (json.dumps(meta, indent=2) + "\n").encode())
    atomic_bytes(os.path.join(path, "trajectory.csv"), ("\n".join(lines) + "\n").encode())
