"""Kelvin-Helmholtz instability, the smooth well-posed set-up of McNally, Lyra & Passy (2012,
ApJS 201, 18; sec. 2, eq. 1-4), 2D periodic [0, 1)^2.

Two shear layers at y = 0.25 and 0.75, smoothed over L = 0.025: rho = 1 and v_x = +0.5
outside |y - 0.5| < 0.25, rho = 2 and v_x = -0.5 inside; P = 2.5 everywhere, gamma = 5/3;
the mode is seeded by v_y = 0.01 sin(4 pi x). Particles: a uniform square lattice of `n`
per side with masses m_i = rho(y_i) / n^2 (unequal masses: the smooth profile is then
sampled exactly; equal masses would need a lattice stretched in y). `mode_amplitude` is
McNally et al.'s measure (sec. 3, eq. 5-8) with the particle volume m/rho for h^2: it is
0.01 for the initial field and grows with the instability. `REFERENCE_MODE` is M(t) of the
same set-up from a grid solution (experiments/kh_reference.py: jaxsph.exact.godunov at
256^2 cells; its convergence is in results/kh_reference.md), against which `report`
measures each output.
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

BOX = Box(lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=True)
SEARCHES = ("auto", "tree", "all_pairs", "cell_list")
RHO_1, RHO_2, U_1, U_2, PRESSURE, LAYER = 1.0, 2.0, 0.5, -0.5, 2.5, 0.025
AMPLITUDE = 0.01
# M(t) at t = 0, 0.05, ..., 1.5 from the grid reference (experiments/results/kh_reference.json,
# the finest run; tests/test_scene_kh.py checks that they agree).
REFERENCE_GRID = 256
REFERENCE_MODE = (
    1.00000e-02, 9.70450e-03, 8.99403e-03, 8.30221e-03, 8.17502e-03, 8.46217e-03, 8.30392e-03,
    8.24209e-03, 8.33829e-03, 8.70659e-03, 1.05083e-02, 1.28997e-02, 1.49406e-02, 1.68095e-02,
    1.93680e-02, 2.29296e-02, 2.69072e-02, 3.13685e-02, 3.63719e-02, 4.16111e-02, 4.74271e-02,
    5.39819e-02, 6.13172e-02, 7.01327e-02, 7.95243e-02, 8.91907e-02, 9.97295e-02, 1.11209e-01,
    1.23155e-01, 1.35088e-01, 1.47408e-01)
REFERENCE_DT = 0.05

PARAMETERS = (
    Parameter("n", 64, int, "lattice particles per side", low=8, high=4096),
    Parameter("t_end", 1.5, float, "last output time", low=0.0, low_open=True),
    Parameter("outputs", 6, int, "outputs evenly spaced to t_end", low=1, high=1000),
) + hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", switch="cullen-dehnen",
                     searches=SEARCHES)


def profiles(y):
    """McNally et al. (2012) eq. 1-4: (density [m], x-velocity [m]) at heights y [m]."""
    y = np.asarray(y, float) % 1.0
    rho_m, u_m = 0.5 * (RHO_1 - RHO_2), 0.5 * (U_1 - U_2)
    rho = np.empty_like(y)
    vx = np.empty_like(y)
    bands = [(y < 0.25, -1.0, (y - 0.25)), ((y >= 0.25) & (y < 0.5), 1.0, (0.25 - y)),
             ((y >= 0.5) & (y < 0.75), 1.0, (y - 0.75)), (y >= 0.75, -1.0, (0.75 - y))]
    for where, sign, arg in bands:
        e = np.exp(arg[where] / LAYER)
        if sign < 0:
            rho[where], vx[where] = RHO_1 - rho_m * e, U_1 - u_m * e
        else:
            rho[where], vx[where] = RHO_2 + rho_m * e, U_2 + u_m * e
    return rho, vx


def mode_amplitude(position, velocity, volume) -> float:
    """McNally et al. (2012) eq. 5-8: M = 2 sqrt((S/D)^2 + (C/D)^2) with S, C, D the sums of
    v_y V sin(4 pi x) E, v_y V cos(4 pi x) E and V E, E = exp(-4 pi |y - 0.25|) below
    y = 0.5 and exp(-4 pi |(1 - y) - 0.25|) above, V the particle's area (h^2 there)."""
    x, y = np.asarray(position, float).T
    vy = np.asarray(velocity, float)[:, 1]
    v = np.asarray(volume, float)
    e = np.where(y < 0.5, np.exp(-4 * math.pi * np.abs(y - 0.25)),
                 np.exp(-4 * math.pi * np.abs((1.0 - y) - 0.25)))
    d = np.sum(v * e)
    s = np.sum(vy * v * np.sin(4 * math.pi * x) * e)
    c = np.sum(vy * v * np.cos(4 * math.pi * x) * e)
    return float(2.0 * math.sqrt((s / d) ** 2 + (c / d) ** 2))


