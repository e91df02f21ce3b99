"""A `Model` bundles the static choices of a run (kernel, box, density stage, composed
physics term, neighbour search) and evaluates rates for a state.

evaluate(model, state, nbrs, params) -> (Rates, Fields, dt_max, nbrs)

A State with collisionless blocks (State.counts) runs the density stage and the neighbour
search on its gas block only; the Fields get rows for every particle (collisionless rows:
density, pressure, sound speed 0, omega 1, their own smoothing_length), and the composed
term shows each term its particles (physics.term). An all-gas State takes the code path
it always took.
"""

from __future__ import annotations

import dataclasses
import weakref
from typing import Callable

import jax
import jax.numpy as jnp

from jaxsph.kernels import Kernel
from jaxsph.neighbours import NeighbourList, Search, make_pairs
from jaxsph.neighbours.base import grown_capacity
from jaxsph.physics.common import within_support
from jaxsph.physics.term import Term, compose
from jaxsph.space import Box, from_box
from jaxsph.state import BIRTH_TIME, Fields, cast_extra, gas_view, pad_rows


@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    """Static description of the physics of a scene.

    Attributes:
      kernel: smoothing kernel (its `dim` is the problem's dimension).
      box: the domain.
      fields_fn: density stage, (state, pairs, params) -> Fields.
      term: the composed physics term (see `physics.compose`).
      search: neighbour search.
      radius_fn: state -> [] search radius for the largest h; default kernel.support * max(h).
        Searches with `variable_h` scale it per particle by h_i / max(h).
      extra_fields: names of State.extra fields the terms read beyond those they declare
        (Term.extra_init, e.g. the time-dependent switches' "alpha"); `run` seeds the
        declared ones that a state lacks and checks the rest.
    """

    kernel: Kernel
    box: Box
    fields_fn: Callable
    term: Term
    search: Search
    radius_fn: Callable | None = None
    extra_fields: tuple = ()

    @property
    def displacement_fn(self):
        return from_box(self.box)[0]

    @property
    def shift_fn(self):
        return from_box(self.box)[1]

    def radius(self, state):
        state = gas_view(state)
        if state.n == 0:
            return jnp.zeros((), state.position.dtype)
        if self.radius_fn is not None:
            return self.radius_fn(state)
        return self.kernel.support * jnp.max(state.smoothing_length)

    @property
    def empty_slots(self) -> bool:
        """Gas rows may be empty (mass 0, converted into stars; state.py): only when a term
        declares the star fields (physics.star_formation). Static: without it the gas stage
        compiles as before."""
        return BIRTH_TIME in (self.term.extra_init or {})

    @property
    def evolved_fields(self) -> tuple:
        """Every State.extra field the model needs: `extra_fields` plus the terms' own."""
        declared = tuple(self.term.extra_init or ())
        return tuple(dict.fromkeys(tuple(self.extra_fields) + declared))

    def init_extra(self, state, params):
        """`state` with every missing State.extra field the terms declare set to its
        initial value (`init_term_extra` of the model's term)."""
        return init_term_extra(self.term, state, params)

    def gather_radius(self, smoothing_length, radius):
        """[n] radius within which particle i's density stage may need partners: the
        search radius scaled per particle (searches with `variable_h`) or uniform; the
        variable-h solve caps h_i so that support * h_i stays inside it."""
        if self.search.variable_h:
            return radius * smoothing_length / jnp.max(smoothing_length)
        return jnp.broadcast_to(radius, smoothing_length.shape)

    def allocate(self, state, *, grow: float = 1.0, previous=None,
                 compact: bool | None = None) -> NeighbourList:
        """Host side: a neighbour list sized for `state`, with the capacities of the two
        subsets each evaluation compacts the candidates into (see `evaluate`; `compact`
        as in `size_subsets`). A State without gas gets an empty list (no pairs, never
        overflowing)."""
        state = gas_view(state)
        if state.n == 0:
            return empty_list(state)
        nbrs = self.search.allocate_h(state.position, float(self.radius(state)),
                                      state.smoothing_length, grow=grow, previous=previous)
        return self.size_subsets(state, nbrs, grow=grow, previous=previous, compact=compact)

    def size_subsets(self, state, nbrs, *, grow: float = 1.0, previous=None,
                     compact: bool | None = None) -> NeighbourList:
        """Host: `nbrs` with gather/force capacities from the pairs it holds at `state`
        (head-room SUBSET_HEADROOM x grow; never below `previous`'s).

        compact: None (default) compacts lists of at least COMPACT_MIN_SLOTS candidate
        slots and evaluates smaller ones uncompacted (capacities None: the subsets masked
        in place, the same values); True / False force either."""
        if compact is None:
            compact = nbrs.capacity >= COMPACT_MIN_SLOTS
        if not compact:
            return dataclasses.replace(nbrs, gather_capacity=None, force_capacity=None)
        state = gas_view(state)
        count_gather, count_force = (int(c) for c in _subset_counts(self, state, nbrs))
        caps = []
        for count, old in ((count_gather, getattr(previous, "gather_capacity", None)),
                           (count_force, getattr(previous, "force_capacity", None))):
            caps.append(min(nbrs.capacity, grown_capacity(count, SUBSET_HEADROOM, old, grow)))
        # The force pairs are compacted from the gather pairs: more slots than those hold
        # would only ever be padding.
        caps[1] = min(caps[1], caps[0])
        return dataclasses.replace(nbrs, gather_capacity=caps[0], force_capacity=caps[1])


