"""Evrard collapse: individual time steps (jaxsph.timesteps) against the global-step leapfrog.

Runs the same set-up twice (global KDK leapfrog, `simulate.run`; individual power-of-two bins,
`timesteps.run_individual`), measures wall time (compile included and excluded: the first
output interval is timed separately), particle updates, the energy error at the
synchronised output times, and the bin histogram over time (figure).

  PYTHONPATH=$PWD taskset -c 1 python experiments/timesteps_evrard.py --n 1024 --t-end 1.5
      [--cfl 0.15] [--c-acc 0.125] [--drift] [--modes global,individual] [--tag _x]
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
from jaxsph.physics.gravity import potential_energy  # noqa: E402
from jaxsph.scenes.evrard import build_evrard  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "results")


def total_energy(state, params):
    kin = 0.5 * jnp.sum(state.mass * jnp.sum(state.velocity**2, axis=-1))
    th = jnp.sum(state.mass * state.internal_energy)
    return float(kin + th + potential_energy(state, params))


def run_one(setup, mode, drift_partners=False):
    rows = []
    marks = {}

    def on_output(index, state, fields):
        rows.append({"t": float(state.time), "E": total_energy(state, setup.params),
                     "wall": time.perf_counter() - t0})
        print(f"  {mode} t = {rows[-1]['t']:.4g} wall {rows[-1]['wall']:.1f} s", flush=True)
        marks.setdefault("first", time.perf_counter())

    t0 = time.perf_counter()
    if mode == "global":
        result = simulate.run(setup.model, setup.state, setup.params,
                              output_times=setup.output_times, integrator="leapfrog",
                              on_output=on_output, max_reallocations=400,
                              reallocate_at_outputs=False)
        updates = 2 * setup.state.n * result.steps      # two evaluations per KDK step here
        extra = {"steps": result.steps}
    else:
        result = timesteps.run_individual(setup.model, setup.state, setup.params,
                                          output_times=setup.output_times,
                                          on_output=on_output, max_reallocations=400,
                                          reallocate_at_outputs=False,
                                          drift_partners=drift_partners)
        st = result.timesteps
        updates = st.particle_updates
        extra = {"substeps": st.substeps,
                 "global_step_particle_updates": st.global_step_particle_updates,
                 "class_substeps": st.class_substeps, "bin_history": st.bin_history}
    wall = time.perf_counter() - t0
    e0 = total_energy(setup.state, setup.params)
    err = max(abs(r["E"] - e0) / abs(e0) for r in rows)
    return {"mode": mode, "wall_s": wall, "wall_after_first_output_s": wall - (marks["first"] - t0),
            "particle_updates": int(updates), "energy_error": err, "E0": e0,
            "outputs": rows, **extra}


def figure(ind, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = ind["bin_history"]
    t = np.array([h[0] for h in hist])
    counts = np.array([h[1] for h in hist], float)
    used = np.nonzero(counts.sum(0))[0]
    lo, hi = used.min(), used.max()
    fig, ax = plt.subplots(figsize=(8, 4))
    im = ax.imshow(np.log10(np.maximum(counts[:, lo:hi + 1].T, 0.5)), aspect="auto",
                   origin="lower", extent=(t[0], t[-1], lo - 0.5, hi + 0.5), cmap="viridis")
    ax.set_xlabel("t")
    ax.set_ylabel("bin k (dt = dt_out / 2^k)")
    fig.colorbar(im, ax=ax, label="log10 particles in bin")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=1024)
    parser.add_argument("--t-end", type=float, default=1.5)
    parser.add_argument("--modes", default="global,individual")
    parser.add_argument("--tag", default="")
    parser.add_argument("--cfl", type=float, default=None,
                        help="Courant number (default: the scene's, 0.3); named in the file")
    parser.add_argument("--c-acc", type=float, default=None,
                        help="acceleration criterion (default: the scene's, 0.25); named in the file")
    parser.add_argument("--drift", action="store_true",
                        help="individual: drift the inactive partners' rho and h (GADGET-2)")
    args = parser.parse_args()
    knobs = {k: v for k, v in (("cfl", args.cfl), ("c_acc", args.c_acc)) if v is not None}
    suffix = "".join(f"_{k.replace('_', '')}{v:g}" for k, v in knobs.items())
    suffix += "_drift" if args.drift else ""
    tag = f"timesteps_evrard_n{args.n}_t{args.t_end:g}{suffix}{args.tag}"
    results = {}
    path = os.path.join(OUT, tag + ".json")
    if os.path.exists(path):
        with open(path) as f:
            results = json.load(f)
    for mode in args.modes.split(","):
        setup = build_evrard(n=args.n, t_end=args.t_end, switch="none", **knobs)
        print(f"{mode}: n = {args.n}, t_end = {args.t_end}", flush=True)
        results[mode] = run_one(setup, mode, args.drift)
        r = results[mode]
        print(f"{mode}: wall {r['wall_s']:.1f} s, updates {r['particle_updates']}, "
              f"energy error {r['energy_error']:.3e}", flush=True)
        with open(path, "w") as f:
            json.dump(results, f, indent=1)
    if "individual" in results:
        figure(results["individual"], os.path.join(OUT, tag + "_bins.png"),
               f"Evrard N = {args.n}: particles per time bin")


if __name__ == "__main__":
    main()
