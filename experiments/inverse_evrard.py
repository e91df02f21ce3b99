"""Inverse problem: recover the Evrard sphere's initial specific energy u0 from its energy curve.

Data: the Evrard scene (`build_evrard(n=N)`: variable h, Monaghan viscosity, direct softened
gravity) run by the adaptive `simulate.run` from the true u0 = 0.05 (Evrard 1988) to t = 1;
its kinetic, thermal and potential energies at t = 0.25, 0.5, 0.75, 1 are the only data
(12 numbers). The model: the same scene from a trial u0, advanced by differentiable
rollouts (`differentiable.rollout`, RK2 with a fixed step count per segment, one segment
per data time, chained), so the data come from another time-step sequence than the model
(not the model's own output). Starting 30 % off (u0 = 0.065), Gauss-Newton on the scalar
u0: r(u0) = (E_model - E_data) / |E_total(0)|, J = dr/du0 by forward mode (`jax.jvp`,
one pass for one parameter), u0 <- u0 - (J . r) / (J . J) until the step is below 1e-4 of
u0 (the truth is only reported). J is checked once against a central difference.

  python experiments/inverse_evrard.py [--n 1024] [--iterations 6]
Writes experiments/results/inverse_evrard_n<N>.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
TRUE_U0 = 0.05
START_U0 = 0.065
TIMES = (0.25, 0.5, 0.75, 1.0)
KEYS = ("kinetic", "thermal", "potential")


def adaptive(setup, u0, times):
    """simulate.run from u0: (energies at `times` [K, 3], steps per segment, output states)."""
    import numpy as np

    from jaxsph.diagnostics import energies
    from jaxsph.simulate import run

    steps = []
    result = run(setup.model, initial(setup, u0), setup.params, output_times=list(times),
                 on_snapshot=lambda i, s, f, info: steps.append(info["step"]))
    rows = []
    for state, _ in result.outputs:
        e = energies(state, setup.params, potential_energy=setup.potential_energy)
        rows.append([float(e[k]) for k in KEYS])
    per_segment = np.diff([0] + steps).tolist()
    return np.asarray(rows), per_segment, [s for s, _ in result.outputs]


def initial(setup, u0):
    import jax.numpy as jnp

    u = jnp.full_like(setup.state.internal_energy, u0)
    return setup.state.replace(internal_energy=u)


def recover(n: int = 1024, iterations: int = 6, start: float = START_U0,
            tolerance: float = 1e-4, safety: float = 1.5):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxsph.diagnostics import energies
    from jaxsph.differentiable import allocate_neighbours, check_rollout, make_rollout
    from jaxsph.scenes.evrard import build_evrard

    started = time.perf_counter()
    setup = build_evrard(n=n, t_end=TIMES[-1])
    model, params = setup.model, setup.params
    data, steps_true, states_true = adaptive(setup, TRUE_U0, TIMES)
    _, steps_start, states_start = adaptive(setup, start, TIMES)
    e0 = energies(initial(setup, TRUE_U0), params, potential_energy=setup.potential_energy)
    scale = abs(float(e0["total"]))
    # One rollout per data time, each with its own step count (the larger adaptive count of
    # the truth and the start, times `safety`) and neighbour list (sized at both runs'
    # states at the segment's ends, with the default head-room).
    starts = [initial(setup, TRUE_U0)] + states_true[:-1]
    segments = []
    for k, t_end in enumerate(TIMES):
        n_steps = int(np.ceil(safety * max(steps_true[k], steps_start[k])))
        ends = [states_true[k], states_start[k]] + ([states_start[k - 1]] if k else [])
        nbrs = allocate_neighbours(model, starts[k], states=ends)
        segments.append((make_rollout(model, n_steps=n_steps, t_end=t_end), nbrs, n_steps))

    def residuals(u0):
        """[K * 3] (E_model - E_data) / |E_total(0)| and the segments' Rollouts."""
        state = initial(setup, u0)
        out, rollouts = [], []
        for fn, nbrs, _ in segments:
            r = fn(state, nbrs, params)
            rollouts.append(r)
            state = r.state
            e = energies(state, params, potential_energy=setup.potential_energy)
            out.append(jnp.stack([e[k] for k in KEYS]))
        return (jnp.stack(out) - jnp.asarray(data)).reshape(-1) / scale, rollouts

    forward = jax.jit(residuals)
    linearised = jax.jit(lambda u0: jax.jvp(residuals, (u0,), (jnp.ones_like(u0),),
                                            has_aux=True))

    def valid(rollouts):
        for r in rollouts:
            check_rollout(r)      # raises on overflow, too few steps, non-finite values

    def checked(u0):
        res, rollouts = forward(u0)
        valid(rollouts)
        return np.asarray(res)

    u0 = jnp.asarray(start, jnp.float64)
    t0 = time.perf_counter()
    checked(u0)
    forward_first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    checked(u0)
    forward_s = time.perf_counter() - t0
    # The derivative against a central difference at the start.
    h = 1e-5 * start
    t0 = time.perf_counter()
    res, jac, rollouts = jax.block_until_ready(linearised(u0))
    jvp_first_s = time.perf_counter() - t0
    valid(rollouts)
    central = (checked(u0 + h) - checked(u0 - h)) / (2 * h)
    jac_check = float(np.max(np.abs(np.asarray(jac) - central)) / np.max(np.abs(central)))
    history, jvp_s = [], []
    for it in range(iterations + 1):
        if it:
            t0 = time.perf_counter()
            res, jac, rollouts = jax.block_until_ready(linearised(u0))
            jvp_s.append(time.perf_counter() - t0)
            valid(rollouts)   # every iterate's runs reached their times within the CFL limit
        r, j = np.asarray(res), np.asarray(jac)
        history.append({"iteration": it, "u0": float(u0), "loss": float(r @ r),
                        "relative_error": abs(float(u0) - TRUE_U0) / TRUE_U0})
        print(json.dumps(history[-1]), flush=True)
        step = -float(j @ r) / float(j @ j)
        history[-1]["step"] = step
        # Stop on the data alone (the step's size), never on the known answer.
        if it == iterations or abs(step) < tolerance * abs(float(u0)):
            break
        u0 = u0 + step
    return {"n": n, "times": TIMES, "true_u0": TRUE_U0, "start_u0": start,
            "data": data.tolist(), "scale": scale, "adaptive_steps_true": steps_true,
            "adaptive_steps_start": steps_start,
            "rollout_steps": [s for _, _, s in segments],
            "jacobian_vs_central_difference": jac_check, "central_step": h,
            "forward_s": forward_s, "forward_first_s": forward_first_s,
            "jvp_first_s": jvp_first_s, "jvp_s": jvp_s, "history": history,
            "recovered": history[-1], "wall_s": time.perf_counter() - started}


