"""Individual time steps (jaxsph.timesteps): bins, active-row compaction, and runs.

- Bins and alignment have exact answers (powers of two).
- The active-row list must hold exactly the candidate pairs whose receiver is active, in order.
- Sod (Problem 1, constant alpha, fixed h, 100 per unit, t = 0.1): the L1 density error of
  the individual-step run lies within 5 % of the global-step leapfrog's (issue 17).
- A 1D point blast (E = 1 into gas at u = 1e-6, Mach ~ 1e3; Saitoh & Makino 2009 sec. 3):
  without the limiter the cold particles sleep through the shock's arrival and the total
  energy is wrong by orders of magnitude; with it, it is conserved to < 1e-2 (the global
  step: ~1e-4; individual steps are not exactly conservative, the sleeping partners' fields
  are a step old).
"""

import functools

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import simulate, timesteps
from jaxsph.analysis import l1_errors
from jaxsph.neighbours.base import NeighbourList
from jaxsph.scenes import build
from jaxsph.scenes.common import hydro_model, hydro_parameters, hydro_params
from jaxsph.scenes.sedov import blast_energy
from jaxsph.space import Box
from jaxsph.state import make_state


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_bin_of_powers_of_two(dtype):
    block = jnp.asarray(1.0, dtype)
    dt = jnp.asarray([1.0, 0.5, 0.49, 0.25, 0.2, jnp.inf, 1e-12, 3.0], dtype)
    k, short = timesteps.bin_of(dt, block, 0, levels=29)
    assert k.tolist() == [0, 1, 2, 2, 3, 0, 29, 0]
    assert short.tolist() == [False] * 6 + [True, False]
    k, _ = timesteps.bin_of(dt, block, 2, levels=29)
    assert k.tolist()[:2] == [2, 2]                     # k_min caps the longest step


def test_aligned_bin_and_span():
    L = 4
    assert [int(timesteps.aligned_bin(jnp.int32(t), L)) for t in (0, 8, 4, 12, 2, 1, 3, 16)] \
        == [0, 1, 2, 2, 3, 4, 4, 0]
    assert timesteps.span(jnp.arange(5), L).tolist() == [16, 8, 4, 2, 1]


def test_capacity_classes_end_with_the_full_list():
    classes = timesteps.capacity_classes(4096, 100_000)
    assert classes[-1] == (4096, 100_000)
    assert [a for a, _ in classes] == [64, 256, 1024, 4096]
    assert timesteps.capacity_classes(100, 500) == ((100, 500),)


def test_active_rows_are_the_active_receivers_pairs():
    rng = np.random.default_rng(0)
    n, per = 40, 5
    i = np.repeat(np.arange(n), rng.integers(0, per, n))
    j = rng.integers(0, n, i.size)
    count = i.size
    P = count + 7
    pad = np.full(P - count, n - 1)
    nbrs = NeighbourList(i=jnp.asarray(np.concatenate([i, pad]), jnp.int32),
                         j=jnp.asarray(np.concatenate([j, pad]), jnp.int32),
                         count=jnp.int32(count), did_overflow=jnp.asarray(False),
                         reference_position=jnp.zeros((n, 1)), cutoff=jnp.asarray(1.0))
    active = rng.random(n) < 0.3
    active[n - 1] = True                      # the padded row's particle: pads must not leak
    lo, hi = timesteps._row_bounds(nbrs, n)
    want = active[i]
    sub = timesteps.active_rows(nbrs, jnp.asarray(active), lo, hi, int(active.sum()), 64)
    c = int(sub.count)
    assert c == int(want.sum())
    np.testing.assert_array_equal(np.asarray(sub.i[:c]), i[want])
    np.testing.assert_array_equal(np.asarray(sub.j[:c]), j[want])
    assert np.all(np.asarray(sub.i[c:]) == n - 1)


def _chain_pairs(n):
    """Pairs of a 1D chain: each particle's neighbours are its two lattice neighbours."""
    from jaxsph.neighbours import make_pairs

    i = np.repeat(np.arange(n), 2)
    j = np.stack([np.arange(n) - 1, np.arange(n) + 1], 1).reshape(-1)
    keep = (j >= 0) & (j < n)
    i, j = i[keep], j[keep]
    nbrs = NeighbourList(i=jnp.asarray(i, jnp.int32), j=jnp.asarray(j, jnp.int32),
                         count=jnp.int32(i.size), did_overflow=jnp.asarray(False),
                         reference_position=jnp.zeros((n, 1)), cutoff=jnp.asarray(2.0))
    pairs = make_pairs(jnp.arange(n, dtype=float)[:, None], nbrs, lambda a, b: a - b)
    return pairs, pairs.mask


