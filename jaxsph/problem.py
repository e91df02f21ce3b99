"""Your own problem: a run from arrays plus named choices, validated like a scene's parameters.

`problem(position=..., mass=..., internal_energy=..., box=..., output_times=..., **choices)`
returns the same `Setup` a registered scene builds, so `simulate.run`, `runner.run_setup`
(snapshots, summary.json and figures as `jaxsph run` writes them) and the differentiable
rollouts take it unchanged. The choices are `PARAMETERS` (kernel, smoothing, viscosity,
switch, gravity, ...; `jaxsph.problem.describe()` lists them with defaults and ranges): an
unknown or ill-typed one raises the ValueError a scene's `--set` gives, before anything is
built. See docs/own_problem.md and notebooks/04_your_own_problem.ipynb.
"""

from __future__ import annotations

import math

import numpy as np

from jaxsph.scenes.base import Scene, Setup
from jaxsph.scenes.common import (
    float_dtype,
    gravity_parameters,
    hydro_model,
    hydro_parameters,
    hydro_params,
    hydro_state,
    self_gravity,
)
from jaxsph.space import Box
from jaxsph.state import make_state
from jaxsph.validate import check_state

SEARCHES = ("auto", "tree", "all_pairs", "sorted_1d", "cell_list")
PARAMETERS = hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", switch="cullen-dehnen",
                              searches=SEARCHES) + gravity_parameters(default="none")


def _choices(name: str, choices: dict) -> dict:
    """Resolve the named choices through a Scene, so the errors are a scene's."""
    return Scene(name=name, summary="", parameters=PARAMETERS, builder=None).resolve(choices)


def describe() -> str:
    """One line per choice: name = default, valid values; what it does."""
    width = max(len(p.name) for p in PARAMETERS)
    return "\n".join(f"{p.name:{width}s} = {p.default!s:14s} {p.describe_range()}; {p.help}"
                     for p in PARAMETERS)


def as_box(box) -> Box:
    """A `Box` from a Box, or from (lower, upper) (periodic) / {"lower", "upper",
    "periodic"}; ValueError says what a box must be."""
    if isinstance(box, Box):
        lower, upper, periodic = box
    elif isinstance(box, dict):
        unknown = set(box) - {"lower", "upper", "periodic"}
        if unknown or not {"lower", "upper"} <= set(box):
            raise ValueError("box as a dict needs keys 'lower', 'upper' (and optionally "
                             f"'periodic'), got {sorted(box)}")
        lower, upper, periodic = box["lower"], box["upper"], box.get("periodic", True)
    elif isinstance(box, (tuple, list)) and len(box) == 2:
        (lower, upper), periodic = box, True
    else:
        raise ValueError("box must be a jaxsph.space.Box, (lower, upper) for a periodic box, "
                         "or {'lower': ..., 'upper': ..., 'periodic': bool}; "
                         f"got {box!r}")
    lower = tuple(float(x) for x in np.atleast_1d(lower))
    upper = tuple(float(x) for x in np.atleast_1d(upper))
    if len(lower) != len(upper) or not all(math.isfinite(x) for x in lower + upper) or \
            not all(u > lo for lo, u in zip(lower, upper)):
        raise ValueError(f"box corners must be finite with upper > lower on every axis, got "
                         f"lower {lower}, upper {upper}")
    return Box(lower=lower, upper=upper, periodic=bool(periodic))


def estimate_smoothing_length(position, mass, *, eta: float, box: Box) -> np.ndarray:
    """[n] starting h = eta (m / rho)^(1/d), rho the mass density binned on a grid of
    2^(k d) <= n / 8 cells over the box (free boxes: over the particles' extent). Only a start:
    with smoothing=variable the h solver converges it at the first evaluation; with
    smoothing=fixed the largest value is used by everyone."""
    position = np.asarray(position, float)
    n, dim = position.shape
    if box.periodic:
        lower, upper = np.array(box.lower), np.array(box.upper)
    else:
        lower, upper = position.min(0), position.max(0)
        pad = 1e-9 + 0.5 * (upper - lower) / max(n ** (1 / dim), 1.0)
        lower, upper = lower - pad, upper + pad
    length = np.maximum(upper - lower, 1e-300)
    # A power of two per axis (>= 8 particles a cell on average): a lattice of 2^k per side
    # fills every cell equally.
    cells = 2 ** max(0, int(math.floor(math.log2(max(n / 8, 1.0)) / dim)))
    index = np.clip(((position - lower) / length * cells).astype(int), 0, cells - 1)
    flat = np.ravel_multi_index(index.T, (cells,) * dim)
    cell_mass = np.bincount(flat, weights=np.asarray(mass, float), minlength=cells**dim)
    rho = cell_mass[flat] / np.prod(length / cells)
    return eta * (np.asarray(mass, float) / rho) ** (1.0 / dim)


