"""Cost of gradients through whole runs of the default scene: value_and_grad vs forward.

Default Sod scene (`jaxsph.scenes.build("sod", resolution=100)`: 112 particles, variable h,
Cullen & Dehnen switch, sorted_1d search) to t = 0.2 with `differentiable.profile_loss`
(L2), at step counts n (the adaptive run needs ~200 steps, the loss's default 258; fewer
break the Courant limit).
Each (n, remat layout) runs in its own subprocess, which compiles the forward and the
value_and_grad and then times them alternately (5 pairs, minimum of each), so the ratio
is taken under the same machine load:
  * wall time: min over 5 executions after compilation;
  * memory: XLA's own buffer plan of the compiled program (memory_analysis(): temp +
    output bytes; exact and load-independent).
Remat layouts: "auto" (the default: chunks of ~sqrt(n) steps, each step checkpointed
again, keeping the solved h so the backward pass skips the Newton loop), "steps" (every
step checkpointed, no chunks: one stored state per step) and "none" (compile only: every
step's residuals stored).

  python experiments/grad_cost.py            # n = 260, 390, 520
  python experiments/grad_cost.py --fd-check # adds autodiff vs central differences
  python experiments/grad_cost.py --resolution 400 --steps 800   # a larger tube
Writes experiments/results/grad_cost.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
LAYOUTS = {"auto": dict(checkpoint_every=None, remat_steps=True),
           "steps": dict(checkpoint_every=0, remat_steps=True),
           "none": dict(checkpoint_every=0, remat_steps=False)}


def _setup(resolution: int = 100):
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsph.differentiable import allocate_neighbours
    from jaxsph.scenes import build
    from jaxsph.simulate import run

    setup = build("sod", resolution=resolution)
    probe = run(setup.model, setup.state, setup.params, output_times=[0.2])
    nbrs = allocate_neighbours(setup.model, setup.state, states=[probe.final_state])
    return setup, nbrs, int(probe.steps)


def measure(n_steps: int, layout: str, resolution: int = 100) -> dict:
    """One (n, layout), in this process (called in a fresh subprocess)."""
    import jax

    from jaxsph.differentiable import check_rollout, profile_loss

    setup, nbrs, adaptive = _setup(resolution)
    loss = profile_loss(setup, n_steps=n_steps, nbrs=nbrs, **LAYOUTS[layout])

    def compile_(fn):
        t0 = time.perf_counter()
        compiled = jax.jit(fn).lower(setup.params).compile()
        analysis = compiled.memory_analysis()
        plan = None if analysis is None else int(analysis.temp_size_in_bytes
                                                  + analysis.output_size_in_bytes)
        return compiled, time.perf_counter() - t0, plan

    grad, grad_compile, grad_plan = compile_(jax.value_and_grad(loss, has_aux=True))
    row = dict(n_steps=n_steps, layout=layout, resolution=resolution,
               n_particles=int(setup.state.n),
               adaptive_steps=adaptive, checkpoint_every=loss.rollout_fn.checkpoint_every,
               grad_compile_s=grad_compile, grad_xla_bytes=grad_plan)
    if layout == "none":
        return row  # compile only: the plan alone says what storing every step costs
    forward, fwd_compile, fwd_plan = compile_(loss)
    check_rollout(forward(setup.params)[1].rollout)
    jax.block_until_ready(grad(setup.params))
    t_fwd, t_grad = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(forward(setup.params))
        t_fwd.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jax.block_until_ready(grad(setup.params))
        t_grad.append(time.perf_counter() - t0)
    row.update(fwd_compile_s=fwd_compile, fwd_xla_bytes=fwd_plan, fwd_s=min(t_fwd),
               grad_s=min(t_grad), ratio=min(t_grad) / min(t_fwd), fwd_all_s=t_fwd,
               grad_all_s=t_grad)
    return row


def fd_check() -> dict:
    """Autodiff vs central differences (step 1e-5) at the default 258-step loss."""
    import jax

    from jaxsph.differentiable import profile_loss, with_viscosity
    from jaxsph.scenes import build

    jax.config.update("jax_enable_x64", True)
    setup = build("sod", resolution=100)
    loss = profile_loss(setup)

    def f(params, p_left, boost):
        state = setup.initial_state(params, left_state=(1.0, boost, p_left),
                                    right_state=(0.125, boost, 0.1))
        return loss(params, state)[0]

    value = jax.jit(f)
    g_params, g_p, g_boost = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(setup.params, 1.0, 0.0)
    h = 1e-5
    out = {"fd_step": h, "norm": "l2", "n_steps": loss.n_steps}

    def entry(ad, plus, minus):
        fd = (float(plus) - float(minus)) / (2 * h)
        return dict(autodiff=float(ad), fd=fd, rel_error=abs(float(ad) - fd) / abs(fd))

    for name in ("alpha", "beta", "alpha_min", "decay", "epsilon"):
        x0 = float(setup.params["viscosity"][name])
        out[name] = entry(g_params["viscosity"][name],
                          value(with_viscosity(setup.params, **{name: x0 + h}), 1.0, 0.0)
                          if name in ("alpha", "beta", "epsilon") else
                          value({**setup.params, "viscosity": {**setup.params["viscosity"],
                                                               name: x0 + h}}, 1.0, 0.0),
                          value({**setup.params, "viscosity": {**setup.params["viscosity"],
                                                               name: x0 - h}}, 1.0, 0.0))
    for group, name in (("eos", "gamma"), ("smoothing", "eta")):
        x0 = float(setup.params[group][name])
        out[name] = entry(g_params[group][name],
                          value({**setup.params, group: {name: x0 + h}}, 1.0, 0.0),
                          value({**setup.params, group: {name: x0 - h}}, 1.0, 0.0))
    out["p_left"] = entry(g_p, value(setup.params, 1.0 + h, 0.0), value(setup.params, 1.0 - h, 0.0))
    out["boost"] = entry(g_boost, value(setup.params, 1.0, h), value(setup.params, 1.0, -h))
    out["cfl"] = dict(autodiff=float(g_params["timestep"]["cfl"]))
    return out


def _subprocess(args: list[str], timeout: float = 1800) -> dict:
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ))
    if proc.returncode != 0:
        raise RuntimeError(f"config {args} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _mib(x):
    return "n/a" if x is None else f"{x / 2**20:.1f}"


def _table(rows, fd) -> str:
    first = rows[0]
    lines = ["# Gradient cost of the default scene: value_and_grad vs forward", "",
             f"`build(\"sod\", resolution={first.get('resolution', 100)})`: "
             f"{first['n_particles']} particles, variable h, "
             "Cullen & Dehnen switch, sorted_1d search, L2 profile loss at t = 0.2 (the "
             f"adaptive run takes {first['adaptive_steps']} steps). CPU, "
             f"{len(os.sched_getaffinity(0))} core of a 2-core machine shared with other "
             "jobs: walls are the minimum of 5 alternating forward / gradient executions "
             "in one process, so the ratio is taken under one load. XLA MiB = compiled "
             "buffer plan (temp + outputs), `compiled.memory_analysis()`.", "",
             "| steps | remat layout | fwd s | value_and_grad s | ratio | fwd XLA MiB | "
             "grad XLA MiB | grad compile s |", "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["layout"], r["n_steps"])):
        layout = {"auto": f"chunks of {r['checkpoint_every']} + every step (default)",
                  "steps": "every step", "none": "none (compiled only)"}[r["layout"]]
        if r["layout"] == "none":
            lines.append(f"| {r['n_steps']} | {layout} | | | | | {_mib(r['grad_xla_bytes'])} "
                         f"| {r['grad_compile_s']:.1f} |")
            continue
        lines.append(f"| {r['n_steps']} | {layout} | {r['fwd_s']:.3f} | {r['grad_s']:.3f} | "
                     f"{r['ratio']:.2f} | {_mib(r['fwd_xla_bytes'])} | "
                     f"{_mib(r['grad_xla_bytes'])} | {r['grad_compile_s']:.1f} |")
    if fd:
        lines += ["", f"## Autodiff vs central differences (step {fd['fd_step']}, "
                      f"{fd['norm']} loss, {fd['n_steps']} steps)", "",
                  "| parameter | autodiff | central FD | relative error |", "|---|---|---|---|"]
        for name, e in fd.items():
            if isinstance(e, dict) and "fd" in e:
                lines.append(f"| {name} | {e['autodiff']:.10e} | {e['fd']:.10e} | "
                             f"{e['rel_error']:.2e} |")
        lines.append(f"| cfl | {fd['cfl']['autodiff']:.1e} | (exactly 0: the Courant limit "
                     "never sets a step at this count) | |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", default="260,390,520")
    parser.add_argument("--fd-check", action="store_true")
    parser.add_argument("--resolution", type=int, default=100,
                        help="Sod particles per unit length (100: the issue's; other values "
                             "write grad_cost_r<R>.{json,md}, default layout rows only)")
    parser.add_argument("--one", nargs=2, metavar=("N", "LAYOUT"), help=argparse.SUPPRESS)
    parser.add_argument("--fd", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(measure(int(args.one[0]), args.one[1], args.resolution)))
        return
    if args.fd:
        print(json.dumps(fd_check()))
        return
    steps = [int(s) for s in args.steps.split(",")]
    configs = [(n, "auto") for n in steps]
    if args.resolution == 100:
        configs += [(260, "steps"), (260, "none")]
    rows = []
    for n, layout in configs:
        row = _subprocess(["--one", str(n), layout, "--resolution", str(args.resolution)])
        print(json.dumps(row), flush=True)
        rows.append(row)
    fd = _subprocess(["--fd"]) if args.fd_check and args.resolution == 100 else None
    RESULTS.mkdir(exist_ok=True)
    stem = "grad_cost" if args.resolution == 100 else f"grad_cost_r{args.resolution}"
    (RESULTS / f"{stem}.json").write_text(json.dumps({"rows": rows, "fd_check": fd}, indent=2))
    (RESULTS / f"{stem}.md").write_text(_table(rows, fd))
    print(_table(rows, fd))


if __name__ == "__main__":
    main()
