"""jax-md cell lists (`jax_md.partition.neighbor_list`, Dense format) for dim 2 and 3.

Suited to near-uniform h: one cutoff and one per-cell capacity for the whole box.
jax-md reuses the list until a particle moved half the skin (`dr_threshold`); its padded
rows are compacted into the flat pair list at every update.
Its cutoff is static, so a radius beyond it (h grew) or, in a free box, a particle
leaving the gridded extent sets `did_overflow` and the host re-allocates.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxsph.neighbours.base import NeighbourList, Search, compact, pair_capacity
from jaxsph.space import Box


def cell_list(box: Box, *, skin: float = 0.25, capacity_multiplier: float = 1.25,
              margin: float = 0.5) -> Search:
    """Cell-list search built on jax-md.

    Args:
      box: periodic box, or a free box whose extent is refitted at each allocation
        (the particles' bounding box grown by `margin` of its size on each side).
      skin: cutoff = radius * (1 + skin); jax-md's dr_threshold = radius * skin.
      capacity_multiplier: jax-md's head-room on cell and neighbour capacities.
    """
    # jax-md's package import costs ~10 s (it imports all of its modules): pay it
    # only when a cell list is actually asked for.
    from jax_md import partition
    from jax_md import space as md_space

    dim = len(box.lower)
    if dim not in (2, 3):
        raise ValueError(f"cell_list needs dim 2 or 3 (jax-md), got {dim}; "
                         "use neighbours='sorted_1d' in 1D")

    def allocate(position, radius, *, grow: float = 1.0):
        radius = float(np.max(radius))  # one cutoff for all: the largest radius
        p = np.asarray(position)
        if box.periodic:
            lower = np.asarray(box.lower, float)
            side = np.asarray(box.length, float)
            displacement, _ = md_space.periodic(side)
        else:
            lo, hi = p.min(0), p.max(0)
            size = np.maximum(hi - lo, 4 * radius)
            lower = lo - margin * size - radius
            side = size * (1 + 2 * margin) + 2 * radius
            displacement, _ = md_space.free()
        cutoff = radius * (1.0 + skin)
        if box.periodic and cutoff >= 0.5 * side.min():
            raise ValueError("interaction radius exceeds half the periodic box; enlarge the box")
        neighbour_fn = partition.neighbor_list(
            displacement, jnp.asarray(side), radius, dr_threshold=radius * skin,
            capacity_multiplier=capacity_multiplier * grow, format=partition.Dense)
        lower_arr = jnp.asarray(lower, position.dtype)
        inner = neighbour_fn.allocate(position - lower_arr)
        n = position.shape[0]
        capacity = pair_capacity(int(jnp.sum(inner.idx < n)), capacity_multiplier, grow=grow)
        i, j, count, full = compact(inner.idx, inner.idx < n, capacity)
        return NeighbourList(i=i, j=j, count=count,
                             did_overflow=jnp.asarray(inner.did_buffer_overflow) | full,
                             reference_position=position,
                             cutoff=jnp.asarray(radius, position.dtype),
                             inner=(inner, lower_arr, jnp.asarray(side, position.dtype)))

    def update(position, radius, nbrs):
        inner, lower_arr, side = nbrs.inner
        shifted = position - lower_arr
        inner = inner.update(shifted)
        n = position.shape[0]
        i, j, count, full = compact(inner.idx, inner.idx < n, nbrs.capacity)
        overflow = inner.did_buffer_overflow | full | (jnp.max(radius) > nbrs.cutoff)
        if not box.periodic:
            overflow = overflow | jnp.any((shifted < 0) | (shifted >= side))
        return nbrs.replace(i=i, j=j, count=count, inner=(inner, lower_arr, side),
                            reference_position=position,
                            did_overflow=nbrs.did_overflow | overflow)

    return Search("cell_list", allocate, update)
