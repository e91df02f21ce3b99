"""Fixed vs variable smoothing length on the talk's Riemann problems (SPEC "Smoothing
length"; issue 3): Problems 1-3 at equal particle number, L1 errors of rho, v, P, u at
the last output time, plus the variable-h solve's diagnostics (constraint residual,
neighbour numbers, Newton passes per evaluation, h range, Omega range) and the energy drift.

Writes experiments/results/fixed_vs_variable.{json,md,png} (the PNG is Problem 1).
Usage: python experiments/fixed_vs_variable.py [--resolution 400] [--problems sod ...]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from jaxsph.analysis import l1_errors
from jaxsph.neighbours import make_pairs
from jaxsph.scenes import build
from jaxsph.simulate import run
from jaxsph.smoothing import neighbour_number, smoothing_diagnostics

RESULTS = pathlib.Path(__file__).parent / "results"
PROBLEMS = ("sod", "rarefaction", "strong-shock")
LABELS = {"sod": "Problem 1 (Sod)", "rarefaction": "Problem 2 (double rarefaction)",
          "strong-shock": "Problem 3 (strong shock)"}


def total_energy(state):
    return float(jnp.sum(state.mass * (0.5 * jnp.sum(state.velocity**2, -1)
                                       + state.internal_energy)))


def run_case(problem, smoothing, resolution):
    setup = build(problem, smoothing=smoothing, resolution=resolution)
    model, kernel = setup.model, setup.model.kernel
    eta = setup.config["eta"]
    diagnose = jax.jit(smoothing_diagnostics(kernel, eta=eta))
    passes = []

    def pairs_of(state):
        nbrs = model.allocate(state)
        return make_pairs(state.position, nbrs, model.displacement_fn)

    def on_chunk(state, steps):
        # The solve the next rates evaluation does, from the state's (previous) h.
        if smoothing == "variable":
            passes.append(int(diagnose(state, pairs_of(state)).iterations))

    start = time.perf_counter()
    result = run(model, setup.state, setup.params, output_times=setup.output_times,
                 on_chunk=on_chunk)
    wall = time.perf_counter() - start
    state, fields = result.outputs[-1]
    t = float(state.time)
    exact = setup.exact(state.position[:, 0], t)
    entry = {"problem": problem, "smoothing": smoothing, "particles": state.n, "time": t,
             "steps": result.steps, "reallocations": result.reallocations, "wall_s": wall,
             "l1": l1_errors(state, fields, exact, setup.region),
             "energy_drift": total_energy(state) / total_energy(setup.state) - 1,
             "h_min": float(fields.smoothing_length.min()),
             "h_max": float(fields.smoothing_length.max())}
    pairs = pairs_of(state)
    counts = np.asarray(neighbour_number(kernel, fields.smoothing_length, pairs))
    x = np.asarray(state.position[:, 0])
    inside = (x > setup.region[0]) & (x < setup.region[1])
    entry["neighbours"] = {"min": int(counts.min()), "mean": float(counts.mean()),
                           "max": int(counts.max()),
                           "region_min": int(counts[inside].min()),
                           "region_mean": float(counts[inside].mean()),
                           "region_max": int(counts[inside].max())}
    if smoothing == "variable":
        sol = diagnose(state, pairs)
        d = state.dim
        residual = np.asarray(fields.density * fields.smoothing_length**d
                              / (state.mass * eta**d) - 1)
        entry.update({
            "eta": eta,
            "max_abs_residual": float(np.max(np.abs(residual))),
            "limited_particles": int(np.sum(np.asarray(sol.limited))),
            "passes_per_evaluation": {"mean": float(np.mean(passes)), "max": int(max(passes)),
                                      "samples": len(passes)},
            "omega_min": float(fields.omega.min()), "omega_max": float(fields.omega.max())})
    else:
        entry["h_fixed"] = float(fields.smoothing_length[0])
    print(f"{problem:12s} {smoothing:8s} n={state.n} steps={result.steps} {wall:.1f}s "
          + " ".join(f"{k[:3]}={v:.3e}" for k, v in entry["l1"].items()), flush=True)
    return entry, (state, fields, exact)


def plot_sod(snapshots, path, resolution):
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    names = [("density", r"$\rho$"), ("velocity", "$v$"), ("pressure", "$P$"),
             ("internal_energy", "$u$"), ("smoothing_length", "$h$"), ("neighbours", r"$N_{ngb}$")]
    styles = {"fixed": {"marker": "o", "ms": 2.5, "lw": 0, "color": "tab:blue"},
              "variable": {"marker": "s", "ms": 2.5, "lw": 0, "color": "tab:red", "mfc": "none"}}
    for ax, (key, label) in zip(axes.flat, names):
        for smoothing, (state, fields, exact, counts) in snapshots.items():
            x = np.asarray(state.position[:, 0])
            order = np.argsort(x)
            values = {"density": fields.density, "velocity": state.velocity[:, 0],
                      "pressure": fields.pressure, "internal_energy": state.internal_energy,
                      "smoothing_length": fields.smoothing_length, "neighbours": counts}[key]
            ax.plot(x[order], np.asarray(values)[order], label=f"{smoothing} h", **styles[smoothing])
            if key in exact and smoothing == "variable":
                ax.plot(x[order], np.asarray(exact[key])[order], "k-", lw=1, label="exact")
        ax.set_ylabel(label)
        ax.set_xlim(-0.5, 0.5)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("x")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Problem 1 (Sod, equal mass), t = 0.2, {resolution} particles per unit "
                 "length on the dense side: fixed vs variable h")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--resolution", type=int, default=400)
    parser.add_argument("--problems", nargs="*", default=list(PROBLEMS), choices=PROBLEMS)
    args = parser.parse_args(argv)
    RESULTS.mkdir(exist_ok=True)
    entries, sod = [], {}
    for problem in args.problems:
        for smoothing in ("fixed", "variable"):
            entry, (state, fields, exact) = run_case(problem, smoothing, args.resolution)
            entries.append(entry)
            if problem == "sod":
                setup = build("sod", smoothing=smoothing, resolution=args.resolution)
                pairs = make_pairs(state.position, setup.model.allocate(state),
                                   setup.model.displacement_fn)
                counts = neighbour_number(setup.model.kernel, fields.smoothing_length, pairs)
                sod[smoothing] = (state, fields, exact, counts)
    if sod:
        plot_sod(sod, RESULTS / "fixed_vs_variable.png", args.resolution)
    (RESULTS / "fixed_vs_variable.json").write_text(json.dumps(
        {"resolution": args.resolution, "runs": entries}, indent=2))
    lines = [f"# Fixed vs variable smoothing length, resolution {args.resolution}", "",
             ("Scenes' defaults (equal mass, periodic [-1, 1), cubic spline, Monaghan "
             "viscosity alpha_max = 1, beta = 2 with the Cullen-Dehnen switch, CFL 0.3, RK2, "
             "eta = 1.0); fixed h = eta x the sparse side's spacing, variable "
             "h solves rho h = m eta with grad-h hydro. Volume-weighted L1 over "
             "|x| < 0.5 at the last output time (`python experiments/fixed_vs_variable.py`). "
             "Wall time includes compilation (shared CPU)."), "",
             ("| problem | h | particles | steps | L1 rho | L1 v | L1 P | L1 u | energy drift "
             "| h min..max | neighbours in region min/mean/max | wall [s] |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        nb = e["neighbours"]
        lines.append(
            f"| {LABELS[e['problem']]} | {e['smoothing']} | {e['particles']} | {e['steps']} | "
            + " | ".join(f"{e['l1'][k]:.3e}" for k in ("density", "velocity", "pressure",
                                                      "internal_energy"))
            + f" | {e['energy_drift']:.1e} | {e['h_min']:.4f}..{e['h_max']:.4f} | "
            f"{nb['region_min']}/{nb['region_mean']:.2f}/{nb['region_max']} | {e['wall_s']:.0f} |")
    lines += ["", ("Variable-h solve (at the last output; passes = Newton/bisection passes of "
              "the solve from the state's h, sampled once per chunk):"), "",
              ("| problem | max abs(rho h/(m eta) - 1) | limited | passes mean/max | "
              "Omega min..max |"), "|---|---|---|---|---|"]
    for e in entries:
        if e["smoothing"] == "variable":
            p = e["passes_per_evaluation"]
            lines.append(f"| {LABELS[e['problem']]} | {e['max_abs_residual']:.1e} | "
                         f"{e['limited_particles']} | {p['mean']:.2f}/{p['max']} | "
                         f"{e['omega_min']:.3f}..{e['omega_max']:.3f} |")
    lines += ["", "Ratio fixed/variable of L1 (> 1: variable h better):", "",
              "| problem | rho | v | P | u |", "|---|---|---|---|---|"]
    by = {(e["problem"], e["smoothing"]): e for e in entries}
    for problem in args.problems:
        f, v = by[(problem, "fixed")]["l1"], by[(problem, "variable")]["l1"]
        lines.append(f"| {LABELS[problem]} | " + " | ".join(
            f"{f[k] / v[k]:.2f}" for k in ("density", "velocity", "pressure",
                                            "internal_energy")) + " |")
    (RESULTS / "fixed_vs_variable.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
