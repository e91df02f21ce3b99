"""The Sedov-Taylor point blast (2D cylindrical / 3D spherical) in a periodic unit box.

Set-up: [-0.5, 0.5)^d periodic, a square / cubic lattice of `n` particles per side (none
at the centre), rho0 = 1, gamma = 5/3, ambient pressure `p0` (default 1e-5, so the shock
Mach number at R = 0.3 is ~ 1e2 in 3D), and the blast energy E = 1 put as internal energy
into the central particles with kernel weights, u_i += E W(|x_i|, h_E) / sum_j m_j W(|x_j|,
h_E), h_E = `spread` lattice spacings (1.2: 56 particles in 3D, 16 in 2D, inside 2 h_E).
Variable h by default with the block tree (`neighbours=auto`): the cell list has one
cutoff for all particles and runs out of memory when h spreads.
Outputs at the times where the exact shock radius (jaxsph.exact.sedov, Kamm & Timmes 2007)
is `radius` k / `outputs`, k = 1..outputs (default 0.1, 0.2, 0.3).
`measure(state, fields)` gives the radial profiles, the peak density and two measured shock
radii (peak and half-height front, see `shock_radii`); `Setup.report` writes them and the
profile figure against the exact solution.
"""

from __future__ import annotations

import json
import os

import numpy as np

from jaxsph import analysis
from jaxsph.exact import sedov as exact_sedov
from jaxsph.kernels import get_kernel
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
# 3D default 16^3: with the flat pair engine 32^3 fits in memory (~75 KB per particle of XLA
# buffers) but costs ~16x the 16^3 run's time on one CPU (experiments/results/bench_engine.md).
DEFAULT_N = {2: 32, 3: 16}

PARAMETERS = (
    Parameter("dim", 3, int, "2 (cylindrical blast) or 3 (spherical)", low=2, high=3),
    Parameter("n", None, int, "particles per side of the lattice (default 32 in 2D, 16 in 3D)",
              low=4, high=4096),
    Parameter("energy", 1.0, float, "blast energy E", low=0.0, low_open=True),
    Parameter("rho0", 1.0, float, "ambient density", low=0.0, low_open=True),
    Parameter("p0", 1e-5, float, "ambient pressure (the exact solution has 0)",
              low=0.0, low_open=True),
    Parameter("spread", 1.2, float, "h_E of the energy deposit, in lattice spacings",
              low=0.1, high=8.0),
    Parameter("radius", 0.3, float, "exact shock radius at the last output (box half-width 0.5)",
              low=0.0, high=0.45, low_open=True),
    Parameter("outputs", 3, int, "outputs at exact shock radii radius k / outputs", low=1,
              high=1000),
) + hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", searches=SEARCHES)


def lattice(n: int, dim: int) -> np.ndarray:
    """[n^dim, dim] cell centres of the n^dim lattice on [-0.5, 0.5)^dim."""
    axis = (np.arange(n) + 0.5) / n - 0.5
    return np.stack(np.meshgrid(*([axis] * dim), indexing="ij"), -1).reshape(-1, dim)


def blast_energy(position, mass, *, energy, spread_h, kernel_name="cubic"):
    """[n] specific energies u_i = E W(|x_i|, h_E) / sum_j m_j W(|x_j|, h_E) (sum m u = E)."""
    kernel = get_kernel(kernel_name, position.shape[1])
    r = np.linalg.norm(position, axis=1)
    w = np.asarray(kernel.w(r, spread_h))
    if not np.any(w > 0):
        raise ValueError(f"the blast kernel (h_E = {spread_h:g}) holds no particle; "
                         "raise `spread`")
    return energy * w / np.sum(mass * w)


def shock_radii(r_bins, density_profile, rho0: float) -> dict:
    """Shock position from a binned radial density profile.

    peak: radius of the largest bin mean, refined by the parabola through it and its
    neighbours; front: the radius outside the peak where the mean falls to
    rho0 + (rho_peak - rho0) / 2 (linear interpolation); radius: (peak + front) / 2, the
    middle of the smeared jump, the measured shock radius. SPH smears the jump over ~2 h:
    the peak lags the exact shock (2D n = 32 at R = 0.3: -7.7 %) and the front leads it
    (+6.7 %); their mean was within 0.5 % (n = 32) and 1.3 % (n = 24).
    """
    rho = np.asarray(density_profile, float)
    ok = np.isfinite(rho)
    r, rho = np.asarray(r_bins)[ok], rho[ok]
    k = int(np.argmax(rho))
    peak_r = r[k]
    if 0 < k < len(r) - 1:
        y0, y1, y2 = rho[k - 1], rho[k], rho[k + 1]
        denom = y0 - 2 * y1 + y2
        if denom < 0:
            peak_r = r[k] + 0.5 * (y0 - y2) / denom * (r[k + 1] - r[k])
    half = rho0 + 0.5 * (rho[k] - rho0)
    front = r[-1]
    for i in range(k, len(r) - 1):
        if rho[i] >= half > rho[i + 1]:
            front = r[i] + (rho[i] - half) / (rho[i] - rho[i + 1]) * (r[i + 1] - r[i])
            break
    return {"peak": float(peak_r), "front": float(front), "radius": 0.5 * float(peak_r + front),
            "peak_density": float(rho[k])}


