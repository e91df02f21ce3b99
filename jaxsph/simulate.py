"""The time loop: `lax.scan` over steps inside one jit, an outer host loop over chunks.

Between chunks the host checks, in this order: neighbour overflow (re-allocates and redoes
the chunk from its start), non-finite values (stops with `NonFiniteError` naming the exact
step, the time, the field and the particle IDs; nothing is written from a bad state, so the
last good snapshot stays the last file), a physics time step below the floor `dt_min`
(stops with `TimeStepError` naming the criterion -- CFL, viscous signal, acceleration -- and
the particle that set it). When an output time is reached exactly it calls `on_output` /
`on_snapshot` and re-allocates the neighbour list from the output state, so a run restarted
from any snapshot repeats the straight run bit for bit (see `jaxsph.restart`). Steps past
the target time inside a chunk are skipped by `lax.cond`, so they cost nothing.
"""

from __future__ import annotations

import dataclasses
import math
import time
import weakref
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.integrate import get_integrator
from jaxsph.model import Model, evaluate, evaluate_fields
from jaxsph.physics import gravity as _gravity
from jaxsph.physics import hydro as _hydro
from jaxsph.physics import viscosity as _viscosity
from jaxsph.physics.term import compose
from jaxsph.state import CAPACITY_FLAGS, gas_view
from jaxsph.validate import check_params, check_run_setup, check_state

# The physics dt may not fall below DT_MIN_RELATIVE * (t_end - t_0), nor below
# DT_MIN_ULPS units in the last place of the time (a smaller step cannot advance t).
DT_MIN_RELATIVE = 1e-12
DT_MIN_ULPS = 8


class NonFiniteError(FloatingPointError):
    """The state became NaN/Inf; the message names the step, time, field and particles.

    Attributes: step (the step that produced it), time, fields ({name: [ids]}),
    last_good_state (the state at the start of the failed chunk).
    """

    def __init__(self, message, *, step=None, time=None, fields=None, last_good_state=None):
        super().__init__(message)
        self.step, self.time, self.fields = step, time, fields or {}
        self.last_good_state = last_good_state


class TimeStepError(RuntimeError):
    """The physics time step fell below `dt_min`; the message names criterion and particle.

    Attributes: step, time, dt_max, dt_min, report (see `timestep_report`), state (the
    last good state, at which the limit was evaluated).
    """

    def __init__(self, message, *, step=None, time=None, dt_max=None, dt_min=None,
                 report=None, state=None):
        super().__init__(message)
        self.step, self.time, self.dt_max, self.dt_min = step, time, dt_max, dt_min
        self.report, self.state = report, state


class StepLimitError(RuntimeError):
    """The run needed more steps than `max_steps` allowed."""


class CapacityError(RuntimeError):
    """A static capacity (state.CAPACITY_FLAGS: the star slots) was exceeded in a chunk.

    Attributes: field (the flag), count, state (the chunk's end state, flag set).
    """

    def __init__(self, message, *, field=None, count=None, state=None):
        super().__init__(message)
        self.field, self.count, self.state = field, count, state


def check_capacity(state) -> None:
    """Host, after a chunk: raise CapacityError when a State.extra capacity flag is set."""
    for key, what in CAPACITY_FLAGS.items():
        if key in state.extra:
            count = int(jnp.sum(state.extra[key]))
            if count:
                raise CapacityError(f"{count} {what} (by t = {float(state.time):.6g})",
                                    field=key, count=count, state=state)


@dataclasses.dataclass
class RunResult:
    """What `run` returns.

    Attributes:
      outputs: list of (state, fields) at each output time, in order.
      steps: total steps taken (including `start_step`).
      reallocations: how often a neighbour list overflowed and was re-allocated
        (including `start_reallocations`).
      final_state: state at the last output time.
      compiles, compile_s: compilations of the step chunk in this call and their seconds.
      plan_bytes: XLA's buffer plan of the last compiled chunk (None where not reported).
      timesteps: counters of an individual-step run (`timesteps.IndividualStats`), or None.
    """

    outputs: list
    steps: int
    reallocations: int
    final_state: object
    compiles: int = 0
    compile_s: float = 0.0
    plan_bytes: int | None = None
    timesteps: object = None


