"""Running a sweep into an output directory: chunks, Parquet parts, resume, progress.

Layout of an output directory:

    config.toml      the config as given          manifest.json  digest, versions, devices
    parts/part-NNNNNN.parquet   one per chunk of `chunk` runs (written atomically, stamped
                                with the config's digest and the build's in its schema
                                metadata)
    summary.json, report.md, *.png               (rebuilt by `quadhybrid report DIR`)

A part file exists only once its chunk is complete (write to a temporary name, then rename),
so a run killed at any moment loses at most the chunk in flight, and re-running the same
config on the directory skips the chunks that exist. A different config is refused unless
`force`. Several processes (`process_id` of `num_processes`) may share a directory: each takes
the chunks c with c % num_processes == process_id.

A resume adds chunks only under the build that wrote the directory's parts (`build`: the
package's sources, JAX, jaxlib and numpy, the backend, the trace settings, the XLA flags, and
the device kind and count where they change the bits): a dataset never mixes the numbers of two
builds. A finished sweep is read, reported and replayed under any build (replay says if its
bits differ).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import sys
import time

import numpy as np

from .config import AXES, ConfigError, SweepConfig, load_config, parse_config
from .io import atomic_bytes, check_output_dir

__all__ = ["run_sweep", "prepare_output", "chunk_rows", "read_dataset", "read_run",
           "part_path", "build"]


def part_path(out_dir: str, c: int) -> str:
    return os.path.join(out_dir, "parts", f"part-{c:06d}.parquet")


def _versions() -> dict:
    import jax

    from . import __version__

    return {"quadhybrid": __version__, "jax": jax.__version__, "numpy": np.__version__,
            "devices": [str(d) for d in jax.devices()],
            "process_count": jax.process_count(),
            "xla_flags": os.environ.get("XLA_FLAGS", "")}  # the no-FMA flag: quadhybrid.devices


def build(n_devices: int) -> dict:
    """What a sweep's bits depend on besides its config (JSON-ready): the fields a traced
    program depends on (`program_cache.build_fields`: the package's source digest, the JAX,
    jaxlib and numpy versions, the backend, the trace settings), the XLA flags (sorted; less
    the host device count and the dump options, which change no result), and the device kind
    and count (`n_devices`, the local devices a chunk is split over), unless the chunk's
    results are the same on any (a CPU with FMA contraction off, `devices.NO_FMA_FLAG`:
    README, "Determinism")."""
    import jax

    from .devices import NO_FMA_FLAG
    from .program_cache import build_fields

    flags = sorted({f for f in os.environ.get("XLA_FLAGS", "").split()
                    if not f.startswith(("--xla_force_host_platform_device_count",
                                         "--xla_dump"))})
    out = {**build_fields(), "xla_flags": " ".join(flags)}
    if not (out["backend"] == "cpu" and NO_FMA_FLAG in flags):
        out.update(devices=int(n_devices), device_kind=jax.local_devices()[0].device_kind)
    return out


def build_digest(b: dict) -> str:
    return hashlib.sha256(json.dumps(b, sort_keys=True).encode()).hexdigest()


def _manifest(cfg: SweepConfig, n_devices: int) -> bytes:
    b = build(n_devices)
    meta = {"digest": cfg.digest(), "config": cfg.normalized(), "versions": _versions(),
            "build": b, "build_digest": build_digest(b)}
    return (json.dumps(meta, indent=2, default=str) + "\n").encode()


def _read_manifest(out_dir: str) -> dict | None:
    """`out_dir`'s manifest (`_manifest`: its digest and normalized config), None if it has
    none; one that is not a manifest is a ConfigError naming it."""
    path = os.path.join(out_dir, "manifest.json")
    try:
        with open(path) as f:
            meta = json.load(f)
    except FileNotFoundError:
        return None
    except (ValueError, UnicodeDecodeError) as err:  # JSONDecodeError is a ValueError
        raise ConfigError(f"{path}: not a sweep manifest ({err}); remove the directory, or "
                          "sweep it afresh with --force") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("digest"), str):
        raise ConfigError(f"{path}: not a sweep manifest (no 'digest' string in a JSON "
                          "object); remove the directory, or sweep it afresh with --force")
    return meta


def _manifest_digest(out_dir: str) -> str | None:
    """The digest in `out_dir`'s manifest, None if it has none (`_read_manifest`)."""
    meta = _read_manifest(out_dir)
    return None if meta is None else meta["digest"]