def test_limiter_and_wake_up_bins():
    pairs, near = _chain_pairs(5)
    active = jnp.asarray([False, False, True, False, False])
    # An active particle next to bin 5 may not take a step > 4x longer: bin >= 3 ...
    k_now = jnp.asarray([0, 5, 0, 0, 0], jnp.int32)
    k_own = jnp.zeros(5, jnp.int32)
    k = timesteps._limited_bins(k_own, k_now, active, pairs, near, jnp.int32(0), 0, levels=8)
    assert int(k[2]) == 3
    # ... but only where the current tick lies on the longer bin's boundary (tick 32 of 256
    # is a boundary of bins >= 3; tick 16 only of bins >= 4).
    k = timesteps._limited_bins(k_own, k_now, active, pairs, near, jnp.int32(16), 0, levels=8)
    assert int(k[2]) == 4
    # Its inactive neighbours see its new bin (6): they are woken to bin 6 - 2 = 4.
    wake = timesteps._wake_bins(jnp.asarray([0, 0, 6, 0, 0], jnp.int32), active, pairs, near)
    assert wake.tolist() == [-1, 6, -1, 6, -1]


def test_unsupported_configurations_raise_before_compiling():
    setup = build("sod", resolution=32, timesteps="individual")      # default: cullen-dehnen
    with pytest.raises(ValueError, match="switch"):
        timesteps.run_individual(setup.model, setup.state, setup.params,
                                 output_times=setup.output_times, config=setup.config)
    setup = build("sod", resolution=32, switch="none")
    with pytest.raises(ValueError, match="dt_max"):
        timesteps.run_individual(setup.model, setup.state, setup.params,
                                 output_times=setup.output_times, dt_max=-1.0)


def _energy(state):
    return float(jnp.sum(state.mass * (state.internal_energy
                                       + 0.5 * jnp.sum(state.velocity**2, axis=-1))))


@functools.lru_cache(maxsize=None)
def _sod():
    setup = build("sod", switch="none", eta=1.2, resolution=100, t_end=0.1,
                  smoothing="fixed", integrator="leapfrog")
    glob = simulate.run(setup.model, setup.state, setup.params,
                        output_times=setup.output_times, integrator="leapfrog")
    ind = timesteps.run_individual(setup.model, setup.state, setup.params,
                                   output_times=setup.output_times)
    return setup, glob, ind


def _l1(setup, out):
    state, fields = out
    return l1_errors(state, fields, setup.exact(state.position[:, 0], float(state.time)),
                     setup.region)


def test_sod_individual_l1_within_5_percent_of_global():
    setup, glob, ind = _sod()
    for a, b in zip(glob.outputs, ind.outputs):
        e_g, e_i = _l1(setup, a)["density"], _l1(setup, b)["density"]
        assert abs(e_i - e_g) <= 0.05 * e_g, (e_i, e_g)


def test_sod_outputs_exact_energy_and_counters():
    setup, _, ind = _sod()
    assert [float(s.time) for s, _ in ind.outputs] == [float(t) for t in setup.output_times]
    e0 = _energy(setup.state)
    for state, _ in ind.outputs:                       # periodic tube: E is conserved
        assert abs(_energy(state) / e0 - 1) < 1e-3
    stats = ind.timesteps
    # One full evaluation per interval plus the active ones: between n per interval and
    # n per sub-step.
    n = setup.state.n
    assert 3 * n < stats.particle_updates <= n * (stats.substeps + 3)
    assert stats.global_step_particle_updates >= stats.particle_updates - 3 * n


def _blast(n=100):
    cfg = {p.name: p.default for p in hydro_parameters(gamma=5.0 / 3.0)}
    cfg.update(eta=1.2, switch="none", smoothing="fixed")
    dx = 1.0 / n
    x = (np.arange(n) + 0.5) * dx - 0.5
    m = np.full(n, dx)
    u = 1e-6 + blast_energy(x[:, None], m, energy=1.0, spread_h=1.5 * dx)
    state = make_state(x, np.zeros(n), m, u, np.full(n, 1.2 * dx))
    model = hydro_model(cfg, Box(lower=(-0.5,), upper=(0.5,), periodic=True))
    return model, state, hydro_params(cfg)


@pytest.mark.slow
def test_point_blast_needs_the_limiter():
    model, state, params = _blast()
    e0 = _energy(state)
    times = (0.02, 0.04)
    good = timesteps.run_individual(model, state, params, output_times=times)
    errors = [abs(_energy(s) / e0 - 1) for s, _ in good.outputs]
    assert max(errors) < 1e-2, errors
    # The bins spread over many levels: the hot centre steps far more often than the gas.
    assert max(np.nonzero(good.timesteps.bin_history[-1][1])[0]) - \
        min(np.nonzero(good.timesteps.bin_history[-1][1])[0]) >= 4
    outs = []
    try:
        timesteps.run_individual(model, state, params, output_times=times, limiter=False,
                                 on_output=lambda i, s, f: outs.append(s))
    except (simulate.TimeStepError, simulate.NonFiniteError):
        pass
    assert outs, "the run without limiter stopped before its first output"
    assert abs(_energy(outs[0]) / e0 - 1) > 0.1


