"""One supernova with radiative cooling on (issue 16): Sedov-Taylor until cooling matters.

The sedov scene re-made as a supernova test (`scenes.sedov.with_supernova`: one star at the
centre releasing E = 1 code = 1.99e53 erg, i.e. its 199 AGORA supernovae at once, into
its gas neighbours with kernel weights), GALACTIC units (kpc, 1e10 Msun, km/s; the unit box
is 1 kpc), ambient gas at the cooling floor T = 1e4 K (so it does not cool) and hydrogen
density n_H, with KWH96 cooling (physics.cooling, exact integration, Strang split) on.

- n_H = 0.01 cm^-3: the shell forms at t_sf ~ 1.8 Myr (Kim & Ostriker 2015:
  t_sf = 4.4e4 yr E51^0.22 n^-0.55, r_sf = 22.1 pc E51^0.29 n^-0.42), after the blast has
  reached R = 0.3 kpc (0.19 Myr): the radius must follow the exact (non-radiative)
  Sedov-Taylor one as without cooling, and little energy is radiated.
- n_H = 1 cm^-3 (3D: t_sf = 0.14 Myr, r_sf = 0.10 kpc): the outputs at R_ST = 0.2, 0.3 lie
  past shell formation: the blast must fall behind Sedov-Taylor and most of the energy be
  radiated; shown beside the pressure-driven snowplow R = r_sf (4 t / (3 t_sf) - 1/3)^(3/10)
  (Cioffi, McKee & Bertschinger 1988, with KO15's t_sf, r_sf; approximate).
Energy budget at every output: (sum m (u + radiated + v^2 / 2) - sum m u_ambient) / E, which
the split conserves as the hydro step does without cooling.

Writes experiments/results/supernova_cooling.{json,md}.
Usage: python experiments/supernova_cooling.py [--cases 2:32 3:24] [--densities 0.01 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxsph.physics import cooling as cooling_  # noqa: E402
from jaxsph.physics.term import compose  # noqa: E402
from jaxsph.scenes import build  # noqa: E402
from jaxsph.scenes.sedov import measure, with_supernova  # noqa: E402
from jaxsph.simulate import run  # noqa: E402
from jaxsph.state import gas_view  # noqa: E402

RESULTS = pathlib.Path(__file__).parent / "results"
UNITS = cooling_.GALACTIC
T_AMBIENT = 1e4
E51 = 1.0 * UNITS.mass_cgs * cooling_.specific_energy_cgs(UNITS) / 1e51   # E = 1 code
YR = 3.15576e7
KPC = cooling_.KPC_CM


def shell_formation(n_H: float):
    """(t_sf [code time], r_sf [kpc]) of Kim & Ostriker (2015) for E = 1 code."""
    t = 4.4e4 * YR * E51**0.22 * n_H**-0.55 / UNITS.time_cgs
    r = 22.1 * 3.0856775814913673e18 * E51**0.29 * n_H**-0.42 / KPC
    return t, r


def snowplow_radius(t, n_H: float):
    """Pressure-driven snowplow R(t) = r_sf (4 t / (3 t_sf) - 1/3)^(3/10) for t >= t_sf
    (Cioffi et al. 1988 form), nan before."""
    t_sf, r_sf = shell_formation(n_H)
    return r_sf * (4 * t / (3 * t_sf) - 1 / 3) ** 0.3 if t >= t_sf else float("nan")


def case(dim: int, n: int, n_H: float):
    rho0 = float(cooling_.code_density(n_H, UNITS))
    u_amb = float(cooling_.u_from_temperature(T_AMBIENT, UNITS))
    s = build("sedov", dim=dim, n=n, outputs=3, rho0=rho0, p0=(2.0 / 3.0) * rho0 * u_amb,
              neighbours="all_pairs" if dim == 2 else "tree")
    model, state, u0 = with_supernova(s)
    model = dataclasses.replace(model, term=compose(model.term, cooling_.cooling(units=UNITS)))
    params = {**s.params, "cooling": cooling_.cooling_params(1.0, state.position.dtype)}
    g = s.state.n
    t0 = time.perf_counter()
    res = run(model, state, params, output_times=s.output_times)
    wall = time.perf_counter() - t0
    rows = []
    for st, f in res.outputs:
        gv = gas_view(st)
        fields = type(f)(**{k: getattr(f, k)[:g] for k in f.__dataclass_fields__})
        m = measure(s, gv, fields)
        mass = np.asarray(gv.mass)
        u = np.asarray(gv.internal_energy)
        radiated = np.asarray(gv.extra[cooling_.RADIATED])
        kinetic = 0.5 * np.sum(np.asarray(gv.velocity) ** 2, axis=1)
        E = float(s.config["energy"])
        rows.append({"time": m["time"], "time_myr": m["time"] * UNITS.time_cgs / YR / 1e6,
                     "exact_radius": m["exact_radius"], "shock_radius": m["shock"]["radius"],
                     "relative_error": m["shock"]["radius"] / m["exact_radius"] - 1,
                     "snowplow_radius": snowplow_radius(m["time"], n_H) if dim == 3 else None,
                     "radiated_fraction": float(np.sum(mass * radiated)) / E,
                     "thermal_fraction": float(np.sum(mass * (u - u0))) / E,
                     "kinetic_fraction": float(np.sum(mass * kinetic)) / E,
                     "budget": float(np.sum(mass * (u - u0 + radiated + kinetic))) / E,
                     "peak_density_over_rho0": m["shock"]["peak_density"] / rho0})
    t_sf, r_sf = shell_formation(n_H)
    return {"dim": dim, "n": n, "n_H": n_H, "rho0_code": rho0, "steps": res.steps,
            "wall_s": wall, "t_sf": t_sf, "t_sf_myr": t_sf * UNITS.time_cgs / YR / 1e6,
            "r_sf_kpc": r_sf, "outputs": rows}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="*", default=["2:32", "3:24"],
                    help="DIM:N lattice cases")
    ap.add_argument("--densities", type=float, nargs="*", default=[0.01, 1.0])
    args = ap.parse_args()
    out = []
    for spec in args.cases:
        dim, n = (int(x) for x in spec.split(":"))
        for n_H in args.densities:
            out.append(case(dim, n, n_H))
            print(json.dumps(out[-1]), flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "supernova_cooling.json").write_text(json.dumps(out, indent=2))
    lines = ["# One supernova with cooling on (issue 16)", "",
             "Written by experiments/supernova_cooling.py (one pinned core of the shared "
             "machine; walls include compilation). E = 1 code = 1.99e53 erg (199 supernovae of "
             "one star particle at once) at the centre of the sedov scene's lattice (1 kpc box, "
             "periodic), ambient at T = 1e4 K (the cooling floor), KWH96 cooling on (exact "
             "integration). 2D: cylindrical blast (exact 2D Sedov-Taylor), all pairs; 3D: tree "
             "search. R ST: the exact non-radiative radius (Kamm & Timmes 2007); snowplow: "
             "r_sf (4t/3t_sf - 1/3)^0.3 with Kim & Ostriker (2015) t_sf, r_sf (3D only, past "
             "t_sf). Fractions of E: radiated, thermal (above ambient), kinetic; budget = their "
             "sum.", "",
             "| dim | n | n_H | t_sf [Myr] (3D) | t [Myr] | R ST | R measured | vs ST | snowplow | "
             "radiated | thermal | kinetic | budget | steps | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in out:
        for r in c["outputs"]:
            sp = r["snowplow_radius"]
            sp = "-" if sp is None or not np.isfinite(sp) else f"{sp:.3f}"
            t_sf = f"{c['t_sf_myr']:.3g}" if c["dim"] == 3 else "-"
            lines.append(
                f"| {c['dim']} | {c['n']} | {c['n_H']:g} | {t_sf} | "
                f"{r['time_myr']:.3g} | {r['exact_radius']:.3f} | {r['shock_radius']:.4f} | "
                f"{100 * r['relative_error']:+.1f} % | {sp} | {r['radiated_fraction']:.3f} | "
                f"{r['thermal_fraction']:.3f} | {r['kinetic_fraction']:.3f} | "
                f"{r['budget']:.5f} | {c['steps']} | {c['wall_s']:.0f} |")
    lines += ["", "Reading (session 11's run): at n_H = 0.01 cooling radiates < 0.1 % of E by "
              "R = 0.3 and the radii are those of the adiabatic runs (star_formation_feedback.md: "
              "2D n = 32 +1.3 % / -0.4 %, 3D n = 24 +6.4 % / +1.3 % at R = 0.2 / 0.3): "
              "Sedov-Taylor until cooling matters. At n_H = 1 the shell forms early (3D "
              "t_sf = 0.14 Myr): 55 % (3D) / 76 % (2D) of E is radiated by R_ST = 0.3 and "
              "the blast lags Sedov-Taylor (-5 % 3D, -18.5 % 2D); the 3D radius is +17 % above "
              "the snowplow estimate, with r_sf = 0.10 kpc only 2.4 lattice spacings (Kim & "
              "Ostriker 2015 ask r_sf / dx > 3 for a converged radial momentum). The budget "
              "(thermal + kinetic + radiated) is 0.9992-0.9997 of E in every case, as without "
              "cooling: the split adds no error of its own. Slow test: "
              "tests/test_feedback.py::test_supernova_with_cooling_is_sedov_taylor_until_the_"
              "shell_forms (2D n = 32)."]
    (RESULTS / "supernova_cooling.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
