"""Neighbour search for strongly varying h in 2D/3D: a Morton-ordered block tree.

Particles are sorted along a Morton (Z-order) curve and cut into leaf blocks of
`block_size` consecutive particles; pairs of blocks form a binary tree (node c of level l
holds leaves c 2^(L-l) .. (c+1) 2^(L-l) - 1), each node with its bounding box and the
largest search radius R_i = radius * h_i / max(h) of its particles. A breadth-first
dual-tree walk keeps the node pairs whose box distance is below max(R_A, R_B), so both
gather (r < R_i) and scatter (r < R_j) partners are found; the surviving leaf pairs give
each block its candidate blocks, and a dense distance test writes the pairs found into
one flat list of directed pairs (capacity P = the pairs found plus head-room). Work and
memory are O(pairs) (plus the O(N log N) sort) whatever the spread of h: a particle with
160 partners costs 160 slots, whatever the widest row; all capacities are fixed at
`allocate` on the host and their overflow sets `did_overflow`. Rows with h = 0 are padding
(a device's spare rows in a sharded run, jaxsph.distributed): they sort last and take no
part in any pair.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.arrays import norm2
from jaxsph.neighbours.base import (
    NeighbourList,
    Search,
    grown_capacity,
    like,
    max_displacement,
    pair_capacity,
)
from jaxsph.space import Box, from_box


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["reference_radius"],
                   meta_fields=["level_capacity", "block_size", "levels", "chunk"])
@dataclasses.dataclass(frozen=True)
class TreeData:
    """Implementation data of a tree list (`NeighbourList.inner`).

    Attributes:
      reference_radius: [n] per-particle radius (skin included) the list was built for.
      level_capacity: static tuple, node pairs kept at each visited level (see schedule).
      block_size: static, particles per leaf block.
      levels: static L, the tree has 2^L leaf blocks.
      chunk: static, leaf block pairs tested per step of the dense stage.
    """

    reference_radius: jax.Array
    level_capacity: tuple
    block_size: int
    levels: int
    chunk: int


def _spread_bits(q, dim):
    """Interleave the low bits of q (uint32) with dim - 1 zero bits between them."""
    if dim == 3:
        q = q & jnp.uint32(0x3FF)
        q = (q | (q << 16)) & jnp.uint32(0x030000FF)
        q = (q | (q << 8)) & jnp.uint32(0x0300F00F)
        q = (q | (q << 4)) & jnp.uint32(0x030C30C3)
        q = (q | (q << 2)) & jnp.uint32(0x09249249)
    else:
        q = q & jnp.uint32(0xFFFF)
        q = (q | (q << 8)) & jnp.uint32(0x00FF00FF)
        q = (q | (q << 4)) & jnp.uint32(0x0F0F0F0F)
        q = (q | (q << 2)) & jnp.uint32(0x33333333)
        q = (q | (q << 1)) & jnp.uint32(0x55555555)
    return q


def morton_code(position, lower, length, bits):
    """Z-order codes [n] uint32 of `position` [n, dim] on a 2^bits grid per axis of the box
    (lower, length [dim]); positions outside are clipped (this affects order, not results)."""
    dim = position.shape[1]
    u = jnp.clip((position - lower) / length, 0.0, 1.0)
    q = jnp.minimum(jnp.floor(u * 2**bits), 2**bits - 1).astype(jnp.uint32)
    code = jnp.zeros(position.shape[0], jnp.uint32)
    for d in range(dim):
        code = code | (_spread_bits(q[:, d], dim) << d)
    return code


def tree(box: Box, *, skin: float = 0.2, capacity_multiplier: float = 1.25,
         block_size: int = 16, leaf_cell: float = 2.0) -> Search:
    """Block-tree neighbour search for dim 2 or 3, periodic or free.

    Args:
      box: the domain. A periodic box needs particles inside [lower, upper); a free box
        is refitted to the particles at every rebuild (nothing can leave it).
      skin: per-particle radii are built as R_i (1 + skin) and the list is reused while
        every R_i + 2 max|x - x_ref| stays below its built radius.
      capacity_multiplier: head-room on every capacity at allocation.
      block_size: B, particles per leaf block (the dense stage tests B x B tiles).
      leaf_cell: leaves are cut inside octree cells of at most leaf_cell * B particles.
    Returns:
      Search("tree", allocate, update); lists hold, for each i, every j with
      |x_i - x_j| < max(R_i, R_j) (skin included), R_i = radius h_i / max(h)
      (R_i = radius when smoothing_length is None).
    """
    dim = len(box.lower)
    if dim not in (2, 3):
        raise ValueError(f"tree needs dim 2 or 3, got {dim}; use neighbours='sorted_1d' in 1D")
    if block_size < 1 or block_size & (block_size - 1):
        raise ValueError(f"block_size must be a power of two >= 1, got {block_size}")
    if skin < 0:
        raise ValueError(f"skin must be >= 0, got {skin}")
    displacement_fn, _ = from_box(box)
    B = int(block_size)

    def per_particle_radius(position, radius, smoothing_length):
        radius = jnp.asarray(radius, position.dtype)
        if smoothing_length is None:
            return jnp.broadcast_to(radius, position.shape[:1])
        h = jnp.asarray(smoothing_length, position.dtype)
        return radius * h / jnp.max(h)

    bits = 10 if dim == 3 else 15
    threshold = int(leaf_cell * B)

    def leaf_slots(position, pad=None):
        """Morton sort and leaf assignment.

        A leaf is a run of at most B consecutive particles inside one octree (quadtree)
        cell holding at most `leaf_cell * B` particles, so that no leaf straddles a jump of
        the Z-curve between distant cells. Returns order [n] (Morton order), slot [n]
        (leaf * B + place in leaf, in sorted order) and the number of leaves [].
        """
        n = position.shape[0]
        pad = jnp.zeros(n, bool) if pad is None else pad
        if box.periodic:
            lower = jnp.asarray(box.lower, position.dtype)
            length = jnp.asarray(box.length, position.dtype)
        else:
            lower = jnp.min(jnp.where(pad[:, None], jnp.inf, position), axis=0)
            length = jnp.maximum(jnp.max(jnp.where(pad[:, None], -jnp.inf, position), axis=0)
                                 - lower, jnp.finfo(position.dtype).tiny)
        # Padding rows (radius 0) sort last, into leaves of their own.
        code = jnp.where(pad, jnp.uint32(0xFFFFFFFF), morton_code(position, lower, length, bits))
        order = jnp.argsort(code).astype(jnp.int32)
        code = code[order]
        rank = jnp.arange(n, dtype=jnp.int32)
        start = jnp.zeros(n, jnp.int32)
        found = jnp.zeros(n, bool)
        for level in range(bits + 1):
            shift = dim * (bits - level)
            prefix = code >> shift
            first = jnp.searchsorted(code, prefix << shift, side="left").astype(jnp.int32)
            last = jnp.searchsorted(code, ((prefix + 1) << shift) - 1, side="right")
            take = ~found & (last - first <= threshold)
            start = jnp.where(take, first, start)
            found = found | take
        start = jnp.where(found, start, first)   # more than `threshold` coincident codes
        place = rank - start
        leaf = jnp.cumsum(place % B == 0) - 1
        return order, (leaf * B + place % B).astype(jnp.int32), leaf[-1] + 1

    def schedule(levels):
        """Tree levels the walk visits: it starts with all node pairs of a level l0 with
        at most 4096 pairs and descends `dim` binary levels (2^dim children) at a time."""
        l0 = levels % dim
        while l0 + dim <= levels and 4 ** (l0 + dim) <= 4096:
            l0 += dim
        return tuple(range(l0, levels + 1, dim))

    def node_levels(pos_s, rad_s, real, levels, xp):
        """{l: (lo, hi [2^l, dim], rmax, valid [2^l])} for the visited levels, from the
        slots (xp = numpy on the host, jax.numpy inside jit)."""
        lo = xp.where(real[:, None], pos_s, np.inf).reshape(2**levels, -1, dim).min(1)
        hi = xp.where(real[:, None], pos_s, -np.inf).reshape(2**levels, -1, dim).max(1)
        rmax = rad_s.reshape(2**levels, -1).max(1)
        valid = real.reshape(2**levels, -1).any(1)
        out = {}
        for lev in schedule(levels):
            group = 2 ** (levels - lev)
            v = valid.reshape(-1, group).any(1)
            out[lev] = (xp.where(v[:, None], lo.reshape(-1, group, dim).min(1), 0.0),
                        xp.where(v[:, None], hi.reshape(-1, group, dim).max(1), 0.0),
                        rmax.reshape(-1, group).max(1), v)
        return out

    def nodes(position, built_radius, levels):
        """Leaf slots and node boxes of the 2^levels-leaf tree.

        Returns slot_index [n_slots] (original index in each slot, n if empty), pos_s,
        rad_s [n_slots] (slot positions, built radii), real [n_slots], a list of levels
        0 .. L of (lo, hi [2^l, dim], rmax, valid [2^l]) and the leaf overflow flag.
        """
        n = position.shape[0]
        n_slots = (2**levels) * B
        order, slot, n_leaves = leaf_slots(position, ~(built_radius > 0))
        slot_index = jnp.full((n_slots,), n, jnp.int32).at[slot].set(order, mode="drop")
        real = slot_index < n
        safe = jnp.where(real, slot_index, 0)
        real = real & (built_radius[safe] > 0)
        pos_s = position[safe]
        rad_s = jnp.where(real, built_radius[safe], 0.0)
        tree_levels = node_levels(pos_s, rad_s, real, levels, jnp)
        return slot_index, pos_s, rad_s, real, tree_levels, n_leaves > 2**levels

    period = None if not box.periodic else np.asarray(box.length)

    def test(a, b, level_nodes, xp):
        """Do nodes a, b [m] (maybe) interact: box distance < max of their radii."""
        lo, hi, rmax, valid = level_nodes
        lo_a, hi_a, lo_b, hi_b = lo[a], hi[a], lo[b], hi[b]
        if period is None:
            gap = xp.maximum(0.0, xp.maximum(lo_b - hi_a, lo_a - hi_b))
        else:   # minimum image of the centres: a lower bound of every image's distance
            per = xp.asarray(period, lo.dtype)
            d = 0.5 * (lo_a + hi_a) - 0.5 * (lo_b + hi_b)
            d = d - per * xp.round(d / per)
            gap = xp.maximum(0.0, xp.abs(d) - 0.5 * (hi_a - lo_a) - 0.5 * (hi_b - lo_b))
        gap2 = norm2(gap)
        reach = xp.maximum(rmax[a], rmax[b])
        return valid[a] & valid[b] & (gap2 < reach * reach)

    def first_pairs(l0, xp):
        a, b = xp.meshgrid(xp.arange(2**l0, dtype=np.int32), xp.arange(2**l0, dtype=np.int32),
                           indexing="ij")
        return a.reshape(-1), b.reshape(-1)

    def children(a, b, steps, xp):
        """All 4^steps child pairs of node pairs a, b [m], `steps` levels down: [m 4^steps]."""
        c = xp.arange(2**steps, dtype=np.int32)
        ca = (a[:, None, None] * 2**steps + c[None, :, None])
        cb = (b[:, None, None] * 2**steps + c[None, None, :])
        shape = (a.shape[0], 2**steps, 2**steps)
        return xp.broadcast_to(ca, shape).reshape(-1), xp.broadcast_to(cb, shape).reshape(-1)

    def walk(tree_levels, level_capacity):
        """Leaf block pairs sorted by (a, b): a, b [m] (invalid ones last with a = 2^L), and
        the overflow flag, at static capacities. One sort per level both compacts the
        kept pairs and orders them."""
        visit = sorted(tree_levels)
        overflow = jnp.asarray(False)
        a, b = first_pairs(visit[0], jnp)
        pair_valid = jnp.ones(a.shape, bool)
        for step, lev in enumerate(visit):
            if step:
                a, b = children(a, b, lev - visit[step - 1], jnp)
                pair_valid = jnp.repeat(pair_valid, 4 ** (lev - visit[step - 1]))
            keep = pair_valid & test(a, b, tree_levels[lev], jnp)
            cap = level_capacity[step]
            n_nodes = 2**lev
            a, b = jax.lax.sort((jnp.where(keep, a, n_nodes), b), num_keys=2)
            if a.shape[0] < cap:
                a = jnp.concatenate([a, jnp.full((cap - a.shape[0],), n_nodes, a.dtype)])
                b = jnp.concatenate([b, jnp.zeros((cap - b.shape[0],), b.dtype)])
            overflow = overflow | (jnp.sum(keep) > cap)
            a, b = a[:cap], b[:cap]
            pair_valid = a < n_nodes
            a = jnp.where(pair_valid, a, 0)
        return jnp.where(pair_valid, a, 2 ** visit[-1]).astype(jnp.int32), b, overflow

    def measure_walk(tree_levels):
        """Host (numpy): exact leaf block pairs [m, 2] and the pair count at each level."""
        visit = sorted(tree_levels)
        a, b = first_pairs(visit[0], np)
        counts = []
        for step, lev in enumerate(visit):
            if step:
                a, b = children(a, b, lev - visit[step - 1], np)
            keep = test(a, b, tree_levels[lev], np)
            a, b = a[keep], b[keep]
            counts.append(int(a.shape[0]))
        return np.stack([a, b], axis=1), counts

    def tiles(pos_s, rad_s, real, a, b):
        """Tests of block pairs (a, b) [c]: keep [c, B, B], sorted indices i, j [c, B]."""
        n_blocks = pos_s.shape[0] // B
        ok = a < n_blocks
        slots = jnp.arange(B, dtype=jnp.int32)
        i_idx = jnp.where(ok, a, 0)[:, None] * B + slots
        j_idx = jnp.where(ok, b, 0)[:, None] * B + slots
        dx = jax.vmap(jax.vmap(jax.vmap(displacement_fn, (None, 0)), (0, None)))(
            pos_s[i_idx], pos_s[j_idx])
        r2 = norm2(dx)
        reach = jnp.maximum(rad_s[i_idx][:, :, None], rad_s[j_idx][:, None, :])
        keep = (ok[:, None, None] & real[i_idx][:, :, None] & real[j_idx][:, None, :]
                & (r2 < reach * reach) & (i_idx[:, :, None] != j_idx[:, None, :]))
        return keep, i_idx, j_idx

    def tile_counts(pos_s, rad_s, real, a, b, chunk):
        """Partners of each particle of block a inside block b: [m, B]."""
        def one(ab):
            return jnp.sum(tiles(pos_s, rad_s, real, ab[0], ab[1])[0], axis=-1)
        counts = jax.lax.map(one, (a.reshape(-1, chunk), b.reshape(-1, chunk)))
        return counts.reshape(a.shape[0], B)

    def row_offsets(pos_s, rad_s, real, a, b, chunk):
        """First slot of each tile in its rows, [m, B], and partner counts [n_slots]."""
        n_blocks = pos_s.shape[0] // B
        counts = tile_counts(pos_s, rad_s, real, a, b, chunk)
        # Pairs are sorted by a, so a tile's first slot in row i is the number of partners
        # in i's earlier tiles: an exclusive cumsum restarted at each block's first pair.
        before = jnp.cumsum(counts, axis=0) - counts
        offset = before - before[jnp.searchsorted(a, a, side="left")]
        total = jax.ops.segment_sum(counts, a, num_segments=n_blocks + 1)[:n_blocks]
        return offset, total.reshape(-1)

    def scatter_pairs(slot_index, pos_s, rad_s, real, a, b, offset, total, n, capacity,
                      chunk):
        """Flat directed pairs (i, j [P], count, overflow) in original particle order:
        particle p's partners fill slots start_p .. start_p + count_p - 1, start_p the
        exclusive cumsum of the counts, so i comes out sorted (slot_index [n_slots] maps
        slots to particles, n for empty slots)."""
        counts = jnp.zeros(n + 1, jnp.int32).at[slot_index].set(total.astype(jnp.int32))[:n]
        start = jnp.cumsum(counts) - counts
        count = jnp.sum(counts)
        slot_start = start[jnp.minimum(slot_index, n - 1)]

        def body(flat, args):
            a_c, b_c, off_c = args
            keep, i_idx, j_idx = tiles(pos_s, rad_s, real, a_c, b_c)
            dest = (slot_start[i_idx] + off_c)[:, :, None] + jnp.cumsum(keep, axis=-1) - 1
            dest = jnp.where(keep & (dest < capacity), dest, capacity)
            i_val = jnp.broadcast_to(slot_index[i_idx][:, :, None], dest.shape)
            j_val = jnp.broadcast_to(slot_index[j_idx][:, None, :], dest.shape)
            fi, fj = flat
            return (fi.at[dest].set(i_val, mode="drop"), fj.at[dest].set(j_val, mode="drop")), None

        fill = jnp.full((capacity,), n - 1, jnp.int32)
        (i, j), _ = jax.lax.scan(body, (fill, fill), (a.reshape(-1, chunk), b.reshape(-1, chunk),
                                                      offset.reshape(-1, chunk, B)))
        return i, j, count.astype(jnp.int32), count > capacity

    def candidates(position, built_radius, data: TreeData):
        """Everything but the rows (independent of k): leaf slots, tested leaf pairs,
        row offsets and partner counts, and the overflow of the tree capacities."""
        slot_index, pos_s, rad_s, real, tree_levels, over_leaves = nodes(
            position, built_radius, data.levels)
        a, b, over_levels = walk(tree_levels, data.level_capacity)
        offset, total = row_offsets(pos_s, rad_s, real, a, b, data.chunk)
        return (slot_index, pos_s, rad_s, real, a, b, offset), total, over_leaves | over_levels

    def build(position, built_radius, data: TreeData, capacity):
        n = position.shape[0]
        cand, total, overflow = candidates(position, built_radius, data)
        i, j, count, full = scatter_pairs(*cand, total, n, capacity, data.chunk)
        return NeighbourList(
            i=i, j=j, count=count, did_overflow=overflow | full,
            reference_position=position, cutoff=jnp.max(built_radius),
            inner=dataclasses.replace(data, reference_radius=built_radius))

    leaf_slots_jit = jax.jit(leaf_slots)
    candidates_jit = jax.jit(candidates)
    pairs_jit = jax.jit(lambda cand, total, n, capacity, chunk: scatter_pairs(
        *cand, total, n, capacity, chunk), static_argnums=(2, 3, 4))

    def allocate(position, radius, *, grow: float = 1.0, smoothing_length=None,
                 previous=None):
        """Host: measure every capacity for `position` and build a list with head-room.

        Args:
          position: [n, dim].
          radius: [] the largest search radius (support * max h).
          grow: extra head-room factor (the run loop raises it on repeated overflow).
          smoothing_length: [n] h, or None for one radius for all particles.
          previous: a tree list this one replaces (after an overflow): no capacity shrinks
            below it, so repeated re-allocations converge to one set of static shapes and
            the step stops recompiling.
        Returns:
          NeighbourList, flat directed pairs (i, j [P]).
        """
        position = jnp.asarray(position)
        if position.ndim != 2 or position.shape[1] != dim:
            raise ValueError(f"position must have shape [n, {dim}], got {position.shape}")
        n = position.shape[0]
        if n < 2:
            raise ValueError(f"tree needs at least 2 particles, got {n}")
        if smoothing_length is not None and np.shape(smoothing_length) != (n,):
            raise ValueError(f"smoothing_length must have shape [{n}], got "
                             f"{np.shape(smoothing_length)}")
        radius = float(radius)
        if not radius > 0:
            raise ValueError(f"radius must be > 0, got {radius}")
        if box.periodic and radius * (1.0 + skin) >= 0.5 * min(box.length):
            raise ValueError("interaction radius exceeds half the periodic box; enlarge the box")
        mult = capacity_multiplier * grow
        built = per_particle_radius(position, radius, smoothing_length) * (1.0 + skin)
        order, slot, n_leaves = (np.asarray(v) for v in leaf_slots_jit(position,
                                                                        ~(built > 0)))
        levels = max(0, math.ceil(math.log2(max(1.0, int(n_leaves) * mult))))
        old = previous.inner if previous is not None else None
        if old is not None:
            levels = max(levels, old.levels)
        # Host (numpy) copy of the node boxes, to measure the pair count at every level.
        slot_index = np.full((2**levels) * B, n, np.int32)
        slot_index[slot] = order
        real = slot_index < n
        safe = np.where(real, slot_index, 0)
        real = real & (np.asarray(built)[safe] > 0)
        pos_s, rad_s = np.asarray(position)[safe], np.where(real, np.asarray(built)[safe], 0.0)
        pairs, counts = measure_walk(node_levels(pos_s, rad_s, real, levels, np))
        # Node pairs kept per level: bucketed and grown geometrically past the list this
        # one replaces (base.grown_capacity), so that a count creeping up over a run does
        # not recompile the step at every re-allocation.
        same = old is not None and old.levels == levels
        olds = old.level_capacity if same else (None,) * len(counts)
        level_capacity = [min(4**lev, max(8, grown_capacity(c, capacity_multiplier, o, grow)))
                          for lev, c, o in zip(schedule(levels), counts, olds)]
        chunk = max(1, min(64, pairs.shape[0]))
        if same:
            chunk = max(chunk, old.chunk)
        # the leaf pairs are processed in chunks of `chunk`
        level_capacity[-1] = -(-level_capacity[-1] // chunk) * chunk
        data = TreeData(reference_radius=built, level_capacity=tuple(level_capacity),
                        block_size=B, levels=levels, chunk=chunk)
        cand, total, overflow = candidates_jit(position, built, data)
        capacity = pair_capacity(int(jnp.sum(total)), capacity_multiplier, previous, grow)
        i, j, count, full = pairs_jit(cand, total, n, capacity, chunk)
        return NeighbourList(
            i=i, j=j, count=count, did_overflow=overflow | full,
            reference_position=position, cutoff=jnp.max(built), inner=data)

    def update(position, radius, nbrs, smoothing_length=None):
        """jit-able: reuse the list while valid (skin), else rebuild at fixed capacities."""
        data = nbrs.inner
        want = per_particle_radius(position, radius, smoothing_length)
        moved = max_displacement(displacement_fn, position, nbrs.reference_position)
        # `~all(<=)`, not `any(>)`: a NaN displacement or radius must rebuild, not pass.
        stale = ~jnp.all(want + 2.0 * moved <= data.reference_radius)
        new = jax.lax.cond(stale, lambda: like(build(position, want * (1.0 + skin), data,
                                                     nbrs.capacity), nbrs), lambda: nbrs)
        return new.replace(did_overflow=nbrs.did_overflow | new.did_overflow)

    return Search("tree", allocate, update, variable_h=True)
