"""Sod shock tube side by side with PySPH (issue 6): wall time to t = 0.15 and L1(rho).

PySPH (PyPI `pysph`, an optional benchmark extra, never a runtime dependency) runs its own
example `pysph.examples.gas_dynamics.sod_shocktube` (640 + 80 = 720 particles on
[-0.5, 0.5], equal mass, h = 1.2 dx_right, fixed dt = 1e-4, mirror walls) with its own
schemes in a subprocess of its virtual environment (default /work/venv-pysph, or
--pysph-python). jaxsph runs its `sod` scene to t = 0.15: resolution 1280 gives the same
particle spacing (720 particles in |x| < 0.5 of its periodic [-1, 1) tube, 1440 in all);
resolution 640 gives 720 particles in all (twice the spacing). L1(rho) of both against the
exact Riemann solution (jaxsph.exact.riemann), volume-weighted, on |x| < 0.4 (clear of
PySPH's walls and of jaxsph's second interface). Wall times include compilation
(PySPH: Cython code generation and build, cold or cached as reported; jaxsph: jit).

Writes experiments/results/bench_pysph.{json,md}.
Usage: python experiments/bench_pysph.py [--schemes adke,gsph,...] [--resolutions 1280,640]
       [--smoothing fixed,variable] [--cold] [--skip-pysph] [--stem NAME]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
T_END = 0.15
REGION = (-0.4, 0.4)
SCHEMES = ("adke", "gsph", "crk", "mpm", "tsph", "psph", "magma2")

_PYSPH_READ = """
import json, sys
from pysph.solver.utils import get_files, load
files = get_files(sys.argv[1])
data = load(files[-1])
pa = data["arrays"]["fluid"]
print("PYSPH_JSON" + json.dumps({"t": float(data["solver_data"]["t"]),
      "x": pa.x.tolist(), "rho": pa.rho.tolist(), "m": pa.m.tolist()}))
