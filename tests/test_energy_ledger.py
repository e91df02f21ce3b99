"""The operators' energy ledger (state.ENERGY_LEDGER, diagnostics.energy_ledger): cooling
records what it radiates, star formation keeps the converted gas's u on the star row and
moves the radiated / received energies with the mass, feedback records what each gas
particle receives, so kinetic + thermal + potential + radiated + birth u - injected (the
"budget") is unchanged by the operators, to round-off."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.diagnostics import energies, energy_ledger
from jaxsph.kernels import get_kernel
from jaxsph.model import all_fields, init_term_extra
from jaxsph.physics import cooling as cooling_
from jaxsph.physics import feedback as fb
from jaxsph.physics import star_formation as sf
from jaxsph.physics.term import compose
from jaxsph.space import Box
from jaxsph.state import BIRTH_INTERNAL_ENERGY, INJECTED, RADIATED, Fields, make_state

KERNEL = get_kernel("cubic", 3)
BOX = Box(lower=(0.0,) * 3, upper=(1.0,) * 3, periodic=True)
MYR = fb.MYR_S / cooling_.GALACTIC.time_cgs


def _operators():
    """cooling + star formation + feedback (no delay, so stars explode in the next call)."""
    return compose(cooling_.cooling(), sf.star_formation(seed=1),
                   fb.feedback(KERNEL, BOX, delay_myr=0.0))


def _dense_gas(n, dtype):
    """n gas particles at n_H = 100 cm^-3 and T = 1e5 K (random positions and velocities
    in the unit box), n star slots, the terms' fields at their initial values."""
    rng = np.random.default_rng(0)
    u = float(cooling_.u_from_temperature(1e5))
    gas = make_state(rng.uniform(0, 1, (n, 3)), rng.normal(0, 10, (n, 3)),
                     1e-6 * (1 + rng.uniform(0, 1, n)), u, 0.1, dtype=dtype)
    term = _operators()
    return term, init_term_extra(term, sf.with_star_slots(gas, n, seed=2), {})


def _fields(state, n_H):
    g = state.n_gas
    density = jnp.full(g, cooling_.code_density(n_H), state.mass.dtype)
    zero = jnp.zeros_like(density)
    return all_fields(state, Fields(density=density, pressure=zero, sound_speed=zero,
                                    smoothing_length=state.smoothing_length[:g],
                                    omega=jnp.ones_like(zero)))


@pytest.mark.parametrize("dtype, rtol", [(jnp.float64, 1e-13), (jnp.float32, 1e-6)])
def test_operators_leave_the_budget_unchanged(dtype, rtol):
    """300 dense gas particles, 12 operator calls of 1 Myr (epsilon = 1: t_ff = 4.4 Myr, so
    most of the gas becomes stars; each star explodes at the next call; cooling radiates
    the supernova energy, 190x the initial energy E0; the gas turns into stars at ~1e4 K,
    so the stars' birth u is ~4 % of E0): each ledger part is > 1 % of E0, so dropping
    one would break the budget by that much; the budget holds to round-off of the
    largest part (measured 1e-16 in float64, 1.5e-7 in float32)."""
    term, state = _dense_gas(300, dtype)
    params = {"cooling": cooling_.cooling_params(1.0, dtype),
              "star_formation": sf.star_formation_params(1.0, dtype)}
    step = jax.jit(lambda s: term.operator(s, _fields(s, 100.0), params,
                                           jnp.asarray(MYR, dtype)).replace(
                                               time=s.time + jnp.asarray(MYR, dtype)))
    e0 = energies(state, {})
    for _ in range(12):
        state = step(state)
    e1 = energies(state, {})
    ledger = {k: float(v) for k, v in energy_ledger(state).items()}
    initial = float(e0["total"])
    assert set(ledger) == {RADIATED, INJECTED, BIRTH_INTERNAL_ENERGY}
    assert min(ledger.values()) > 0.01 * initial, ledger
    assert int(jnp.sum(state.mass[300:] > 0)) > 150          # stars formed ...
    assert int(jnp.sum(state.extra[fb.DONE][300:])) > 150    # ... and exploded
    assert abs(float(e1["budget"]) - float(e0["budget"])) < rtol * max(ledger.values())
    assert float(e0["budget"]) == pytest.approx(initial, rel=1e-15)
    # The thermal + kinetic energy alone is not conserved (the ledger is not decoration).
    assert abs(float(e1["total"]) - initial) > 0.01 * initial


