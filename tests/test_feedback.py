"""Thermal supernova feedback (physics.feedback): the injected energy equals the budget
1e51 erg x 0.010989 / Msun x m_* to round-off, explosions happen once and 5 Myr after birth,
the Dalla Vecchia & Schaye (2012) variant heats by exactly Delta T and injects the budget
in expectation, and one supernova in uniform gas expands like Sedov-Taylor."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.kernels import get_kernel
from jaxsph.physics import cooling as cooling_
from jaxsph.physics import feedback as fb
from jaxsph.physics import star_formation as sf
from jaxsph.space import Box
from jaxsph.state import BIRTH_TIME, INITIAL_MASS, INJECTED, gas_view, make_state

KERNEL = get_kernel("cubic", 3)
BOX = Box(lower=(0.0,) * 3, upper=(1.0,) * 3, periodic=True)
DELAY = fb.AGORA_DELAY_MYR * fb.MYR_S / cooling_.GALACTIC.time_cgs
SPREAD = math.sqrt(6.5) / 2     # h_s / dx of a star at a 2D lattice centre, 18 neighbours


def test_energy_per_mass_in_physical_units():
    """1e51 erg x 0.010989 / Msun = 5.525e15 erg/g = 5.525e5 (km/s)^2 in GALACTIC units;
    Delta T = 10^7.5 K at mu = 0.588 is Delta u = 6.68e7 (km/s)^2 ... (3/2 k T / mu m_p)."""
    assert fb.energy_per_mass() == pytest.approx(1e51 * 0.010989 / 1.98841e33 / 1e10, rel=1e-4)
    du = 1.5 * 1.380649e-16 * 10**7.5 / (4 / 6.8 * 1.67262192e-24) / 1e10
    assert fb.heating_energy(10**7.5) == pytest.approx(du, rel=1e-12)


def _stars(n_gas=400, births=(-2.0, -2.0, 0.5, -2.0), done=(0, 0, 0, 1), dtype=jnp.float64,
           seed=0):
    """n_gas gas particles (random, periodic unit box), 4 stars near the centre with
    birth times (in units of the delay; due when birth + 1 <= 0) and done flags."""
    rng = np.random.default_rng(seed)
    gas = make_state(rng.uniform(0, 1, (n_gas, 3)), np.zeros((n_gas, 3)),
                     1e-6 * (1 + rng.uniform(0, 1, n_gas)), 1.0, 0.1, dtype=dtype)
    state = sf.with_star_slots(gas, len(births) + 2)
    rows = n_gas + np.arange(len(births))
    m_star = 1e-5 * (1 + np.arange(len(births)))
    extra = dict(state.extra)
    extra[BIRTH_TIME] = extra[BIRTH_TIME].at[rows].set(jnp.asarray(births, dtype) * DELAY)
    extra[INITIAL_MASS] = extra[INITIAL_MASS].at[rows].set(jnp.asarray(m_star, dtype))
    extra[fb.DONE] = jnp.zeros(state.n, dtype).at[rows].set(jnp.asarray(done, dtype))
    extra[INJECTED] = jnp.zeros(state.n, dtype)          # feedback's energy ledger, empty
    position = state.position.at[rows].set(
        jnp.asarray(0.5 + 0.05 * rng.uniform(-1, 1, (len(rows), 3)), dtype))
    return state.replace(mass=state.mass.at[rows].set(jnp.asarray(0.8 * m_star, dtype)),
                         position=position,
                         extra=extra), m_star


@pytest.mark.parametrize("dtype, rtol", [(jnp.float64, 1e-13), (jnp.float32, 3e-6)])
def test_injected_energy_equals_the_budget(dtype, rtol):
    """Stars 0, 1 are due (born 2 delays ago), star 2 is not (born half a delay in the future
    of its explosion), star 3 has exploded: sum_j m_j Delta u_j = e_SN n_SN (m_0 + m_1) to
    round-off; the same call again injects nothing; an empty gas row receives nothing."""
    state, m_star = _stars(dtype=dtype)
    state = state.replace(mass=state.mass.at[3].set(0.0))     # an empty (converted) gas row
    term = fb.feedback(KERNEL, BOX)
    op = jax.jit(lambda s: term.operator(s, None, {}, 0.0))
    new = op(state)
    g = 400
    injected = float(jnp.sum(new.mass[:g].astype(jnp.float64)
                             * (new.internal_energy[:g] - state.internal_energy[:g])))
    budget = fb.energy_per_mass() * (m_star[0] + m_star[1])
    assert injected == pytest.approx(budget, rel=rtol)
    assert float(new.internal_energy[3]) == float(state.internal_energy[3])
    np.testing.assert_array_equal(np.asarray(new.extra[fb.DONE])[g:g + 4], [1, 1, 0, 1])
    heated = np.asarray(new.internal_energy[:g] > state.internal_energy[:g])
    assert 50 <= heated.sum() <= 2 * 58     # each star's 58 nearest (overlapping)
    again = op(new)
    np.testing.assert_array_equal(np.asarray(again.internal_energy), np.asarray(new.internal_energy))
    # Star 2 explodes once its time comes (1.5 delays on).
    later = op(again.replace(time=jnp.asarray(1.5 * DELAY, dtype)))
    more = float(jnp.sum(later.mass[:g].astype(jnp.float64)
                         * (later.internal_energy[:g] - again.internal_energy[:g])))
    assert more == pytest.approx(fb.energy_per_mass() * m_star[2], rel=rtol)


def test_max_explosions_defers_not_drops():
    """max_explosions = 1 with two stars due: one explodes per call, both by the second."""
    state, m_star = _stars()
    term = fb.feedback(KERNEL, BOX, max_explosions=1)
    op = jax.jit(lambda s: term.operator(s, None, {}, 0.0))
    first = op(state)
    second = op(first)
    e = [float(jnp.sum(s.mass[:400] * (s.internal_energy[:400] - state.internal_energy[:400])))
         for s in (first, second)]
    assert e[0] == pytest.approx(fb.energy_per_mass() * m_star[0], rel=1e-13)
    assert e[1] == pytest.approx(fb.energy_per_mass() * (m_star[0] + m_star[1]), rel=1e-13)


def test_stochastic_heating_dvs12():
    """Delta T = 10^7.5 K: every heated particle gains exactly Delta u(Delta T); the injected
    energy over 40 seeds has the budget as its mean (within 3 sigma of the seeds' spread)."""
    du_heat = fb.heating_energy(fb.DVS12_DELTA_T)
    term = fb.feedback(KERNEL, BOX, delta_t=fb.DVS12_DELTA_T)
    state, m_star = _stars(births=(-2.0,), done=(0,))
    # A star small enough that ~6 of its 58 neighbours are heated.
    m = 6 * 1.5e-6 * du_heat / fb.energy_per_mass()
    state = state.replace(extra={**state.extra, INITIAL_MASS: state.extra[INITIAL_MASS]
                                 .at[400].set(m)})
    op = jax.jit(lambda s: term.operator(s, None, {}, 0.0))
    energies = []
    for seed in range(40):
        s = state.replace(extra={**state.extra,
                                 fb.KEY: jax.random.split(jax.random.PRNGKey(seed), state.n)})
        new = op(s)
        du = np.asarray(new.internal_energy[:400] - s.internal_energy[:400])
        heated = du > 0
        np.testing.assert_allclose(du[heated], du_heat, rtol=1e-12)
        energies.append(float(np.sum(np.asarray(s.mass[:400])[heated]) * du_heat))
    energies = np.asarray(energies)
    budget = fb.energy_per_mass() * m
    assert energies.std() > 0
    assert abs(energies.mean() - budget) < 3 * energies.std() / math.sqrt(len(energies))


def test_bad_input():
    with pytest.raises(ValueError, match="max_explosions must be an int >= 1"):
        fb.feedback(KERNEL, BOX, max_explosions=0)
    with pytest.raises(ValueError, match="delta_t must be None or"):
        fb.feedback(KERNEL, BOX, delta_t=-1.0)
    with pytest.raises(ValueError, match="n_neighbours must be an int >= 1"):
        fb.feedback(KERNEL, BOX, n_neighbours=0)
    gas = make_state(np.zeros((4, 3)), np.zeros((4, 3)), 1.0, 1.0, 0.1)
    with pytest.raises(ValueError, match="needs a State with a star block"):
        fb.feedback(KERNEL, BOX).operator(gas, None, {}, 0.0)


def _sedov_with_star(n, **overrides):
    """The sedov scene (2D, all pairs) as a one-supernova test (scenes.sedov.with_supernova)."""
    from jaxsph.scenes import build
    from jaxsph.scenes.sedov import with_supernova
    s = build("sedov", dim=2, n=n, neighbours="all_pairs", **overrides)
    model, state, u0 = with_supernova(s)
    return s, model, state, u0


def test_supernova_deposit_is_the_sedov_blast():
    """The dump of one star in the 2D lattice equals the sedov scene's blast (E W(r, h_E) /
    sum m W, jaxsph.scenes.sedov.blast_energy, validated against the exact solution in
    tests/test_scene_sedov.py) with h_E = h_s = r_19 / 2 = sqrt(6.5)/2 dx (18 neighbours),
    to round-off."""
    from jaxsph.scenes.sedov import blast_energy
    n = 16
    s, model, state, u0 = _sedov_with_star(n)
    g = s.state.n
    exploded = jax.jit(lambda x: model.term.operator(x, None, s.params, 0.0))(state)
    blast = blast_energy(np.asarray(s.state.position), np.asarray(s.state.mass), energy=1.0,
                         spread_h=SPREAD / n)
    np.testing.assert_allclose(np.asarray(exploded.internal_energy[:g]) - u0, blast,
                               rtol=1e-12, atol=1e-12 * blast.max())
    assert np.sum(blast > 0) == 16


def test_supernova_run_follows_the_sedov_scene():
    """A feedback-driven run (the star explodes in the first operator half at t = 0) follows
    the scene's own run with that blast in its initial conditions to R = 0.1: the same steps
    (the step after the explosion is set by the heated gas), states equal to 1e-9."""
    from jaxsph.scenes import build
    from jaxsph.simulate import run
    n = 12
    s, model, state, u0 = _sedov_with_star(n)
    g = s.state.n
    ref = build("sedov", dim=2, n=n, neighbours="all_pairs", spread=SPREAD)
    t = ref.output_times[0]
    a = run(model, state, s.params, output_times=[t], max_steps=400)
    b = run(ref.model, ref.state, ref.params, output_times=[t])
    assert a.steps == b.steps >= 4
    for name in ("position", "velocity", "internal_energy"):
        x, y = np.asarray(getattr(a.final_state, name))[:g], np.asarray(getattr(b.final_state, name))
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9 * np.abs(y).max())


