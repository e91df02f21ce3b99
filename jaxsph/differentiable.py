"""Differentiable runs: a fixed number of steps inside `lax.scan`, remat around chunks.

`rollout(model, state, params, n_steps=..., t_end=...)` advances `state` to `t_end` in
exactly `n_steps` explicit-midpoint steps (`integrate.rk2`), so `jax.grad`, `jax.jvp`
and `jax.vmap` see one static program. The step *count* is static; the step *size*
may follow the state through the Courant limit. Chunks of `checkpoint_every` steps are
wrapped in `jax.checkpoint`, so a reverse-mode gradient stores one state per chunk and
recomputes inside it: memory ~ (n_steps / checkpoint_every + checkpoint_every) states
instead of n_steps (default checkpoint_every ~ sqrt(n_steps); jax-cfd, Griewank 2000).
Each step is checkpointed as well (`remat_steps`, default): the backward pass of a
chunk then recomputes one step at a time instead of stacking every step's residuals.

Validity travels as flags (never silently): the neighbour list must not overflow, the
run must reach `t_end`, and every step must satisfy dt <= dt_max (Courant). Under a
transformation they are returned in `Rollout`; `check_rollout` raises on the host and
says how many steps to use. `profile_loss` builds misfits (L2 by default; pseudo-Huber;
L1, a subgradient at exact agreement) against exact Riemann profiles
(`jaxsph.exact.riemann.sample`) as pure functions of (params, state).

Choosing n_steps: the Courant condition needs roughly sum_k dt_k / dt_max_k <= n_steps;
`estimate_steps` counts the steps of an adaptive (non-differentiable) `simulate.run` and
adds a safety margin. With schedule="cfl" a too-small count shows up as `reached=False`
(the CFL limit is never broken); with schedule="fixed" (dt = (t_end - t0) / n_steps) a
step that would break the limit is shortened, which also leaves `reached=False`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.integrate import get_integrator
from jaxsph.model import Model, evaluate
from jaxsph.neighbours import NeighbourList
from jaxsph.smoothing import ROOT_NAME
from jaxsph.state import Fields, State
from jaxsph.validate import check_all_of, check_one_of

SCHEDULES = ("cfl", "fixed")
NORMS = ("l2", "pseudo-huber", "l1")
HUBER_SCALE = 0.01  # default pseudo-Huber scale, in units of each field's scale
PROFILE_FIELDS = ("density", "velocity", "pressure", "internal_energy")


class RolloutError(RuntimeError):
    """A differentiable rollout is invalid (overflow, CFL/step count, non-finite)."""


class Rollout(NamedTuple):
    """Result of `rollout` (a pytree; every leaf is an array).

    Attributes:
      state: final State at t_end (if `reached`).
      fields: Fields of the final state (density, pressure, ...).
      nbrs: final NeighbourList (its `did_overflow` is also in `overflow`).
      dt: [n_steps] step sizes taken.
      dt_max: [n_steps] Courant limit at the start of each step.
      cfl_ok: [] bool, dt <= dt_max at every step.
      reached: [] bool, the final time equals t_end (to round-off).
      overflow: [] bool, the neighbour list overflowed: the result is invalid.
      finite: [] bool, the final state is finite.
      t_end: [] the requested final time.
    """

    state: State
    fields: Fields
    nbrs: NeighbourList
    dt: jax.Array
    dt_max: jax.Array
    cfl_ok: jax.Array
    reached: jax.Array
    overflow: jax.Array
    finite: jax.Array
    t_end: jax.Array

    @property
    def ok(self):
        """[] bool: all validity conditions hold."""
        return self.cfl_ok & self.reached & ~self.overflow & self.finite


_STEP_POLICY = jax.checkpoint_policies.save_only_these_names(ROOT_NAME)
_CHUNK_POLICY = None


def default_checkpoint_every(n_steps: int) -> int:
    """ceil(sqrt(n_steps)): minimises stored carries + one chunk's residuals."""
    return max(1, math.isqrt(max(n_steps - 1, 0)) + 1)


def _check_config(n_steps, checkpoint_every, schedule):
    if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 1:
        raise ValueError(f"n_steps must be a positive int (a static step count), got {n_steps!r}")
    check_one_of("schedule", schedule, SCHEDULES)
    if checkpoint_every is not None and (
            not isinstance(checkpoint_every, (int, np.integer)) or checkpoint_every < 0):
        raise ValueError("checkpoint_every must be None (~sqrt(n_steps)), 0 (no remat) or a "
                         f"positive int, got {checkpoint_every!r}")


