"""Where a default step's time goes: one compiled chunk of RK2 steps traced with the JAX
profiler, every XLA thunk's time attributed to the engine stage it belongs to.

The stages are named scopes put around the pieces of `model.evaluate` for this run only
(the library is not changed): SELECT (compaction of the candidates into the gather and
force subsets, `Pairs.select`), MAKEPAIRS (pair geometry from the candidate list), FIELDS
(the density stage: the variable-h solve and the EOS), RATES (the composed terms' rates),
MAXDT (the terms' dt limits); thunks in no scope are the neighbour-list update (the tree
rebuild when the list is stale) and the integrator. Times are the profiler's per-thunk
durations summed over the chunk, shown as fractions (the trace itself slows the run; the
untraced chunk's CPU time is printed for scale).

GRAVITY: the direct softened sum (`physics.gravity.accelerations`), wherever a term calls it.
Case `evrard-scene`: the Evrard scene itself (`build_evrard(n)`: switch none, alpha = 1,
direct gravity, tree search) run to `--t-start` first, then profiled from there.

Usage: taskset -c 1 python experiments/profile_step.py [--case lattice] [--n 4096] [--steps 8]
       [--t-start 0.8]   (evrard-scene only)
Writes experiments/results/profile_step_<case>.{json,md} (evrard-scene: ..._t<T>).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import functools
import glob
import gzip
import json
import os
import re
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
STAGES = ("SELECT", "MAKEPAIRS", "FIELDS", "RATES", "MAXDT", "GRAVITY")


def scoped(name, fn):
    import jax

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with jax.named_scope(name):
            return fn(*args, **kwargs)
    return wrapper


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="lattice")
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--t-start", type=float, default=0.8)
    args = ap.parse_args()
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    sys.path.insert(0, HERE)
    from bench_engine import make_case, settled

    from jaxsph import model as model_module
    from jaxsph import state as state_module
    from jaxsph.physics import gravity as gravity_module
    from jaxsph.simulate import make_chunk

    gravity_module.accelerations = scoped("GRAVITY", gravity_module.accelerations)
    if args.case == "evrard-scene":
        from jaxsph.scenes.evrard import build_evrard
        from jaxsph.simulate import run

        setup = build_evrard(n=args.n)
        model, params = setup.model, setup.params
        state = run(model, setup.state, params, output_times=[args.t_start],
                    max_reallocations=400).final_state
    else:
        model, state, params = make_case(args.case, args.n, "float64")
        state = settled(model, state, params)
    model_module.make_pairs = scoped("MAKEPAIRS", model_module.make_pairs)
    state_module.Pairs.select = scoped("SELECT", state_module.Pairs.select)
    term = model.term._replace(rates=scoped("RATES", model.term.rates),
                               max_dt=scoped("MAXDT", model.term.max_dt))
    model = dataclasses.replace(model, fields_fn=scoped("FIELDS", model.fields_fn), term=term)
    nbrs = model.allocate(state)
    t_target = jnp.asarray(1e30, state.time.dtype)
    compiled = make_chunk(model, args.steps).lower(state, nbrs, params, t_target).compile()
    op_names = {}
    for line in compiled.as_text().splitlines():
        m = re.match(r"\s*(?:ROOT )?%(\S+) = .*?metadata=\{op_name=\"([^\"]+)\"", line)
        if m:
            op_names[m.group(1)] = m.group(2)
    out = compiled(state, nbrs, params, t_target)
    jax.block_until_ready(out[0].position)
    t0 = time.process_time()
    out = compiled(out[0], out[1], params, t_target)
    jax.block_until_ready(out[0].position)
    cpu = time.process_time() - t0
    steps = int(out[2])
    from jaxsph.neighbours.base import invalidate

    def traced(nb):
        """Stage -> summed thunk microseconds for one run of the chunk from (state, nb)."""
        folder = tempfile.mkdtemp()
        jax.profiler.start_trace(folder, create_perfetto_trace=True)
        res = compiled(out[0], nb, params, t_target)
        jax.block_until_ready(res[0].position)
        jax.profiler.stop_trace()
        trace = json.load(gzip.open(glob.glob(f"{folder}/**/*perfetto_trace.json.gz",
                                              recursive=True)[0]))
        shutil.rmtree(folder, ignore_errors=True)
        events = trace["traceEvents"] if isinstance(trace, dict) else trace
        totals = collections.Counter()
        for e in events:
            name = e.get("name", "")
            # Control-flow thunks (while, cond, call) contain the thunks of their bodies,
            # which are counted themselves.
            if e.get("ph") != "X" or name.startswith(("ThunkExecutor", "$")) or re.match(
                    r"(while|cond|conditional|call)[.\d]*$", name):
                continue
            op = op_names.get(name, "")
            hits = [st for st in STAGES if st in op]
            totals[max(hits, key=op.rfind) if hits else "other"] += e.get("dur", 0)
        total = sum(totals.values())
        return {k: v / total for k, v in totals.most_common()}

    row = dict(case=args.case, n=state.n, steps=steps,
               untraced_cpu_us_per_particle_step=cpu * 1e6 / max(steps, 1) / state.n,
               fresh_list=traced(out[1]), stale_list=traced(invalidate(out[1])))
    tag = args.case + (f"_t{args.t_start:g}" if args.case == "evrard-scene" else "")
    base = os.path.join(HERE, "results", f"profile_step_{tag}")
    with open(base + ".json", "w") as f:
        json.dump(row, f, indent=1)
    lines = [f"# Where the default step's time goes: {args.case}, {state.n} particles "
             "(experiments/profile_step.py)", "",
             f"One chunk of {steps} RK2 steps (float64, "
             + ("the Evrard scene from t = " f"{args.t_start:g}" if args.case == "evrard-scene"
                else "default physics") + "), the JAX profiler's "
             f"per-thunk times summed by stage (control-flow thunks left out: their bodies "
             f"are counted); untraced: {row['untraced_cpu_us_per_particle_step']:.1f} us CPU "
             "per particle per step. 'fresh list': the chunk starts from a valid neighbour "
             "list; 'stale list': it starts from an invalidated one, so it includes one tree "
             "rebuild (in 'other', with the integrator and the list update).", "",
             "| stage | fresh list | stale list |", "|---|---|---|"]
    for k in list(STAGES) + ["other"]:
        lines.append(f"| {k} | {row['fresh_list'].get(k, 0):.1%} | "
                     f"{row['stale_list'].get(k, 0):.1%} |")
    with open(base + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
