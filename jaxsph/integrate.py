"""Time integrators: `step_fn = rk2(evaluate_fn, shift_fn)` or `leapfrog(evaluate_fn, shift_fn)`.

step_fn(state, nbrs, params, t_target) -> (state, nbrs, StepInfo). The step is the
largest dt the physics allows (min of every term's max_dt), shortened so that
`t_target` is hit exactly: the returned time is then t_target itself, not t + dt.

`operator` (the composed term's, see physics.term; None: absent, the step is unchanged)
is Strang-split around the hydro step: op(dt/2), hydro step of dt, op(dt/2) (Strang 1968),
with dt the limit at the start of the step. After the first half the rates are evaluated
again at the operated state (one more evaluation per step), so the hydro step starts from
it, with dt shortened to that state's limit where the operator lowered it (a supernova's
heated gas: its signal speed sets the step; the split is then first order in that step); the second half uses the density at the end of the step (leapfrog: evaluated there;
rk2: rho_end = rho_mid^2 / rho_0, extrapolated to second order from the two evaluations).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsph.state import integrated


class StepInfo(NamedTuple):
    dt: jax.Array       # [] step taken
    dt_max: jax.Array   # [] largest stable step at the start of the step


def _advance(base, slope, rates, dt, shift_fn, smoothing_length):
    """base + dt * d/dt, with positions moved by slope.velocity."""
    extra = {k: v + dt * rates.extra[k] if integrated(v) else v
             for k, v in base.extra.items()} if base.extra else {}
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


def _end_fields(start, mid):
    """Fields with the density extrapolated to the end of an rk2 step, rho_mid^2 / rho_0
    (log rho linear in time: positive and second-order accurate)."""
    return mid.replace(density=mid.density * (mid.density / start.density))


def rk2(evaluate_fn, shift_fn, operator=None):
    """Explicit midpoint rule (second-order Runge-Kutta), two rate evaluations per step:

        y_{1/2} = y_n + dt/2 f(y_n),   y_{n+1} = y_n + dt f(y_{1/2}).

    Args:
      evaluate_fn: (state, nbrs, params) -> (Rates, Fields, dt_max, nbrs).
      shift_fn: (r [dim], dr [dim]) -> r + dr in the box.
      operator: (state, fields, params, dt) -> state, split around the step, or None.
    """

    if operator is None:
        return _rk2_stages(evaluate_fn, shift_fn)

    def step(state, nbrs, params, t_target):
        rates, fields, dt_max, nbrs = evaluate_fn(state, nbrs, params)
        dt, hits = clip_step(dt_max, state.time, t_target)
        if operator is not None:
            state = operator(state, fields, params, 0.5 * dt)
            rates, fields, dt_after, nbrs = evaluate_fn(state, nbrs, params)
            dt, hits = clip_step(jnp.minimum(dt_max, dt_after), state.time, t_target)
        start_fields = fields
        half = _advance(state, state, rates, 0.5 * dt, shift_fn, fields.smoothing_length)
        half = half.replace(time=state.time + 0.5 * dt)
        rates, fields, _, nbrs = evaluate_fn(half, nbrs, params)
        new = _advance(state, half, rates, dt, shift_fn, fields.smoothing_length)
        new = new.replace(time=jnp.where(hits, t_target, state.time + dt))
        if operator is not None:
            new = operator(new, _end_fields(start_fields, fields), params, 0.5 * dt)
        return new, nbrs, StepInfo(dt=dt, dt_max=dt_max)

    return step


def _rk2_stages(evaluate_fn, shift_fn):
    """`rk2` without an operator, its two stages one loop of two iterations around a single
    `evaluate_fn`, so the step's program holds the evaluation once (half the program to
    compile); the arithmetic is the unrolled step's. Stage k = 0 evaluates at y_n, takes dt
    and moves to y_{1/2} = y_n + dt/2 f(y_n); k = 1 evaluates there and moves to
    y_{n+1} = y_n + dt f(y_{1/2}) (slope y_{1/2}: the point just evaluated both times)."""

    def step(state, nbrs, params, t_target):
        def stage(k, carry):
            point, nbrs, dt, hits, dt_max = carry
            rates, fields, dt_here, nbrs = evaluate_fn(point, nbrs, params)
            first = k == 0
            dt_first, hits_first = clip_step(dt_here, state.time, t_target)
            dt = jnp.where(first, dt_first, dt)
            hits = jnp.where(first, hits_first, hits)
            dt_max = jnp.where(first, dt_here, dt_max)
            factor = jnp.where(first, 0.5, 1.0).astype(dt.dtype)
            moved = _advance(state, point, rates, factor * dt, shift_fn, fields.smoothing_length)
            time = jnp.where(first, state.time + 0.5 * dt,
                             jnp.where(hits, t_target, state.time + dt))
            return moved.replace(time=time), nbrs, dt, hits, dt_max

        zero = jnp.zeros((), state.time.dtype)
        new, nbrs, dt, _, dt_max = jax.lax.fori_loop(
            0, 2, stage, (state, nbrs, zero, jnp.zeros((), bool), zero))
        return new, nbrs, StepInfo(dt=dt, dt_max=dt_max)

    return step


def leapfrog(evaluate_fn, shift_fn, operator=None):
    """Leapfrog kick-drift-kick (velocity Verlet; GADGET-2, SWIFT), second order:

        v_{1/2} = v_n + dt/2 a_n,  u_{1/2} = u_n + dt/2 (du/dt)_n     (kick)
        x_{n+1} = x_n + dt v_{1/2}                                    (drift)
        a_{n+1} = a(x_{n+1}, v~_{n+1}, u~_{n+1}) with the predicted v~ = v_n + dt a_n,
                  u~ = u_n + dt (du/dt)_n (the velocity-dependent viscosity needs a v there)
        v_{n+1} = v_{1/2} + dt/2 a_{n+1},  u_{n+1} likewise           (kick)

    Extra fields (e.g. a switch's alpha) are kicked like u. Symplectic and time-reversible
    for conservative forces at fixed dt; second order with dissipation.

    Cost: two rate evaluations per step, like `rk2`. GADGET/SWIFT need one, because they
    reuse a_{n+1} as the next step's first kick; that needs the previous rates in the scan
    carry, which the step interface (state, nbrs, params, t_target) does not hold, so here
    the step re-evaluates a_n at its start (which also gives the current dt_max; with the
    reuse, a_n would be taken at the predicted v~ rather than at v_n).

    Args:
      evaluate_fn: (state, nbrs, params) -> (Rates, Fields, dt_max, nbrs).
      shift_fn: (r [dim], dr [dim]) -> r + dr in the box.
      operator: (state, fields, params, dt) -> state, split around the step, or None.
    """

    def kick(base, rates, dt):
        extra = {k: v + dt * rates.extra[k] if integrated(v) else v
                 for k, v in base.extra.items()} if base.extra else {}
        return base.replace(velocity=base.velocity + dt * rates.acceleration,
                            internal_energy=base.internal_energy + dt * rates.energy_rate,
                            extra=extra)

    def step(state, nbrs, params, t_target):
        rates, fields, dt_max, nbrs = evaluate_fn(state, nbrs, params)
        dt, hits = clip_step(dt_max, state.time, t_target)
        if operator is not None:
            state = operator(state, fields, params, 0.5 * dt)
            rates, fields, dt_after, nbrs = evaluate_fn(state, nbrs, params)
            dt, hits = clip_step(jnp.minimum(dt_max, dt_after), state.time, t_target)
        half = kick(state, rates, 0.5 * dt)
        position = jax.vmap(shift_fn)(state.position, dt * half.velocity)
        predicted = kick(state, rates, dt).replace(
            position=position, smoothing_length=fields.smoothing_length,
            time=jnp.where(hits, t_target, state.time + dt))
        rates, fields, _, nbrs = evaluate_fn(predicted, nbrs, params)
        new = kick(half, rates, 0.5 * dt).replace(
            position=position, smoothing_length=fields.smoothing_length, time=predicted.time)
        if operator is not None:
            new = operator(new, fields, params, 0.5 * dt)
        return new, nbrs, StepInfo(dt=dt, dt_max=dt_max)

    return step


INTEGRATORS = {"rk2": rk2, "leapfrog": leapfrog}


def get_integrator(name: str):
    if name not in INTEGRATORS:
        raise ValueError(f"unknown integrator {name!r}; valid: {', '.join(INTEGRATORS)}")
    return INTEGRATORS[name]