"""


def exact_density(x, t):
    from jaxsph.exact.riemann import RiemannState, sample
    out = sample(np.asarray(x, float), t, left=RiemannState(1.0, 0.0, 1.0),
                 right=RiemannState(0.125, 0.0, 0.1), gamma=1.4)
    return np.asarray(out["density"])


def l1_density(x, rho, m, t, region=REGION):
    """Volume-weighted (V = m / rho) mean |rho - rho_exact| over region."""
    x, rho, m = map(np.asarray, (x, rho, m))
    inside = (x > region[0]) & (x < region[1])
    w = (m / rho)[inside]
    return float(np.sum(w * np.abs(rho[inside] - exact_density(x[inside], t))) / np.sum(w))


def run_pysph(python, scheme, workdir, timeout, cold):
    """One PySPH Sod run in a subprocess; its wall time and L1(rho) at its final time."""
    out_dir = os.path.join(workdir, f"pysph_{scheme}")
    env = dict(os.environ)
    if cold:   # a fresh HOME makes PySPH regenerate and rebuild its Cython extension
        env["HOME"] = os.path.join(workdir, f"home_{scheme}")
        os.makedirs(env["HOME"], exist_ok=True)
    cmd = [python, "-m", "pysph.examples.gas_dynamics.sod_shocktube", "--scheme", scheme,
           "-d", out_dir, "--pfreq", "1000000", "--tf", str(T_END)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"scheme": scheme, "error": proc.stderr[-800:], "wall_s": wall}
    read = subprocess.run([python, "-c", _PYSPH_READ, out_dir], env=env, capture_output=True,
                          text=True, timeout=120)
    line = next((s for s in read.stdout.splitlines() if s.startswith("PYSPH_JSON")), None)
    if line is None:
        return {"scheme": scheme, "error": "no output: " + read.stderr[-800:], "wall_s": wall}
    data = json.loads(line[len("PYSPH_JSON"):])
    return {"scheme": scheme, "wall_s": wall, "cold_cache": cold, "t": data["t"],
            "n": len(data["x"]), "l1_density": l1_density(data["x"], data["rho"], data["m"],
                                                          data["t"])}


def run_jaxsph(resolution, dtype="float64", smoothing="fixed"):
    """jaxsph's sod scene to t = 0.15 in this process; wall time includes compilation."""
    import jax
    jax.config.update("jax_enable_x64", True)
    from jaxsph.scenes import build
    from jaxsph.simulate import run
    t0 = time.perf_counter()
    setup = build("sod", resolution=resolution, t_end=T_END, dtype=dtype, smoothing=smoothing)
    result = run(setup.model, setup.state, setup.params, output_times=setup.output_times)
    state, fields = result.outputs[-1]
    jax.block_until_ready(state.position)
    wall = time.perf_counter() - t0
    x = np.asarray(state.position[:, 0])
    return {"code": "jaxsph", "resolution": resolution, "smoothing": smoothing, "dtype": dtype,
            "n": int(state.n), "n_region": int(np.sum(np.abs(x) < 0.5)), "wall_s": wall,
            "steps": result.steps, "t": float(state.time),
            "l1_density": l1_density(x, np.asarray(fields.density), np.asarray(state.mass),
                                     float(state.time))}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pysph-python", default="/work/venv-pysph/bin/python")
    parser.add_argument("--schemes", default="adke,gsph,mpm,crk,tsph,magma2")
    parser.add_argument("--resolutions", default="1280,640")
    parser.add_argument("--smoothing", default="fixed",
                        help="jaxsph smoothing: fixed, variable or fixed,variable")
    parser.add_argument("--stem", default="bench_pysph", help="output file stem")
    parser.add_argument("--cold", action="store_true", help="PySPH with an empty Cython cache")
    parser.add_argument("--timeout", type=float, default=1800.0)
    parser.add_argument("--skip-pysph", action="store_true")
    args = parser.parse_args(argv)
    schemes = [s for s in args.schemes.split(",") if s]
    smoothings = [s for s in args.smoothing.split(",") if s]
    if any(s not in ("fixed", "variable") for s in smoothings):
        parser.error(f"--smoothing must list fixed and/or variable, got {args.smoothing!r}")
    bad = [s for s in schemes if s not in SCHEMES]
    if bad:
        parser.error(f"unknown PySPH schemes {bad}; valid: {', '.join(SCHEMES)}")
    out = {"t_end": T_END, "region": REGION,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "load_average": os.getloadavg(), "jaxsph": [], "pysph": []}
    for smoothing in smoothings:
        for res in [int(r) for r in args.resolutions.split(",") if r]:
            try:
                r = run_jaxsph(res, smoothing=smoothing)
            except Exception as err:
                r = {"code": "jaxsph", "resolution": res, "smoothing": smoothing,
                     "error": f"{type(err).__name__}: {err}"}
            print(json.dumps(r), flush=True)
            out["jaxsph"].append(r)
    if not args.skip_pysph:
        if not os.path.exists(args.pysph_python):
            out["pysph_status"] = f"not installed: {args.pysph_python} missing"
        else:
            with tempfile.TemporaryDirectory() as workdir:
                for scheme in schemes:
                    try:
                        r = run_pysph(args.pysph_python, scheme, workdir, args.timeout,
                                      args.cold)
                    except subprocess.TimeoutExpired:
                        r = {"scheme": scheme, "error": f"timeout after {args.timeout} s"}
                    print(json.dumps(r), flush=True)
                    out["pysph"].append(r)
    # speed ratios at equal spacing: PySPH wall / jaxsph wall, with both errors
    ref = next((r for r in out["jaxsph"] if r.get("resolution") == 1280 and "error" not in r
                and r.get("smoothing") == smoothings[0]), None)
    if ref:
        for r in out["pysph"]:
            if "error" not in r:
                r["speed_ratio_vs_jaxsph_1280"] = r["wall_s"] / ref["wall_s"]
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, args.stem + ".json"), "w") as f:
        json.dump(out, f, indent=1)
    lines = [f"# Sod to t = {T_END}: jaxsph vs PySPH ({out['date']}, load {out['load_average']})",
             "", f"L1(rho) volume-weighted on {REGION}; wall time includes compilation.", "",
             "| code | scheme / set-up | n | wall [s] | L1(rho) | PySPH wall / jaxsph wall |",
             "|---|---|---|---|---|---|"]
    for r in out["jaxsph"]:
        if "error" in r:
            lines.append(f"| jaxsph | resolution {r['resolution']} | - | - | - | {r['error']} |")
        else:
            lines.append(f"| jaxsph | {r['smoothing']} h, resolution {r['resolution']} "
                         f"({r['n_region']} in abs(x) < 0.5) | {r['n']} | {r['wall_s']:.1f} | "
                         f"{r['l1_density']:.4f} | |")
    for r in out["pysph"]:
        if "error" in r:
            lines.append(f"| PySPH | {r['scheme']} | - | - | - | error |")
        else:
            ratio = r.get("speed_ratio_vs_jaxsph_1280")
            lines.append(f"| PySPH | {r['scheme']} | {r['n']} | {r['wall_s']:.1f} | "
                         f"{r['l1_density']:.4f} | {'' if ratio is None else f'{ratio:.2f}'} |")
    if "pysph_status" in out:
        lines.append(f"\nPySPH: {out['pysph_status']}")
    with open(os.path.join(RESULTS, args.stem + ".md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
