"""The Noh (1987) implosion (2D cylindrical / 3D spherical): cold gas converging on the origin.

rho0 = 1, gamma = 5/3, v = -x / |x| everywhere, ambient pressure `p0` (SPEC: P0 -> 0). The
gas fills the disc / ball of radius R = `radius` (a lattice of `n` particles per side of
[-R, R]^d cut at r < R, none at the centre) in a free box. Exact (Noh 1987; SPEC): the
shock is at r_s = t/3; inside, rho = rho0 ((gamma+1)/(gamma-1))^d = 16 (2D) / 64 (3D),
v = 0, u = 1/2; outside, rho = rho0 (1 + t / r)^(d-1), v = -r_hat, cold. The outer edge
moves in at speed 1, so the exact outside solution holds for r < R - t (compared region);
t_end <= R - 1/4 keeps the shock inside it. The known SPH artefact is
"wall heating" (Noh 1987): a density dip (entropy excess) at the centre; `measure` gives its
depth and width, the plateau density and the measured shock radius.
"""

from __future__ import annotations

import json
import os

import numpy as np

from jaxsph import analysis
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
DEFAULT_N = {2: 64, 3: 20}     # 3D grows with the new pair engine (issue 12)

PARAMETERS = (
    Parameter("dim", 2, int, "2 (cylindrical implosion) or 3 (spherical)", low=2, high=3),
    Parameter("n", None, int, "lattice particles per side of [-R, R]^d (default R x 64 in "
              "2D, R x 20 in 3D)", low=8, high=4096),
    Parameter("radius", 1.0, float, "R, the radius of the gas (t_end <= R - 1/4)",
              low=0.5, high=16.0),
    Parameter("p0", 1e-6, float, "ambient pressure (the exact solution has 0)",
              low=0.0, low_open=True),
    Parameter("t_end", 0.6, float, "last output time (shock at t / 3; the edge at R - t)",
              low=0.0, low_open=True),
    Parameter("outputs", 3, int, "outputs evenly spaced to t_end", low=1, high=1000),
) + hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", searches=SEARCHES)


def exact_profiles(r, t, *, gamma: float, dim: int, p0: float = 0.0) -> dict:
    """Noh's solution at radii r [m], time t > 0 (rho0 = 1; velocity = radial velocity)."""
    r = np.asarray(r, float)
    r_s = t * (gamma - 1.0) / 2.0
    inside = r < r_s
    safe = np.where(r > 0, r, 1.0)
    rho_in = ((gamma + 1.0) / (gamma - 1.0)) ** dim
    u_in = 0.5                                   # the upstream kinetic energy per mass
    rho = np.where(inside, rho_in, (1.0 + t / safe) ** (dim - 1))
    u0 = p0 / (gamma - 1.0)
    u = np.where(inside, u_in, u0)
    return {"density": rho, "velocity": np.where(inside, 0.0, -1.0),
            "pressure": (gamma - 1.0) * rho * u, "internal_energy": u}


def noh_setup(config: dict) -> Setup:
    config = dict(config)
    dtype = float_dtype(config)
    dim, radius = config["dim"], config["radius"]
    if config["t_end"] > radius - 0.25:
        raise ValueError(f"parameter 't_end' must be <= radius - 0.25 = {radius - 0.25!r}, got "
                         f"{config['t_end']!r} (later, gas from beyond R would be missing "
                         f"upstream of the shock); raise 'radius' for a longer run")
    n = round(DEFAULT_N[dim] * radius) if config["n"] is None else config["n"]
    config["n"] = n
    spacing = 2.0 * radius / n
    axis = -radius + (np.arange(n) + 0.5) * spacing
    grid = np.stack(np.meshgrid(*([axis] * dim), indexing="ij"), -1).reshape(-1, dim)
    r = np.linalg.norm(grid, axis=1)
    position = grid[r < radius]
    r = r[r < radius]
    velocity = -position / r[:, None]
    mass = np.full(len(position), spacing**dim)     # rho0 = 1
    u = np.full(len(position), config["p0"] / (config["gamma"] - 1.0))
    h = np.full(len(position), config["eta"] * spacing)
    state = hydro_state(config, make_state(position, velocity, mass, u, h, dtype=dtype))
    box = Box(lower=(-radius,) * dim, upper=(radius,) * dim, periodic=False)
    model = hydro_model(config, box, initial_h=h)
    times = tuple(config["t_end"] * k / config["outputs"] for k in range(1, config["outputs"] + 1))

    def exact(r_, t):
        return exact_profiles(r_, t, gamma=config["gamma"], dim=dim, p0=config["p0"])

    setup = Setup(name="noh", model=model, state=state, params=hydro_params(config),
                  output_times=times, exact=exact, region=None, config=config)

    def report_fn(outputs, out_dir, plot=True):
        return report(setup, outputs, out_dir, plot=plot)

    setup.report = report_fn
    return setup


