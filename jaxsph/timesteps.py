"""Individual (hierarchical block) time steps: power-of-two bins, KDK leapfrog, active subsets.

Every particle i carries its own step dt_i = B / 2^k_i, k_i in [k_min, LEVELS], where B is the
length of the current output interval (so every output time is a synchronisation point hit
exactly) and k_min caps the longest step at `dt_max`. Time is counted in integer ticks of
B / 2^LEVELS; particle i's current step runs from tick t0_i to t1_i. Scheme (Springel 2005,
GADGET-2 sec. 4; Saitoh & Makino 2009; Durier & Dalla Vecchia 2012):

  opening kick   v_i <- v_i + a_i (t1_i - t0_i) tick / 2           (also u_i, extra fields)
  per sub-step   T' = min_i t1_i (the next synchronisation point);
                 drift everyone: x_i <- x_i + v_i (T' - T) tick;
                 active = {i : t1_i = T'}; predicted v~_j = v_j + a_j (T' - (t0_j + t1_j)/2) tick
                 for every j (the full-step value for active ones, a prediction for the rest);
                 rates of the active particles only; the inactive partners keep the fields
                 (rho, P, c, h, Omega) of their own last evaluation (default), or those
                 drifted with their div v as GADGET-2 does (`drift_fields`,
                 drift_partners=True), or P, c at the predicted u~_j (`predict_pressure`);
  closing kick   v_i <- v_i + a_i^new (t1_i - t0_i) tick / 2 for active i;
  new bin        k_i = ceil(log2(B / dt_i^own)) from the particle's own criteria (the terms'
                 `dt_limits`, the same formulas the global step minimises), then
                 k_i >= max_j k_j - 2 over the neighbours in the kernel support (Saitoh &
                 Makino 2009: neighbour steps within a factor 4), and a longer step only where
                 T' lies on its boundary (T' mod 2^(LEVELS - k) = 0), then its opening kick.
  wake-up        an inactive particle j next to an active i with k_i > k_j + 2 is moved to bin
                 k_i - 2 at once (Durier & Dalla Vecchia 2012): its step ends at the first
                 boundary of the new bin after T' (t1_j shrinks) and its opening kick is
                 corrected by a_j (t1_j^new - t1_j^old) tick / 2, so the kicks stay symmetric.

With one bin for all this is the global-step KDK leapfrog of `integrate.leapfrog` (one rate
evaluation per step instead of two, since the closing rates open the next step).

Static shapes: the active particles are gathered in order into one of a few capacity
classes (A particles, C pair slots; `capacity_classes`); the pairs of active i are their rows
of the neighbour list (sorted by i: contiguous segments found by `searchsorted`), so a
sub-step's pair work is O(C) for the smallest class that holds the active set. The last class
is the full list, so an active set never overflows (nothing is truncated); the neighbour list
itself overflows as in `simulate.run` (flagged, re-allocated, the chunk redone).

Limitations of this first version (checked before compilation, ValueError): no operators
(cooling, star formation), and no term that derives a per-particle quantity from pair sums
and reads it at the partner (the Balsara / Cullen-Dehnen switches: for an inactive partner
the restricted pairs give no value). Gravity (it ignores the pairs) is evaluated for every
target and used for the active ones, so it costs what it costs with the global step.
Bins are integers (no gradient flows through them): a gradient of a run is that of the
integrator with the bins held fixed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.density import fields_from_density
from jaxsph.model import Model
from jaxsph.neighbours import make_pairs
from jaxsph.physics import gravity
from jaxsph.physics import term as term_
from jaxsph.physics.common import within_support
from jaxsph.physics.switches import velocity_gradients
from jaxsph.state import Fields, Rates, integrated

LEVELS = 29                 # ticks per output interval: 2^29 (int32 sums stay below 2^31)
NEIGHBOUR_BIN_RATIO = 2     # Saitoh & Makino (2009): k_i >= max_j k_j - 2 (factor 4 in dt)
CLASS_FRACTIONS = (1.0 / 64.0, 1.0 / 16.0, 1.0 / 4.0)
PAIR_HEADROOM = 2.0         # pair slots of a class: P * fraction * this (active rows are
                            # often the dense ones), capped at P
MIN_CLASS = 32              # no class below this many active particles (compile time)
UNSUPPORTED_SWITCHES = ("balsara", "morris-monaghan", "cullen-dehnen", "cullen-dehnen-full")


class Carry(NamedTuple):
    """The state of an output interval between sub-steps (a pytree).

    Attributes:
      state: State at tick T: positions at T, velocities / u / extra after the opening kick
        of each particle's current step (half-step values); smoothing_length: the h of each
        particle's last evaluation.
      rates: Rates of each particle's last evaluation.
      fields: Fields of each particle's last evaluation.
      div_v: [n] each particle's SPH div v at its last evaluation (zeros unless the partners
        are drifted: `make_interval(drift_partners=True)`).
      t0, t1: [n] int32 ticks of the start and end of each particle's current step.
      k: [n] int32 bins.
      tick: [] tick T.
      t_start, block: [] start and length of the interval (state dtype).
    """

    state: object
    rates: Rates
    fields: Fields
    div_v: jax.Array
    t0: jax.Array
    t1: jax.Array
    k: jax.Array
    tick: jax.Array
    t_start: jax.Array
    block: jax.Array


def capacity_classes(n: int, pair_slots: int) -> tuple:
    """((A, C), ...) static capacity classes: A active particles with C pair slots, ascending,
    the last one (n, P) the full list."""
    classes = []
    for f in CLASS_FRACTIONS:
        a = max(1, math.ceil(n * f))
        c = max(1, min(pair_slots, math.ceil(pair_slots * f * PAIR_HEADROOM)))
        if MIN_CLASS <= a < n and (not classes or classes[-1] != (a, c)):
            classes.append((a, c))
    classes.append((n, pair_slots))
    return tuple(classes)


def check_model(model: Model, config: dict | None = None):
    """ValueError before compilation when the model holds what individual steps cannot do."""
    if model.term.operator is not None:
        raise ValueError("timesteps=individual does not support operator terms (cooling, star "
                         "formation, feedback) yet; use timesteps=global")
    if model.term.dt_limits is None:
        raise ValueError("timesteps=individual needs per-particle time-step limits: the "
                         "model's term has no dt_limits")
    if config is not None and config.get("switch", "none") in UNSUPPORTED_SWITCHES and (
            config.get("alpha", 0) > 0 or config.get("beta", 0) > 0):
        raise ValueError(f"timesteps=individual does not support the viscosity switch "
                         f"{config['switch']!r} (it reads a pair-summed factor at inactive "
                         f"partners); use switch=none, or timesteps=global")


def own_dt(model: Model, state, fields, pairs, params, term=None):
    """[n] each particle's own step limit: min over the terms' per-particle `dt_limits`
    (those of `term`, default the model's)."""
    limits = (model.term if term is None else term).dt_limits(state, fields, pairs, params)
    if not limits:
        return jnp.full(state.mass.shape, jnp.inf, state.position.dtype)
    return jnp.min(jnp.stack([jnp.asarray(v, state.position.dtype) for v in limits.values()]),
                   axis=0)


def split_long_range(model: Model, state, params):
    """(short, long): the model's term without its long-range parts (Term.long_range,
    direct-sum gravity) and those parts, when they can be evaluated at a subset of the
    particles (a State whose softening is one number: per-type softenings are per block,
    which a gathered subset does not keep); else (model.term, ())."""
    if state.counts is not None and "gravity" in params and jnp.ndim(
            gravity.particle_softening(state, params)):
        return model.term, ()
    return term_.split_long_range(model.term)


def long_range_at(long, state, params, active, capacity_a: int):
    """Rates [n] and own dt [n] of the long-range terms `long` at the `active` [n] particles
    only (at most capacity_a of them, gathered in order; zeros / inf elsewhere), the sources
    being every particle: O(capacity_a N) work instead of O(N^2)."""
    n = state.n
    idx = jnp.nonzero(active, size=capacity_a, fill_value=n)[0]
    take = jnp.minimum(idx, n - 1)
    targets = state.replace(position=state.position[take], velocity=state.velocity[take],
                            mass=state.mass[take], internal_energy=state.internal_energy[take],
                            smoothing_length=state.smoothing_length[take], extra={},
                            counts=None)
    dtype = state.position.dtype
    acc = jnp.zeros_like(state.position)
    du = jnp.zeros_like(state.internal_energy)
    dt = jnp.full((n,), jnp.inf, dtype)
    for term in long:
        rates, limits = term.long_range(targets, state, params)
        acc = acc.at[idx].add(rates.acceleration, mode="drop")
        du = du.at[idx].add(rates.energy_rate, mode="drop")
        for value in limits.values():
            dt = dt.at[idx].min(jnp.asarray(value, dtype), mode="drop")
    return Rates(acc, du, {}), dt


def bin_of(dt, block, k_min, levels=LEVELS):
    """[n] int32 smallest k >= k_min with block / 2^k <= dt (inf or NaN: k_min; clipped at
    `levels`) and [n] bool: dt below the shortest bin."""
    ratio = block / jnp.where(jnp.isfinite(dt) & (dt > 0), dt, block)
    k = jnp.ceil(jnp.log2(jnp.maximum(ratio, 1.0)) - 1e-12)
    # log2 rounding: make sure block / 2^k <= dt holds exactly.
    k = jnp.where(block / 2.0 ** k > dt, k + 1, k)
    k = jnp.clip(k, k_min, levels).astype(jnp.int32)
    too_short = jnp.isfinite(dt) & (dt < block / 2.0 ** levels)
    return k, too_short | (dt <= 0)


def span(k, levels=LEVELS):
    """Ticks of bin k: 2^(levels - k)."""
    return jnp.left_shift(jnp.int32(1), (levels - k).astype(jnp.int32))


def aligned_bin(tick, levels=LEVELS):
    """[] the longest bin whose boundaries include `tick` (tick 0: bin 0)."""
    ks = jnp.arange(levels + 1, dtype=jnp.int32)
    ok = (tick % span(ks, levels)) == 0
    return jnp.argmax(ok).astype(jnp.int32)


def _row_bounds(nbrs, n):
    """[n] first and one-past-last slot of each particle's row in the sorted list."""
    rows = jnp.arange(n, dtype=nbrs.i.dtype)
    lo = jnp.searchsorted(nbrs.i, rows, side="left")
    hi = jnp.minimum(jnp.searchsorted(nbrs.i, rows, side="right"), nbrs.count)
    return jnp.minimum(lo, hi).astype(jnp.int32), hi.astype(jnp.int32)


def active_rows(nbrs, active, lo, hi, capacity_a: int, capacity_c: int):
    """The neighbour list restricted to the rows of `active` [n] particles, in `capacity_c`
    slots (the caller guarantees the active set fits: at most capacity_a particles and
    capacity_c pairs). i stays sorted. Returns a NeighbourList without subset capacities."""
    n = active.shape[0]
    idx = jnp.nonzero(active, size=capacity_a, fill_value=n)[0]
    real_a = idx < n
    idx = jnp.minimum(idx, n - 1)
    length = jnp.where(real_a, hi[idx] - lo[idx], 0)
    ends = jnp.cumsum(length)
    starts = ends - length
    total = ends[-1]
    slot = jnp.arange(capacity_c, dtype=jnp.int32)
    a = jnp.minimum(jnp.searchsorted(ends, slot, side="right"), capacity_a - 1)
    pos = jnp.clip(lo[idx[a]] + slot - starts[a], 0, nbrs.capacity - 1)
    real = slot < total
    last = jnp.asarray(n - 1, nbrs.i.dtype)
    return nbrs.replace(i=jnp.where(real, nbrs.i[pos], last), j=jnp.where(real, nbrs.j[pos], last),
                        count=total.astype(jnp.int32), gather_capacity=None, force_capacity=None)


def _where_tree(mask, new, old):
    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - 1))
        return jnp.where(m, a, b)
    return jax.tree_util.tree_map(pick, new, old)


