"""Time integrators: `step_fn = rk2(evaluate_fn, shift_fn)`.

step_fn(state, nbrs, params, t_target) -> (state, nbrs, StepInfo). The step is the
largest dt the physics allows (min of every term's max_dt), shortened so that
`t_target` is hit exactly: the returned time is then t_target itself, not t + dt.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class StepInfo(NamedTuple):
    dt: jax.Array       # [] step taken
    dt_max: jax.Array   # [] largest stable step at the start of the step


def _advance(base, slope, rates, dt, shift_fn, smoothing_length):
    """base + dt * d/dt, with positions moved by slope.velocity."""
    extra = {k: v + dt * rates.extra[k] for k, v in base.extra.items()} if base.extra else {}
    return base.replace(
        position=jax.vmap(shift_fn)(base.position, dt * slope.velocity),
        velocity=base.velocity + dt * rates.acceleration,
        internal_energy=base.internal_energy + dt * rates.energy_rate,
        smoothing_length=smoothing_length,
        extra=extra)


def clip_step(dt_max, time, t_target):
    """(dt, hits): dt = min(dt_max, t_target - t); hits is True where t_target is reached."""
    remaining = t_target - time
    hits = dt_max >= remaining
    return jnp.where(hits, remaining, dt_max), hits


def rk2(evaluate_fn, shift_fn):
    """Explicit midpoint rule (second-order Runge-Kutta), two rate evaluations per step:

        y_{1/2} = y_n + dt/2 f(y_n),   y_{n+1} = y_n + dt f(y_{1/2}).

    Args:
      evaluate_fn: (state, nbrs, params) -> (Rates, Fields, dt_max, nbrs).
      shift_fn: (r [dim], dr [dim]) -> r + dr in the box.
    """

    def step(state, nbrs, params, t_target):
        rates, fields, dt_max, nbrs = evaluate_fn(state, nbrs, params)
        dt, hits = clip_step(dt_max, state.time, t_target)
        half = _advance(state, state, rates, 0.5 * dt, shift_fn, fields.smoothing_length)
        half = half.replace(time=state.time + 0.5 * dt)
        rates, fields, _, nbrs = evaluate_fn(half, nbrs, params)
        new = _advance(state, half, rates, dt, shift_fn, fields.smoothing_length)
        new = new.replace(time=jnp.where(hits, t_target, state.time + dt))
        return new, nbrs, StepInfo(dt=dt, dt_max=dt_max)

    return step


INTEGRATORS = {"rk2": rk2}


def get_integrator(name: str):
    if name not in INTEGRATORS:
        raise ValueError(f"unknown integrator {name!r}; valid: {', '.join(INTEGRATORS)}")
    return INTEGRATORS[name]
