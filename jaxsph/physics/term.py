"""A physics term and the combinator that sums terms.

A `Term` knows how to add its rates and, if it limits the step, its largest stable
dt. A scene is a tuple of terms; `compose(*terms)` sums their rates and takes the
minimum dt. A term that is off is simply not in the tuple, so it is absent from the
compiled step (SWIFT's `none` flavour; diffrax `MultiTerm`).

rates(state, fields, pairs, params) -> Rates
max_dt(state, fields, pairs, params) -> [] or None
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax.numpy as jnp

from jaxsph.state import zero_rates


class Term(NamedTuple):
    name: str
    rates: Callable
    max_dt: Optional[Callable] = None


def compose(*terms: Term) -> Term:
    """One term whose rates are the sum and whose max_dt is the minimum over `terms`."""
    names = [t.name for t in terms]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate physics terms: {names}")

    def rates(state, fields, pairs, params):
        total = zero_rates(state)
        for term in terms:
            total = total + term.rates(state, fields, pairs, params)
        return total

    def max_dt(state, fields, pairs, params):
        limits = [t.max_dt(state, fields, pairs, params) for t in terms if t.max_dt is not None]
        if not limits:
            return jnp.asarray(jnp.inf, state.position.dtype)
        return jnp.min(jnp.stack(limits))

    return Term("+".join(names), rates, max_dt)