@jax.jit
def _finite(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves
                              if jnp.issubdtype(x.dtype, jnp.inexact)]))


def make_chunk(model: Model, steps_per_chunk: int, integrator: str = "rk2"):
    """jit(chunk)(state, nbrs, params, t_target, dt_min=None)
    -> (state, nbrs, steps_taken, min_dt, info); see `chunk_function`."""
    return jax.jit(chunk_function(model, steps_per_chunk, integrator))


def chunk_function(model: Model, steps_per_chunk: int, integrator: str = "rk2", *,
                   evaluate_fn: Callable | None = None, finite_fn: Callable | None = None):
    """chunk(state, nbrs, params, t_target, dt_min=None)
    -> (state, nbrs, steps_taken, min_dt, info), not jitted.

    Up to `steps_per_chunk` steps towards `t_target`; a step runs only while
    time < t_target, the neighbour list has not overflowed, the state is finite and no
    step's physics limit dt_max fell below `dt_min` (that step is then not taken: the
    returned state is the last one whose limit was acceptable).
    info: {"prev_time": [] time before the last step taken, "dt_max": [] the limit of
    the last step attempted, "dt_tripped": [] bool, "finite": [] bool, every value of
    the returned state finite (`finite_fn`)}.
    evaluate_fn: (state, nbrs, params) -> (Rates, Fields, dt_max, nbrs), default
    `evaluate(model, ...)`; finite_fn: state -> [] bool, default every value finite. A
    sharded run (jaxsph.distributed) passes per-device versions whose dt_max, overflow flag
    and finiteness are reduced over the devices, so every device takes the same branch.
    """
    if evaluate_fn is None:
        def evaluate_fn(s, nb, p):
            return evaluate(model, s, nb, p)
    finite_fn = _finite if finite_fn is None else finite_fn
    step_fn = get_integrator(integrator)(evaluate_fn, model.shift_fn,
                                         operator=model.term.operator)

    def chunk(state, nbrs, params, t_target, dt_min=None):
        big = jnp.asarray(jnp.inf, state.time.dtype)
        floor = jnp.asarray(0.0 if dt_min is None else dt_min, state.time.dtype)

        def body(carry, _):
            state, nbrs, taken, min_dt, prev_time, last_dt_max, tripped = carry
            active = (state.time < t_target) & ~nbrs.did_overflow & finite_fn(state) & ~tripped

            def advance(args):
                old, old_nbrs = args
                new, new_nbrs, info = step_fn(old, old_nbrs, params, t_target)
                low = info.dt_max < floor
                # A step whose limit is below the floor is not taken: the host reports on
                # the state that produced the limit.
                new = jax.tree_util.tree_map(lambda a, b: jnp.where(low, a, b), old, new)
                new_nbrs = jax.tree_util.tree_map(lambda a, b: jnp.where(low, a, b),
                                                  old_nbrs, new_nbrs)
                return (new, new_nbrs, jnp.where(low, big, info.dt.astype(big.dtype)),
                        jnp.asarray(info.dt_max, big.dtype), low)

            def skip(args):
                return args[0], args[1], big, last_dt_max, jnp.asarray(False)

            new_state, nbrs, dt, dt_max, low = jax.lax.cond(active, advance, skip, (state, nbrs))
            stepped = active & ~low
            prev_time = jnp.where(stepped, state.time, prev_time)
            carry = (new_state, nbrs, taken + stepped.astype(jnp.int32), jnp.minimum(min_dt, dt),
                     prev_time, dt_max, tripped | low)
            return carry, None

        carry = (state, nbrs, jnp.asarray(0, jnp.int32), big, state.time, big,
                 jnp.asarray(False))
        (state, nbrs, taken, min_dt, prev_time, last_dt_max, tripped), _ = jax.lax.scan(
            body, carry, None, length=steps_per_chunk)
        return state, nbrs, taken, min_dt, {"prev_time": prev_time, "dt_max": last_dt_max,
                                            "dt_tripped": tripped,
                                            "finite": finite_fn(state)}

    return chunk


_FIELDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def make_fields(model: Model, dt_max: bool = True):
    """jit(fields)(state, nbrs, params) -> (Fields, dt_max []) for output and diagnostics;
    with `dt_max=False` -> (Fields, None): the density stage alone (`evaluate_fields`),
    without the terms' pair sums that the time-step limit needs: a smaller program to
    compile (what the run loop uses: its outputs, h solves and the t = 0 snapshot read the
    fields only; experiments/results/recompiles.md). One jit per model and flag (the run's outputs, the t = 0
    snapshot and the diagnostics share its compilations), seeing the model through a weak
    proxy so it dies with the model."""
    per_model = _FIELDS.setdefault(model, {})
    fn = per_model.get(dt_max)
    if fn is None:
        proxy = weakref.proxy(model)

        def fields(state, nbrs, params):
            if not dt_max:
                return evaluate_fields(proxy, state, nbrs, params)[0], None
            _, f, limit, _ = evaluate(proxy, state, nbrs, params)
            return f, limit

        fn = per_model[dt_max] = jax.jit(fields)
    return fn


def _state_fields(state) -> dict:
    return {"position": state.position, "velocity": state.velocity,
            "internal_energy": state.internal_energy,
            "smoothing_length": state.smoothing_length,
            **{f"extra[{k}]": v for k, v in state.extra.items()}}


def non_finite_fields(state) -> dict:
    """{field name: [particle IDs]} of every per-particle field holding NaN/Inf."""
    found = {}
    for name, value in _state_fields(state).items():
        value = np.asarray(value)
        bad = ~np.isfinite(value.reshape(value.shape[0], -1)).all(axis=1)
        if bad.any():
            found[name] = np.flatnonzero(bad).tolist()
    if not np.isfinite(np.asarray(state.time)):
        found["time"] = []
    return found


def describe_non_finite(state, step: int, prev_time: float | None = None) -> str:
    """Message naming the step, time, fields and particle IDs that are NaN/Inf.

    Args:
      state: the first non-finite state.
      step: the step (1-based count since the run's start) that produced it.
      prev_time: the time at the start of that step (the last good time), if known.
    """
    parts = []
    for name, ids in non_finite_fields(state).items():
        shown = ", ".join(map(str, ids[:10])) + (" ..." if len(ids) > 10 else "")
        parts.append(f"{name} of {len(ids)} particle(s) (IDs {shown})" if ids else name)
    when = f"t = {float(state.time):.6g}"
    if prev_time is not None:
        when = f"the step from t = {prev_time:.6g} to {when}"
    return f"non-finite state at step {step} ({when}): " + "; ".join(parts or ["time"])


# ---------------------------------------------------------------------------------------
# Per-criterion time-step limits, evaluated on the host when the floor trips.

CFL, VISCOUS, ACCELERATION = _hydro.CFL, _viscosity.VISCOUS, _gravity.ACCELERATION


def timestep_report(model: Model, state, nbrs, params) -> dict:
    """Per-particle time-step limits of every criterion the model's terms use.

    The limits are the terms' own `dt_limits` (physics/term.py), the same formulas the
    step takes its minimum of: CFL (hydro), viscous signal (viscosity, either form),
    acceleration (gravity); a term with only a `max_dt` is listed as "term NAME".

    Returns:
      {criterion: {"dt": float, "particle": int, "limits": np.ndarray [n]}} plus
      "dt_max": the model's own minimum and "fields": the Fields used.
    """
    from jaxsph.model import all_fields, empty_fields, without_empty
    from jaxsph.neighbours import make_pairs

    gas, fields, pairs = gas_view(state), None, None
    if gas.n:
        nbrs = model.search.update_h(gas.position, model.radius(gas), nbrs,
                                     gas.smoothing_length)
        pairs, occupied = without_empty(model, gas, make_pairs(gas.position, nbrs,
                                                               model.displacement_fn))
        fields = model.fields_fn(gas, pairs, params)
        if occupied is not None:
            fields = empty_fields(fields, occupied)
    if state.counts is not None:    # rows for the collisionless particles too
        fields = all_fields(state, fields)
    dt_max = compose(model.term).max_dt(state, fields, pairs, params)
    # compose's dt_limits: the terms' named limits, "term NAME" for a bare max_dt.
    limits = compose(model.term).dt_limits(state, fields, pairs, params)
    report = {}
    for name, value in limits.items():
        value = np.asarray(value)
        i = int(np.argmin(np.where(np.isnan(value), np.inf, value)))
        uniform = name.startswith("term ") and np.all(value == value[i])
        report[name] = {"dt": float(value[i]), "particle": None if uniform else i,
                        "limits": None if uniform else value}
    report["dt_max"] = float(dt_max)
    report["fields"] = fields
    return report


