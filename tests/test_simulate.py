"""The time loop: exact output times, overflow handled by re-allocation, no recompilation,
compiles counted, memory refused before running, output h solved without the list's cap."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.neighbours import sorted_1d
from jaxsph.scenes import build
from jaxsph.simulate import NonFiniteError, make_chunk, run


def test_output_times_are_hit_exactly():
    setup = build("sod", resolution=64, smoothing="fixed")
    seen = []
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times,
                 steps_per_chunk=7, on_output=lambda i, s, f: seen.append(float(s.time)))
    assert seen == list(setup.output_times)
    assert [float(s.time) for s, _ in result.outputs] == list(setup.output_times)


def test_overflow_is_reallocated_and_equals_ample_run():
    # Constant alpha: the runs then agree to the last bit. With the (default) Cullen-Dehnen
    # switch they agree to 1e-10: its rise/decay branch amplifies the summation-order
    # differences of the two list widths.
    setup = build("sod", resolution=64, smoothing="fixed", t_end=0.05, switch="none")
    ample = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    # A search whose allocation gives far too small a window: every chunk overflows
    # until the run re-allocates with growing head-room.
    tiny = setup.model.search._replace(
        allocate=lambda position, radius, grow=1.0, **h: sorted_1d(
            setup.model.box, capacity_multiplier=0.4 * grow).allocate(position, radius, **h))
    model = type(setup.model)(**{**setup.model.__dict__, "search": tiny})
    small = run(model, setup.state, setup.params, output_times=setup.output_times)
    assert small.reallocations >= 1
    assert small.steps == ample.steps
    # Same pairs, different padding width: sums over k may differ in the last bit only.
    np.testing.assert_allclose(small.final_state.position, ample.final_state.position,
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(small.final_state.internal_energy,
                               ample.final_state.internal_energy, rtol=1e-13)


def test_chunk_does_not_recompile():
    setup = build("sod", resolution=64, smoothing="fixed")
    chunk = make_chunk(setup.model, 4)
    nbrs = setup.model.allocate(setup.state)
    target = jnp.asarray(0.01)
    state, nbrs, *_ = chunk(setup.state, nbrs, setup.params, target)
    n_compiles = chunk._cache_size()
    chunk(state, nbrs, setup.params, jnp.asarray(0.02))
    assert chunk._cache_size() == n_compiles == 1


def test_non_finite_state_stops_with_particle_ids():
    setup = build("sod", resolution=64, smoothing="fixed")
    # Negative internal energy gives imaginary sound speed -> NaN pressure force.
    u = setup.state.internal_energy.at[5].set(-1e3)
    bad = setup.state.replace(internal_energy=u)
    with pytest.raises(ValueError, match="internal_energy must be >= 0; particle IDs \\[5\\]"):
        run(setup.model, bad, setup.params, output_times=[0.01])
    v = setup.state.velocity.at[7, 0].set(jnp.inf)
    with pytest.raises(ValueError, match="initial velocity is not finite .* IDs \\[7\\]"):
        run(setup.model, setup.state.replace(velocity=v), setup.params, output_times=[0.01])
    assert issubclass(NonFiniteError, FloatingPointError)


def test_nan_mid_run_stops_with_step_time_field_and_ids():
    from jaxsph.physics.term import Term, compose
    from jaxsph.state import Rates

    setup = build("sod", resolution=64, smoothing="fixed")

    def poison(state, fields, pairs, params):
        # A deliberately broken term: particle 3 gets NaN acceleration after t = 0.01.
        bad = jnp.where((state.time > 0.01) & (jnp.arange(state.n) == 3), jnp.nan, 0.0)
        return Rates(jnp.zeros_like(state.velocity) + bad[:, None],
                     jnp.zeros_like(state.internal_energy), {})

    model = type(setup.model)(**{**setup.model.__dict__,
                                 "term": compose(setup.model.term, Term("poison", poison))})
    written = []
    with pytest.raises(NonFiniteError, match=r"step \d+ \(the step from t = .* to t = .*\): "
                                            r"velocity of 1 particle\(s\) \(IDs 3\)"):
        run(model, setup.state, setup.params, output_times=[0.005, 0.05],
            on_output=lambda i, s, f: written.append(float(s.time)))
    assert written == [0.005]  # the good snapshot was kept, nothing written from a bad state


def test_second_run_of_a_model_compiles_nothing_and_counts_compiles():
    setup = build("sod", resolution=64, smoothing="fixed", t_end=0.02)
    first = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    second = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    assert first.compiles >= 1 and first.compile_s > 0
    assert second.compiles == 0
    np.testing.assert_array_equal(first.final_state.position, second.final_state.position)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_a_step_too_large_for_memory_is_refused_before_running(monkeypatch, dtype):
    """The refusal names the plan, the share of the available memory it may take, and
    remedies that apply: float32 only to a float64 run."""
    import jaxsph.simulate as simulate

    setup = build("sod", resolution=64, smoothing="fixed", t_end=0.02, dtype=dtype)
    monkeypatch.setattr(simulate, "MEMORY_FRACTION", 1e-9)
    monkeypatch.setattr(simulate, "MEMORY_CHECK_MIN_N", 0)
    steps = []
    remedy = "fewer particles, dtype=float32, or" if dtype == "float64" else "fewer particles or"
    with pytest.raises(MemoryError, match=r"needs .* GiB .* per particle .*\), more than 0% of "
                                          r"the .* GiB available .*; use " + remedy):
        run(setup.model, setup.state, setup.params, output_times=setup.output_times,
            on_chunk=lambda s, k: steps.append(k))
    assert steps == []


def test_output_states_satisfy_the_smoothing_constraint_beyond_the_list_cap():
    """A state whose h is half the solution: inside a step the solve may only grow h by the
    list's radius factor (1.25), so it stops at the cap; at an output the h is solved
    without the cap and rho h / (m eta) = 1 holds to the solver's tolerance."""
    from jaxsph.simulate import converge_smoothing, make_fields

    setup = build("sod", resolution=64)   # variable h, eta = 1.0
    state = setup.state.replace(smoothing_length=0.5 * setup.state.smoothing_length)
    fields_fn = make_fields(setup.model)
    nbrs = setup.model.allocate(state)
    capped, _ = fields_fn(state, nbrs, setup.params)
    eta = setup.config["eta"]

    def residual(s, f):
        return np.max(np.abs(np.asarray(f.density * f.smoothing_length / (s.mass * eta)) - 1))

    assert residual(state, capped) > 0.1
    state, nbrs, fields = converge_smoothing(setup.model, state, nbrs, setup.params, fields_fn)
    assert residual(state, fields) < 1e-7
    np.testing.assert_array_equal(state.smoothing_length, fields.smoothing_length)


