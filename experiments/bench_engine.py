"""The pair engine's cost: time per step per particle, memory per particle, computed slots per
real pair and compile time, for the default hydro physics (variable h with grad-h terms,
Monaghan viscosity with the Cullen-Dehnen switch, RK2, tree search in 3D, sorted window in 1D).

Cases: 3D lattice with random velocities (0.1 c, so the lists go stale), 3D Sedov blast
(evolved until the exact shock radius is 0.25, then timed: a real shock and a real h spread;
the other cases are first run for 4 steps so that h and the capacities settle),
3D Evrard-like 1/r sphere (the Evrard scene's stretched lattice, h spread ~N^(1/6)), 1D Sod
lattice. Each case runs in its own process (peak RSS per case) pinned to one core when
`--core` is given, and can run against another source tree (`--tree DIR`, e.g. a checkout of
the padded-row engine) so old and new are measured by the same script.

A real pair is a directed pair with r_ij < support * max(h_i, h_j) at the timed state;
"slots per real pair" is the candidate capacity (padded rows: n k; flat list: P) divided by
the real pairs; the flat engine's forces and density run over the compacted subsets
(`force_slots_per_real_pair`, `gather_slots_per_real_pair` in the json).

Writes experiments/results/bench_engine.{json,md} (merging with rows already there).
Usage: python experiments/bench_engine.py [--cases lattice,sedov,evrard,sod] [--sizes ...]
       [--dtypes float64,float32] [--tree DIR --label old] [--core 1]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
GAMMA = 5.0 / 3.0


def _config(dim, dtype):
    from jaxsph.scenes.common import hydro_parameters
    params = hydro_parameters(gamma=GAMMA, switch="cullen-dehnen",
                              searches=("auto", "sorted_1d", "tree", "cell_list"))
    config = {p.name: p.default for p in params}
    config.update(neighbours="sorted_1d" if dim == 1 else "tree", dtype=dtype, eta=1.2)
    return config


def _lattice(m, dim):
    import numpy as np
    dx = 1.0 / m
    axis = dx * (np.arange(m) + 0.5)
    return np.stack(np.meshgrid(*([axis] * dim), indexing="ij"), -1).reshape(-1, dim), dx


def make_case(case, n, dtype):
    """(model, state, params): the default hydro physics on `case` with about n particles."""
    import jax.numpy as jnp
    import numpy as np

    from jaxsph.kernels import get_kernel
    from jaxsph.scenes.common import hydro_model, hydro_params, hydro_state
    from jaxsph.space import Box
    from jaxsph.state import make_state

    rng = np.random.default_rng(0)
    if case in ("lattice", "sedov"):
        x, dx = _lattice(max(2, round(n ** (1 / 3))), 3)
        box = Box((0.0,) * 3, (1.0,) * 3, True)
        n = x.shape[0]
        m = np.full(n, 1.0 / n)
        h = np.full(n, 1.2 * dx)
        if case == "lattice":
            u = np.ones(n)
            c = math.sqrt(GAMMA * (GAMMA - 1.0))
            v = rng.normal(0.0, 0.1 * c / math.sqrt(3), (n, 3))
        else:   # E = 1 spread with kernel weights (support 2 dx) around the box centre
            kernel = get_kernel("cubic", 3)
            r = np.linalg.norm(x - 0.5, axis=1)
            w = np.asarray(kernel.w(r, dx))
            u = 1e-5 / ((GAMMA - 1.0) * 1.0) + w / w.sum() / m
            v = np.zeros((n, 3))
    elif case == "evrard":
        from jaxsph.scenes.evrard import initial_density, lattice_sphere
        x = lattice_sphere(n)
        n = x.shape[0]
        r = np.linalg.norm(x, axis=1)
        m = np.full(n, 1.0 / n)
        h = 1.2 * (m / initial_density(r)) ** (1.0 / 3.0)
        u = np.full(n, 0.05)
        v = rng.normal(0.0, 0.05, (n, 3))
        box = Box((-1.0,) * 3, (1.0,) * 3, False)
    elif case == "sod":
        from jaxsph.scenes import build
        setup = build("sod", resolution=max(8, n // 2 * 8 // 9), dtype=dtype)
        return setup.model, setup.state, setup.params
    else:
        raise ValueError(f"unknown case {case!r}")
    config = _config(3, dtype)
    model = hydro_model(config, box, initial_h=h)
    state = hydro_state(config, make_state(x, v, m, u, h, dtype=jnp.dtype(dtype)))
    return model, state, hydro_params(config)


def settled(model, state, params):
    """`state` after 4 steps of the default run (h and the list capacities settle)."""
    from jaxsph.simulate import make_fields, run
    _, dt = make_fields(model)(state, model.allocate(state), params)
    return run(model, state, params, output_times=[float(state.time) + 4 * float(dt)],
               steps_per_chunk=4).final_state


def chunk_cost(model, state, nbrs, params, steps, repeats=5):
    """One chunk of `steps` RK2 steps compiled ahead of time, then run `repeats` times
    (after a warm-up): (compile CPU s, fastest run's CPU us per particle per step, output)."""
    import jax
    import jax.numpy as jnp

    from jaxsph.simulate import make_chunk
    t_target = jnp.asarray(1e30, state.time.dtype)
    t0 = time.process_time()
    compiled = make_chunk(model, steps).lower(state, nbrs, params, t_target).compile()
    compile_s = time.process_time() - t0
    out = compiled(state, nbrs, params, t_target)
    jax.block_until_ready(out[0].position)
    runs = []
    for _ in range(repeats):
        t0 = time.process_time()
        out = compiled(state, nbrs, params, t_target)
        jax.block_until_ready(out[0].position)
        runs.append(time.process_time() - t0)
    return compile_s, min(runs) / steps / state.n * 1e6, out


def sedov_time(radius):
    """t at which the exact 3D Sedov-Taylor shock (E = rho0 = 1, gamma 5/3) reaches `radius`."""
    return (radius / 1.15167) ** 2.5


def real_pairs(model, state, nbrs):
    """(slots computed per evaluation, directed real pairs r < support max(h_i, h_j))."""
    import jax
    import jax.numpy as jnp

    from jaxsph.neighbours import make_pairs
    pairs = jax.jit(lambda s, nb: make_pairs(s.position, nb, model.displacement_fn))(state, nbrs)
    h = state.smoothing_length
    if hasattr(nbrs, "idx"):      # padded rows [n, k]
        h_j, h_i, slots = h[pairs.j], h[:, None], int(nbrs.idx.size)
    else:
        h_j, h_i, slots = h[pairs.j], h[pairs.i], nbrs.capacity
    real = pairs.mask & (pairs.r < model.kernel.support * jnp.maximum(h_i, h_j))
    return slots, int(jnp.sum(real))


def bench_one(case, n, dtype, steps):
    import resource

    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxsph.simulate import make_chunk, make_fields, run

    t0 = time.perf_counter()
    model, state, params = make_case(case, n, dtype)
    t1 = time.perf_counter()
    if case == "sedov":
        state = run(model, state, params, output_times=[sedov_time(0.25)]).final_state
    else:   # settle h and the list capacities over a few steps (run re-allocates)
        _, dt = make_fields(model)(state, model.allocate(state), params)
        state = run(model, state, params, output_times=[float(state.time) + 4 * float(dt)],
                    steps_per_chunk=4).final_state
    evolve_s = time.perf_counter() - t1
    nbrs = model.allocate(state)
    jax.block_until_ready(nbrs.did_overflow)
    setup_s = time.perf_counter() - t0
    slots, real = real_pairs(model, state, nbrs)
    chunk = make_chunk(model, steps)
    t_target = jnp.asarray(1e30, state.time.dtype)
    t0 = time.perf_counter()
    compiled = chunk.lower(state, nbrs, params, t_target).compile()
    compile_s = time.perf_counter() - t0
    plan = None
    try:
        ma = compiled.memory_analysis()
        plan = int(ma.argument_size_in_bytes + ma.output_size_in_bytes
                   + ma.temp_size_in_bytes - ma.alias_size_in_bytes)
    except Exception:  # not every backend reports it
        pass
    out = compiled(state, nbrs, params, t_target)            # warm-up (rebuilds included)
    jax.block_until_ready(out[0].position)
    t0 = time.perf_counter()
    s2, nb2, taken, *_ = compiled(out[0], out[1], params, t_target)
    jax.block_until_ready(s2.position)
    wall = time.perf_counter() - t0
    taken = int(taken)
    n = state.n
    force_slots = getattr(nbrs, "force_capacity", None) or slots
    gather_slots = getattr(nbrs, "gather_capacity", None) or slots
    return dict(case=case, n=n, dtype=dtype, steps=taken, overflow=bool(nb2.did_overflow),
                force_slots_per_real_pair=force_slots / max(real, 1),
                gather_slots_per_real_pair=gather_slots / max(real, 1),
                setup_s=setup_s, evolve_s=evolve_s, compile_s=compile_s,
                step_per_particle_us=1e6 * wall / max(taken, 1) / n,
                slots=slots, real_pairs=real, slots_per_real_pair=slots / max(real, 1),
                real_pairs_per_particle=real / n,
                xla_plan_bytes_per_particle=None if plan is None else plan / n,
                rss_bytes_per_particle=resource.getrusage(
                    resource.RUSAGE_SELF).ru_maxrss * 1024 / n,
                h_spread=float(jnp.max(state.smoothing_length) / jnp.min(state.smoothing_length)))


def run_case(case, n, dtype, steps, tree, core, timeout):
    env = dict(os.environ)
    env["PYTHONPATH"] = tree
    cmd = [sys.executable, os.path.abspath(__file__), "--one", case, str(n), dtype, str(steps)]
    if core is not None:
        cmd = ["taskset", "-c", str(core)] + cmd
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(case=case, n=n, dtype=dtype, error=f"timeout after {timeout} s")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["?"]
        return dict(case=case, n=n, dtype=dtype, error=tail[0][:300])
    return json.loads(lines[-1])


def write(rows, path):
    with open(path + ".json", "w") as f:
        json.dump(rows, f, indent=1)
    head = ("| engine | case | n | dtype | us / particle / step | candidate slots / real pair | "
            "force slots / real pair | real pairs / particle | XLA plan B / particle | "
            "peak RSS B / particle | h max/min | compile s |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['engine']} | {r['case']} | {r['n']} | {r['dtype']} | "
                         f"{r['error']} ||||||||")
            continue
        plan = r["xla_plan_bytes_per_particle"]
        lines.append(
            f"| {r['engine']} | {r['case']} | {r['n']} | {r['dtype']} | "
            f"{r['step_per_particle_us']:.1f} | {r['slots_per_real_pair']:.2f} | "
            f"{r.get('force_slots_per_real_pair', r['slots_per_real_pair']):.2f} | "
            f"{r['real_pairs_per_particle']:.0f} | {'-' if plan is None else f'{plan:.0f}'} | "
            f"{r['rss_bytes_per_particle']:.0f} | {r['h_spread']:.1f} | {r['compile_s']:.1f} |")
    with open(path + ".md", "w") as f:
        f.write("# Pair engine benchmark (experiments/bench_engine.py)\n\n"
                "Default hydro physics (variable h, grad-h, Monaghan viscosity + Cullen-Dehnen, "
                "RK2), one process per row; see the script's docstring for the cases and "
                "definitions. Machine and load are in the json rows' `note`.\n\n"
                + "\n".join(lines) + "\n")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--one", nargs=4, help=argparse.SUPPRESS)
    ap.add_argument("--cases", default="lattice,sedov,evrard,sod")
    ap.add_argument("--sizes", default="1000,4096,32768")
    ap.add_argument("--dtypes", default="float64")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--tree", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    ap.add_argument("--label", default="flat pairs")
    ap.add_argument("--core", type=int, default=None)
    ap.add_argument("--timeout", type=int, default=1800)
    ap.add_argument("--note", default="")
    ap.add_argument("--out", default=os.path.join(RESULTS, "bench_engine"))
    args = ap.parse_args()
    if args.one:
        case, n, dtype, steps = args.one
        print(json.dumps(bench_one(case, int(n), dtype, int(steps))))
        return
    rows = []
    if os.path.exists(args.out + ".json"):
        with open(args.out + ".json") as f:
            rows = json.load(f)
    for case in args.cases.split(","):
        for n in map(int, args.sizes.split(",")):
            for dtype in args.dtypes.split(","):
                row = run_case(case, n, dtype, args.steps, args.tree, args.core, args.timeout)
                row.update(engine=args.label, note=args.note)
                print(json.dumps(row), flush=True)
                rows = [r for r in rows if (r.get("engine"), r["case"], r["n"], r["dtype"]) !=
                        (row["engine"], row["case"], row["n"], row["dtype"])] + [row]
                write(rows, args.out)


if __name__ == "__main__":
    main()