def describe_timestep(report: dict, state, step: int, dt_min: float) -> str:
    """The message of a `TimeStepError`: the limiting criterion and particle, then the rest."""
    criteria = {k: v for k, v in report.items() if k not in ("dt_max", "fields")}
    ranked = sorted(criteria.items(), key=lambda kv: kv[1]["dt"])
    fields = report["fields"]

    def who(entry):
        i = entry["particle"]
        if i is None:
            return ""
        speed = float(np.linalg.norm(np.asarray(state.velocity[i])))
        return (f" at particle ID {i} (x = {np.asarray(state.position[i]).tolist()}, "
                f"h = {float(fields.smoothing_length[i]):.3g}, "
                f"rho = {float(fields.density[i]):.3g}, c = {float(fields.sound_speed[i]):.3g}, "
                f"|v| = {speed:.3g}, u = {float(state.internal_energy[i]):.3g})")

    msg = (f"time step dt_max = {report['dt_max']:.3g} fell below the floor dt_min = "
           f"{dt_min:.3g} at step {step + 1} (t = {float(state.time):.6g})")
    if ranked:
        name, entry = ranked[0]
        msg += f"; limiting criterion: {name}, dt = {entry['dt']:.3g}{who(entry)}"
        others = ", ".join(f"{k}: dt = {v['dt']:.3g}" for k, v in ranked[1:])
        if others:
            msg += f"; other criteria: {others}"
    return msg + ("; pass a smaller dt_min to run() if this step is intended, or check the "
                  "initial conditions and parameters")


def default_dt_min(t0: float, t_end: float, dtype) -> float:
    """The default floor: max(1e-12 (t_end - t0), 8 ulp(max |t|)) -- below it the time
    itself cannot advance in `dtype`."""
    ulp = float(jnp.finfo(dtype).eps) * max(abs(t0), abs(t_end))
    return max(DT_MIN_RELATIVE * (t_end - t0), DT_MIN_ULPS * ulp)


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux), or None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


MEMORY_FRACTION = 0.8   # refuse a compiled chunk whose XLA buffer plan exceeds this share
# Below this many particles no chunk can come near the memory of a machine that runs Python
# (tens of KiB per particle); the plan is then not asked for, which saves a compilation.
MEMORY_CHECK_MIN_N = 20_000


class CompiledChunk:
    """The jitted chunk, counting its compilations (one per set of shapes), and refusing,
    before running, a step whose XLA buffer plan exceeds MEMORY_FRACTION of the available
    memory (MemoryError with the estimate and remedies; checked from MEMORY_CHECK_MIN_N
    particles up, by compiling the new shapes ahead of time once more -- with a persistent
    compilation cache that second compilation is a cache read).

    Attributes: compiles (count), compile_s (seconds of the first calls with new shapes:
    compilation plus that one chunk's run), plan_bytes (the last checked plan: arguments +
    outputs + temporaries - aliased, or None).
    """

    def __init__(self, jitted, n_particles: int):
        self.jitted, self.n = jitted, n_particles
        self.compiles, self.compile_s, self.plan_bytes = 0, 0.0, None

    def __call__(self, *args):
        before = self.jitted._cache_size()
        if self.n >= MEMORY_CHECK_MIN_N:
            leaves, tree = jax.tree_util.tree_flatten(args)
            key = (tree, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves))
            if key not in getattr(self, "_checked", set()):
                wide = any(getattr(x, "dtype", None) == np.float64 for x in leaves)
                self._check_memory(self.jitted.lower(*args).compile(), wide)
                self._checked = getattr(self, "_checked", set()) | {key}
        t0 = time.perf_counter()
        out = self.jitted(*args)
        if self.jitted._cache_size() > before:
            jax.block_until_ready(out)
            self.compiles += self.jitted._cache_size() - before
            self.compile_s += time.perf_counter() - t0
        return out

    def _check_memory(self, compiled, float64: bool = True):
        try:
            ma = compiled.memory_analysis()
            plan = int(ma.argument_size_in_bytes + ma.output_size_in_bytes
                       + ma.temp_size_in_bytes - ma.alias_size_in_bytes)
        except Exception:   # not every backend reports a plan
            return
        self.plan_bytes = plan
        free = available_memory_bytes()
        if free is not None and plan > MEMORY_FRACTION * free:
            remedy = "fewer particles, dtype=float32," if float64 else "fewer particles"
            raise MemoryError(
                f"the compiled step needs {plan / 2**30:.2f} GiB (XLA's buffer plan, "
                f"{plan / self.n / 1024:.1f} KiB per particle for {self.n} particles), more "
                f"than {MEMORY_FRACTION:.0%} of the {free / 2**30:.2f} GiB available (the "
                f"rest is left to the host's own arrays); use {remedy} or a machine with "
                "more memory")


