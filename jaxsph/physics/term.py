"""A physics term and the combinator that sums terms.

A `Term` knows how to add its rates and, if it limits the step, its largest stable
dt. A scene is a tuple of terms; `compose(*terms)` sums their rates and takes the
minimum dt. A term that is off is simply not in the tuple, so it is absent from the
compiled step (SWIFT's `none` flavour; diffrax `MultiTerm`).

rates(state, fields, pairs, params) -> Rates
max_dt(state, fields, pairs, params) -> [] or None
dt_limits(state, fields, pairs, params) -> {criterion: [n] per-particle dt} or None
extra_init: {field: init(state, params) -> [n]}, or None: the State.extra fields the term
    evolves and their initial values (`Model.init_extra` fills the missing ones; `run` does).
energy(state, params) -> {name: []}, or None: energies the term adds to the diagnostics
    (gravity: "potential").
operator(state, fields, params, dt) -> state, or None: a process integrated on its own
    (cooling, star formation, feedback), which the integrators apply as a Strang split,
    half a step before and half after the hydro step (integrate.py). `fields` carries the
    density of the state it is applied to. A scene without operators compiles as before.

long_range(targets, sources, params) -> (Rates [n_t], {criterion: [n_t]}), or None: a
    long-range term (direct-sum gravity) whose rates and dt limits at `targets` (a State) are
    sums over every particle of `sources` (a State; the targets are among them). Its
    `rates` / `dt_limits` are long_range(state, state, params); a run on several devices
    (jaxsph.distributed) calls it with a device's own rows as targets and every device's
    particles gathered as sources, since a halo of neighbours does not reach far enough.
parts: the terms a composition was made of (flattened; () for a single term), so a run can
    re-compose a subset (jaxsph.distributed: the short-range parts on the local rows).

particles: "gas" (default) or "all". A State with collisionless blocks (State.counts)
    shows a "gas" term only its gas block (state.gas_view, the Fields' gas rows; its rates
    and dt limits padded with zeros / inf for the other rows, its operator applied to the
    gas block) and an "all" term (gravity) every particle. A gas-only State (counts None)
    reaches every term unchanged.

A term that limits the step through named per-particle criteria is built with
`limited_term`: its max_dt is the minimum of its `dt_limits`, so the step and the report
that names the limiting particle (simulate.timestep_report) come from one formula.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax.numpy as jnp

from jaxsph.state import gas_view, pad_rates, pad_rows, with_gas, zero_rates

GAS, ALL = "gas", "all"


class Term(NamedTuple):
    name: str
    rates: Callable
    max_dt: Optional[Callable] = None
    dt_limits: Optional[Callable] = None
    operator: Optional[Callable] = None
    extra_init: Optional[dict] = None
    energy: Optional[Callable] = None
    particles: str = GAS
    long_range: Optional[Callable] = None
    parts: tuple = ()


def limited_term(name: str, rates: Callable, dt_limits: Callable, **fields) -> Term:
    """A Term whose max_dt is min over particles and criteria of `dt_limits` (a dict of
    [n] arrays, inf where a particle sets no limit); `fields` sets the optional Term
    fields (operator, extra_init, energy)."""

    def max_dt(state, fields, pairs, params):
        limits = dt_limits(state, fields, pairs, params)
        return jnp.min(jnp.stack([jnp.min(v) for v in limits.values()]))

    return Term(name, rates, max_dt, dt_limits, **fields)


def split_long_range(term: Term):
    """(short, long): the composition of `term`'s parts without a long-range sum and the
    parts with one (Term.long_range); (term, ()) when it has none."""
    parts = term.parts or (term,)
    long = tuple(t for t in parts if t.long_range is not None)
    if not long:
        return term, ()
    return compose(*[t for t in parts if t.long_range is None]), long


def _view(term, state, fields):
    """(state, fields, n_rows) the term sees: the gas block for a "gas" term of a State with
    collisionless blocks (None when there is no gas), else everything."""
    if state.counts is None or term.particles == ALL:
        return state, fields, None
    if state.n_gas == 0:
        return None, None, None
    g = state.n_gas
    sub = None if fields is None else type(fields)(
        **{k: getattr(fields, k)[:g] for k in fields.__dataclass_fields__})
    return gas_view(state), sub, state.n


def compose(*terms: Term) -> Term:
    """One term whose rates are the sum and whose max_dt is the minimum over `terms`; its
    operator applies the terms' operators in order (None when no term has one). Each term
    sees its `particles` (module docstring); the composition acts on "all" when any does."""
    names = [t.name for t in terms]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate physics terms: {names}")

    def rates(state, fields, pairs, params):
        total = zero_rates(state)
        for term in terms:
            sub, sub_fields, n = _view(term, state, fields)
            if sub is None:
                continue
            r = term.rates(sub, sub_fields, pairs, params)
            total = total + (r if n is None else pad_rates(r, n))
        return total

    def max_dt(state, fields, pairs, params):
        limits = []
        for t in terms:
            sub, sub_fields, _ = _view(t, state, fields)
            if t.max_dt is not None and sub is not None:
                limits.append(t.max_dt(sub, sub_fields, pairs, params))
        if not limits:
            return jnp.asarray(jnp.inf, state.position.dtype)
        return jnp.min(jnp.stack(limits))

    def dt_limits(state, fields, pairs, params):
        """Every term's named per-particle limits; a term with a max_dt but no
        dt_limits appears as "term NAME" with its minimum broadcast to all particles.
        A gas term's limits are inf on collisionless rows."""
        out = {}
        for t in terms:
            sub, sub_fields, n = _view(t, state, fields)
            if sub is None:
                continue
            if t.dt_limits is not None:
                limits = t.dt_limits(sub, sub_fields, pairs, params)
            elif t.max_dt is not None:
                limits = {f"term {t.name}": jnp.broadcast_to(
                    t.max_dt(sub, sub_fields, pairs, params), sub.mass.shape)}
            else:
                continue
            out.update(limits if n is None else
                       {k: pad_rows(v, n, jnp.inf) for k, v in limits.items()})
        return out

    operated = [t for t in terms if t.operator is not None]
    operators = [t.operator for t in operated]

    def operator(state, fields, params, dt):
        for t in operated:
            sub, sub_fields, n = _view(t, state, fields)
            if sub is None:
                continue
            new = t.operator(sub, sub_fields, params, dt)
            state = new if n is None else with_gas(state, new)
        return state

    extra_init = {}
    for t in terms:
        for key, init in (t.extra_init or {}).items():
            if key in extra_init:
                raise ValueError(f"State.extra[{key!r}] is declared by two terms; one term "
                                 f"owns each evolved field")
            extra_init[key] = init
    energy_terms = [t for t in terms if t.energy is not None]

    def energy(state, params):
        total = {}
        for t in energy_terms:
            sub, _, _ = _view(t, state, None)
            if sub is None:
                continue
            for key, value in t.energy(sub, params).items():
                total[key] = total[key] + value if key in total else value
        return total

    particles = ALL if any(t.particles == ALL for t in terms) else GAS
    parts = tuple(p for t in terms for p in (t.parts or (t,)))
    return Term("+".join(names), rates, max_dt, dt_limits, operator if operators else None,
                extra_init or None, energy if energy_terms else None, particles, parts=parts)
