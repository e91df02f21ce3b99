"""The neighbour-search contract shared by every search.

A search is a `Search(kind, allocate, update)` of pure functions:
  nbrs = search.allocate(position, radius, grow=1.0) # host side: sizes capacities
  nbrs = search.update(position, radius, nbrs)      # jit-able: fixed shapes
`radius` is the largest interaction radius the step needs (kernel support x max h).
Searches for variable h (`variable_h=True`, e.g. `tree`) also take `smoothing_length=h`
[n] and find exactly the pairs r < radius * max(h_i, h_j) / max(h) (plus skin).
Overflow of any capacity, or a radius beyond what the list was built for, sets the
sticky flag `nbrs.did_overflow`; the host then calls `allocate` again and redoes the
chunk (never a silently truncated list); `grow` > 1 widens the head-room on retries.
Every search returns the same layout: a flat list of directed pairs sorted by i
(`NeighbourList`), whose one capacity P follows the candidates found, not the widest
row. `make_pairs` turns a list into `Pairs`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxsph.arrays import norm2
from jaxsph.state import Pairs


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["i", "j", "count", "did_overflow", "reference_position",
                                "cutoff", "inner"],
                   meta_fields=["gather_capacity", "force_capacity"])
@dataclasses.dataclass(frozen=True)
class NeighbourList:
    """Candidate pairs as a flat list of directed pairs (i <- j), sorted by i.

    Every candidate pair appears in both directions; the capacity P is one global
    number (the candidates found at allocation plus head-room), so memory and work
    follow the real pairs whatever the spread of h.

    Attributes:
      i: [P] int32 receiving particle, ascending; padded slots hold n - 1.
      j: [P] int32 partner; padded slots hold n - 1.
      count: [] int32 number of real candidate pairs (slots 0 .. count - 1).
      did_overflow: [] bool, sticky: some capacity or the built radius was exceeded.
      reference_position: [n, dim] positions at the last rebuild.
      cutoff: [] radius (interaction radius + skin) the list was built for.
      inner: implementation data (e.g. a jax-md NeighborList), or None.
      gather_capacity, force_capacity: static slots of the two subsets a rates evaluation
        compacts the candidates into (`Model.evaluate`): pairs inside the gather radius for
        the density stage, pairs inside the kernel support for the forces; None: no
        compaction (the terms see every candidate). Set by `Model.allocate`.
    """

    i: jax.Array
    j: jax.Array
    count: jax.Array
    did_overflow: jax.Array
    reference_position: jax.Array
    cutoff: jax.Array
    inner: Any = None
    gather_capacity: int | None = None
    force_capacity: int | None = None

    def replace(self, **changes) -> NeighbourList:
        return dataclasses.replace(self, **changes)

    @property
    def capacity(self) -> int:
        """P, the number of pair slots."""
        return self.i.shape[0]


def like(new: NeighbourList, old: NeighbourList) -> NeighbourList:
    """`new` (a rebuilt list) with the static subset capacities of `old`, so that both
    branches of a rebuild-or-reuse `lax.cond` have one structure."""
    return dataclasses.replace(new, gather_capacity=old.gather_capacity,
                               force_capacity=old.force_capacity)


def compact(rows, keep, capacity: int):
    """Flat directed pairs from candidate rows.

    Args:
      rows: [n, k] int candidate partners of each particle.
      keep: [n, k] bool, True for a candidate to keep (j != i, within the radius).
      capacity: P, static number of pair slots.
    Returns:
      (i [P], j [P], count [], overflow []): pairs in row order (so i is sorted),
      padded with n - 1; overflow is True when more than P pairs were kept.
    """
    n, k = rows.shape
    flat = keep.reshape(-1)
    dest = jnp.cumsum(flat.astype(jnp.int32)) - 1
    count = dest[-1] + 1 if flat.shape[0] else jnp.asarray(0, jnp.int32)
    dest = jnp.where(flat & (dest < capacity), dest, capacity)
    source = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], (n, k)).reshape(-1)
    fill = jnp.full((capacity,), n - 1, jnp.int32)
    i = fill.at[dest].set(source, mode="drop")
    j = fill.at[dest].set(rows.reshape(-1).astype(jnp.int32), mode="drop")
    return i, j, count.astype(jnp.int32), count > capacity


CAPACITY_GROWTH = 1.25


def grown_capacity(count: int, headroom: float, old: int | None = None,
                   grow: float = 1.0) -> int:
    """Host: slots for `count` items with head-room `headroom` x `grow`, rounded up to a
    geometric bucket (powers of 2^(1/4)) and never below `old` (the capacity being
    replaced). A capacity that has to grow past `old` grows by at least CAPACITY_GROWTH
    beyond `headroom` (amortised, as a vector doubles): a count that keeps rising (pairs
    while a shock forms, tree node pairs while a cloud is shredded) then changes the static
    shapes, and recompiles the step, O(log) times in a run instead of at every
    re-allocation. `grow` is the run loop's extra head-room after an overflow (1.5 per
    retry); it replaces the amortised growth instead of compounding with it."""
    def bucket(want):
        want = max(1, math.ceil(want))
        return max(want, math.ceil(2.0 ** (math.ceil(4.0 * math.log2(want)) / 4.0)))

    want = count * headroom * grow
    if old:
        if want <= old:
            return int(old)
        return int(bucket(count * headroom * max(grow, CAPACITY_GROWTH)))
    return int(bucket(want))


def pair_capacity(count: int, headroom: float, previous=None, grow: float = 1.0) -> int:
    """Host: pair slots for `count` candidate pairs (`grown_capacity`), never below the
    capacity of `previous` (the list being replaced)."""
    return grown_capacity(count, headroom, None if previous is None else previous.capacity,
                          grow)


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


def invalidate(nbrs: NeighbourList) -> NeighbourList:
    """`nbrs` marked stale: its rows no longer hold the particles it was built for (a
    device's halo rows changed, jaxsph.distributed), so the next `update` rebuilds it at
    its capacities. Every search tests staleness as `~all(... <= built)`, which a NaN
    reference position fails."""
    return nbrs.replace(reference_position=jnp.full_like(nbrs.reference_position, jnp.nan))


def max_displacement(displacement_fn, position, reference):
    """max_i |position_i - reference_i| under the box's displacement: []."""
    dx = jax.vmap(displacement_fn)(position, reference)
    return jnp.sqrt(jnp.max(norm2(dx)))


def make_pairs(position, nbrs: NeighbourList, displacement_fn) -> Pairs:
    """Pair geometry for the candidates in `nbrs`.

    Args:
      position: [n, dim].
      nbrs: flat list (i, j [P], count).
      displacement_fn: displacement(r_a, r_b) -> r_a - r_b for single [dim] vectors.
    Returns:
      Pairs with mask True for real candidates j != i; r is 0 and has a finite gradient
      on padded slots and for coincident particles (double-where).
    """
    n = position.shape[0]
    i, j = nbrs.i, nbrs.j
    mask = (jnp.arange(i.shape[0]) < nbrs.count) & (i != j)
    dx = jax.vmap(displacement_fn)(position[i], position[j])
    dx = jnp.where(mask[:, None], dx, 0.0)
    r2 = norm2(dx)
    positive = r2 > 0
    r = jnp.where(positive, jnp.sqrt(jnp.where(positive, r2, 1.0)), 0.0)
    return Pairs(i=i, j=j, mask=mask, dx=dx, r=r, n=n)