def sedov_setup(config: dict) -> Setup:
    config = dict(config)
    dtype = float_dtype(config)
    dim = config["dim"]
    n = DEFAULT_N[dim] if config["n"] is None else config["n"]
    config["n"] = n
    gamma, rho0, energy = config["gamma"], config["rho0"], config["energy"]
    spacing = 1.0 / n
    position = lattice(n, dim)
    mass = np.full(len(position), rho0 * spacing**dim)
    u = config["p0"] / ((gamma - 1.0) * rho0) + blast_energy(
        position, mass, energy=energy, spread_h=config["spread"] * spacing,
        kernel_name=config["kernel"])
    h = np.full(len(position), config["eta"] * spacing)
    state = hydro_state(config, make_state(position, np.zeros_like(position), mass, u, h,
                                           dtype=dtype))
    box = Box(lower=(-0.5,) * dim, upper=(0.5,) * dim, periodic=True)
    model = hydro_model(config, box, initial_h=h)
    radii = [config["radius"] * k / config["outputs"] for k in range(1, config["outputs"] + 1)]
    times = tuple(float(exact_sedov.shock_time(r, gamma=gamma, dim=dim, energy=energy,
                                               density=rho0)) for r in radii)

    def exact(r, t):
        """Exact profiles at radii r [m] and time t (velocity = radial velocity)."""
        return exact_sedov.sample(np.asarray(r), t, gamma=gamma, dim=dim, energy=energy,
                                  density=rho0, pressure=config["p0"])

    setup = Setup(name="sedov", model=model, state=state, params=hydro_params(config),
                  output_times=times, exact=exact, region=None, config=config)

    def report_fn(outputs, out_dir, plot=True):
        return report(setup, outputs, out_dir, plot=plot)

    setup.report = report_fn
    return setup


def measure(setup: Setup, state, fields, bins: int | None = None) -> dict:
    """Radial profiles (bins of half a lattice spacing out to 0.5) and shock measures.

    Returns:
      {"time", "profile": radial_profile dict (density, velocity = radial, pressure),
       "shock": shock_radii(...), "exact_radius", "l1_density" (particle mean |rho - exact|
       inside 1.2 R_exact)}.
    """
    cfg = setup.config
    t = float(state.time)
    box = setup.model.box
    polar = analysis.polar_velocity(state.position, state.velocity, box=box)
    bins = bins or cfg["n"]            # width 0.5 / n: half a lattice spacing
    values = {"density": np.asarray(fields.density), "velocity": polar["radial"],
              "pressure": np.asarray(fields.pressure)}
    prof = analysis.radial_profile(state.position, values, box=box, bins=bins, r_max=0.5)
    R = float(exact_sedov.shock_radius(t, gamma=cfg["gamma"], dim=cfg["dim"],
                                       energy=cfg["energy"], density=cfg["rho0"]))
    inside = polar["r"] < 1.2 * R
    l1 = analysis.l1_error(np.asarray(state.position), values["density"],
                           lambda x: setup.exact(analysis.radii(x, box=box), t)["density"],
                           where=inside)
    return {"time": t, "profile": prof, "shock": shock_radii(prof["r"], prof["density"],
                                                             cfg["rho0"]),
            "exact_radius": R, "l1_density": l1}


def report(setup: Setup, outputs, out_dir: str, plot: bool = True) -> dict:
    """Measure every output, write `sedov.json` (and `sedov_profiles.png`) in out_dir."""
    rows = []
    for state, fields in outputs:
        m = measure(setup, state, fields)
        rows.append({"time": m["time"], "exact_radius": m["exact_radius"],
                     "shock_radius": m["shock"]["radius"], "front_radius": m["shock"]["front"], "peak_radius": m["shock"]["peak"],
                     "peak_density": m["shock"]["peak_density"],
                     "exact_peak_density": setup.config["rho0"] * (setup.config["gamma"] + 1)
                     / (setup.config["gamma"] - 1), "l1_density": m["l1_density"]})
    result = {"scene": "sedov", "config": setup.config, "outputs": rows}
    with open(os.path.join(out_dir, "sedov.json"), "w") as f:
        json.dump(result, f, indent=2)
    for row in rows:
        print(f"sedov t = {row['time']:.4g}: shock R exact {row['exact_radius']:.4f}, measured "
              f"{row['shock_radius']:.4f} (front {row['front_radius']:.4f}, peak "
              f"{row['peak_radius']:.4f}); peak rho "
              f"{row['peak_density']:.3f} (exact {row['exact_peak_density']:.3f})")
    if plot:
        path = os.path.join(out_dir, "sedov_profiles.png")
        plot_profiles(setup, outputs, path)
        result["plot"] = path
        print(f"plot: {path}")
    return result