def test_fields_without_the_time_step_limit_are_the_evaluations_fields():
    """`make_fields(model, dt_max=False)` (what the run loop compiles for its outputs and h
    solves) runs the density stage alone; its Fields are `evaluate`'s, to round-off (two
    programs, fused apart), on the default Sod state (the Cullen-Dehnen switch's alpha in
    the state) with its list compacted into subsets."""
    from jaxsph.simulate import make_fields

    setup = build("sod", resolution=100)
    state = setup.model.init_extra(setup.state, setup.params)
    nbrs = setup.model.allocate(state, compact=True)
    assert nbrs.gather_capacity is not None
    full, dt_max = make_fields(setup.model)(state, nbrs, setup.params)
    alone, none = make_fields(setup.model, dt_max=False)(state, nbrs, setup.params)
    assert none is None and float(dt_max) > 0
    for name in ("density", "pressure", "sound_speed", "smoothing_length", "omega"):
        np.testing.assert_allclose(getattr(alone, name), getattr(full, name), rtol=1e-13,
                                   atol=0, err_msg=name)


def test_compiled_chunks_die_with_their_model():
    """run keeps a model's compiled chunks for its next runs, but not beyond the model: a
    process that builds many models must not pile up executables."""
    import gc
    import weakref

    import jaxsph.simulate as simulate

    setup = build("sod", resolution=64, smoothing="fixed", t_end=0.005)
    run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    assert setup.model in simulate._CHUNKS
    alive = weakref.ref(setup.model)
    del setup
    gc.collect()
    assert alive() is None
