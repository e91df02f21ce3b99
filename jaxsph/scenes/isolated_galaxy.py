"""`isolated-galaxy`: a Hernquist dark-matter halo with an exponential gas disc, in physical
units (GALACTIC: kpc, 1e10 Msun, km/s), with cooling, star formation and supernova feedback
on (each a term; `physics=adiabatic` leaves only hydro + gravity). Small N, so it runs here.

Defaults follow the AGORA isolated disc's gas (Kim et al. 2016: gas disc 8.59e9 Msun,
R_d = 3.432 kpc, z_d = 0.1 R_d) in a Hernquist halo of 1e12 Msun, a = 30 kpc (the AGORA
halo is NFW; Springel, Di Matteo & Hernquist 2005 use the Hernquist halo of the same mass).
- Halo (`halo`): "static" (default) is the Hernquist potential as an external term
  (`physics.external_potential`, core eps = `eps`; SWIFT's IsolatedGalaxy examples do the
  same): no halo particles, so no two-body heating of the disc by 1e9 Msun halo particles
  and no global step set by their close encounters. "live" samples `n_dm`
  particles with `nbody.hernquist_sample` (isotropic distribution function, Hernquist
  1990), scaled to M_h, a, ignoring the disc's potential (the disc is 1 % of the mass).
- Gas: Sigma(R) = M_g / (2 pi R_d^2) exp(-R / R_d) (radii by inverting the cumulative mass
  1 - (1 + x) e^-x, x = R / R_d), rho ~ sech^2(z / z_d) (z = z_d artanh(2 X - 1)),
  T0 = 1e4 K; circular speed v_c^2 = G (M_h(<r) + M_g(<R)) / R (the disc's mass treated as
  spherical; `rotation=spherical`, the default), no pressure support: not an exact
  equilibrium (SDH05 solve the vertical balance and the gas pressure; not done here).
  `rotation=measured` takes v_c^2 = <R a_R> in radial bins from the particles' own
  softened gravity and the halo (`measured_curve`): what a thick, softened disc needs
  where it dominates the mass (experiments/results/isolated_galaxy_stars.md compares the
  two curves and the discs they start).
- Stellar disc (`n_stars` > 0; none by default): `stellar_mass` (AGORA's 3.437e10 Msun,
  the disc's 80 %) in the gas disc's exponential sech^2 profile, as old star particles
  (PartType4, birth time -10 Gyr, never exploding), with Hernquist's (1993) velocity
  moments (`stellar_disc_velocities`: isothermal-sheet sigma_z, sigma_R from Toomre's
  `toomre_q` at 2.43 R_d, asymmetric drift); the gas's v_c then includes the stars'
  mass. No bulge.
- Star slots: `star_capacity` (default n_gas: every gas particle can form a star).
- Viscosity: Monaghan with the Balsara (1995) switch by default (GADGET-2's viscosity
  has it, Springel 2005): constant alpha = 1 heats the shearing disc (experiments/results/isolated_galaxy.md,
  the adiabatic runs with switch=none and balsara).
- `jeans_factor` > 0 adds the Jeans pressure floor (`eos.jeans_pressure`, params
  "pressure_floor"); off by default. The floor exceeds the thermal pressure where
  rho^(1/3) > gamma (gamma - 1) u pi / (16 G N_J^(2/3) eta^2 m^(2/3)) (P_J = P with
  H = 2 eta (m / rho)^(1/3)): at small N (heavy particles) it holds up the whole disc,
  not only the collapsing clumps (experiments/results/isolated_galaxy_switch_none_jeans10.md).
Outputs every `dt_out` Myr up to `t_end` Myr.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from jaxsph.kernels import get_kernel
from jaxsph.physics import cooling as cooling_
from jaxsph.physics import external_potential as external
from jaxsph.physics import feedback as feedback_
from jaxsph.physics import star_formation as sf
from jaxsph.physics.gravity import potential_energy as direct_potential_energy
from jaxsph.scenes.base import Parameter, Scene, Setup
from jaxsph.scenes.common import (
    float_dtype,
    gravity_parameters,
    hydro_model,
    hydro_parameters,
    hydro_params,
    self_gravity,
)
from jaxsph.scenes.nbody import hernquist_sample
from jaxsph.space import Box
from jaxsph.state import BIRTH_TIME, make_state, particles

UNITS = cooling_.GALACTIC
MYR = feedback_.MYR_S / UNITS.time_cgs        # code time of one Myr
IC_BIRTH_TIME = -10_000.0 * MYR              # birth time of the initial disc's stars
PHYSICS = ("galaxy", "adiabatic")
HALOS = ("static", "live")
ROTATIONS = ("spherical", "measured")

PARAMETERS = (
    Parameter("n_gas", 2000, int, "gas particles", low=64, high=10**7),
    Parameter("halo", "static", str, "dark-matter halo: static Hernquist potential or live "
              "particles (n_dm)", choices=HALOS),
    Parameter("n_dm", 2000, int, "dark-matter particles (halo=live)", low=16, high=10**7),
    Parameter("halo_mass", 100.0, float, "Hernquist halo mass [1e10 Msun]", low=0.0,
              low_open=True),
    Parameter("halo_scale", 30.0, float, "Hernquist scale radius a [kpc]", low=0.0,
              low_open=True),
    Parameter("gas_mass", 0.859, float, "gas disc mass [1e10 Msun]", low=0.0, low_open=True),
    Parameter("disc_scale", 3.432, float, "exponential scale length R_d [kpc]", low=0.0,
              low_open=True),
    Parameter("disc_height", 0.3432, float, "sech^2 scale height z_d [kpc]", low=0.0,
              low_open=True),
    Parameter("n_stars", 0, int, "stellar-disc particles (0: no stellar disc)", low=0,
              high=10**7),
    Parameter("stellar_mass", 3.437, float, "stellar disc mass [1e10 Msun] (AGORA's)",
              low=0.0, low_open=True),
    Parameter("toomre_q", 1.5, float, "stellar disc's Toomre Q at 2.43 R_d (sets sigma_R)",
              low=0.0, low_open=True),
    Parameter("rotation", "spherical", str, "circular speed of the initial discs: the "
              "discs' mass as a sphere, or measured from the particles' own softened "
              "gravity", choices=ROTATIONS),
    Parameter("T0", 1e4, float, "initial gas temperature [K]", low=10.0, high=1e8),
    Parameter("physics", "galaxy", str, "galaxy: cooling + star formation + feedback; "
              "adiabatic: hydro + gravity only", choices=PHYSICS),
    Parameter("star_capacity", 0, int, "star slots (0: n_gas)", low=0),
    Parameter("efficiency", sf.AGORA_EFFICIENCY, float, "star formation efficiency per "
              "free-fall time", low=0.0, high=1.0),
    Parameter("delta_t", 0.0, float, "supernova heating: 0 thermal dump to the kernel "
              "neighbours; > 0 Dalla Vecchia & Schaye (2012) stochastic heating by this "
              "temperature jump [K] (their 10^7.5)", low=0.0),
    Parameter("jeans_factor", 0.0, float, "Jeans pressure floor: 0 none; > 0 N_J of "
              "P_J = 4/pi G N_J^(2/3) rho^2 H^2 / gamma (eos.jeans_pressure; GEAR's 10)",
              low=0.0),
    Parameter("seed", 0, int, "random seed of the sampling and of the star formation", low=0),
    Parameter("t_end", 100.0, float, "last output time [Myr]", low=0.0, low_open=True),
    Parameter("dt_out", 10.0, float, "output interval [Myr]", low=0.0, low_open=True),
) + tuple(p for p in gravity_parameters(choices=("direct", "tree"), eps=0.1)
          if p.name != "G") + hydro_parameters(
    gamma=5.0 / 3.0, smoothing="variable", switch="balsara",
    searches=("auto", "tree", "all_pairs"))


def exponential_disc(n, rng, *, scale, height):
    """[n, 3] positions of an exponential sech^2 disc (module docstring)."""
    grid = np.linspace(0.0, 40.0, 40001)
    cumulative = 1.0 - (1.0 + grid) * np.exp(-grid)
    R = scale * np.interp(rng.uniform(0.0, cumulative[-1], n), cumulative, grid)
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    z = height * np.arctanh(rng.uniform(-1.0, 1.0, n) * (1.0 - 1e-12))
    return np.stack([R * np.cos(phi), R * np.sin(phi), z], axis=1)


def circular_speed(R, *, G, halo_mass, halo_scale, gas_mass, disc_scale):
    """v_c(R) [code] of the Hernquist halo plus the discs' enclosed mass (as a sphere);
    gas_mass is the mass of every exponential disc of scale disc_scale (gas + stars)."""
    R = np.maximum(R, 1e-6 * disc_scale)
    m_halo = halo_mass * R**2 / (R + halo_scale) ** 2
    x = R / disc_scale
    m_disc = gas_mass * (1.0 - (1.0 + x) * np.exp(-x))
    return np.sqrt(G * (m_halo + m_disc) / R)


def spherical_curve(R_max, *, G, halo_mass, halo_scale, disc_mass, disc_scale):
    """(R [m], v_c^2 [m]) of `circular_speed` (the discs' mass taken as spherical) on a grid
    from 0 to R_max."""
    R = np.linspace(0.0, R_max, 4001)
    R[0] = 1e-6 * disc_scale
    return R, circular_speed(R, G=G, halo_mass=halo_mass, halo_scale=halo_scale,
                             gas_mass=disc_mass, disc_scale=disc_scale) ** 2


def measured_curve(position, mass, disc, *, G, softening, halo=None, per_bin=100):
    """(R [m], v_c^2 [m]) measured from the particles' own gravity: the mean of R a_R over
    radial bins of `per_bin` disc particles (rows where `disc` [n] is True), with a the
    softened direct sum over every particle (`physics.gravity.accelerations`, the force a
    run uses; O(n^2) work, once per set-up) plus the static Hernquist halo's, halo =
    (mass, scale, core) or None; the curve starts at (0, 0). What a thick, softened disc
    needs where it dominates the mass, rather than the spherical approximation
    `circular_speed` (experiments/results/isolated_galaxy_stars.md)."""
    import jax.numpy as jnp

    from jaxsph.physics.gravity import accelerations

    acc = np.asarray(accelerations(jnp.asarray(position), jnp.asarray(mass), G, softening),
                     np.float64)
    x, a = position[disc], acc[disc]
    R = np.maximum(np.hypot(x[:, 0], x[:, 1]), 1e-12)
    a_R = -(a[:, 0] * x[:, 0] + a[:, 1] * x[:, 1]) / R
    if halo is not None:
        halo_mass, scale, core = halo
        r_s = np.sqrt(np.sum(x**2, axis=1) + core**2)
        a_R = a_R + G * halo_mass / (r_s + scale) ** 2 * R / r_s
    order = np.argsort(R, kind="stable")
    bins = max(len(R) // per_bin, 1)
    groups = np.array_split(order, bins)
    R_mid = np.array([R[g].mean() for g in groups])
    v2 = np.array([np.mean(R[g] * a_R[g]) for g in groups])
    return np.concatenate([[0.0], R_mid]), np.concatenate([[0.0], np.maximum(v2, 0.0)])


def stellar_disc_velocities(position, rng, curve, *, G, disc_mass, stellar_mass, disc_scale,
                            disc_height, toomre_q):
    """[n, 3] velocities of an exponential sech^2 stellar disc in equilibrium, the
    construction of Hernquist (1993, ApJS 86, 389) with the moments as Gaussians:
    - vertical: the isothermal sheet, sigma_z^2 = pi G Sigma(R) z_d (Spitzer 1942), with
      Sigma the surface density of both discs (disc_mass, gas + stars);
    - radial: sigma_R^2 proportional to exp(-R / R_d), normalised so that Toomre's
      Q = sigma_R kappa / (3.36 G Sigma_*) equals `toomre_q` at R = 2.43 R_d (Hernquist's
      solar-neighbourhood choice, his 1.5);
    - azimuthal: sigma_phi^2 = sigma_R^2 kappa^2 / (4 Omega^2) (epicyclic approximation)
      about the mean streaming speed from the asymmetric drift,
      v_phi^2 = v_c^2 + sigma_R^2 (1 - kappa^2 / (4 Omega^2) - 2 R / R_d) (0 where < 0);
    v_c^2 from `curve` = (R [m], v_c^2 [m]) (`spherical_curve` or `measured_curve`),
    kappa^2 = R^-3 d(R^2 v_c^2)/dR from it, kappa^2 / (4 Omega^2) kept within its
    Keplerian and solid-body bounds [1/4, 1].
    """
    R_grid, v2_grid = curve
    R_grid = np.maximum(R_grid, 1e-6 * disc_scale)
    kappa2_grid = np.gradient(R_grid**2 * v2_grid, R_grid) / R_grid**3
    R = np.maximum(np.hypot(position[:, 0], position[:, 1]), R_grid[0])
    v2 = np.interp(R, R_grid, v2_grid)
    ratio = np.clip(np.interp(R, R_grid, kappa2_grid) * R**2 / np.maximum(4.0 * v2, 1e-30),
                    0.25, 1.0)                                   # kappa^2 / (4 Omega^2)

    def sigma_star(r):
        return stellar_mass / (2 * math.pi * disc_scale**2) * np.exp(-r / disc_scale)

    r_ref = 2.43 * disc_scale
    kappa_ref = math.sqrt(max(float(np.interp(r_ref, R_grid, kappa2_grid)), 1e-30))
    sigma_r_ref = toomre_q * 3.36 * G * sigma_star(r_ref) / kappa_ref
    sigma_r2 = sigma_r_ref**2 * np.exp(-(R - r_ref) / disc_scale)
    sigma_z2 = math.pi * G * disc_height * disc_mass / (2 * math.pi * disc_scale**2) * np.exp(
        -R / disc_scale)
    v_phi = np.sqrt(np.maximum(v2 + sigma_r2 * (1.0 - ratio - 2.0 * R / disc_scale), 0.0))
    n = position.shape[0]
    v_R = np.sqrt(sigma_r2) * rng.standard_normal(n)
    v_t = v_phi + np.sqrt(sigma_r2 * ratio) * rng.standard_normal(n)
    v_z = np.sqrt(sigma_z2) * rng.standard_normal(n)
    c, s = position[:, 0] / R, position[:, 1] / R
    return np.stack([v_R * c - v_t * s, v_R * s + v_t * c, v_z], axis=1)


def galaxy_setup(config: dict) -> Setup:
    config = dict(config)
    dtype = float_dtype(config)
    rng = np.random.default_rng(config["seed"])
    G = sf.gravitational_constant(UNITS)
    config["G"] = G                         # physical units: G is not a parameter
    n_gas, n_dm = config["n_gas"], config["n_dm"]
    a, M_h = config["halo_scale"], config["halo_mass"]
    live = config["halo"] == "live"
    dark_matter = None
    if live:
        x_dm, v_dm = hernquist_sample(n_dm, seed=config["seed"])
        dark_matter = (a * x_dm, math.sqrt(G * M_h / a) * v_dm, np.full(n_dm, M_h / n_dm))
    x_gas = exponential_disc(n_gas, rng, scale=config["disc_scale"],
                             height=config["disc_height"])
    n_stars = config["n_stars"]
    disc_mass = config["gas_mass"] + (config["stellar_mass"] if n_stars else 0.0)
    m_gas = config["gas_mass"] / n_gas
    x_star = m_star = None
    if n_stars:
        x_star = exponential_disc(n_stars, rng, scale=config["disc_scale"],
                                  height=config["disc_height"])
        m_star = np.full(n_stars, config["stellar_mass"] / n_stars)
    discs = [x_gas] + ([x_star] if n_stars else [])
    R = np.hypot(x_gas[:, 0], x_gas[:, 1])
    if config["rotation"] == "measured":
        every = discs + ([dark_matter[0]] if live else [])
        masses = [np.full(n_gas, m_gas)] + ([m_star] if n_stars else []) + (
            [dark_matter[2]] if live else [])
        is_disc = np.concatenate([np.ones(len(x), bool) for x in discs]
                                 + ([np.zeros(n_dm, bool)] if live else []))
        curve = measured_curve(np.concatenate(every), np.concatenate(masses), is_disc,
                               G=G, softening=config["eps"],
                               halo=None if live else (M_h, a, config["eps"]))
        v_c = np.sqrt(np.interp(R, *curve))
    else:
        curve = None                # the stars' curve (below) is only needed with stars
        if n_stars:
            R_max = 1.05 * max(float(np.max(np.hypot(x[:, 0], x[:, 1]))) for x in discs)
            curve = spherical_curve(R_max, G=G, halo_mass=M_h, halo_scale=a,
                                    disc_mass=disc_mass, disc_scale=config["disc_scale"])
        v_c = circular_speed(R, G=G, halo_mass=M_h, halo_scale=a, gas_mass=disc_mass,
                             disc_scale=config["disc_scale"])
    R_safe = np.maximum(R, 1e-12)
    v_gas = np.stack([-v_c * x_gas[:, 1] / R_safe, v_c * x_gas[:, 0] / R_safe,
                      np.zeros(n_gas)], axis=1)
    # Starting guess for h: eta (m / rho)^(1/3) with the analytic disc density.
    sigma = config["gas_mass"] / (2 * math.pi * config["disc_scale"] ** 2) * np.exp(
        -R / config["disc_scale"])
    rho = sigma / (2 * config["disc_height"]) / np.cosh(x_gas[:, 2] / config["disc_height"]) ** 2
    h = config["eta"] * (m_gas / np.maximum(rho, 1e-12)) ** (1.0 / 3.0)
    h = np.minimum(h, 10.0 * config["disc_scale"])
    u0 = float(cooling_.u_from_temperature(config["T0"], UNITS))
    gas = make_state(x_gas, v_gas, m_gas, u0, h, dtype=dtype)
    stars = None
    if n_stars:
        v_star = stellar_disc_velocities(
            x_star, rng, curve, G=G, disc_mass=disc_mass,
            stellar_mass=config["stellar_mass"], disc_scale=config["disc_scale"],
            disc_height=config["disc_height"], toomre_q=config["toomre_q"])
        stars = (x_star, v_star, m_star)
    state = particles(gas=gas, dark_matter=dark_matter, stars=stars, dtype=dtype)
    extent = 1.05 * float(np.max(np.abs(np.asarray(state.position))))
    box = Box(lower=(-extent,) * 3, upper=(extent,) * 3, periodic=False)
    extra_terms = []
    kernel = get_kernel(config["kernel"], 3)
    if config["physics"] == "galaxy":
        capacity = config["star_capacity"] or n_gas
        state = sf.with_star_slots(state, capacity, seed=config["seed"])
        if n_stars:     # the disc's stars are old: only stars formed in the run have t >= 0
            first = n_gas + state.counts[1]
            born = state.extra[BIRTH_TIME].at[first:first + n_stars].set(IC_BIRTH_TIME)
            state = state.replace(extra={**state.extra, BIRTH_TIME: born})
        extra_terms = [cooling_.cooling(units=UNITS),
                       sf.star_formation(units=UNITS, seed=config["seed"]),
                       feedback_.feedback(kernel, box, units=UNITS, seed=config["seed"],
                                          delta_t=config["delta_t"] or None)]
        state = cooling_.init_radiated(state)
    gravity_term, gravity_params, self_energy = self_gravity(
        config, np.asarray(state.position), np.asarray(state.mass), dtype)
    gravity_terms, potential_energy = (gravity_term,), self_energy
    if not live:
        gravity_terms += (external.hernquist_halo(),)

        def potential_energy(state, params):
            own = (self_energy(state, params) if self_energy is not None
                   else direct_potential_energy(state, params))
            return own + external.halo_energy(state, params)
    model = hydro_model(config, box,
                        extra_terms=(*gravity_terms, *extra_terms), initial_h=h)
    params = hydro_params(config)
    params["timestep"] = {**params["timestep"], **gravity_params["timestep"]}
    params["gravity"] = {**gravity_params["gravity"], "G": jnp.asarray(G, dtype)}
    if not live:
        params["halo"] = external.hernquist_halo_params(M_h, a, config["eps"], dtype=dtype)
    if config["jeans_factor"] > 0:
        params["pressure_floor"] = {
            "jeans_factor": jnp.asarray(config["jeans_factor"], dtype),
            "support": jnp.asarray(kernel.support, dtype)}
    if config["physics"] == "galaxy":
        params["cooling"] = cooling_.cooling_params(1.0, dtype)
        params["star_formation"] = sf.star_formation_params(config["efficiency"], dtype)
    count = max(1, math.floor(config["t_end"] / config["dt_out"] + 1e-9))
    times = tuple(config["dt_out"] * MYR * k for k in range(1, count + 1))
    return Setup(name="isolated-galaxy", model=model, state=state, params=params,
                 output_times=times, exact=None, region=None, config=config,
                 potential_energy=potential_energy)


ISOLATED_GALAXY = Scene(
    name="isolated-galaxy",
    summary=("Hernquist dark-matter halo (1e12 Msun) with an exponential gas disc (AGORA's, "
             "8.6e9 Msun; a stellar disc with n_stars), physical units, cooling + star "
             "formation + supernova feedback"),
    parameters=PARAMETERS,
    builder=galaxy_setup,
)

SCENES = {"isolated-galaxy": ISOLATED_GALAXY}