def measure(setup: Setup, state, fields) -> dict:
    """Plateau density, shock radius and wall heating of one output.

    plateau: mean density of the particles with 0.5 r_s < r < 0.9 r_s (away from the
    centre and from the smeared shock), exact ((gamma+1)/(gamma-1))^d. shock_radius:
    where the binned density (bins of 0.02) first falls below the middle of the jump,
    (plateau + rho_exact(r_s+)) / 2, beyond 0.5 r_s. wall_depth: 1 - (mean density of the
    particles with r < 0.2 r_s) / exact; wall_width: the smallest radius beyond which the
    binned density stays >= 0.9 of the exact plateau up to 0.9 r_s (0 if none dips).
    l1_density: particle mean |rho - exact| for r < R - t (where the exact solution holds).
    min_internal_energy, finite: the smallest u, and whether positions, rho and u are finite.
    """
    cfg = setup.config
    gamma, dim, t = cfg["gamma"], cfg["dim"], float(state.time)
    r_s = t * (gamma - 1.0) / 2.0
    x = np.asarray(state.position)
    r = analysis.radii(x)
    rho = np.asarray(fields.density)
    rho_in = ((gamma + 1.0) / (gamma - 1.0)) ** dim
    band = (r > 0.5 * r_s) & (r < 0.9 * r_s)
    plateau = float(np.mean(rho[band])) if band.any() else float("nan")
    radius = cfg["radius"]
    prof = analysis.radial_profile(x, {"density": rho},
                                   bins=np.arange(0.0, radius + 1e-9, 0.02))
    pre = (1.0 + t / r_s) ** (dim - 1) if r_s > 0 else 1.0
    middle = 0.5 * (plateau + pre)
    shock = float("nan")
    pr, pd = prof["r"], prof["density"]
    for i in range(len(pr) - 1):
        if pr[i] > 0.5 * r_s and np.isfinite(pd[i]) and np.isfinite(pd[i + 1]) \
                and pd[i] >= middle > pd[i + 1]:
            shock = float(pr[i] + (pd[i] - middle) / (pd[i] - pd[i + 1]) * (pr[i + 1] - pr[i]))
            break
    core = r < 0.2 * r_s
    depth = float(1.0 - np.mean(rho[core]) / rho_in) if core.any() else float("nan")
    low = np.isfinite(pd) & (pd < 0.9 * rho_in) & (pr < 0.9 * r_s)
    width = float(prof["edges"][1:][low].max()) if low.any() else 0.0
    valid = r < radius - t
    l1 = analysis.l1_error(x, rho, lambda p: setup.exact(analysis.radii(p), t)["density"],
                           where=valid)
    return {"time": t, "exact_shock_radius": r_s, "shock_radius": shock, "plateau": plateau,
            "exact_plateau": rho_in, "wall_depth": depth, "wall_width": width,
            "l1_density": l1, "min_internal_energy": float(np.min(state.internal_energy)),
            "finite": bool(np.all(np.isfinite(x)) and np.all(np.isfinite(rho))
                           and np.all(np.isfinite(np.asarray(state.internal_energy)))),
            "profile": prof, "r": r, "density": rho,
            "radial_velocity": analysis.polar_velocity(x, state.velocity)["radial"],
            "pressure": np.asarray(fields.pressure)}


def report(setup: Setup, outputs, out_dir: str, plot: bool = True) -> dict:
    rows = []
    keys = ("time", "exact_shock_radius", "shock_radius", "plateau", "exact_plateau",
            "wall_depth", "wall_width", "l1_density", "min_internal_energy", "finite")
    ms = [measure(setup, s, f) for s, f in outputs]
    for m in ms:
        # NaN (no particle in the core yet) is not JSON: write null
        rows.append({k: (None if isinstance(m[k], float) and m[k] != m[k] else m[k])
                     for k in keys})
        print(f"noh t = {m['time']:.4g}: shock r {m['shock_radius']:.4f} (exact "
              f"{m['exact_shock_radius']:.4f}); plateau rho {m['plateau']:.3f} (exact "
              f"{m['exact_plateau']:.0f}); wall heating depth {m['wall_depth']:.3f}, width "
              f"{m['wall_width']:.3f}")
    result = {"scene": "noh", "config": setup.config, "outputs": rows}
    with open(os.path.join(out_dir, "noh.json"), "w") as f:
        json.dump(result, f, indent=2)
    if plot:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(14, 4))
        cfg_radius = setup.config["radius"]
        for k, m in enumerate(ms):
            grid = np.linspace(1e-3, cfg_radius - m["time"], 2000)   # the edge moved in to R - t
            ref = setup.exact(grid, m["time"])
            for ax, name, key in zip(axes, ("density", "velocity", "pressure"),
                                     ("density", "radial_velocity", "pressure")):
                ax.plot(m["r"], m[key], ".", ms=1, alpha=0.3, color=f"C{k}")
                ax.plot(grid, ref[name], "k-", lw=0.8)
            axes[0].plot(m["profile"]["r"], m["profile"]["density"], "-", color=f"C{k}",
                         label=f"t = {m['time']:.3g}")
        for ax, label in zip(axes, (r"$\rho$", r"$v_r$", "$P$")):
            ax.set_xlabel("r")
            ax.set_title(label)
            ax.set_xlim(0, cfg_radius)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"Noh {setup.config['dim']}D, {setup.state.n} particles (black: exact)")
        fig.tight_layout()
        path = os.path.join(out_dir, "noh_profiles.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        result["plot"] = path
        print(f"plot: {path}")
    return result


NOH = Scene(
    name="noh",
    summary=("Noh implosion, 2D (dim=3: 3D), rho0 = 1, v = -r_hat, gamma = 5/3; exact "
             "post-shock density 16 / 64, shock at t/3; outputs to t = 0.6"),
    parameters=PARAMETERS,
    builder=noh_setup,
)

SCENES = {"noh": NOH}