def _differing(old: dict | None, new: dict) -> list[str]:
    """The fields of SweepConfig (its `normalized` form: `seed`, `chunk`, `axes` for the
    uncertainty, ...) in which two normalized configs differ, compared as the digest compares
    them (as JSON text)."""
    if not isinstance(old, dict):
        return []

    def text(v):
        return json.dumps(v, sort_keys=True, default=str)

    return [k for k in sorted(set(old) | set(new)) if text(old.get(k)) != text(new.get(k))]


def _sweep_files(d: str, cfg: SweepConfig) -> None:
    """Give the sweep directory `d` (with its manifest) parts/ and `cfg`'s config.toml."""
    os.makedirs(os.path.join(d, "parts"), exist_ok=True)
    atomic_bytes(os.path.join(d, "config.toml"), cfg.source.encode())


def _entries(d: str) -> list[str]:
    """What `d` holds, less the temporary files another process may be writing."""
    return [f for f in os.listdir(d) if not f.startswith(".tmp-")]


def _inside(path: str, d: str) -> bool:
    return path == d or path.startswith(d.rstrip(os.sep) + os.sep)


def _discard(out_dir: str) -> None:
    """Delete the sweep in `out_dir` and nothing else of the directory's: its manifest and
    config first (from then on the directory holds no sweep, so a process killed midway
    leaves one that a later sweep refuses without --force and `report` and `replay` refuse,
    never one that is resumed or read), then its results (`_discard_results`). Files of the
    user's beside them stay; a symlinked directory stays a symlink."""
    _not_from_inside(out_dir)
    _remove(os.path.join(out_dir, "manifest.json"))
    _remove(os.path.join(out_dir, "config.toml"))  # so report/replay find no sweep either
    _discard_results(out_dir)


def _not_from_inside(out_dir: str) -> None:
    parts = os.path.realpath(os.path.join(out_dir, "parts"))
    if _inside(os.path.realpath(os.getcwd()), parts):
        raise ConfigError(f"--out {out_dir!r}: --force would delete the current directory "
                          f"({parts}); run from outside it")


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def _discard_results(out_dir: str) -> None:
    """Remove what a sweep writes besides its manifest and config (parts/ and
    report.OUTPUTS), so nothing a broken or foreign sweep left is read as this one's."""
    import glob

    from .report import OUTPUTS

    _not_from_inside(out_dir)
    def rm(p):  # a directory with what it holds; a file or a link itself
        shutil.rmtree(p) if os.path.isdir(p) and not os.path.islink(p) else os.remove(p)

    for pattern in ("parts", *OUTPUTS):
        for p in glob.glob(os.path.join(glob.escape(out_dir), pattern)):
            if os.path.islink(p) and os.path.isdir(p):  # parts/ linked to another disk:
                for f in os.listdir(p):  # its parts removed (and no other file), the link kept
                    if f.startswith(".tmp-") or (f.startswith("part-")
                                                 and f.endswith(".parquet")):
                        rm(os.path.join(p, f))
            else:
                rm(p)


