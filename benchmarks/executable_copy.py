"""Can a compiled one-device executable be copied to the other CPU devices? A probe.

    python benchmarks/executable_copy.py

Why it matters: on two devices a sweep chunk's compile includes XLA's SPMD partitioner
(profile_compile.py), though the chunk's rows need no communication. A way around it is to
compile the one-device program once and load a copy of its executable on every other device
(JAX's executable serialization, the mechanism of its persistent cache; private API). That
works only if a copy can also be made from an executable that was itself loaded from bytes,
which is what a program read from the persistent compilation cache is. Prints JSON lines
(machine first), one per case:

- `fresh`: a copy from a freshly compiled executable;
- `reloaded`: a copy from an executable deserialized once (as from the cache).

Each line says whether the copy ran (`ok`), whether it computed the same bits as the original,
and the error if it did not run. With jax/jaxlib 0.10.2 on CPU, `fresh` works and `reloaded`
fails at its first call ("NOT_FOUND: Function ... not found"): XLA's CPU client serializes a
deserialized executable without its kernels. benchmarks/HISTORY.md (session 14) has why
the sweep engine therefore keeps its `shard_map`.
"""

from __future__ import annotations

import argparse
import io
import os
import pickle
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def copy_to(compiled, device):
    """`compiled` (a one-device `jax.stages.Compiled`) loaded on `device` from its serialized
    executable, without compiling (as `jax.experimental.serialize_executable` round-trips
    one, with the device assignment and the shardings moved to `device`)."""
    import jax
    import numpy as np
    from jax._src.lib import xla_client as xc
    from jax.experimental import serialize_executable as se

    data, in_tree, out_tree = se.serialize(compiled)
    backend = device.client

    class Loader(pickle.Unpickler):
        def persistent_load(self, pid):
            if pid[0] == "exec":
                options = xc.CompileOptions()
                options.device_assignment = xc.DeviceAssignment.create(np.array([[device.id]]))
                return backend.deserialize_executable(pid[1], xc.DeviceList((device,)),
                                                      options)
            if pid[0] == "device":
                return device
            if pid[0] == "client":
                return backend
            raise pickle.UnpicklingError(f"unknown persistent id {pid[0]!r}")

    unloaded, args_info, no_kwargs = Loader(io.BytesIO(data)).load()
    return jax.stages.Compiled(unloaded.load(), [], in_tree.unflatten(args_info), out_tree,
                               no_kwargs=no_kwargs)


def main():
    argparse.ArgumentParser(  # no options: --help prints what the probe does
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args()
    from quadhybrid.devices import configure

    configure(2)
    import _common as c
    import jax
    import jax.numpy as jnp
    import numpy as np

    c.emit({"bench": "machine", **c.machine()})
    d0, d1 = jax.local_devices()[:2]

    def f(x):  # a few fused kernels
        y = jnp.sin(x) * 3 + jnp.cos(x * x)
        return jnp.cumsum(y) * jnp.exp(-x)

    x0 = jax.device_put(jnp.linspace(0.0, 1.0, 1000), d0)
    x1 = jax.device_put(x0, d1)
    first = jax.jit(f).lower(x0).compile()
    want = np.asarray(first(x0))
    sources = {"fresh": lambda: first, "reloaded": lambda: copy_to(first, d0)}
    for case, source in sources.items():
        row = {"bench": "executable_copy", "case": case}
        try:
            got = np.asarray(copy_to(source(), d1)(x1))
            row.update(ok=True, same_bits=bool((got == want).all()), error=None)
        except Exception as err:  # noqa: BLE001 -- the probe reports what failed
            row.update(ok=False, same_bits=None, error=f"{type(err).__name__}: {err}"[:300])
        c.emit(row)


if __name__ == "__main__":
    main()
