"""The Schmidt-law rate and stochastic conversion (physics.star_formation): the free-fall
time against its cgs value, the thresholds, p -> epsilon dt / t_ff for small dt, and a
uniform dense box converting at the expected rate (mean over seeds within 3 sigma)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.physics import cooling as cooling_
from jaxsph.physics import star_formation as sf

G = sf.gravitational_constant()
THRESHOLD = cooling_.code_density(sf.AGORA_DENSITY_THRESHOLD)


def test_free_fall_time_in_physical_units():
    """n_H = 10 cm^-3 (X = 0.76): rho = 2.2008e-23 g cm^-3, t_ff = sqrt(3 pi / (32 G rho))
    = 14.18 Myr, computed here in cgs; G code = 43009 kpc (km/s)^2 / (1e10 Msun)."""
    assert G == pytest.approx(4.30092e4, rel=1e-4)
    rho_cgs = 10.0 * 1.67262192e-24 / 0.76
    t_ff_myr = math.sqrt(3 * math.pi / (32 * 6.6743e-8 * rho_cgs)) / 3.15576e13
    assert t_ff_myr == pytest.approx(14.18, rel=1e-3)
    t_code = float(sf.free_fall_time(jnp.asarray(THRESHOLD), G))
    assert t_code * cooling_.GALACTIC.time_cgs / 3.15576e13 == pytest.approx(t_ff_myr, rel=1e-9)


def test_thresholds():
    rho = jnp.asarray([0.5, 2.0, 2.0, 50.0]) * THRESHOLD
    T = jnp.asarray([100.0, 100.0, 2e4, 100.0])
    rate = sf.specific_star_formation_rate(rho, T, efficiency=0.01, density_threshold=THRESHOLD,
                                           G=G, max_temperature=1e4)
    expected = 0.01 / sf.free_fall_time(rho, G)
    np.testing.assert_array_equal(np.asarray(rate)[[0, 2]], 0.0)
    np.testing.assert_allclose(np.asarray(rate)[[1, 3]], np.asarray(expected)[[1, 3]], rtol=1e-14)
    no_t = sf.specific_star_formation_rate(rho, efficiency=0.01, density_threshold=THRESHOLD, G=G)
    assert float(no_t[2]) > 0
    with pytest.raises(ValueError, match="needs the particles' temperature"):
        sf.specific_star_formation_rate(rho, efficiency=0.01, density_threshold=THRESHOLD, G=G,
                                        max_temperature=1e4)


def test_probability_small_and_large_dt():
    rate = jnp.asarray([1e-3, 1.0, 0.0])
    np.testing.assert_allclose(sf.conversion_probability(rate, 1e-6), rate * 1e-6, rtol=1e-6)
    p = sf.conversion_probability(rate, 1e4)
    np.testing.assert_allclose(p, [1 - math.exp(-10.0), 1.0, 0.0], rtol=1e-12)


def test_dense_box_converts_at_the_expected_rate():
    """4000 gas particles at n_H = 100 cm^-3, epsilon = 0.01, 5 steps of 0.4 t_ff with one
    draw per remaining gas particle and step: the converted fraction is
    1 - exp(-epsilon t / t_ff) whatever the steps (0.0198, 79.2 particles, sigma 8.8);
    the mean over 20 seeds is within 3 sigma / sqrt(20) of it, and the spread is binomial."""
    n, steps, seeds = 4000, 5, 20
    rho = jnp.full(n, cooling_.code_density(100.0))
    rate = sf.specific_star_formation_rate(rho, efficiency=0.01, density_threshold=THRESHOLD, G=G)
    t_ff = float(sf.free_fall_time(rho[0], G))
    dt = 0.4 * t_ff
    expected_p = 1 - math.exp(-0.01 * steps * dt / t_ff)

    @jax.jit
    def converted(key):
        star = jnp.zeros(n, bool)
        for k in jax.random.split(key, steps):
            draw = sf.draw_conversions(k, sf.conversion_probability(rate, dt))
            star = star | draw        # a star stays a star; its later draws do not count
        return jnp.sum(star)

    counts = np.array([int(converted(jax.random.PRNGKey(s))) for s in range(seeds)])
    mean, sigma = n * expected_p, math.sqrt(n * expected_p * (1 - expected_p))
    assert abs(counts.mean() - mean) < 3 * sigma / math.sqrt(seeds)
    assert 0.5 * sigma < counts.std() < 1.5 * sigma
    # Reproducible: the same key gives the same draw.
    assert int(converted(jax.random.PRNGKey(0))) == counts[0]


# ---------------------------------------------------------------------------------------
# The star-formation Term: gas -> star conversion with static shapes (issue 16, step 1).

import dataclasses  # noqa: E402

from jaxsph import io  # noqa: E402
from jaxsph.model import all_fields  # noqa: E402
from jaxsph.physics.term import compose  # noqa: E402
from jaxsph.scenes import build  # noqa: E402
from jaxsph.simulate import CapacityError, make_chunk, run  # noqa: E402
from jaxsph.state import BIRTH_TIME, INITIAL_MASS, STAR_OVERFLOW, make_state  # noqa: E402


def _gas(n, n_H, u=1.0, dtype=jnp.float64, seed=0):
    """n gas particles of mass 1e-6 at random positions (the operator needs no geometry)."""
    rng = np.random.default_rng(seed)
    state = make_state(rng.uniform(0, 1, (n, 3)), rng.normal(0, 1, (n, 3)),
                       1e-6 * (1 + rng.uniform(0, 1, n)), u, 0.1, dtype=dtype)
    return state, jnp.full(n, cooling_.code_density(n_H), dtype)


def _fields(state, gas_density):
    g = state.n_gas
    zero = jnp.zeros(g, gas_density.dtype)
    from jaxsph.state import Fields
    return all_fields(state, Fields(density=gas_density, pressure=zero, sound_speed=zero,
                                    smoothing_length=state.smoothing_length[:g],
                                    omega=jnp.ones_like(zero)))


def _params(efficiency=0.01, dtype=None):
    return {"star_formation": sf.star_formation_params(efficiency, dtype)}


def test_operator_converts_at_the_expected_rate_over_seeds():
    """2000 gas particles at n_H = 100 cm^-3 (t_ff = 4.49 Myr), epsilon = 0.01, ten
    operator applications of dt = 2 t_ff (the operator's own draws, keys and slots): the
    expected converted fraction is 1 - exp(-epsilon 20) = 0.1813 (362.5 particles, binomial
    sigma 17.2). Over 20 seeds the mean lies within 3 sigma / sqrt(20) of it and the spread
    is binomial (0.6 - 1.4 sigma)."""
    n, steps, seeds = 2000, 10, 20
    gas, rho = _gas(n, 100.0)
    term = sf.star_formation()
    t_ff = float(sf.free_fall_time(rho[0], G))
    dt = 2.0 * t_ff
    expected = 1.0 - math.exp(-0.01 * steps * dt / t_ff)

    @jax.jit
    def formed(state):
        fields = _fields(state, jnp.concatenate([rho, jnp.ones(state.n - n)]))
        for _ in range(steps):
            state = term.operator(state, fields, _params(), dt)
            state = state.replace(time=state.time + dt)
        return state

    counts = []
    for seed in range(seeds):
        out = formed(sf.with_star_slots(gas, n, seed=seed))
        stars = np.asarray(out.mass[n:]) > 0
        assert int(np.sum(np.asarray(out.mass[:n]) == 0)) == int(stars.sum())
        counts.append(int(stars.sum()))
    counts = np.asarray(counts)
    mean, sigma = n * expected, math.sqrt(n * expected * (1 - expected))
    assert abs(counts.mean() - mean) < 3 * sigma / math.sqrt(seeds), (counts.mean(), mean)
    assert 0.6 * sigma < counts.std() < 1.4 * sigma, (counts.std(), sigma)
    assert formed._cache_size() == 1             # a new seed is data, not a recompilation
    again = formed(sf.with_star_slots(gas, n, seed=0))
    assert int(np.sum(np.asarray(again.mass[n:]) > 0)) == counts[0]      # reproducible


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_conversion_moves_mass_exactly(dtype):
    """Every converted gas row's mass, position and velocity reappear, unchanged, in one star
    row with its birth time and initial mass; the multiset of masses is the same (so the
    total is the same to the last bit when summed exactly, math.fsum); shapes and dtypes
    are kept."""
    n = 300
    gas, rho = _gas(n, 1e4, dtype=dtype)
    state = sf.with_star_slots(gas, n).replace(time=jnp.asarray(0.25, dtype))
    fields = _fields(state, jnp.concatenate([rho, jnp.ones(n, dtype)]))
    t_ff = float(sf.free_fall_time(rho[0], G))
    new = sf.star_formation().operator(state, fields, _params(dtype=dtype), 30 * t_ff)
    m_old, m_new = np.asarray(state.mass), np.asarray(new.mass)
    converted = (m_old[:n] > 0) & (m_new[:n] == 0)
    assert 0.1 * n < converted.sum() < 0.4 * n       # p = 1 - exp(-0.3) = 0.26
    assert new.mass.shape == state.mass.shape and new.mass.dtype == dtype
    np.testing.assert_array_equal(np.sort(m_old), np.sort(m_new))
    assert math.fsum(m_old.tolist()) == math.fsum(m_new.tolist())
    stars = np.flatnonzero(m_new[n:] > 0) + n
    assert len(stars) == converted.sum()
    # In row order: the k-th converted gas row went to the k-th free star row.
    np.testing.assert_array_equal(m_new[stars], m_old[:n][converted])
    np.testing.assert_array_equal(np.asarray(new.position)[stars],
                                  np.asarray(state.position)[:n][converted])
    np.testing.assert_array_equal(np.asarray(new.velocity)[stars],
                                  np.asarray(state.velocity)[:n][converted])
    np.testing.assert_array_equal(np.asarray(new.extra[INITIAL_MASS])[stars], m_new[stars])
    np.testing.assert_array_equal(np.asarray(new.extra[BIRTH_TIME])[stars], 0.25)
    assert np.all(np.asarray(new.velocity)[:n][converted] == 0)
    assert np.all(np.asarray(new.internal_energy)[:n][converted] == 0)
    assert not np.any(np.asarray(new.extra[STAR_OVERFLOW]))
    # A second application never converts an empty row again nor touches the stars.
    newer = sf.star_formation().operator(new, fields, _params(dtype=dtype), 30 * t_ff)
    np.testing.assert_array_equal(np.asarray(newer.mass)[stars], m_new[stars])
    np.testing.assert_array_equal(np.sort(np.asarray(newer.mass)), np.sort(m_old))


def test_nothing_forms_below_the_thresholds():
    """dt = 1e4 t_ff (p = 1 - exp(-100) above the thresholds): below n_H = 10 cm^-3, or
    above max_temperature = 1e4 K, not one particle converts; above both, all do."""
    n = 200
    for n_H, T, max_t, expected in ((9.9, 100.0, None, 0), (9.9, 100.0, 1e4, 0),
                                    (1e3, 2e4, 1e4, 0), (1e3, 5e3, 1e4, n), (10.1, 2e4, None, n)):
        gas, rho = _gas(n, n_H, u=float(cooling_.u_from_temperature(T)))
        state = sf.with_star_slots(gas, n)
        fields = _fields(state, jnp.concatenate([rho, jnp.ones(n)]))
        dt = 1e4 * float(sf.free_fall_time(rho[0], G))
        new = sf.star_formation(max_temperature=max_t).operator(state, fields, _params(), dt)
        assert int(np.sum(np.asarray(new.mass[n:]) > 0)) == expected, (n_H, T, max_t)


def test_capacity_overflow_is_flagged():
    """10 slots for 200 certain conversions: 10 stars form, the other 190 draws stay gas
    (mass conserved) and are counted in extra["star_overflow"]; a run stops with
    CapacityError naming the count."""
    n = 200
    gas, rho = _gas(n, 1e3)
    state = sf.with_star_slots(gas, 10)
    fields = _fields(state, jnp.concatenate([rho, jnp.ones(10)]))
    new = sf.star_formation().operator(state, fields, _params(),
                                       1e4 * float(sf.free_fall_time(rho[0], G)))
    assert int(np.sum(np.asarray(new.mass[n:]) > 0)) == 10
    assert int(np.sum(np.asarray(new.mass[:n]) == 0)) == 10
    assert int(np.sum(np.asarray(new.extra[STAR_OVERFLOW]))) == 190
    assert math.fsum(np.asarray(new.mass).tolist()) == math.fsum(np.asarray(state.mass).tolist())
    from jaxsph.simulate import check_capacity
    with pytest.raises(CapacityError, match="190 gas particle.*no free star slot.*with_star_slots"):
        check_capacity(new)


def test_bad_input():
    gas, _ = _gas(10, 100.0)
    with pytest.raises(ValueError, match="star capacity must be an int >= 1"):
        sf.with_star_slots(gas, 0)
    with pytest.raises(ValueError, match="density_threshold .* must be > 0"):
        sf.star_formation(density_threshold=-1.0)
    with pytest.raises(ValueError, match="max_temperature must be None or"):
        sf.star_formation(max_temperature=1.0)
    with pytest.raises(ValueError, match="needs a State with a star block"):
        sf.star_formation().operator(gas, None, _params(), 1.0)


def _dense_box(efficiency=0.5):
    """The cooling-box scene at n_H = 100 cm^-3, T0 = 2e4 K (5^3 particles, 0.1 kpc box,
    cooling on) with star formation added, 125 star slots."""
    setup = build("cooling-box", n_side=5, n_H=100.0, T0=2e4, box_size=0.1)
    model = dataclasses.replace(setup.model, term=compose(setup.model.term,
                                                          sf.star_formation()))
    params = {**setup.params, "star_formation": sf.star_formation_params(efficiency)}
    t_ff = float(sf.free_fall_time(jnp.asarray(cooling_.code_density(100.0)), G))
    return setup, model, sf.with_star_slots(setup.state, 125, seed=3), params, t_ff


def test_run_forms_stars_conserves_mass_and_restarts_bit_for_bit(tmp_path):
    """A run through simulate.run (hydro + cooling + star formation, rk2 with the operators
    Strang-split): the stars formed by t = t_ff number 125 (1 - exp(-0.5)) = 49 +- 5.5; the
    multiset of masses is conserved exactly; the t = t_ff / 2 snapshot (PartType4
    BirthTimes / InitialMasses written) restarts to the same final state bit for bit."""
    setup, model, state, params, t_ff = _dense_box()
    times = [0.5 * t_ff, t_ff]
    straight = run(model, state, params, output_times=times, steps_per_chunk=16)
    final = straight.final_state
    m0, m1 = np.asarray(state.mass), np.asarray(final.mass)
    np.testing.assert_array_equal(np.sort(m0), np.sort(m1))
    n_stars = int(np.sum(m1[125:] > 0))
    assert abs(n_stars - 125 * (1 - math.exp(-0.5))) < 3 * math.sqrt(125 * 0.39 * 0.61)
    assert int(np.sum(m1[:125] == 0)) == n_stars
    mid_state, mid_fields = straight.outputs[0]
    path = tmp_path / "mid.hdf5"
    io.write_snapshot(path, mid_state, mid_fields, box=model.box, kernel=model.kernel,
                      units=None)
    import h5py
    with h5py.File(path) as f:
        born = np.asarray(mid_state.mass[125:]) > 0
        np.testing.assert_array_equal(f["PartType4/BirthTimes"][()][born],
                                      np.asarray(mid_state.extra[BIRTH_TIME])[125:][born])
        np.testing.assert_array_equal(f["PartType4/InitialMasses"][()],
                                      np.asarray(mid_state.extra[INITIAL_MASS])[125:])
    back, _ = io.read_snapshot(path)
    assert back.extra[sf.KEY].dtype == jnp.uint32
    again = run(model, back, params, output_times=times[1:], steps_per_chunk=16,
                start_step=1)
    for name in ("position", "velocity", "mass", "internal_energy", "smoothing_length", "time"):
        np.testing.assert_array_equal(getattr(again.final_state, name), getattr(final, name))
    for key, value in final.extra.items():
        np.testing.assert_array_equal(again.final_state.extra[key], value)


def test_star_formation_off_is_absent_from_the_step():
    """The compiled chunk of the cooling box draws no random number (no random_bits in its
    program); with the star-formation term added it does."""
    setup, model, state, params, _ = _dense_box()

    def program(m, s, p):
        s = m.init_extra(s, p)
        chunk = make_chunk(m, 1)
        return str(jax.make_jaxpr(chunk)(s, m.allocate(s), p, jnp.asarray(1.0)))

    assert "random_bits" not in program(setup.model, setup.state, setup.params)
    assert "random_bits" in program(model, state, params)


@pytest.mark.parametrize("smoothing", ["fixed", "variable"])
def test_empty_gas_row_is_absent_from_density_h_and_hydro(smoothing):
    """A gas row emptied by a conversion changes nothing for the others: the rates, density
    and h of the remaining 124 particles equal those of the same box without that particle
    (to round-off: the pair sums add the same terms in another order); its own rates are 0
    and its h is kept."""
    from jaxsph.model import evaluate
    setup = build("cooling-box", n_side=5, n_H=100.0, T0=2e4, box_size=0.1,
                  smoothing=smoothing)
    model = dataclasses.replace(setup.model, term=compose(setup.model.term,
                                                          sf.star_formation()))
    params = {**setup.params, "star_formation": sf.star_formation_params()}
    state = sf.with_star_slots(setup.state, 4)
    # Perturb the velocities so the hydro rates are not zero by symmetry.
    rng = np.random.default_rng(1)
    velocity = state.velocity.at[:125].set(rng.normal(0, 5.0, (125, 3)))
    state = state.replace(velocity=velocity)
    moved = sf.convert(state, jnp.arange(125) == 7, state.time)
    assert float(moved.mass[7]) == 0 and float(moved.mass[125]) == float(state.mass[7])
    rates, fields, _, _ = jax.jit(lambda s, nb, p: evaluate(model, s, nb, p))(
        moved, model.allocate(moved), params)
    keep = np.arange(125) != 7
    alone = setup.state.replace(
        position=setup.state.position[keep], velocity=velocity[:125][keep],
        mass=setup.state.mass[keep], internal_energy=setup.state.internal_energy[keep],
        smoothing_length=setup.state.smoothing_length[keep],
        extra={k: v[keep] for k, v in setup.state.extra.items()})
    ref_rates, ref_fields, _, _ = jax.jit(lambda s, nb, p: evaluate(setup.model, s, nb, p))(
        alone, setup.model.allocate(alone), setup.params)
    np.testing.assert_allclose(fields.density[:125][keep], ref_fields.density, rtol=1e-12)
    np.testing.assert_allclose(fields.smoothing_length[:125][keep],
                               ref_fields.smoothing_length, rtol=1e-10)
    scale = float(jnp.max(jnp.abs(ref_rates.acceleration)))
    assert scale > 0
    np.testing.assert_allclose(rates.acceleration[:125][keep], ref_rates.acceleration,
                               rtol=1e-10, atol=1e-12 * scale)
    np.testing.assert_allclose(rates.energy_rate[:125][keep], ref_rates.energy_rate,
                               rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(
                                   ref_rates.energy_rate))))
    assert float(jnp.abs(rates.acceleration[7]).max()) == 0 and float(rates.energy_rate[7]) == 0
    assert float(fields.smoothing_length[7]) == float(state.smoothing_length[7])


@pytest.mark.slow
def test_run_stops_when_the_star_slots_run_out():
    """2 slots, ~49 conversions expected by t_ff: simulate.run raises CapacityError."""
    setup, model, _, params, t_ff = _dense_box()
    state = sf.with_star_slots(setup.state, 2, seed=3)
    with pytest.raises(CapacityError, match="no free star slot") as err:
        run(model, state, params, output_times=[t_ff], steps_per_chunk=16)
    assert err.value.count > 0 and err.value.field == STAR_OVERFLOW
    assert int(np.sum(np.asarray(err.value.state.mass[125:]) > 0)) == 2
