"""The time loop: `lax.scan` over steps inside one jit, an outer host loop over chunks.

Between chunks the host checks neighbour overflow (re-allocates and redoes the chunk
from its start), non-finite values (stops with the step, time, particle IDs and field;
nothing is written from a bad state), advances a progress bar and, when an output
time is reached exactly, calls `on_output`. Steps past the target time inside a chunk
are skipped by `lax.cond`, so they cost nothing.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.integrate import get_integrator
from jaxsph.model import Model, evaluate
from jaxsph.validate import check_state


class NonFiniteError(FloatingPointError):
    """The state became NaN/Inf; the message names the step, time, field and particles."""


class StepLimitError(RuntimeError):
    """The run needed more steps than `max_steps` allowed."""


@dataclasses.dataclass
class RunResult:
    """What `run` returns.

    Attributes:
      outputs: list of (state, fields) at each output time, in order.
      steps: total steps taken.
      reallocations: how often a neighbour list overflowed and was re-allocated.
      final_state: state at the last output time.
    """

    outputs: list
    steps: int
    reallocations: int
    final_state: object


def _finite(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves
                              if jnp.issubdtype(x.dtype, jnp.inexact)]))


def make_chunk(model: Model, steps_per_chunk: int, integrator: str = "rk2"):
    """jit(chunk)(state, nbrs, params, t_target) -> (state, nbrs, steps_taken, min_dt).

    Up to `steps_per_chunk` steps towards `t_target`; a step runs only while
    time < t_target, the neighbour list has not overflowed and the state is finite.
    """
    step_fn = get_integrator(integrator)(
        lambda s, nb, p: evaluate(model, s, nb, p), model.shift_fn)

    def chunk(state, nbrs, params, t_target):
        big = jnp.asarray(jnp.inf, state.time.dtype)

        def body(carry, _):
            state, nbrs, taken, min_dt = carry
            active = (state.time < t_target) & ~nbrs.did_overflow & _finite(state)

            def advance(args):
                new, new_nbrs, info = step_fn(args[0], args[1], params, t_target)
                return new, new_nbrs, info.dt

            state, nbrs, dt = jax.lax.cond(active, advance, lambda a: (a[0], a[1], big),
                                           (state, nbrs))
            return (state, nbrs, taken + active.astype(jnp.int32), jnp.minimum(min_dt, dt)), None

        carry = (state, nbrs, jnp.asarray(0, jnp.int32), big)
        (state, nbrs, taken, min_dt), _ = jax.lax.scan(body, carry, None, length=steps_per_chunk)
        return state, nbrs, taken, min_dt

    return jax.jit(chunk)


def make_fields(model: Model):
    """jit(fields)(state, nbrs, params) -> (Fields, dt_max) for output and diagnostics."""

    def fields(state, nbrs, params):
        _, f, dt_max, _ = evaluate(model, state, nbrs, params)
        return f, dt_max

    return jax.jit(fields)


def describe_non_finite(state, step: int) -> str:
    """Message naming the fields and particle indices that are NaN/Inf."""
    parts = []
    names = {"position": state.position, "velocity": state.velocity,
             "internal_energy": state.internal_energy,
             "smoothing_length": state.smoothing_length,
             **{f"extra[{k}]": v for k, v in state.extra.items()}}
    for name, value in names.items():
        value = np.asarray(value)
        bad = ~np.isfinite(value.reshape(value.shape[0], -1)).all(axis=1)
        if bad.any():
            ids = np.flatnonzero(bad)
            shown = ", ".join(map(str, ids[:10])) + (" ..." if ids.size > 10 else "")
            parts.append(f"{name} of {ids.size} particle(s) (IDs {shown})")
    return (f"non-finite state within the chunk ending at step {step}, t = {float(state.time):.6g}: "
            + "; ".join(parts or ["time"]))


def run(model: Model, state, params, *, output_times: Sequence[float],
        steps_per_chunk: int = 64, max_steps: int = 10_000_000, integrator: str = "rk2",
        on_output: Callable | None = None, on_chunk: Callable | None = None,
        progress: bool = False,
        max_reallocations: int = 20) -> RunResult:
    """Advance `state` through every output time.

    Args:
      model: static physics (see `Model`).
      state: initial State.
      params: parameter pytree (nested dict, e.g. {"eos": {"gamma": 1.4}, ...}).
      output_times: increasing times > state.time, each hit exactly.
      steps_per_chunk: steps per jit-compiled scan between host checks.
      max_steps: stop with StepLimitError beyond this many steps.
      integrator: name in `integrate.INTEGRATORS`.
      on_output: called as on_output(index, state, fields) at each output time.
      on_chunk: called as on_chunk(state, steps) after every accepted chunk (diagnostics).
      progress: show a tqdm progress bar.
    Returns:
      RunResult.
    """
    check_state(state)
    times = [float(t) for t in output_times]
    t0 = float(state.time)
    if not times or any(b <= a for a, b in zip([t0] + times, times)):
        raise ValueError(f"output_times must be increasing and after t = {t0}, got {times}")
    chunk = make_chunk(model, steps_per_chunk, integrator)
    fields_fn = make_fields(model)
    nbrs = model.allocate(state)
    steps, reallocations, outputs = 0, 0, []
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=times[-1] - t0, unit="t", bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g}")
    try:
        for index, t_target in enumerate(times):
            target = jnp.asarray(t_target, state.time.dtype)
            while float(state.time) < t_target:
                new_state, new_nbrs, taken, _ = chunk(state, nbrs, params, target)
                if bool(new_nbrs.did_overflow):
                    reallocations += 1
                    if reallocations > max_reallocations:
                        raise RuntimeError("neighbour list keeps overflowing after "
                                           f"{max_reallocations} re-allocations")
                    # Size the list for where the overflow happened, with growing head-room
                    # so that a retry cannot overflow at the same place again.
                    radius = max(float(model.radius(state)), float(model.radius(new_state)))
                    grow = 1.5 ** min(reallocations, 8)
                    nbrs = model.search.allocate(new_state.position, radius, grow=grow)
                    continue
                steps += int(taken)
                if not bool(_finite(new_state)):
                    raise NonFiniteError(describe_non_finite(new_state, steps))
                if steps > max_steps:
                    raise StepLimitError(f"more than max_steps = {max_steps} steps before "
                                         f"t = {t_target}; reached t = {float(new_state.time):.6g}")
                if bar is not None:
                    bar.update(float(new_state.time) - float(state.time))
                state, nbrs = new_state, new_nbrs
                if on_chunk is not None:
                    on_chunk(state, steps)
            fields, _ = fields_fn(state, nbrs, params)
            outputs.append((state, fields))
            if on_output is not None:
                on_output(index, state, fields)
    finally:
        if bar is not None:
            bar.close()
    return RunResult(outputs=outputs, steps=steps, reallocations=reallocations,
                     final_state=state)


def estimate_chunk(t_span: float, dt: float, cap: int = 256) -> int:
    """A chunk length of roughly a tenth of the expected steps, between 8 and `cap`."""
    return int(min(cap, max(8, math.ceil(t_span / max(dt, 1e-300) / 10))))
