"""Compile time against step time under XLA CPU flags (results/compile_flags.md).

Each measurement is a fresh process (XLA reads XLA_FLAGS once, when it starts) pinned to one
core: the bench_engine 3D lattice (default hydro physics) settles for 4 steps, then one chunk
of `--steps` RK2 steps is compiled ahead of time and run 5 times; printed: the compile's CPU
seconds and the fastest run's CPU microseconds per particle per step. The settings alternate
(A, B, A, B; jaxsph's own XLA options off on both sides) so that a drift of the shared machine shows as disagreement between repeats.

Usage: python experiments/compile_flags.py [--flags "--xla_cpu_use_fusion_emitters=false"]
       [--case lattice] [--n 4096] [--steps 4] [--core 1] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def measure(case: str, n: int, steps: int) -> None:
    sys.path.insert(0, HERE)
    import jax
    jax.config.update("jax_enable_x64", True)
    from bench_engine import chunk_cost, make_case, settled

    model, state, params = make_case(case, n, "float64")
    state = settled(model, state, params)
    compile_s, step_us, out = chunk_cost(model, state, model.allocate(state), params, steps)
    print(f"compile_cpu_s {compile_s:.2f} step_us {step_us:.2f} steps_taken {int(out[2])}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flags", default="--xla_cpu_use_fusion_emitters=false")
    ap.add_argument("--case", default="lattice")
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        measure(args.case, args.n, args.steps)
        return
    for _ in range(args.repeats):
        for flags in ("", args.flags):
            # JAXSPH_XLA_FLAGS=off: jaxsph adds none of its own (jaxsph.xla_options), so
            # each side runs with exactly the flags named
            env = dict(os.environ, XLA_FLAGS=flags, JAXSPH_XLA_FLAGS="off")
            cmd = ["taskset", "-c", str(args.core), sys.executable, os.path.abspath(__file__),
                   "--one", "--case", args.case, "--n", str(args.n), "--steps", str(args.steps)]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            print(f"[{flags or 'default'}] {args.case} {args.n}: {out.stdout.strip()}", flush=True)


if __name__ == "__main__":
    main()
