"""The 3D Evrard (1988) collapse (SPEC "3D Evrard collapse"; Hernquist & Katz 1989 sec. 4.2).

A cold gas sphere at rest, G = M = R = 1, rho = M / (2 pi R^2 r) for r <= R, u = 0.05,
gamma = 5/3, kernel-softened self-gravity (eps = 0.1): `gravity=direct` (exact, O(N^2), the
default) or `gravity=tree` (physics.tree_gravity, theta = 0.5; lists sized on the initial
state with 2x head-room, exact fallback on overflow). Particles: a uniform cubic lattice
cut to the n points nearest the centre, each point moved along its own ray to the radius
r = sqrt(F), F its (tie-averaged) rank fraction in lattice radius: then M(<r) = r^2 exactly
in the mean, the angular structure stays the lattice's (no Poisson noise), all masses 1/n.
Free boundaries: the box is free and the neighbour search refits its extent at each
allocation (the default `tree` search at every rebuild; `cell_list`: a particle leaving the
gridded extent sets the overflow flag and the host re-allocates).
Outputs at t / t_ff = 0.88, 2.20 (t_ff = (pi^2/8)^(1/2)) and every 0.1 in t up to t_end = 3;
the t = 0 snapshot is the initial state itself.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import warnings

import numpy as np

from jaxsph.scenes.base import Parameter, Scene, Setup
from jaxsph.scenes.common import (
    float_dtype,
    gravity_parameters,
    hydro_model,
    hydro_parameters,
    hydro_params,
    self_gravity,
)
from jaxsph.space import Box
from jaxsph.state import make_state

T_FF = math.sqrt(math.pi**2 / 8.0)
SNAPSHOT_FRACTIONS = (0.88, 2.20)      # t / t_ff of the profile figures
BOX = Box(lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 1.0), periodic=False)
SEARCHES = ("auto", "cell_list", "tree", "all_pairs")
GRAVITY = ("direct", "tree")


def rho_star(mass=1.0, radius=1.0):
    """SPEC's density unit rho* = 3 M / (4 pi R^3)."""
    return 3.0 * mass / (4.0 * math.pi * radius**3)


def u_star(G=1.0, mass=1.0, radius=1.0):
    """SPEC's energy unit u* = G M / R."""
    return G * mass / radius


def initial_density(r, mass=1.0, radius=1.0):
    """rho(r) = M / (2 pi R^2 r), r <= R (0 outside)."""
    r = np.asarray(r, float)
    return np.where(r <= radius, mass / (2.0 * math.pi * radius**2 * np.maximum(r, 1e-300)), 0.0)


def lattice_sphere(n: int):
    """n points of a uniform cubic lattice, stretched radially so that M(<r) = r^2.

    Returns:
      [n, 3] float64 positions inside the unit sphere (|x| <= sqrt(1 - 0.5 / n)).
    """
    if n < 8:
        raise ValueError(f"evrard needs n >= 8 particles, got {n}")
    spacing = (4.0 * math.pi / (3.0 * n)) ** (1.0 / 3.0)   # n cells fill the unit sphere
    m = math.ceil(1.0 / spacing) + 2
    axis = (np.arange(-m, m) + 0.5) * spacing               # offset: no point at the centre
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(grid, axis=1)
    # Order by radius, ties (lattice shells) by a fixed angular key so the cut is deterministic.
    order = np.lexsort((grid[:, 2], grid[:, 1], grid[:, 0], np.round(r, 12)))[:n]
    grid, r = grid[order], r[order]
    # Tie-averaged rank: points of one lattice shell keep one common radius.
    _, first, counts = np.unique(np.round(r, 12), return_index=True, return_counts=True)
    mean_rank = np.repeat(first + 0.5 * (counts - 1), counts)
    fraction = (mean_rank + 0.5) / n                          # M(<r) of the point
    new_r = np.sqrt(fraction)
    return grid * (new_r / r)[:, None]


def cold_collapse_radius(r0, t, G=1.0):
    """Pressure-free collapse of the shell with M(<r0) = r0^2 (M = R = 1 units):
    r = r0 cos^2(theta), t = sqrt(r0^3 / (2 G M(r0))) (theta + sin(theta) cos(theta)),
    valid until the shell reaches the centre at t = (pi / 2) sqrt(r0 / (2 G)).

    Args:
      r0: [...] initial radii (0 < r0 <= 1).  t: [] or [...] times.
    Returns:
      [...] r(t) (0 after the collapse).
    """
    r0 = np.asarray(r0, float)
    t = np.broadcast_to(np.asarray(t, float), r0.shape)
    scale = np.sqrt(r0**3 / (2.0 * G * r0**2))
    target = t / scale
    lo, hi = np.zeros_like(target), np.full_like(target, 0.5 * math.pi)
    for _ in range(80):                                        # theta + sin cos is monotonic
        mid = 0.5 * (lo + hi)
        below = mid + np.sin(mid) * np.cos(mid) < target
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    theta = 0.5 * (lo + hi)
    return np.where(target >= 0.5 * math.pi, 0.0, r0 * np.cos(theta) ** 2)


