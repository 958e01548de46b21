"""Traced sweep programs kept on disk, so that a later process skips tracing them.

JAX's persistent compilation cache (turned on by the CLI: `cli._compile_cache`) saves XLA's
compile, but finding a program in it still takes tracing and lowering the program, since the
lowered module is its key: about half of a cached CLI sweep's time on a small CPU (the
take-off chunk's jaxpr holds ~23,000 equations). Here the lowered program itself is kept, as
a `jax.export.Exported` serialized to `<directory>/<name>-<digest>.jaxexport`; a later process
deserializes it (milliseconds) and calls it, and the call's compile is then read from JAX's
cache.

The digest covers everything the traced program depends on besides its caller's `key` (the
sweep's static config and device count: `sweep.sweep_chunk_fn`; the static config of a
sweep's single-run program: `sweep.run_curves`): the argument shapes and
dtypes, the source of every module of this package (read when the package is imported; a
program traced after the files changed on disk is not stored), the
JAX, jaxlib and numpy versions, the backend and `trace_settings()`: the settings that change
what is traced (the trigonometry choice of `trig`; JAX's 64-bit mode, dtype promotion,
matmul precision, PRNG implementation and partitioning, seed offset, partitioner). So an
edit of the package, an upgrade or another setting finds no stored program and traces
afresh. A file that cannot be read back (truncated, another format) is replaced, with a
warning (`ProgramCacheWarning`; under `-W error` an error); `sweep` also replaces one whose
program then fails to lower or compile here (`exported(..., fresh=True)`). Files appear whole
(`io.atomic_bytes`), so processes sharing the directory never read half of one. Nothing is
ever deleted: a new digest adds a file; remove the directory to reclaim its space.

The store is process-wide, like JAX's compilation cache: `set_directory(path)` (the CLI does
it, beside the compilation cache) or None (the default: nothing is stored, programs are
exported in memory only). This is the one way the numerical core touches files.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import warnings

__all__ = ["set_directory", "directory", "exported", "source_digest", "trace_settings",
           "build_fields", "ProgramCacheWarning"]

_DIR: list[str | None] = [None]
_SOURCE: dict[str, str] = {}
_PACKAGE = os.path.dirname(os.path.abspath(__file__))
FORMAT = 2  # of the file names and the digest's fields
#: JAX settings that change a trace, besides those JAX itself lists as its trace context
#: (`_jax_settings`); a JAX without one of them skips it.
_JAX_SETTINGS = ("jax_enable_x64", "jax_numpy_dtype_promotion", "jax_default_matmul_precision",
                 "jax_default_prng_impl", "jax_threefry_partitionable", "jax_random_seed_offset",
                 "jax_use_shardy_partitioner", "jax_enable_custom_prng")


class ProgramCacheWarning(UserWarning):
    """A stored program could not be read back or stored (the run goes on, tracing it)."""


def _warn(text: str) -> None:
    warnings.warn(text, ProgramCacheWarning, stacklevel=3)


def set_directory(path: str | None) -> None:
    """Keep exported programs in `path` (created on the first store), or nowhere (None).
    The package's source digest is the one taken when quadhybrid was imported (its
    `__init__` does it before importing any module of its own); without the sources (no *.py
    files) nothing is stored."""
    if path is not None and source_digest() is None:
        _warn("quadhybrid's Python sources are not on disk: traced programs are not stored")
        path = None
    _DIR[0] = None if path is None else os.path.abspath(path)


def directory() -> str | None:
    return _DIR[0]


def source_digest(package_dir: str | None = None) -> str | None:
    """SHA-256 over the package's Python sources (relative path and bytes of every *.py file
    under `package_dir`, this package's directory by default), computed once per directory;
    None if it holds none."""
    root = package_dir or _PACKAGE
    if root not in _SOURCE:
        _SOURCE[root] = _read_digest(root)
    return _SOURCE[root]


def _read_digest(root: str) -> str | None:
    """`source_digest` of the files as they are on disk now (not memoized)."""
    h, n = hashlib.sha256(), 0
    for dirpath, dirnames, files in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
        for name in sorted(f for f in files if f.endswith(".py")):
            path = os.path.join(dirpath, name)
            h.update(os.path.relpath(path, root).encode() + b"\0")
            with open(path, "rb") as f:
                h.update(hashlib.sha256(f.read()).digest())
            n += 1
    return h.hexdigest() if n else None


@functools.cache
def _jax_settings() -> tuple[str, ...]:
    """_JAX_SETTINGS and the flags of JAX's trace context (the settings its own trace caches
    are keyed by; a private list, so read defensively), those this JAX has, sorted."""
    import jax

    names = set(_JAX_SETTINGS)
    try:
        from jax._src import config as jax_config

        names.update(jax_config.trace_context_names())
    except Exception:  # noqa: BLE001 -- private: missing, or unsupported by this jaxlib
        pass
    return tuple(sorted(n for n in names if n in jax.config.values))


def trace_settings() -> tuple:
    """((name, value), ...): the process's settings that change what a trace computes:
    trig's choice of functions and JAX's settings (`_jax_settings`, whose names are read
    once: they are fixed in a process; their values are read on every call)."""
    import jax

    from . import trig

    return (("trig_library", trig.using_library()),
            *((k, str(jax.config.values[k])) for k in _jax_settings()))


def _specs(args):
    import jax

    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), args)


def build_fields() -> dict:
    """What a traced program depends on besides its own arguments and static key: the
    package's source digest, the JAX, jaxlib and numpy versions, the backend and
    `trace_settings()` (JSON-ready). `runner` stamps a sweep's parts with them too."""
    import jax
    import jaxlib
    import numpy as np

    return {"source": source_digest(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "numpy": np.__version__, "backend": jax.default_backend(),
            "settings": [list(kv) for kv in trace_settings()]}


def _digest(name: str, key: str, args) -> str:
    import jax

    leaves, tree = jax.tree.flatten(_specs(args))
    fields = {
        "format": FORMAT, "name": name, "key": key, "tree": str(tree),
        "args": [[list(s.shape), str(s.dtype)] for s in leaves], **build_fields(),
    }
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()


def exported(fn, args, name: str, key: str, fresh: bool = False):
    """(exp, stored): `fn` (a jitted function) exported for arguments shaped like `args`,
    a `jax.export.Exported`, and whether it was read from the store (then not traced here).
    Otherwise (no store, no such program, an unreadable file, or `fresh`) it is traced and
    lowered, and with a store saved. `name` names the file; `key` is what the program depends
    on besides the digest's fields (module docstring)."""
    from jax import export

    from .io import atomic_bytes

    where = _DIR[0]
    path = None
    if where is not None:
        path = os.path.join(where, f"{name}-{_digest(name, key, args)[:40]}.jaxexport")
        try:
            if not fresh:
                with open(path, "rb") as f:
                    return export.deserialize(bytearray(f.read())), True
        except FileNotFoundError:
            pass
        except Exception as err:  # noqa: BLE001 -- a cache: any unreadable file is a miss
            _warn(f"{path}: not a stored program ({type(err).__name__}: {err}); tracing it "
                  "again")
    exp = export.export(fn)(*_specs(args))
    if path is not None and _read_digest(_PACKAGE) != source_digest():
        _warn(f"quadhybrid's sources changed on disk since this process imported them: the "
              f"program traced now is not stored ({path} would name the files' old digest)")
        path = None
    if path is not None:
        try:
            os.makedirs(where, mode=0o700, exist_ok=True)
            atomic_bytes(path, bytes(exp.serialize()))
        except Exception as err:  # noqa: BLE001 -- a cache: the run goes on without it
            _warn(f"{path}: cannot store the traced program ({type(err).__name__}: {err}); "
                  "the next run traces it again")
    return exp, False


# The package's digest, taken when it is imported (quadhybrid/__init__ imports this module
# before any other of its own), so that it describes the code the process runs.
source_digest()