def prepare_output(out_dir: str, cfg: SweepConfig, force: bool = False,
                   n_devices: int = 1) -> None:
    """Create or reopen `out_dir` for `cfg`; refuse a directory holding another config.

    Safe when several processes (`--num-processes`) start on the same new directory at
    once: the manifest is the first thing that appears in it, and appears whole (written
    aside, then linked in only if absent), so one process creates the sweep and the others
    find its manifest and join. `force` (one process only: `run_sweep` refuses it with
    several) discards another config's sweep (`_discard`), or on a directory with no
    manifest the files a sweep would write (`_discard_results`): either way, only a sweep's
    own files, keeping the rest.
    """
    if not out_dir:
        raise ConfigError("--out '': must name a directory")
    if not cfg.source or parse_config(cfg.source).digest() != cfg.digest():
        raise ConfigError("this config's TOML text (the directory's config.toml) does not hold "
                          "its values: set [sweep] keys with SweepConfig.with_overrides, not "
                          "replace, so that report and replay read the sweep it holds")
    manifest = os.path.join(out_dir, "manifest.json")
    try:  # a path that cannot be a directory (it, or a parent, is a file)
        check_output_dir(out_dir, results=())
    except ValueError as err:
        raise ConfigError(str(err)) from None
    for attempt in range(50):  # a lost race for the manifest sends us round again
        # What the directory held is read before looking for the manifest: a manifest
        # that is absent now was absent then (only --force removes one, in one process),
        # so those entries are not another process's.
        entries = _entries(out_dir) if os.path.isdir(out_dir) else []
        try:
            old = _manifest_digest(out_dir)
        except ConfigError:  # a manifest that is not one: --force discards it as another's
            if not force:
                raise
            _discard(out_dir)
            continue
        if old is not None:
            if old == cfg.digest():
                return _sweep_files(out_dir, cfg)
            if not force:
                keys = _differing((_read_manifest(out_dir) or {}).get("config"),
                                  cfg.normalized())
                which = f"; it differs in {', '.join(keys)}" if keys else ""
                raise ConfigError(
                    f"--out {out_dir!r} holds results of a different config (digest "
                    f"{old[:12]}..., this one {cfg.digest()[:12]}...{which}): pass --force "
                    "to discard them, or choose another directory")
            _discard(out_dir)
            continue
        if entries:
            if not force:
                raise ConfigError(f"--out {out_dir!r} is not empty and holds no sweep: pass "
                                  "--force or choose another directory")
            _discard_results(out_dir)
        try:
            created = atomic_bytes(manifest, _manifest(cfg, n_devices), exclusive=True)
        except OSError as e:
            raise ConfigError(f"--out {out_dir!r}: cannot create the sweep there "
                              f"({e.strerror or e})") from None
        if created:
            return _sweep_files(out_dir, cfg)
        time.sleep(0.01 * min(attempt + 1, 10))  # another process is writing the manifest
    raise ConfigError(f"--out {out_dir!r} kept changing while it was opened: is another "
                      "process writing to it? (a leftover .tmp-manifest.json.lock directory "
                      "in it blocks every process: remove it)")


