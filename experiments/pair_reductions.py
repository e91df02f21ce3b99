"""Cost of pair reductions on XLA's CPU backend: separate segment sums against one stacked
sum (`Pairs.sums`), alone and inside the hydro term (grad-h form, 16^3 lattice, float64).

Each variant is jitted once; the timings alternate between variants and report the minimum
CPU time (time.process_time) of `--reps` calls, so other jobs on a shared machine inflate
them less than wall time would. Writes experiments/results/pair_reductions.{md,json}.
Usage: taskset -c 1 python experiments/pair_reductions.py [--reps 7]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def timed(fns, args, reps):
    import jax
    for f in fns.values():
        jax.block_until_ready(f(*args))
    best = {k: float("inf") for k in fns}
    for _ in range(reps):
        for k, f in fns.items():
            t0 = time.process_time()
            jax.block_until_ready(f(*args))
            best[k] = min(best[k], time.process_time() - t0)
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_engine import make_case

    from jaxsph import model as M
    from jaxsph.physics.common import relative_velocity, symmetric_grad_w
    from jaxsph.physics.hydro import hydro
    from jaxsph.state import Rates

    model, state, params = make_case("lattice", 4096, "float64")
    nbrs = model.allocate(state)
    fields, pairs, _ = jax.jit(lambda s, nb: M.gas_stage(model, s, nb, params))(state, nbrs)
    n, P = state.n, pairs.i.shape[0]
    rows = []

    # 1. Segment sums alone over the force pairs' indices.
    v = jnp.asarray(np.random.default_rng(0).random((P, 12)))
    seg = lambda x: jax.ops.segment_sum(x, pairs.i, num_segments=n,   # noqa: E731
                                        indices_are_sorted=True)
    fns = {"12 sums of [P]": jax.jit(lambda x: [seg(x[:, k]) for k in range(12)]),
           "4 sums of [P, 3]": jax.jit(lambda x: [seg(x[:, 3 * k:3 * k + 3]) for k in range(4)]),
           "1 sum of [P, 12]": jax.jit(seg),
           "1 sum of [P]": jax.jit(lambda x: seg(x[:, 0]))}
    for k, t in timed(fns, (v,), args.reps).items():
        rows.append(dict(what="segment sums", variant=k, slots=P, ms=1e3 * t))

    # 2. The hydro term (grad-h): two separate sums (the form before Pairs.sums) vs one.
    kernel = model.kernel

    def separate(state, fields, pairs):
        h = fields.smoothing_length
        grad_i = symmetric_grad_w(kernel, pairs, h, False)
        grad_j = kernel.grad_w(pairs.dx, pairs.r, pairs.at_j(h))
        a = fields.pressure / (fields.omega * fields.density**2)
        m_j = pairs.at_j(state.mass)
        acc = -pairs.sum(m_j[:, None] * (pairs.at_i(a)[:, None] * grad_i
                                          + pairs.at_j(a)[:, None] * grad_j))
        v_ij = relative_velocity(state.velocity, pairs)
        du = a * pairs.sum(m_j * jnp.sum(v_ij * grad_i, axis=-1))
        return Rates(acc, du, {})

    term = hydro(kernel, grad_h=True)
    fns = {"hydro, 2 separate sums": jax.jit(separate),
           "hydro, Pairs.sums": jax.jit(lambda s, f, p: term.rates(s, f, p, params))}
    a, b = (f(state, fields, pairs) for f in fns.values())
    same = bool(jnp.all(a.acceleration == b.acceleration) & jnp.all(a.energy_rate == b.energy_rate))
    for k, t in timed(fns, (state, fields, pairs), args.reps).items():
        rows.append(dict(what="hydro term", variant=k, slots=P, ms=1e3 * t,
                         us_per_particle=1e6 * t / n, bit_identical=same))

    with open(os.path.join(RESULTS, "pair_reductions.json"), "w") as f:
        json.dump(rows, f, indent=1)
    lines = ["| what | variant | slots | CPU ms (min) |", "|---|---|---|---|"]
    lines += [f"| {r['what']} | {r['variant']} | {r['slots']} | {r['ms']:.2f} |" for r in rows]
    with open(os.path.join(RESULTS, "pair_reductions.md"), "w") as f:
        f.write("# Pair reductions on XLA CPU (experiments/pair_reductions.py)\n\n"
                f"16^3 lattice (n = {n}), force pairs of the default hydro physics, float64, "
                f"one pinned core of a machine shared with other jobs; minimum CPU time of "
                f"{args.reps} alternating calls. The two hydro forms give the same rates bit "
                f"for bit: {same}.\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