def converge_smoothing(model: Model, state, nbrs, params, fields_fn, *, max_rounds: int = 6,
                       keep_capacity: bool = False):
    """Host, at an output: (state, nbrs, fields) with h solved without the list's cap.

    Inside a step the h solve may not leave the list's coverage (h_i <= RADIUS_FACTOR x
    the state's h_i), so a particle whose h must grow faster (at a shock front) is flagged
    `limited` and misses rho h^d = m eta^d. Here the state takes the solved h and the
    list is re-allocated around it until h no longer changes (relative change below
    max(1e-6, 64 eps)), so every output satisfies the constraint to the solver's
    tolerance. Fixed h returns at once (the solve does not change h). The run continues
    from the returned state, so a restart from the written snapshot stays bit for bit.
    With `keep_capacity` no capacity shrinks below `nbrs`'s (fewer recompilations; the
    padding adds exact zeros after each particle's pairs, so the values do not change).
    """
    fields, _ = fields_fn(state, nbrs, params)
    tol = max(1e-6, 64.0 * float(jnp.finfo(state.smoothing_length.dtype).eps))
    for _ in range(max_rounds):
        old, new = np.asarray(state.smoothing_length), np.asarray(fields.smoothing_length)
        if np.all(np.abs(new - old) <= tol * old):
            break
        state = state.replace(smoothing_length=fields.smoothing_length)
        nbrs = model.allocate(state, previous=nbrs if keep_capacity else None)
        fields, _ = fields_fn(state, nbrs, params)
    # The written state carries the h its fields were summed at.
    return state.replace(smoothing_length=fields.smoothing_length), nbrs, fields


def check_run_arguments(state, params, output_times, steps_per_chunk) -> list[float]:
    """Host, before anything compiles: the state and params checks, output times increasing
    and after the state's time, steps_per_chunk an int >= 1. Returns the times as floats."""
    check_state(state)
    check_params(params)
    times = [float(t) for t in output_times]
    t0 = float(state.time)
    if not times or any(b <= a for a, b in zip([t0] + times, times)):
        raise ValueError(f"output_times must be increasing and after t = {t0}, got {times}")
    if not isinstance(steps_per_chunk, int) or steps_per_chunk < 1:
        raise ValueError(f"steps_per_chunk must be an int >= 1, got {steps_per_chunk!r}")
    return times


def finish_output(model: Model, state, nbrs, params, fields_fn, *, outputs: list, index: int,
                  info: dict, on_output=None, on_snapshot=None, reallocate: bool = True):
    """Host, at output `index`: solve h without the list's cap (`converge_smoothing`),
    append (state, fields) to `outputs`, call the hooks (on_snapshot gets `info` with the
    time added) and, if `reallocate`, rebuild the list from the output state -- what a
    restart from it builds -- with no capacity below the current list's (a capacity that
    shrinks and grows back recompiles the step twice; the padding changes no value).
    Returns (state, nbrs) to continue from."""
    state, nbrs, fields = converge_smoothing(model, state, nbrs, params, fields_fn,
                                             keep_capacity=True)
    outputs.append((state, fields))
    if on_output is not None:
        on_output(index, state, fields)
    if on_snapshot is not None:
        on_snapshot(index, state, fields, {**info, "time": float(state.time)})
    if reallocate:
        nbrs = model.allocate(state, previous=nbrs)
    return state, nbrs


