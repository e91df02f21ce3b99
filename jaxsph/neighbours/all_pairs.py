"""Dense all-pairs 'search' for small N: every particle is a candidate of every other.

Memory and work are O(N^2); use it for N up to a few thousand and as the brute-force
reference the scalable searches are tested against.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsph.neighbours.base import NeighbourList, Search


def all_pairs() -> Search:
    """Search whose list holds all n candidates in every row (self masked by make_pairs)."""

    def allocate(position, radius=None, *, grow: float = 1.0):
        n = position.shape[0]
        idx = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (n, n))
        return NeighbourList(idx=idx, did_overflow=jnp.asarray(False),
                             reference_position=position,
                             cutoff=jnp.asarray(jnp.inf, position.dtype))

    def update(position, radius, nbrs):
        return nbrs.replace(reference_position=position)

    return Search("all_pairs", allocate, update)
