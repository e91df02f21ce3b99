"""Boxes: `displacement_fn, shift_fn = periodic(lower, upper)` or `free()`.

Like `jax_md.space`, but a periodic box may start anywhere (shock tubes live on
[-1, 1)). Functions act on single [dim] vectors; vmap them over particles.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Box(NamedTuple):
    """Box geometry: `lower`, `upper` [dim] corners, `periodic` flag (static)."""

    lower: tuple
    upper: tuple
    periodic: bool

    @property
    def length(self) -> tuple:
        return tuple(u - lo for lo, u in zip(self.lower, self.upper))


def periodic(lower, upper):
    """Periodic box [lower, upper) per axis.

    Returns:
      displacement_fn(r_a, r_b) -> minimum-image r_a - r_b; shift_fn(r, dr) -> r + dr
      wrapped into the box.
    """
    lower_arr = jnp.atleast_1d(jnp.asarray(lower))
    length = jnp.atleast_1d(jnp.asarray(upper)) - lower_arr

    def displacement_fn(r_a, r_b):
        dr = r_a - r_b
        return dr - length.astype(dr.dtype) * jnp.round(dr / length.astype(dr.dtype))

    def shift_fn(r, dr):
        low, size = lower_arr.astype(r.dtype), length.astype(r.dtype)
        return low + jnp.mod(r + dr - low, size)

    return displacement_fn, shift_fn


def free():
    """Unbounded space: plain differences and sums."""

    def displacement_fn(r_a, r_b):
        return r_a - r_b

    def shift_fn(r, dr):
        return r + dr

    return displacement_fn, shift_fn


def from_box(box: Box):
    """displacement_fn, shift_fn for a `Box`."""
    return periodic(box.lower, box.upper) if box.periodic else free()
