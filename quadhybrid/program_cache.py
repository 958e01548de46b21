"""Traced sweep programs kept on disk, so that a later process skips tracing them.

JAX's persistent compilation cache (turned on by the CLI: `cli._compile_cache`) saves XLA's
compile, but finding a program in it still takes tracing and lowering the program, since the
lowered module is its key: about half of a cached CLI sweep's time on a small CPU (the
take-off chunk's jaxpr holds ~23,000 equations). Here the lowered program itself is kept, as
a `jax.export.Exported` serialized to `<directory>/<name>-<digest>.jaxexport`; a later process
deserializes it (milliseconds) and calls it, and the call's compile is then read from JAX's
cache.

The digest covers everything the traced program depends on besides its caller's `key` (the
sweep's static config and device count: `sweep.sweep_chunk_fn`): the argument shapes and
dtypes, the source of every module of this package, the JAX, jaxlib and numpy versions, the
JAX settings that change tracing (64-bit mode, dtype promotion, matmul precision) and the
backend. So an edit of the package, an upgrade or another setting finds no stored program and
traces afresh; nothing stale is ever read. A file that cannot be read back (truncated,
another format) is noted on stderr and replaced. Files appear whole (`io.atomic_bytes`), so
processes sharing the directory never read half of one.

The store is process-wide, like JAX's cache: `set_directory(path)` (the CLI does it, beside
the compilation cache) or None (the default: nothing is stored, programs are exported in
memory only). The numerical core does no file I/O of its own; `exported` is its one hook.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys

__all__ = ["set_directory", "directory", "exported", "source_digest"]

_DIR: list[str | None] = [None]
_SOURCE: dict[str, str] = {}
FORMAT = 1  # of the file names and the digest's fields


def set_directory(path: str | None) -> None:
    """Keep exported programs in `path` (created on the first store), or nowhere (None)."""
    _DIR[0] = None if path is None else os.path.abspath(path)


def directory() -> str | None:
    return _DIR[0]


def source_digest(package_dir: str | None = None) -> str:
    """SHA-256 over the package's Python sources (relative path and bytes of every *.py file
    under `package_dir`, this package's directory by default), computed once per directory."""
    root = package_dir or os.path.dirname(os.path.abspath(__file__))
    if root not in _SOURCE:
        h = hashlib.sha256()
        for dirpath, dirnames, files in os.walk(root):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            for name in sorted(f for f in files if f.endswith(".py")):
                path = os.path.join(dirpath, name)
                h.update(os.path.relpath(path, root).encode() + b"\0")
                with open(path, "rb") as f:
                    h.update(hashlib.sha256(f.read()).digest())
        _SOURCE[root] = h.hexdigest()
    return _SOURCE[root]


def _specs(args):
    import jax

    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), args)


def _digest(name: str, key: str, args) -> str:
    import jax
    import jaxlib
    import numpy as np

    leaves, tree = jax.tree.flatten(_specs(args))
    fields = {
        "format": FORMAT, "name": name, "key": key, "tree": str(tree),
        "args": [[list(s.shape), str(s.dtype)] for s in leaves],
        "source": source_digest(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
        "numpy": np.__version__, "backend": jax.default_backend(),
        "x64": bool(jax.config.jax_enable_x64),
        "promotion": str(jax.config.jax_numpy_dtype_promotion),
        "matmul": str(jax.config.jax_default_matmul_precision),
    }
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr, flush=True)


def exported(fn, args, name: str, key: str):
    """`fn` (a jitted function) exported for arguments shaped like `args`: a
    `jax.export.Exported`, read from the store when it holds this program (no tracing),
    else traced, lowered and (with a store) saved. `name` names the file; `key` is what the
    program depends on besides the digest's fields (module docstring)."""
    from jax import export

    from .io import atomic_bytes

    where = _DIR[0]
    path = None
    if where is not None:
        path = os.path.join(where, f"{name}-{_digest(name, key, args)[:40]}.jaxexport")
        try:
            with open(path, "rb") as f:
                return export.deserialize(bytearray(f.read()))
        except FileNotFoundError:
            pass
        except Exception as err:  # noqa: BLE001 -- a cache: any unreadable file is a miss
            _note(f"{path}: not a stored program ({type(err).__name__}: {err}); "
                  "tracing it again")
    exp = export.export(fn)(*_specs(args))
    if path is not None:
        try:
            os.makedirs(where, mode=0o700, exist_ok=True)
            atomic_bytes(path, bytes(exp.serialize()))
        except (OSError, ImportError) as err:  # ImportError: flatbuffers, which it needs
            _note(f"{path}: cannot store the traced program ({err}); the next run traces it "
                  "again")
    return exp