def output_times(t_end: float = 3.0, every: float = 0.1) -> tuple:
    """Every `every` in t up to t_end, plus t_ff * (0.88, 2.20); sorted, t > 0."""
    regular = [round(every * k, 12) for k in range(1, math.floor(t_end / every + 1e-9) + 1)]
    special = [f * T_FF for f in SNAPSHOT_FRACTIONS if f * T_FF <= t_end]
    times = sorted(set(regular) | set(special))
    return tuple(t for t in times if t > 0)


def snapshot_times() -> dict:
    """{t/t_ff label: t} of the profile snapshots (0 is the initial state)."""
    return {"0": 0.0, **{f"{f:.2f}": f * T_FF for f in SNAPSHOT_FRACTIONS}}


def _variable_h_available() -> bool:
    try:
        from jaxsph import smoothing
        from jaxsph.physics.hydro import hydro
    except ImportError:
        return False
    return "grad_h" in inspect.signature(hydro).parameters and hasattr(smoothing, "variable_density")


PARAMETERS = (
    (Parameter("n", 4096, int, "number of particles", low=8, high=10**7),)
    + gravity_parameters(choices=GRAVITY)
    + (Parameter("u0", 0.05, float, "initial specific internal energy (units G M / R)",
                 low=0.0),
       Parameter("t_end", 3.0, float, "last output time", low=0.0, low_open=True),
       Parameter("dt_out", 0.1, float, "regular output interval", low=0.0, low_open=True))
    + hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", searches=SEARCHES))


def evrard_setup(config: dict) -> Setup:
    """Build the Evrard Setup from a resolved config (see `PARAMETERS`)."""
    config = dict(config)
    dtype = float_dtype(config)
    n = config["n"]
    if config["smoothing"] == "variable" and not _variable_h_available():
        warnings.warn("jaxsph.smoothing / hydro(grad_h=True) not available: evrard falls back "
                      "to fixed h", RuntimeWarning, stacklevel=3)
        config["smoothing"] = "fixed"
    position = lattice_sphere(n)
    mass = 1.0 / n
    r = np.linalg.norm(position, axis=1)
    if config["smoothing"] == "variable":
        # Starting guess for the h solver: h = eta (m / rho(r))^(1/3) with the analytic rho.
        h = config["eta"] * (mass / initial_density(r)) ** (1.0 / 3.0)
    else:
        # One h for all particles and times, sized for the sparsest (outer) gas.
        h = np.full(n, config["eta"] * (mass / initial_density(1.0)) ** (1.0 / 3.0))
    state = make_state(position, np.zeros_like(position), mass, config["u0"], h, dtype=dtype)
    # auto = the tree: the cell list has one cutoff (2.5 max h) for all particles, and
    # after the bounce max h (expanding envelope) and the collapsed core make its lists
    # and cells explode (N = 1024 was OOM-killed at 19.6 GB RSS by t = 1.6).
    gravity_term, gravity_params, potential_energy = self_gravity(config, position,
                                                                  np.full(n, mass), dtype)
    model = hydro_model(config, BOX, extra_terms=(gravity_term,))
    params = hydro_params(config)
    params["timestep"] = {**params["timestep"], **gravity_params["timestep"]}
    params["gravity"] = gravity_params["gravity"]
    return Setup(name="evrard", model=model, state=state, params=params,
                 output_times=output_times(config["t_end"], config["dt_out"]), exact=None,
                 region=None, config=config, potential_energy=potential_energy)


EVRARD = Scene(
    name="evrard",
    summary=("3D Evrard collapse: G = M = R = 1, rho = 1/(2 pi r), u = 0.05, gamma = 5/3, "
             "softened self-gravity; outputs every 0.1 and at t/t_ff = 0.88, 2.20, to t = 3"),
    parameters=PARAMETERS,
    builder=evrard_setup,
)

SCENES = {"evrard": EVRARD}


def build_evrard(**overrides) -> Setup:
    """`EVRARD.build(**overrides)`: n=4096, smoothing="variable"|"fixed", eps=0.1,
    gamma=5/3, u0=0.05, G=1, c_acc=0.25, gravity="direct"|"tree", theta=0.5, tile, t_end=3,
    dt_out=0.1, neighbours, ... ;
    unknown names raise ValueError listing the valid ones."""
    return EVRARD.build(**overrides)


def with_search(setup: Setup, search) -> Setup:
    """The same Setup with another neighbour `Search` (e.g. the tree)."""
    return dataclasses.replace(setup, model=dataclasses.replace(setup.model, search=search))
