"""Cost of one individual-time-step sub-step with few active particles (issue 17): direct
gravity summed at the active targets only (`timesteps.long_range_at`, the default) against
the full O(N^2) sum whose active rows are kept (the previous code path, forced here by
splitting nothing off).

The Evrard sphere (variable h, tree search, direct gravity) at N particles; a random active
set of `fraction` N particles; one `timesteps.evaluate_active` (density stage and terms over
the active rows in the smallest capacity class that holds them) jitted, the minimum of
`repeats` timed calls after compilation. Both paths give the same rates at the active rows
(to 1e-14, tests/test_timesteps.py); the ratio is the sub-step cost ratio.

Writes experiments/results/active_gravity.{json,md}.
  taskset -c 1 python experiments/active_gravity.py [--n 1024 4096] [--fractions 0.01 0.05 0.2]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from unittest import mock

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph import simulate, timesteps  # noqa: E402
from jaxsph.scenes import build  # noqa: E402
from jaxsph.state import Rates  # noqa: E402

RESULTS = os.path.join(os.path.dirname(__file__), "results")


def timed(fn, args, repeats):
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def measure(n, fraction, repeats):
    s = build("evrard", n=n)
    model, state, params = s.model, s.state, s.params
    nbrs = model.allocate(state)
    fields, _ = simulate.make_fields(model)(state, nbrs, params)
    rates0 = Rates(jnp.zeros_like(state.position), jnp.zeros_like(state.mass), {})
    rng = np.random.default_rng(0)
    active = jnp.asarray(rng.uniform(size=state.n) < fraction)

    def make():
        def step(state, nbrs, active):
            r, _, _, _, _, choice, _, _ = timesteps.evaluate_active(
                model, state, nbrs, params, active, fields, rates0,
                lambda pairs, near, dt, f: dt)
            return r.acceleration, choice
        return jax.jit(step)

    t_new = timed(make(), (state, nbrs, active), repeats)
    with mock.patch.object(timesteps, "split_long_range",
                           lambda model, state, params: (model.term, ())):
        t_old = timed(make(), (state, nbrs, active), repeats)
    classes = timesteps.capacity_classes(state.n, nbrs.capacity)
    choice = int(make()(state, nbrs, active)[1])
    return {"n": state.n, "fraction": fraction, "active": int(jnp.sum(active)),
            "classes": classes, "class": list(classes[choice]), "full_sum_s": t_old, "active_only_s": t_new,
            "ratio": t_old / t_new}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="*", default=[1024, 4096])
    ap.add_argument("--fractions", type=float, nargs="*", default=[0.01, 0.05, 0.2])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rows = [measure(n, f, args.repeats) for n in args.n for f in args.fractions]
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, "active_gravity.json"), "w") as fh:
        json.dump(rows, fh, indent=2)
    lines = ["# One sub-step with few active particles: gravity at the active targets only "
             "(issue 17)", "",
             "`experiments/active_gravity.py`: Evrard sphere, variable h, tree search, direct "
             "gravity; one `timesteps.evaluate_active` on a random active set, minimum of "
             f"{args.repeats} timed calls after compilation, one pinned core of the shared "
             "machine, float64. Full sum: the previous path (gravity at every target, the "
             "active rows kept); active only: `timesteps.long_range_at` (the default now).", "",
             "| N | active | capacity class (A) | full sum ms | active only ms | ratio |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        cls = r["class"][0]
        lines.append(f"| {r['n']} | {r['active']} | {cls} | {1e3 * r['full_sum_s']:.1f} | "
                     f"{1e3 * r['active_only_s']:.1f} | {r['ratio']:.2f} |")
    with open(os.path.join(RESULTS, "active_gravity.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
