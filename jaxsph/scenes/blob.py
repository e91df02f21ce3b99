"""The blob test (Agertz et al. 2007, MNRAS 380, 963, sec. 4): a dense cloud in a supersonic wind.

A cloud of radius R = 0.1 and density chi (default 10) at rest in pressure balance with a
wind of density 1 moving at v_w = 1 along +x with Mach number `mach` (default 2.7: sound
speed 1 / mach, P = 1 / (gamma mach^2), the cloud 1 / chi as hot). Periodic box of Agertz
et al.'s shape, [0, 3) x [0, 1) x [0, 1) (30 R x 10 R x 10 R), the cloud centred at
(0.5, 0.5, 0.5) (5 R from the upstream face). `dim=2` is the cylindrical-cloud analogue in
[0, 3) x [0, 1) (cheap; its reference is the grid solver, experiments/blob.py).

Particles have equal masses: a cubic lattice of `n` per unit length outside the cloud and of
n chi^(1/d) inside it (so the cloud's lattice density is chi exactly).

There is no closed-form solution. The measure is Agertz et al.'s: the cloud is the gas with
rho > 0.64 chi and T < 0.9 T_wind (T = (gamma - 1) u mu m_H / k_B at fixed mu, so the cut is
u < 0.9 u_wind); its mass M(t) / M(0) against t / tau_KH, with the cloud-crushing time
tau_cr = 2 R chi^(1/2) / v_w and tau_KH = 1.6 tau_cr (Agertz et al. 2007 sec. 4, after
Klein, McKee & Colella 1994; 1.01 in these units for chi = 10). Standard SPH is known to
keep much of the cloud intact where grid codes mix it away (Agertz et al. 2007); the
measured curves, with the remedies (formulation, gradients, conductivity), are in
experiments/results/blob.md.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from jaxsph.scenes.base import Parameter, Scene, Setup
from jaxsph.scenes.common import (
    float_dtype,
    hydro_model,
    hydro_parameters,
    hydro_params,
    hydro_state,
)
from jaxsph.space import Box
from jaxsph.state import make_state

SEARCHES = ("auto", "tree", "all_pairs", "cell_list")
RADIUS, WIND_SPEED, LENGTH = 0.1, 1.0, 3.0
DENSITY_CUT, TEMPERATURE_CUT = 0.64, 0.9          # Agertz et al. (2007) sec. 4
DEFAULT_N = {2: 64, 3: 16}
# M(t) / M_0 of the 2D cylinder (chi = 10, Mach 2.7, gamma = 5/3) at t = 0, 0.25, ..., 3 from
# the grid reference (experiments/results/blob/grid_256.json, 768 x 256 cells;
# tests/test_scene_blob.py checks that they agree).
REFERENCE_GRID = 256
REFERENCE_DT = 0.25
REFERENCE_MASS_2D = (
    0.99860, 0.86650, 0.83048, 0.84586, 0.68849, 0.65687, 0.67937, 0.58527, 0.38877, 0.35516,
    0.24576, 0.33631, 0.38706)

PARAMETERS = (
    Parameter("dim", 3, int, "3 (Agertz et al.'s sphere) or 2 (a cylinder)", low=2, high=3),
    Parameter("n", None, int, "wind lattice particles per unit length (box 3 x 1 [x 1]); "
              "the cloud has n chi^(1/d); default 16 in 3D, 64 in 2D", low=8, high=4096),
    Parameter("chi", 10.0, float, "cloud / wind density contrast", low=1.0, low_open=True,
              high=1000.0),
    Parameter("mach", 2.7, float, "wind Mach number (wind speed 1)", low=0.0, low_open=True),
    Parameter("t_end", 3.0, float, "last output time (tau_KH = 1.01 for chi = 10)",
              low=0.0, low_open=True),
    Parameter("outputs", 6, int, "outputs evenly spaced to t_end", low=1, high=1000),
) + hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", searches=SEARCHES)


def box(dim: int) -> Box:
    return Box(lower=(0.0,) * dim, upper=(LENGTH,) + (1.0,) * (dim - 1), periodic=True)


def centre(dim: int) -> np.ndarray:
    return np.full(dim, 0.5)


def kh_time(chi: float) -> float:
    """tau_KH = 1.6 tau_cr, tau_cr = 2 R chi^(1/2) / v_w (Agertz et al. 2007 sec. 4)."""
    return 1.6 * 2.0 * RADIUS * math.sqrt(chi) / WIND_SPEED


def wind_state(gamma: float, mach: float) -> dict:
    """Density, speed, pressure and specific internal energy of the wind."""
    pressure = (WIND_SPEED / mach) ** 2 / gamma
    return {"density": 1.0, "speed": WIND_SPEED, "pressure": pressure,
            "internal_energy": pressure / (gamma - 1.0)}


def reference_cloud_mass(t) -> np.ndarray:
    """The 2D grid reference's M / M_0 at times t in [0, 3] (linear between its outputs
    every 0.25); NaN outside. Only for the 2D cylinder at chi = 10, Mach 2.7, gamma = 5/3."""
    t = np.asarray(t, float)
    grid = REFERENCE_DT * np.arange(len(REFERENCE_MASS_2D))
    inside = (t >= 0.0) & (t <= grid[-1] * (1 + 1e-12))
    return np.where(inside, np.interp(t, grid, REFERENCE_MASS_2D), np.nan)


def has_reference(config: dict) -> bool:
    """The grid reference applies: the 2D cylinder at chi = 10, Mach 2.7, gamma = 5/3."""
    return (config["dim"] == 2 and config["chi"] == 10.0 and config["mach"] == 2.7
            and abs(config["gamma"] - 5.0 / 3.0) < 1e-12)


def lattice(config: dict):
    """(position [N, d], is_cloud [N]) of the equal-mass lattices."""
    dim, n, chi = config["dim"], config["n"], config["chi"]
    c = centre(dim)
    shape = (round(LENGTH * n),) + (n,) * (dim - 1)
    axes = [(np.arange(k) + 0.5) / n for k in shape]
    wind = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    wind = wind[np.linalg.norm(wind - c, axis=1) >= RADIUS]
    dx = 1.0 / (n * chi ** (1.0 / dim))
    k = math.ceil(RADIUS / dx) + 1
    offsets = (np.arange(-k, k) + 0.5) * dx
    cloud = np.stack(np.meshgrid(*([offsets] * dim), indexing="ij"), -1).reshape(-1, dim)
    cloud = c + cloud[np.linalg.norm(cloud, axis=1) < RADIUS]
    position = np.concatenate([cloud, wind])
    is_cloud = np.arange(len(position)) < len(cloud)
    return position, is_cloud


def blob_setup(config: dict) -> Setup:
    config = dict(config)
    dim = config["dim"]
    if config["n"] is None:
        config["n"] = DEFAULT_N[dim]
    n, chi, gamma = config["n"], config["chi"], config["gamma"]
    if n * RADIUS * chi ** (1.0 / dim) < 2.0:
        raise ValueError(f"parameter 'n' = {n} puts fewer than 2 lattice spacings across the "
                         f"cloud's radius (n R chi^(1/d) = {n * RADIUS * chi ** (1 / dim):.2f}); "
                         f"use n >= {math.ceil(2.0 / (RADIUS * chi ** (1.0 / dim)))}")
    dtype = float_dtype(config)
    position, is_cloud = lattice(config)
    wind = wind_state(gamma, config["mach"])
    mass = np.full(len(position), wind["density"] / n**dim)
    u = np.where(is_cloud, wind["internal_energy"] / chi, wind["internal_energy"])
    velocity = np.zeros_like(position)
    velocity[~is_cloud, 0] = wind["speed"]
    spacing = np.where(is_cloud, 1.0 / (n * chi ** (1.0 / dim)), 1.0 / n)
    h = config["eta"] * spacing
    state = hydro_state(config, make_state(position, velocity, mass, u, h, dtype=dtype))
    model = hydro_model(config, box(dim), initial_h=h)
    times = tuple(config["t_end"] * k / config["outputs"]
                  for k in range(1, config["outputs"] + 1))
    setup = Setup(name="blob", model=model, state=state, params=hydro_params(config),
                  output_times=times, exact=None, region=None, config=config)

    def report_fn(outputs, out_dir, plot=True):
        return report(setup, outputs, out_dir, plot=plot)

    setup.report = report_fn
    return setup


def in_cloud(density, internal_energy, *, chi: float, u_wind: float) -> np.ndarray:
    """[N] bool, Agertz et al. (2007) sec. 4's cloud: rho > 0.64 chi and u < 0.9 u_wind."""
    density, u = np.asarray(density, float), np.asarray(internal_energy, float)
    return (density > DENSITY_CUT * chi) & (u < TEMPERATURE_CUT * u_wind)


