"""Barnes-Hut tree gravity, O(N log N): softened monopole + quadrupole far field, exact near field.

Tree: particles are Morton-sorted into 2^L target groups (leaves) of B consecutive particles
(zero-mass padding at the end); a balanced binary tree in heap order continues log2(B / b)
levels below the groups, down to source leaves of b particles, so it adapts to density.
Each node has its mass M, centre of mass z, second moment S = sum m d d^T (d = x - z) and
r_max >= max |x - z| (Barnes & Hut 1986; Hernquist 1987), built bottom-up.
Walk (breadth-first group walk, Barnes 1990): node g is accepted for group t when the
distance D from z to t's bounding box satisfies D theta > r_max (`criterion="geometric"`:
the geometric criterion on the node's true extent, Salmon & Warren 1994), or
(`criterion="relative"`, GADGET-2, Springel 2005 eq. 18, with the node size l = 2 r_max)
G M l^2 / D^4 <= alpha |a_old| for the smallest |a_old| of the group and D > r_max
(`criterion="relative3"`: G M l^3 / D^5 <= alpha |a_old|, the scaling of the octupole term,
the first one a quadrupole expansion drops; eq. 18 bounds the quadrupole of a monopole code);
|a_old| is the caller's previous acceleration or, when not given, a geometric pre-pass
(`TreePlan.estimate`, GADGET-4's first step). Accepted nodes act through the second-order
Taylor expansion of the *softened* Hernquist & Katz (1989) potential (`kernel_derivatives`),
which is the Newtonian quadrupole beyond 2 eps and stays accurate inside the softening
(so large eps does not force an O(N^2) near field); unaccepted source leaves are summed
exactly (B x b tiles, `gravity.softened_g/f`). Potential from the same walk.
Static shapes: list capacities are measured on the host by `plan_tree` for one
configuration (times `capacity_multiplier`). The run loop re-allocates only neighbour
lists, so an overflowing walk is never truncated: that evaluation uses the exact direct
sum (`gravity.field`, O(N^2)) and warns (RuntimeWarning); re-plan to get the speed back.
Per-particle softening ([n], e.g. one value per particle type): pairs use
eps_ij = max(eps_i, eps_j) as the direct sum; a node acts with max(eps_i, its largest eps),
exact when its particles share one softening; a node of mixed softening is accepted only
where every pair is beyond both softenings (D - r_max > 2 eps_max: Newtonian there).
Momentum: a tree is not pairwise symmetric, sum_i m_i a_i != 0, at the level of the force
error (tested: |sum m a| / sum |m a| <= 2e-4 at the default theta).
Differentiable in positions, masses, softening and G with the topology (sort, lists, r_max)
held fixed within one evaluation; moments and kernels are smooth.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.neighbours.tree import morton_code
from jaxsph.physics import gravity as direct
from jaxsph.physics.term import ALL, limited_term
from jaxsph.state import Rates

DEFAULT_THETA = 0.5
DEFAULT_LEAF_SIZE = 16
DEFAULT_CAPACITY_MULTIPLIER = 1.5
DEFAULT_CHUNK = 64
CRITERIA = ("geometric", "relative", "relative3")
DEFAULT_ALPHA = 0.005       # GADGET-2's ErrTolForceAcc
ESTIMATE_THETA = 0.7        # the relative criterion's pre-pass when no |a_old| is given
TOP_LEVEL = 3          # the walk starts with every (leaf, node) pair of this level


@dataclasses.dataclass(frozen=True)
class TreePlan:
    """Static sizes of a tree evaluation (hashable; measured by `plan_tree`).

    Attributes:
      n: particles; dim: dimension.
      levels: L, the tree has 2^L leaves of `leaf_size` slots.
      leaf_size: B, particles per target group (leaf).
      source_leaf: b, particles per source leaf: the source tree goes log2(B / b) levels
        below the target leaves and the near field is tiles of B x b.
      theta: opening angle of the MAC (module docstring).
      open_capacity: opened (leaf, node) pairs kept at one level (the largest level's).
      far_capacity: accepted (leaf, node) pairs of all levels together.
      near_capacity: (leaf, leaf) pairs summed exactly.
      chunk: list entries per step of the evaluation scans.
      criterion: "geometric" (theta) or "relative" (alpha; module docstring).
      alpha: tolerance of the relative criterion.
      estimate: the geometric plan of the relative criterion's pre-pass (or None).
    """

    n: int
    dim: int
    levels: int
    leaf_size: int
    source_leaf: int
    theta: float
    open_capacity: int
    far_capacity: int
    near_capacity: int
    chunk: int
    criterion: str = "geometric"
    alpha: float = DEFAULT_ALPHA
    estimate: "TreePlan | None" = None

    @property
    def top(self) -> int:
        return min(TOP_LEVEL, self.levels)

    @property
    def source_levels(self) -> int:
        return self.levels + int(math.log2(self.leaf_size // self.source_leaf))


def _levels(n, leaf_size):
    return max(0, math.ceil(math.log2(max(1, -(-n // leaf_size)))))


def _sort(position, xp):
    """Morton order [n] of `position` in its own bounding box."""
    pos = jnp.asarray(position)
    lower = jnp.min(pos, axis=0)
    length = jnp.maximum(jnp.max(pos, axis=0) - lower, jnp.finfo(pos.dtype).tiny)
    bits = 10 if pos.shape[1] == 3 else 15
    order = jnp.argsort(morton_code(pos, lower, length, bits)).astype(jnp.int32)
    return np.asarray(order) if xp is np else order


def _slots(position, mass, order, levels, leaf_size, xp):
    """Sorted, padded slot arrays: pos_s [S, dim], m_s [S], real [S], S = 2^L B."""
    n, dim = position.shape
    pad = (2**levels) * leaf_size - n
    pos_s = position[order]
    m_s = mass[order]
    # Padding sits on the last real particle (finite geometry) with zero mass.
    pos_s = xp.concatenate([pos_s, xp.broadcast_to(pos_s[-1:], (pad, dim))])
    m_s = xp.concatenate([m_s, xp.zeros((pad,), m_s.dtype)])
    real = xp.arange(pos_s.shape[0]) < n
    return pos_s, m_s, real


def _moments(pos_s, m_s, real, source_levels, source_leaf, eps_s=None):
    """Node moments in heap order (node c of level l -> 2^l - 1 + c; children of g are
    2g + 1, 2g + 2), K = 2^(L_s + 1) - 1 nodes: mass [K], com [K, dim], second [K, dim, dim]
    (S = sum m d d^T about com), rmax [K], valid [K] (holds a real particle).

    Source leaves (b particles) from their particles; every parent from its two children
    (parallel-axis theorem), by L_s sweeps over all internal nodes in one fori_loop (sweep k
    makes the nodes k levels above the leaves exact), so compile time does not grow with
    the depth. rmax of a parent is the bound max_k(|z_k - z| + rmax_k) >= max |x - z|.
    With per-slot softening eps_s [S]: also eps_max, eps_min [K] over the real particles.
    """
    dim = pos_s.shape[1]
    dtype = pos_s.dtype
    x = pos_s.reshape(-1, source_leaf, dim)
    m = m_s.reshape(-1, source_leaf)
    r = real.reshape(-1, source_leaf)
    mass = m.sum(1)
    valid = r.any(1)
    cnt = jnp.maximum(r.sum(1), 1)
    mean = (x * r[..., None]).sum(1) / cnt[:, None]
    pos_mass = mass > 0
    safe_mass = jnp.where(pos_mass, mass, 1.0)
    # A node without mass (zero-mass particles only) sits at the mean of its particles.
    com = jnp.where(pos_mass[:, None], (m[..., None] * x).sum(1) / safe_mass[:, None], mean)
    d = x - com[:, None, :]
    d2 = (d * d).sum(-1)
    second = (m[..., None, None] * d[..., :, None] * d[..., None, :]).sum(1)
    positive = r & (d2 > 0)
    rmax = jnp.sqrt(jnp.where(positive, d2, 0.0).max(1))    # the MAC only: no gradient
    rmax = jax.lax.stop_gradient(rmax)
    n_int = 2**source_levels - 1
    tree = {
        "mass": jnp.concatenate([jnp.zeros((n_int,), dtype), mass]),
        "com": jnp.concatenate([jnp.zeros((n_int, dim), dtype), com]),
        "second": jnp.concatenate([jnp.zeros((n_int, dim, dim), dtype), second]),
        "rmax": jnp.concatenate([jnp.zeros((n_int,), dtype), rmax]),
        "valid": jnp.concatenate([jnp.zeros((n_int,), bool), valid]),
    }
    if eps_s is not None:
        e = eps_s.reshape(-1, source_leaf)
        tree["eps_max"] = jnp.concatenate([jnp.zeros((n_int,), dtype),
                                           jnp.where(r, e, 0.0).max(1)])
        tree["eps_min"] = jax.lax.stop_gradient(jnp.concatenate(
            [jnp.full((n_int,), jnp.inf, dtype), jnp.where(r, e, jnp.inf).min(1)]))
    if n_int == 0:
        return tree
    left = 2 * jnp.arange(n_int) + 1

    def sweep(_, tree):
        kids = {k: (v[left], v[left + 1]) for k, v in tree.items()}
        (m1, m2), (v1, v2) = kids["mass"], kids["valid"]
        (z1, z2), (s1, s2), (r1, r2) = kids["com"], kids["second"], kids["rmax"]
        mass = m1 + m2
        pos_mass = mass > 0
        safe_mass = jnp.where(pos_mass, mass, 1.0)
        w1 = jnp.where(pos_mass, m1 / safe_mass, jnp.where(v2, 0.5, 1.0) * v1)
        w2 = jnp.where(pos_mass, m2 / safe_mass, jnp.where(v1, 0.5, 1.0) * v2)
        com = w1[:, None] * z1 + w2[:, None] * z2
        d1, d2 = z1 - com, z2 - com
        second = (s1 + s2 + m1[:, None, None] * d1[:, :, None] * d1[:, None, :]
                  + m2[:, None, None] * d2[:, :, None] * d2[:, None, :])
        e1 = jnp.sqrt(jnp.sum(jax.lax.stop_gradient(d1) ** 2, -1)) + r1
        e2 = jnp.sqrt(jnp.sum(jax.lax.stop_gradient(d2) ** 2, -1)) + r2
        rmax = jnp.maximum(jnp.where(v1, e1, 0.0), jnp.where(v2, e2, 0.0))
        new = {"mass": mass, "com": com, "second": second, "rmax": rmax, "valid": v1 | v2}
        if "eps_max" in tree:
            new["eps_max"] = jnp.maximum(*kids["eps_max"])
            new["eps_min"] = jnp.minimum(*kids["eps_min"])
        return {k: tree[k].at[:n_int].set(new[k]) for k in tree}

    return jax.lax.fori_loop(0, source_levels, sweep, tree)


_moments_jit = jax.jit(_moments, static_argnums=(3, 4))


def _leaf_min(values_s, real, leaf_size, xp):
    """min over the real particles of each leaf: [2^L] from slot values [S] (inf if none)."""
    v = xp.where(real, values_s, np.inf).reshape(-1, leaf_size)
    return v.min(1)


def _leaf_boxes(pos_s, real, leaf_size, xp):
    """Bounding boxes lo, hi [2^L, dim] of the real particles of each leaf."""
    dim = pos_s.shape[1]
    x = pos_s.reshape(-1, leaf_size, dim)
    r = real.reshape(-1, leaf_size)[..., None]
    lo = xp.where(r, x, np.inf).min(1)
    hi = xp.where(r, x, -np.inf).max(1)
    ok = real.reshape(-1, leaf_size).any(1)
    return xp.where(ok[:, None], lo, 0.0), xp.where(ok[:, None], hi, 0.0), ok


def _accept(t, g, tree, lo, hi, theta, xp, relative=None):
    """MAC for leaf t and node g (heap index) [m] -> accepted [m].

    relative: None (geometric, theta) or (alpha, a_leaf [2^L]: the smallest |a_old| / G of
    each leaf) for the relative criterion (module docstring)."""
    z = tree["com"][g]
    gap = xp.maximum(0.0, xp.maximum(lo[t] - z, z - hi[t]))
    dist2 = (gap * gap).sum(-1)
    rmax = tree["rmax"][g]
    if relative is None:
        reach = rmax / theta
        ok = dist2 > reach * reach
    else:
        alpha, a_leaf, power = relative
        size2 = 4.0 * rmax * rmax
        if power == 2:
            ok = tree["mass"][g] * size2 <= alpha * a_leaf[t] * dist2 * dist2
        else:   # (l / D)^3: M l^3 <= alpha |a| D^5, squared to stay free of square roots
            ok = (tree["mass"][g] ** 2 * size2**3
                  <= (alpha * a_leaf[t]) ** 2 * dist2**5)
        ok = ok & (dist2 > rmax * rmax)
    if "eps_max" in tree:
        mixed = tree["eps_min"][g] < tree["eps_max"][g]
        clear = xp.sqrt(dist2) - rmax > 2.0 * tree["eps_max"][g]
        ok = ok & (~mixed | clear)
    return ok


def _dest(keep, cap, offset=0):
    """Slots of the kept entries (in order) in a list of `cap` starting at `offset`; the
    others get `cap` (dropped by a mode="drop" scatter). Returns (dest [m], count [])."""
    dest = jnp.where(keep, offset + jnp.cumsum(keep) - 1, cap)
    return dest, jnp.sum(keep).astype(jnp.int32)


def _start(plan_levels, top, leaf_ok, valid, xp):
    """Every (leaf, top-level node) pair: t, g, alive [2^L 2^top]."""
    t = xp.repeat(xp.arange(2**plan_levels, dtype=np.int32), 2**top)
    g = xp.tile(xp.arange(2**top, dtype=np.int32), 2**plan_levels) + (2**top - 1)
    return t, g, leaf_ok[t] & valid[g]


def _walk_host(tree, lo, hi, leaf_ok, levels, source_levels, theta, relative=None):
    """numpy walk without capacities: (far count, near count, largest number of opened
    pairs at one level) for `plan_tree`."""
    top = min(TOP_LEVEL, levels)
    t, g, keep = _start(levels, top, leaf_ok, tree["valid"], np)
    t, g = t[keep], g[keep]
    first_leaf = 2**source_levels - 1
    n_far, n_near, opened = 0, 0, 0
    for _ in range(top, source_levels + 1):
        acc = _accept(t, g, tree, lo, hi, theta, np, relative)
        n_far += int(acc.sum())
        t, g = t[~acc], g[~acc]
        leaf = g >= first_leaf
        n_near += int(leaf.sum())
        t, g = t[~leaf], g[~leaf]
        opened = max(opened, int(t.shape[0]))
        t = np.repeat(t, 2)
        g = np.stack([2 * g + 1, 2 * g + 2], 1).reshape(-1)
        ok = tree["valid"][g]
        t, g = t[ok], g[ok]
    return n_far, n_near, opened


def _walk(tree, lo, hi, leaf_ok, theta, plan, relative=None):
    """The group walk at the plan's capacities (jit): one fori_loop step per level, the
    pairs under test in a buffer of 2 open_capacity (children of the opened pairs).
    Returns far_t, far_g [far_capacity] (leaf, heap node; g = -1 padding), n_far, near_t,
    near_s [near_capacity] (leaf, source leaf; s = -1 padding), n_near, overflow []."""
    cap = plan.open_capacity
    t0, g0, alive0 = _start(plan.levels, plan.top, leaf_ok, tree["valid"], jnp)
    width = max(2 * cap, t0.shape[0])
    pad = width - t0.shape[0]
    t = jnp.concatenate([t0, jnp.zeros((pad,), jnp.int32)])
    g = jnp.concatenate([g0, jnp.zeros((pad,), jnp.int32)])
    alive = jnp.concatenate([alive0, jnp.zeros((pad,), bool)])
    first_leaf = 2**plan.source_levels - 1
    zero = jnp.asarray(0, jnp.int32)
    lists = (jnp.zeros((plan.far_capacity,), jnp.int32),
             jnp.full((plan.far_capacity,), -1, jnp.int32), zero,
             jnp.zeros((plan.near_capacity,), jnp.int32),
             jnp.full((plan.near_capacity,), -1, jnp.int32), zero)

    def level(_, carry):
        (t, g, alive), (far_t, far_g, n_far, near_t, near_s, n_near), overflow = carry
        acc = alive & _accept(t, g, tree, lo, hi, theta, jnp, relative)
        dest, count = _dest(acc, plan.far_capacity, n_far)
        far_t = far_t.at[dest].set(t, mode="drop")
        far_g = far_g.at[dest].set(g, mode="drop")
        n_far = n_far + count
        rest = alive & ~acc
        leaf = g >= first_leaf
        dest, count = _dest(rest & leaf, plan.near_capacity, n_near)
        near_t = near_t.at[dest].set(t, mode="drop")
        near_s = near_s.at[dest].set(g - first_leaf, mode="drop")
        n_near = n_near + count
        dest, count = _dest(rest & ~leaf, cap)
        overflow = overflow | (count > cap)
        parent_t = jnp.zeros((cap,), jnp.int32).at[dest].set(t, mode="drop")
        parent_g = jnp.zeros((cap,), jnp.int32).at[dest].set(g, mode="drop")
        t = jnp.repeat(parent_t, 2)
        g = jnp.stack([2 * parent_g + 1, 2 * parent_g + 2], 1).reshape(-1)
        alive = jnp.repeat(jnp.arange(cap) < count, 2) & tree["valid"][g]
        if width > 2 * cap:
            t, g, alive = (jnp.concatenate([v, jnp.zeros((width - 2 * cap,), v.dtype)])
                           for v in (t, g, alive))
        return (t, g, alive), (far_t, far_g, n_far, near_t, near_s, n_near), overflow

    _, lists, overflow = jax.lax.fori_loop(
        0, plan.source_levels - plan.top + 1, level,
        ((t, g, alive), lists, jnp.asarray(False)))
    far_t, far_g, n_far, near_t, near_s, n_near = lists
    overflow = overflow | (n_far > plan.far_capacity) | (n_near > plan.near_capacity)
    return far_t, far_g, n_far, near_t, near_s, n_near, overflow


def _round_up(x, k):
    return -(-int(x) // k) * k


def plan_tree(position, mass, *, theta: float = DEFAULT_THETA,
              leaf_size: int = DEFAULT_LEAF_SIZE, source_leaf: int | None = None,
              capacity_multiplier: float = DEFAULT_CAPACITY_MULTIPLIER,
              chunk: int = DEFAULT_CHUNK, criterion: str = "geometric",
              alpha: float = DEFAULT_ALPHA, softening=None, acceleration=None,
              G: float = 1.0) -> TreePlan:
    """Host: measure the walk's list sizes for one configuration and add head-room.

    Args:
      position: [n, 3]; mass: [n].
      theta: opening angle, 0 < theta < 1 (smaller: more accurate, slower); with
        criterion="relative" the opening angle of the pre-pass plan (`estimate`).
      criterion: "geometric", "relative" (GADGET-2 eq. 18, tolerance `alpha` > 0) or
        "relative3" ((l / D)^3 instead of eq. 18's (l / D)^2; module docstring).
      softening: None / [] (one softening) or [n] per particle: the walk then keeps nodes
        of mixed softening open near their particles (module docstring).
      acceleration: relative criterion: [n, 3] |a_old| source for the sizing (default: a
        geometric tree pass at ESTIMATE_THETA with `softening`, `G`).
      leaf_size: B, particles per target group (a power of two).
      source_leaf: b, particles per source leaf (power of two <= B; default B / 4): the
        near field is B x b tiles, sources are accepted down to groups of b.
      capacity_multiplier: head-room (>= 1) on every measured capacity.
      chunk: list entries evaluated per scan step (memory O(chunk B b)).
    Returns:
      TreePlan (static; pass it to `tree_field` / `tree_gravity`).
    """
    position = np.asarray(position, float)
    if position.ndim != 2 or position.shape[1] != 3:
        raise ValueError(f"tree gravity is 3D: position must have shape [n, 3], got "
                         f"{position.shape}")
    n, dim = position.shape
    if n < 2:
        raise ValueError(f"tree gravity needs at least 2 particles, got {n}")
    mass = np.asarray(mass, float)
    if mass.shape != (n,):
        raise ValueError(f"mass must have shape [{n}], got {mass.shape}")
    if not np.all(np.isfinite(position)) or not np.all(np.isfinite(mass)):
        raise ValueError("positions and masses must be finite")
    if np.any(mass < 0):
        raise ValueError("masses must be >= 0")
    if not (isinstance(theta, (int, float)) and 0.0 < theta < 1.0):
        raise ValueError(f"theta must be a number in (0, 1), got {theta!r}")
    if (not isinstance(leaf_size, int) or isinstance(leaf_size, bool) or leaf_size < 1
            or leaf_size & (leaf_size - 1)):
        raise ValueError(f"leaf_size must be a power of two >= 1, got {leaf_size!r}")
    source_leaf = max(1, leaf_size // 4) if source_leaf is None else source_leaf
    if (not isinstance(source_leaf, int) or isinstance(source_leaf, bool) or source_leaf < 1
            or source_leaf & (source_leaf - 1) or source_leaf > leaf_size):
        raise ValueError(f"source_leaf must be a power of two in [1, leaf_size = {leaf_size}], "
                         f"got {source_leaf!r}")
    if not capacity_multiplier >= 1.0:
        raise ValueError(f"capacity_multiplier must be >= 1, got {capacity_multiplier!r}")
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
        raise ValueError(f"chunk must be a positive int, got {chunk!r}")
    if criterion not in CRITERIA:
        raise ValueError(f"unknown opening criterion {criterion!r}; valid: {', '.join(CRITERIA)}")
    if criterion != "geometric" and not (isinstance(alpha, (int, float)) and alpha > 0
                                        and math.isfinite(alpha)):
        raise ValueError(f"alpha (relative criterion) must be a finite number > 0, got "
                         f"{alpha!r}")
    eps = None if softening is None or np.ndim(softening) == 0 else np.asarray(softening, float)
    if eps is not None and (eps.shape != (n,) or not np.all(eps > 0)):
        raise ValueError(f"per-particle softening must have shape [{n}] and be > 0, got "
                         f"shape {eps.shape}")
    levels = _levels(n, leaf_size)
    order = _sort(position, np)
    pos_s, m_s, real = _slots(position, mass, order, levels, leaf_size, np)
    eps_s = None if eps is None else _slots(position, eps, order, levels, leaf_size, np)[1]
    if eps_s is not None:
        eps_s[n:] = eps[order[-1]]
    source_levels = levels + int(math.log2(leaf_size // source_leaf))
    tree = {k: np.asarray(v) for k, v in _moments_jit(
        jnp.asarray(pos_s), jnp.asarray(m_s), jnp.asarray(real), source_levels,
        source_leaf, None if eps_s is None else jnp.asarray(eps_s)).items()}
    lo, hi, ok = _leaf_boxes(pos_s, real, leaf_size, np)
    estimate, relative = None, None
    if criterion != "geometric":
        estimate = plan_tree(position, mass, theta=ESTIMATE_THETA, leaf_size=leaf_size,
                             source_leaf=source_leaf, capacity_multiplier=capacity_multiplier,
                             chunk=chunk, softening=softening)
        if acceleration is None:
            if softening is None:
                raise ValueError("plan_tree(criterion='relative') needs the softening (or "
                                 "acceleration=|a_old|) to size its lists")
            acceleration, _, _ = jax.jit(lambda x, m, e: tree_field(
                x, m, 1.0, e, estimate, potential=False))(
                jnp.asarray(position), jnp.asarray(mass), jnp.asarray(softening))
            acceleration = np.asarray(acceleration) * G
        a_s = _slots(position, np.linalg.norm(np.asarray(acceleration, float).reshape(n, -1),
                                              axis=1) / G, order, levels, leaf_size, np)[1]
        relative = (float(alpha), _leaf_min(a_s, real, leaf_size, np),
                    2 if criterion == "relative" else 3)
    n_far, n_near, opened = _walk_host(tree, lo, hi, ok, levels, source_levels, theta,
                                       relative)
    mult = float(capacity_multiplier)
    open_capacity = max(8, math.ceil(opened * mult))
    chunk = int(chunk)
    far = _round_up(max(chunk, math.ceil(n_far * mult)), chunk)
    near = _round_up(max(chunk, math.ceil(n_near * mult)), chunk)
    return TreePlan(n=n, dim=dim, levels=levels, leaf_size=leaf_size,
                    source_leaf=source_leaf, theta=float(theta),
                    open_capacity=open_capacity, far_capacity=far, near_capacity=near,
                    chunk=chunk, criterion=criterion, alpha=float(alpha), estimate=estimate)


def kernel_derivatives(r, softening):
    """The softened potential psi(r) (phi = G m psi) and its radial derivatives
    D1 = psi' / r, D2 = D1' / r, D3 = D2' / r: 4 x [...] from r [...] > 0.

    psi = f(u) / eps and D1 = g (Hernquist & Katz 1989 eqs. A1-A2, `gravity.py`); D2, D3 are
    their derivatives, continuous at u = 1 and 2 (piecewise polynomials in u and 1/r):
        u <= 1:     D2 = (-12/5 + 3/2 u) / eps^5,             D3 = 3 / (2 u eps^7)
        1 < u <= 2: D2 = 1/(5 r^5) + (12/5 - 3/u - u/2) / eps^5,
                    D3 = -1/r^7 + (3/u^3 - 1/(2u)) / eps^7
        u > 2:      D2 = -3 / r^5,                            D3 = 15 / r^7
    so that the Taylor expansion of sum_j m_j psi(|x - x_j|) about the centre of mass z
    (d_j = x_j - z, S = sum m d d^T, r = x - z) is, to second order,
        phi = M psi + D2 (r^T S r) / 2 + D1 tr(S) / 2,
        a = -(M D1 + D3 (r^T S r) / 2 + D2 tr(S) / 2) r - D2 S r
    (the Newtonian quadrupole for u > 2). Only called with r > 0 (the MAC keeps every
    target outside the node's ball), guarded anyway.
    """
    psi = direct.softened_f(r / softening) / softening
    return (psi,) + _radial_derivatives(r * r, softening)


def _radial_derivatives(r2, eps):
    """(D1, D2, D3) of `kernel_derivatives` from r2 [...] > 0: one rsqrt, no divisions
    by r (1/u = eps / r), so the far-field inner loop stays cheap."""
    positive = r2 > 0
    inv_r = jnp.where(positive, jax.lax.rsqrt(jnp.where(positive, r2, 1.0)), 0.0)
    ie = 1.0 / eps
    u = r2 * inv_r * ie
    inner, mid = u <= 1.0, u <= 2.0
    ir2 = inv_r * inv_r
    ir3 = ir2 * inv_r
    ir5 = ir3 * ir2
    ir7 = ir5 * ir2
    ie3 = ie * ie * ie
    ie4 = ie3 * ie
    ie5 = ie4 * ie
    ie6 = ie5 * ie
    u2 = u * u
    u3 = u2 * u
    d1 = jnp.where(inner, (4.0 / 3.0 - 1.2 * u2 + 0.5 * u3) * ie3,
                   jnp.where(mid, (-1.0 / 15.0) * ir3
                             + (8.0 / 3.0 - 3.0 * u + 1.2 * u2 - u3 / 6.0) * ie3, ir3))
    d2 = jnp.where(inner, (-2.4 + 1.5 * u) * ie5,
                   jnp.where(mid, 0.2 * ir5 + (2.4 - 0.5 * u) * ie5 - 3.0 * inv_r * ie4,
                             -3.0 * ir5))
    d3 = jnp.where(inner, 1.5 * inv_r * ie6,
                   jnp.where(mid, -ir7 + 3.0 * ir3 * ie4 - 0.5 * inv_r * ie6, 15.0 * ir7))
    return d1, d2, d3


def _far_field(pos_s, tree, far_t, far_g, n_far, B, chunk, eps, with_phi, eps_s=None):
    """Softened multipole field of the accepted nodes at their leaves' slots:
    acc [S, dim], phi [S] (see `kernel_derivatives`); per-slot softening eps_s [S] (or
    None: `eps` for all) acts as max(eps_i, the node's eps_max)."""
    S, dim = pos_s.shape
    dtype = pos_s.dtype
    slots = jnp.arange(B, dtype=jnp.int32)

    @jax.checkpoint
    def body(carry, args):
        t, g, start = args

        def compute(carry):
            acc, phi = carry
            ok = g >= 0
            gs = jnp.where(ok, g, 0)
            m = jnp.where(ok, tree["mass"][gs], 0.0)[:, None]              # [c, 1]
            sec = jnp.where(ok[:, None, None], tree["second"][gs], 0.0)    # [c, dim, dim]
            tr = jnp.trace(sec, axis1=-2, axis2=-1)[:, None]               # [c, 1]
            idx = t[:, None] * B + slots                                   # [c, B]
            r = pos_s[idx] - tree["com"][gs][:, None, :]                  # [c, B, dim]
            r2 = jnp.sum(r * r, -1)
            positive = ok[:, None] & (r2 > 0)
            e = eps if eps_s is None else jnp.maximum(eps_s[idx], tree["eps_max"][gs][:, None])
            d1, d2, d3 = _radial_derivatives(jnp.where(positive, r2, 0.0), e)
            sr = jnp.einsum("cij,cbj->cbi", sec, r)
            rsr = jnp.sum(r * sr, -1)
            coef = m * d1 + 0.5 * d3 * rsr + 0.5 * d2 * tr
            a = -coef[..., None] * r - d2[..., None] * sr
            acc = acc.at[idx].add(jnp.where(positive[..., None], a, 0.0))
            if with_phi:
                dist = jnp.sqrt(jnp.where(positive, r2, 1.0))
                psi = direct.softened_f(dist / e) / e
                p = m * psi + 0.5 * d2 * rsr + 0.5 * d1 * tr
                phi = phi.at[idx].add(jnp.where(positive, p, 0.0))
            return acc, phi

        return jax.lax.cond(start < n_far, compute, lambda c: c, carry), None

    init = (jnp.zeros((S, dim), dtype), jnp.zeros((S,), dtype))
    cap = far_t.shape[0]
    starts = jnp.arange(0, cap, chunk)
    (acc, phi), _ = jax.lax.scan(body, init, (far_t.reshape(-1, chunk),
                                              far_g.reshape(-1, chunk), starts))
    return acc, phi


def _near_field(pos_s, m_s, near_t, near_s, n_near, B, b, chunk, eps, with_phi, eps_s=None):
    """Exact softened field of the opened leaves: acc [S, dim], phi [S] (self excluded);
    per-slot softening eps_s [S] (or None: `eps`): pairs use max(eps_i, eps_j)."""
    S, dim = pos_s.shape
    dtype = pos_s.dtype
    slots = jnp.arange(B, dtype=jnp.int32)

    @jax.checkpoint
    def body(carry, args):
        t, s, start = args

        def compute(carry):
            acc, phi = carry
            ok = s >= 0
            i_idx = t[:, None] * B + slots                                # [c, B]
            j_idx = jnp.where(ok, s, 0)[:, None] * b + slots[:b]            # [c, b]
            dx = pos_s[i_idx][:, :, None, :] - pos_s[j_idx][:, None, :, :]   # [c, B, b, dim]
            r2 = jnp.sum(dx * dx, -1)
            positive = r2 > 0
            inv_r = jnp.where(positive, jax.lax.rsqrt(jnp.where(positive, r2, 1.0)), 0.0)
            e = eps if eps_s is None else jnp.maximum(eps_s[i_idx][:, :, None],
                                                      eps_s[j_idx][:, None, :])
            u = r2 * inv_r / e
            m_j = jnp.where(ok[:, None], m_s[j_idx], 0.0)[:, None, :]      # [c, 1, b]
            mg = m_j * direct.softened_g(u, e, inv_r * inv_r * inv_r)
            acc = acc.at[i_idx].add(-jnp.sum(mg[..., None] * dx, axis=2))
            if with_phi:
                m_f = m_j * direct.softened_f(u)
                m_f = jnp.where(i_idx[:, :, None] == j_idx[:, None, :], 0.0, m_f)
                if eps_s is None:
                    phi = phi.at[i_idx].add(jnp.sum(m_f, axis=2) / eps)
                else:
                    phi = phi.at[i_idx].add(jnp.sum(m_f / e, axis=2))
            return acc, phi

        return jax.lax.cond(start < n_near, compute, lambda c: c, carry), None

    init = (jnp.zeros((S, dim), dtype), jnp.zeros((S,), dtype))
    cap = near_t.shape[0]
    starts = jnp.arange(0, cap, chunk)
    (acc, phi), _ = jax.lax.scan(body, init, (near_t.reshape(-1, chunk),
                                              near_s.reshape(-1, chunk), starts))
    return acc, phi


def tree_field(position, mass, G, softening, plan: TreePlan, *, potential: bool = True,
               acceleration=None):
    """Tree acceleration and potential of every particle (jit-able, static `plan`).

    Args:
      position: [n, dim]; mass: [n]; G: []; softening: [] or [n] (may be traced).
      plan: TreePlan from `plan_tree` (n and dim must match).
      potential: also return phi (else None).
      acceleration: [n, dim] a_old for the relative criterion (default: a geometric
        pre-pass with plan.estimate); ignored by the geometric criterion.
    Returns:
      (acceleration [n, dim], phi [n] or None, overflow []): phi_i excludes the self term.
      Where `overflow` is True some list did not fit and the results are NOT complete
      (`accelerations_and_potential` then uses the direct sum).
    """
    n, dim = position.shape
    if (n, dim) != (plan.n, plan.dim):
        raise ValueError(f"plan is for {plan.n} particles in {plan.dim}D, got positions of "
                         f"shape {position.shape}; make a new plan with plan_tree")
    dtype = position.dtype
    mass = mass.astype(dtype)
    eps = jnp.asarray(softening, dtype)
    eps_s = None
    B = plan.leaf_size
    order = _sort(jax.lax.stop_gradient(position), jnp)
    pos_s, m_s, real = _slots(position, mass, order, plan.levels, B, jnp)
    if eps.ndim:
        if eps.shape != (n,):
            raise ValueError(f"softening must be a scalar or have shape [{n}], got {eps.shape}")
        eps_s = eps[order]
        eps_s = jnp.concatenate([eps_s, jnp.broadcast_to(eps_s[-1:], (pos_s.shape[0] - n,))])
        eps = jnp.max(eps)
    tree = _moments(pos_s, m_s, real, plan.source_levels, plan.source_leaf, eps_s)
    lo, hi, ok = _leaf_boxes(jax.lax.stop_gradient(pos_s), real, B, jnp)
    relative = None
    if plan.criterion != "geometric":
        estimate_overflow = jnp.asarray(False)
        if acceleration is None:
            acceleration, _, estimate_overflow = tree_field(
                position, mass, G, softening, plan.estimate, potential=False)
        a_mag = jnp.linalg.norm(jax.lax.stop_gradient(acceleration), axis=-1) / G
        a_s = jnp.concatenate([a_mag[order], jnp.full((pos_s.shape[0] - n,), jnp.inf, dtype)])
        relative = (plan.alpha, _leaf_min(jax.lax.stop_gradient(a_s), real, B, jnp),
                    2 if plan.criterion == "relative" else 3)
    far_t, far_g, n_far, near_t, near_s, n_near, overflow = _walk(
        jax.lax.stop_gradient(tree), lo, hi, ok, plan.theta, plan, relative)
    if relative is not None:
        overflow = overflow | estimate_overflow
    acc_f, phi_f = _far_field(pos_s, tree, far_t, far_g, n_far, B, plan.chunk, eps, potential,
                              eps_s)
    acc_n, phi_n = _near_field(pos_s, m_s, near_t, near_s, n_near, B, plan.source_leaf,
                               plan.chunk, eps, potential, eps_s)
    G = jnp.asarray(G, dtype)
    acc = jnp.zeros((n, dim), dtype).at[order].set((acc_f + acc_n)[:n]) * G
    phi = jnp.zeros((n,), dtype).at[order].set((phi_f + phi_n)[:n]) * G if potential else None
    return acc, phi, overflow


def _warn_overflow(flag):
    if bool(flag):
        warnings.warn("tree gravity: an interaction list overflowed its capacity; this "
                      "evaluation used the exact direct sum (O(N^2)). Re-plan (plan_tree) for "
                      "the current configuration or raise capacity_multiplier.",
                      RuntimeWarning, stacklevel=2)


def accelerations_and_potential(position, mass, G, softening, plan: TreePlan, *,
                                potential: bool = True, tile: int = direct.DEFAULT_TILE):
    """`tree_field`, or the exact direct sum where a list overflowed (never truncated);
    softening [] or [n].

    Returns:
      (acceleration [n, dim], phi [n] or None).
    """
    acc, phi, overflow = tree_field(position, mass, G, softening, plan, potential=potential)
    jax.debug.callback(_warn_overflow, overflow)

    def exact(_):
        a, p = direct.field(position, position, mass, G=G,
                            softening=direct._pair_softening(softening), tile=tile,
                            exclude_self=True, potential=potential)
        return (a, p) if potential else (a, jnp.zeros_like(acc[:, 0]))

    def keep(_):
        return (acc, phi) if potential else (acc, jnp.zeros_like(acc[:, 0]))

    acc, phi = jax.lax.cond(overflow, exact, keep, None)
    return acc, (phi if potential else None)


def potential_energy(state, params, plan: TreePlan):
    """W = 1/2 sum_i m_i phi_i from the tree (self-energy excluded, as gravity.py): []."""
    grav = params["gravity"]
    _, phi = accelerations_and_potential(state.position, state.mass, grav["G"],
                                         direct.particle_softening(state, params), plan)
    return 0.5 * jnp.sum(state.mass * phi)


def potential_energy_fn(plan: TreePlan):
    """(state, params) -> [] tree potential energy, for `diagnostics.energies`."""
    return lambda state, params: potential_energy(state, params, plan)


def tree_gravity(plan: TreePlan):
    """The self-gravity term "gravity" with tree forces (same params and dt limit as
    `gravity.gravity`: params["gravity"] = {"G", "softening"}, dt = C_acc sqrt(eps/|a|)).

    Args:
      plan: TreePlan from `plan_tree` for a representative configuration of the run.
    """
    if not isinstance(plan, TreePlan):
        raise ValueError(f"tree_gravity needs a TreePlan (from plan_tree), got {type(plan)}")

    def _acc(state, params):
        grav = params["gravity"]
        return accelerations_and_potential(state.position, state.mass, grav["G"],
                                           direct.particle_softening(state, params), plan,
                                           potential=False)[0]

    def rates(state, fields, pairs, params):
        return Rates(_acc(state, params), jnp.zeros_like(state.internal_energy), {})

    def dt_limits(state, fields, pairs, params):
        return direct.acceleration_limits(_acc(state, params), params,
                                          direct.particle_softening(state, params))

    return limited_term("gravity", rates, dt_limits, particles=ALL)