def evaluate_active(model: Model, state, nbrs, params, active, fields_old, rates_old,
                    bins_fn: Callable, div_old=None, *, everyone: bool = False):
    """Rates of the `active` [n] particles against everybody's (predicted) state.

    The smallest capacity class holding the active set is evaluated (`lax.switch`): density
    stage and terms over the active rows only; the fields of inactive partners are
    `fields_old` (their last evaluation). `bins_fn(pairs, near, dt_own, fields)` -> pytree of
    [n] arrays runs inside the class on its pairs (the limiter needs the neighbours).
    everyone=True (static: every particle is active) compiles the full class only.
    div_old: None, or [n] the held div v: then the active particles' SPH div v (Price 2012
    eq. 79) is evaluated too and returned with div_old elsewhere (else zeros).

    Returns:
      (rates [n] (active: new, others: rates_old), fields (likewise), dt_own [n] (valid for
      active), bins_fn's output, nbrs (updated), class index [], pairs used [], div v [n]).
    """
    n = state.n
    radius = model.radius(state)
    nbrs = model.search.update_h(state.position, radius, nbrs, state.smoothing_length)
    lo, hi = _row_bounds(nbrs, n)
    n_active = jnp.sum(active.astype(jnp.int32))
    n_pairs = jnp.sum(jnp.where(active, hi - lo, 0))
    classes = capacity_classes(n, nbrs.capacity)
    short, long = split_long_range(model, state, params)
    fits = jnp.asarray([(n_active <= a) & (n_pairs <= c) for a, c in classes])
    choice = jnp.argmax(fits).astype(jnp.int32)

    def branch(cap):
        a_cap, c_cap = cap

        def run(_):
            sub = nbrs if (a_cap, c_cap) == classes[-1] else active_rows(nbrs, active, lo, hi,
                                                                          a_cap, c_cap)
            pairs = make_pairs(state.position, sub, model.displacement_fn)
            new_fields = model.fields_fn(state, pairs, params)
            fields = _where_tree(active, new_fields, fields_old)
            if long and a_cap < n:      # long-range sums at the active targets only
                rates = short.rates(state, fields, pairs, params)
                dt_own = own_dt(model, state, fields, pairs, params, short)
                far_rates, far_dt = long_range_at(long, state, params, active, a_cap)
                rates, dt_own = rates + far_rates, jnp.minimum(dt_own, far_dt)
            else:
                rates = model.term.rates(state, fields, pairs, params)
                dt_own = own_dt(model, state, fields, pairs, params)
            near = within_support(model.kernel, pairs, fields.smoothing_length)
            extra = bins_fn(pairs, near, dt_own, fields)
            if div_old is None:
                div = jnp.zeros_like(state.mass)
            else:
                div = jnp.where(active, velocity_gradients(model.kernel, state, fields, pairs)[0],
                                div_old)
            return _where_tree(active, rates, rates_old), (fields, div), dt_own, extra

        return run

    if everyone:
        choice = jnp.int32(len(classes) - 1)
        rates, (fields, div), dt_own, extra = branch(classes[-1])(None)
    else:
        rates, (fields, div), dt_own, extra = jax.lax.switch(
            choice, [branch(c) for c in classes], None)
    return rates, fields, dt_own, extra, nbrs, choice, n_pairs, div


