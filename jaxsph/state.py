"""Pytrees that flow through a run: the particle `State`, the per-evaluation `Fields`,
the neighbour `Pairs` geometry and the `Rates` a physics term returns.

All are frozen dataclasses registered with JAX; update them with `.replace(...)`.
Per-term extra fields (e.g. a time-dependent viscosity alpha) live in the `extra`
dicts under the term's name, with matching keys in `State.extra` and `Rates.extra`.

Particle types: one State holds contiguous blocks, gas first, then dark matter, then stars
(`PARTICLE_TYPES`), with the static block sizes in `State.counts` (None: every particle is
gas, the layout of a pure SPH run). Every per-particle array has a row per particle of every
type; `gas_view` is the gas block alone, which is all that density, h, neighbour search,
hydro and the operators ever see (physics.term.compose); gravity terms act on all rows.
Collisionless rows carry internal_energy = 0 and smoothing_length = 0 (they have no h).

Empty slots (star formation, physics.star_formation): a State may hold rows of mass 0 --
a gas particle converted into a star (its row stays, "empty", excluded from density, h and
hydro by `model.gas_stage`) and a star slot not yet used (`with_star_slots`). Arrays never
change shape: a conversion moves the mass from a gas row into a free star row (GADGET marks
converted particles with mass 0 the same way before it compacts them). State.extra fields
that are not floating point (a PRNG key) are carried, never integrated (`integrated`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array

# Block order in a State; SWIFT/GADGET PartType number of each (io.py writes one group each).
PARTICLE_TYPES = ("gas", "dark_matter", "stars")
SWIFT_PART_TYPE = {"gas": 0, "dark_matter": 1, "stars": 4}
# State.extra fields of the star rows (physics.star_formation; io.py writes them to
# PartType4 under SWIFT's names BirthTimes, InitialMasses).
BIRTH_TIME, INITIAL_MASS = "birth_time", "initial_mass"
# The energy ledger: State.extra fields holding, per particle, a specific energy that an
# operator took out of u (+1: cooling's radiated energy; the gas's u when it became a star,
# on the star row) or put into it (-1: supernova energy received). Each moves with the
# mass when gas becomes a star (physics.star_formation.convert), so
#     sum_i m_i (v_i^2 / 2 + u_i) + W + sum_k sign_k sum_i m_i extra[k]_i
# is what the operators leave unchanged (diagnostics.energies "budget").
RADIATED, INJECTED, BIRTH_INTERNAL_ENERGY = "radiated", "injected", "birth_internal_energy"
ENERGY_LEDGER = {RADIATED: 1.0, BIRTH_INTERNAL_ENERGY: 1.0, INJECTED: -1.0}

# State.extra fields counting, per particle, what did not fit a static capacity: a run stops
# with simulate.CapacityError when one is > 0 (problems travel as flags, never silently).
STAR_OVERFLOW = "star_overflow"
CAPACITY_FLAGS = {STAR_OVERFLOW: (
    "gas particle(s) drawn to become stars found no free star slot (the conversion was not "
    "made); give the state more slots: physics.star_formation.with_star_slots(state, "
    "capacity)")}


def require_extra(state, key: str, who: str):
    """state.extra[key], or a ValueError naming the remedy when the state lacks it (at trace
    time: the keys of State.extra are static). A term's operator reads the fields it declares
    (Term.extra_init) this way, so a state that skipped Model.init_extra is refused, not
    given a silent zero."""
    if key not in state.extra:
        raise ValueError(f"{who} needs State.extra[{key!r}], which this state lacks (it has "
                         f"{sorted(state.extra)}); Model.init_extra(state, params) adds every "
                         "field the model's terms declare (simulate.run does it first)")
    return state.extra[key]


def integrated(value) -> bool:
    """True for a State.extra field the integrators advance with its rate (floating point);
    an integer field (a PRNG key) is only carried."""
    return jnp.issubdtype(jnp.result_type(value), jnp.inexact)


def _register(cls):
    cls = dataclasses.dataclass(frozen=True)(cls)
    cls.replace = lambda self, **changes: dataclasses.replace(self, **changes)
    return jax.tree_util.register_dataclass(cls)


@_register
class State:
    """Particle state.

    Attributes:
      position: [n, dim] coordinates.
      velocity: [n, dim].
      mass: [n].
      internal_energy: [n] specific internal energy u.
      smoothing_length: [n] h (kernel support is `kernel.support * h`).
      time: [] simulation time.
      extra: dict of per-term evolved fields, e.g. {"alpha": [n]}.
      counts: static (n_gas, n_dark_matter, n_stars), the sizes of the contiguous type
        blocks in `PARTICLE_TYPES` order, or None: all n particles are gas.
    """

    position: Array
    velocity: Array
    mass: Array
    internal_energy: Array
    smoothing_length: Array
    time: Array
    extra: dict = dataclasses.field(default_factory=dict)
    counts: tuple | None = dataclasses.field(default=None, metadata={"static": True})

    @property
    def n(self) -> int:
        return self.position.shape[0]

    @property
    def n_gas(self) -> int:
        """Static number of gas particles (the first rows)."""
        return self.n if self.counts is None else self.counts[0]

    def type_slices(self) -> dict:
        """{type: slice of its rows} for every type with particles (static)."""
        if self.counts is None:
            return {"gas": slice(0, self.n)}
        out, start = {}, 0
        for name, count in zip(PARTICLE_TYPES, self.counts):
            if count:
                out[name] = slice(start, start + count)
            start += count
        return out

    @property
    def dim(self) -> int:
        return self.position.shape[1]


@_register
class Fields:
    """Quantities derived from a state at one rates evaluation (density stage + EOS).

    Attributes:
      density: [n] rho_i = sum_j m_j W(r_ij, h_i).
      pressure: [n] P_i.
      sound_speed: [n] c_i.
      smoothing_length: [n] the h used (solved h for variable smoothing).
      omega: [n] grad-h factor Omega_i (ones for fixed h).
    """

    density: Array
    pressure: Array
    sound_speed: Array
    smoothing_length: Array
    omega: Array


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["i", "j", "mask", "dx", "r", "wide", "active"], meta_fields=["n"])
@dataclasses.dataclass(frozen=True)
class Pairs:
    """Geometry of candidate pairs: a flat list of directed pairs (i <- j), sorted by i.

    Every pair within the search radius appears once in each direction, so a term
    writes the contribution of partner j to particle i for one pair and reduces it
    with `sum` / `max`; memory and work follow the real pairs, not the widest row.
    The engine owns the layout: terms read particle data through `at_i` / `at_j` and
    never index the arrays themselves. Padded slots (beyond the list's count) carry
    i = j = n - 1 (keeps i sorted) and mask False.

    Attributes:
      i: [P] int32 receiving particle, ascending.
      j: [P] int32 partner.
      mask: [P] bool, True for a real candidate pair (j != i).
      dx: [P, dim] r_i - r_j (minimum image in periodic boxes), 0 on padded slots.
      r: [P] |r_i - r_j|, exactly 0 on padded slots.
      n: static number of particles.
      wide: the candidate pairs these were selected from (`select`), or None: a term that
        needs the wider neighbourhood (the Cullen-Dehnen signal speed) reads it there.
      active: [n] bool, the rows that hold particles, or None (all do). A device's rows in a
        sharded run end with padding rows (jaxsph.distributed): no pair touches them and
        iterative per-particle solves (the variable-h Newton loop) do not wait for them.
    """

    i: Array
    j: Array
    mask: Array
    dx: Array
    r: Array
    n: int
    wide: "Pairs | None" = None
    active: Array | None = None

    def replace(self, **changes) -> "Pairs":
        return dataclasses.replace(self, **changes)

    def select(self, keep, capacity: int):
        """The pairs where `keep` [P] (and mask), compacted in order into `capacity` slots.

        Order is kept, so i stays sorted and every sum over the subset adds the same terms
        in the same order as over the full list minus the dropped ones; a dropped pair that
        contributes an exact zero (outside the kernel's support) leaves sums bit for bit.
        Returns:
          (Pairs with capacity slots, overflow []: more kept pairs than slots).
        """
        if self.i.shape[0] == 0:     # no candidate at all (e.g. a single particle)
            return self, jnp.asarray(False)
        keep = keep & self.mask
        dest = jnp.cumsum(keep.astype(jnp.int32)) - 1
        count = dest[-1] + 1
        dest = jnp.where(keep & (dest < capacity), dest, capacity)
        slots = jnp.arange(self.i.shape[0], dtype=jnp.int32)
        take = jnp.full((capacity,), 0, jnp.int32).at[dest].set(slots, mode="drop")
        real = jnp.arange(capacity) < count
        last = jnp.asarray(self.n - 1, self.i.dtype)
        sub = Pairs(i=jnp.where(real, self.i[take], last), j=jnp.where(real, self.j[take], last),
                    mask=real, dx=jnp.where(real[:, None], self.dx[take], 0.0),
                    r=jnp.where(real, self.r[take], 0.0), n=self.n, active=self.active)
        return sub, count > capacity

    def at_i(self, values):
        """Per-particle values [n, ...] at the receiving particle of each pair: [P, ...]."""
        return values[self.i]

    def at_j(self, values):
        """Per-particle values [n, ...] at the partner of each pair: [P, ...]."""
        return values[self.j]

    def _masked(self, values, fill):
        values = jnp.asarray(values)
        mask = self.mask.reshape(self.mask.shape + (1,) * (values.ndim - 1))
        return jnp.where(mask, values, jnp.asarray(fill, values.dtype))

    def sum(self, values):
        """sum_j values_ij per receiving particle i: [P, ...] -> [n, ...] (padded slots
        contribute nothing; a segment sum over the sorted i)."""
        return jax.ops.segment_sum(self._masked(values, 0), self.i, num_segments=self.n,
                                   indices_are_sorted=True)

    def sums(self, *values):
        """Several `sum`s in one reduction: values[k] [P] or [P, m_k] -> [n] or [n, m_k].

        The columns are stacked and reduced by one segment sum, so each result equals its
        separate `sum` bit for bit (every column adds the same terms in the same order),
        while XLA's CPU scatter costs about as much for [P, 4] as for one [P] column
        (the hydro term with its two sums fused: 2x faster; results/pair_reductions.md).
        """
        cols = [v.reshape(v.shape[0], math.prod(v.shape[1:]))      # [P, m_k]; P may be 0
                for v in map(jnp.asarray, values)]
        dtype = jnp.result_type(*cols)
        total = self.sum(jnp.concatenate([c.astype(dtype) for c in cols], axis=1))
        out, start = [], 0
        for v, c in zip(values, cols):
            width = c.shape[1]
            part = total[:, start:start + width]
            out.append(part[:, 0] if jnp.ndim(v) == 1 else part.reshape((self.n,) + v.shape[1:]))
            start += width
        return tuple(out)

    def max(self, values, initial=0.0):
        """max(initial, max_j values_ij) per receiving particle: [P] -> [n]."""
        out = jax.ops.segment_max(self._masked(values, initial), self.i,
                                  num_segments=self.n, indices_are_sorted=True)
        return jnp.maximum(out, jnp.asarray(initial, out.dtype))


@_register
class Rates:
    """Time derivatives returned by a physics term; terms' rates are summed.

    Attributes:
      acceleration: [n, dim] dv/dt.
      energy_rate: [n] du/dt.
      extra: dict of d(extra field)/dt, keys matching `State.extra`.
    """

    acceleration: Array
    energy_rate: Array
    extra: dict = dataclasses.field(default_factory=dict)

    def __add__(self, other: "Rates") -> "Rates":
        extra = dict(self.extra)
        for key, value in other.extra.items():
            extra[key] = extra[key] + value if key in extra else value
        return Rates(self.acceleration + other.acceleration,
                     self.energy_rate + other.energy_rate, extra)


def gas_view(state: State) -> State:
    """The gas block of `state` (first n_gas rows of every per-particle array), as an
    all-gas State (counts None); `state` itself when it is all gas."""
    if state.counts is None:
        return state
    g = state.counts[0]
    return State(position=state.position[:g], velocity=state.velocity[:g],
                 mass=state.mass[:g], internal_energy=state.internal_energy[:g],
                 smoothing_length=state.smoothing_length[:g], time=state.time,
                 extra={k: v[:g] for k, v in state.extra.items()})


def with_gas(state: State, gas: State) -> State:
    """`state` with its gas block replaced by the all-gas State `gas` (time from `gas`)."""
    if state.counts is None:
        return gas
    g = state.counts[0]

    def put(full, part):
        return full.at[:g].set(part) if g else full

    return state.replace(position=put(state.position, gas.position),
                         velocity=put(state.velocity, gas.velocity),
                         mass=put(state.mass, gas.mass),
                         internal_energy=put(state.internal_energy, gas.internal_energy),
                         smoothing_length=put(state.smoothing_length, gas.smoothing_length),
                         time=gas.time,
                         extra={k: put(v, gas.extra[k]) for k, v in state.extra.items()})


def pad_rows(value, n: int, fill=0.0):
    """[m, ...] -> [n, ...] with rows m .. n-1 set to `fill` (collisionless rows)."""
    value = jnp.asarray(value)
    extra = n - value.shape[0]
    if extra == 0:
        return value
    return jnp.concatenate([value, jnp.full((extra,) + value.shape[1:], fill, value.dtype)])


def pad_rates(rates: "Rates", n: int) -> "Rates":
    """Rates of the gas block [n_gas, ...] extended with zeros to all n particles."""
    return Rates(pad_rows(rates.acceleration, n), pad_rows(rates.energy_rate, n),
                 {k: pad_rows(v, n) for k, v in rates.extra.items()})


def zero_rates(state: State) -> Rates:
    """Rates of zeros shaped like `state` (extra rates zero for every extra field)."""
    return Rates(jnp.zeros_like(state.velocity), jnp.zeros_like(state.internal_energy),
                 {k: jnp.zeros_like(v) for k, v in state.extra.items()})


def make_state(position, velocity, mass, internal_energy, smoothing_length, time=0.0,
               extra: dict[str, Any] | None = None, dtype=None,
               counts: tuple | None = None) -> State:
    """Build a `State` from array-likes, casting floats to one dtype.

    Args:
      position: [n, dim] (a [n] array is read as dim = 1).
      velocity: [n, dim] or [n] for dim = 1.
      mass, internal_energy, smoothing_length: [n] or scalars broadcast to [n].
      time: scalar.
      dtype: float dtype; default the dtype of `position` (float64 needs jax_enable_x64).
      counts: (n_gas, n_dark_matter, n_stars) type blocks (see `State`), or None (all gas).
    """
    position = jnp.asarray(position, dtype=dtype)
    if position.ndim == 1:
        position = position[:, None]
    dtype = position.dtype
    n = position.shape[0]
    velocity = jnp.asarray(velocity, dtype).reshape(position.shape)

    def per_particle(x):
        return jnp.broadcast_to(jnp.asarray(x, dtype), (n,))

    return State(position=position, velocity=velocity, mass=per_particle(mass),
                 internal_energy=per_particle(internal_energy),
                 smoothing_length=per_particle(smoothing_length),
                 time=jnp.asarray(time, dtype),
                 extra={k: cast_extra(v, dtype) for k, v in (extra or {}).items()},
                 counts=_check_counts(counts, n))


def cast_extra(value, dtype):
    """A State.extra value in the state's float `dtype`; integer fields (a PRNG key) keep
    their integer dtype."""
    value = jnp.asarray(value)
    if jnp.issubdtype(value.dtype, jnp.integer) or value.dtype == bool:
        return value
    return value.astype(dtype)


def _check_counts(counts, n):
    if counts is None:
        return None
    counts = tuple(counts)
    if (len(counts) != len(PARTICLE_TYPES)
            or any(not isinstance(c, (int, np.integer)) or isinstance(c, bool) or c < 0
                   for c in counts) or sum(counts) != n):
        raise ValueError(f"counts must be {len(PARTICLE_TYPES)} ints >= 0 "
                         f"({', '.join(PARTICLE_TYPES)}) adding up to n = {n}, got {counts!r}")
    return tuple(int(c) for c in counts)


def particles(*, gas: State | None = None, dark_matter=None, stars=None, dtype=None) -> State:
    """One State of gas (a State, all gas) followed by collisionless blocks.

    Args:
      gas: all-gas State or None.
      dark_matter, stars: None or (position [m, dim], velocity [m, dim], mass [m] or []).
      dtype: float dtype (default: the gas state's, else that of the first position).
    Returns:
      State with counts (n_gas, n_dark_matter, n_stars); collisionless rows have u = 0,
      h = 0 and zeros in every State.extra field.
    """
    blocks = [b for b in (dark_matter, stars) if b is not None]
    if gas is None and not blocks:
        raise ValueError("particles() needs gas or at least one collisionless block")
    if dtype is None:
        dtype = gas.position.dtype if gas is not None else jnp.asarray(blocks[0][0]).dtype
    dim = gas.dim if gas is not None else np.shape(blocks[0][0])[-1]
    parts = {k: [] for k in ("position", "velocity", "mass", "internal_energy",
                              "smoothing_length")}
    extra = {}
    counts = [0, 0, 0]
    if gas is not None:
        for k in parts:
            parts[k].append(jnp.asarray(getattr(gas, k), dtype))
        counts[0] = gas.n
    for slot, block in ((1, dark_matter), (2, stars)):
        if block is None:
            continue
        x, v, m = block
        x = jnp.asarray(x, dtype).reshape(-1, dim)
        count = x.shape[0]
        parts["position"].append(x)
        parts["velocity"].append(jnp.asarray(v, dtype).reshape(count, dim))
        parts["mass"].append(jnp.broadcast_to(jnp.asarray(m, dtype), (count,)))
        parts["internal_energy"].append(jnp.zeros((count,), dtype))
        parts["smoothing_length"].append(jnp.zeros((count,), dtype))
        counts[slot] = count
    n = sum(counts)
    if gas is not None:
        extra = {k: pad_rows(jnp.asarray(v, dtype), n) for k, v in gas.extra.items()}
    time = gas.time if gas is not None else 0.0
    return State(**{k: jnp.concatenate(v) for k, v in parts.items()},
                 time=jnp.asarray(time, dtype), extra=extra, counts=tuple(counts))