def reference_mode_amplitude(t) -> np.ndarray:
    """The grid reference's M at times t in [0, 1.5] (log-linear interpolation between its
    outputs every 0.05); NaN outside."""
    t = np.asarray(t, float)
    grid = REFERENCE_DT * np.arange(len(REFERENCE_MODE))
    inside = (t >= 0.0) & (t <= grid[-1] * (1 + 1e-12))
    value = np.exp(np.interp(t, grid, np.log(REFERENCE_MODE)))
    return np.where(inside, value, np.nan)


def kh_setup(config: dict) -> Setup:
    config = dict(config)
    dtype = float_dtype(config)
    n = config["n"]
    axis = (np.arange(n) + 0.5) / n
    position = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    rho, vx = profiles(position[:, 1])
    mass = rho / n**2
    velocity = np.stack([vx, AMPLITUDE * np.sin(4 * math.pi * position[:, 0])], -1)
    u = PRESSURE / ((config["gamma"] - 1.0) * rho)
    h = np.full(len(position), config["eta"] / n)
    state = hydro_state(config, make_state(position, velocity, mass, u, h, dtype=dtype))
    model = hydro_model(config, BOX, initial_h=h)
    times = tuple(config["t_end"] * k / config["outputs"]
                  for k in range(1, config["outputs"] + 1))
    setup = Setup(name="kelvin-helmholtz", model=model, state=state,
                  params=hydro_params(config), output_times=times, exact=None, region=None,
                  config=config)

    def report_fn(outputs, out_dir, plot=True):
        return report(setup, outputs, out_dir, plot=plot)

    setup.report = report_fn
    return setup


def measure(state, fields) -> dict:
    """{"time", "mode_amplitude"} of one output."""
    volume = np.asarray(state.mass) / np.asarray(fields.density)
    return {"time": float(state.time),
            "mode_amplitude": mode_amplitude(state.position, state.velocity, volume)}


def report(setup: Setup, outputs, out_dir: str, plot: bool = True) -> dict:
    """Mode amplitude per output into kelvin-helmholtz.json; the last output's density map."""
    volume0 = np.asarray(setup.state.mass) / profiles(np.asarray(setup.state.position)[:, 1])[0]
    rows = [{"time": float(setup.state.time),
             "mode_amplitude": mode_amplitude(setup.state.position, setup.state.velocity,
                                              volume0)}]
    rows += [measure(s, f) for s, f in outputs]
    for row in rows:
        ref = float(reference_mode_amplitude(row["time"]))
        row["reference"] = ref if np.isfinite(ref) else None
        row["ratio"] = row["mode_amplitude"] / ref if np.isfinite(ref) else None
        print(f"kelvin-helmholtz t = {row['time']:.4g}: mode amplitude {row['mode_amplitude']:.4e}"
              + (f" (grid reference {ref:.4e}, ratio {row['ratio']:.3f})"
                 if row["ratio"] is not None else ""))
    result = {"scene": "kelvin-helmholtz", "config": setup.config, "outputs": rows,
              "reference": "McNally, Lyra & Passy 2012 (ApJS 201, 18) set-up; reference M(t) "
                           f"from the grid solver at {REFERENCE_GRID}^2 "
                           "(experiments/kh_reference.py)"}
    with open(os.path.join(out_dir, "kelvin-helmholtz.json"), "w") as f:
        json.dump(result, f, indent=2)
    if plot and outputs:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        state, fields = outputs[-1]
        x = np.asarray(state.position)
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
        sc = ax.scatter(x[:, 0], x[:, 1], c=np.asarray(fields.density), s=1.5, vmin=0.9,
                        vmax=2.1)
        ax.set_aspect("equal")
        ax.set_title(f"density, t = {float(state.time):.3g}, {state.n} particles")
        fig.colorbar(sc, ax=ax)
        ax2.semilogy([r["time"] for r in rows], [r["mode_amplitude"] for r in rows], "o-",
                     label=f"SPH, {state.n} particles")
        grid_t = REFERENCE_DT * np.arange(len(REFERENCE_MODE))
        ax2.semilogy(grid_t, REFERENCE_MODE, "k--", label=f"grid reference {REFERENCE_GRID}^2")
        ax2.legend()
        ax2.set_xlabel("t")
        ax2.set_ylabel("mode amplitude M (McNally et al. 2012 eq. 8)")
        fig.tight_layout()
        path = os.path.join(out_dir, "kelvin-helmholtz.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        result["plot"] = path
        print(f"plot: {path}")
    return result


KELVIN_HELMHOLTZ = Scene(
    name="kelvin-helmholtz",
    summary=("Kelvin-Helmholtz, McNally et al. (2012) smooth set-up: 2D periodic unit box, "
             "rho 1 / 2, v_x +-0.5, P = 2.5, v_y = 0.01 sin(4 pi x); outputs to t = 1.5"),
    parameters=PARAMETERS,
    builder=kh_setup,
)

SCENES = {"kelvin-helmholtz": KELVIN_HELMHOLTZ}
