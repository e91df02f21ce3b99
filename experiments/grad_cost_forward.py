"""Forward-mode (jax.jvp) against reverse-mode (value_and_grad) derivatives of the default
Sod loss: when does forward mode pay?

Set-up of `grad_cost.py` (default Sod scene, resolution 100, L2 `profile_loss`, the
default remat layout, n differentiable steps). The loss is a function of six knobs (alpha,
beta, decay, alpha_min, gamma, eta); programs, each compiled once and timed 5 times in
turn (minimum kept, so the ratios share the machine's load):
  * forward: the loss;
  * reverse: value_and_grad over all six knobs;
  * jvp k: the value and the derivatives along the first k knobs, k tangents batched with
    vmap (forward mode costs one tangent pass per knob; reverse one backward pass for all).
The derivatives of the two modes are compared.

  python experiments/grad_cost_forward.py [--steps 260]
Writes experiments/results/grad_cost_forward.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
KNOBS = (("viscosity", "alpha"), ("viscosity", "beta"), ("viscosity", "decay"),
         ("viscosity", "alpha_min"), ("eos", "gamma"), ("smoothing", "eta"))


def measure(n_steps: int = 260, repeats: int = 5) -> dict:
    import jax
    import jax.numpy as jnp
    from grad_cost import LAYOUTS, _setup

    from jaxsph.differentiable import check_rollout, profile_loss

    setup, nbrs, adaptive = _setup(100)
    loss = profile_loss(setup, n_steps=n_steps, nbrs=nbrs, **LAYOUTS["auto"])
    params = setup.params

    def with_knobs(x):
        p = {k: dict(v) for k, v in params.items()}
        for (group, name), value in zip(KNOBS, x):
            p[group][name] = value
        return p

    def f(x):
        return loss(with_knobs(x))[0]

    def forward_mode(k):
        def g(x):
            tangents = jnp.eye(len(KNOBS), dtype=x.dtype)[:k]
            values, jac = jax.vmap(lambda t: jax.jvp(f, (x,), (t,)))(tangents)
            return values[0], jac
        return g

    x0 = jnp.asarray([params[g][n] for g, n in KNOBS])
    check_rollout(jax.jit(lambda x: loss(with_knobs(x))[1].rollout)(x0))
    programs = {"forward": jax.jit(f), "reverse (6 knobs)": jax.jit(jax.value_and_grad(f)),
                **{f"jvp, {k} knob{'s' if k > 1 else ''}": jax.jit(forward_mode(k))
                   for k in (1, 2, 3, 6)}}
    rows = {}
    for name, fn in programs.items():
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x0))
        rows[name] = {"first_call_s": time.perf_counter() - t0, "runs_s": []}
    for _ in range(repeats):
        for name, fn in programs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(x0))
            rows[name]["runs_s"].append(time.perf_counter() - t0)
    base = min(rows["forward"]["runs_s"])
    for row in rows.values():
        row["min_s"] = min(row["runs_s"])
        row["ratio_to_forward"] = row["min_s"] / base
    _, grad = programs["reverse (6 knobs)"](x0)
    _, jac = programs["jvp, 6 knobs"](x0)
    agreement = float(jnp.max(jnp.abs(jac - grad)) / jnp.max(jnp.abs(grad)))
    return {"n_steps": n_steps, "adaptive_steps": adaptive, "n_particles": int(setup.state.n),
            "knobs": [f"{g}.{n}" for g, n in KNOBS], "programs": rows,
            "jvp_vs_grad_max_relative": agreement}


def main(argv=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=260)
    args = parser.parse_args(argv)
    out = measure(args.steps)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "grad_cost_forward.json").write_text(json.dumps(out, indent=1))
    lines = ["# Forward-mode against reverse-mode derivatives of the default Sod loss", "",
             f"`python experiments/grad_cost_forward.py --steps {out['n_steps']}`: "
             f"{out['n_particles']} particles, {out['n_steps']} differentiable steps, knobs "
             f"{', '.join(out['knobs'])}; minimum of 5 timed calls each, in turn.", "",
             "| program | s | / forward | first call (compiles) s |", "|---|---|---|---|"]
    for name, row in out["programs"].items():
        lines.append(f"| {name} | {row['min_s']:.4f} | {row['ratio_to_forward']:.2f} | "
                     f"{row['first_call_s']:.1f} |")
    lines += ["", "Forward and reverse derivatives agree to "
              f"{out['jvp_vs_grad_max_relative']:.1e} (max relative)."]
    (RESULTS / "grad_cost_forward.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
