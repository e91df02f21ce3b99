"""Cost of gradients through whole runs: forward vs value_and_grad, memory and wall time.

1D Sod (equal mass, 400 particles per unit on the left, fixed h, sorted_1d search) to
t = 0.2 with `jaxsph.differentiable.profile_loss` (L1 misfit of rho, v, P), at several
step counts n (the adaptive run needs ~100 steps; n >= that keeps the Courant condition).
Each configuration runs in its own subprocess:
  * wall time: median of 3 executions after compilation (compile time reported apart);
  * memory: (a) XLA's own buffer plan of the compiled program (memory_analysis():
    temp + output bytes, exact and load-independent) and (b) the process's peak
    resident set during execution only: /proc/self/clear_refs is reset after compiling,
    then VmHWM - VmRSS(before) over the first and the timed executions.
Remat (checkpoint_every ~ sqrt(n), the default) is compared with no remat (0); the
no-remat gradient is only compiled (its XLA plan is GBs, too much to execute here).
Also records autodiff vs central differences for dL/dalpha, dL/dbeta, dL/dP_L at the
base step count (sorted_1d path, 450 particles).

  python experiments/grad_cost.py [--cache rows.jsonl]  # steps 130, 260, 520
  python experiments/grad_cost.py --full --fd-check      # adds 1040 and an FD check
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


def _rss_kib(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return -1


def _reset_peak():
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def measure(n_steps: int, checkpoint_every, mode: str, remat_steps: bool = False) -> dict:
    """One configuration, in this process (called in a fresh subprocess)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsph.differentiable import check_rollout, profile_loss
    from jaxsph.tune import riemann_setup

    setup = riemann_setup("sod", resolution=400)
    loss = profile_loss(setup, norm="l1", n_steps=n_steps, checkpoint_every=checkpoint_every,
                        remat_steps=remat_steps)

    def f(p):
        return loss(p)

    fn = jax.jit(f) if mode == "forward" else jax.jit(jax.value_and_grad(f, has_aux=True))
    t0 = time.perf_counter()
    compiled = fn.lower(setup.params).compile()
    compile_s = time.perf_counter() - t0
    analysis = compiled.memory_analysis()
    xla_bytes = None
    if analysis is not None:
        xla_bytes = int(analysis.temp_size_in_bytes + analysis.output_size_in_bytes)
    if mode == "plan":
        # Compile only: XLA's buffer plan of the gradient. Without remat it stores every
        # step's residuals (GBs), too much to execute on a shared machine.
        return dict(n_steps=n_steps, checkpoint_every=loss.rollout_fn.checkpoint_every,
                    mode=mode, remat_steps=remat_steps,
                    n_particles=int(setup.state.n), compile_s=compile_s, wall_s=float("nan"),
                    wall_all_s=[], xla_bytes=xla_bytes, rss_peak_increment_kib=None,
                    rss_after_compile_kib=_rss_kib("VmRSS"), executed=False)
    # The peak is taken over the first execution too: later ones reuse the allocator's
    # pool, so their high-water mark would understate what the program needs.
    rss_before = _rss_kib("VmRSS")
    reset = _reset_peak()
    out = compiled(setup.params)
    jax.block_until_ready(out)
    aux = out[1] if mode == "forward" else out[0][1]
    check_rollout(aux.rollout)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(setup.params))
        times.append(time.perf_counter() - t0)
    peak_increment = (_rss_kib("VmHWM") - rss_before) if reset else None
    result = dict(n_steps=n_steps, checkpoint_every=loss.rollout_fn.checkpoint_every, mode=mode,
                  remat_steps=remat_steps,
                  n_particles=int(setup.state.n), compile_s=compile_s,
                  wall_s=sorted(times)[1], wall_all_s=times, xla_bytes=xla_bytes,
                  rss_peak_increment_kib=peak_increment, rss_after_compile_kib=rss_before)
    return result


