"""Scalable 1D search: sort positions, take a fixed window of ranks on each side.

jax-md's cell list refuses 1D. In 1D the particles of rank p - w .. p + w (sorted by x)
hold every partner of the particle of rank p once w exceeds the largest one-sided
neighbour count. Cost: one argsort per rebuild, O(N log N); memory O(N w).

Radii are per particle when `smoothing_length` is given (variable h; R_i = radius h_i /
max h, the contract of `base.Search.variable_h`): the window must hold every j with
|x_ij| < max(R_i, R_j). Rank distance is symmetric, so it suffices that each particle's
own gather range R_i fits in its window: then a j that reaches i (|x_ij| < R_j) holds i
in its window, and i holds j. The (w+1)-th particle on either side lying inside R_i
raises `did_overflow`; w is sized by the densest gather count, not by the largest h.
A skin (fraction of each radius) lets the list be reused until some particle moved
more than half of it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.neighbours.base import NeighbourList, Search, max_displacement
from jaxsph.space import Box, from_box


def _one_sided_counts(x, cutoff, box: Box):
    """Host: max over particles of the neighbour count within its cutoff on either side."""
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x)
    x = x[order]
    cutoff = np.broadcast_to(np.asarray(cutoff, np.float64), x.shape)[order]
    n = x.size
    if box.periodic:
        length = box.upper[0] - box.lower[0]
        ext = np.concatenate([x - length, x, x + length])
        left = n + np.arange(n) - np.searchsorted(ext, x - cutoff, side="right")
        right = np.searchsorted(ext, x + cutoff, side="left") - (n + np.arange(n)) - 1
    else:
        left = np.arange(n) - np.searchsorted(x, x - cutoff, side="right")
        right = np.searchsorted(x, x + cutoff, side="left") - np.arange(n) - 1
    return int(max(left.max(initial=0), right.max(initial=0)))


def sorted_1d(box: Box, *, skin: float = 0.25, capacity_multiplier: float = 1.25) -> Search:
    """Sorted-window neighbour search for dim = 1.

    Args:
      box: the domain (periodic or free).
      skin: the list is built for radius * (1 + skin) and reused while valid.
      capacity_multiplier: head-room on the window width at allocation.
    Returns:
      Search with lists of shape [n, 2 w] (w candidates on each side).
    """
    displacement_fn, _ = from_box(box)

    def build(position, radius, w):
        x = position[:, 0]
        n = x.shape[0]
        cutoff = jnp.broadcast_to(radius * (1.0 + skin), (n,)).astype(x.dtype)
        order = jnp.argsort(x)
        rank = jnp.zeros(n, dtype=order.dtype).at[order].set(jnp.arange(n, dtype=order.dtype))
        offsets = jnp.concatenate([jnp.arange(-w, 0), jnp.arange(1, w + 1)])
        edges = jnp.array([-(w + 1), w + 1])

        def lookup(rel):
            cand = rank[:, None] + rel[None, :]
            if box.periodic:
                return order[cand % n], jnp.ones(cand.shape, bool)
            valid = (cand >= 0) & (cand < n)
            return jnp.where(valid, order[jnp.clip(cand, 0, n - 1)], n), valid

        idx, _ = lookup(offsets)
        edge_j, edge_valid = lookup(edges)
        x_edge = position[jnp.where(edge_valid, edge_j, 0)]
        d = jax.vmap(jax.vmap(displacement_fn, (None, 0)))(position, x_edge)[..., 0]
        overflow = jnp.any(edge_valid & (jnp.abs(d) < cutoff[:, None]))
        return NeighbourList(idx=idx.astype(jnp.int32), did_overflow=overflow,
                             reference_position=position, cutoff=cutoff)

    def radii(radius, smoothing_length):
        if smoothing_length is None:
            return radius
        return radius * smoothing_length / jnp.max(smoothing_length)

    def allocate(position, radius, *, grow: float = 1.0, smoothing_length=None,
                 previous=None):
        """Host: a list with head-room `grow`; never narrower than `previous` (a list this
        one replaces after an overflow), so that re-allocations stop recompiling."""
        n = position.shape[0]
        radius = np.broadcast_to(np.asarray(radii(radius, smoothing_length), np.float64), (n,))
        need = _one_sided_counts(position[:, 0], radius * (1.0 + skin), box)
        w = max(1, math.ceil(need * capacity_multiplier * grow) + 1)
        if previous is not None:
            w = max(w, previous.capacity // 2)
        if 2 * (w + 1) >= n:
            raise ValueError(
                f"sorted_1d needs a window of {w} particles on each side but there are only "
                f"{n} particles; use neighbours='all_pairs' for a system this small")
        if box.periodic and radius.max() * (1.0 + skin) >= 0.5 * (box.upper[0] - box.lower[0]):
            raise ValueError("interaction radius exceeds half the periodic box; enlarge the box")
        return jax.jit(build, static_argnums=2)(position, jnp.asarray(radius, position.dtype), w)

    def update(position, radius, nbrs, smoothing_length=None):
        radius = radii(radius, smoothing_length)
        w = nbrs.idx.shape[1] // 2
        moved = max_displacement(displacement_fn, position, nbrs.reference_position)
        stale = ~jnp.all(radius + 2.0 * moved <= nbrs.cutoff)   # NaN -> rebuild
        new = jax.lax.cond(stale, lambda: build(position, radius, w), lambda: nbrs)
        return new.replace(did_overflow=nbrs.did_overflow | new.did_overflow)

    return Search("sorted_1d", allocate, update, variable_h=True)