def cloud_mass(mass, density, internal_energy, *, chi: float, u_wind: float) -> float:
    """The mass inside Agertz et al.'s cut (`in_cloud`)."""
    cut = in_cloud(density, internal_energy, chi=chi, u_wind=u_wind)
    return float(np.sum(np.asarray(mass, float)[cut]))


def started_in_cloud(setup: Setup) -> np.ndarray:
    """[N] bool, the particles of the initial cloud (the cold ones, u = u_wind / chi)."""
    u = np.asarray(setup.state.internal_energy)
    return u < 0.5 * u.max()


def initial_cloud_mass(setup: Setup) -> float:
    """The mass of the particles that start in the cloud (chi x its volume, to the lattice)."""
    return float(np.sum(np.asarray(setup.state.mass)[started_in_cloud(setup)]))


def measure(setup: Setup, state, fields) -> dict:
    """M(t) / M_0 by Agertz et al.'s cut; the fraction of the initial cloud particles still
    inside the cut; the cloud particles' mean x velocity (in units of the wind's)."""
    cfg = setup.config
    u_wind = wind_state(cfg["gamma"], cfg["mach"])["internal_energy"]
    was_cloud = started_in_cloud(setup)
    mass, rho = np.asarray(state.mass), np.asarray(fields.density)
    u = np.asarray(state.internal_energy)
    cut = in_cloud(rho, u, chi=cfg["chi"], u_wind=u_wind)
    t = float(state.time)
    reference = float(reference_cloud_mass(t)) if has_reference(cfg) else None
    return {"time": t, "time_kh": t / kh_time(cfg["chi"]),
            "cloud_mass": float(np.sum(mass[cut])) / initial_cloud_mass(setup),
            "reference_cloud_mass": None if reference != reference else reference,
            "original_fraction": float(np.mean(cut[was_cloud])),
            "cloud_velocity": float(np.mean(np.asarray(state.velocity)[was_cloud, 0])),
            "finite": bool(np.all(np.isfinite(np.asarray(state.position)))
                           and np.all(np.isfinite(rho)) and np.all(np.isfinite(u))),
            "min_internal_energy": float(u.min()),
            "x": np.asarray(state.position), "density": rho}


