"""Reference y-velocity mode growth for the McNally, Lyra & Passy (2012) Kelvin-Helmholtz
set-up, from the grid solver jaxsph.exact.godunov (MUSCL + HLLC + SSP-RK2) at several
resolutions, so that the SPH runs of the `kelvin-helmholtz` scene have a converged curve to
be compared with (McNally et al.'s own Pencil Code reference table was not reachable from
this machine).

Initial conditions: the scene's own profiles (McNally et al. eq. 1-4) at the cell centres,
P = 2.5, gamma = 5/3, v_y = 0.01 sin(4 pi x); the mode amplitude is the scene's
`mode_amplitude` (McNally et al. eq. 5-8) with the cell area for h^2.

    python experiments/kh_reference.py 128 256   # -> results/kh_reference.json / .md, .png
    python experiments/kh_reference.py 512       # adds 512^2 to the same table
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph.exact.godunov import advance, conserved, primitive  # noqa: E402
from jaxsph.scenes.kelvin_helmholtz import (  # noqa: E402
    AMPLITUDE,
    PRESSURE,
    SCENES,
    mode_amplitude,
    profiles,
)

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
GAMMA = SCENES["kelvin-helmholtz"].resolve()["gamma"]      # the scene's default
TIMES = tuple(round(0.05 * k, 10) for k in range(31))     # 0, 0.05, ..., 1.5


def run(n: int) -> dict:
    """M(t) at TIMES on an n x n grid; the density at t = 1.5 (for the figure)."""
    x = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(x, x, indexing="ij")
    rho, vx = profiles(Y.ravel())
    rho, vx = rho.reshape(n, n), vx.reshape(n, n)
    vy = AMPLITUDE * np.sin(4 * math.pi * X)
    U = conserved(jnp.asarray(rho), jnp.asarray(vx), jnp.asarray(vy),
                  jnp.full((n, n), PRESSURE), GAMMA)
    position = np.stack([X.ravel(), Y.ravel()], -1)
    area = np.full(n * n, 1.0 / n**2)
    rows, steps, t = [], 0, 0.0
    start = time.process_time()
    for t_out in TIMES:
        if t_out > 0:
            U, t, k = advance(U, t, t_out, 1.0 / n, GAMMA)
            steps += k
        r, u, v, p = (np.asarray(q) for q in primitive(U, GAMMA))
        velocity = np.stack([u.ravel(), v.ravel()], -1)
        rows.append({"time": t_out, "mode_amplitude": mode_amplitude(position, velocity, area)})
        print(f"n = {n} t = {t_out:.2f}: M = {rows[-1]['mode_amplitude']:.5e}", flush=True)
    mass = float(np.sum(np.asarray(U[0]))) / n**2
    return {"n": n, "steps": steps, "cpu_s": time.process_time() - start, "mass": mass,
            "outputs": rows, "density_final": r}


def render(results: list[dict]) -> str:
    lines = ["# Kelvin-Helmholtz reference: grid mode growth (McNally et al. 2012 set-up)", "",
             "`python experiments/kh_reference.py " + " ".join(str(r["n"]) for r in results)
             + "`: jaxsph.exact.godunov (MUSCL with the monotonised-central limiter, HLLC, "
             "SSP-RK2, CFL 0.4; verified in tests/test_godunov.py), n x n cells, float64, "
             "one pinned core. M = McNally et al. (2012) eq. 5-8 with the cell area. The "
             "relative columns are each grid against the finest.", ""]
    finest = results[-1]
    head = ["t"] + [f"M, {r['n']}^2" for r in results] + [
        f"{r['n']}^2 / {finest['n']}^2 - 1" for r in results[:-1]]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k, t in enumerate(TIMES):
        if k % 2 and k != len(TIMES) - 1:
            continue
        m = [r["outputs"][k]["mode_amplitude"] for r in results]
        cells = [f"{t:.2f}"] + [f"{v:.4e}" for v in m] + [
            f"{v / m[-1] - 1:+.3f}" for v in m[:-1]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| cells | steps | CPU s | mass (exact 1.5) |", "|---|---|---|---|"]
    lines += [f"| {r['n']}^2 | {r['steps']} | {r['cpu_s']:.0f} | {r['mass']:.12f} |"
              for r in results]
    return "\n".join(lines) + "\n"


def main(argv):
    """Runs the sizes given (with any earlier ones kept in kh_reference.json: each size is
    written as soon as it finishes, so a long 512^2 run may follow later)."""
    path = os.path.join(RESULTS, "kh_reference.json")
    done = {}
    if os.path.exists(path):
        with open(path) as f:
            done = {r["n"]: r for r in json.load(f)["runs"]}
    finest = None
    for n in sorted(int(a) for a in argv):
        result = run(n)
        done[n] = {k: v for k, v in result.items() if k != "density_final"}
        finest = result
        with open(path, "w") as f:
            json.dump({"gamma": GAMMA, "times": TIMES,
                       "runs": [done[k] for k in sorted(done)]}, f, indent=1)
    results = [done[k] for k in sorted(done)]
    with open(os.path.join(RESULTS, "kh_reference.md"), "w") as f:
        f.write(render(results))
    if finest is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
        im = ax.imshow(finest["density_final"].T, origin="lower", extent=(0, 1, 0, 1),
                       vmin=0.9, vmax=2.1)
        ax.set_title(f"grid reference density, t = 1.5, {finest['n']}^2 cells")
        fig.colorbar(im, ax=ax)
        for r in results:
            ax2.semilogy(TIMES, [o["mode_amplitude"] for o in r["outputs"]],
                         label=f"{r['n']}^2")
        ax2.set_xlabel("t")
        ax2.set_ylabel("mode amplitude M")
        ax2.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(RESULTS, f"kh_reference_{finest['n']}.png"), dpi=110)
    print(render(results))


if __name__ == "__main__":
    main(sys.argv[1:])
