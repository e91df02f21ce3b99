"""The neighbour-search contract shared by every search.

A search is a `Search(kind, allocate, update)` of pure functions:
  nbrs = search.allocate(position, radius, grow=1.0) # host side: sizes capacities
  nbrs = search.update(position, radius, nbrs)      # jit-able: fixed shapes
`radius` is the largest interaction radius the step needs (kernel support x max h).
Searches for variable h (`variable_h=True`, e.g. `tree`) also take `smoothing_length=h`
[n] and find exactly the pairs r < radius * max(h_i, h_j) / max(h) (plus skin).
Overflow of any capacity, or a radius beyond what the list was built for, sets the
sticky flag `nbrs.did_overflow`; the host then calls `allocate` again and redoes the
chunk (never a silently truncated list); `grow` > 1 widens the head-room on retries. `make_pairs` turns a list into `Pairs`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxsph.state import Pairs


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class NeighbourList:
    """Candidate partners in dense format.

    Attributes:
      idx: [n, k] int; row i holds candidates j of i, padded with n.
      did_overflow: [] bool, sticky: some capacity or the built radius was exceeded.
      reference_position: [n, dim] positions at the last rebuild.
      cutoff: [] radius (interaction radius + skin) the list was built for.
      inner: implementation data (e.g. a jax-md NeighborList), or None.
    """

    idx: jax.Array
    did_overflow: jax.Array
    reference_position: jax.Array
    cutoff: jax.Array
    inner: Any = None

    def replace(self, **changes) -> NeighbourList:
        return dataclasses.replace(self, **changes)

    @property
    def capacity(self) -> int:
        return self.idx.shape[1]


class Search(NamedTuple):
    """A neighbour search: `allocate(position, radius)` on the host, then
    `update(position, radius, nbrs)` inside jit.

    A search with `variable_h=True` (the tree) also takes `smoothing_length=` [n] in both
    calls and then uses per-particle radii R_i = radius * h_i / max(h); it finds every
    pair with r < max(R_i, R_j). Call it through `allocate_h` / `update_h`, which pass h
    only to searches that use it (the others use the uniform `radius`, a superset).
    """

    kind: str
    allocate: Callable[..., NeighbourList]
    update: Callable[..., NeighbourList]
    variable_h: bool = False

    def allocate_h(self, position, radius, smoothing_length=None, *,
                   grow: float = 1.0, previous: NeighbourList | None = None) -> NeighbourList:
        """Host: `allocate`, passing `smoothing_length` [n] when the search uses it, and
        `previous` (the list being replaced: capacities never shrink below it) to the
        searches that keep capacities monotone (those with variable_h)."""
        if self.variable_h:
            extra = {} if previous is None else {"previous": previous}
            if smoothing_length is not None:
                extra["smoothing_length"] = smoothing_length
            return self.allocate(position, radius, grow=grow, **extra)
        return self.allocate(position, radius, grow=grow)

    def update_h(self, position, radius, nbrs, smoothing_length=None) -> NeighbourList:
        """jit-able: `update`, passing `smoothing_length` [n] when the search uses it."""
        if self.variable_h and smoothing_length is not None:
            return self.update(position, radius, nbrs, smoothing_length=smoothing_length)
        return self.update(position, radius, nbrs)


def max_displacement(displacement_fn, position, reference):
    """max_i |position_i - reference_i| under the box's displacement: []."""
    dx = jax.vmap(displacement_fn)(position, reference)
    return jnp.sqrt(jnp.max(jnp.sum(dx * dx, axis=-1)))


def make_pairs(position, nbrs: NeighbourList, displacement_fn) -> Pairs:
    """Pair geometry for the candidates in `nbrs`.

    Args:
      position: [n, dim].
      nbrs: list with idx [n, k] (padding index n).
      displacement_fn: displacement(r_a, r_b) -> r_a - r_b for single [dim] vectors.
    Returns:
      Pairs with mask True for real partners j != i; r is 0 and has a finite gradient
      on padded slots and for coincident particles (double-where).
    """
    n = position.shape[0]
    j = nbrs.idx
    i = jnp.arange(n)[:, None]
    mask = (j < n) & (j != i)
    safe_j = jnp.where(mask, j, 0)
    x_j = position[safe_j]
    dx = jax.vmap(jax.vmap(displacement_fn, (None, 0)), (0, 0))(position, x_j)
    dx = jnp.where(mask[..., None], dx, 0.0)
    r2 = jnp.sum(dx * dx, axis=-1)
    positive = r2 > 0
    r = jnp.where(positive, jnp.sqrt(jnp.where(positive, r2, 1.0)), 0.0)
    return Pairs(j=safe_j, mask=mask, dx=dx, r=r)
