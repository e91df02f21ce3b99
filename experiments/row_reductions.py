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
Usage: python experiments/row_reductions.py [--old DIR --new DIR] [--core 1] [--repeats 3]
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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--old")
    ap.add_argument("--new")
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--note", default="", help="machine state, written into the table's header")
    ap.add_argument("--render", action="store_true", help="rewrite the .md from the .json")
    args = ap.parse_args()
    path = os.path.join(RESULTS, "row_reductions.json")
    if args.render:
        with open(path) as f:
            out = json.load(f)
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
    with open(os.path.join(RESULTS, "row_reductions.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