def main(argv=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1024)
    parser.add_argument("--iterations", type=int, default=6)
    args = parser.parse_args(argv)
    out = recover(args.n, args.iterations)
    RESULTS.mkdir(exist_ok=True)
    name = f"inverse_evrard_n{args.n}"
    (RESULTS / f"{name}.json").write_text(json.dumps(out, indent=2))
    r = out["recovered"]
    lines = [
        f"# Inverse problem: Evrard's u0 from the energy curve (N = {out['n']})", "",
        f"`python experiments/inverse_evrard.py --n {out['n']}`. Data: kinetic, thermal and "
        f"potential energy at t = {', '.join(f'{t:g}' for t in out['times'])} of an adaptive "
        f"`simulate.run` from u0 = {out['true_u0']} ({out['adaptive_steps_true']} steps per "
        f"segment). Model: chained differentiable rollouts with {out['rollout_steps']} RK2 "
        f"steps; start u0 = {out['start_u0']} (30 % off); Gauss-Newton on u0 with "
        "J = dr/du0 from `jax.jvp`. float64, CPU, "
        f"{len(os.sched_getaffinity(0))} core(s): {out['wall_s']:.0f} s in all; one forward "
        f"{out['forward_s']:.1f} s, one jvp {min(out['jvp_s'] or [out['jvp_first_s']]):.1f} s "
        f"(first, with compilation: {out['jvp_first_s']:.1f} s).", "",
        f"J against a central difference (step {out['central_step']:.2g}) at the start: "
        f"max relative difference {out['jacobian_vs_central_difference']:.2e}.", "",
        "| iteration | u0 | loss (sum r^2) | relative error of u0 |", "|---|---|---|---|"]
    for h in out["history"]:
        lines.append(f"| {h['iteration']} | {h['u0']:.7f} | {h['loss']:.3e} | "
                     f"{h['relative_error']:.2e} |")
    lines += ["", f"Recovered u0 = {r['u0']:.7f} (relative error {r['relative_error']:.2e})."]
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