def drift_fields(state, fields, div_v, elapsed, params, variable_h: bool = True) -> Fields:
    """Fields of particles `elapsed` [n] after their last evaluation, drifted with their
    velocity divergence as GADGET-2 drifts inactive particles (Springel 2005, sec. 4):

        rho <- rho exp(-div v elapsed)            (continuity, d rho/dt = -rho div v)
        h   <- h exp(div v elapsed / d)           (variable h: rho h^d held; fixed h: held)

    and P, c the ideal-gas closure (params["eos"]) at the drifted rho and the state's
    (predicted) u; Omega held. First order exact for the SPH continuity equation (the
    density sum's time derivative is -rho div v with the grad-h div v of
    `physics.switches.velocity_gradients`), so the drifted rho misses the fresh sum by
    O(elapsed^2) where the held rho misses it by O(elapsed).

    Args:
      state: State at the drift's end (internal_energy: the predicted u).
      fields: Fields of the last evaluation; div_v [n] its div v; elapsed [n] time since.
      variable_h: drift h too (False: fixed h, h held).
    """
    factor = jnp.exp(-div_v * elapsed)
    h = fields.smoothing_length
    if variable_h:
        h = h * factor ** (-1.0 / state.position.shape[1])
    return fields_from_density(state.replace(smoothing_length=h), fields.density * factor,
                               params, omega=fields.omega)


