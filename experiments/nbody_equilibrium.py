"""Plummer and Hernquist spheres in equilibrium: Lagrangian radii and energy over several
half-mass crossing times, with the tolerance set by the N-body noise.

Scenes `plummer` and `hernquist` (jaxsph.scenes.nbody: G = M = a = 1, eps = 0.05, tree
gravity at theta = 0.5, KDK leapfrog, dt = 0.25 sqrt(eps / |a|_max)) at N = 4096.
Noise: the 10 / 50 / 90 % Lagrangian radii of `SEEDS` independent realisations at t = 0
scatter by sigma_f (relative); after a few dynamical times a sphere in equilibrium has
reshuffled its particles, so r_f(t) / r_f(0) - 1 is the difference of two such draws,
standard deviation sqrt(2) sigma_f. Tolerance: 3 sqrt(2) sigma_f. Energy: the tree's
potential (same plan) plus kinetic, max |E(t) / E(0) - 1|.
    taskset -c 1 python experiments/nbody_equilibrium.py [--n 4096] [--models plummer]
Writes experiments/results/nbody_equilibrium_<model>.{json,md} per model (suffixes
_cacc<c>, _n<N>, _<k>tcr name a non-default c_acc, N, crossings).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxsph.scenes import build  # noqa: E402
from jaxsph.scenes.nbody import MODELS, lagrangian_radii  # noqa: E402
from jaxsph.simulate import run  # noqa: E402
from jaxsph.state import particles  # noqa: E402

RESULTS = os.path.join(os.path.dirname(__file__), "results")
SEEDS = 32
CROSSINGS = {"plummer": 5.0, "hernquist": 3.0}


def sampling_noise(model, n):
    radii = []
    for seed in range(SEEDS):
        x, v = MODELS[model]["sample"](n, seed=100 + seed)
        radii.append(lagrangian_radii(particles(dark_matter=(x, v, 1.0 / n))))
    radii = np.asarray(radii)
    return [float(s) for s in radii.std(0, ddof=1) / radii.mean(0)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--models", default="plummer,hernquist")
    ap.add_argument("--crossings", type=float, default=None)
    ap.add_argument("--c-acc", type=float, default=None,
                    help="time-step criterion dt = c_acc sqrt(eps/|a|) (default: the scene's); "
                         "results get the suffix _cacc<value>")
    args = ap.parse_args()
    suffix = "" if args.c_acc is None else f"_cacc{args.c_acc:g}"
    if args.n != 4096 or args.crossings:
        suffix += f"_n{args.n}" + (f"_{args.crossings:g}tcr" if args.crossings else "")
    for model in args.models.split(","):
        if args.crossings:
            CROSSINGS[model] = args.crossings
        write({model: one(model, args.n, args.c_acc)}, f"nbody_equilibrium_{model}{suffix}")


def one(model, n, c_acc=None):
    sigma = sampling_noise(model, n)
    tolerance = [float(3 * np.sqrt(2) * s) for s in sigma]
    choice = {} if c_acc is None else {"c_acc": c_acc}
    setup = build(model, n=n, crossings=CROSSINGS[model], dt_out=0.5, **choice)
    t0 = time.perf_counter()
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times,
                 steps_per_chunk=32)
    wall = time.perf_counter() - t0
    report = setup.report(result.outputs, "/tmp/nbody_equilibrium", plot=False)
    change = report["max_radius_change"]
    out = {"n": n, "crossings": CROSSINGS[model], "t_cr": report["t_cr"],
           "steps": result.steps, "wall_s": wall, "sigma_f": sigma,
           "tolerance": tolerance, "max_radius_change": change,
           "within_tolerance": [bool(c <= t) for c, t in zip(change, tolerance)],
           "max_energy_change": report["max_energy_change"], "rows": report["rows"],
           "config": setup.config}
    print(model, {k: v for k, v in out.items() if k not in ("rows", "config")},
          flush=True)
    return out


def write(out, name):
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, f"{name}.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    with open(os.path.join(RESULTS, f"{name}.md"), "w") as fh:
        c_acc = next(iter(out.values()))["config"]["c_acc"]
        fh.write("# Collisionless spheres in equilibrium (scenes plummer, hernquist)\n\n"
                 "G = M = a = 1, eps = 0.05, tree gravity theta = 0.5, KDK leapfrog, "
                 f"c_acc = {c_acc:g}. Tolerance on |r_f(t) / r_f(0) - 1| = 3 sqrt(2) sigma_f, "
                 f"sigma_f the relative scatter of r_f over {SEEDS} realisations at t = 0 "
                 "(N-body sampling noise). Wall time on one core of a shared 2-core machine.\n\n")
        for model, r in out.items():
            fh.write(f"## {model}: N = {r['n']}, {r['crossings']:g} t_cr (t_cr = "
                     f"{r['t_cr']:.3f}), {r['steps']} steps, {r['wall_s']:.0f} s wall\n\n"
                     "| mass fraction | sigma_f | tolerance | max change | within |\n"
                     "|---|---|---|---|---|\n")
            for f, s, t, c, ok in zip((0.1, 0.5, 0.9), r["sigma_f"], r["tolerance"],
                                      r["max_radius_change"], r["within_tolerance"]):
                fh.write(f"| {f:.0%} | {s:.4f} | {t:.4f} | {c:.4f} | {ok} |\n")
            fh.write(f"\nmax |E(t) / E(0) - 1| = {r['max_energy_change']:.2e}\n\n"
                     "| t / t_cr | r_10 | r_50 | r_90 | E |\n|---|---|---|---|---|\n")
            for row in r["rows"]:
                fh.write(f"| {row['t_over_t_cr']:.2f} | "
                         + " | ".join(f"{v:.4f}" for v in row["lagrangian_radii"])
                         + f" | {row['total_energy']:.6f} |\n")
            fh.write("\n")


if __name__ == "__main__":
    main()
