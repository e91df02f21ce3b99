"""Kernel-softened self-gravity by direct summation (Hernquist & Katz 1989, eqs. A1-A2; SPEC
"3D Evrard collapse"), evaluated in blocks of `tile` sources so memory is O(N * tile).

With u = r / eps (support 2 eps), the acceleration of i due to mass m_j at r_ij = r_i - r_j is
a_ij = -G m_j g(r_ij) r_ij and its potential phi_ij = (G m_j / eps) f(u):

    g = (4/3 - 6/5 u^2 + 1/2 u^3) / eps^3                          0 <= u <= 1
    g = (-1/15 + 8/3 u^3 - 3 u^4 + 6/5 u^5 - 1/6 u^6) / r^3         1 <  u <= 2
    g = 1 / r^3                                                     u >  2
    f = 2/3 u^2 - 3/10 u^4 + 1/10 u^5 - 7/5                         0 <= u < 1
    f = 4/3 u^2 - u^3 + 3/10 u^4 - 1/30 u^5 - 8/5 + 1/(15 u)        1 <= u < 2
    f = -1/u                                                        u >= 2

Per-particle softening (a State with collisionless blocks whose params give a type its
own eps, `particle_softening`): the pair uses eps_ij = max(eps_i, eps_j) (GADGET-2's rule),
symmetric, so g stays even in r_ij.
g is even in r_ij, so m_i a_ij = -m_j a_ji exactly and total momentum is conserved to
round-off. The term ignores `pairs` (gravity is long-range) and acts on every particle type. Time-step limit (its `max_dt`):
dt = C_acc min_i sqrt(eps / |a_i|), C_acc = params["timestep"].get("c_acc", 0.25)
(eps-based, like GADGET-2's sqrt(2 eta eps / |a|) with eta = 0.025, i.e. C_acc = 0.224).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsph.arrays import norm2
from jaxsph.physics.term import ALL, Term, limited_term
from jaxsph.state import PARTICLE_TYPES, Rates

DEFAULT_TILE = 512
DEFAULT_TARGET_TILE = 256
DEFAULT_C_ACC = 0.25
ACCELERATION = "acceleration (C_acc sqrt(eps / |a|))"
# params["gravity"] keys of each type's own softening; "softening" is every other type's.
SOFTENING_KEYS = {"gas": "softening", "dark_matter": "softening_dark_matter",
                  "stars": "softening_stars"}


def particle_softening(state, params):
    """The softening of every particle: params["gravity"]["softening"] [] when no type
    present has its own key (`SOFTENING_KEYS`; always so for an all-gas State), else [n]
    with each type block at its own value (default "softening")."""
    grav = params["gravity"]
    eps = grav["softening"]
    if state.counts is None:
        return eps
    present = [t for t, c in zip(PARTICLE_TYPES, state.counts) if c]
    if not any(SOFTENING_KEYS[t] in grav for t in present if t != "gas"):
        return eps
    dtype = state.position.dtype
    return jnp.concatenate([jnp.full((c,), jnp.asarray(grav.get(SOFTENING_KEYS[t], eps), dtype))
                            for t, c in zip(PARTICLE_TYPES, state.counts) if c])


def softened_g(u, softening, inv_r3=None):
    """g(r) with a = -G m g r_vec: [...] from u = r / eps [...].

    `inv_r3` is 1 / r^3 where r > 0 (any finite value where r = 0); computed from u when
    not given. Finite, with finite gradients, at u = 0, where the first branch applies:
    the 1/r^3 of the outer branches then only sees a safe value (double-where).
    """
    inner = u <= 1.0
    if inv_r3 is None:
        safe_u = jnp.where(inner, 1.0, u)
        inv_r3 = 1.0 / (safe_u * softening) ** 3
    inv_e3 = 1.0 / softening**3
    u2 = u * u
    g_in = (4.0 / 3.0 - 1.2 * u2 + 0.5 * u2 * u) * inv_e3
    g_mid = (-1.0 / 15.0) * inv_r3 + (8.0 / 3.0 - 3.0 * u + 1.2 * u2 - u2 * u / 6.0) * inv_e3
    return jnp.where(inner, g_in, jnp.where(u <= 2.0, g_mid, inv_r3))


def softened_f(u):
    """Dimensionless potential f(u), phi = (G m / eps) f(u): [...] -> [...]; f(0) = -7/5."""
    inner = u < 1.0
    safe_u = jnp.where(inner, 1.0, u)
    u2 = u * u
    f_in = u2 * (2.0 / 3.0 - 0.3 * u2 + 0.1 * u2 * u) - 1.4
    s2 = safe_u * safe_u
    f_mid = (s2 * (4.0 / 3.0 - safe_u + 0.3 * s2 - s2 * safe_u / 30.0) - 1.6
             + 1.0 / (15.0 * safe_u))
    f_out = -1.0 / safe_u
    return jnp.where(inner, f_in, jnp.where(safe_u < 2.0, f_mid, f_out))


def _blocks(x, tile, fill):
    """[m, ...] -> [ceil(m / tile), tile, ...], padded with `fill`."""
    m = x.shape[0]
    nb = -(-m // tile)
    pad = nb * tile - m
    x = jnp.concatenate([x, jnp.full((pad,) + x.shape[1:], fill, x.dtype)]) if pad else x
    return x.reshape((nb, tile) + x.shape[1:])


def field(targets, sources, mass, *, G, softening, tile: int = DEFAULT_TILE,
          target_tile: int = DEFAULT_TARGET_TILE, exclude_self: bool = False,
          potential: bool = True):
    """Softened acceleration and potential at `targets` due to point masses at `sources`.

    Direct summation over [target_tile, tile] slabs: `lax.map` over blocks of targets,
    inside it `lax.scan` over blocks of sources, coordinates held as separate [.., ..]
    arrays (structure of arrays) so the pair loop vectorises. Memory O(target_tile * tile)
    per slab plus O(n) for the results. The scan body is checkpointed, so reverse-mode
    AD recomputes each slab instead of storing it.

    Args:
      targets: [n_t, dim] positions where the field is wanted.
      sources: [n_s, dim] positions of the masses.
      mass: [n_s].
      G: [] (may be traced). softening: [] (may be traced), or per particle: a pair
        (target softening [n_t], source softening [n_s]); pairs then use max(eps_i, eps_j).
      tile: sources per block (static). target_tile: targets per block (static).
      exclude_self: targets are the sources (n_t == n_s): drop the j == i term from the
        potential (its force is zero anyway).
      potential: also return phi (else None).
    Returns:
      (acceleration [n_t, dim], phi [n_t] or None); phi_i = sum_j G m_j f(u_ij) / eps.
    """
    n_t, dim = targets.shape
    n_s = sources.shape[0]
    tile = int(max(1, min(tile, n_s)))
    target_tile = int(max(1, min(target_tile, n_t)))
    dtype = targets.dtype
    per_particle = isinstance(softening, (tuple, list))
    if per_particle:
        eps_t, eps_s = (jnp.asarray(e, dtype) for e in softening)
        eps = jnp.asarray(1.0, dtype)
    else:
        eps = jnp.asarray(softening, dtype)
    # Padded sources carry zero mass; padded targets are dropped at the end.
    x_src = jnp.moveaxis(_blocks(sources.astype(dtype), tile, 0.0), -1, 1)   # [nb, dim, tile]
    m_src = _blocks(mass.astype(dtype), tile, 0.0)                            # [nb, tile]
    id_src = _blocks(jnp.arange(n_s), tile, -1)
    e_src = _blocks(eps_s, tile, 1.0) if per_particle else None
    x_tgt = jnp.moveaxis(_blocks(targets, target_tile, 0.0), -1, 1)          # [nbt, dim, tt]
    id_tgt = _blocks(jnp.arange(n_t), target_tile, -2)
    e_tgt = _blocks(eps_t, target_tile, 1.0) if per_particle else None

    def target_block(args):
        x_i, id_i, e_i = args

        @jax.checkpoint
        def body(carry, block):
            acc, phi = carry
            x_j, m_j, id_j, e_j = block
            dx = [x_i[d][:, None] - x_j[d][None, :] for d in range(dim)]    # dim x [tt, tile]
            r2 = sum(c * c for c in dx)
            positive = r2 > 0
            inv_r = jnp.where(positive, jax.lax.rsqrt(jnp.where(positive, r2, 1.0)), 0.0)
            e_ij = jnp.maximum(e_i[:, None], e_j[None, :]) if per_particle else eps
            u = r2 * inv_r / e_ij
            mg = m_j[None, :] * softened_g(u, e_ij, inv_r * inv_r * inv_r)
            acc = acc - jnp.stack([jnp.sum(mg * c, axis=1) for c in dx])
            if potential:
                m_f = m_j[None, :] * softened_f(u)
                if per_particle:
                    m_f = m_f / e_ij
                if exclude_self:
                    m_f = jnp.where(id_i[:, None] == id_j[None, :], 0.0, m_f)
                phi = phi + jnp.sum(m_f, axis=1)
            return (acc, phi), None

        init = (jnp.zeros((dim, x_i.shape[1]), dtype), jnp.zeros((x_i.shape[1],), dtype))
        (acc, phi), _ = jax.lax.scan(body, init, (x_src, m_src, id_src, e_src))
        return acc, phi

    acc, phi = jax.lax.map(target_block, (x_tgt, id_tgt, e_tgt))   # [nbt, dim, tt], [nbt, tt]
    acc = jnp.moveaxis(acc, 1, -1).reshape(-1, dim)[:n_t]
    G = jnp.asarray(G, dtype)
    return G * acc, (G * phi.reshape(-1)[:n_t] / eps if potential else None)


def _pair_softening(softening):
    """`field`'s softening argument for self-gravity: [] as is, [n] as (eps, eps)."""
    return (softening, softening) if jnp.ndim(softening) else softening