def _compiled_chunk(model: Model, steps_per_chunk: int, integrator: str, n: int):
    """The model's compiled chunks, kept across `run` calls (a second run of the same
    model with the same shapes compiles nothing). The table is weak-keyed and the chunk sees
    the model through a weak proxy, so the chunks die with their model: a process that builds
    many models (a test suite) does not pile up executables (with a strong reference from
    chunk to model the entries never died)."""
    per_model = _CHUNKS.setdefault(model, {})
    key = (steps_per_chunk, integrator, n)
    if key not in per_model:
        per_model[key] = CompiledChunk(make_chunk(weakref.proxy(model), steps_per_chunk,
                                                  integrator), n)
    return per_model[key]


_CHUNKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _grow(retries: int) -> float:
    return 1.5 ** min(retries, 8) if retries else 1.0


def _reallocate(model: Model, state, radius, retries: int, previous=None):
    """Host: a list after an overflow. The head-room grows 1.5x per consecutive overflow of
    the same chunk (`retries`, at most 1.5^8) and, for searches that support it, no
    capacity shrinks below `previous` (the overflowed list): in a long evolving run (a
    collapse) the capacities converge and the chunk stops recompiling, while head-room does
    not compound over hundreds of unrelated overflows."""
    grow = _grow(retries)
    state = gas_view(state)         # the search holds the gas only (State.counts)
    nbrs = model.search.allocate_h(state.position, radius, state.smoothing_length, grow=grow,
                                   previous=previous)
    return model.size_subsets(state, nbrs, grow=grow, previous=previous)


