"""Parameters and model assembly shared by the gas-dynamics scenes.

`hydro_parameters(...)` declares the knobs every hydro scene has (kernel, smoothing,
viscosity, time step, precision, neighbour search); `hydro_model(config, box)` turns
them into a `Model` whose term list holds only what the configuration switches on.
Presence is a static, named choice (`viscosity=none`, `conductivity=none`); the values
(alpha = beta = 0, alpha_u = 0 included) are differentiable `params`, so a tuning run can
start from or pass through zero.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.density import fixed_density
from jaxsph.integrate import INTEGRATORS
from jaxsph.kernels import KERNEL_NAMES, get_kernel
from jaxsph.model import Model
from jaxsph.neighbours import get_search
from jaxsph.physics.boundary import frozen
from jaxsph.physics.conductivity import conductivity
from jaxsph.physics.hydro import FORMULATIONS, GRADIENTS, hydro
from jaxsph.physics.switches import (
    SWITCH_NAMES,
    TIME_DEPENDENT,
    get_switch,
    init_extra,
    switch_params,
)
from jaxsph.physics.term import compose
from jaxsph.physics.viscosity import VISCOSITY_FORMS, get_viscosity
from jaxsph.scenes.base import Parameter
from jaxsph.space import Box

SMOOTHING = ("fixed", "variable")
CONDUCTIVITY_CHOICES = ("auto", "price2008", "none")
DTYPES = ("float64", "float32")
TIMESTEPS = ("global", "individual")


def hydro_parameters(*, gamma: float, smoothing: str = "variable", eta: float = 1.2,
                     switch: str = "none",
                     searches=("auto", "all_pairs", "sorted_1d", "cell_list")) -> tuple:
    """The common hydro parameters with scene-specific defaults."""
    return (
        Parameter("gamma", gamma, float, "adiabatic index", low=1.0, low_open=True),
        Parameter("kernel", "cubic", str, "smoothing kernel", choices=KERNEL_NAMES),
        Parameter("smoothing", smoothing, str,
                  "fixed: one h for all particles and times; variable: rho h^d = const",
                  choices=SMOOTHING),
        Parameter("eta", eta, float, "h = eta (m / rho)^(1/d); fixed h uses the sparsest state",
                  low=0.5, high=3.0),
        Parameter("formulation", "density-energy", str,
                  "density-energy: P = (gamma-1) rho u (SPEC); pressure-energy: P smoothed from "
                  "(gamma-1) m u (Saitoh & Makino 2013; Hopkins 2013), continuous at contacts",
                  choices=FORMULATIONS),
        Parameter("gradients", "kernel", str,
                  "kernel: grad W in the pressure force; integral: the integral-approach "
                  "gradients, exact for linear fields (Garcia-Senz et al. 2012; Rosswog 2015)",
                  choices=GRADIENTS),
        Parameter("alpha", 1.0, float, "Monaghan viscosity alpha (alpha_max with a "
                  "time-dependent switch); 0 is a value (viscosity=none removes the term)",
                  low=0.0),
        Parameter("beta", 2.0, float, "Monaghan viscosity beta", low=0.0),
        Parameter("epsilon", 0.01, float, "viscosity epsilon in mu_ij", low=0.0, low_open=True),
        Parameter("viscosity", "monaghan", str,
                  "monaghan: mu_ij form (SPEC, Monaghan 1992); signal: v_sig form (Monaghan "
                  "1997); none: no viscosity term", choices=VISCOSITY_FORMS + ("none",)),
        Parameter("switch", switch, str,
                  "viscosity switch (alpha is then alpha_max): none, balsara (1995), "
                  "morris-monaghan (1997), cullen-dehnen (2010, simplified), cullen-dehnen-full "
                  "(2010: d(div v)/dt indicator, R_i-shear limiter)", choices=SWITCH_NAMES),
        Parameter("alpha_min", 0.1, float, "floor of the time-dependent alpha", low=0.0),
        Parameter("decay", 0.1, float, "l in the switch decay time tau = h / (l c)",
                  low=0.0, high=1.0, low_open=True),
        Parameter("alpha_u", 0.0, float, "Price (2008) artificial conductivity alpha_u",
                  low=0.0),
        Parameter("conductivity", "auto", str,
                  "price2008: the Price (2008) conductivity term (alpha_u may be 0); none: no "
                  "term; auto: the term where alpha_u > 0", choices=CONDUCTIVITY_CHOICES),
        Parameter("integrator", "rk2", str, "time integrator: rk2 (SPEC) or leapfrog (KDK)",
                  choices=tuple(INTEGRATORS)),
        Parameter("timesteps", "global", str,
                  "global: every particle takes the smallest dt; individual: power-of-two "
                  "bins per particle, KDK leapfrog (jaxsph.timesteps; switch=none only)",
                  choices=TIMESTEPS),
        Parameter("cfl", 0.3, float, "Courant number C_CFL", low=0.0, high=1.0, low_open=True),
        Parameter("neighbours", "auto", str, "neighbour search", choices=tuple(searches)),
        Parameter("dtype", "float64", str, "floating-point precision", choices=DTYPES),
    )


def float_dtype(config: dict):
    """The dtype asked for; float64 needs jax_enable_x64 (a clear error otherwise)."""
    if config["dtype"] == "float64":
        if not jax.config.read("jax_enable_x64"):
            raise ValueError("dtype=float64 needs 64-bit JAX: call "
                             "jax.config.update('jax_enable_x64', True) first, or use dtype=float32")
        return jnp.float64
    return jnp.float32


def hydro_params(config: dict) -> dict:
    """The differentiable parameter pytree of a hydro scene: every continuous knob of the
    configured terms (a term that is absent has no entry).

    eos.gamma; timestep.cfl; smoothing.eta (variable h: the target of the h solve);
    viscosity.{alpha, beta, epsilon} (+ alpha_min, decay with a time-dependent switch);
    conductivity.alpha_u.
    """
    dtype = float_dtype(config)

    def f(x):
        return jnp.asarray(x, dtype)

    params = {"eos": {"gamma": f(config["gamma"])}, "timestep": {"cfl": f(config["cfl"])}}
    if config["smoothing"] == "variable":
        params["smoothing"] = {"eta": f(config["eta"])}
    if viscosity_on(config):
        params["viscosity"] = {"alpha": f(config["alpha"]), "beta": f(config["beta"]),
                               "epsilon": f(config["epsilon"])}
        if config["switch"] in TIME_DEPENDENT:
            params["viscosity"].update(
                {k: f(v) for k, v in switch_params(alpha_min=config["alpha_min"],
                                                   decay=config["decay"]).items()})
    if conductivity_on(config):
        params["conductivity"] = {"alpha_u": f(config["alpha_u"])}
    return params


def viscosity_on(config: dict) -> bool:
    """The viscosity term is present: config["viscosity"] != "none" (alpha = beta = 0 is
    a value, not an absence)."""
    return config.get("viscosity", "monaghan") != "none"


def conductivity_on(config: dict) -> bool:
    """The conductivity term is present: conductivity=price2008, or auto with alpha_u > 0."""
    choice = config.get("conductivity", "auto")
    return choice == "price2008" or (choice == "auto" and config["alpha_u"] > 0)


def hydro_state(config: dict, state):
    """`state` with the evolved fields the configured terms need (the time-dependent
    switches' State.extra["alpha"], started at alpha_max = config["alpha"], the value the
    switch term declares as its seed: `Model.init_extra` / `seed_extra` give the same
    from params)."""
    if not viscosity_on(config):
        return state
    kernel = get_kernel(config["kernel"], state.dim)
    return init_extra(get_switch(config["switch"], kernel), state, config["alpha"])


def seed_extra(model: Model, state, params):
    """`state` with every State.extra field the model's terms declare recomputed from
    `params` (Term.extra_init; e.g. the switch's alpha_i = params["viscosity"]["alpha"]),
    replacing the stored seed: inside a differentiated function this makes the seed a
    function of the parameters, so d/d alpha_max includes the seed's share."""
    declared = tuple(model.term.extra_init or ())
    kept = {k: v for k, v in state.extra.items() if k not in declared}
    return model.init_extra(state.replace(extra=kept), params)


H_FLOOR_RATIO = 0.05


def hydro_model(config: dict, box: Box, *, extra_terms=(), frozen_mask=None,
                initial_h=None) -> Model:
    """Assemble density stage, terms and search from a resolved hydro config.

    `frozen_mask` [n] (bool) marks boundary particles whose rates are zeroed
    (physics.boundary.frozen). With variable h, `initial_h` [n] sets the floor
    h >= H_FLOOR_RATIO * min(initial_h): 20x below the smallest initial h, far below
    what an adiabatic shock (compression <= (gamma+1)/(gamma-1)) reaches, it only acts
    where particles coincide (inviscid interpenetration), where rho h^d = m eta^d has no
    root in 1D."""
    dim = len(box.lower)
    kernel = get_kernel(config["kernel"], dim)
    variable = config["smoothing"] == "variable"
    if variable:
        from jaxsph import smoothing

        search = get_search(config["neighbours"], box)
        # Searches with per-particle radii (variable_h) let h_i grow by the radius factor
        # around its own value; the others cover the largest h for everyone.
        h_min = None if initial_h is None else H_FLOOR_RATIO * float(min(initial_h))
        fields_fn = smoothing.variable_density(kernel, eta=config["eta"],
                                               per_particle_radius=search.variable_h,
                                               h_min=h_min)
        radius_fn = smoothing.variable_radius(kernel)
        terms = [hydro(kernel, grad_h=True, formulation=config["formulation"],
                       gradients=config["gradients"])]
    else:
        search = get_search(config["neighbours"], box)
        fields_fn, radius_fn = fixed_density(kernel), None
        terms = [hydro(kernel, formulation=config["formulation"],
                       gradients=config["gradients"])]
    extra_fields = ()
    if viscosity_on(config):
        switch = get_switch(config["switch"], kernel)
        extra_fields = () if switch is None else tuple(switch.extra_fields)
        terms.append(get_viscosity(config["viscosity"], kernel, symmetrise=variable,
                                   switch=switch))
        if switch is not None and switch.term is not None:
            terms.append(switch.term)
    if conductivity_on(config):
        terms.append(conductivity(kernel))
    terms.extend(extra_terms)
    term = compose(*terms)
    if frozen_mask is not None:
        term = frozen(term, frozen_mask)
    return Model(kernel=kernel, box=box, fields_fn=fields_fn, term=term,
                 search=search, radius_fn=radius_fn, extra_fields=extra_fields)


GRAVITY = ("none", "direct", "tree")


def gravity_parameters(*, choices=GRAVITY, default: str = "direct", eps: float = 0.1) -> tuple:
    """The self-gravity parameters (`self_gravity` reads them); `choices` may omit "none"."""
    from jaxsph.physics import tree_gravity
    from jaxsph.physics.gravity import DEFAULT_C_ACC, DEFAULT_TILE

    return (
        Parameter("eps", eps, float, "gravitational softening (kernel support 2 eps)",
                  low=0.0, low_open=True),
        Parameter("G", 1.0, float, "gravitational constant", low=0.0, low_open=True),
        Parameter("c_acc", DEFAULT_C_ACC, float,
                  "acceleration criterion dt = c_acc sqrt(eps/|a|)", low=0.0, low_open=True),
        Parameter("gravity", default, str, "self-gravity: none, exact direct sum O(N^2) or "
                  "Barnes-Hut tree O(N log N) (physics.tree_gravity)", choices=tuple(choices)),
        Parameter("theta", tree_gravity.DEFAULT_THETA, float,
                  "tree opening angle (gravity=tree)", low=0.0, high=1.0, low_open=True,
                  high_open=True),
        Parameter("tile", DEFAULT_TILE, int, "source block size of the direct gravity sum",
                  low=1, high=1 << 20),
    )


def self_gravity(config: dict, position, mass, dtype):
    """The self-gravity term a config asks for, with its parameters.

    Uses config["gravity"] ("direct": exact softened sum, `physics.gravity`; "tree":
    Barnes-Hut with quadrupoles, `physics.tree_gravity`, lists sized on `position` with 2x
    head-room and an exact fallback on overflow), "theta", "tile", "G", "eps" (softening)
    and "c_acc" (dt = c_acc sqrt(eps / |a|)).

    Args:
      position: [n, 3] initial positions; mass: [n].
    Returns:
      (term, {"gravity": {"G", "softening"}, "timestep": {"c_acc"}}, potential_energy or
      None): potential_energy(state, params) is the tree's energy for the diagnostics
      (None: the direct sum's, the default).
    """
    from jaxsph.physics import tree_gravity
    from jaxsph.physics.gravity import gravity

    potential_energy = None
    if config["gravity"] == "tree":
        # Capacities measured on the initial state; a later overflow (a collapse changes the
        # tree) falls back to the exact sum for that evaluation, with a warning.
        plan = tree_gravity.plan_tree(np.asarray(position), np.asarray(mass),
                                      theta=config["theta"], capacity_multiplier=2.0)
        term = tree_gravity.tree_gravity(plan)
        potential_energy = tree_gravity.potential_energy_fn(plan)
    else:
        term = gravity(tile=config["tile"])
    params = {"gravity": {"G": jnp.asarray(config["G"], dtype),
                          "softening": jnp.asarray(config["eps"], dtype)},
              "timestep": {"c_acc": jnp.asarray(config["c_acc"], dtype)}}
    return term, params, potential_energy
