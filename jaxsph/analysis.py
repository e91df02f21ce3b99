"""Errors against exact solutions.

`l1_errors` is volume weighted, sum_i V_i |f_i - f(x_i)| / sum_i V_i with V_i = m_i / rho_i
over the particles inside `region` (a discrete version of the mean of |f - f_exact| over
the region); `weight="particle"` gives the plain mean over particles (PySPH's measure).
"""

from __future__ import annotations

import numpy as np

FIELDS = ("density", "velocity", "pressure", "internal_energy")


def simulated_profiles(state, fields) -> dict:
    """Per-particle profiles of a 1D run: x and the four compared fields, as numpy."""
    return {"x": np.asarray(state.position[:, 0]),
            "density": np.asarray(fields.density),
            "velocity": np.asarray(state.velocity[:, 0]),
            "pressure": np.asarray(fields.pressure),
            "internal_energy": np.asarray(state.internal_energy)}


def l1_errors(state, fields, exact: dict, region=(-0.5, 0.5), weight: str = "volume") -> dict:
    """L1 errors of density, velocity, pressure, internal energy.

    Args:
      state, fields: a 1D snapshot.
      exact: dict of exact profiles at the particle positions ([n] each).
      region: (low, high) in x; particles outside are ignored.
      weight: "volume" (V_i = m_i / rho_i) or "particle".
    Returns:
      {field: float}.
    """
    if weight not in ("volume", "particle"):
        raise ValueError(f"weight must be 'volume' or 'particle', got {weight!r}")
    sim = simulated_profiles(state, fields)
    x = sim["x"]
    inside = (x > region[0]) & (x < region[1])
    if not inside.any():
        raise ValueError(f"no particles inside region {region}")
    w = np.asarray(state.mass) / sim["density"] if weight == "volume" else np.ones_like(x)
    w = w[inside] / w[inside].sum()
    return {name: float(np.sum(w * np.abs(sim[name][inside] - np.asarray(exact[name])[inside])))
            for name in FIELDS}


def convergence_order(resolutions, errors) -> float:
    """Least-squares slope of -log(error) against log(resolution)."""
    slope = np.polyfit(np.log(np.asarray(resolutions, float)), np.log(np.asarray(errors)), 1)[0]
    return float(-slope)