def run(model: Model, state, params, *, output_times: Sequence[float],
        steps_per_chunk: int = 64, max_steps: int = 10_000_000, integrator: str = "rk2",
        on_output: Callable | None = None, on_chunk: Callable | None = None,
        on_snapshot: Callable | None = None, progress: bool = False,
        max_reallocations: int = 20, dt_min: float | None = None,
        reallocate_at_outputs: bool = True, start_step: int = 0,
        start_output_index: int = 0, start_reallocations: int = 0) -> RunResult:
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
      on_snapshot: called as on_snapshot(index, state, fields, info) at each output time,
        info = {"step", "output_index", "reallocations", "time"}: what a restart needs.
      progress: show a tqdm progress bar.
      max_reallocations: stop when one chunk overflows its neighbour list this many times
        in a row (each retry re-allocates with 1.5x more head-room); overflows of
        different chunks (a structure that keeps changing) do not add up.
      dt_min: floor on the physics time step (TimeStepError below it); default
        `default_dt_min(t0, t_end, dtype)`; 0 switches it off.
      reallocate_at_outputs: re-allocate the neighbour list from each output state, so
        that a restart from that output is bit for bit (costs one allocation per output,
        and a recompilation when the capacity changes).
      start_step, start_output_index, start_reallocations: counters of the run this one
        continues (restart); the first output is numbered `start_output_index`.
    Returns:
      RunResult.
    Raises:
      ValueError on bad input (before compilation); NonFiniteError, TimeStepError,
      StepLimitError, CapacityError (star slots exhausted), RuntimeError (neighbour list
      keeps overflowing) during the run.
    """
    times = check_run_arguments(state, params, output_times, steps_per_chunk)
    t0 = float(state.time)
    if dt_min is None:
        dt_min = default_dt_min(t0, times[-1], state.time.dtype)
    dt_min = float(dt_min)
    if not (math.isfinite(dt_min) and dt_min >= 0):
        raise ValueError(f"dt_min must be a finite number >= 0, got {dt_min!r}")
    # Evolved fields the terms declare (a switch's alpha, cooling's radiated energy) start
    # at their declared values when the state lacks them.
    state = model.init_extra(state, params)
    check_run_setup(model, state)
    chunk = _compiled_chunk(model, steps_per_chunk, integrator, state.n)
    compiles0, compile_s0 = chunk.compiles, chunk.compile_s
    fields_fn = make_fields(model, dt_max=False)
    steps, reallocations, outputs = int(start_step), int(start_reallocations), []
    # A fresh list, deterministic in the state alone (also at each output below): what
    # makes a restart from any snapshot bit for bit.
    nbrs = model.allocate(state)
    if int(start_step) == 0:
        # A fresh run starts on rho h^d = m eta^d as every output does (a scene's h is a
        # guess), with the list re-sized for the solved h, no capacity below the guess's
        # (the solve then compiles once; the padding changes no value). A restart starts
        # from a written, already solved state and must not touch it (bit-for-bit).
        state, nbrs, _ = converge_smoothing(model, state, nbrs, params, fields_fn,
                                            keep_capacity=True)
    retries = 0
    floor = jnp.asarray(dt_min, state.time.dtype)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=times[-1] - t0, unit="t", bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g}")
    try:
        for local, t_target in enumerate(times):
            index = start_output_index + local
            target = jnp.asarray(t_target, state.time.dtype)
            # Compare in the state's dtype: a float32 target may round below t_target.
            while float(state.time) < float(target):
                new_state, new_nbrs, taken, _, info = chunk(state, nbrs, params, target, floor)
                if bool(new_nbrs.did_overflow):
                    reallocations += 1
                    retries += 1
                    if retries > max_reallocations:
                        raise RuntimeError("neighbour list keeps overflowing: one chunk "
                                           f"overflowed {max_reallocations} times in a row")
                    # Size the list for where the overflow happened (head-room growing per
                    # retry, so a retry cannot overflow at the same place again), but build
                    # it at the chunk's start, where the redo begins: the overflowed chunk's
                    # end state was computed from a truncated list and may hold garbage
                    # (NaN), and a list whose reference positions are NaN never goes stale.
                    if model.search.variable_h:
                        # The tree scales the radius by h_i / max(h) of the state it is
                        # built at, so each state is sized at its own radius (the larger
                        # of the two would widen every particle's reach: 2.5x the candidate
                        # pairs at the chunk start of an Evrard run, kept by later lists);
                        # only searches that take `previous` can use the sizing.
                        sized = nbrs
                        if bool(info["finite"]):
                            sized = _reallocate(model, new_state,
                                                float(model.radius(new_state)), retries, nbrs)
                        nbrs = _reallocate(model, state, float(model.radius(state)), retries,
                                           sized)
                    else:
                        # A uniform-radius search needs one radius for the whole chunk.
                        radius = max(float(model.radius(state)),
                                     float(model.radius(new_state)))
                        nbrs = _reallocate(model, state, radius, retries, nbrs)
                    continue
                retries = 0
                steps += int(taken)
                if not bool(info["finite"]):
                    message = describe_non_finite(new_state, steps, float(info["prev_time"]))
                    raise NonFiniteError(message, step=steps, time=float(new_state.time),
                                         fields=non_finite_fields(new_state),
                                         last_good_state=state)
                if bool(info["dt_tripped"]):
                    report = timestep_report(model, new_state, new_nbrs, params)
                    raise TimeStepError(describe_timestep(report, new_state, steps, dt_min),
                                        step=steps + 1, time=float(new_state.time),
                                        dt_max=float(info["dt_max"]), dt_min=dt_min,
                                        report=report, state=new_state)
                check_capacity(new_state)
                if steps > max_steps:
                    raise StepLimitError(f"more than max_steps = {max_steps} steps before "
                                         f"t = {t_target}; reached t = {float(new_state.time):.6g}")
                if bar is not None:
                    bar.update(float(new_state.time) - float(state.time))
                state, nbrs = new_state, new_nbrs
                if on_chunk is not None:
                    on_chunk(state, steps)
            state, nbrs = finish_output(
                model, state, nbrs, params, fields_fn, outputs=outputs, index=index,
                info={"step": steps, "output_index": index, "reallocations": reallocations},
                on_output=on_output, on_snapshot=on_snapshot,
                reallocate=reallocate_at_outputs and local + 1 < len(times))
    finally:
        if bar is not None:
            bar.close()
    return RunResult(outputs=outputs, steps=steps, reallocations=reallocations,
                     final_state=state, compiles=chunk.compiles - compiles0,
                     compile_s=chunk.compile_s - compile_s0,
                     plan_bytes=chunk.plan_bytes)


def estimate_chunk(t_span: float, dt: float, cap: int = 256) -> int:
    """A chunk length of roughly a tenth of the expected steps, between 8 and `cap`."""
    return int(min(cap, max(8, math.ceil(t_span / max(dt, 1e-300) / 10))))