def _kick(state, rates, dt, mask):
    """v, u, extra += dt [n] * rates where mask [n]."""
    dt = jnp.where(mask, dt, 0.0)
    extra = {k: v + dt.reshape((-1,) + (1,) * (v.ndim - 1)) * rates.extra[k]
             if integrated(v) else v for k, v in state.extra.items()} if state.extra else {}
    return state.replace(velocity=state.velocity + dt[:, None] * rates.acceleration,
                         internal_energy=state.internal_energy + dt * rates.energy_rate,
                         extra=extra)


def _limited_bins(k_own, k_now, active, pairs, near, t_now, k_min, levels=LEVELS):
    """New bins of the active particles: own criterion, the neighbour limiter against the
    current bins of the others (own bins of active ones), aligned with `t_now`."""
    k_mix = jnp.where(active, k_own, k_now)
    neighbour = pairs.max(jnp.where(near, pairs.at_j(k_mix), 0), initial=0)
    k_new = jnp.maximum(k_own, neighbour - NEIGHBOUR_BIN_RATIO)
    k_new = jnp.maximum(k_new, jnp.maximum(aligned_bin(t_now, levels), k_min))
    return jnp.minimum(k_new, levels).astype(jnp.int32)


def _wake_bins(k_new, active, pairs, near):
    """[n] the largest new bin of an active neighbour (pairs hold active rows only: the
    partner j of a pair (i <- j) is woken by i), -1 where none."""
    src = jnp.where(near & pairs.at_i(active), pairs.at_i(k_new), -1)
    out = jax.ops.segment_max(src, pairs.j, num_segments=pairs.n)
    return jnp.maximum(out, -1)


