"""A helper of the tests that read traced programs."""

import jax
from jax.extend.core import jaxprs_in_params


def equations(fn, *args):
    """Every equation of fn's jaxpr, nested ones too (a fresh lambda: JAX's trace cache would
    return an earlier trace of the same function)."""
    return equations_of(jax.make_jaxpr(lambda *a: fn(*a))(*args).jaxpr)


def equations_of(jaxpr):
    """Every equation of a (closed) jaxpr, nested ones too."""
    todo = [getattr(jaxpr, "jaxpr", jaxpr)]
    while todo:
        for e in todo.pop().eqns:
            yield e
            todo += [getattr(j, "jaxpr", j) for j in jaxprs_in_params(e.params)]


def primitives(jaxpr) -> set:
    """The names of the primitives a jaxpr applies, nested ones too (not its text, where a
    variable may be named `sin`)."""
    return {e.primitive.name for e in equations_of(jaxpr)}
