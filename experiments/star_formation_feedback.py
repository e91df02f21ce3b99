"""Star formation and supernova feedback (issue 16, steps 1-2): measured numbers.

1. Conversion rate: the star-formation operator on 2000 gas particles at n_H = 100 cm^-3,
   epsilon = 0.01, total time 20 t_ff in steps of 0.1, 2 and 20 t_ff, 40 seeds each: the mean
   converted fraction against 1 - exp(-epsilon t / t_ff) (z = deviation / standard error).
2. Feedback energy budget: one star (1e-5 code mass = 1e5 Msun) in 400 random gas
   particles: (sum m Delta u - E) / E in float64 and float32; the DVS12 stochastic variant
   (Delta T = 10^7.5 K): mean injected energy over 200 seeds against E.
3. One supernova (E = 1 code) in uniform 2D and 3D gas (the sedov scene's lattice, ambient
   p0 = 1e-5, no cooling): measured shock radius against the exact Sedov-Taylor radius at
   R = 0.1, 0.2, 0.3, energy conservation, for n = 24 and 32 per side in 2D (all pairs) and
   16, 24, 32 in 3D (tree search).

Writes experiments/results/star_formation_feedback.{json,md}.
Usage: python experiments/star_formation_feedback.py [--sedov 24 32] [--sedov-3d 16 24 32]
       [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

from jaxsph.kernels import get_kernel
from jaxsph.model import all_fields
from jaxsph.physics import cooling as cooling_
from jaxsph.physics import feedback as fb
from jaxsph.physics import star_formation as sf
from jaxsph.scenes import build
from jaxsph.scenes.sedov import measure, with_supernova
from jaxsph.simulate import run
from jaxsph.space import Box
from jaxsph.state import BIRTH_TIME, INITIAL_MASS, INJECTED, Fields, gas_view, make_state

RESULTS = pathlib.Path(__file__).parent / "results"
G = sf.gravitational_constant()
DELAY = fb.AGORA_DELAY_MYR * fb.MYR_S / cooling_.GALACTIC.time_cgs


def _gas(n, seed=0, dtype=jnp.float64):
    rng = np.random.default_rng(seed)
    return make_state(rng.uniform(0, 1, (n, 3)), np.zeros((n, 3)),
                      1e-6 * (1 + rng.uniform(0, 1, n)), 1.0, 0.1, dtype=dtype)


def conversion_rate(seeds):
    n, total = 2000, 20.0
    gas = _gas(n)
    rho = jnp.full(n, cooling_.code_density(100.0))
    t_ff = float(sf.free_fall_time(rho[0], G))
    term = sf.star_formation()
    zero = jnp.zeros(n)
    rows = []
    for step in (0.1, 2.0, 20.0):
        steps = int(round(total / step))
        dt = step * t_ff

        @jax.jit
        def formed(state, dt=dt, steps=steps):
            fields = all_fields(state, Fields(density=rho, pressure=zero, sound_speed=zero,
                                              smoothing_length=state.smoothing_length[:n],
                                              omega=jnp.ones(n)))
            state = jax.lax.fori_loop(0, steps, lambda i, s: term.operator(
                s, fields, {"star_formation": sf.star_formation_params()}, dt), state)
            return jnp.sum(state.mass[n:] > 0)

        counts = np.array([int(formed(sf.with_star_slots(gas, n, seed=s)))
                           for s in range(seeds)])
        p = 1 - math.exp(-0.01 * total)
        se = math.sqrt(n * p * (1 - p) / seeds)
        rows.append({"dt_over_tff": step, "steps": steps, "seeds": seeds,
                     "mean_fraction": counts.mean() / n, "expected_fraction": p,
                     "z": (counts.mean() - n * p) / se,
                     "spread_over_binomial": counts.std() / math.sqrt(n * p * (1 - p))})
    return rows


def energy_budget(seeds):
    kernel, box = get_kernel("cubic", 3), Box(lower=(0.0,) * 3, upper=(1.0,) * 3, periodic=True)
    out = {}
    for dtype in (jnp.float64, jnp.float32):
        state = sf.with_star_slots(_gas(400, dtype=dtype), 1)
        extra = {**state.extra, BIRTH_TIME: state.extra[BIRTH_TIME].at[400].set(-2 * DELAY),
                 INITIAL_MASS: state.extra[INITIAL_MASS].at[400].set(1e-5),
                 fb.DONE: jnp.zeros(state.n, dtype), INJECTED: jnp.zeros(state.n, dtype)}
        state = state.replace(mass=state.mass.at[400].set(1e-5),
                              position=state.position.at[400].set(0.5), extra=extra)
        new = jax.jit(lambda s: fb.feedback(kernel, box).operator(s, None, {}, 0.0))(state)
        e = float(jnp.sum(new.mass[:400].astype(jnp.float64)
                          * (new.internal_energy[:400] - state.internal_energy[:400])))
        budget = fb.energy_per_mass() * 1e-5
        out[jnp.dtype(dtype).name] = {"relative_error": (e - budget) / budget,
                                      "eps": float(jnp.finfo(dtype).eps)}
        if dtype == jnp.float64:
            term = fb.feedback(kernel, box, delta_t=fb.DVS12_DELTA_T)
            small = dict(extra)
            small[INITIAL_MASS] = small[INITIAL_MASS].at[400].set(
                6 * 1.5e-6 * fb.heating_energy(fb.DVS12_DELTA_T) / fb.energy_per_mass())
            op = jax.jit(lambda s: term.operator(s, None, {}, 0.0))
            energies, heated = [], []
            for seed in range(seeds):
                s = state.replace(extra={**small, fb.KEY: jax.random.split(
                    jax.random.PRNGKey(seed), state.n)})
                du = np.asarray(op(s).internal_energy[:400] - s.internal_energy[:400])
                energies.append(float(np.sum(np.asarray(s.mass[:400]) * du)))
                heated.append(int(np.sum(du > 0)))
            budget = fb.energy_per_mass() * float(small[INITIAL_MASS][400])
            energies = np.asarray(energies)
            out["dvs12"] = {"seeds": seeds, "mean_over_budget": energies.mean() / budget,
                            "standard_error_over_budget":
                                energies.std() / math.sqrt(seeds) / budget,
                            "mean_heated": float(np.mean(heated))}
    return out


def sedov(n, dim=2):
    s = build("sedov", dim=dim, n=n, outputs=3,
              neighbours="all_pairs" if dim == 2 else "tree")
    model, state, u0 = with_supernova(s)
    g = s.state.n
    t0 = time.perf_counter()
    res = run(model, state, s.params, output_times=s.output_times)
    wall = time.perf_counter() - t0
    rows = []
    for st, f in res.outputs:
        gv = gas_view(st)
        m = measure(s, gv, type(f)(**{k: getattr(f, k)[:g] for k in f.__dataclass_fields__}))
        e = float(jnp.sum(gv.mass * (gv.internal_energy - u0
                                     + 0.5 * jnp.sum(gv.velocity**2, axis=1))))
        rows.append({"time": m["time"], "exact_radius": m["exact_radius"],
                     "shock_radius": m["shock"]["radius"],
                     "relative_error": m["shock"]["radius"] / m["exact_radius"] - 1,
                     "peak": m["shock"]["peak"], "front": m["shock"]["front"],
                     "energy": e})
    return {"n": n, "dim": dim, "steps": res.steps, "wall_s": wall, "outputs": rows}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sedov", type=int, nargs="*", default=[24, 32])
    ap.add_argument("--sedov-3d", type=int, nargs="*", default=[16, 24, 32])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    seeds = 10 if args.quick else 40
    result = {"conversion_rate": conversion_rate(seeds),
              "energy_budget": energy_budget(50 if args.quick else 200),
              "sedov_2d": [sedov(n) for n in args.sedov],
              "sedov_3d": [sedov(n, dim=3) for n in args.sedov_3d]}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "star_formation_feedback.json").write_text(json.dumps(result, indent=2))
    lines = ["# Star formation and supernova feedback (issue 16)", "",
             "Written by experiments/star_formation_feedback.py (CPU, machine shared with "
             "other jobs: wall times are indicative only).", "",
             "## Conversion rate (2000 particles, n_H = 100, epsilon = 0.01, t = 20 t_ff)", "",
             "| dt / t_ff | steps | seeds | mean fraction | expected | z | spread / binomial |",
             "|---|---|---|---|---|---|---|"]
    for r in result["conversion_rate"]:
        lines.append(f"| {r['dt_over_tff']} | {r['steps']} | {r['seeds']} | "
                     f"{r['mean_fraction']:.5f} | {r['expected_fraction']:.5f} | "
                     f"{r['z']:+.2f} | {r['spread_over_binomial']:.2f} |")
    eb = result["energy_budget"]
    lines += ["", "## Feedback energy budget (one star, 400 gas particles)", "",
              f"- float64: (sum m du - E) / E = {eb['float64']['relative_error']:.2e} "
              f"(eps {eb['float64']['eps']:.1e})",
              f"- float32: {eb['float32']['relative_error']:.2e} (eps {eb['float32']['eps']:.1e})",
              f"- DVS12 (Delta T = 10^7.5 K), {eb['dvs12']['seeds']} seeds: mean / E = "
              f"{eb['dvs12']['mean_over_budget']:.4f} +- "
              f"{eb['dvs12']['standard_error_over_budget']:.4f}, "
              f"{eb['dvs12']['mean_heated']:.2f} particles heated on average", "",
              "## One supernova in uniform gas vs Sedov-Taylor (no cooling)", "",
              "2D: all pairs; 3D: the tree search (the lattice n^3, the star at the centre).",
              "", "| dim | n | R exact | R / dx | R measured | error | energy / E | steps "
              "| wall s |", "|---|---|---|---|---|---|---|---|---|"]
    for case in result["sedov_2d"] + result["sedov_3d"]:
        for r in case["outputs"]:
            lines.append(f"| {case.get('dim', 2)} | {case['n']} | {r['exact_radius']:.3f} | "
                         f"{r['exact_radius'] * case['n']:.1f} | {r['shock_radius']:.4f} | "
                         f"{100 * r['relative_error']:+.1f} % | {r['energy']:.5f} | "
                         f"{case['steps']} | {case['wall_s']:.0f} |")
    lines += ["", "R / dx: the exact radius in lattice spacings. R = 0.1 is 2.4 (n = 24) / "
              "3.2 (n = 32) spacings: the blast is not resolved there; the 5 % criterion is "
              "tested at R = 0.2 and 0.3 with n = 32 in 2D (tests/test_feedback.py, slow). 3D: "
              "see the table (session 11: within 5 % at R = 0.2 and 0.3 from n = 32; the "
              "n = 32 run peaked at 16.3 GB RSS, 1926 s on one core: not a test here)."]
    (RESULTS / "star_formation_feedback.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