def accelerations(position, mass, G, softening, tile: int = DEFAULT_TILE):
    """Softened self-gravity acceleration of every particle: [n, dim] from position
    [n, dim], mass [n], softening [] or [n] (self pair contributes 0)."""
    acc, _ = field(position, position, mass, G=G, softening=_pair_softening(softening), tile=tile,
                   exclude_self=True, potential=False)
    return acc


def potential(position, mass, G, softening, tile: int = DEFAULT_TILE):
    """phi_i = sum_{j != i} G m_j f(u_ij) / eps_ij: [n] (self-energy excluded); softening
    [] or [n]."""
    return field(position, position, mass, G=G, softening=_pair_softening(softening), tile=tile,
                 exclude_self=True)[1]


def potential_energy(state, params, *, tile: int = DEFAULT_TILE):
    """W = 1/2 sum_i sum_{j != i} m_i phi_ij (SPEC; self-energy excluded): [].

    Args:
      state: State; params: pytree with params["gravity"] = {"G", "softening"}.
    """
    grav = params["gravity"]
    phi = potential(state.position, state.mass, grav["G"], particle_softening(state, params),
                    tile)
    return 0.5 * jnp.sum(state.mass * phi)


def acceleration_limits(acc, params, softening=None):
    """{ACCELERATION: [n] C_acc sqrt(eps_i / |a_i|)} from acc [n, dim] (inf where a = 0);
    C_acc = params["timestep"].get("c_acc", 0.25), eps = `softening` ([] or [n]; default
    params["gravity"]["softening"])."""
    a2 = norm2(acc)
    tiny = jnp.finfo(acc.dtype).tiny
    c_acc = params["timestep"].get("c_acc", DEFAULT_C_ACC)
    eps = jnp.asarray(params["gravity"]["softening"] if softening is None else softening,
                      acc.dtype)
    # sqrt(eps / |a|) = (eps^2 / |a|^2)^(1/4); inf when there is no acceleration.
    return {ACCELERATION: jnp.where(
        a2 > tiny, c_acc * (eps**2 / jnp.maximum(a2, tiny)) ** 0.25, jnp.inf)}


