"""Work balance and halo traffic of sharded runs (issue 18), and a scaling sweep on GPUs.

Balance mode (default; any machine): runs scenes with `jaxsph.distributed.run` on N host
devices (this script re-starts itself with XLA_FLAGS=--xla_force_host_platform_device_count)
and records, per chunk: owned particles per device (the particle updates of a step), local
rows (owned + halo received: the rows each device evaluates), candidate pairs of each
device's list, halo rows sent per device pair, and the bytes the halo all_to_all moves per
rate evaluation (every buffer slot, and the slots holding particles). RK2 makes two rate
evaluations per step. Writes experiments/results/dist_balance.{json,md}.

Scaling mode (`--scaling`, on a machine with several GPUs): strong scaling (fixed N,
1, 2, 4, ... devices) and weak scaling (N per device fixed) of Sedov 3D wall time per step.
Two CPU cores cannot measure scaling: run it where several accelerators are visible.

    taskset -c 1 python experiments/dist_balance.py            # balance, CPU
    JAX_PLATFORMS=cuda python experiments/dist_balance.py --scaling
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
CASES = {
    "sod": ("sod", {"switch": "none", "resolution": "400", "t_end": "0.01"}),
    "sod-equal-spacing": ("sod", {"switch": "none", "resolution": "200",
                                  "setup": "equal-spacing", "t_end": "0.01"}),
    "sedov3d": ("sedov", {"n": "12", "outputs": "1", "radius": "0.1"}),
    # direct-sum gravity sharded: each device gathers every device's positions and masses
    "evrard": ("evrard", {"n": "512", "t_end": "0.1"}),
}


def ratio(values):
    import numpy as np

    values = np.asarray(values, float)
    return float(values.max() / values.mean()) if values.size and values.mean() > 0 else None


def balance_case(name, devices):
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from jaxsph import distributed
    from jaxsph.scenes import get_scene

    scene_name, sets = CASES[name]
    scene = get_scene(scene_name)
    config = scene.resolve(sets)
    setup = scene.builder(config)
    t0 = time.perf_counter()
    res = distributed.run(setup.model, setup.state, setup.params,
                          output_times=setup.output_times, devices=devices, config=config)
    wall = time.perf_counter() - t0
    stats = res.shards
    rows = []
    for h in stats.history:
        rows.append({"time": h["time"], "owned_max_over_mean": ratio(h["owned_particles"]),
                     "local_rows_max_over_mean": ratio(h["local_rows"]),
                     "local_pairs_max_over_mean": ratio(h["local_pairs"]),
                     "halo_rows_received": [sum(col) for col in zip(*h["halo_sent"])],
                     "halo_capacity": h["halo"],
                     "bytes_per_step": 2 * h["bytes_per_evaluation"],
                     "useful_bytes_per_step": 2 * h["useful_bytes_per_evaluation"],
                     "owned_particles": h["owned_particles"], "local_rows": h["local_rows"],
                     "local_pairs": h["local_pairs"]})
    gather = 0
    if "gravity" in setup.params:      # all_gather of (position, mass) per rate evaluation
        item = np.dtype(setup.state.position.dtype).itemsize
        gather = devices * (devices - 1) * stats.owned * (setup.state.dim + 1) * item
    return {"case": name, "scene": scene_name, "set": sets, "n": int(setup.state.n),
            "devices": devices, "steps": res.steps, "reallocations": res.reallocations,
            "wall_s": wall, "gravity_gather_bytes_per_step": 2 * gather, "chunks": rows}


def scaling(max_devices, n_side):
    import jax

    from jaxsph import distributed
    from jaxsph.scenes import get_scene

    scene = get_scene("sedov")
    out = {"device": str(jax.devices()[0]), "strong": [], "weak": []}
    counts = [d for d in (1, 2, 4, 8, 16) if d <= max_devices]
    for kind in ("strong", "weak"):
        for d in counts:
            n = n_side if kind == "strong" else round(n_side * (d ** (1 / 3)))
            config = scene.resolve({"n": str(n), "outputs": "1", "radius": "0.1",
                                    "dtype": "float32"})
            setup = scene.builder(config)
            run = distributed.run if d > 1 else None
            t0 = time.perf_counter()
            if run is None:
                from jaxsph import simulate

                res = simulate.run(setup.model, setup.state, setup.params,
                                   output_times=setup.output_times)
            else:
                res = run(setup.model, setup.state, setup.params,
                          output_times=setup.output_times, devices=d, config=config)
            wall = time.perf_counter() - t0
            out[kind].append({"devices": d, "n": int(setup.state.n), "steps": res.steps,
                              "wall_s": wall, "compile_s": res.compile_s})
            print(kind, out[kind][-1], flush=True)
    return out


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--case", choices=tuple(CASES))
    parser.add_argument("--only", nargs="*", choices=tuple(CASES),
                        help="run these cases, keep the others' results from the json")
    parser.add_argument("--devices", type=int, nargs="+", default=[4, 8])
    parser.add_argument("--scaling", action="store_true")
    parser.add_argument("--n-side", type=int, default=64)
    args = parser.parse_args()
    if args.scaling:
        import jax

        result = scaling(len(jax.devices()), args.n_side)
        with open(os.path.join(RESULTS, "dist_scaling.json"), "w") as f:
            json.dump(result, f, indent=1)
        return
    if args.case:          # child process: one case, devices already set in XLA_FLAGS
        print("RESULT " + json.dumps([balance_case(args.case, d) for d in args.devices]))
        return
    results, path = [], os.path.join(RESULTS, "dist_balance.json")
    if args.only and os.path.exists(path):
        with open(path) as f:
            results = [r for r in json.load(f) if r["case"] not in args.only]
    for case in args.only or CASES:
        env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count="
               f"{max(args.devices)}", "PYTHONPATH": os.path.dirname(HERE)}
        proc = subprocess.run([sys.executable, __file__, "--case", case, "--devices",
                               *map(str, args.devices)], capture_output=True, text=True,
                              env=env)
        if proc.returncode:
            print(proc.stderr[-3000:])
            raise SystemExit(proc.returncode)
        line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
        results += json.loads(line[len("RESULT "):])
        print(case, "done", flush=True)
        with open(os.path.join(RESULTS, "dist_balance.json"), "w") as f:   # after each case
            json.dump(results, f, indent=1)
        write_md(results)


def write_md(results):
    lines = ["# Sharded runs: work balance and halo traffic (issue 18)", "",
             "`experiments/dist_balance.py`, CPU host devices "
             "(XLA_FLAGS=--xla_force_host_platform_device_count=8), shared 2-core machine, "
             "float64. Per chunk of 64 steps, the last chunk's values shown; the json has "
             "every chunk. Owned: particles per device (equal-count Morton segments); local "
             "rows: owned + halo received (every local row is evaluated); pairs: candidate "
             "pairs of each device's list. Bytes: the halo all_to_all per step (2 rate "
             "evaluations), every buffer slot vs the slots holding particles.", "",
             "| case | N | devices | steps | owned max/mean | local rows / owned (mean) | "
             "local rows max/mean | "
             "pairs max/mean | halo rows recv (max) | bytes/step (buffer) | "
             "bytes/step (particles) | reallocations |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        last = r["chunks"][-1]
        worst = dict(max=lambda key: max(c[key] for c in r["chunks"]))
        lines.append(
            f"| {r['case']} | {r['n']} | {r['devices']} | {r['steps']} | "
            f"{last['owned_max_over_mean']:.3f} | "
            f"{sum(last['local_rows']) / sum(last['owned_particles']):.2f} | "
            f"{last['local_rows_max_over_mean']:.3f} "
            f"(worst {worst['max']('local_rows_max_over_mean'):.3f}) | "
            f"{last['local_pairs_max_over_mean']:.3f} "
            f"(worst {worst['max']('local_pairs_max_over_mean'):.3f}) | "
            f"{max(last['halo_rows_received'])} | {last['bytes_per_step']:,} | "
            f"{last['useful_bytes_per_step']:,} | {r['reallocations']} |")
    grav = [r for r in results if r.get("gravity_gather_bytes_per_step")]
    if grav:
        lines += ["", "Direct-sum gravity (Term.long_range): every device all-gathers every "
                  "device's owned positions and masses at each rate evaluation; bytes per step "
                  "received across devices (2 evaluations): " + "; ".join(
                      f"{r['case']} on {r['devices']}: {r['gravity_gather_bytes_per_step']:,}"
                      for r in grav) + "."]
    lines += ["", "Halo depth is two search radii of the largest h (exact for the terms "
              "supported), so in small runs most particles are halo somewhere: local rows "
              "per device exceed the owned ones several times. See jaxsph/distributed.py.",
              "Notes: the machine is shared: only counts are reported here, no timings. "
              "Sedov 3D at n = 12: the halo reach (2 x 2.5 h = 0.42 of the unit box) covers "
              "the whole box from every domain, so every device evaluates all 1728 particles "
              "(local rows / owned = number of devices): no work is saved at this size; the "
              "halo depth (two radii, for exactness with the switches' velocity gradients) is "
              "the cost to cut next (one radius plus a second exchange of the halo's fields). "
              "Evrard at N = 512 likewise: every device holds the whole sphere as owned + halo "
              "for its SPH part (its gravity is split: N / n_dev targets each). Sod (equal "
              "mass): the device holding the sparse right state takes every particle as halo "
              "(its h is 8x larger); equal spacing: 1.01. Segments are cut by equal particle "
              "count, not weighted by pairs.", ""]
    with open(os.path.join(RESULTS, "dist_balance.md"), "w") as f:
        f.write("\n".join(lines))


if __name__ == "__main__":
    main()