def plot_profiles(setup: Setup, outputs, path: str | None = None):
    """Density, radial velocity and pressure against r: particles (dots), binned means
    (line) and the exact solution (black), one colour per output."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    rng = np.random.default_rng(0)
    grid = np.linspace(1e-4, 0.5, 1500)
    for k, (state, fields) in enumerate(outputs):
        m = measure(setup, state, fields)
        polar = analysis.polar_velocity(state.position, state.velocity, box=setup.model.box)
        values = {"density": np.asarray(fields.density), "velocity": polar["radial"],
                  "pressure": np.asarray(fields.pressure)}
        pick = rng.permutation(len(polar["r"]))[:20000]
        ref = setup.exact(grid, m["time"])
        colour = f"C{k}"
        for ax, name in zip(axes, ("density", "velocity", "pressure")):
            ax.plot(polar["r"][pick], values[name][pick], ".", ms=1.0, color=colour, alpha=0.3)
            ax.plot(m["profile"]["r"], m["profile"][name], "-", lw=1.2, color=colour,
                    label=f"t = {m['time']:.3g}")
            ax.plot(grid, ref[name], "k-", lw=0.8)
    for ax, label in zip(axes, (r"$\rho$", r"$v_r$", "$P$")):
        ax.set_xlabel("r")
        ax.set_title(label)
        ax.set_xlim(0, 0.5)
    axes[2].set_yscale("log")         # P spans the ambient p0 to the centre's
    axes[0].legend(fontsize=8)
    cfg = setup.config
    fig.suptitle(f"Sedov {cfg['dim']}D, {setup.state.n} particles (black: exact, "
                 f"Kamm & Timmes 2007)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


SEDOV = Scene(
    name="sedov",
    summary=("Sedov-Taylor blast, periodic unit box, 3D (dim=2: 2D), lattice n per side, "
             "rho0 = 1, E = 1, gamma = 5/3; outputs at exact shock radius 0.1, 0.2, 0.3"),
    parameters=PARAMETERS,
    builder=sedov_setup,
)

SCENES = {"sedov": SEDOV}


def with_supernova(setup):
    """A built sedov Setup re-made as a supernova test: ambient gas only (u from p0) and, at
    the origin, one star in a star slot (physics.star_formation.with_star_slots) due to
    explode at t = 0 with the scene's energy E (GALACTIC units: E = 1 is a star of
    1.81e4 Msun releasing 199 supernovae), the feedback term added to the model.

    Returns:
      (model, state, u0): the model with feedback, the state [n_gas + 1 rows], ambient u.
    """
    import dataclasses

    import jax.numpy as jnp

    from jaxsph.physics import cooling as cooling_
    from jaxsph.physics import feedback as fb
    from jaxsph.physics import star_formation as sf
    from jaxsph.physics.term import compose
    from jaxsph.state import BIRTH_TIME, INITIAL_MASS

    config = setup.config
    u0 = config["p0"] / ((config["gamma"] - 1) * config["rho0"])
    gas = setup.state.replace(internal_energy=jnp.full_like(setup.state.internal_energy, u0))
    state = sf.with_star_slots(gas, 1)
    g, m_star = gas.n, config["energy"] / fb.energy_per_mass()
    delay = fb.AGORA_DELAY_MYR * fb.MYR_S / cooling_.GALACTIC.time_cgs
    extra = {**state.extra, fb.DONE: jnp.zeros(state.n),
             BIRTH_TIME: state.extra[BIRTH_TIME].at[g].set(-delay),
             INITIAL_MASS: state.extra[INITIAL_MASS].at[g].set(m_star)}
    state = state.replace(mass=state.mass.at[g].set(m_star),
                          position=state.position.at[g].set(0.0), extra=extra)
    term = fb.feedback(setup.model.kernel, setup.model.box)
    model = dataclasses.replace(setup.model, term=compose(setup.model.term, term))
    return model, model.init_extra(state, setup.params), u0   # with the energy ledger