def make_interval(model: Model, *, limiter: bool = True, k_min: int = 0,
                  levels: int = LEVELS, predict_pressure: bool = False,
                  drift_partners: bool = False):
    """(begin, chunk): jit-able functions of one output interval.

    begin(state, nbrs, params, t_start, block) -> (Carry, nbrs, info): a full evaluation,
    the bins, the opening kicks. chunk(carry, nbrs, params, steps) -> (Carry, nbrs, info)
    for `steps` (static) sub-steps (those past the interval's end are skipped).
    info: {"updates": [] int32 active particle evaluations, "global_updates": [] float, what
    a global step at the smallest current bin would have cost (n per step), "substeps": []
    int32, "tripped": [] bool (a particle's own dt below the shortest bin), "classes": [n
    classes] int32 sub-steps per capacity class, "bins": [levels + 1] int32 particles per
    bin summed over sub-steps}.

    limiter=False switches off the Saitoh & Makino limiter and the wake-up (for the test
    that shows why they are needed). predict_pressure: the inactive partners' P and c are
    the ideal-gas closure (params["eos"]) of their held rho at their predicted u (False:
    held from their last evaluation, the default: see experiments/results/timesteps.md).
    drift_partners: the inactive partners' rho and h drifted with their last div v and P, c
    at the drifted rho and predicted u~ (GADGET-2); one more pair sum (div v) per evaluation.
    """
    # h drifts with rho where the density stage solves for h (smoothing.variable_density
    # marks its fields_fn); a fixed-h stage holds it.
    variable_h = bool(getattr(model.fields_fn, "variable_h", False))
    shift = jax.vmap(model.shift_fn)
    total = 1 << levels

    def tick_len(carry):
        return carry.block / float(total)

    def bins_for(active, k_now, t_now, block, _unused=None):
        def bins_fn(pairs, near, dt_own, fields):
            k_own, short = bin_of(dt_own, block, k_min, levels)
            if limiter:
                k_new = _limited_bins(k_own, k_now, active, pairs, near, t_now, k_min, levels)
                wake = _wake_bins(k_new, active, pairs, near)
            else:
                k_new = jnp.maximum(k_own, jnp.maximum(aligned_bin(t_now, levels), k_min))
                wake = jnp.full_like(k_new, -1)
            return k_new, wake, jnp.any(active & short)
        return bins_fn

    def begin(state, nbrs, params, t_start, block):
        n = state.n
        dtype = state.position.dtype
        t_start = jnp.asarray(t_start, dtype)
        block = jnp.asarray(block, dtype)
        everyone = jnp.ones((n,), bool)
        zeros_k = jnp.zeros((n,), jnp.int32)
        dummy_f = Fields(density=state.mass, pressure=state.mass, sound_speed=state.mass,
                         smoothing_length=state.smoothing_length, omega=state.mass)
        dummy_r = Rates(jnp.zeros_like(state.velocity), jnp.zeros_like(state.internal_energy),
                        {k: jnp.zeros_like(v) for k, v in state.extra.items()})
        state = state.replace(time=t_start)
        rates, fields, _, (k, _, tripped), nbrs, choice, _, div = evaluate_active(
            model, state, nbrs, params, everyone, dummy_f, dummy_r,
            bins_for(everyone, zeros_k, jnp.int32(0), block, None),
            jnp.zeros_like(state.mass) if drift_partners else None, everyone=True)
        t0 = jnp.zeros((n,), jnp.int32)
        t1 = span(k, levels)
        tick = block / float(total)
        state = _kick(state, rates, 0.5 * (t1 - t0).astype(dtype) * tick, everyone)
        state = state.replace(smoothing_length=fields.smoothing_length)
        carry = Carry(state, rates, fields, div, t0, t1, k, jnp.int32(0), t_start, block)
        return carry, nbrs, {"updates": jnp.int32(n), "tripped": tripped,
                             "bins": jnp.bincount(k, length=levels + 1).astype(jnp.int32)}

    def substep(carry, nbrs, params):
        state, rates_old, fields_old, div_old, t0, t1, k, t_now, t_start, block = carry
        dtype = state.position.dtype
        tick = block / float(total)
        n = state.n
        t_next = jnp.min(t1)
        drift = (t_next - t_now).astype(dtype) * tick
        position = shift(state.position, drift * state.velocity)
        active = t1 == t_next
        lag = (t_next.astype(dtype) - 0.5 * (t0 + t1).astype(dtype)) * tick
        state = state.replace(position=position)
        predicted = _kick(state, rates_old, lag, jnp.ones((n,), bool)).replace(
            time=t_start + t_next.astype(dtype) * tick)
        partner_fields = fields_old
        if drift_partners:
            # The inactive partners drifted from their last evaluation (at t0_j).
            partner_fields = drift_fields(predicted, fields_old, div_old,
                                          (t_next - t0).astype(dtype) * tick, params,
                                          variable_h)
            predicted = predicted.replace(smoothing_length=jnp.where(
                active, fields_old.smoothing_length, partner_fields.smoothing_length))
        elif predict_pressure and "eos" in params:
            # P_j, c_j of the inactive partners at their predicted u~_j (rho_j, h_j, Omega_j
            # held from their last evaluation): the ideal-gas closure of jaxsph.density.
            partner_fields = fields_from_density(
                predicted.replace(smoothing_length=fields_old.smoothing_length),
                fields_old.density, params, omega=fields_old.omega)
        rates, fields, _, (k_new, wake, tripped), nbrs, choice, n_pairs, div = evaluate_active(
            model, predicted, nbrs, params, active, partner_fields, rates_old,
            bins_for(active, k, t_next, block, None), div_old if drift_partners else None)
        if partner_fields is not fields_old:
            # The carry keeps each inactive particle's own last evaluation, not its prediction.
            fields = _where_tree(active, fields, fields_old)
        half_old = 0.5 * (t1 - t0).astype(dtype) * tick
        # Closing kick of the active ones (their half-step values are in `state`).
        closed = _kick(state, rates, half_old, active)
        end = t_next == total
        k_new = jnp.where(active, k_new, k)
        t0_new = jnp.where(active, t_next, t0)
        t1_new = jnp.where(active, t_next + jnp.where(end, 0, span(k_new, levels)), t1)
        half_new = 0.5 * (t1_new - t0_new).astype(dtype) * tick
        opened = _kick(closed, rates, half_new, active & ~end)
        # Wake-up (Durier & Dalla Vecchia 2012): inactive particles next to a much shorter bin.
        k_wake = wake - NEIGHBOUR_BIN_RATIO
        woken = (~active) & (k_wake > k)
        s_w = span(jnp.clip(k_wake, 0, levels), levels)
        t1_w = (t_next // s_w + 1) * s_w
        woken = woken & (t1_w < t1)
        t1_fin = jnp.where(woken, t1_w, t1_new)
        k_fin = jnp.where(woken, k_wake, k_new)
        opened = _kick(opened, rates_old, 0.5 * (t1_w - t1).astype(dtype) * tick, woken)
        # Global-step equivalent of this sub-step: n particles per step of the shortest bin.
        k_short = jnp.max(k)
        g = n * (t_next - t_now).astype(jnp.float32) / span(k_short, levels).astype(jnp.float32)
        opened = opened.replace(smoothing_length=jnp.where(active, fields.smoothing_length,
                                                           state.smoothing_length),
                                time=t_start + t_next.astype(dtype) * tick)
        new = Carry(opened, rates, fields, div, t0_new, t1_fin, k_fin, t_next, t_start, block)
        info = {"updates": jnp.sum(active.astype(jnp.int32)).astype(jnp.int32), "global_updates": g.astype(jnp.float32),
                "tripped": tripped, "choice": choice.astype(jnp.int32),
                "bins": jnp.bincount(k_fin, length=levels + 1).astype(jnp.int32)}
        return new, nbrs, info

    def chunk(carry, nbrs, params, steps: int):
        n_classes = len(capacity_classes(carry.state.n, nbrs.capacity))

        def body(acc, _):
            carry, nbrs, updates, g, subs, tripped, classes, bins = acc
            from jaxsph.simulate import _finite
            go = (carry.tick < total) & ~nbrs.did_overflow & ~tripped & _finite(carry.state)

            def advance(args):
                c, nb = args
                return substep(c, nb, params)

            def skip(args):
                c, nb = args
                return c, nb, {"updates": jnp.int32(0), "global_updates": jnp.float32(0.0),
                               "tripped": jnp.asarray(False), "choice": jnp.int32(0),
                               "bins": jnp.zeros((levels + 1,), jnp.int32)}

            carry, nbrs, info = jax.lax.cond(go, advance, skip, (carry, nbrs))
            classes = classes.at[info["choice"]].add(go.astype(jnp.int32))
            return (carry, nbrs, updates + info["updates"], g + info["global_updates"],
                    subs + go.astype(jnp.int32), tripped | info["tripped"], classes,
                    bins + info["bins"]), None

        init = (carry, nbrs, jnp.int32(0), jnp.float32(0.0), jnp.int32(0), jnp.asarray(False),
                jnp.zeros((n_classes,), jnp.int32), jnp.zeros((levels + 1,), jnp.int32))
        (carry, nbrs, updates, g, subs, tripped, classes, bins), _ = jax.lax.scan(
            body, init, None, length=steps)
        return carry, nbrs, {"updates": updates, "global_updates": g, "substeps": subs,
                             "tripped": tripped, "classes": classes, "bins": bins}

    return begin, chunk


@dataclasses.dataclass
class IndividualStats:
    """Counters of an individual-step run (`RunResult.timesteps`).

    Attributes:
      particle_updates: rate evaluations of single particles (active counts summed, plus n
        per output interval for its opening full evaluation).
      global_step_particle_updates: n per step of the shortest bin in use, summed: what a
        global step at the smallest (power-of-two) dt would have cost, one evaluation per step.
      substeps: synchronisation points (sub-steps).
      class_substeps: sub-steps per capacity class [(A, C, count)].
      bin_history: [(time, [particles per bin])] at the end of every chunk.
    """

    particle_updates: int = 0
    global_step_particle_updates: float = 0.0
    substeps: int = 0
    class_substeps: dict = dataclasses.field(default_factory=dict)
    bin_history: list = dataclasses.field(default_factory=list)


def run_individual(model: Model, state, params, *, output_times: Sequence[float],
                   steps_per_chunk: int = 64, dt_max: float | None = None,
                   limiter: bool = True, on_output: Callable | None = None,
                   on_chunk: Callable | None = None, on_snapshot: Callable | None = None,
                   max_reallocations: int = 20, max_steps: int = 10_000_000,
                   start_step: int = 0, start_output_index: int = 0,
                   start_reallocations: int = 0, reallocate_at_outputs: bool = True,
                   config: dict | None = None, drift_partners: bool = False, **_ignored):
    """`simulate.run` with individual time steps (see the module docstring).

    Args as `simulate.run`, plus:
      dt_max: longest step allowed (None: the output interval).
      limiter: the Saitoh & Makino limiter and wake-up (default True).
      drift_partners: drift the inactive partners' rho and h with div v (`make_interval`).
      config: the scene's config, checked by `check_model`.
      reallocate_at_outputs: as in `simulate.run` (a fresh list per interval makes a restart
        from any output bit for bit; False keeps the list, and the compiled interval, unless
        it overflows: a new capacity recompiles every capacity class).
      Other keywords of `simulate.run` (integrator, progress, dt_min) are accepted and
      ignored: the scheme is KDK, the floor is the shortest bin.
    Returns:
      simulate.RunResult with `timesteps` = IndividualStats; `steps` counts sub-steps.
    """
    from jaxsph import simulate
    from jaxsph.validate import check_run_setup

    times = simulate.check_run_arguments(state, params, output_times, steps_per_chunk)
    check_model(model, config)
    t0 = float(state.time)
    if dt_max is not None and not (math.isfinite(dt_max) and dt_max > 0):
        raise ValueError(f"dt_max must be a finite number > 0 or None, got {dt_max!r}")
    state = model.init_extra(state, params)
    check_run_setup(model, state)
    fields_fn = simulate.make_fields(model, dt_max=False)
    stats = IndividualStats()
    steps, reallocations, outputs = int(start_step), int(start_reallocations), []
    compiled = {}
    nbrs = model.allocate(state)
    t_prev = t0
    for local, t_target in enumerate(times):
        index = start_output_index + local
        block = t_target - t_prev
        k_min = 0 if dt_max is None else max(0, math.ceil(math.log2(block / dt_max) - 1e-12))
        if k_min not in compiled:
            begin, chunk = make_interval(model, limiter=limiter, k_min=k_min,
                                         drift_partners=drift_partners)
            compiled[k_min] = (jax.jit(begin), jax.jit(chunk, static_argnums=3))
        begin, chunk = compiled[k_min]
        retries = 0
        while True:
            carry, new_nbrs, info = begin(state, nbrs, params, t_prev, block)
            if not bool(new_nbrs.did_overflow):
                break
            retries, reallocations = retries + 1, reallocations + 1
            if retries > max_reallocations:
                raise RuntimeError("neighbour list keeps overflowing")
            nbrs = simulate._reallocate(model, state, float(model.radius(state)), retries, nbrs)
        nbrs = new_nbrs
        _check_tripped(info, model, state, nbrs, params, steps)
        stats.particle_updates += int(info["updates"])
        retries = 0
        while int(carry.tick) < (1 << LEVELS):
            new, new_nbrs, info = chunk(carry, nbrs, params, steps_per_chunk)
            if bool(new_nbrs.did_overflow):
                retries, reallocations = retries + 1, reallocations + 1
                if retries > max_reallocations:
                    raise RuntimeError("neighbour list keeps overflowing: one chunk "
                                       f"overflowed {max_reallocations} times in a row")
                s = carry.state
                radius = max(float(model.radius(s)), float(model.radius(new.state)))
                nbrs = simulate._reallocate(model, s, radius, retries, nbrs)
                continue
            retries = 0
            if not bool(simulate._finite(new.state)):
                raise simulate.NonFiniteError(
                    simulate.describe_non_finite(new.state, steps + int(info["substeps"])),
                    step=steps, time=float(new.state.time),
                    fields=simulate.non_finite_fields(new.state), last_good_state=carry.state)
            _check_tripped(info, model, new.state, new_nbrs, params, steps)
            carry, nbrs = new, new_nbrs
            steps += int(info["substeps"])
            stats.substeps += int(info["substeps"])
            stats.particle_updates += int(info["updates"])
            stats.global_step_particle_updates += float(info["global_updates"])
            classes = capacity_classes(state.n, nbrs.capacity)
            for (a, c), count in zip(classes, np.asarray(info["classes"])):
                key = f"{a}x{c}"
                stats.class_substeps[key] = stats.class_substeps.get(key, 0) + int(count)
            stats.bin_history.append((float(carry.state.time),
                                      np.bincount(np.asarray(carry.k),
                                                  minlength=LEVELS + 1).tolist()))
            if steps > max_steps:
                raise simulate.StepLimitError(f"more than max_steps = {max_steps} sub-steps")
            if on_chunk is not None:
                on_chunk(carry.state, steps)
        state = carry.state.replace(time=jnp.asarray(t_target, state.time.dtype))
        state, nbrs = simulate.finish_output(
            model, state, nbrs, params, fields_fn, outputs=outputs, index=index,
            info={"step": steps, "output_index": index, "reallocations": reallocations},
            on_output=on_output, on_snapshot=on_snapshot,
            reallocate=reallocate_at_outputs and local + 1 < len(times))
        t_prev = t_target
    return simulate.RunResult(outputs=outputs, steps=steps, reallocations=reallocations,
                              final_state=state, timesteps=stats)


def _check_tripped(info, model, state, nbrs, params, steps):
    if bool(info["tripped"]):
        from jaxsph import simulate
        report = simulate.timestep_report(model, state, nbrs, params)
        raise simulate.TimeStepError(
            f"a particle's own time step fell below the shortest bin (output interval / "
            f"2^{LEVELS}) near t = {float(state.time):.6g}; limiting: "
            + ", ".join(f"{k}: dt = {v['dt']:.3g}" for k, v in report.items()
                        if k not in ("dt_max", "fields")),
            step=steps, time=float(state.time), report=report, state=state)
