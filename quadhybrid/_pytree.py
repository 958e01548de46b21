"""A frozen-dataclass PyTree decorator: array fields are leaves, `static()` fields are metadata."""

from __future__ import annotations

import dataclasses

import jax

__all__ = ["pytree_dataclass", "static"]


def static(default=dataclasses.MISSING):
    """A dataclass field that is part of the PyTree structure (hashable, not traced)."""
    return dataclasses.field(default=default, metadata={"static": True})


def pytree_dataclass(cls):
    """Make `cls` a frozen dataclass registered as a PyTree (diffrax / equinox style)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
