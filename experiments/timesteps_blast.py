"""1D point blast into cold gas (Saitoh & Makino 2009's test): individual time steps with and
without the limiter / wake-up, against the global-step leapfrog.

Periodic [-0.5, 0.5), n particles, rho0 = 1, u = 1e-6 (Mach ~ 1e3 at the shock), E = 1 put
into the central particles with kernel weights (scenes.sedov.blast_energy), gamma = 5/3,
variable h, constant alpha = 1, beta = 2; outputs t = 0.05, 0.1, 0.15. Measures: the total
energy error at the outputs, the shock position (density peak; exact planar Sedov radius for
reference), the mean |rho - rho_global| at the outputs, particle updates.

  PYTHONPATH=$PWD taskset -c 1 python experiments/timesteps_blast.py --n 200
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph import simulate, timesteps  # noqa: E402
from jaxsph.exact import sedov as exact_sedov  # noqa: E402
from jaxsph.scenes.common import hydro_model, hydro_parameters, hydro_params  # noqa: E402
from jaxsph.scenes.sedov import blast_energy  # noqa: E402
from jaxsph.space import Box  # noqa: E402
from jaxsph.state import make_state  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "results")
TIMES = (0.05, 0.1, 0.15)


def blast(n, smoothing="variable"):
    cfg = {p.name: p.default for p in hydro_parameters(gamma=5.0 / 3.0)}
    cfg.update(eta=1.2, switch="none", smoothing=smoothing)
    dx = 1.0 / n
    x = (np.arange(n) + 0.5) * dx - 0.5
    m = np.full(n, dx)
    u = 1e-6 + blast_energy(x[:, None], m, energy=1.0, spread_h=1.5 * dx)
    h = np.full(n, 1.2 * dx)
    state = make_state(x, np.zeros(n), m, u, h)
    model = hydro_model(cfg, Box(lower=(-0.5,), upper=(0.5,), periodic=True), initial_h=h)
    return model, state, hydro_params(cfg)


def energy(state):
    return float(jnp.sum(state.mass * (state.internal_energy
                                       + 0.5 * jnp.sum(state.velocity**2, -1))))


def shock(state, fields):
    r = np.abs(np.asarray(state.position[:, 0]))
    return float(r[np.argmax(np.asarray(fields.density))])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=200)
    args = parser.parse_args()
    model, state, params = blast(args.n)
    e0 = energy(state)
    res = {"n": args.n, "times": TIMES,
           "exact_shock_radius": [float(exact_sedov.shock_radius(t, gamma=5 / 3, dim=1,
                                                                 energy=1.0, density=1.0))
                                  for t in TIMES]}
    t0 = time.perf_counter()
    g = simulate.run(model, state, params, output_times=TIMES, integrator="leapfrog")
    res["global"] = {"steps": g.steps, "particle_updates": 2 * args.n * g.steps,
                     "wall_s": time.perf_counter() - t0,
                     "energy_error": [energy(s) / e0 - 1 for s, _ in g.outputs],
                     "shock": [shock(s, f) for s, f in g.outputs]}
    variants = (("individual", {}), ("individual, drifted partners", {"drift_partners": True}),
                ("individual, no limiter", {"limiter": False}))
    for name, kw in variants:
        outs = []
        t0 = time.perf_counter()
        row = {}
        try:
            r = timesteps.run_individual(model, state, params, output_times=TIMES,
                                         on_output=lambda i, s, f: outs.append((s, f)), **kw)
            row.update(substeps=r.steps, particle_updates=r.timesteps.particle_updates,
                       global_step_particle_updates=r.timesteps.global_step_particle_updates,
                       class_substeps=r.timesteps.class_substeps,
                       final_bins=r.timesteps.bin_history[-1])
        except (simulate.TimeStepError, simulate.NonFiniteError) as err:
            row["stopped"] = f"{type(err).__name__} at t = {err.time:.6g}: {str(err)[:160]}"
        row["wall_s"] = time.perf_counter() - t0
        row["energy_error"] = [energy(s) / e0 - 1 for s, _ in outs]
        row["shock"] = [shock(s, f) for s, f in outs]
        row["mean_abs_rho_minus_global"] = [
            float(np.mean(np.abs(np.asarray(f.density) - np.asarray(gf.density))))
            for (_, f), (_, gf) in zip(outs, g.outputs)]
        res[name] = row
        print(name, row, flush=True)
    print("global", res["global"])
    with open(os.path.join(OUT, f"timesteps_blast_n{args.n}.json"), "w") as f:
        json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