SUBSET_HEADROOM = 1.3
# Below this many candidate slots (a 1D tube of < 10^3 particles) the list is evaluated
# uncompacted: there compacting gains nothing per step (measured), and the subsets'
# capacities, which follow the pair counts (h solved at the start, a shock forming), would
# each recompile the step (experiments/results/compaction_threshold.md).
COMPACT_MIN_SLOTS = 8192


def _in_gather_radius(model, state, pairs, radius):
    """[P] bool: the candidate lies inside the gather radius of either particle,
    r_ij < max(G_i, G_j). Symmetric, so the subset holds every force pair
    (r < support max(h_i, h_j) with the solved h, which the solve keeps inside G) and the
    force subset can be compacted from it; the scatter-only pairs it adds lie outside
    the receiving particle's support and add exact zeros to its density."""
    g = model.gather_radius(state.smoothing_length, radius)
    return pairs.r < jnp.maximum(pairs.at_i(g), pairs.at_j(g))


def _subset_counts_impl(model, state, nbrs):
    """(pairs inside the gather radius, pairs inside the kernel support) at `state`."""
    pairs = make_pairs(state.position, nbrs, model.displacement_fn)
    gather = pairs.mask & _in_gather_radius(model, state, pairs, model.radius(state))
    return jnp.sum(gather), jnp.sum(within_support(model.kernel, pairs, state.smoothing_length))


_SUBSET_COUNTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _subset_counts(model, state, nbrs):
    # One jit per model, seeing it through a weak proxy, so it dies with the model (a
    # global jit with the model as a static argument keeps every model's executable).
    fn = _SUBSET_COUNTS.get(model)
    if fn is None:
        proxy = weakref.proxy(model)
        fn = _SUBSET_COUNTS[model] = jax.jit(lambda s, nb: _subset_counts_impl(proxy, s, nb))
    return fn(state, nbrs)


def empty_list(state) -> NeighbourList:
    """The neighbour list of a State without gas: no pairs, never overflowing."""
    dtype = state.position.dtype
    none = jnp.zeros((0,), jnp.int32)
    return NeighbourList(i=none, j=none, count=jnp.asarray(0, jnp.int32),
                         did_overflow=jnp.asarray(False),
                         reference_position=jnp.zeros((0, state.dim), dtype),
                         cutoff=jnp.zeros((), dtype))


def all_fields(state, gas_fields: Fields | None) -> Fields:
    """Fields with a row for every particle of `state`: the gas block's `gas_fields`
    (None without gas), collisionless rows density = pressure = sound speed = 0, omega 1
    and their own smoothing_length."""
    n = state.n
    if gas_fields is None:
        zero = jnp.zeros_like(state.internal_energy)
        return Fields(density=zero, pressure=zero, sound_speed=zero,
                      smoothing_length=state.smoothing_length, omega=jnp.ones_like(zero))
    g = state.n_gas
    return Fields(density=pad_rows(gas_fields.density, n),
                  pressure=pad_rows(gas_fields.pressure, n),
                  sound_speed=pad_rows(gas_fields.sound_speed, n),
                  smoothing_length=jnp.concatenate([gas_fields.smoothing_length,
                                                    state.smoothing_length[g:]]),
                  omega=pad_rows(gas_fields.omega, n, 1.0))


def init_term_extra(term, state, params):
    """`state` with every missing State.extra field `term` declares set to its initial
    value (Term.extra_init, a function of the state and params, broadcast to one value per
    particle); fields already present are kept."""
    missing = {k: f for k, f in (term.extra_init or {}).items() if k not in state.extra}
    if not missing:
        return state
    extra = dict(state.extra)
    for key, init in missing.items():
        value = cast_extra(init(state, params), state.internal_energy.dtype)
        if value.ndim == 0 or value.shape[0] != state.n:   # a per-particle field
            value = jnp.broadcast_to(value, state.internal_energy.shape)
        extra[key] = value
    return state.replace(extra=extra)