def test_conversion_keeps_the_ledger_on_the_star_row():
    """A converted gas particle's u becomes its star's birth_internal_energy; its radiated
    and injected energies move to the star row; the gas row keeps zeros."""
    _, state = _dense_gas(4, jnp.float64)
    extra = dict(state.extra)
    extra[RADIATED] = extra[RADIATED].at[:4].set(jnp.array([1.0, 2.0, 3.0, 4.0]))
    extra[INJECTED] = extra[INJECTED].at[:4].set(jnp.array([10.0, 20.0, 30.0, 40.0]))
    state = state.replace(extra=extra)
    new = sf.convert(state, jnp.array([False, True, False, True]), state.time)
    u = float(state.internal_energy[1])
    np.testing.assert_array_equal(np.asarray(new.extra[RADIATED]), [1, 0, 3, 0, 2, 4, 0, 0])
    np.testing.assert_array_equal(np.asarray(new.extra[INJECTED]),
                                  [10, 0, 30, 0, 20, 40, 0, 0])
    np.testing.assert_array_equal(np.asarray(new.extra[BIRTH_INTERNAL_ENERGY]),
                                  [0, 0, 0, 0, u, u, 0, 0])
    before, after = energy_ledger(state), energy_ledger(new)
    for key in (RADIATED, INJECTED):
        assert float(after[key]) == pytest.approx(float(before[key]), rel=1e-15)


def test_operators_refuse_a_state_without_their_ledger_fields():
    """An operator called on a state that skipped Model.init_extra is refused with the
    remedy (not handed a silent zero): cooling without "radiated", feedback without
    "injected"."""
    term, state = _dense_gas(8, jnp.float64)
    fields = _fields(state, 100.0)
    params = {"cooling": cooling_.cooling_params(1.0, jnp.float64)}
    for key, operator in ((RADIATED, cooling_.cooling().operator),
                          (INJECTED, fb.feedback(KERNEL, BOX, delay_myr=0.0).operator)):
        extra = {k: v for k, v in state.extra.items() if k != key}
        with pytest.raises(ValueError, match=f"needs State.extra\\['{key}'\\].*init_extra"):
            operator(state.replace(extra=extra), fields, params, jnp.asarray(MYR))


def test_a_state_without_operators_has_no_ledger():
    """Without ledger fields `energies` is what it was: no "budget" key."""
    state = make_state(np.zeros((2, 3)), np.zeros((2, 3)), 1.0, 1.0, 1.0)
    assert energy_ledger(state) == {} and "budget" not in energies(state, {})


@pytest.mark.slow
def test_galaxy_run_conserves_the_budget():
    """The isolated galaxy with cooling, star formation (epsilon = 1) and feedback, 300 gas
    particles, 40 Myr (103 steps): a star forms at 27 Myr and explodes; cooling radiates
    1.7e3 and the supernova injects 1.6e3 (code units; E_kin = 9.9e3). The budget moves by
    the hydro + gravity integration error only (measured 2.0, 1.3e-3 of the injected
    energy); without either ledger part it would move by ~1.6e3 (the stars' birth u, 0.3,
    is below this run's integration error: the operator test checks it)."""
    from jaxsph.scenes import build
    from jaxsph.simulate import run

    s = build("isolated-galaxy", n_gas=300, efficiency=1.0, t_end=40.0, dt_out=10.0)
    res = run(s.model, s.state, s.params, output_times=s.output_times, steps_per_chunk=16)
    e0, e1 = (energies(st, s.params, potential_energy=s.potential_energy)
              for st in (s.state, res.final_state))
    ledger = {k: float(v) for k, v in energy_ledger(res.final_state).items()}
    drift = abs(float(e1["budget"] - e0["budget"]))
    assert ledger[INJECTED] > 0 and ledger[BIRTH_INTERNAL_ENERGY] > 0, ledger
    assert drift < 1e-2 * min(ledger[INJECTED], ledger[RADIATED]), (drift, ledger)
    assert drift < 1e-3 * float(e0["kinetic"])
    assert math.isfinite(drift)
