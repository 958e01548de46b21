"""Figures (matplotlib, at the edge)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_fig2", "save_figure", "figure_format"]


def figure_format(path: str) -> str:
    """The format `save_figure` writes `path` in (its extension, "png" if none); ValueError
    naming the path if matplotlib cannot write it."""
    import os

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fmt = os.path.splitext(path)[1][1:].lower() or "png"
    known = FigureCanvasAgg(Figure()).get_supported_filetypes()
    if fmt not in known:
        raise ValueError(f"{path!r}: matplotlib cannot write {fmt!r} figures (one of "
                         f"{', '.join(sorted(known))})")
    return fmt


def save_figure(fig, path: str, dpi: int = 100) -> None:
    """Write `fig` to `path` (format from the extension, PNG if none) and close it.

    Written aside and renamed, like every result file: two processes finishing one sweep
    together, or a run killed mid-write, never leave a torn figure.
    """
    import io

    import matplotlib.pyplot as plt

    from .io import atomic_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format=figure_format(path), dpi=dpi)
    plt.close(fig)
    atomic_bytes(path, buf.getvalue())


def plot_fig2(traj, x_ref, u_ref, path: str, title: str = "") -> None:
    """The paper's Fig. 2 for one run: (a) x, z against the references, (b) F1, F2 against
    theirs; dashed lines at mode transitions, dotted at controller switches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .io import phase_switches
    from .model import MODE_NAMES

    t = np.asarray(traj.t)
    x = np.asarray(traj.x_com)
    xr = np.asarray(x_ref)
    u = np.asarray(traj.u)
    ur = np.asarray(u_ref)
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True)
    has_ref = np.isfinite(xr).any()  # an open-loop run (drop) has no state reference
    a.plot(t, x[:, 0], "C0", label="x")
    if has_ref:
        a.plot(t, xr[:, 0], "C0--", lw=1, label="x*")
    a.plot(t, x[:, 2], "C1", label="z")
    if has_ref:
        a.plot(t, xr[:, 2], "C1--", lw=1, label="z*")
    a.set_ylabel("position [m]")
    a.set_title(f"(a) centre of mass {title}")
    b.plot(t, u[:, 0], "C2", label="F1")
    b.plot(t, ur[:, 0], "C2--", lw=1, label="F1*")
    b.plot(t, u[:, 1], "C3", label="F2")
    b.plot(t, ur[:, 1], "C3--", lw=1, label="F2*")
    b.set_ylabel("rotor force [N]")
    b.set_xlabel("t [s]")
    b.set_title("(b) actuations")
    tr = traj.transitions
    for i in range(min(int(tr.count), tr.t.shape[0])):
        ti = float(tr.t[i])
        for ax in (a, b):
            ax.axvline(ti, color="k", ls="--", lw=0.8)
        a.annotate(f"{MODE_NAMES[int(tr.q_from[i])]}→{MODE_NAMES[int(tr.q_to[i])]}",
                   (ti, 1.0), xycoords=("data", "axes fraction"), fontsize=8,
                   ha="left", va="top")
    for ts, _, _ in phase_switches(traj):
        for ax in (a, b):
            ax.axvline(ts, color="0.5", ls=":", lw=1)
    a.legend(loc="upper left", fontsize=8, ncol=2)
    b.legend(loc="upper left", fontsize=8, ncol=2)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_tube(traj, err, tol, path: str, title: str = "") -> None:
    """Tracking errors of one run against the ε-tube: |e_i| / tol_i for x, z, θ over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(traj.t)
    e = np.abs(np.asarray(err))[:, [0, 2, 4]] / np.asarray(tol)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for i, name in enumerate(("x", "z", "θ")):
        ax.plot(t, e[:, i], label=f"|{name}̃| / tol")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="tube")
    tr = traj.transitions
    for i in range(min(int(tr.count), tr.t.shape[0])):
        ax.axvline(float(tr.t[i]), color="0.5", ls=":", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("normalized error")
    ax.set_title(title)
    ax.legend(fontsize=8, ncol=4)
    fig.tight_layout()
    save_figure(fig, path)