@pytest.mark.slow
def test_supernova_expands_like_sedov_taylor():
    """One supernova (E = 1) in uniform 2D gas, 32^2 lattice, adiabatic (no cooling: the
    Sedov-Taylor phase), to the exact shock radii 0.2 and 0.3 (Kamm & Timmes 2007,
    jaxsph.exact.sedov): the measured shock radius (mid-jump, scenes.sedov.shock_radii) is
    within 5 % at both; the total energy stays E within 1e-3."""
    from jaxsph.scenes.sedov import measure
    from jaxsph.simulate import run
    s, model, state, u0 = _sedov_with_star(32, outputs=3)
    g = s.state.n
    res = run(model, state, s.params, output_times=s.output_times[1:])
    for st, f in res.outputs:
        gas = gas_view(st)
        fg = type(f)(**{k: getattr(f, k)[:g] for k in f.__dataclass_fields__})
        m = measure(s, gas, fg)
        assert abs(m["shock"]["radius"] / m["exact_radius"] - 1) < 0.05, m["shock"]
        e = float(jnp.sum(gas.mass * (gas.internal_energy - u0
                                      + 0.5 * jnp.sum(gas.velocity**2, axis=1))))
        assert abs(e - 1.0) < 1e-3


@pytest.mark.slow
def test_supernova_with_cooling_is_sedov_taylor_until_the_shell_forms():
    """One supernova (E = 1 code = 1.99e53 erg, GALACTIC units, 1 kpc box) in uniform 2D gas
    at the cooling floor (T = 1e4 K), KWH96 cooling on (experiments/supernova_cooling.py).
    Thin gas (n_H = 0.01 cm^-3; the shell would form at ~2 Myr, Kim & Ostriker 2015): the
    shock radius stays within 5 % of the exact Sedov-Taylor radius at R = 0.2, 0.3 and under
    1 % of E is radiated. Dense gas (n_H = 1): most of E is radiated (> 50 % by R_ST = 0.2)
    and the blast falls behind Sedov-Taylor (> 10 % at R_ST = 0.3, measured -23 % at
    n = 16). Both: thermal + kinetic + radiated = E within 1e-3 (the split conserves what the
    hydro step conserves)."""
    import dataclasses

    from jaxsph.physics import cooling as cooling_
    from jaxsph.physics.term import compose
    from jaxsph.scenes import build
    from jaxsph.scenes.sedov import measure, with_supernova
    from jaxsph.simulate import run

    for n_H in (0.01, 1.0):
        rho0 = float(cooling_.code_density(n_H))
        u_amb = float(cooling_.u_from_temperature(1e4))
        s = build("sedov", dim=2, n=32, outputs=3, rho0=rho0, p0=(2 / 3) * rho0 * u_amb,
                  neighbours="all_pairs")
        model, state, u0 = with_supernova(s)
        model = dataclasses.replace(model, term=compose(model.term, cooling_.cooling()))
        params = {**s.params, "cooling": cooling_.cooling_params(1.0)}
        g = s.state.n
        res = run(model, state, params, output_times=s.output_times[1:])
        for st, f in res.outputs:
            gas = gas_view(st)
            fg = type(f)(**{k: getattr(f, k)[:g] for k in f.__dataclass_fields__})
            m = measure(s, gas, fg)
            error = m["shock"]["radius"] / m["exact_radius"] - 1
            radiated = float(jnp.sum(gas.mass * gas.extra[cooling_.RADIATED]))
            e = float(jnp.sum(gas.mass * (gas.internal_energy - u0
                                          + 0.5 * jnp.sum(gas.velocity**2, axis=1)))) + radiated
            assert abs(e - 1.0) < 1e-3, (n_H, e)
            if n_H < 0.1:
                assert abs(error) < 0.05 and radiated < 0.01, (n_H, m["shock"], radiated)
            else:
                assert radiated > 0.5, (n_H, radiated)
        if n_H >= 0.1:
            assert error < -0.10, (n_H, m["shock"])
