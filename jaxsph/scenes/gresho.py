"""The Gresho & Chan (1990) triangular vortex (2D): a stationary rotation in pressure balance.

rho = 1, gamma = 5/3 (SPEC), periodic [-0.5, 0.5)^2, a square lattice of `n` per side:
  v_phi = 5 r (r < 0.2); 2 - 5 r (0.2 <= r < 0.4); 0 (r >= 0.4)
  P     = 5 + 12.5 r^2; 9 + 12.5 r^2 - 20 r + 4 ln(5 r); 3 + 4 ln 2
(Gresho & Chan 1990; Liska & Wendroff 2003 sec. 4.4; Springel 2010 sec. 8.3). The exact
solution is the initial state at every t, so the error is the scheme's: the L1 of v_phi,
(1/N) sum_i |v_phi,i - v_phi(r_i)| over the particles with r < 0.5 (`measure`), at the
outputs t = 1 and 3 by default. Viscosity defaults to the Cullen & Dehnen (2010) switch
(constant alpha = 1 damps the vortex in a fraction of a turn).
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from jaxsph import analysis
from jaxsph.kernels import get_kernel
from jaxsph.physics.switches import get_switch, init_extra
from jaxsph.scenes.base import Parameter, Scene, Setup
from jaxsph.scenes.common import (
    float_dtype,
    hydro_model,
    hydro_parameters,
    hydro_params,
    viscosity_on,
)
from jaxsph.scenes.sedov import lattice
from jaxsph.space import Box
from jaxsph.state import make_state

BOX = Box(lower=(-0.5, -0.5), upper=(0.5, 0.5), periodic=True)
SEARCHES = ("auto", "tree", "all_pairs", "cell_list")


def azimuthal_velocity(r):
    """v_phi(r) [m] of the vortex."""
    r = np.asarray(r, float)
    return np.where(r < 0.2, 5.0 * r, np.where(r < 0.4, 2.0 - 5.0 * r, 0.0))


def pressure(r):
    """P(r) [m] balancing the rotation (dP/dr = rho v_phi^2 / r, P(0) = 5)."""
    r = np.asarray(r, float)
    safe = np.clip(r, 0.2, 0.4)
    middle = 9.0 + 12.5 * r**2 - 20.0 * r + 4.0 * np.log(5.0 * safe)
    return np.where(r < 0.2, 5.0 + 12.5 * r**2, np.where(r < 0.4, middle, 3.0 + 4.0 * math.log(2.0)))


PARAMETERS = (
    Parameter("n", 32, int, "particles per side of the lattice", low=8, high=4096),
    Parameter("t_end", 3.0, float, "last output time", low=0.0, low_open=True),
    Parameter("outputs", "1,3", str, "comma-separated output times (those <= t_end; t_end "
              "always)"),
) + hydro_parameters(gamma=5.0 / 3.0, smoothing="variable", switch="cullen-dehnen",
                     searches=SEARCHES)


def _times(spec: str, t_end: float) -> tuple:
    try:
        times = [float(x) for x in spec.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"parameter 'outputs' must be comma-separated times, got {spec!r}") \
            from None
    if any(not (math.isfinite(t) and t > 0) for t in times):
        raise ValueError(f"parameter 'outputs' must hold finite times > 0, got {spec!r}")
    return tuple(sorted({t for t in times if t < t_end} | {t_end}))


def gresho_setup(config: dict) -> Setup:
    dtype = float_dtype(config)
    n = config["n"]
    times = _times(config["outputs"], config["t_end"])
    position = lattice(n, 2)
    r = np.linalg.norm(position, axis=1)
    vphi = azimuthal_velocity(r)
    safe = np.where(r > 0, r, 1.0)
    velocity = np.stack([-vphi * position[:, 1] / safe, vphi * position[:, 0] / safe], 1)
    mass = np.full(n * n, 1.0 / n**2)
    u = pressure(r) / (config["gamma"] - 1.0)          # rho = 1
    h = np.full(n * n, config["eta"] / n)
    state = make_state(position, velocity, mass, u, h, dtype=dtype)
    if viscosity_on(config):
        # No shock anywhere at t = 0: the time-dependent switches start at alpha_min (not at
        # alpha_max as for the shock tubes), else alpha = 1 damps the first ~0.2 in time.
        switch = get_switch(config["switch"], get_kernel(config["kernel"], 2))
        state = init_extra(switch, state, config["alpha_min"])
    # Near-uniform h: the cell list is safe here, but auto (the tree in 2D) is the default.
    model = hydro_model(config, BOX, initial_h=h)

    def exact(r_, t):
        r_ = np.asarray(r_, float)
        p = pressure(r_)
        return {"density": np.ones_like(r_), "velocity": azimuthal_velocity(r_),
                "pressure": p, "internal_energy": p / (config["gamma"] - 1.0)}

    setup = Setup(name="gresho", model=model, state=state, params=hydro_params(config),
                  output_times=times, exact=exact, region=None, config=dict(config))

    def report_fn(outputs, out_dir, plot=True):
        return report(setup, outputs, out_dir, plot=plot)

    setup.report = report_fn
    return setup


def measure(state, bins: int = 50) -> dict:
    """L1 of v_phi over the particles with r < 0.5 (`l1`), the binned profile (bins of
    0.5 / bins), the L1 of its bin means against v_phi at the bin centres (`l1_binned`,
    Springel 2010's measure) and the mean |v_r| over r < 0.5 (`mean_abs_vr`, exact 0)."""
    polar = analysis.polar_velocity(state.position, state.velocity, box=BOX)
    inside = polar["r"] < 0.5
    l1 = analysis.l1_error(np.asarray(state.position), polar["azimuthal"],
                           lambda x: azimuthal_velocity(analysis.radii(x, box=BOX)),
                           where=inside)
    prof = analysis.radial_profile(state.position, {"v_phi": polar["azimuthal"]}, box=BOX,
                                   bins=bins, r_max=0.5)
    ok = prof["count"] > 0
    l1_binned = float(np.mean(np.abs(prof["v_phi"][ok] - azimuthal_velocity(prof["r"][ok]))))
    # The exact radial velocity is 0: its mean |v_r| shows the force balance directly.
    radial = float(np.mean(np.abs(polar["radial"][inside])))
    return {"time": float(state.time), "l1": l1, "l1_binned": l1_binned,
            "mean_abs_vr": radial, "profile": prof,
            "r": polar["r"], "v_phi": polar["azimuthal"]}


def report(setup: Setup, outputs, out_dir: str, plot: bool = True) -> dict:
    rows = []
    for state, _ in outputs:
        m = measure(state)
        rows.append({"time": m["time"], "l1_vphi": m["l1"], "l1_vphi_binned": m["l1_binned"],
                     "mean_abs_vr": m["mean_abs_vr"]})
        print(f"gresho t = {m['time']:.4g}: L1(v_phi) = {m['l1']:.4e} (particles, r < 0.5), "
              f"{m['l1_binned']:.4e} (50 bins)")
    result = {"scene": "gresho", "config": setup.config, "outputs": rows}
    with open(os.path.join(out_dir, "gresho.json"), "w") as f:
        json.dump(result, f, indent=2)
    if plot:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        grid = np.linspace(0, 0.5, 501)
        for k, (state, _) in enumerate(outputs):
            m = measure(state)
            ax.plot(m["r"], m["v_phi"], ".", ms=1, alpha=0.3, color=f"C{k}")
            ax.plot(m["profile"]["r"], m["profile"]["v_phi"], "-", color=f"C{k}",
                    label=f"t = {m['time']:.3g}, L1 = {m['l1']:.2e}")
        ax.plot(grid, azimuthal_velocity(grid), "k-", lw=0.8, label="exact")
        ax.set_xlim(0, 0.5)
        ax.set_xlabel("r")
        ax.set_ylabel(r"$v_\phi$")
        ax.legend(fontsize=8)
        ax.set_title(f"Gresho vortex, {setup.state.n} particles")
        fig.tight_layout()
        path = os.path.join(out_dir, "gresho_vphi.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        result["plot"] = path
        print(f"plot: {path}")
    return result


GRESHO = Scene(
    name="gresho",
    summary=("Gresho & Chan (1990) vortex, 2D periodic unit box, rho = 1, gamma = 5/3; "
             "L1 of v_phi at t = 1, 3"),
    parameters=PARAMETERS,
    builder=gresho_setup,
)

SCENES = {"gresho": GRESHO}
