"""The multi-dimensional suite (issues 12, 14): Sedov, Gresho and Noh at the sizes this
2-core machine affords, each scene's own `report` (JSON + figure) plus one summary table.

    python experiments/suite.py [--only sedov,gresho,noh,sedov3d,sedov3d_mach,noh_t2,noh3d_t2] [--quick]

Writes experiments/results/suite.json and suite_<case>/ (the scene reports). suite.md is
written by hand from suite.json with the published comparison values and their sources.
Public API only (scenes registry, simulate.run, Setup.report).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxsph import simulate  # noqa: E402
from jaxsph.scenes import build  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")

CASES = {
    "sedov": [("sedov_2d_n32", dict(dim=2, n=32)),
              ("sedov_2d_n24_allpairs", dict(dim=2, n=24, neighbours="all_pairs"))],
    "gresho": [("gresho_n32", dict(n=32, t_end=1.0, outputs="0.2,0.5", neighbours="all_pairs"))],
    "noh": [("noh_2d_n32", dict(dim=2, n=32, neighbours="all_pairs"))],
    "sedov3d": [("sedov_3d_n16", dict(dim=3, n=16))],
    # issue 14's extreme: Mach ~ 1e4 at R = 0.3 (P0 = 1e-10)
    "sedov3d_mach": [("sedov_3d_n16_p1e-10", dict(dim=3, n=16, p0=1e-10))],
    # issue 14's extreme: Noh to t = 2 (gas out to R = 3 so the inflow lasts), spacing 1/16
    "noh_t2": [("noh_2d_r3_t2", dict(dim=2, radius=3.0, n=96, t_end=2.0, outputs=4))],
    # the same in 3D, gas out to R = 2.5 (the inflow from there arrives at t = 2.5), 1/6
    "noh3d_t2": [("noh_3d_r2.5_t2", dict(dim=3, radius=2.5, n=30, t_end=2.0, outputs=4))],
}
QUICK = {
    "sedov": [("sedov_2d_n16", dict(dim=2, n=16, neighbours="all_pairs"))],
    "gresho": [("gresho_n16", dict(n=16, t_end=0.2, outputs="0.1", neighbours="all_pairs"))],
    "noh": [("noh_2d_n16", dict(dim=2, n=16, t_end=0.3, neighbours="all_pairs"))],
}


def run_case(name, overrides, scene):
    setup = build(scene, **overrides)
    start = time.perf_counter()
    result = simulate.run(setup.model, setup.state, setup.params,
                          output_times=setup.output_times)
    wall = time.perf_counter() - start
    out = os.path.join(RESULTS, f"suite_{name}")
    os.makedirs(out, exist_ok=True)
    report = setup.report(result.outputs, out, plot=True)
    last = result.outputs[-1][0]
    u = np.asarray(last.internal_energy)
    return {"case": name, "scene": scene, "overrides": overrides, "n_particles": setup.state.n,
            "steps": result.steps, "wall_s": wall, "outputs": report["outputs"],
            "min_internal_energy": float(u.min()),
            "finite": bool(np.all(np.isfinite(u)) and np.all(np.isfinite(np.asarray(last.position))))}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--only", default="sedov,gresho,noh")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    table = QUICK if args.quick else CASES
    rows = []
    for group in args.only.split(","):
        scene = {"sedov3d": "sedov", "sedov3d_mach": "sedov", "noh_t2": "noh",
                 "noh3d_t2": "noh"}.get(group, group)
        for name, overrides in table[group]:
            print(f"== {name}", flush=True)
            rows.append(run_case(name, overrides, scene))
    path = os.path.join(RESULTS, "suite_quick.json" if args.quick else "suite.json")
    old = []
    if os.path.exists(path):               # keep the cases of earlier invocations
        with open(path) as f:
            old = [r for r in json.load(f)["runs"] if r["case"] not in {x["case"] for x in rows}]
    with open(path, "w") as f:
        json.dump({"machine": "2 shared CPU cores, float64", "runs": old + rows}, f, indent=2)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
