"""Where the 3D Sedov blast's neighbour-list memory goes: capacities at each re-allocation.

Runs the `sedov` scene (3D, default settings, tree search) to its last output with
`simulate.run`, recording every re-allocation after an overflow (time, retry, candidate /
gather / force capacities, seconds spent) and, for comparison, a fresh list allocated at
the start state and at the final state. Slots per particle are capacities / N.

  python experiments/sedov_reallocations.py --n 24
Writes experiments/results/sedov_reallocations_n<N>.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def measure(n: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsph import simulate
    from jaxsph.scenes import build

    setup = build("sedov", n=n)
    original = simulate._reallocate
    events = []

    def recording(model, state, radius, retries, previous=None):
        t0 = time.perf_counter()
        nbrs = original(model, state, radius, retries, previous)
        events.append({"time": float(state.time), "retries": retries,
                       "capacity": int(nbrs.capacity), "gather": nbrs.gather_capacity,
                       "force": nbrs.force_capacity, "seconds": time.perf_counter() - t0})
        return nbrs

    simulate._reallocate = recording
    try:
        t0 = time.perf_counter()
        result = simulate.run(setup.model, setup.state, setup.params,
                              output_times=setup.output_times)
        wall = time.perf_counter() - t0
    finally:
        simulate._reallocate = original

    def fresh(state):
        nbrs = setup.model.allocate(state)
        return {"capacity": int(nbrs.capacity), "gather": nbrs.gather_capacity,
                "force": nbrs.force_capacity}

    return {"n": n, "particles": int(setup.state.n), "steps": result.steps,
            "reallocations": result.reallocations, "compiles": result.compiles,
            "wall_s": wall, "events": events, "fresh_start": fresh(setup.state),
            "fresh_end": fresh(result.final_state)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=24)
    args = parser.parse_args(argv)
    out = measure(args.n)
    RESULTS.mkdir(exist_ok=True)
    name = f"sedov_reallocations_n{args.n}"
    (RESULTS / f"{name}.json").write_text(json.dumps(out, indent=1))
    n = out["particles"]
    lines = [f"# Sedov 3D, n = {args.n} ({n} particles): neighbour-list capacities", "",
             f"`python experiments/sedov_reallocations.py --n {args.n}`: {out['steps']} "
             f"steps, {out['reallocations']} re-allocation(s), {out['compiles']} "
             f"compilation(s) of the chunk, {out['wall_s']:.0f} s wall.", "",
             "| list | t | retry | candidate slots / particle | gather / particle | "
             "force / particle | s |", "|---|---|---|---|---|---|---|"]

    def row(label, t, retry, c, s=""):
        per = [f"{x / n:.0f}" if x else "-" for x in (c["capacity"], c["gather"], c["force"])]
        return f"| {label} | {t} | {retry} | {per[0]} | {per[1]} | {per[2]} | {s} |"

    lines.append(row("fresh, start state", "0", "", out["fresh_start"]))
    for e in out["events"]:
        lines.append(row("after an overflow", f"{e['time']:.4g}", e["retries"], e,
                         f"{e['seconds']:.1f}"))
    lines.append(row("fresh, final state", "end", "", out["fresh_end"]))
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
