"""A helper of the tests that read traced programs."""

import jax
from jax.extend.core import jaxprs_in_params


def equations(fn, *args):
    """Every equation of fn's jaxpr, nested ones too (a fresh lambda: JAX's trace cache would
    return an earlier trace of the same function)."""
    todo = [jax.make_jaxpr(lambda *a: fn(*a))(*args).jaxpr]
    while todo:
        for e in todo.pop().eqns:
            yield e
            todo += [getattr(j, "jaxpr", j) for j in jaxprs_in_params(e.params)]
