"""The square test (Saitoh & Makino 2013 sec. 4.1; SPEC): a dense square in pressure balance.

2D periodic [-0.5, 0.5)^2, gamma = 5/3, P = 2.5 everywhere, rho = 4 for |x|, |y| < 0.25 and
1 outside, equal-mass particles: a lattice of `n` per side outside the square and of 2n per
side inside it (4x the number density), v = (`vx`, `vy`) uniform (0: at rest). Exactly, the
square stays a square (moved by v t). Standard SPH's pressure is not continuous across the
contact (rho jumps, P = (gamma-1) rho u does not follow), the spurious "surface tension"
rounds the corners and opens a gap. `measure`: the particle-mean L1 of density against the
advected square and the fraction of the square's particles (initially inside) that are
still inside the advected square.
"""

from __future__ import annotations

import json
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

BOX = Box(lower=(-0.5, -0.5), upper=(0.5, 0.5), periodic=True)
SEARCHES = ("auto", "tree", "all_pairs", "cell_list")
HALF = 0.25                      # half side of the square
RHO_IN, RHO_OUT, PRESSURE = 4.0, 1.0, 2.5

PARAMETERS = (
    Parameter("n", 32, int, "lattice particles per side outside (2n inside the square); "
              "n must be a multiple of 4", low=8, high=4096),
    Parameter("vx", 0.0, float, "uniform advection velocity, x"),
    Parameter("vy", 0.0, float, "uniform advection velocity, y"),
    Parameter("t_end", 4.0, float, "last output time", low=0.0, low_open=True),
    Parameter("outputs", 4, int, "outputs evenly spaced to t_end", low=1, high=1000),
) + hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", searches=SEARCHES)


def _wrap(x):
    return (x + 0.5) % 1.0 - 0.5


def exact_density(position, t, velocity=(0.0, 0.0)):
    """[m] density of the square moved by velocity t (periodic)."""
    x = _wrap(np.asarray(position, float) - np.asarray(velocity) * t)
    inside = np.all(np.abs(x) < HALF, axis=1)
    return np.where(inside, RHO_IN, RHO_OUT)


def square_setup(config: dict) -> Setup:
    n = config["n"]
    if n % 4:
        raise ValueError(f"parameter 'n' must be a multiple of 4 (the square's edges lie on "
                         f"lattice lines), got {n}")
    dtype = float_dtype(config)
    outer_axis = (np.arange(n) + 0.5) / n - 0.5
    outer = np.stack(np.meshgrid(outer_axis, outer_axis, indexing="ij"), -1).reshape(-1, 2)
    outer = outer[~np.all(np.abs(outer) < HALF, axis=1)]
    m_in = n                                               # 2n per unit length, n across
    inner_axis = (np.arange(m_in) + 0.5) / (2 * n) - HALF
    inner = np.stack(np.meshgrid(inner_axis, inner_axis, indexing="ij"), -1).reshape(-1, 2)
    position = np.concatenate([outer, inner])
    is_inner = np.arange(len(position)) >= len(outer)
    mass = np.full(len(position), RHO_OUT / n**2)          # equal masses
    rho = np.where(is_inner, RHO_IN, RHO_OUT)
    u = PRESSURE / ((config["gamma"] - 1.0) * rho)
    spacing = np.where(is_inner, 0.5 / n, 1.0 / n)
    h = config["eta"] * spacing
    velocity = np.broadcast_to(np.array([config["vx"], config["vy"]]), position.shape)
    state = hydro_state(config, make_state(position, velocity, mass, u, h, dtype=dtype))
    model = hydro_model(config, BOX, initial_h=h)
    times = tuple(config["t_end"] * k / config["outputs"] for k in range(1, config["outputs"] + 1))
    v = (config["vx"], config["vy"])

    def exact(x, t):
        d = exact_density(x, t, v)
        return {"density": d, "pressure": np.full(d.shape, PRESSURE),
                "internal_energy": PRESSURE / ((config["gamma"] - 1.0) * d)}

    setup = Setup(name="square", model=model, state=state, params=hydro_params(config),
                  output_times=times, exact=exact, region=None, config=dict(config))
    def report_fn(outputs, out_dir, plot=True):
        return report(setup, outputs, out_dir, plot=plot)

    setup.report = report_fn
    return setup


def measure(setup: Setup, state, fields) -> dict:
    """L1 of density (particle mean) against the advected square, and the fraction of the
    square's particles (initially inside: the low-u ones) still inside the advected square."""
    t = float(state.time)
    v = (setup.config["vx"], setup.config["vy"])
    x = np.asarray(state.position)
    rho = np.asarray(fields.density)
    l1 = float(np.mean(np.abs(rho - exact_density(x, t, v))))
    was_inside = np.asarray(setup.state.internal_energy) < 0.5 * float(
        np.max(np.asarray(setup.state.internal_energy)))
    moved = _wrap(x - np.asarray(v) * t)
    still = np.all(np.abs(moved[was_inside]) < HALF, axis=1)
    return {"time": t, "l1_density": l1, "inside_fraction": float(np.mean(still)),
            "x": x, "density": rho}


def report(setup: Setup, outputs, out_dir: str, plot: bool = True) -> dict:
    ms = [measure(setup, s, f) for s, f in outputs]
    rows = [{k: m[k] for k in ("time", "l1_density", "inside_fraction")} for m in ms]
    for row in rows:
        print(f"square t = {row['time']:.4g}: L1(rho) = {row['l1_density']:.4e}, "
              f"square particles still inside {row['inside_fraction']:.4f}")
    result = {"scene": "square", "config": setup.config, "outputs": rows}
    with open(os.path.join(out_dir, "square.json"), "w") as f:
        json.dump(result, f, indent=2)
    if plot:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(ms), figsize=(4 * len(ms), 4), squeeze=False)
        for ax, m in zip(axes[0], ms):
            sc = ax.scatter(m["x"][:, 0], m["x"][:, 1], c=m["density"], s=2, vmin=0.8, vmax=4.2)
            ax.set_aspect("equal")
            ax.set_title(f"t = {m['time']:.3g}, L1 = {m['l1_density']:.3f}")
        fig.colorbar(sc, ax=axes[0].tolist(), label=r"$\rho$")
        path = os.path.join(out_dir, "square_density.png")
        fig.savefig(path, dpi=100)
        plt.close(fig)
        result["plot"] = path
        print(f"plot: {path}")
    return result


SQUARE = Scene(
    name="square",
    summary=("Saitoh & Makino (2013) square, 2D periodic, rho 4 / 1, P = 2.5, gamma = 5/3, "
             "equal masses; outputs to t = 4"),
    parameters=PARAMETERS,
    builder=square_setup,
)

SCENES = {"square": SQUARE}