def fd_check(n_steps: int) -> dict:
    """Autodiff vs central differences (step 1e-5) at the 400/unit Sod run."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from jaxsph.differentiable import profile_loss, with_viscosity
    from jaxsph.tune import riemann_setup

    setup = riemann_setup("sod", resolution=400)
    loss = profile_loss(setup, norm="l2", n_steps=n_steps)
    value = jax.jit(lambda p, s: loss(p, s)[0])
    grad = jax.jit(jax.grad(lambda p, s: loss(p, s)[0], argnums=(0, 1)))
    g_params, g_state = grad(setup.params, setup.state)
    h = 1e-5
    out = {"fd_step": h, "norm": "l2", "n_steps": n_steps}
    for name in ("alpha", "beta"):
        x0 = float(setup.params["viscosity"][name])
        fd = (value(with_viscosity(setup.params, **{name: x0 + h}), setup.state)
              - value(with_viscosity(setup.params, **{name: x0 - h}), setup.state)) / (2 * h)
        ad = float(g_params["viscosity"][name])
        out[name] = dict(autodiff=ad, fd=float(fd), rel_error=abs(ad - float(fd)) / abs(float(fd)))
    left = setup.state.position[:, 0] < 0

    def with_pl(p):
        return setup.state.replace(internal_energy=jnp.where(
            left, p / (0.4 * 1.0), setup.state.internal_energy))

    fd = (value(setup.params, with_pl(1.0 + h)) - value(setup.params, with_pl(1.0 - h))) / (2 * h)
    ad = float(jnp.sum(jnp.where(left, g_state.internal_energy, 0.0)) / 0.4)
    out["p_left"] = dict(autodiff=ad, fd=float(fd), rel_error=abs(ad - float(fd)) / abs(float(fd)))
    return out


def _subprocess(args: list[str], timeout: float = 900) -> dict:
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True,
                          timeout=timeout, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"config {args} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _table(rows, fd) -> str:
    lines = ["# Gradient cost: forward vs value_and_grad, 1D Sod (400/unit left, t = 0.2)", "",
             f"Particles: {rows[0]['n_particles']}. CPU, {len(os.sched_getaffinity(0))} core(s) "
             "of this 2-core machine (the other may run other jobs: wall times are noisy). "
             "Wall = median of 3 executions after "
             "compilation. XLA MiB = compiled buffer plan (temp + outputs) from "
             "`compiled.memory_analysis()`. RSS MiB = peak resident-set increase during the "
             "executions (after resetting the high-water mark).", "",
             "| steps | remat chunk | fwd wall s | grad wall s | grad/fwd | fwd XLA MiB | "
             "grad XLA MiB | grad RSS MiB | grad compile s |",
             "|---|---|---|---|---|---|---|---|---|"]
    forward = {r["n_steps"]: r for r in rows if r["mode"] == "forward"}
    grads = sorted((r for r in rows if r["mode"] == "grad"),
                   key=lambda r: (r["checkpoint_every"] == 0, r["n_steps"]))

    def mib(x):
        return "n/a" if x is None else f"{x / 2**20:.1f}"

    for grad in grads:
        n, k = grad["n_steps"], _layout(grad)
        fwd = forward.get(n)
        if fwd is None:
            continue
        rss = grad["rss_peak_increment_kib"]
        lines.append(
            f"| {n} | {k} | {fwd['wall_s']:.3f} | {grad['wall_s']:.3f} | "
            f"{grad['wall_s'] / fwd['wall_s']:.2f} | {mib(fwd['xla_bytes'])} | "
            f"{mib(grad['xla_bytes'])} | {'n/a' if rss is None else f'{rss / 1024:.1f}'} | "
            f"{grad['compile_s']:.1f} |")
    plans = sorted((r for r in rows if r["mode"] == "plan"),
                   key=lambda r: (r["checkpoint_every"] == 0, r["n_steps"]))
    if plans:
        lines += ["", "## XLA buffer plan of value_and_grad (compiled, not executed)", "",
                  "| steps | remat chunk | grad XLA MiB | compile s |", "|---|---|---|---|"]
        grads_by = {(g["n_steps"], g["checkpoint_every"], bool(g.get("remat_steps"))): g
                    for g in grads}
        for r in sorted([*plans, *grads_by.values()],
                        key=lambda r: (r["checkpoint_every"] == 0, r["n_steps"])):
            lines.append(f"| {r['n_steps']} | {_layout(r)} | {mib(r['xla_bytes'])} | "
                         f"{r['compile_s']:.1f} |")
    if fd:
        lines += ["", f"## Autodiff vs central differences (step {fd['fd_step']}, "
                      f"{fd['norm']} loss, {fd['n_steps']} steps, sorted_1d search)", "",
                  "| parameter | autodiff | central FD | relative error |", "|---|---|---|---|"]
        for name in ("alpha", "beta", "p_left"):
            e = fd[name]
            lines.append(f"| {name} | {e['autodiff']:.10e} | {e['fd']:.10e} | "
                         f"{e['rel_error']:.2e} |")
    return "\n".join(lines) + "\n"


def _layout(row):
    """Remat layout of a row: "<chunk> + every step", "<chunk>", "every step", "none"."""
    k, every_step = row["checkpoint_every"], bool(row.get("remat_steps"))
    if k:
        return f"{k} + every step" if every_step else f"{k}"
    return "every step" if every_step else "none"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="also 1040 steps")
    parser.add_argument("--fd-check", action="store_true",
                        help="also autodiff vs central differences at 400/unit")
    parser.add_argument("--variants", action="store_true",
                        help="also the other remat layouts: ~sqrt(n)-step chunks only "
                             "(the pre-issue-5 default) and every step only")
    parser.add_argument("--cache", default=None,
                        help="jsonl file of finished configurations (resume after a stop)")
    parser.add_argument("--one", nargs=3, metavar=("N", "CHUNK", "MODE"), help=argparse.SUPPRESS)
    parser.add_argument("--fd", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        n, chunk, mode = int(args.one[0]), args.one[1], args.one[2]
        every = {"auto": None, "chunks": None, "steps": 0}.get(chunk)
        every = int(chunk) if every is None and chunk not in ("auto", "chunks") else every
        print(json.dumps(measure(n, every, mode, remat_steps=chunk in ("auto", "steps"))))
        return
    if args.fd:
        print(json.dumps(fd_check(args.fd)))
        return
    steps = [130, 260] + ([520, 1040] if args.full else [])
    planned = [520] + ([2080] if args.full else [])
    # Executed (wall time, RSS): remat at each of `steps`. Compile-only (XLA's buffer plan):
    # remat at the longer `planned` counts, no remat at all counts (GBs: not executed).
    configs = [(n, "auto", mode) for n in steps for mode in ("forward", "grad")]
    configs += [(n, "auto", "plan") for n in planned]
    configs += [(n, "0", "plan") for n in (*steps, *planned)]
    if args.variants:  # chunks only (residuals of a chunk stored), every step only
        configs += [(n, layout, "grad") for n in steps for layout in ("chunks", "steps")]
    cache = Path(args.cache) if args.cache else None
    done = {}
    if cache is not None and cache.exists():
        for line in cache.read_text().splitlines():
            row = json.loads(line)
            done[(row["n_steps"], row["chunk_arg"], row["mode"])] = row
    rows = []
    for n, chunk, mode in configs:
        row = done.get((n, chunk, mode))
        if row is None:
            row = _subprocess(["--one", str(n), chunk, mode])
            row["chunk_arg"] = chunk
            if cache is not None:
                with cache.open("a") as handle:
                    handle.write(json.dumps(row) + "\n")
        print(f"steps {n:5d} chunk {chunk:>4} {mode:8s} wall {row['wall_s']:.3f} s  "
              f"xla {row['xla_bytes']} B  rss+ {row['rss_peak_increment_kib']} KiB  "
              f"compile {row['compile_s']:.1f} s", flush=True)
        rows.append(row)
    fd = _subprocess(["--fd", str(steps[0])]) if args.fd_check else None
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "grad_cost.json").write_text(json.dumps({"rows": rows, "fd_check": fd}, indent=2))
    (RESULTS / "grad_cost.md").write_text(_table(rows, fd))
    print(_table(rows, fd))


if __name__ == "__main__":
    main()
