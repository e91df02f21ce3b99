"""Thermal supernova feedback from star particles (the AGORA recipe, Kim et al. 2016), as a
term operator.

A star of initial mass m_* (State.extra "initial_mass", physics.star_formation) explodes
once, `delay` after its birth time (AGORA: 5 Myr), releasing
    E = e_SN n_SN m_*,   e_SN = 1e51 erg, n_SN = 0.010989 supernovae per Msun formed,
as thermal energy into its gas neighbours with kernel weights (Springel 2005-style
thermal dump):
    Delta u_j = E W(r_sj, h_s) / sum_k m_k W(r_sk, h_s),   so sum_j m_j Delta u_j = E
to round-off; each gas particle's received Delta u is summed in State.extra["injected"]
(the energy ledger, state.ENERGY_LEDGER). The star's h_s is set by its `n_neighbours`
nearest gas particles (h_s = r_(N+1) / kernel support; stars carry no h). Stochastic variant (Dalla Vecchia &
Schaye 2012, their eq. 8 with kernel weights): `delta_t` (e.g. 10^7.5 K) heats neighbour j
by Delta u(delta_t) with probability p_j = min(1, sum_s E_s W_sj / (Delta u sum_k m_k W_sk)),
which injects E in expectation (exactly where no p_j is capped at 1).

Time steps (global step, the equivalent of Saitoh & Makino 2009's limiter): an explosion
happens in an operator call; the integrators take the hydro step with the limit of the
state after the first operator half (integrate.py), and a star explodes at the end of a
step otherwise, so the next step's dt is set by the heated particles' signal speed.
Static shapes: at most `max_explosions` stars explode per operator call (the first by row),
the rest at the next call; distances are computed from those stars to every gas particle
(max_explosions x n_gas). Empty gas rows (mass 0) receive nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsph.kernels import Kernel
from jaxsph.physics import cooling as cooling_
from jaxsph.physics import cooling_rates as rates_
from jaxsph.physics import star_formation
from jaxsph.physics.term import ALL, Term
from jaxsph.state import BIRTH_TIME, INITIAL_MASS, INJECTED, require_extra, zero_rates

SN_ENERGY_ERG = 1e51
AGORA_SN_PER_MSUN = 0.010989
AGORA_DELAY_MYR = 5.0
DVS12_DELTA_T = 10**7.5           # K (Dalla Vecchia & Schaye 2012)
MYR_S = 3.15576e13                # Julian Myr in s
DONE = "supernova_done"           # State.extra: 1 on a star that has exploded
KEY = "feedback_key"              # State.extra: [n, 2] uint32 keys of the stochastic variant
# Mean molecular weight of fully ionised primordial gas (X = 0.76): 4 / (3 + 5 X).
MU_IONISED = 4.0 / (3.0 + 5.0 * rates_.HYDROGEN_FRACTION)


def energy_per_mass(units=cooling_.GALACTIC, *, sn_energy=SN_ENERGY_ERG,
                    sn_per_msun=AGORA_SN_PER_MSUN) -> float:
    """Supernova energy per unit initial stellar mass, code (specific energy) units:
    e_SN n_SN / Msun [erg g^-1] / (U_L / U_t)^2."""
    return sn_energy * sn_per_msun / cooling_.MSUN_G / cooling_.specific_energy_cgs(units)


def heating_energy(delta_t: float, units=cooling_.GALACTIC) -> float:
    """Delta u [code] of heating ionised gas by delta_t [K]: 3/2 k delta_t / (mu m_p)."""
    return (1.5 * rates_.K_BOLTZMANN * delta_t / (MU_IONISED * rates_.PROTON_MASS)
            / cooling_.specific_energy_cgs(units))


def due(state, delay):
    """[n_stars] bool: star rows (mass > 0, not yet exploded) with birth + delay <= t."""
    first = state.counts[0] + state.counts[1]
    mass = state.mass[first:]
    born = state.extra[BIRTH_TIME][first:]
    return (mass > 0) & (state.extra[DONE][first:] == 0) & (born + delay <= state.time)


def kernel_weights(kernel: Kernel, displacement_fn, star_position, gas_position, gas_mass,
                   n_neighbours: int):
    """W(r_sj, h_s) [S, G] and the norm sum_k m_k W_sk [S] of S stars over G gas particles;
    h_s = r_(n_neighbours + 1) / support over the occupied gas (mass > 0)."""
    dx = jax.vmap(lambda s: jax.vmap(lambda g: displacement_fn(g, s))(gas_position))(
        star_position)
    r = jnp.sqrt(jnp.sum(dx**2, axis=-1))                           # [S, G]
    r_occupied = jnp.where(gas_mass[None, :] > 0, r, jnp.inf)
    k = min(n_neighbours + 1, gas_mass.shape[0])
    nearest = -jax.lax.top_k(-r_occupied, k)[0]                      # ascending [S, k]
    h = nearest[:, -1] / kernel.support
    w = jnp.where(gas_mass[None, :] > 0, kernel.w(r, h[:, None]), 0.0)
    norm = jnp.sum(gas_mass[None, :] * w, axis=1)
    return w, norm


def feedback(kernel: Kernel, box, *, units=cooling_.GALACTIC,
             sn_per_msun: float = AGORA_SN_PER_MSUN, sn_energy: float = SN_ENERGY_ERG,
             delay_myr: float = AGORA_DELAY_MYR, delta_t: float | None = None,
             n_neighbours: int | None = None, max_explosions: int = 64,
             seed: int = 0) -> Term:
    """The supernova-feedback Term: an operator (state, fields, params, dt) -> state.

    Args:
      kernel: the SPH kernel (weights and support).
      box: the domain (minimum-image distances in a periodic box).
      units: code unit system.
      sn_per_msun, sn_energy: supernovae per Msun formed, erg per supernova.
      delay_myr: delay between birth and explosion [Myr].
      delta_t: None: deterministic thermal dump; a temperature jump [K] (DVS12: 10^7.5):
        the stochastic variant (module docstring).
      n_neighbours: gas neighbours that set h_s (default: the kernel's neighbour number at
        eta = 1.2, rounded: 58 in 3D, 18 in 2D).
      max_explosions: stars that may explode in one operator call (static shape).
      seed: seeds the per-particle keys of the stochastic variant when the state lacks them.
    Needs a State with a star block and the star-formation fields birth_time, initial_mass
    (`physics.star_formation.with_star_slots`).
    """
    from jaxsph.smoothing import expected_neighbour_number
    from jaxsph.space import from_box

    if not (isinstance(max_explosions, int) and max_explosions >= 1):
        raise ValueError(f"feedback max_explosions must be an int >= 1, got {max_explosions!r}")
    if not (isinstance(delay_myr, (int, float)) and delay_myr >= 0):
        raise ValueError(f"feedback delay_myr must be >= 0, got {delay_myr!r}")
    if not (sn_per_msun > 0 and sn_energy > 0):
        raise ValueError(f"feedback sn_per_msun and sn_energy must be > 0, got "
                         f"{sn_per_msun!r}, {sn_energy!r}")
    if delta_t is not None and not (isinstance(delta_t, (int, float)) and delta_t > 0):
        raise ValueError(f"feedback delta_t must be None or a temperature jump > 0 K, "
                         f"got {delta_t!r}")
    if n_neighbours is None:
        n_neighbours = int(round(expected_neighbour_number(kernel, 1.2)))
    if not (isinstance(n_neighbours, int) and n_neighbours >= 1):
        raise ValueError(f"feedback n_neighbours must be an int >= 1, got {n_neighbours!r}")
    displacement_fn = from_box(box)[0]
    e_per_mass = energy_per_mass(units, sn_energy=sn_energy, sn_per_msun=sn_per_msun)
    delay = delay_myr * MYR_S / units.time_cgs
    du_heat = None if delta_t is None else heating_energy(delta_t, units)

    def rates(state, fields, pairs, params):
        return zero_rates(state)

    def operator(state, fields, params, dt):
        star_formation.require_star_block(state, "feedback")
        g, first = state.counts[0], state.counts[0] + state.counts[1]
        n_star = state.counts[2]
        ready = due(state, jnp.asarray(delay, state.time.dtype))
        slots = jnp.nonzero(ready, size=min(max_explosions, n_star), fill_value=n_star)[0]
        real = slots < n_star
        rows = first + jnp.minimum(slots, n_star - 1)
        energy = jnp.where(real, e_per_mass * state.extra[INITIAL_MASS][rows], 0.0)  # [S]
        gas_mass = state.mass[:g]
        w, norm = kernel_weights(kernel, displacement_fn, state.position[rows],
                                 state.position[:g], gas_mass, n_neighbours)
        share = jnp.where(real & (norm > 0), energy / jnp.where(norm > 0, norm, 1.0), 0.0)
        du = jnp.sum(share[:, None] * w, axis=0)                       # [G]
        extra = dict(state.extra)
        if du_heat is not None:
            p = jnp.minimum(du / du_heat, 1.0)
            pairs = jax.vmap(jax.random.split)(extra[KEY][:g])
            uniform = jax.vmap(lambda k: jax.random.uniform(k, (), du.dtype))(pairs[:, 1])
            heated = (uniform < p) & jnp.any(real)
            du = jnp.where(heated, du_heat, 0.0)
            extra[KEY] = extra[KEY].at[:g].set(jnp.where(jnp.any(real), pairs[:, 0],
                                                         extra[KEY][:g]))
        extra[DONE] = extra[DONE].at[rows].max(real.astype(extra[DONE].dtype))
        du = jnp.where(gas_mass > 0, du, 0.0)
        received = require_extra(state, INJECTED, "feedback")   # the energy ledger
        extra[INJECTED] = received.at[:g].add(du)
        return state.replace(internal_energy=state.internal_energy.at[:g].add(du),
                             extra=extra)

    extra_init = {DONE: done_init, INJECTED: lambda state, params: 0.0}
    if du_heat is not None:
        extra_init[KEY] = lambda state, params: jax.random.split(jax.random.PRNGKey(seed),
                                                                 state.n)
    return Term("feedback", rates, operator=operator, extra_init=extra_init, particles=ALL)


def done_init(state, params):
    """Stars present when the field is first made (initial conditions) are marked as
    exploded: only stars formed in the run explode. Set extra["supernova_done"] = 0 on a
    star row to make it explode (tests)."""
    done = jnp.zeros_like(state.mass)
    if state.counts is None:
        return done
    first = state.counts[0] + state.counts[1]
    return done.at[first:].set((state.mass[first:] > 0).astype(done.dtype))
