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
more than half of it. Rows with h = 0 are padding (a device's spare rows in a sharded
run, jaxsph.distributed): they sort last and are nobody's candidate.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.neighbours.base import (
    NeighbourList,
    Search,
    compact,
    grown_capacity,
    like,
    max_displacement,
    pair_capacity,
)
from jaxsph.space import Box, from_box


@functools.partial(jax.tree_util.register_dataclass, data_fields=[], meta_fields=["w"])
@dataclasses.dataclass(frozen=True)
class Window:
    """Static data of a sorted_1d list (`NeighbourList.inner`): w candidates per side."""

    w: int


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
      Search whose flat lists keep, of the 2 w window candidates of each particle, those
      with |x_ij| < max(R_i, R_j) (1 + skin); the window w is the search's own static
      capacity (`NeighbourList.inner`).
    """
    displacement_fn, _ = from_box(box)

    def window(position, radius, w):
        """Candidate rows [n, 2 w] (rank window), keep [n, 2 w] (|x_ij| < max(R_i, R_j)
        with the skin), the built cutoffs [n] and the window-overflow flag."""
        x = position[:, 0]
        n = x.shape[0]
        cutoff = jnp.broadcast_to(radius * (1.0 + skin), (n,)).astype(x.dtype)
        # Padding rows (radius 0: h = 0, a sharded run's) sort last and take no part.
        pad = ~(cutoff > 0)
        n_real = n - jnp.sum(pad)
        order = jnp.argsort(jnp.where(pad, jnp.inf, x))
        rank = jnp.zeros(n, dtype=order.dtype).at[order].set(jnp.arange(n, dtype=order.dtype))
        offsets = jnp.concatenate([jnp.arange(-w, 0), jnp.arange(1, w + 1)])
        edges = jnp.array([-(w + 1), w + 1])

        def lookup(rel):
            cand = rank[:, None] + rel[None, :]
            if box.periodic:
                return (order[cand % jnp.maximum(n_real, 1)],
                        jnp.broadcast_to(~pad[:, None], cand.shape))
            valid = (cand >= 0) & (cand < n_real) & ~pad[:, None]
            return jnp.where(valid, order[jnp.clip(cand, 0, n - 1)], n), valid

        def distance(j, valid):
            x_j = position[jnp.where(valid, j, 0)]
            return jnp.abs(jax.vmap(jax.vmap(displacement_fn, (None, 0)))(position, x_j)[..., 0])

        idx, valid = lookup(offsets)
        reach = jnp.maximum(cutoff[:, None], cutoff[jnp.where(valid, idx, 0)])
        keep = valid & (distance(idx, valid) < reach)
        edge_j, edge_valid = lookup(edges)
        overflow = jnp.any(edge_valid & (distance(edge_j, edge_valid) < cutoff[:, None]))
        return idx.astype(jnp.int32), keep, cutoff, overflow

    def build(position, radius, w, capacity):
        idx, keep, cutoff, overflow = window(position, radius, w)
        i, j, count, full = compact(idx, keep, capacity)
        return NeighbourList(i=i, j=j, count=count, did_overflow=overflow | full,
                             reference_position=position, cutoff=cutoff, inner=Window(w))

    def radii(radius, smoothing_length):
        if smoothing_length is None:
            return radius
        return radius * smoothing_length / jnp.max(smoothing_length)

    count_jit = jax.jit(lambda p, r, w: jnp.sum(window(p, r, w)[1]), static_argnums=2)
    build_jit = jax.jit(build, static_argnums=(2, 3))

    def allocate(position, radius, *, grow: float = 1.0, smoothing_length=None,
                 previous=None):
        """Host: a list with head-room `grow`; never narrower (window) or smaller (pair
        slots) than `previous` (a list this one replaces after an overflow), so that
        re-allocations stop recompiling."""
        n = position.shape[0]
        radius = np.broadcast_to(np.asarray(radii(radius, smoothing_length), np.float64), (n,))
        real = radius > 0          # h = 0 marks a padding row (see `window`)
        need = _one_sided_counts(np.asarray(position[:, 0])[real],
                                 radius[real] * (1.0 + skin), box)
        # The window is a static capacity like the pair slots: bucketed and grown
        # geometrically (`grown_capacity`), so a need that keeps rising (a rarefaction's
        # near-vacuum particles reaching into the dense gas) recompiles the step O(log)
        # times; + 1 for the (w + 1)-th rank the overflow test looks at.
        old = None if previous is None else previous.inner.w - 1
        w = grown_capacity(max(need, 1), capacity_multiplier, old, grow) + 1
        if 2 * (w + 1) >= int(real.sum()):
            raise ValueError(
                f"sorted_1d needs a window of {w} particles on each side but there are only "
                f"{int(real.sum())} particles; use neighbours='all_pairs' for a system this "
                "small")
        if box.periodic and radius.max() * (1.0 + skin) >= 0.5 * (box.upper[0] - box.lower[0]):
            raise ValueError("interaction radius exceeds half the periodic box; enlarge the box")
        radius = jnp.asarray(radius, position.dtype)
        count = int(count_jit(position, radius, w))
        capacity = pair_capacity(count, capacity_multiplier, previous, grow)
        return build_jit(position, radius, w, capacity)

    def update(position, radius, nbrs, smoothing_length=None):
        radius = radii(radius, smoothing_length)
        moved = max_displacement(displacement_fn, position, nbrs.reference_position)
        stale = ~jnp.all(radius + 2.0 * moved <= nbrs.cutoff)   # NaN -> rebuild
        new = jax.lax.cond(stale, lambda: like(build(position, radius, nbrs.inner.w,
                                                     nbrs.capacity), nbrs), lambda: nbrs)
        return new.replace(did_overflow=nbrs.did_overflow | new.did_overflow)

    return Search("sorted_1d", allocate, update, variable_h=True)
