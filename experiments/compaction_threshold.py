"""Where compacting the candidate pairs pays: step cost compacted vs uncompacted, and what a
whole short run costs when every new subset capacity recompiles (model.COMPACT_MIN_SLOTS).

Part 1, per case and size (a fresh process each, pinned to one core): the default hydro
physics settles for 4 steps, then one chunk of `steps` RK2 steps is compiled ahead of time
and run 3 times, once with the subsets compacted (`allocate(compact=True)`) and once
uncompacted (capacities None, the subsets masked in place: the same values); printed: the
candidate slots, the compile's CPU seconds and the fastest run's CPU microseconds per
particle per step.
Part 2: `jaxsph run sod --no-compile-cache` (resolution 400, 450 particles, t = 0.2) in-process with the
threshold at its default (uncompacted) and at 0 (always compacted): compilations of the
step and of the fields program, their seconds (JAX monitoring), the run's wall seconds, and
L1(rho) at t = 0.2 (the same value either way).

Writes results/compaction_threshold.{json,md}.
Usage: python experiments/compaction_threshold.py [--core 1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
CASES = [("sod", 512, 128), ("sod", 2048, 64), ("sod", 8192, 16), ("sod", 32768, 4),
         ("lattice2d", 256, 16), ("lattice2d", 1024, 8), ("lattice", 512, 8)]


def _lattice2d(n):
    import math

    import numpy as np

    from jaxsph.scenes.common import hydro_model, hydro_parameters, hydro_params, hydro_state
    from jaxsph.space import Box
    from jaxsph.state import make_state
    side = max(2, round(math.sqrt(n)))
    axis = (np.arange(side) + 0.5) / side
    x = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    v = np.random.default_rng(0).normal(0.0, 0.1, x.shape)
    config = {p.name: p.default for p in hydro_parameters(
        gamma=5 / 3, switch="cullen-dehnen", searches=("auto", "tree", "cell_list"))}
    model = hydro_model(config, Box((0.0, 0.0), (1.0, 1.0), True))
    state = hydro_state(config, make_state(x, v, 1.0 / x.shape[0], 1.0, 1.2 / side))
    return model, state, hydro_params(config)


def step_costs(case: str, n: int, steps: int) -> dict:
    import dataclasses

    import jax
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, HERE)
    from bench_engine import chunk_cost, make_case, settled

    model, state, params = (_lattice2d(n) if case == "lattice2d"
                            else make_case(case, n, "float64"))
    state = settled(model, state, params)
    compact = model.allocate(state, compact=True)
    row = dict(case=case, n=state.n, steps=steps, candidate_slots=compact.capacity,
               gather_capacity=compact.gather_capacity, force_capacity=compact.force_capacity)
    for label, nbrs in (("compacted", compact),
                        ("uncompacted", dataclasses.replace(compact, gather_capacity=None,
                                                            force_capacity=None))):
        compile_s, step_us, out = chunk_cost(model, state, nbrs, params, steps, repeats=3)
        row[f"{label}_compile_cpu_s"] = compile_s
        row[f"{label}_step_us"] = step_us
        row[f"{label}_overflow"] = bool(out[1].did_overflow)
    return row


def sod_run(threshold: int) -> dict:
    import jax
    from jax import monitoring
    jax.config.update("jax_enable_x64", True)
    import jaxsph.model as model_module
    from jaxsph import cli
    model_module.COMPACT_MIN_SLOTS = threshold
    compiles = {"chunk": [0, 0.0], "fields": [0, 0.0]}
    names = []

    import logging

    class Names(logging.Handler):
        def emit(self, record):
            message = record.getMessage()
            if message.startswith("Finished XLA compilation of jit("):
                names.append(message)

    jax.config.update("jax_log_compiles", True)
    logging.getLogger("jax").addHandler(Names())
    logging.getLogger("jax").setLevel(logging.WARNING)
    seconds = []
    monitoring.register_event_duration_secs_listener(
        lambda event, secs, **kw: seconds.append(secs) if "backend_compile" in event else None)
    out = tempfile.mkdtemp()
    t0 = time.perf_counter()
    cli.main(["run", "sod", "--no-plot", "--no-progress", "--out", out,
              "--no-compile-cache"])
    wall = time.perf_counter() - t0
    for message in names:
        for key in compiles:
            if message.startswith(f"Finished XLA compilation of jit({key})"):
                compiles[key][0] += 1
                compiles[key][1] += float(message.split(" in ")[1].split()[0])
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    with open(os.path.join(out, "errors.json")) as f:
        l1_rho = json.load(f)["l1"][-1]["density"]
    return dict(threshold=threshold, wall_s=wall, backend_compile_s=sum(seconds),
                chunk_compiles=compiles["chunk"][0], chunk_compile_s=compiles["chunk"][1],
                fields_compiles=compiles["fields"][0], fields_compile_s=compiles["fields"][1],
                steps=summary["steps"], l1_density=l1_rho, all_compiles=summary["compiles"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--core", type=int, default=None)
    ap.add_argument("--one", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--sod", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(step_costs(args.one[0], int(args.one[1]), int(args.one[2]))))
        return
    if args.sod is not None:
        print(json.dumps(sod_run(args.sod)))
        return
    pin = ["taskset", "-c", str(args.core)] if args.core is not None else []
    rows, runs = [], []

    def child(extra):
        out = subprocess.run(pin + [sys.executable, os.path.abspath(__file__)] + extra,
                             capture_output=True, text=True, check=True)
        return json.loads([ln for ln in out.stdout.splitlines() if ln.startswith("{")][-1])

    for case, n, steps in CASES:
        rows.append(child(["--one", case, str(n), str(steps)]))
        print(rows[-1], flush=True)
    from jaxsph.model import COMPACT_MIN_SLOTS
    for threshold in (COMPACT_MIN_SLOTS, 0):
        runs.append(child(["--sod", str(threshold)]))
        print(runs[-1], flush=True)
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, "compaction_threshold.json"), "w") as f:
        json.dump({"step_costs": rows, "sod_runs": runs}, f, indent=1)
    lines = ["# Compacting the candidate pairs: where it pays (model.COMPACT_MIN_SLOTS)", "",
             "`python experiments/compaction_threshold.py" +
             (f" --core {args.core}`" if args.core is not None else "`") +
             " (CPU process time, one core, float64, default hydro physics; a fresh process "
             "per row).", "",
             "| case | particles | candidate slots | gather / force capacity | step us, compacted | "
             "uncompacted | ratio | compile CPU s, compacted / uncompacted |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['n']} | {r['candidate_slots']} | "
                     f"{r['gather_capacity']} / {r['force_capacity']} | "
                     f"{r['compacted_step_us']:.2f} | {r['uncompacted_step_us']:.2f} | "
                     f"{r['uncompacted_step_us'] / r['compacted_step_us']:.2f} | "
                     f"{r['compacted_compile_cpu_s']:.1f} / {r['uncompacted_compile_cpu_s']:.1f} |")
    lines += ["", "`jaxsph run sod` (450 particles to t = 0.2), in-process, threshold at the "
              "default and at 0 (always compacted):", "",
              "| threshold (slots) | run wall s | XLA compile s | chunk compiles (s) | "
              "fields compiles (s) | all compilations | steps | L1(rho), t = 0.2 |",
              "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['threshold']} | {r['wall_s']:.1f} | {r['backend_compile_s']:.1f} | "
                     f"{r['chunk_compiles']} ({r['chunk_compile_s']:.1f}) | "
                     f"{r['fields_compiles']} ({r['fields_compile_s']:.1f}) | "
                     f"{r['all_compiles']} | {r['steps']} | {r['l1_density']:.6e} |")
    with open(os.path.join(RESULTS, "compaction_threshold.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