def make_rollout(model: Model, *, n_steps: int, t_end, checkpoint_every: int | None = None,
                 schedule: str = "cfl", integrator: str = "rk2",
                 remat_steps: bool = True, dt_gradient: bool = True) -> Callable:
    """Pure rollout function `rollout_fn(state, nbrs, params) -> Rollout`.

    Args:
      model: static physics (see `Model`).
      n_steps: static number of steps.
      t_end: final time (float or [] array; may be traced).
      checkpoint_every: steps per `jax.checkpoint` chunk; None -> ceil(sqrt(n_steps)),
        0 -> no remat (memory linear in n_steps, slightly faster).
      schedule: "cfl": step k targets t + (t_end - t) / (n_steps - k), i.e.
        dt = min(dt_max(state), remaining / steps_left); "fixed": step k targets
        t0 + (k + 1) (t_end - t0) / n_steps, shortened where dt_max is smaller.
      integrator: name in `integrate.INTEGRATORS`.
      remat_steps: also `jax.checkpoint` every single step (default), so that while a
        chunk is differentiated only one step's residuals are live: one more forward
        pass, but no per-step residual stacks (writing and reading those, ~10 MB per
        step for 1D Sod at 400/unit, cost more than recomputing; the ratios are in
        experiments/results/grad_cost.md).
      dt_gradient: differentiate the step sizes (default): dt_k = min(dt_max_k,
        remaining / steps_left) depends on the state and on params (the Courant number
        C_CFL, and alpha, beta through the viscous signal speed), and the derivative is
        that of the discrete program, d(dt_k)/d(theta) included. Where dt_max_k does not
        bind (a step count with margin: the even split is smaller), d loss / d C_CFL is
        exactly 0: C_CFL only acts where the Courant limit sets the step. False puts a
        stop_gradient on dt_max: derivatives are those of a run with the same step
        sizes held fixed (d loss / d C_CFL = 0 identically).
    Returns:
      rollout_fn; wrap it in jax.jit / grad / vmap as needed. It seeds the State.extra
      fields the terms declare and `state` lacks from params (`Model.init_extra`).
    """
    _check_config(n_steps, checkpoint_every, schedule)
    def evaluate_fn(s, nb, p):
        rates, fields, dt_max, nb = evaluate(model, s, nb, p)
        return rates, fields, (dt_max if dt_gradient else jax.lax.stop_gradient(dt_max)), nb

    step_fn = get_integrator(integrator)(evaluate_fn, model.shift_fn,
                                         operator=model.term.operator)
    chunk_len = default_checkpoint_every(n_steps) if checkpoint_every is None else (
        n_steps if checkpoint_every == 0 else min(int(checkpoint_every), n_steps))
    # One chunk program only: a remainder is padded up to a whole chunk and its extra
    # steps are skipped by lax.cond (a second, shorter chunk would double compile time).
    n_chunks = -(-n_steps // chunk_len)
    padded = n_chunks * chunk_len != n_steps

    def run_steps(params, t0, t_stop, carry, indices):
        def step(carry, index):
            state, nbrs = carry
            if schedule == "cfl":
                steps_left = (n_steps - index).astype(state.time.dtype)
                target = state.time + (t_stop - state.time) / steps_left
            else:
                frac = (index + 1).astype(state.time.dtype) / n_steps
                target = jnp.where(index == n_steps - 1, t_stop, t0 + frac * (t_stop - t0))
            new, nbrs, info = step_fn(state, nbrs, params, target)
            return (new, nbrs), (info.dt, info.dt_max)

        def skip(carry, index):
            zero = jnp.zeros((), carry[0].time.dtype)
            return carry, (zero, jnp.full((), jnp.inf, zero.dtype))

        # The per-step remat keeps the solved smoothing lengths (smoothing.ROOT_NAME): the
        # recomputation inside the backward pass then skips the Newton loop of the h solve.
        one = jax.checkpoint(step, policy=_STEP_POLICY) if remat_steps else step

        def body(carry, index):
            if not padded:
                return one(carry, index)
            return jax.lax.cond(index < n_steps, one, skip, carry, index)

        return jax.lax.scan(body, carry, indices)

    chunk = run_steps if checkpoint_every == 0 else jax.checkpoint(run_steps,
                                                                   policy=_CHUNK_POLICY)

    def rollout_fn(state: State, nbrs: NeighbourList, params) -> Rollout:
        state = model.init_extra(state, params)
        t0 = state.time
        t_stop = jnp.asarray(t_end, state.time.dtype)
        indices = jnp.arange(n_chunks * chunk_len, dtype=jnp.int32).reshape(n_chunks, chunk_len)
        carry, (dt, dt_max) = jax.lax.scan(
            lambda c, idx: chunk(params, t0, t_stop, c, idx), (state, nbrs), indices)
        dt, dt_max = dt.reshape(-1)[:n_steps], dt_max.reshape(-1)[:n_steps]
        state, nbrs = carry
        _, fields, _, nbrs = evaluate(model, state, nbrs, params)
        eps = jnp.finfo(state.time.dtype).eps
        scale = jnp.maximum(jnp.abs(t_stop), jnp.abs(t_stop - t0))
        reached = jnp.abs(state.time - t_stop) <= 64 * eps * scale
        cfl_ok = jnp.all(dt <= dt_max * (1 + 16 * eps))
        leaves = [x for x in jax.tree_util.tree_leaves(state) if jnp.issubdtype(x.dtype, jnp.inexact)]
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
        return Rollout(state=state, fields=fields, nbrs=nbrs, dt=dt, dt_max=dt_max,
                       cfl_ok=cfl_ok, reached=reached, overflow=nbrs.did_overflow, finite=finite,
                       t_end=t_stop)

    rollout_fn.n_steps = n_steps
    rollout_fn.checkpoint_every = chunk_len if checkpoint_every != 0 else 0
    return rollout_fn


def allocate_neighbours(model: Model, state: State, *, headroom: float = 2.0,
                        states: Sequence[State] = ()) -> NeighbourList:
    """Host side: one neighbour list for a whole differentiable rollout.

    The list is `model.allocate`d at every state in `states` (e.g. the compressed final
    state of a forward run) and then at `state`, each allocation keeping the previous
    one's capacities as a floor (`previous=`), so the list built at `state` holds the
    largest candidate window, pair count and gather/force subset sizes seen, times
    `headroom`. A rollout cannot re-allocate, so size generously: with fixed h the
    neighbour count grows with the compression (x2 behind Sod's shock, up to x6 behind a
    strong shock); with variable h it stays near the kernel's neighbour number.
    Where the search cannot give that much head-room (sorted_1d's window must stay below
    half the particle count: small tubes), the search's head-room is lowered step by step
    down to 1 (the gather/force subsets keep `headroom`); an overflow during the rollout
    is still flagged (`Rollout.overflow`).
    """
    if headroom < 1.0:
        raise ValueError(f"headroom must be >= 1 (a capacity multiplier), got {headroom}")

    def allocate(grow):
        nbrs = None
        for s in (*states, state):
            nbrs = model.allocate(s, grow=grow, previous=nbrs)
            # The subsets take the full head-room whatever the search allows: pairs on the
            # kernel's edge (a lattice with h = dx puts every second neighbour at exactly
            # r = 2 h) enter the force subset as soon as h grows, with zero weight.
            nbrs = model.size_subsets(s, nbrs, grow=headroom, previous=nbrs)
        return nbrs

    grow = float(headroom)
    while True:
        try:
            return allocate(grow)
        except ValueError:
            if grow <= 1.0:
                raise
            grow = 1.0 if grow < 1.05 else 1.0 + 0.5 * (grow - 1.0)


def estimate_steps(model: Model, state: State, params, t_end: float, *,
                   safety: float = 1.25) -> int:
    """Host side: ceil(safety x the steps an adaptive `simulate.run` takes to t_end).

    Use it (with params at the largest viscosity you will try: the Courant limit
    shrinks with alpha and beta) to pick `n_steps` for `rollout`.
    """
    from jaxsph.simulate import run

    result = run(model, state, params, output_times=[float(t_end)])
    return int(math.ceil(safety * result.steps))


def _concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_rollout(result: Rollout) -> Rollout:
    """Host side: raise RolloutError if `result` (possibly a vmapped batch) is invalid.

    The message says what went wrong and, for a step count that is too small, how
    many steps to use: 1.1 (t_end - t0) / min_k dt_max_k, enough for either schedule.
    """
    n_steps = int(result.dt.shape[-1])
    if bool(np.any(np.asarray(result.overflow))):
        raise RolloutError(
            "the neighbour list overflowed during the differentiable rollout, so the result "
            "is invalid; allocate it with more head-room, e.g. "
            "allocate_neighbours(model, state, headroom=4.0, states=[compressed_state])")
    if not bool(np.all(np.asarray(result.finite))):
        raise RolloutError("the rollout produced non-finite values (NaN/Inf); use more "
                           "n_steps or check the initial conditions and parameters")
    dt = np.asarray(result.dt).reshape(-1, n_steps)
    dt_max = np.asarray(result.dt_max).reshape(-1, n_steps)
    time = np.broadcast_to(np.asarray(result.state.time), np.shape(result.reached)).reshape(-1)
    t_end = np.broadcast_to(np.asarray(result.t_end), np.shape(result.reached)).reshape(-1)
    good = (np.asarray(result.reached) & np.asarray(result.cfl_ok)).reshape(-1)
    if not good.all():
        bad = int(np.flatnonzero(~good)[0])
        span = float(dt[bad].sum()) + max(float(t_end[bad] - time[bad]), 0.0)
        suggest = int(math.ceil(1.1 * span / float(dt_max[bad].min())))
        raise RolloutError(
            f"n_steps = {n_steps} steps are too few for the Courant condition: the run stopped "
            f"at t = {float(time[bad]):.6g} instead of t_end = {float(t_end[bad]):.6g} "
            f"(smallest dt_max = {float(dt_max[bad].min()):.3g}); use n_steps >= "
            f"{max(suggest, n_steps + 1)} (or estimate_steps(model, state, params, t_end))")
    return result


def rollout(model: Model, state: State, params, *, n_steps: int, t_end,
            checkpoint_every: int | None = None, schedule: str = "cfl",
            nbrs: NeighbourList | None = None, headroom: float = 2.0,
            integrator: str = "rk2", remat_steps: bool = True,
            dt_gradient: bool = True, check: bool = True) -> Rollout:
    """Advance `state` to `t_end` in exactly `n_steps` steps; differentiable end to end.

    Args:
      model: static physics.
      state: initial State (its leaves may be traced, e.g. the initial velocity).
      params: parameter pytree (e.g. params["viscosity"]["alpha"] may be traced).
      n_steps: static step count (see module docstring on choosing it).
      t_end: final time.
      checkpoint_every: remat chunk length (None -> ~sqrt(n_steps), 0 -> no remat).
      schedule: "cfl" (state-dependent dt) or "fixed" (dt = (t_end - t0) / n_steps).
      remat_steps, dt_gradient: see `make_rollout`.
      nbrs: a list from `allocate_neighbours`; allocated here (host) when None, which
        needs concrete positions. Pass one explicitly inside jit/grad/vmap.
      headroom: capacity multiplier when allocating here.
      check: when the result is concrete (not under a transformation), call
        `check_rollout` and raise on overflow, too few steps or non-finite values.
    Returns:
      Rollout (final state and fields plus validity flags).
    """
    _check_config(n_steps, checkpoint_every, schedule)
    if nbrs is None:
        if not _concrete(state.position) or not _concrete(state.smoothing_length):
            raise ValueError("rollout needs a neighbour list allocated on the host when the "
                             "positions are traced: pass nbrs=allocate_neighbours(model, state)")
        nbrs = allocate_neighbours(model, state, headroom=headroom)
    fn = make_rollout(model, n_steps=n_steps, t_end=t_end, checkpoint_every=checkpoint_every,
                      schedule=schedule, integrator=integrator, remat_steps=remat_steps,
                      dt_gradient=dt_gradient)
    result = fn(state, nbrs, params)
    if check and _concrete(result.reached):
        check_rollout(result)
    return result


# ---------------------------------------------------------------------------------------
# Loss builders


@dataclasses.dataclass(frozen=True)
class LossAux:
    """Auxiliary output of a profile loss: per-field misfits and the rollout."""

    per_field: dict
    rollout: Rollout


jax.tree_util.register_dataclass(LossAux, data_fields=["per_field", "rollout"], meta_fields=[])


def _exact_fn(setup):
    exact = getattr(setup, "exact", None)
    if exact is None:
        raise ValueError(f"setup {getattr(setup, 'name', setup)!r} has no exact solution "
                         "(setup.exact is None); profile_loss needs one")
    return exact


def profile_misfit(state: State, fields: Fields, exact_profiles: dict, *,
                   fields_used: Sequence[str], norm: str, region, scales: dict,
                   huber_scale: float = HUBER_SCALE):
    """Volume-weighted misfit per field over `region` (traceable).

    For field f with exact values e_i at the particle positions, weights
    V_i = m_i / rho_i restricted to region and normalised to sum 1, d_i = (f_i - e_i) / scale_f:
      l2:           sum_i V_i d_i^2                                   (smooth; the default)
      pseudo-huber: sum_i V_i delta (sqrt(1 + (d_i / delta)^2) - 1),  delta = huber_scale
                    (smooth; ~ d^2 / (2 delta) for |d| << delta, ~ |d| - delta beyond:
                    an L1-like misfit with a derivative everywhere; Charbonnier et al. 1997)
      l1:           sum_i V_i |d_i|  (not differentiable at d_i = 0, where jnp.abs has
                    derivative 0: `jax.grad` returns that one subgradient. Particles the
                    waves have not reached sit exactly at d_i = 0, so derivatives with
                    respect to initial conditions differ from central differences.)
    Returns: dict field -> [].
    """
    x = state.position[:, 0]
    inside = (x >= region[0]) & (x <= region[1])
    volume = jnp.where(inside, state.mass / fields.density, 0.0)
    weight = volume / jnp.maximum(jnp.sum(volume), jnp.finfo(volume.dtype).tiny)
    simulated = {"density": fields.density, "velocity": state.velocity[:, 0],
                 "pressure": fields.pressure, "internal_energy": state.internal_energy}
    out = {}
    for name in fields_used:
        diff = (simulated[name] - exact_profiles[name]) / scales[name]
        if norm == "l1":
            out[name] = jnp.sum(weight * jnp.abs(diff))
        elif norm == "pseudo-huber":
            delta = huber_scale
            out[name] = jnp.sum(weight * delta * (jnp.sqrt(1.0 + (diff / delta) ** 2) - 1.0))
        else:
            out[name] = jnp.sum(weight * diff**2)
    return out


def profile_loss(setup, *, fields: Sequence[str] = ("density", "velocity", "pressure"),
                 norm: str = "l2", huber_scale: float = HUBER_SCALE,
                 t_end: float | None = None, n_steps: int | None = None,
                 schedule: str = "cfl", checkpoint_every: int | None = None,
                 region=None, nbrs: NeighbourList | None = None,
                 headroom: float = 2.0, safety: float = 1.3, max_params=None,
                 exact: Callable | None = None, remat_steps: bool = True,
                 dt_gradient: bool = True) -> Callable:
    """Loss comparing a differentiable run with the exact Riemann profile at t_end.

    Args:
      setup: an object with `model, state, params, output_times, exact` (a
        `jaxsph.scenes` Setup); `exact(x [n], t) -> dict` must be traceable (the one
        built on `jaxsph.exact.riemann.sample` is). When it has `initial_state(params)`
        (the Riemann scenes), the default initial state is rebuilt from params inside
        the loss, so the switch's seed alpha_i = alpha_max and u = P / ((gamma - 1) rho)
        move with params["viscosity"]["alpha"] and params["eos"]["gamma"].
      fields: profiles compared, from PROFILE_FIELDS.
      norm: "l2" (default), "pseudo-huber" (scale `huber_scale`) or "l1" (a subgradient
        at exact agreement; see `profile_misfit`); each field is divided by the largest
        |exact value| in `region` at t_end, so fields and problems are comparable.
      huber_scale: delta of the pseudo-Huber misfit, in units of each field's scale.
      t_end: comparison time (default the last output time).
      n_steps: static step count; default `estimate_steps` at `max_params` (default
        setup.params) times `safety`.
      schedule, checkpoint_every, remat_steps, dt_gradient: see `make_rollout`.
      region: (lo, hi) of x compared; default setup.region, else (-0.5, 0.5) (keeps the
        waves of a periodic tube's second interface out).
      nbrs: neighbour list; default sized at the initial and final (compressed) state
        of a forward run with `headroom` (see `allocate_neighbours`).
      exact: override setup.exact.
    Returns:
      loss(params, state=None) -> (loss [], LossAux); pure and traceable, for
      jax.value_and_grad(loss, has_aux=True) and jax.vmap. A `state` given explicitly
      is used as it is (its State.extra seeds included). Check validity of a result on
      the host with `check_rollout(aux.rollout)`. Attributes: n_steps, t_end, scales,
      nbrs, rollout_fn, initial_state (params -> the default initial State).
    """
    check_all_of("profile field", fields, PROFILE_FIELDS)
    check_one_of("norm", norm, NORMS)
    check_one_of("schedule", schedule, SCHEDULES)     # before the probe run below
    if not (isinstance(huber_scale, (int, float)) and huber_scale > 0):
        raise ValueError(f"huber_scale must be a number > 0 (pseudo-Huber delta, in units "
                         f"of each field's scale), got {huber_scale!r}")
    exact = exact if exact is not None else _exact_fn(setup)
    model, state0 = setup.model, setup.state
    builder = getattr(setup, "initial_state", None)

    def initial_state(params):
        return state0 if builder is None else builder(params)

    t_end = float(setup.output_times[-1] if t_end is None else t_end)
    if not t_end > float(state0.time):
        raise ValueError(f"t_end must be after the initial time {float(state0.time)}, got {t_end}")
    if region is None:
        region = getattr(setup, "region", None) or (-0.5, 0.5)
    lo, hi = float(region[0]), float(region[1])
    if not lo < hi:
        raise ValueError(f"region must be (lo, hi) with lo < hi, got {region!r}")
    if n_steps is None or nbrs is None:
        from jaxsph.simulate import run

        probe = run(model, state0, max_params if max_params is not None else setup.params,
                    output_times=[t_end])
        if n_steps is None:
            n_steps = int(math.ceil(safety * probe.steps))
        if nbrs is None:
            nbrs = allocate_neighbours(model, state0, headroom=headroom,
                                       states=[probe.final_state])
    _check_config(n_steps, checkpoint_every, schedule)
    grid = jnp.linspace(lo, hi, 2001, dtype=state0.position.dtype)
    reference = exact(grid, t_end)
    scales = {}
    for name in fields:
        s = float(np.max(np.abs(np.asarray(reference[name]))))
        scales[name] = s if s > 0 else 1.0
    rollout_fn = make_rollout(model, n_steps=n_steps, t_end=t_end,
                              checkpoint_every=checkpoint_every, schedule=schedule,
                              remat_steps=remat_steps, dt_gradient=dt_gradient)

    def loss(params, state=None):
        state = initial_state(params) if state is None else state
        result = rollout_fn(state, nbrs, params)
        x = result.state.position[:, 0]
        # The exact solver works in float64 under x64; the misfit keeps the state's dtype.
        profiles = {k: jnp.asarray(v).astype(x.dtype) for k, v in exact(x, t_end).items()}
        per_field = profile_misfit(result.state, result.fields, profiles, fields_used=fields,
                                   norm=norm, region=(lo, hi), scales=scales,
                                   huber_scale=huber_scale)
        total = sum(per_field.values()) / len(per_field)
        return total, LossAux(per_field=per_field, rollout=result)

    loss.n_steps, loss.t_end, loss.scales, loss.nbrs = n_steps, t_end, scales, nbrs
    loss.rollout_fn, loss.initial_state = rollout_fn, initial_state
    return loss


def snapshot_profiles(state: State, fields: Fields) -> Callable:
    """A target for `profile_loss(exact=...)` from one 1D snapshot (data, not a formula).

    Args:
      state: the snapshot's State ([n] particles, dim 1).
      fields: its Fields (density, pressure at the snapshot).
    Returns:
      profiles(x [m], t) -> {density, velocity, pressure, internal_energy: [m]}, linear
      interpolation in x between the snapshot's particles (constant beyond its ends); `t`
      is ignored (the snapshot is one time). Traceable, so the loss stays differentiable.
    """
    x = np.asarray(state.position[:, 0])
    order = np.argsort(x)
    xs = jnp.asarray(x[order])
    values = {"density": fields.density, "velocity": state.velocity[:, 0],
              "pressure": fields.pressure, "internal_energy": state.internal_energy}
    values = {k: jnp.asarray(np.asarray(v)[order]) for k, v in values.items()}

    def profiles(x_, t):
        del t
        return {k: jnp.interp(x_, xs, v) for k, v in values.items()}

    return profiles


def with_viscosity(params, **values):
    """Copy of `params` with params["viscosity"][k] = v for each keyword (pure)."""
    unknown = [k for k in values if k not in ("alpha", "beta", "epsilon")]
    if unknown:
        raise ValueError(f"unknown viscosity parameter(s) {unknown}; valid: alpha, beta, epsilon")
    return {**params, "viscosity": {**params["viscosity"], **values}}
