"""GPU check (issues 6, 12): the unchanged code on whatever device JAX picks.

Runs the pair-engine benchmark (bench_engine: 3D lattice, Sedov, Evrard-like; float32 and
float64) in this process, checks that a jitted chunk of steps makes no host transfers
(`jax.transfer_guard("disallow")`), a short Evrard N = 4096 run, and `sedov --set n=64`
(262,144 particles) to the time where the exact shock radius is 0.3 with its measured
radius and peak density; with several devices visible, the strong- and weak-scaling sweep of
`dist_balance.scaling` (Sedov 3D, 1, 2, 4, ... devices). Writes
experiments/results/gpu_check.json (only from a real device run; `--quick` on a CPU writes
nothing under results/).

On a GPU:  JAX_PLATFORMS=cuda python experiments/gpu_check.py
On a CPU, for testing:  python experiments/gpu_check.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_engine  # noqa: E402
import bench_scaling  # noqa: E402
import dist_balance  # noqa: E402

RESULTS = bench_scaling.RESULTS


def no_transfer_check(n=1000, search="tree", dtype="float32", steps=4):
    """True when a compiled chunk runs under transfer_guard('disallow'), else the error."""
    from jaxsph.simulate import make_chunk
    model, state, params = bench_scaling.make_case("3d", n, search, dtype)
    nbrs = model.allocate(state)
    chunk = make_chunk(model, steps)
    t_target = jnp.asarray(1e30, state.time.dtype)
    compiled = chunk.lower(state, nbrs, params, t_target).compile()
    jax.block_until_ready(compiled(state, nbrs, params, t_target)[0].position)
    try:
        with jax.transfer_guard("disallow"):
            out = compiled(state, nbrs, params, t_target)
            jax.block_until_ready(out[0].position)
        return True
    except Exception as err:
        return f"{type(err).__name__}: {str(err)[:300]}"


def evrard_run(n, t_end, search="tree"):
    """Short Evrard run through the public API, or None without the scene."""
    from jaxsph import scenes
    scene = scenes.SCENES.get("evrard")
    if scene is None:   # written but not yet registered
        try:
            from jaxsph.scenes.evrard import SCENES as evrard_scenes
            scene = evrard_scenes["evrard"]
        except (ImportError, KeyError):
            return {"skipped": "jaxsph.scenes has no 'evrard' scene"}
    from jaxsph.simulate import run
    setup = scene.build(n=n, neighbours=search, t_end=t_end, dt_out=t_end)
    t0 = time.perf_counter()
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    jax.block_until_ready(result.final_state.position)
    wall = time.perf_counter() - t0
    return {"n": n, "t_end": t_end, "search": search, "steps": result.steps,
            "reallocations": result.reallocations, "wall_s_including_compile": wall,
            "final_time": float(result.final_state.time)}


def sedov_run(n):
    """`sedov --set n=N` through the public API: steps, wall time, measured shock radius and
    peak density at the last output (exact radius 0.3, peak density 4)."""
    from jaxsph.scenes import build
    from jaxsph.simulate import run
    setup = build("sedov", n=n)
    t0 = time.perf_counter()
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    jax.block_until_ready(result.final_state.position)
    out = {"n_per_side": n, "n": int(setup.state.n), "steps": result.steps,
           "wall_s_including_compile": time.perf_counter() - t0, "compiles": result.compiles,
           "reallocations": result.reallocations}
    from jaxsph.scenes import sedov
    state, fields = result.outputs[-1]
    m = sedov.measure(setup, state, fields)
    out.update(time=m["time"], exact_radius=m["exact_radius"],
               shock_radius=m["shock"]["radius"], peak_density=m["shock"]["peak_density"])
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (CPU test)")
    args = parser.parse_args(argv)
    device = jax.devices()[0]
    out = {"device": f"{device.platform}: {device.device_kind}", "quick": args.quick,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "jax": jax.__version__}
    sizes = [1000] if args.quick else [10**4, 10**5, 10**6]
    dtypes = ["float64"] if args.quick else ["float32", "float64"]
    cases = ["lattice"] if args.quick else ["lattice", "sedov", "evrard"]
    bench = []
    for case in cases:
        for n in sizes:
            for dtype in dtypes:
                t0 = time.perf_counter()
                try:
                    r = bench_engine.bench_one(case, n, dtype, steps=4 if args.quick else 16)
                except Exception as err:
                    r = dict(case=case, n=n, dtype=dtype,
                             error=f"{type(err).__name__}: {str(err)[:200]}")
                r["wall_s"] = time.perf_counter() - t0
                print(json.dumps(r), flush=True)
                bench.append(r)
    out["bench_engine"] = bench
    out["no_host_transfers_in_chunk"] = no_transfer_check()
    try:
        out["evrard"] = evrard_run(512 if args.quick else 4096, 0.05 if args.quick else 0.3)
    except Exception as err:
        out["evrard"] = {"error": f"{type(err).__name__}: {str(err)[:300]}"}
    print(json.dumps(out["evrard"]), flush=True)
    try:
        out["sedov"] = sedov_run(16 if args.quick else 64)
    except Exception as err:
        out["sedov"] = {"error": f"{type(err).__name__}: {str(err)[:300]}"}
    print(json.dumps(out["sedov"]), flush=True)
    if len(jax.devices()) > 1:      # issue 18: strong and weak scaling of Sedov 3D
        try:
            out["scaling"] = dist_balance.scaling(len(jax.devices()), 8 if args.quick else 64)
        except Exception as err:
            out["scaling"] = {"error": f"{type(err).__name__}: {str(err)[:300]}"}
    if device.platform != "cpu":
        os.makedirs(RESULTS, exist_ok=True)
        with open(os.path.join(RESULTS, "gpu_check.json"), "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