def problem(*, position, mass, internal_energy, box, output_times, velocity=None,
            smoothing_length=None, name: str = "problem", exact=None, region=None,
            **choices) -> Setup:
    """A Setup from initial arrays and named physics choices.

    Args:
      position: [n, dim] (dim 1, 2, 3; [n] for 1D) initial positions.
      mass: [n] or a scalar.
      internal_energy: [n] or a scalar specific internal energy u (P = (gamma - 1) rho u).
      box: `Box(lower, upper, periodic)`, (lower, upper) for a periodic box, or a dict;
        a free (open) box's corners only bound where the output plots look.
      output_times: increasing times > 0 of the snapshots.
      velocity: [n, dim] (default at rest).
      smoothing_length: [n] starting h (default: `estimate_smoothing_length`, then, with
        smoothing=variable, solved to rho h^d = m eta^d here, one compilation).
      name: written into the snapshots and summary.
      exact: optional exact(x [n], t) -> {"density", "velocity", "pressure",
        "internal_energy"} for 1D profile comparisons (errors.json, the figure).
      region: (low, high) in x where `exact` is compared.
      **choices: any of `PARAMETERS` (see `describe()`): kernel, smoothing, eta, alpha,
        beta, epsilon, viscosity, switch, alpha_min, decay, alpha_u, integrator, cfl,
        neighbours, dtype, gamma, gravity, eps, G, c_acc, theta, tile.
    Returns:
      Setup (model, state, params, output_times, config).
    Raises:
      ValueError for an unknown or ill-typed choice, a bad box or bad arrays (before
      anything is compiled).
    """
    config = _choices(name, choices)
    box = as_box(box)
    dtype = float_dtype(config)
    position = np.asarray(position, float)
    if position.ndim == 1:
        position = position[:, None]
    if position.ndim != 2 or position.shape[1] != len(box.lower):
        raise ValueError(f"position must have shape [n, {len(box.lower)}] for this "
                         f"{len(box.lower)}D box, got {position.shape}")
    n, dim = position.shape
    if config["gravity"] != "none" and dim != 3:
        raise ValueError(f"gravity={config['gravity']} needs a 3D problem, got {dim}D")
    times = tuple(float(t) for t in np.atleast_1d(output_times))
    if not times or not all(math.isfinite(t) for t in times) or times[0] <= 0 or \
            any(b <= a for a, b in zip(times, times[1:])):
        raise ValueError(f"output_times must be finite, increasing and > 0, got {times}")
    mass = np.broadcast_to(np.asarray(mass, float), (n,))
    velocity = np.zeros_like(position) if velocity is None else velocity
    estimated = smoothing_length is None
    if estimated:
        if np.all(np.isfinite(position)) and np.all(mass > 0):
            smoothing_length = estimate_smoothing_length(position, mass, eta=config["eta"],
                                                         box=box)
        else:
            smoothing_length = np.ones(n)      # check_state names the bad particles
    if config["smoothing"] == "fixed":
        smoothing_length = np.full(n, float(np.max(smoothing_length)))
    state = make_state(position, velocity, mass, internal_energy, smoothing_length,
                       dtype=dtype)
    check_state(state)
    state = hydro_state(config, state)
    extra_terms, params = (), hydro_params(config)
    potential_energy = None
    if config["gravity"] != "none":
        term, gravity_params, potential_energy = self_gravity(config, position, mass, dtype)
        extra_terms = (term,)
        params["timestep"] = {**params["timestep"], **gravity_params["timestep"]}
        params["gravity"] = gravity_params["gravity"]
    model = hydro_model(config, box, extra_terms=extra_terms,
                        initial_h=np.asarray(smoothing_length))
    if estimated and config["smoothing"] == "variable":
        # The estimate is rough (binned density): solve rho h^d = m eta^d now, re-allocating
        # the list around the solved h, so the run starts on the constraint (inside a step
        # the solve may not leave the list's coverage).
        from jaxsph.simulate import converge_smoothing, make_fields

        state, _, _ = converge_smoothing(model, state, model.allocate(state), params,
                                         make_fields(model, dt_max=False))
    return Setup(name=name, model=model, state=state, params=params, output_times=times,
                 exact=exact, region=region, config=config, potential_energy=potential_energy)
