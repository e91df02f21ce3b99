"""Row-wise dot products on XLA:CPU: `jnp.sum(a * b, axis=-1)` against the written-out
`jaxsph.arrays.dot` (a_0 b_0 + a_1 b_1 + a_2 b_2) on [P, 3] pair arrays, and what the
change made of the default 3D step.

1. Micro: r = sqrt(sum dx^2) and a dot product over P = 2^20 rows, float64 and float32,
   one process, CPU time of the fastest of 7 runs (ns per row).
2. Step (with --old DIR --new DIR: two checkouts, before and after the change):
   experiments/bench_engine.py's cases (lattice, evrard: 4096 particles; sod: 1024), each
   in its own process pinned to `--core`, alternating old/new `--repeats` times;
   us per particle per step.

Writes experiments/results/row_reductions.{json,md}.
3. With --flag-check: the current code's lattice chunk with XLA:CPU's YNNPACK fusions on
   and off (XLA_FLAGS=--xla_cpu_experimental_ynn_fusion_type=), alternating.

Usage: python experiments/row_reductions.py [--old DIR --new DIR] [--core 1] [--repeats 3]
       python experiments/row_reductions.py --flag-check [--core 1]   (keeps the rest)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")


def micro():
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxsph.arrays import dot, norm2

    rows = []
    P = 1 << 20
    for dtype in ("float64", "float32"):
        a = jax.random.normal(jax.random.PRNGKey(0), (P, 3), dtype)
        b = jax.random.normal(jax.random.PRNGKey(1), (P, 3), dtype)
        cases = {
            "norm: sqrt(jnp.sum(a * a, axis=-1))": lambda a, b: jnp.sqrt(jnp.sum(a * a, axis=-1)),
            "norm: sqrt(arrays.norm2(a))": lambda a, b: jnp.sqrt(norm2(a)),
            "dot: jnp.sum(a * b, axis=-1)": lambda a, b: jnp.sum(a * b, axis=-1),
            "dot: arrays.dot(a, b)": lambda a, b: dot(a, b),
        }
        for name, fn in cases.items():
            f = jax.jit(fn)
            jax.block_until_ready(f(a, b))
            best = float("inf")
            for _ in range(7):
                t0 = time.process_time()
                jax.block_until_ready(f(a, b))
                best = min(best, time.process_time() - t0)
            rows.append(dict(dtype=dtype, op=name, ns_per_row=best * 1e9 / P))
    return rows


def step(old, new, core, repeats):
    sys.path.insert(0, HERE)
    from bench_engine import run_case
    rows = []
    for rep in range(repeats):
        for label, tree in (("old", old), ("new", new)):
            for case in ("lattice", "evrard", "sod"):
                n = 1024 if case == "sod" else 4096
                r = run_case(case, n, "float64", 8, tree, core, 1800)
                rows.append(dict(label=label, repeat=rep, case=case, n=r.get("n", n),
                                 us=r.get("step_per_particle_us"), error=r.get("error")))
                print(rows[-1], flush=True)
    return rows


CHUNK = """
import sys
sys.path.insert(0, {here!r})
import jax
jax.config.update("jax_enable_x64", True)
from bench_engine import make_case, settled, chunk_cost
model, state, params = make_case("lattice", 4096, "float64")
state = settled(model, state, params)
print("US", chunk_cost(model, state, model.allocate(state), params, 8)[1])
"""


def flag_check(core, repeats):
    """The current code's lattice chunk (bench_engine.chunk_cost) with XLA:CPU's YNNPACK
    fusions on (default) and off, fresh processes on one core, alternating."""
    import subprocess
    runs = {"default_us": [], "ynn_fusions_off_us": []}
    for _ in range(repeats):
        for key, flags in (("default_us", ""),
                           ("ynn_fusions_off_us", "--xla_cpu_experimental_ynn_fusion_type=")):
            env = dict(os.environ, XLA_FLAGS=flags)
            proc = subprocess.run(["taskset", "-c", str(core), sys.executable, "-c",
                                   CHUNK.format(here=HERE)], env=env, capture_output=True,
                                  text=True)
            us = [float(x.split()[1]) for x in proc.stdout.splitlines() if x.startswith("US")]
            runs[key].append(us[0] if us else float("nan"))
            print(key, runs[key][-1], flush=True)
    return dict(what="lattice 4096, one compiled 8-step chunk (bench_engine.chunk_cost: CPU, "
                "fastest of 5), fresh processes on one core, alternating", **runs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--old")
    ap.add_argument("--new")
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--note", default="", help="machine state, written into the table's header")
    ap.add_argument("--render", action="store_true", help="rewrite the .md from the .json")
    ap.add_argument("--flag-check", action="store_true",
                    help="only (re)measure the step with the YNNPACK fusions on and off")
    args = ap.parse_args()
    path = os.path.join(RESULTS, "row_reductions.json")
    if args.render or args.flag_check:
        with open(path) as f:
            out = json.load(f)
        if args.flag_check:
            out["flag_check"] = flag_check(args.core, 2)
            with open(path, "w") as f:
                json.dump(out, f, indent=1)
    else:
        out = dict(micro=micro(), note=args.note,
                   step=step(args.old, args.new, args.core, args.repeats)
                   if args.old and args.new else [])
        with open(path, "w") as f:
            json.dump(out, f, indent=1)
    write_md(out)


def write_md(out):
    lines = ["# Row-wise dot products on XLA:CPU (experiments/row_reductions.py)", "",
             "jaxlib " + __import__("jaxlib").__version__ + "; one process, CPU time, "
             "fastest of 7, P = 2^20 rows of 3 components.", "",
             "| dtype | op | ns / row |", "|---|---|---|"]
    lines += [f"| {r['dtype']} | `{r['op']}` | {r['ns_per_row']:.2f} |" for r in out["micro"]]
    if out["step"]:
        lines += ["", "Default step before (old) and after (new) the change, us per particle "
                  "per step (bench_engine.py cases, one process each, pinned core, old and new "
                  "alternating; a repeat's ratio pairs runs minutes apart). "
                  + out.get("note", ""), "",
                  "| case | n | old, by repeat | new, by repeat | new / old, by repeat |",
                  "|---|---|---|---|---|"]
        for case in ("lattice", "evrard", "sod"):
            runs = {lab: {r["repeat"]: r["us"] for r in out["step"]
                          if r["case"] == case and r["label"] == lab and r["us"]}
                    for lab in ("old", "new")}
            reps = sorted(set(runs["old"]) & set(runs["new"]))
            if reps:
                n = next(r["n"] for r in out["step"] if r["case"] == case)
                old = ", ".join(f"{runs['old'][k]:.1f}" for k in reps)
                new = ", ".join(f"{runs['new'][k]:.1f}" for k in reps)
                ratio = ", ".join(f"{runs['new'][k] / runs['old'][k]:.2f}" for k in reps)
                lines.append(f"| {case} | {n} | {old} | {new} | {ratio} |")
    flag = out.get("flag_check")
    if flag:
        lines += ["", "With the written-out dots in place, turning XLA:CPU's YNNPACK fusions off "
                  "for the whole process (`XLA_FLAGS=--xla_cpu_experimental_ynn_fusion_type=`) "
                  "gave no consistent change in the step: " + flag["what"] + ": default "
                  + ", ".join(f"{x:.1f}" for x in flag["default_us"]) + " us per particle per "
                  "step, fusions off " + ", ".join(f"{x:.1f}" for x in flag["ynn_fusions_off_us"])
                  + ". jaxsph does not set the flag: XLA aborts on a flag it does not know, "
                  "and a later jaxlib may drop this one."]
    with open(os.path.join(RESULTS, "row_reductions.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