def gravity(*, tile: int = DEFAULT_TILE) -> Term:
    """The self-gravity term "gravity" (see module docstring).

    Reads params["gravity"] = {"G": [], "softening": []} (plus optional per-type
    "softening_dark_matter" / "softening_stars", `particle_softening`) and, for its time
    step, params["timestep"].get("c_acc", 0.25).

    Args:
      tile: sources per block in the direct sum (static); slabs are [256, tile].
    """
    if not isinstance(tile, int) or isinstance(tile, bool) or tile < 1:
        raise ValueError(f"gravity tile must be a positive int, got {tile!r}")

    def long_range(targets, sources, params):
        """(Rates, dt limits) at `targets` from every particle of `sources` (Term contract)."""
        grav = params["gravity"]
        eps_t, eps_s = (particle_softening(s, params) for s in (targets, sources))
        if jnp.ndim(eps_s):        # per particle: pairs take max(eps_i, eps_j)
            softening = (jnp.broadcast_to(eps_t, (targets.n,)), eps_s)
        else:
            softening = eps_s
        acc, _ = field(targets.position, sources.position, sources.mass, G=grav["G"],
                       softening=softening, tile=tile, potential=False)
        rates = Rates(acc, jnp.zeros_like(targets.internal_energy), {})
        return rates, acceleration_limits(acc, params, eps_t)

    def rates(state, fields, pairs, params):
        return long_range(state, state, params)[0]

    def dt_limits(state, fields, pairs, params):
        return long_range(state, state, params)[1]

    return limited_term("gravity", rates, dt_limits, particles=ALL, long_range=long_range)