def chunk_rows(cfg: SweepConfig, indices: np.ndarray, out: dict) -> dict:
    """Per-run records (columns of sweep.METRIC_COLUMNS) from a chunk's device output."""
    from .integrate import Status
    from .model import FF, LL, TL
    from .sweep import analyse_transitions, first_time

    n = len(indices)
    err = np.asarray(out["err_max"])[:n]
    fin = np.asarray(out["err_final"])[:n]
    status = np.asarray(out["status"])[:n]
    t_violate = np.asarray(out["t_violate"])[:n]
    tr_t, tr_f, tr_to, tr_n = (np.asarray(out[k])[:n] for k in
                               ("tr_t", "tr_from", "tr_to", "tr_count"))
    seqs, spur, t_spur, kinds, t_to, t_td, t_ld = [], [], [], [], [], [], []
    for i in range(n):
        s, k, ts, kd = analyse_transitions(cfg.maneuver, tr_t[i], tr_f[i], tr_to[i], tr_n[i])
        seqs.append(s)
        spur.append(k)
        t_spur.append(ts)
        kinds.append(kd)
        t_to.append(first_time(tr_t[i], tr_f[i], tr_to[i], tr_n[i], lambda a, b: b == FF))
        t_td.append(first_time(tr_t[i], tr_f[i], tr_to[i], tr_n[i],
                               lambda a, b: a == FF and b in (TL, LL)))
        t_ld.append(first_time(tr_t[i], tr_f[i], tr_to[i], tr_n[i], lambda a, b: b == LL))
    n_steps = int(round(cfg.t_final / cfg.dt))
    finished = status == Status.FINISHED
    rows = {
        "run": indices.astype(np.int64),
        "cell": (indices // cfg.runs).astype(np.int64),
        "sample": (indices % cfg.runs).astype(np.int64),
    }
    for name in AXES:
        rows[name] = np.asarray(out["sampled"][name], np.float64)[:n]
    rows.update({
        "status": status.astype(np.int32),
        "t_stop": np.asarray(out["t_stop"], np.float64)[:n],
        # Diverged or stopped runs are flagged: their errors are NaN, never averaged in.
        "err_x": np.where(finished, err[:, 0], np.nan),
        "err_z": np.where(finished, err[:, 1], np.nan),
        "err_theta": np.where(finished, err[:, 2], np.nan),
        "t_violate": np.where(np.isfinite(t_violate), t_violate, np.nan),
        "violation": np.isfinite(t_violate) | ~finished,
        "final_err_x": np.where(finished, fin[:, 0], np.nan),
        "final_err_z": np.where(finished, fin[:, 1], np.nan),
        "final_err_theta": np.where(finished, fin[:, 2], np.nan),
        "n_transitions": tr_n.astype(np.int32),
        "mode_sequence": np.asarray(seqs, dtype=object),
        "spurious": np.asarray(spur, np.int32),
        "t_first_spurious": np.where(np.isfinite(t_spur), t_spur, np.nan),
        "spurious_kinds": np.asarray(kinds, dtype=object),
        "t_takeoff": np.where(np.isfinite(t_to), t_to, np.nan),
        "t_touchdown": np.where(np.isfinite(t_td), t_td, np.nan),
        "t_landed": np.where(np.isfinite(t_ld), t_ld, np.nan),
        "controller_switches": np.asarray(out["switches"])[:n].astype(np.int32),
        "supervisor_chatter": np.asarray(out["chatter"])[:n].astype(np.int32),
        # over the whole run: NaN for a run that stopped early (its steps end there)
        "saturation_fraction": np.where(finished, np.asarray(out["sat_steps"])[:n] / n_steps,
                                        np.nan),
        "min_fz_margin_ground": np.asarray(out["min_fz_ground"], np.float64)[:n],
        "min_clearance_air": np.asarray(out["min_clearance"], np.float64)[:n],
        "tl_law_in_ff_steps": np.asarray(out["tl_in_ff"])[:n].astype(np.int32),
        "max_theta": np.where(finished | (status == Status.OVERTURNED),
                              np.asarray(out["theta_max"], np.float64)[:n], np.nan),
    })
    # The (α, θ) law's errors: NaN for a run that never had the law on (a landing, a take-off
    # that latched FF from the θ-only law), not the accumulator's initial 0.
    etl = np.asarray(out["err_tl_law"], np.float64)[:n]
    used = finished & np.isfinite(np.asarray(out["t_tl_law"], np.float64)[:n])
    for j, c in enumerate(("x", "z", "theta")):
        rows[f"err_tl_law_{c}"] = np.where(used, etl[:, j], np.nan)
    for k in ("t_tl_law", "t_latch"):
        v = np.asarray(out[k], np.float64)[:n]
        rows[k] = np.where(np.isfinite(v), v, np.nan)
    for k in ("min_fz_margin_ground", "min_clearance_air"):
        rows[k] = np.where(np.isfinite(rows[k]), rows[k], np.nan)
    return rows


#: Parquet schema metadata key of a part's config digest: a part is only ever read as a chunk
#: of the config that wrote it.
_DIGEST_KEY = b"quadhybrid_digest"
#: ... and of the number of devices its chunk was split over (a resume may use another count;
#: the manifest lists the devices of the process that created the directory).
_DEVICES_KEY = b"quadhybrid_devices"
#: ... and of the build that computed it (`build_digest(build(n_devices))`): a resume adds
#: chunks only under the build of the parts already there.
_BUILD_KEY = b"quadhybrid_build"


def _write_part(path: str, rows: dict, digest: str, n_devices: int | None = None,
                build_id: str | None = None) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({k: (pa.array(list(v), pa.string()) if v.dtype == object else v)
                      for k, v in rows.items()})
    meta = {_DIGEST_KEY: digest.encode()}
    if n_devices is not None:
        meta[_DEVICES_KEY] = str(n_devices).encode()
    if build_id is not None:
        meta[_BUILD_KEY] = build_id.encode()
    table = table.replace_schema_metadata(meta)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_bytes(path, sink.getvalue().to_pybytes())


def _check_parts(out_dir: str, files, digest: str) -> None:
    """Refuse parts that another config wrote (parts written before the digest stamp carry
    none and are taken as the manifest's)."""
    import pyarrow.parquet as pq

    for f in files:
        meta = _read_part(pq.read_schema, f).metadata or {}
        got = meta.get(_DIGEST_KEY, b"").decode()
        if got and got != digest:
            raise ConfigError(f"{f}: a part of another config (digest {got[:12]}..., the "
                              f"directory's {digest[:12]}...): {out_dir!r} was altered; "
                              "remove the part or choose another directory")


def _check_build(out_dir: str, mine: dict) -> str | None:
    """None if the sweep in `out_dir` was begun under the build `mine` (`build`): its
    manifest's build (where recorded: manifests before session 39 have none) and every
    part's; else why not: the manifest, or the first part of another build (or of none
    recorded), and where the manifest recorded that build, the fields that differ."""
    import pyarrow.parquet as pq

    want = build_digest(mine)
    meta = _read_manifest(out_dir) or {}

    def differs(got: str, what: str) -> str:
        old = meta.get("build") if meta.get("build_digest") == got else None
        which = ""
        if isinstance(old, dict):
            keys = sorted(k for k in {*old, *mine} if old.get(k) != mine.get(k))
            which = "; it differs in " + ", ".join(
                f"{k} ({_short(old.get(k))} -> {_short(mine.get(k))})" for k in keys)
        return (f"{what}: {'computed' if what.endswith('.parquet') else 'begun'} under another "
                f"build (build {got[:12] or 'not recorded'}{'...' if got else ''}, this "
                f"process {want[:12]}...{which})")

    if meta.get("build_digest") not in (None, want):
        return differs(meta["build_digest"], os.path.join(out_dir, "manifest.json"))
    parts = os.path.join(out_dir, "parts")
    for f in sorted(os.listdir(parts)) if os.path.isdir(parts) else []:
        if not re.fullmatch(r"part-[0-9]{6}\.parquet", f):
            continue
        path = os.path.join(parts, f)
        got = (_read_part(pq.read_schema, path).metadata or {}).get(_BUILD_KEY, b"").decode()
        if got != want:
            return differs(got, path)
    return None


def _short(v) -> str:
    text = str(v)
    return text[:12] + "..." if len(text) > 12 and " " not in text else text


def _read_part(read, path, **kw):
    """read(path, **kw) (a pyarrow.parquet reader), its failure a ConfigError naming the file."""
    try:
        return read(path, **kw)
    except (OSError, ValueError) as err:  # pyarrow's ArrowInvalid is a ValueError
        raise ConfigError(f"{path}: not a readable part file ({err}); remove it and run the "
                          "sweep again to recompute its chunk") from None


def read_dataset(out_dir: str, columns=None, cfg: SweepConfig | None = None):
    """All part files of a sweep as one pyarrow Table, sorted by run; a part that another
    config wrote (its digest against the manifest's) is refused, and so is any other
    *.parquet file in parts/ (a copy, a stray file: the parts are exactly part-NNNNNN.parquet,
    with cfg, for its chunks), and a run that appears twice. columns: the names to read
    (default all; a report of a large sweep reads the few it needs, `report.columns`)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = os.path.join(out_dir, "parts")
    files = sorted(f for f in os.listdir(parts) if f.endswith(".parquet"))
    if not files:
        raise ConfigError(f"{out_dir!r} holds no results (parts/*.parquet)")
    n_chunks = None if cfg is None else math.ceil(cfg.total_runs / cfg.chunk)
    for f in files:
        m = re.fullmatch(r"part-([0-9]{6})\.parquet", f)
        if m is None or (n_chunks is not None and int(m.group(1)) >= n_chunks):
            which = ("" if n_chunks is None else
                     f", NNNNNN from 000000 to {n_chunks - 1:06d} (its {n_chunks} chunk(s))")
            raise ConfigError(f"{os.path.join(parts, f)}: not a part of this sweep (its parts "
                              f"are part-NNNNNN.parquet{which}): move it out of parts/")
    files = [os.path.join(parts, f) for f in files]
    digest = _manifest_digest(out_dir)
    if digest is not None:
        _check_parts(out_dir, files, digest)
    if columns is not None and "run" not in columns:
        columns = ["run", *columns]
    table = pa.concat_tables([_read_part(pq.read_table, f, columns=columns) for f in files])
    # Parts are named by chunk and hold their chunk's runs in order, so the table is sorted
    # already: sort (a copy of every column) only if it is not.
    run = table.column("run").to_numpy()
    if not bool(np.all(run[1:] > run[:-1])):
        table = table.sort_by("run")
        run = table.column("run").to_numpy()
        if bool(np.any(run[1:] == run[:-1])):
            dup = int(run[1:][run[1:] == run[:-1]][0])
            raise ConfigError(f"{parts}: run {dup} is in more than one part file: the "
                              "directory was altered; remove the extra part")
    return table


def read_run(out_dir: str, cfg: SweepConfig, run: int) -> dict | None:
    """The stored record of one run (column -> value), read from its chunk's part file
    alone; None if that chunk has not been written yet."""
    import pyarrow.parquet as pq

    path = part_path(out_dir, run // cfg.chunk)
    if not os.path.exists(path):
        return None
    digest = _manifest_digest(out_dir)
    if digest is not None:
        _check_parts(out_dir, [path], digest)
    rows = _read_part(pq.read_table, path, filters=[("run", "==", run)]).to_pylist()
    return rows[0] if rows else None


class _Progress:
    def __init__(self, total, done, stream=sys.stderr):
        self.total, self.start_done, self.t0 = total, done, time.time()
        self.done = done
        self.bar = None
        if stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="run", unit_scale=True,
                            file=stream, smoothing=0.1)
        self.stream = stream

    def update(self, n):
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
            return
        el = time.time() - self.t0
        rate = (self.done - self.start_done) / el if el > 0 else float("nan")
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        print(f"[sweep] {self.done}/{self.total} runs, {rate:.0f} runs/s, ETA {eta:.0f} s",
              file=self.stream, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_sweep(cfg: SweepConfig, out_dir: str, *, force: bool = False, process_id: int = 0,
              num_processes: int = 1, n_devices: int | None = None, quiet: bool = False,
              stop=None):
    """Run (or resume) the sweep into out_dir. Returns (chunks run now, chunks total).

    stop(rows) -> bool, optional: called with each of this process's chunks' records, in chunk
    order, after the chunk is written, or read back for a chunk written before (a resume);
    True ends the sweep there (a claim's sequential rule). With every chunk already written
    nothing is run or read, and stop is not called. A resume that would add chunks under
    another build (`build`) is refused unless `force`, except where stop decides on the
    chunks written before the first missing one: such a sweep, like a whole one, needs
    nothing more."""
    import jax

    from .sweep import sweep_chunk_fn

    if force and num_processes > 1:
        raise ConfigError(f"--force with --num-processes {num_processes}: every process would "
                          "discard the others' chunks; remove the directory (or run one "
                          "process with --force) first")
    devices = jax.local_devices()
    if n_devices is not None and not 1 <= n_devices <= len(devices):
        raise ConfigError(f"--devices {n_devices}: must be in [1, {len(devices)}], the local "
                          "devices (the CLI makes one per core; more with XLA_FLAGS="
                          "--xla_force_host_platform_device_count=N)")
    n_dev = n_devices or len(devices)
    prepare_output(out_dir, cfg, force=force, n_devices=n_dev)
    total = cfg.total_runs
    n_chunks = math.ceil(total / cfg.chunk)
    mine = [c for c in range(n_chunks) if c % num_processes == process_id]
    todo = {c for c in mine if not os.path.exists(part_path(out_dir, c))}
    _check_parts(out_dir, [part_path(out_dir, c) for c in mine if c not in todo], cfg.digest())
    here = build(n_dev)
    build_id = build_digest(here)  # each part's stamp
    why = _check_build(out_dir, here) if todo else None  # a whole sweep adds nothing
    if why is not None and not force and stop is not None and _decided_before(
            out_dir, [c for c in mine if c < min(todo)], stop):
        return 0, n_chunks  # decided on its written chunks: it needs none of this build's
    if why is not None:
        if not force:
            raise ConfigError(
                f"{why}: resuming would mix two builds' numbers in one dataset (the same "
                "config gives the same bits under one build only). Finish the sweep under "
                "the build that started it, or pass --force to discard its parts and sweep "
                "it afresh (or into another directory); a whole sweep is reported and "
                "replayed under any build")
        # the manifest first: killed midway, the directory holds this build's manifest and
        # parts of another build, which the next resume refuses again
        atomic_bytes(os.path.join(out_dir, "manifest.json"), _manifest(cfg, n_dev))
        _discard_results(out_dir)
        _sweep_files(out_dir, cfg)
        todo = set(mine)
    done_runs = sum(min(cfg.chunk, total - c * cfg.chunk) for c in mine if c not in todo)
    my_total = sum(min(cfg.chunk, total - c * cfg.chunk) for c in mine)
    if not todo:
        return 0, n_chunks
    fn = None  # compiled at the first chunk to run (a resumed sequential sweep may need none)
    progress = None if quiet else _Progress(my_total, done_runs)
    ran = 0
    try:
        for c in mine:  # in chunk order: a resumed sequential sweep decides on the done ones too
            if c in todo:
                if fn is None:
                    fn, _ = sweep_chunk_fn(cfg, n_dev)
                idx = np.arange(c * cfg.chunk, min((c + 1) * cfg.chunk, total))
                rows = chunk_rows(cfg, idx, fn(idx))
                _write_part(part_path(out_dir, c), rows, cfg.digest(), n_dev, build_id)
                ran += 1
                if progress is not None:
                    progress.update(len(idx))
            elif stop is None:
                continue
            else:
                rows = _read_rows(out_dir, c)
            if stop is not None and stop(rows):
                return ran, n_chunks
    finally:
        if progress is not None:
            progress.close()
    return ran, n_chunks


def _read_rows(out_dir: str, c: int) -> dict:
    """Chunk c's records, read back from its part file."""
    import pyarrow.parquet as pq

    return table_columns(pq.read_table(part_path(out_dir, c)))


def _decided_before(out_dir: str, done: list, stop) -> bool:
    """Whether a sequential sweep's rule (`run_sweep`'s stop) decides on the written chunks
    `done`, read in chunk order: a decided sweep, rerun under another build, needs no chunk
    of that build, like a whole one."""
    return any(stop(_read_rows(out_dir, c)) for c in done)


def table_columns(table) -> dict:
    """A pyarrow Table's columns as numpy arrays (strings as object arrays), by name: the
    form of `chunk_rows`' records."""
    return {c: np.asarray(table[c].to_numpy(zero_copy_only=False)) for c in table.column_names}


def chunks_present(out_dir: str, cfg: SweepConfig) -> tuple[int, int]:
    """(chunks whose part file exists, chunks of the sweep)."""
    n_chunks = math.ceil(cfg.total_runs / cfg.chunk)
    return sum(os.path.exists(part_path(out_dir, c)) for c in range(n_chunks)), n_chunks


def all_parts_present(out_dir: str, cfg: SweepConfig) -> bool:
    have, n_chunks = chunks_present(out_dir, cfg)
    return have == n_chunks


def load_output_config(out_dir: str) -> SweepConfig:
    path = os.path.join(out_dir, "config.toml")
    if not os.path.exists(path):
        raise ConfigError(f"{out_dir!r} is not a sweep output directory (no config.toml)")
    digest = _manifest_digest(out_dir)
    if digest is None:  # as prepare_output reads it: a directory with no manifest holds no sweep
        raise ConfigError(f"{out_dir!r} is not a sweep output directory (no manifest.json, "
                          "which names the config its parts belong to: a copy without it, or "
                          "a sweep whose --force was interrupted); `quadhybrid sweep CONFIG "
                          "--out DIR --force` sweeps it afresh, discarding the parts there")
    cfg = load_config(path, swept=True)
    if digest != cfg.digest():
        keys = _differing((_read_manifest(out_dir) or {}).get("config"), cfg.normalized())
        if not keys:
            why = "a sweep run with command-line overrides before they were written into " \
                  "config.toml?"
        else:
            why = f"it differs in {', '.join(keys)}"
            if "results_version" in keys:
                why += (": swept by another version of quadhybrid, whose results this one does "
                        "not read; sweep it afresh with --force")
        raise ConfigError(f"{path}: not the config of the sweep in {out_dir!r} (its digest "
                          f"{cfg.digest()[:12]}..., the manifest's {digest[:12]}...: {why}); "
                          "the manifest's 'config' holds the swept values")
    return cfg