def evaluate(model: Model, state, nbrs: NeighbourList, params):
    """Rates of `state`: (Rates, Fields, dt_max [], updated NeighbourList).

    The candidate pairs (search radius, skin, head-room) are compacted twice, in order:
    into the pairs inside either particle's gather radius for the density stage, and from
    those into the pairs inside the kernel support (r < support max(h_i, h_j), solved h)
    for the terms, which also see the gather pairs as `pairs.wide` (the Cullen-Dehnen
    signal speed). Dropped pairs contribute exact zeros, so the density and forces are
    those of the full list bit for bit, for a fraction of the work. A subset
    that outgrows its capacity sets `did_overflow` (the host re-allocates).
    """
    fields, force, nbrs = evaluate_fields(model, state, nbrs, params)
    term = model.term if state.counts is None else compose(model.term)
    rates = term.rates(state, fields, force, params)
    dt_max = term.max_dt(state, fields, force, params)
    return rates, fields, dt_max, nbrs


def evaluate_fields(model: Model, state, nbrs: NeighbourList, params):
    """The density stage of `evaluate`: (Fields [every row of `state`], Pairs for the
    terms or None (no gas), NeighbourList with the overflow flag updated). Rows other
    than gas (State.counts) get their `all_fields` placeholders."""
    if state.counts is None:
        return gas_stage(model, state, nbrs, params)
    gas = gas_view(state)
    gas_fields, force = None, None
    if gas.n:
        gas_fields, force, nbrs = gas_stage(model, gas, nbrs, params)
    return all_fields(state, gas_fields), force, nbrs


def padded_h(state, real):
    """`state` with the padding rows' (real False) h set to the largest real h: a positive
    value that keeps their (discarded) fields finite; the search sees them with h = 0."""
    h = state.smoothing_length
    fill = jnp.max(jnp.where(real, h, 0.0))
    return state.replace(smoothing_length=jnp.where(real, h, fill))


def gas_stage(model: Model, state, nbrs: NeighbourList, params, real=None):
    """Neighbour update, density stage and force pairs of an all-gas `state`:
    (Fields, Pairs for the terms, NeighbourList with the overflow flag updated).

    `real` [n] bool (None: every row) marks the rows that hold particles; the others are
    padding (a device's rows in a sharded run, jaxsph.distributed): they carry h = 0, so
    the per-particle searches give them no partners, and every pair touching them is
    masked, so they change no real particle's value.
    """
    radius = model.radius(state)
    nbrs = model.search.update_h(state.position, radius, nbrs, state.smoothing_length)
    pairs = make_pairs(state.position, nbrs, model.displacement_fn)
    if real is not None:
        pairs = pairs.replace(mask=pairs.mask & pairs.at_i(real) & pairs.at_j(real),
                              active=real)
        state = padded_h(state, real)
    pairs, occupied = without_empty(model, state, pairs)
    overflow = jnp.asarray(False)
    in_gather = _in_gather_radius(model, state, pairs, radius)
    if nbrs.gather_capacity is not None:
        gather, full = pairs.select(in_gather, nbrs.gather_capacity)
        overflow = overflow | full
    else:   # the same pairs, masked in place: the terms see one set either way
        gather = pairs.replace(mask=pairs.mask & in_gather)
    fields = model.fields_fn(state, gather, params)
    if occupied is not None:
        fields = empty_fields(fields, occupied)
    force = pairs   # (uncompacted: every candidate; the terms' sums equal the compacted ones)
    if nbrs.force_capacity is not None:
        near = within_support(model.kernel, gather, fields.smoothing_length)
        force, full = gather.select(near, nbrs.force_capacity)
        overflow = overflow | full
    force = force.replace(wide=gather)
    return fields, force, nbrs.replace(did_overflow=nbrs.did_overflow | overflow)


def without_empty(model: Model, state, pairs):
    """(pairs, occupied [n] or None): with empty gas rows (mass 0; only when
    `model.empty_slots`) masked out of the pairs, so nobody sees them and they see nobody."""
    if not model.empty_slots:
        return pairs, None
    occupied = state.mass > 0
    return pairs.replace(mask=pairs.mask & pairs.at_i(occupied) & pairs.at_j(occupied)), occupied


def empty_fields(fields: Fields, occupied) -> Fields:
    """`fields` with every empty gas row (occupied [n] False) set to density 1 (a finite
    placeholder: nothing divides by 0), pressure and sound speed 0, omega 1, so its rates
    are 0, it sets no dt limit and the terms' pair sums never see it (no pairs)."""
    def put(value, fill):
        return jnp.where(occupied, value, jnp.asarray(fill, value.dtype))

    return fields.replace(density=put(fields.density, 1.0), pressure=put(fields.pressure, 0.0),
                          sound_speed=put(fields.sound_speed, 0.0),
                          omega=put(fields.omega, 1.0))