@pytest.mark.slow
def test_cli_individual_summary_and_restart_bit_for_bit(tmp_path):
    import json

    from jaxsph import cli, io

    base = ["run", "sod", "--no-plot", "--set", "timesteps=individual", "--set", "switch=none",
            "--set", "smoothing=fixed", "--set", "resolution=64", "--set", "t_end=0.06"]
    assert cli.main(base + ["--out", str(tmp_path / "a")]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    n = summary["n_particles"]
    assert n * 3 <= summary["particle_updates"] <= summary["global_step_particle_updates"] + 3 * n
    assert summary["particle_updates"] != n * summary["steps"]      # not the global count
    assert cli.main(["run", "sod", "--restart", str(tmp_path / "a" / "snapshot_000.hdf5"),
                     "--out", str(tmp_path / "b"), "--no-plot"]) == 0
    a, _ = io.read_snapshot(tmp_path / "a" / "snapshot_002.hdf5")
    b, _ = io.read_snapshot(tmp_path / "b" / "snapshot_002.hdf5")
    assert float(a.time) == 0.06
    for name in ("position", "velocity", "internal_energy", "smoothing_length"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize("smoothing", ["variable", "fixed"])
def test_drifted_partner_density_misses_the_fresh_sum_at_second_order(smoothing):
    """An inactive partner's fields `elapsed` after its evaluation: held, they miss the fresh
    density sum at the moved positions by O(elapsed); drifted with div v (`drift_fields`,
    GADGET-2) by O(elapsed^2), because the SPH density's time derivative is -rho div v.
    1D periodic lattice, v = 0.2 sin(2 pi x), u = 1, positions moved with v (no forces)."""
    from jaxsph.neighbours import make_pairs
    from jaxsph.physics.switches import velocity_gradients

    cfg = {p.name: p.default for p in hydro_parameters(gamma=5.0 / 3.0)}
    cfg.update(eta=1.2, switch="none", smoothing=smoothing)
    n = 64
    x = (np.arange(n) + 0.5) / n - 0.5
    v = 0.2 * np.sin(2 * np.pi * x)
    state = make_state(x, v, np.full(n, 1.0 / n), np.ones(n), np.full(n, 1.2 / n))
    model = hydro_model(cfg, Box(lower=(-0.5,), upper=(0.5,), periodic=True))
    params = hydro_params(cfg)
    fields_fn = simulate.make_fields(model)
    nbrs = model.allocate(state)
    fields, _ = fields_fn(state, nbrs, params)
    state = state.replace(smoothing_length=fields.smoothing_length)
    div = velocity_gradients(model.kernel, state, fields,
                             make_pairs(state.position, nbrs, model.displacement_fn))[0]
    held, drifted = [], []
    for dt in (0.01, 0.005):
        moved = state.replace(position=state.position + dt * state.velocity)
        fresh, _ = fields_fn(moved, nbrs, params)
        pred = timesteps.drift_fields(moved, fields, div, jnp.full(n, dt), params,
                                      variable_h=smoothing == "variable")
        held.append(float(jnp.max(jnp.abs(fields.density - fresh.density))))
        drifted.append(float(jnp.max(jnp.abs(pred.density - fresh.density))))
        if smoothing == "variable":       # h follows rho h^d = const like the solved h
            assert float(jnp.max(jnp.abs(pred.smoothing_length / fresh.smoothing_length
                                         - 1))) < 0.1 * float(jnp.max(jnp.abs(
                                             fields.smoothing_length / fresh.smoothing_length
                                             - 1)))
        else:
            assert jnp.array_equal(pred.smoothing_length, fields.smoothing_length)
    assert held[0] / held[1] == pytest.approx(2.0, rel=0.1)          # first order
    assert drifted[0] / drifted[1] > 3.5                              # second order
    assert drifted[0] < 0.05 * held[0]


def test_gravity_at_the_active_particles_only_equals_the_full_sum():
    """Direct-sum gravity summed at the active targets only (`long_range_at`, the active
    rows gathered, every particle a source) equals the full O(N^2) sum at those rows to
    round-off, with zeros / inf elsewhere; the split keeps the hydro terms whole."""
    from jaxsph.physics import gravity

    s = build("evrard", n=300)
    state, params = s.state, s.params
    short, long = timesteps.split_long_range(s.model, state, params)
    assert [t.name for t in long] == ["gravity"] and "gravity" not in short.name.split("+")
    full = gravity.accelerations(state.position, state.mass, params["gravity"]["G"],
                                 params["gravity"]["softening"])
    full_dt = gravity.acceleration_limits(full, params)[gravity.ACCELERATION]
    active = jnp.asarray(np.random.default_rng(1).uniform(size=state.n) < 0.1)
    rates, dt = timesteps.long_range_at(long, state, params, active, 64)
    a = np.asarray(active)
    scale = np.max(np.abs(np.asarray(full)))
    assert np.max(np.abs(np.asarray(rates.acceleration)[a] - np.asarray(full)[a])) <= 1e-14 * scale
    assert np.all(np.asarray(rates.acceleration)[~a] == 0)
    np.testing.assert_allclose(np.asarray(dt)[a], np.asarray(full_dt)[a], rtol=1e-14)
    assert np.all(np.isinf(np.asarray(dt)[~a]))
    assert np.all(np.asarray(rates.energy_rate) == 0)