def report(setup: Setup, outputs, out_dir: str, plot: bool = True) -> dict:
    """M(t) / M_0 per output into blob.json; density slices through the cloud's centre."""
    ms = [measure(setup, s, f) for s, f in outputs]
    keys = ("time", "time_kh", "cloud_mass", "reference_cloud_mass", "original_fraction",
            "cloud_velocity", "finite", "min_internal_energy")
    rows = [{k: m[k] for k in keys} for m in ms]
    for row in rows:
        grid = ("" if row["reference_cloud_mass"] is None
                else f" (grid reference {row['reference_cloud_mass']:.4f})")
        print(f"blob t = {row['time']:.4g} ({row['time_kh']:.3g} tau_KH): cloud mass "
              f"{row['cloud_mass']:.4f} of M_0{grid}, original particles still in it "
              f"{row['original_fraction']:.4f}, cloud v_x {row['cloud_velocity']:.4f}")
    result = {"scene": "blob", "config": setup.config, "tau_kh": kh_time(setup.config["chi"]),
              "initial_cloud_mass": initial_cloud_mass(setup), "outputs": rows}
    with open(os.path.join(out_dir, "blob.json"), "w") as f:
        json.dump(result, f, indent=2)
    if plot:
        result["plot"] = plot_slices(setup, ms, os.path.join(out_dir, "blob_density.png"))
        print(f"plot: {result['plot']}")
    return result


def plot_slices(setup: Setup, ms, path: str) -> str:
    """log10 density of the particles within one wind spacing of the mid-plane z = 0.5
    (all particles in 2D), one panel per output, and M(t) / M_0."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    cfg = setup.config
    fig, axes = plt.subplots(len(ms) + 1, 1, figsize=(9, 1.9 * (len(ms) + 1)))
    for ax, m in zip(axes, ms):
        x = m["x"]
        keep = np.ones(len(x), bool) if cfg["dim"] == 2 else np.abs(x[:, 2] - 0.5) < 1.0 / cfg["n"]
        ax.scatter(x[keep, 0], x[keep, 1], c=np.log10(m["density"][keep]), s=1, vmin=-0.2,
                   vmax=math.log10(cfg["chi"]) + 0.3, cmap="viridis")
        ax.set_xlim(0, LENGTH)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.set_title(f"t = {m['time']:.3g} = {m['time_kh']:.2f} tau_KH, M/M0 = "
                     f"{m['cloud_mass']:.2f}", fontsize=8)
    ax = axes[-1]
    ax.plot([m["time_kh"] for m in ms], [m["cloud_mass"] for m in ms], "o-", label="SPH")
    if has_reference(cfg):
        t = REFERENCE_DT * np.arange(len(REFERENCE_MASS_2D))
        ax.plot(t / kh_time(cfg["chi"]), REFERENCE_MASS_2D, "k--",
                label=f"grid {3 * REFERENCE_GRID} x {REFERENCE_GRID}")
    ax.legend(fontsize=8)
    ax.set_xlabel(r"t / $\tau_{KH}$")
    ax.set_ylabel(r"M / M$_0$")
    ax.set_ylim(0, 1.1)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


BLOB = Scene(
    name="blob",
    summary=("Agertz et al. (2007) blob: a cloud of density contrast 10 in a Mach 2.7 wind, "
             "3D periodic 3 x 1 x 1 (dim=2: a cylinder); outputs to t = 3 (3 tau_KH)"),
    parameters=PARAMETERS,
    builder=blob_setup,
)

SCENES = {"blob": BLOB}
